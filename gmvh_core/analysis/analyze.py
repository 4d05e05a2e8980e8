"""`gmvh analyze`: every property-estimation result beside its controls, over several seeds.

Methods scored on the same clips and the same calibration rule (evaluate.score_latents):
`trained` (the run, plus retrained seeds under RUN/seeds/), `pca_tracks` (a), `visibility_pca`
(a': the tracks' visibility mask alone, PCA), `untrained` (b),
`first_frame` (c: the IF model, one frame -> force, trained with the run's recipe and the same
seeds under RUN/controls/first_frame/), `first_step_pca` (the tracks' first step of motion,
PCA) and `chance` (d). Optional: the leave-one-material-out evaluation
(lomo.py) and an external data set for the OOD flag (e.g. beach sand).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.analysis import controls
from gmvh_core.analysis.calibrate import Calibration, CalibrationConfig
from gmvh_core.analysis.embed import (
    Embedding,
    calibrate,
    check_own_latents,
    embed_external,
    embed_run,
    load_known,
)
from gmvh_core.analysis.evaluate import paired_clip_bootstrap, score_latents, true_sizes
from gmvh_core.analysis.known import Known
from gmvh_core.analysis.ood import knn_distance, loo_false_alarms, ood_scores
from gmvh_core.analysis.pairs import FEW_RANKED
from gmvh_core.errors import GmvhError
from gmvh_core.io import atomic_write_json
from gmvh_core.provenance import provenance

log = logging.getLogger(__name__)
PROPERTIES_JSON, PROPERTIES_MD = "properties.json", "properties.md"
METRICS = (
    "unseen_size_rho",
    "unseen_size_rho_clips",
    "unseen_density_video_rho",
    "unseen_density_force_rho",
    "unseen_density_force_size_rho",
    "unseen_density_force_tracks_rho",
    "unseen_density_force_auto_rho",
    "unseen_force_level_rho",
    "all_size_rho",
    "ood_rate_unseen",
    "ood_rate_seen_heldout_loo",
    "ood_rate_seen_heldout_loo_force",
)
CLIP_RESAMPLES = 2000  # bootstrap resamples of the unseen clips, trained against each control


@dataclass
class AnalyzeConfig:
    """One `gmvh analyze` call."""

    seeds: int = 3  # seeds of every seeded method (trained, untrained, chance; LOMO runs)
    seed_epochs: int = 0  # epochs of the retrained seeds of the model (0: the run's own)
    lomo: bool = False  # run the leave-one-material-out evaluation
    lomo_clips: int = 10  # clips per material in each LOMO training run
    lomo_epochs: int = 10  # epochs of each LOMO training run
    external: list[tuple[str, str]] = field(default_factory=list)  # (data, tracks) of other
    # data sets embedded with the run's calibration: OOD flag (beach) and density-only groups
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)  # how to calibrate


def seed_run(run: Any, seed: int, epochs: int) -> Path:
    """The run retrained with another seed under RUN/seeds/s<seed>/ (skipped when done)."""
    from gmvh_core.learn.config import TrainConfig
    from gmvh_core.learn.train import follow_move, train_run

    out = run.path / "seeds" / f"s{seed}"
    epochs = epochs or run.cfg.epochs
    cfg = TrainConfig(**{**run.cfg.to_json(), "seed": seed, "epochs": epochs})
    if controls.check_done(out, {"epochs": epochs}, "--seed-epochs"):
        follow_move(out, cfg)
        return out
    resume = (out / "checkpoints" / "last.pt").is_file()
    log.info("training seed %d into %s", seed, out)
    train_run(cfg, out, resume=resume)
    atomic_write_json(out / "done.json", {"seed": seed, "epochs": epochs})
    return out


def first_frame_seed(run: Any, seed: int, cfg: AnalyzeConfig) -> Path:
    """(c) The first-frame model with `seed` under RUN/controls/first_frame/s<seed>/ (its split is
    the trained seed's: both are drawn from the seed)."""
    out = run.path / "controls" / "first_frame" / f"s{seed}"
    return controls.first_frame_run(run, out, seed, epochs=cfg.seed_epochs or run.cfg.epochs)


def seed_values(run: Any, cfg: AnalyzeConfig) -> list[int]:
    """The seeds of every seeded method: the run's seed and the next ones, as leave one
    material out's (the untrained and chance controls took 0, 1, ... whatever the run's seed:
    runs that differed only in --seed had the same chance latents)."""
    return [run.cfg.seed + s for s in range(cfg.seeds)]


def method_scores(run: Any, emb: Embedding, known: Known, cfg: AnalyzeConfig) -> dict[str, list]:
    """Scores of every method, one entry per seed (deterministic methods: one entry)."""
    from gmvh_core.learn.run import load_run

    cal = cfg.calibration
    dim = emb.raw.shape[1]
    seeds = seed_values(run, cfg)  # (every seeded method's; the first is the run's own)
    out: dict[str, list] = {"trained": [score_latents(emb, known, cal)]}
    for seed in seeds[1:]:
        other = embed_run(load_run(seed_run(run, seed, cfg.seed_epochs)))
        out["trained"].append(score_latents(other, known, cal))
    out["pca_tracks"] = [score_latents(emb.with_raw(controls.tracks_pca(emb, dim)), known, cal)]
    out["visibility_pca"] = [
        score_latents(emb.with_raw(controls.visibility_pca(emb, dim)), known, cal)
    ]
    out["first_frame"] = [
        score_latents(embed_run(load_run(first_frame_seed(run, seed, cfg))), known, cal)
        for seed in seeds
    ]
    out["first_step_pca"] = [
        score_latents(emb.with_raw(controls.first_step_pca(emb, dim)), known, cal)
    ]
    out["untrained"] = [
        score_latents(emb.with_raw(controls.untrained_encoder(emb, run.cfg, seed)), known, cal)
        for seed in seeds
    ]
    out["chance"] = [
        score_latents(emb.with_raw(controls.chance(emb, dim, seed)), known, cal) for seed in seeds
    ]
    return out


def clip_comparison(per_seed: dict[str, list], known: Known, seed: int) -> dict[str, list]:
    """The trained latent against each control on every unseen clip's size estimate: one paired
    bootstrap per trained seed (against the control's same seed, or its one entry where it has
    no seeds), resampled with `seed` and the trained seed's index."""
    truth = true_sizes(known)
    trained = per_seed.get("trained") or []  # (none: nothing to compare)
    out: dict[str, list] = {}
    for method, runs in per_seed.items():
        if method == "trained":
            continue
        out[method] = [
            paired_clip_bootstrap(t.get("unseen_size_by_clip") or {},
                                  runs[min(i, len(runs) - 1)].get("unseen_size_by_clip") or {},
                                  truth, CLIP_RESAMPLES, seed + i)
            for i, t in enumerate(trained)
        ]  # fmt: skip
    return out


def summarize(per_seed: dict[str, list]) -> dict[str, dict[str, list[float]]]:
    """method -> metric -> [mean, std, n] over seeds (NaN values left out)."""
    out: dict[str, dict[str, list[float]]] = {}
    for method, runs in per_seed.items():
        out[method] = {}
        for metric in METRICS:
            v = np.array([r[metric] for r in runs], dtype=float)
            v = v[np.isfinite(v)]
            out[method][metric] = (
                [float(v.mean()), float(v.std()), len(v)] if len(v) else [math.nan, math.nan, 0]
            )
    return out


def _centroid_accuracy(z: np.ndarray, mats: np.ndarray) -> float:
    """Leave-one-clip-out nearest-centroid accuracy among the given clips' materials."""
    names = sorted(set(mats.tolist()))
    hits = 0
    for k in range(len(z)):
        rest = np.arange(len(z)) != k
        have = [n for n in names if (rest & (mats == n)).any()]  # a lone clip has no centroid
        cents = [z[rest & (mats == n)].mean(axis=0) for n in have]
        hits += have[int(np.argmin([np.linalg.norm(z[k] - c) for c in cents]))] == mats[k]
    return hits / len(z)


def density_only_groups_report(
    z: np.ndarray, fd: np.ndarray, materials: list[str], known: Known, groups: list[list[str]]
) -> list[dict[str, Any]]:
    """Materials that differ only in density: can the video latent z [K, l] / the force
    density estimate fd [K] (log kg/m^3) tell them apart?"""
    from gmvh_core.analysis.evaluate import per_material

    mats = np.asarray(materials)
    out = []
    for group in groups:
        m = np.isin(mats, group)
        if len({*mats[m].tolist()}) < 2:
            continue
        true = {n: known.density_kg_m3[n] for n in group}
        est = {n: math.exp(v) for n, v in per_material(fd[m], mats[m].tolist()).items()}
        names = list(true)
        logs = np.log([true[n] for n in names])
        force_pick = [names[int(np.argmin(np.abs(logs - v)))] if np.isfinite(v) else ""
                      for v in fd[m]]  # fmt: skip
        out.append({
            "materials": group,
            "true_density_kg_m3": true,
            "video_nearest_centroid_accuracy": _centroid_accuracy(z[m], mats[m]),
            "chance_accuracy": 1.0 / len(group),
            "force_density_estimate_kg_m3": est,
            # (no clip with a force estimate: not known, not 0; a clip without one is a miss)
            "force_assignment_accuracy": float(np.mean(np.array(force_pick) == mats[m]))
            if np.isfinite(fd[m]).any() else math.nan,
        })  # fmt: skip
    return out


def density_only_report(
    emb: Embedding, known: Known, groups: list[list[str]], cfg: CalibrationConfig
) -> list[dict[str, Any]]:
    """The density-only check on the run's own clips (calibrated on its seen-train clips)."""
    from gmvh_core.analysis.calibrate import predict
    from gmvh_core.analysis.evaluate import force_density

    cal = calibrate(emb, known, cfg)
    z = cal.normalize(emb.raw.astype(float))
    form = cal.force_law.form if cal.force_law else None  # the form `gmvh estimate` uses
    fd = force_density(emb, cal, predict(cal, "size", z), z, form)
    return density_only_groups_report(z, fd, emb.materials, known, groups)


def external_report(run: Any, cal: Calibration, data: str, tracks: str) -> dict[str, Any]:
    """Another data set through the run's calibration: OOD flag rates and density-only groups."""
    from gmvh_core.analysis.calibrate import predict
    from gmvh_core.analysis.evaluate import force_density
    from gmvh_core.analysis.known import density_only_groups, from_dataset, material_params
    from gmvh_core.recording import load_dataset

    ext = embed_external(run, data, tracks, flag="--external")
    z = cal.normalize(ext.raw.astype(float))
    mats = np.asarray(ext.materials)
    names = sorted(set(ext.materials))
    dataset = load_dataset(data)
    groups = density_only_groups(material_params(dataset, as_simulated=True))
    form = cal.force_law.form if cal.force_law else None  # the form `gmvh estimate` uses
    fd = force_density(ext, cal, predict(cal, "size", z), z, form)
    failed = np.asarray(ext.alive) < float(cal.config.get("min_alive", 0.1))
    summary = ood_summary(cal, z, ext.force_feats, failed, mats, names, ext.motion_feats,
                          ext.appearance_feats)  # fmt: skip
    out = {"data": str(data), **summary}
    out["density_only"] = density_only_groups_report(z, fd, ext.materials, from_dataset(dataset),
                                                     groups)  # fmt: skip
    return out


def ood_summary(
    cal: Calibration, z: np.ndarray, feats: np.ndarray | None, failed: np.ndarray,
    mats: np.ndarray, names: list[str], motion: np.ndarray | None = None,
    appear: np.ndarray | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Per-material OOD flag rates of clips z [K, l]: the calibrated score (ood.py) with and
    without its force part, the old latent distance rule, and tracking failures."""
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    dist = knn_distance(ref, z, inv, int(cal.config["knn"]))
    latent_ood = dist > cal.ood_threshold
    by = {n: mats == n for n in names}
    out: dict[str, Any] = {
        "threshold": cal.ood_threshold,
        "flag_rate_latent": {n: float(latent_ood[m].mean()) for n, m in by.items()},
        "tracking_failed_rate": {n: float(failed[m].mean()) for n, m in by.items()},
        "median_distance": {n: float(np.median(dist[m])) for n, m in by.items()},
    }
    if cal.ood_score is None:
        out["flag_rate"] = {n: float((latent_ood | failed)[m].mean()) for n, m in by.items()}
        return out
    full = ood_scores(cal.ood_score, ref, z, inv, feats, motion, appear)
    video = ood_scores(cal.ood_score, ref, z, inv, None, motion, appear)
    flag = full.flag | failed
    out.update(
        score={k: v for k, v in asdict(cal.ood_score).items() if not k.startswith("heldout_")},
        flag_rate={n: float(flag[m].mean()) for n, m in by.items()},
        flag_rate_video={n: float((video.flag | failed)[m].mean()) for n, m in by.items()},
        median_score={n: float(np.median(full.score[m])) for n, m in by.items()},
        median_force_part={n: _nanmedian(full.force[m]) for n, m in by.items()},
        median_motion_part={n: _nanmedian(full.motion[m]) for n, m in by.items()},
        median_appearance_part={n: _nanmedian(full.appearance[m]) for n, m in by.items()},
        with_force={n: float(np.isfinite(full.force[m]).mean()) for n, m in by.items()},
        clip_scores={n: full.score[m].tolist() for n, m in by.items()},
    )
    return out


def own_ood_report(emb: Embedding, cal: Calibration) -> dict[str, Any]:
    """OOD flag rates of the run's own materials (seen: val/test clips only, the calibration
    sample of the threshold; unseen: all clips)."""
    z = cal.normalize(emb.raw.astype(float))
    split = np.asarray(emb.splits)
    keep = split != "train"
    mats = np.asarray(emb.materials)[keep]
    feats = None if emb.force_feats is None else emb.force_feats[keep]
    motion = None if emb.motion_feats is None else emb.motion_feats[keep]
    appear = None if emb.appearance_feats is None else emb.appearance_feats[keep]
    failed = (np.asarray(emb.alive) < float(cal.config.get("min_alive", 0.1)))[keep]
    names = sorted(set(mats.tolist()))
    out = ood_summary(cal, z[keep], feats, failed, mats, names, motion, appear)
    out["kind"] = {n: cal.material_split.get(n, "unseen") for n in names}
    out["heldout_loo"] = loo_false_alarms(cal.ood_score)
    return out


def _nanmedian(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else math.nan


def analyze(run_dir: str | Path, cfg: AnalyzeConfig) -> dict[str, Any]:
    """Score the run and its controls; write RUN/properties.json and RUN/properties.md."""
    from gmvh_core.analysis.known import density_only_groups, material_params
    from gmvh_core.analysis.lomo import LOMO_MIN_MATERIALS, run_lomo
    from gmvh_core.learn.run import check_data_there, load_run
    from gmvh_core.recording import load_dataset

    if cfg.seeds < 1:
        raise GmvhError(None, "--seeds must be at least 1")
    run_dir = Path(run_dir)
    run = load_run(run_dir)
    if run.cfg.model != "points":
        raise GmvhError(run_dir, f"analyze needs a tracked-points run, not {run.cfg.model!r}")
    check_data_there(run)
    known = load_known(run.cfg.data, None)
    if not known.size:
        raise GmvhError(run.cfg.data, "no known sizes (no catalog and no material params)")
    dataset = load_dataset(run.cfg.data)
    if cfg.lomo and len(dataset.materials) < LOMO_MIN_MATERIALS:  # (before seeds and controls)
        raise GmvhError(run.cfg.data, f"--lomo needs at least {LOMO_MIN_MATERIALS} materials, "
                        f"got {len(dataset.materials)}")  # fmt: skip
    unseen = sorted(set(run.split.unseen_materials))
    few = None
    if len(unseen) < 3:  # (a Spearman over fewer is not defined: those columns read n/a)
        how = "train with more --unseen" + ("" if cfg.lomo else ", or use --lomo")
        few = (f"{len(unseen)} unseen material(s) ({', '.join(unseen) or 'none'}): the unseen "
               f"rank correlations need at least 3 and read n/a ({how})")  # fmt: skip
        log.warning("%s: %s", run_dir, few)
    elif len(unseen) <= FEW_RANKED:  # (1.000 over 3 was printed as if it meant much)
        few = (f"{len(unseen)} unseen materials ({', '.join(unseen)}): a rank correlation over "
               "so few takes few values (over 3: -1, -0.5, 0.5, 1), so a 1.000 says little; "
               "--lomo scores every material")  # fmt: skip
        log.warning("%s: %s", run_dir, few)
    emb = embed_run(run, keep_x=True)
    check_own_latents(emb, run_dir)  # (the run's own: a control's constant latent scores n/a)
    per_seed = method_scores(run, emb, known, cfg)
    cal = calibrate(emb, known, cfg.calibration)
    groups = density_only_groups(material_params(dataset, as_simulated=True))
    result = {
        "run": str(run_dir),
        "seeds": cfg.seeds,
        "seed_values": seed_values(run, cfg),
        "config": {k: v for k, v in asdict(cfg).items() if k != "calibration"},
        "calibration": asdict(cfg.calibration),
        "summary": summarize(per_seed),
        "clip_comparison": clip_comparison(per_seed, known, run.cfg.seed),
        "per_seed": per_seed,
        "density_only": density_only_report(emb, known, groups, cfg.calibration),
        "ood_own": own_ood_report(emb, cal),
        "external": [external_report(run, cal, d, t) for d, t in cfg.external],
        "lomo": run_lomo(run, known, cfg.seeds, cfg.lomo_epochs, cfg.lomo_clips,
                         cfg.calibration) if cfg.lomo else None,
        "provenance": provenance(),
        "notes": [few] if few else [],
    }  # fmt: skip
    from gmvh_core.analysis.report import properties_markdown
    from gmvh_core.io import atomic_group, atomic_write_text

    with atomic_group():  # (properties.json and its markdown together, or neither)
        atomic_write_json(run_dir / PROPERTIES_JSON, _clean(result))
        atomic_write_text(run_dir / PROPERTIES_MD, properties_markdown(result))
    return result


def _clean(obj: Any) -> Any:
    """NaN -> None, so the JSON is strict."""
    if isinstance(obj, float):
        return None if math.isnan(obj) else obj
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj
