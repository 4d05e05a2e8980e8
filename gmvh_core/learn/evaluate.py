"""`gmvh evaluate RUN`: test/unseen MSE per material, the paper's comparison on the same split
(IF, VF, tracked points; under both force scalings), the classifier baseline and the
latent-size sweep. Baselines and sweep runs are ordinary run folders in `RUN/ablations/<name>/`;
finished ones are reused, interrupted ones resumed.
"""

from __future__ import annotations

import logging
import shlex
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gmvh_core.errors import GmvhError
from gmvh_core.io import atomic_write_json, read_json
from gmvh_core.learn.config import NO_MOTION_PATH, TrainConfig
from gmvh_core.learn.data import Examples
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.learn.run import TrainedRun, check_data_there, load_run
from gmvh_core.learn.train import (
    ABLATIONS,
    CONFIG_NAME,
    HISTORY_NAME,
    LAST,
    follow_move,
    resume_diff,
    train_run,
)
from gmvh_core.recording import load_dataset

log = logging.getLogger(__name__)
METRICS_NAME = "metrics.json"
# The classifier's cross-entropy falls far more slowly than the force models' MSE: capped at the
# main run's epochs it was still falling steadily when stopped (0.50 test accuracy on the
# 100-clip study). So it gets this many times the main run's epochs, and a patience of at least
# CLASSIFIER_PATIENCE, and its early stopping on validation ends it. That is a fairer baseline,
# though it barely raised the accuracy (README: the held-out beds, not the epochs, limit it).
CLASSIFIER_EPOCHS = 10
CLASSIFIER_PATIENCE = 20
# The classifier sees the force scaled over the data set (its level tells materials apart; per
# clip it is gone) through branch norms. Before session 29 it was trained per-clip scaled and
# without them in RUN/ablations/classifier, which is left as it was: its force branch went
# unused (holding the force flat did not change its accuracy; docs/RESULTS.md).
CLASSIFIER = "classifier_dataset"
CLASSIFIER_CHANGES: dict[str, Any] = {"force_norm": "dataset", "branch_norm": True}
# Paper (Zhang et al.), average normalized MSE: (test, unseen)


def per_clip_mse(run: TrainedRun, ex: Examples) -> np.ndarray:
    """Normalized-force MSE of each clip [B]."""
    pred = run.predict(ex.x)
    return np.asarray(((pred - run.normalize_force(ex.force)) ** 2).mean(axis=1))


TIMING_THREADS = 1  # torch threads of every ms/case (as `gmvh bench train`'s batch-1 figure)


def ms_per_case(run: TrainedRun, ex: Examples, cases: int = 32) -> float:
    """Median inference time of one clip (batch of 1, after one warm-up, on TIMING_THREADS
    torch threads), in ms. (The rows were timed at whatever count the process had: the main
    run's at torch's default, the rest at the --threads each ablation's training had set, and a
    busy 2-core machine read 92 ms for one against 0.3 ms for the same model in another.)"""
    xs = ex.x[: max(1, min(cases, len(ex)))]
    force = ex.force[:1] if run.cfg.model == "classifier" else None
    was = torch.get_num_threads()
    torch.set_num_threads(TIMING_THREADS)
    try:
        run.predict(xs[:1], force)
        times = []
        for i in range(max(cases, len(xs))):
            t0 = time.perf_counter()
            run.predict(xs[i % len(xs) : i % len(xs) + 1], force)
            times.append((time.perf_counter() - t0) * 1e3)
    finally:
        torch.set_num_threads(was)
    return float(np.median(times))


def _by_material(mse: np.ndarray, materials: list[str]) -> dict[str, dict[str, float]]:
    out = {}
    for m in sorted(set(materials)):
        v = mse[[i for i, x in enumerate(materials) if x == m]]
        out[m] = {"mean": float(v.mean()), "std": float(v.std()), "clips": int(len(v))}
    return out


