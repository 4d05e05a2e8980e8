"""Leave-one-material-out evaluation: per material and seed, train without it, calibrate on
the others, estimate its size (video) and density (force + video size), for the model and the
controls. Each finished (material, seed) is stored under RUN/lomo/<material>/s<seed>/ and
skipped when run again.

A regression fit without material m predicts m near the mean of the others' targets when the
latent carries little, and that mean is anti-correlated with m's own target: raw LOMO
predictions of an uninformative latent give rho near -1. So the video estimates are scored
as m's place among the seen materials of the same fold: the fraction of seen materials whose
mean predicted value (same model) lies below m's (`size_rel`, `density_video_rel`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gmvh_core.analysis import controls
from gmvh_core.analysis.calibrate import CalibrationConfig, predict
from gmvh_core.analysis.embed import Embedding, calibrate, embed_run
from gmvh_core.analysis.evaluate import force_density, ood_flags
from gmvh_core.analysis.known import Known
from gmvh_core.analysis.stats import spearman
from gmvh_core.errors import GmvhError
from gmvh_core.io import atomic_write_json, number, read_json
from gmvh_core.provenance import provenance

log = logging.getLogger(__name__)
RESULT_NAME = "lomo_result.json"


def _heldout_estimates(emb: Embedding, known: Known, material: str, cfg: CalibrationConfig):
    cal = calibrate(emb, known, cfg)
    z = cal.normalize(emb.raw.astype(float))
    m = np.asarray(emb.materials) == material
    size = predict(cal, "size", z)
    fd = force_density(emb, cal, size, z)
    fs = force_density(emb, cal, size)
    ft = force_density(emb, cal, size, z, "tracks")
    fa = force_density(emb, cal, size, z, cal.force_law.form if cal.force_law else None)
    dv = predict(cal, "density", z)
    seen = [n for n, s in cal.material_split.items() if s == "seen"]
    video = ood_flags(replace(emb, force_feats=None), cal, z)[m]  # (as `gmvh estimate --video`)
    with_force = ood_flags(emb, cal, z)[m]
    return {
        "size": float(np.nanmean(size[m])),
        "size_rel": _place(size, emb.materials, material, seen),
        "density_video": float(np.nanmean(dv[m])),
        "density_video_rel": _place(dv, emb.materials, material, seen),
        "density_force": float(np.nanmean(fd[m])) if np.isfinite(fd[m]).any() else math.nan,
        "density_force_size": _mean(fs[m]),
        "density_force_tracks": _mean(ft[m]),
        "density_force_auto": _mean(fa[m]),
        "force_form": cal.force_law.form if cal.force_law else None,
        "ood_rate_video": float(video.mean()) if len(video) else math.nan,
        "ood_rate_force": float(with_force.mean()) if len(with_force) else math.nan,
    }


# every method a fold scores (_fold_methods)
METHODS_VERSION = 3  # of the fold methods' definitions: 2, first_step_pca reads the first
# step of motion (1: the first time step, the seeding grid, which read nothing); 3, each
# method's OOD flag rate of the held-out material's clips
FOLD_METHODS = ("trained", "pca_tracks", "visibility_pca", "first_step_pca", "untrained",
                "chance", "first_frame")  # fmt: skip


def _mean(v: np.ndarray) -> float:
    return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan


def _place(pred: np.ndarray, materials: list[str], target: str, seen: list[str]) -> float:
    """Fraction of seen materials whose mean prediction is below the target's (ties: half)."""
    mats = np.asarray(materials)
    if not np.isfinite(pred).any() or not seen:
        return math.nan
    t = float(np.nanmean(pred[mats == target]))
    others = np.array([np.nanmean(pred[mats == n]) for n in seen])
    return float(((others < t) + 0.5 * (others == t)).mean())


def lomo_one(run: Any, material: str, seed: int, epochs: int, clips: int, known: Known,
             cfg: CalibrationConfig) -> dict[str, Any]:  # fmt: skip
    """Train without `material` (seed), then estimate it with the model and the controls."""
    from gmvh_core.learn.config import TrainConfig
    from gmvh_core.learn.train import follow_move, train_run

    out = run.path / "lomo" / material / f"s{seed}"
    patience = max(1, min(run.cfg.patience, epochs))
    changes = {"unseen": [material], "seed": seed, "epochs": epochs,
               "max_clips_per_material": clips, "patience": patience}  # fmt: skip
    tcfg = TrainConfig(**{**run.cfg.to_json(), **changes})
    if (out / RESULT_NAME).is_file():
        follow_move(out, tcfg)  # (a moved or copied study)
        res = dict(read_json(out / RESULT_NAME))
        made = (res.get("clips_per_material"), res.get("epochs"))
        if made != (clips, epochs):
            raise GmvhError(
                out / RESULT_NAME,
                f"this fold was made with {made[0]} clips per material and {made[1]} epochs, "
                f"not {clips} and {epochs}: use those --lomo-clips/--lomo-epochs, or move "
                f"{run.path / 'lomo'} away to start again",
            )
        methods = res.get("methods", {})
        if (
            "density_force_auto" not in methods.get("trained", {})
            or any(m not in methods for m in FOLD_METHODS)
            or res.get("calibration") != asdict(cfg)
            or res.get("methods_version", 1) < METHODS_VERSION
        ):  # made before the tracks form of the force law, before a control was added or
            # changed, or with other calibration settings: estimate again from the fold's
            # trained models
            res["calibration"], res["methods_version"] = asdict(cfg), METHODS_VERSION
            res["methods"] = _fold_methods(run, out, material, seed, changes, known, cfg)
            res["provenance"] = provenance()  # (of the scoring: the fold's training has its own)
            atomic_write_json(out / RESULT_NAME, res)
        return res
    train_run(tcfg, out, resume=(out / "checkpoints" / "last.pt").is_file())
    res = {
        "material": material,
        "seed": seed,
        "epochs": epochs,
        "clips_per_material": clips,
        "calibration": asdict(cfg),
        "methods_version": METHODS_VERSION,
        "methods": _fold_methods(run, out, material, seed, changes, known, cfg),
        "provenance": provenance(),
    }
    atomic_write_json(out / RESULT_NAME, res)
    return res


def _fold_methods(run: Any, out: Path, material: str, seed: int, changes: dict[str, Any],
                  known: Known, cfg: CalibrationConfig) -> dict[str, Any]:  # fmt: skip
    """The held-out material's estimates by the fold's model and every control."""
    from gmvh_core.learn.config import TrainConfig
    from gmvh_core.learn.run import load_run

    tcfg = TrainConfig(**{**run.cfg.to_json(), **changes})
    emb = embed_run(load_run(out), keep_x=True)
    dim = emb.raw.shape[1]
    latents = {
        "trained": emb.raw,
        "pca_tracks": controls.tracks_pca(emb, dim),
        "visibility_pca": controls.visibility_pca(emb, dim),
        "first_step_pca": controls.first_step_pca(emb, dim),
        "untrained": controls.untrained_encoder(emb, tcfg, seed),
        "chance": controls.chance(emb, dim, seed),
    }
    methods = {k: _heldout_estimates(emb.with_raw(v), known, material, cfg)
               for k, v in latents.items()}  # fmt: skip
    methods["first_frame"] = _first_frame(run, out, material, changes, known, cfg)
    return methods


def _first_frame(run: Any, out: Path, material: str, changes: dict[str, Any], known: Known,
                 cfg: CalibrationConfig) -> dict[str, Any]:  # fmt: skip
    """(c) The first-frame model trained without `material` (the fold's recipe and seed)."""
    from gmvh_core.learn.run import load_run

    rest = {k: v for k, v in changes.items() if k != "seed"}
    ff = controls.first_frame_run(run, out / "first_frame", changes["seed"], **rest)
    return _heldout_estimates(embed_run(load_run(ff)), known, material, cfg)


LOMO_MIN_MATERIALS = 4  # a fold's Spearman over the other materials needs at least 3