def stale_results(run_dir: str | Path) -> list[str]:
    """One line per result of a run made from an earlier checkpoint than the one it holds now
    (`gmvh train --resume` trained it further since), naming the command that remakes it.
    Results written before they recorded their checkpoint are judged by the files' times."""
    from gmvh_core.analysis.calibrate import CALIBRATION_NAME, made_from, model_id

    run_dir = Path(run_dir)
    names = ("best.pt", "last.pt")  # (model_id's: the first there is the one results read)
    ckpts = [p for p in (run_dir / "checkpoints" / n for n in names) if p.is_file()]
    if not ckpts:
        return []
    now = model_id(run_dir)  # (loaded once for both records)
    lines = []
    for name, key, what, command in (
        (METRICS_NAME, "model_id", "metrics.json and report.md", "gmvh evaluate"),
        (CALIBRATION_NAME, "model", "latents.csv and calibration.json", "gmvh embed"),
    ):
        path = run_dir / name
        if not path.is_file():
            continue
        try:
            made = read_json(path).get(key)
        except (GmvhError, AttributeError):  # (unreadable: the command that reads it says so)
            continue
        if made:
            stale = not made_from(run_dir, made, now)
        else:  # (written before it named its checkpoint)
            stale = ckpts[0].stat().st_mtime > path.stat().st_mtime
        if stale:
            lines.append(f"{run_dir}: {what} are of an earlier checkpoint (trained since): "
                         f"run `{command} {shlex.quote(str(run_dir))}` again")  # fmt: skip
    return lines


def score_force_run(run: TrainedRun) -> dict[str, Any]:
    """Test and unseen MSE (mean over clips, and per material), cost."""
    res: dict[str, Any] = {
        "model": run.cfg.model,
        "force_norm": run.cfg.force_norm,
        "force_window": run.cfg.force_window,
        "latent_dim": run.cfg.latent_dim,
    }
    ex = None
    for part in ("test", "unseen"):
        keys = getattr(run.split, part)
        if not keys:
            res[f"{part}_mse"] = None
            continue
        ex = run.examples(keys)
        mse = per_clip_mse(run, ex)
        res[f"{part}_mse"] = float(mse.mean())
        res[f"{part}_per_material"] = _by_material(mse, ex.materials)
    res["train_minutes"] = train_minutes(run)
    res["epochs"] = epoch_count(run)
    res["best_val_loss"] = run.history.get("best_val_loss")
    res["diverged_at_epoch"] = diverged_at(run)
    res["ms_per_case"] = ms_per_case(run, ex) if ex is not None else None
    return res


def train_minutes(run: TrainedRun) -> float | None:
    """The run's training time in minutes, from history.json (None where it is not known: a
    run sent without its history.json was written as 0 minutes and 0 epochs)."""
    seconds = run.history.get("train_seconds")
    return None if seconds is None else float(seconds) / 60


def epoch_count(run: TrainedRun) -> int | None:
    """The epochs the run trained, from history.json (None where it is not known)."""
    return len(run.history["epochs"]) if "epochs" in run.history else None


def diverged_at(run: TrainedRun) -> int | None:
    """The epoch whose loss was not a number, where the run stopped and kept its best finite
    epoch (history.json's; None: it did not diverge). metrics.json carries it beside each
    score, so that a diverged baseline is not read as a trained one."""
    at = run.history.get("diverged_at_epoch")
    return int(at) if isinstance(at, int) and not isinstance(at, bool) and at > 0 else None


def score_classifier(run: TrainedRun) -> dict[str, Any]:
    """Test accuracy of the material classifier (video + force); its cost."""
    ex = run.examples(run.split.test)
    logits = run.predict(ex.x, ex.force)
    truth = np.array([run.classes.index(m) for m in ex.materials])
    return {
        "test_accuracy": float((logits.argmax(axis=1) == truth).mean()),
        "chance": 1.0 / max(len(run.classes), 1),
        "classes": run.classes,
        "train_minutes": train_minutes(run),
        "epochs": epoch_count(run),
        "max_epochs": run.cfg.epochs,
        "stopped_early": bool(run.history.get("stopped_early", False)),
        "diverged_at_epoch": diverged_at(run),
        "force_norm": run.cfg.force_norm,  # (before session 29: per clip, no branch norms)
        "branch_norm": run.cfg.branch_norm,
        "ms_per_case": ms_per_case(run, ex),
        "latent_dim": run.cfg.latent_dim,
    }