def run_lomo(run: Any, known: Known, seeds: int, epochs: int, clips: int,
             cfg: CalibrationConfig) -> dict[str, Any]:  # fmt: skip
    """Every material x seed, then Spearman over materials per method and seed."""
    from gmvh_core.recording import load_dataset

    materials = load_dataset(run.cfg.data).materials
    if len(materials) < LOMO_MIN_MATERIALS:
        raise GmvhError(run.cfg.data, f"LOMO needs at least {LOMO_MIN_MATERIALS} materials, "
                        f"got {len(materials)}")  # fmt: skip
    tasks = [(m, run.cfg.seed + s) for s in range(seeds) for m in materials]
    results = [lomo_one(run, m, s, epochs, clips, known, cfg)
               for m, s in tqdm(tasks, desc="lomo", unit="run")]  # fmt: skip
    return aggregate(results, known, materials)


def aggregate(results: list[dict[str, Any]], known: Known, materials: list[str]) -> dict[str, Any]:
    """method -> property -> {per_seed rhos, mean, std} over the held-out materials."""
    size = {m: math.log(v) for m, v in known.size_mm.items()} or known.size_class
    dens = {m: math.log(v) for m, v in known.density_kg_m3.items()} or known.density_class
    true = {"size_rel": size, "density_video_rel": dens, "density_force": dens,
            "density_force_size": dens, "density_force_tracks": dens,
            "density_force_auto": dens}  # fmt: skip
    seeds = sorted({r["seed"] for r in results})
    methods = sorted(results[0]["methods"]) if results else []
    flagged = {s: flagged_materials(results, s) for s in seeds}
    out: dict[str, Any] = {"materials": materials, "seeds": seeds, "methods": {},
                           "flagged_video": {str(s): f for s, f in flagged.items()},
                           "ood_rate_video": _flag_rates(results, materials)}  # fmt: skip
    none: dict[int, list[str]] = {s: [] for s in seeds}
    # each column: (its name, the fold estimate it ranks, the truth, the materials left out)
    columns = [(p, p, truth, none) for p, truth in true.items()]
    columns.append(("size_rel_unflagged", "size_rel", size, flagged))
    for meth in methods:
        out["methods"][meth] = {}
        for prop, key, truth, left_out in columns:
            rhos = []
            for s in seeds:
                est = {r["material"]: number(r["methods"][meth].get(key))
                       for r in results if r["seed"] == s}  # fmt: skip
                names = [n for n in materials if n in truth and n not in left_out[s]
                         and math.isfinite(est.get(n, math.nan))]  # fmt: skip
                rhos.append(spearman(np.array([est[n] for n in names]),
                                     np.array([truth[n] for n in names])))  # fmt: skip
            v = np.array([r for r in rhos if math.isfinite(r)])
            out["methods"][meth][prop] = {
                "per_seed": rhos,
                "mean": float(v.mean()) if len(v) else math.nan,
                "std": float(v.std()) if len(v) else math.nan,
            }
    if results:
        out["epochs"], out["clips_per_material"] = (
            results[0]["epochs"],
            results[0]["clips_per_material"],
        )
    return out


FLAGGED_SHARE = 0.5  # a held-out material the trained model's OOD flag marks on more of its
# clips than this is one `gmvh estimate` would call unlike every material it was trained on


def flagged_materials(results: list[dict[str, Any]], seed: int) -> list[str]:
    """The held-out materials of `seed`'s folds that the fold's trained model flags as out of
    distribution from video alone on most of their clips (its calibrated threshold, fit on
    the fold's seen clips: nothing here is chosen by the size order)."""
    return sorted(
        r["material"] for r in results if r["seed"] == seed and _flag_rate(r) > FLAGGED_SHARE
    )


def _flag_rate(result: dict[str, Any]) -> float:
    """A fold's OOD flag rate of its held-out material, video alone, by its trained model."""
    return number(result["methods"].get("trained", {}).get("ood_rate_video"))


def _flag_rates(results: list[dict[str, Any]], materials: list[str]) -> dict[str, float]:
    """Each held-out material's OOD flag rate from video alone by its folds' trained models,
    the mean over seeds (NaN for folds scored before the rate was kept)."""
    rates: dict[str, float] = {}
    for name in materials:
        v = [_flag_rate(r) for r in results if r["material"] == name]
        finite = [x for x in v if math.isfinite(x)]
        rates[name] = float(np.mean(finite)) if finite else math.nan
    return rates