def classifier_pairs(run: TrainedRun) -> dict[str, Any]:
    """The paper's check of the classifier baseline: does its hidden layer order the seen
    materials by size and density? Its latent pairs ranked as `gmvh embed` ranks the main
    run's (analysis/pairs.py), on latents normalized over the seen-train clips as the main
    run's are (calibrate.latent_norm). Returns the best pair and the whole ranking, or the
    reason there is none (fewer than 3 seen materials with known classes)."""
    from gmvh_core.analysis.calibrate import latent_norm
    from gmvh_core.analysis.embed import SEEN_SPLITS, embed_run, load_known, seen_pairs
    from gmvh_core.analysis.pairs import unranked_notes

    emb = embed_run(run)
    raw = emb.raw.astype(float)
    mean, std = latent_norm(raw[np.asarray(emb.splits) == "train"])
    z = (raw - mean) / std
    known = load_known(run.cfg.data, None)
    try:
        ranking = seen_pairs(emb, z, known)
    except GmvhError as exc:
        return {"best": None, "ranking": [], "why_none": exc.problem}
    if not np.isfinite(ranking[0].score):
        seen = [m for m, s in zip(emb.materials, emb.splits, strict=True) if s in SEEN_SPLITS]
        if not set(seen) & (set(known.size) | set(known.density)):
            why = "no size or density classes are known for the seen materials"
        else:  # (e.g. two seen materials: too few to order)
            notes = unranked_notes(seen, known.size, known.density)
            why = "; ".join(n for n in notes if not n.startswith("no property ranks"))
        return {"best": None, "ranking": [], "why_none": why}
    return {"best": ranking[0].to_json(), "ranking": [p.to_json() for p in ranking]}


def ablation(main: TrainedRun, name: str, **changes: Any) -> TrainedRun:
    """Train (or reuse, or resume) `RUN/ablations/<name>` = the main config with `changes`.

    A finished ablation is reused unless it was stopped by a smaller epoch cap or patience than
    `changes` now ask for; then it is resumed from its last checkpoint. One trained with other
    settings (the main run's, or `changes`, changed since) is refused, not reused.
    """
    out = main.path / ABLATIONS / name
    hist = out / HISTORY_NAME
    base = TrainConfig(**main.cfg.to_json())
    cfg = replace(base, n_classes=0, input_shape=list(base.input_shape), **changes)
    if cfg.model != "points":  # the baselines are the paper's: one frame or video, no tracks
        cfg = replace(cfg, **NO_MOTION_PATH)
    if (out / CONFIG_NAME).is_file():
        old = TrainConfig.from_json(read_json(out / CONFIG_NAME), out / CONFIG_NAME)
        diff = resume_diff(old, cfg, out)
        if diff:
            raise GmvhError(out / CONFIG_NAME, f"ablation {name} was trained with other settings "
                            f"({', '.join(diff)}): move {out} away to train it again")  # fmt: skip
        follow_move(out, cfg)  # a moved or copied study: the reused run names its new places
    if hist.is_file() and read_json(hist).get("finished") and not _allows_more(out, cfg):
        log.info("ablation %s: finished, reused", name)
    else:
        train_run(cfg, out, resume=(out / LAST).is_file(), split=main.split)
    run = load_run(out)
    if run.split != main.split:
        raise GmvhError(out / "split.json", "ablation split differs from the main run's split")
    return run


def _allows_more(out: Path, cfg: TrainConfig) -> bool:
    """Whether `cfg` would train the finished run in `out` further (a higher cap or patience)."""
    if not (out / CONFIG_NAME).is_file():
        return False
    old = TrainConfig.from_json(read_json(out / CONFIG_NAME), out / CONFIG_NAME)
    return cfg.epochs > old.epochs or cfg.patience > old.patience


def classifier_run(main: TrainedRun) -> TrainedRun:
    """The classifier baseline on the main run's split, trained until validation stops it."""
    return ablation(
        main, CLASSIFIER, model="classifier", epochs=main.cfg.epochs * CLASSIFIER_EPOCHS,
        patience=max(main.cfg.patience, CLASSIFIER_PATIENCE), **CLASSIFIER_CHANGES,
    )  # fmt: skip


def _phase_forces(run: TrainedRun, keys: list[str]) -> np.ndarray:
    """The raw force targets of `keys` [K, S] over the run's force window."""
    ds = load_dataset(run.cfg.data)
    return run.force_targets([ds.clip(k) for k in keys])


def held_out_forces(main: TrainedRun) -> dict[str, np.ndarray | None]:
    """The raw force curves (over the run's force window) of the main run's test and unseen
    clips (None for an empty part), loaded once for the floors below."""
    return {
        part: _phase_forces(main, keys) if (keys := getattr(main.split, part)) else None
        for part in ("test", "unseen")
    }


def _floor(name: str, norm: str, test: float | None, unseen: float | None) -> dict[str, Any]:
    return {"model": name, "force_norm": norm, "train_minutes": 0.0, "ms_per_case": 0.0,
            "test_mse": test, "unseen_mse": unseen}  # fmt: skip


def mean_curve(train: np.ndarray, held: dict[str, np.ndarray | None], norm: str) -> dict[str, Any]:
    """The floor any model must beat: predict the mean training curve for every clip."""
    scale = ForceNorm.fit(norm, train)
    mean = scale.normalize(train).mean(axis=0)
    mse = {
        part: None if y is None else float(((scale.normalize(y) - mean) ** 2).mean())
        for part, y in held.items()
    }
    return _floor("mean_curve", norm, mse["test"], mse["unseen"])


def material_mean(
    main: TrainedRun, train: np.ndarray, test: np.ndarray | None, norm: str
) -> dict[str, Any]:
    """A label oracle for the seen test clips: predict each clip's material's mean training
    curve. A model that only recognizes the material reaches this; below it, a model predicts
    the clip's own curve. Unseen materials have no training curves: None there."""
    scale = ForceNorm.fit(norm, train)
    y = scale.normalize(train)
    mats = np.array([k.split("/", 1)[0] for k in main.split.train])
    means = {m: y[mats == m].mean(axis=0) for m in set(mats.tolist())}
    mse = None
    if test is not None:
        pred = np.stack([means[k.split("/", 1)[0]] for k in main.split.test])
        mse = float(((scale.normalize(test) - pred) ** 2).mean())
    return _floor("material_mean", norm, mse, None)


# the motion path of the comparison's "points_path" row (`gmvh train --motion-path 32`, the
# rows design; what it reaches against the paper's model: docs/RESULTS.md)
PATH_CHANNELS = 32


def other_points(cfg: TrainConfig) -> tuple[str, dict[str, Any]] | None:
    """The tracked-points model the comparison trains beside the main run: with the motion
    path where the main run is the paper's model ("points_path"), the paper's where the main
    run has the path ("points_paper"); None where no path can be had (force_window phase)."""
    if cfg.model != "points" or cfg.force_window != "tracked":
        return None
    if cfg.motion_path:
        return "points_paper", dict(NO_MOTION_PATH)
    return "points_path", {"motion_path": PATH_CHANNELS, "motion_design": "rows"}


def comparison(
    main: TrainedRun,
    both_norms: bool,
    main_score: dict[str, Any] | None = None,
) -> dict[str, dict[str, Any]]:
    """norm -> model -> scores, for IF, VF and tracked points on the main run's split, and (at
    the main run's force scaling) the points with the motion path or without it, whichever the
    main run is not (`other_points`). `main_score`: the main
    run's `score_force_run`, already made (its row takes a copy: one run timed twice gave two
    ms/case, 1.76 and 2.17, and the report printed the second)."""
    norms = [main.cfg.force_norm]
    if both_norms:
        norms += [n for n in ("clip", "dataset") if n != main.cfg.force_norm]
    table: dict[str, dict[str, Any]] = {}
    train, held = _phase_forces(main, main.split.train), held_out_forces(main)
    for norm in norms:
        row: dict[str, Any] = {}
        for model in ("if", "vf", "points"):
            if model == "points" and norm == main.cfg.force_norm:
                row[model] = dict(main_score) if main_score is not None else score_force_run(main)
                continue
            run = ablation(main, f"{model}_{norm}", model=model, force_norm=norm)
            row[model] = score_force_run(run)
        other = other_points(main.cfg) if norm == main.cfg.force_norm else None
        if other is not None:
            row[other[0]] = score_force_run(ablation(main, f"{other[0]}_{norm}", **other[1]))
        row["mean_curve"] = mean_curve(train, held, norm)
        row["material_mean"] = material_mean(main, train, held["test"], norm)
        for part in ("test", "unseen"):
            ref = row["if"][f"{part}_mse"]
            for model in row:
                got = row[model][f"{part}_mse"]
                row[model][f"{part}_ratio_to_if"] = got / ref if got is not None and ref else None
        table[norm] = row
    return table


# the training seed of a comparison model's j-th extra training (its split stays the main run's)
INIT_SEED_STEP = 1000


def init_comparison(main: TrainedRun, inits: int) -> dict[str, Any]:
    """IF, VF and tracked points (and the comparison's other points row, `other_points`) each
    trained `inits` times on the main run's split and force scaling, differing only in their
    training seed (initialization and batch order): each
    training's test and unseen MSE, their mean and sd, and the MSE of the trainings' mean
    predicted curve (an ensemble), with the ratios of both to IF's. One training's ratio moves
    with its luck: on the 20-clip study it read 0.937 to 1.033 where 5 trainings' means read
    0.974 to 0.989 (docs/RESULTS.md). The first training of each is the one `comparison`
    scores; the others train into `RUN/ablations/<model>_<norm>_init<j>`."""
    norm = main.cfg.force_norm
    seeds = [main.cfg.seed + INIT_SEED_STEP * j for j in range(inits)]
    out: dict[str, Any] = {"inits": inits, "force_norm": norm, "seeds": seeds, "models": {}}
    other = other_points(main.cfg)
    recipes: dict[str, dict[str, Any]] = {m: {"model": m, "force_norm": norm}
                                          for m in ("if", "vf", "points")}  # fmt: skip
    if other is not None:  # (the comparison's other points row, trained as often)
        recipes[other[0]] = dict(other[1])
    for model, changes in recipes.items():
        runs = [main if model == "points" else ablation(main, f"{model}_{norm}", **changes)]
        runs += [ablation(main, f"{model}_{norm}_init{j}", **changes, seed=seeds[j])
                 for j in range(1, inits)]  # fmt: skip
        row: dict[str, Any] = {"diverged_at_epoch": [diverged_at(r) for r in runs]}
        for part in ("test", "unseen"):
            keys = getattr(main.split, part)
            if not keys:
                row.update({f"{part}_mse": None, f"{part}_mse_mean": None,
                            f"{part}_mse_sd": None, f"ensemble_{part}_mse": None})  # fmt: skip
                continue
            each, row[f"ensemble_{part}_mse"] = ensemble_mse(runs, keys)
            row[f"{part}_mse"] = each
            row[f"{part}_mse_mean"] = float(np.mean(each))
            row[f"{part}_mse_sd"] = float(np.std(each))
        out["models"][model] = row
    ref = out["models"]["if"]
    for row in out["models"].values():
        for part in ("test", "unseen"):
            for key in (f"{part}_mse_mean", f"ensemble_{part}_mse"):
                got, base = row[key], ref[key]
                row[f"{key}_ratio_to_if"] = got / base if got is not None and base else None
    return out


def ensemble_mse(runs: list[TrainedRun], keys: list[str]) -> tuple[list[float], float]:
    """Trainings of one recipe on one split (their seeds differ): each one's normalized-force
    MSE on the clips `keys`, and the MSE of their mean predicted curve (the ensemble). The
    clips' inputs and force scale are the same for all of them: read once."""
    ex = runs[0].examples(keys)
    truth = runs[0].normalize_force(ex.force)
    preds = [run.predict(ex.x) for run in runs]
    each = [float(((p - truth) ** 2).mean()) for p in preds]
    return each, float(((np.mean(preds, axis=0) - truth) ** 2).mean())


def latent_sweep(main: TrainedRun, sizes: list[int]) -> dict[str, Any]:
    """Best validation MSE of the points model for each latent size."""
    out: dict[str, Any] = {}
    for size in sizes:
        run = (
            main
            if size == main.cfg.latent_dim
            else ablation(main, f"latent_{size}", latent_dim=size)
        )
        out[str(size)] = {
            "val_mse": run.history.get("best_val_loss"),
            "epochs": len(run.history.get("epochs", [])),
            "diverged_at_epoch": diverged_at(run),
        }
    return out


def evaluate_run(
    run_dir: str | Path,
    baselines: bool = True,
    sweep: list[int] | None = None,
    figures: bool = True,
    both_norms: bool = True,
    inits: int = 1,
) -> Path:
    """Write `RUN/metrics.json` (+ `report.md` and `figures/`); returns the metrics path.
    `inits` > 1 trains IF, VF and both points rows that many times each (`init_comparison`)."""
    if sweep and min(sweep) < 2:  # (said before the baselines train, not after)
        raise GmvhError(None, f"latent sizes of the sweep must be at least 2, not {min(sweep)}")
    if inits < 1:
        raise GmvhError(None, f"--inits must be at least 1, not {inits}")
    if inits > 1 and not baselines:
        raise GmvhError(None, f"--inits {inits} trains the baselines {inits} times each: "
                        "not with --skip-baselines")  # fmt: skip
    main = load_run(run_dir)
    if main.cfg.model != "points":
        raise GmvhError(main.path, f"evaluate a tracked-points run, not a {main.cfg.model!r} run")
    check_data_there(main)
    from gmvh_core.analysis.calibrate import model_id

    note = main.unfinished()  # (load_run said it)
    metrics: dict[str, Any] = {"run": str(main.path), "split_by": main.split.split_by,
                               "model_id": model_id(main.path),
                               "training_finished": note is None, "training_note": note,
                               "main": score_force_run(main)}  # fmt: skip
    if baselines:
        metrics["comparison"] = comparison(main, both_norms, metrics["main"])
        cls = classifier_run(main)
        metrics["classifier"] = {**score_classifier(cls), "pairs": classifier_pairs(cls)}
        if inits > 1:
            metrics["comparison_inits"] = init_comparison(main, inits)
    if sweep:
        metrics["latent_sweep"] = latent_sweep(main, sweep)
    from gmvh_core.report import paper_reference

    paper = paper_reference()["mse"]
    metrics["paper"] = {
        k: {"test_mse": paper[name]["test"], "unseen_mse": paper[name]["unseen"]}
        for k, name in (("if", "IF"), ("vf", "VF"), ("points", "points"))
    }
    from gmvh_core.io import atomic_group
    from gmvh_core.provenance import provenance

    metrics["provenance"] = provenance()  # (the run's own is of its training; report.md's too)
    with atomic_group():  # the report, its figures and metrics.json together, or none of them
        if figures:
            from gmvh_core.learn.report import write_report

            write_report(main, metrics)
        return atomic_write_json(main.path / METRICS_NAME, metrics)
