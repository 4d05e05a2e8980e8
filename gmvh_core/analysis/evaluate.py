"""Property-estimation scores of one set of clip latents (the model's or a control's).

Every score calibrates on the seen-train clips only (see calibrate.py) and is evaluated on
materials the calibration never saw: the unseen materials of the split (`unseen_*`), or each
material in turn in the leave-one-material-out runs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gmvh_core.analysis.calibrate import Calibration, CalibrationConfig, law_log_density, predict
from gmvh_core.analysis.embed import Embedding, calibrate
from gmvh_core.analysis.known import Known
from gmvh_core.analysis.ood import knn_distance, loo_false_alarms, ood_scores
from gmvh_core.analysis.stats import spearman


def per_material(values: np.ndarray, materials: list[str]) -> dict[str, float]:
    """Mean of finite per-clip values by material."""
    mats = np.asarray(materials)
    out = {}
    for m in sorted(set(materials)):
        v = values[(mats == m) & np.isfinite(values)]
        if len(v):
            out[m] = float(v.mean())
    return out


def true_sizes(known: Known) -> dict[str, float]:
    """What a size estimate is ranked against: log mm from the catalog, else the class marks."""
    return {m: math.log(v) for m, v in known.size_mm.items()} or dict(known.size_class)


def rho_on(pred: dict[str, float], truth: dict[str, float], names: list[str]) -> float:
    names = [n for n in names if n in pred and n in truth]
    return spearman(np.array([pred[n] for n in names]), np.array([truth[n] for n in names]))


def force_density(
    emb: Embedding,
    cal: Calibration,
    size_pred: np.ndarray,
    z: np.ndarray | None = None,
    form: str | None = None,
) -> np.ndarray:
    """log density per clip from its force by the force law's `form` ("size": the video size
    estimate `size_pred`; "latent": the latents z [K, l]; "tracks": the embedding's tracks
    components; None: the latent form with z, else the size form). NaN where unknown."""
    form = form or ("latent" if z is not None else "size")
    if cal.force_law is None:
        return np.full(len(emb.keys), math.nan)
    log_size = np.asarray(size_pred, dtype=float) if cal.size_kind == "log_mm" else None
    pcs = None if emb.track_pcs is None else np.asarray(emb.track_pcs, dtype=float)
    return law_log_density(cal.force_law, form, np.asarray(emb.force_n, dtype=float),
                           np.asarray(emb.depth_m, dtype=float), log_size, z, pcs)  # fmt: skip


def clip_rho(
    pred: np.ndarray, materials: list[str], truth: dict[str, float], names: list[str]
) -> float:
    """Spearman of every clip's estimate in `names`' materials against its material's truth
    (ties in truth: one value a material): what single videos' estimates order, where
    `rho_on` orders the materials' means (with 5 materials one swap moves that by 0.1)."""
    mats = np.asarray(materials)
    keep = np.isin(mats, [n for n in names if n in truth]) & np.isfinite(pred)
    return spearman(pred[keep], np.array([truth[m] for m in mats[keep]]))


def paired_clip_bootstrap(
    a: dict[str, float],
    b: dict[str, float],
    truth: dict[str, float],
    resamples: int,
    seed: int,
) -> dict[str, float]:
    """Spearman of a's clip estimates minus b's, over the clips both have (keys material/clip;
    `truth` by material), with a bootstrap of the same resampled clips for both (drawn within
    each material, so that every resample holds every material as often): the observed
    difference, its 2.5 and 97.5 percentiles and the share of resamples where a ranks higher."""
    keys = sorted(k for k in set(a) & set(b) if k.split("/")[0] in truth)
    mats = np.array([k.split("/")[0] for k in keys])
    va, vb = np.array([a[k] for k in keys]), np.array([b[k] for k in keys])
    t = np.array([truth[m] for m in mats])
    nan = {"diff": math.nan, "lo": math.nan, "hi": math.nan, "share_above": math.nan}
    if len(set(mats)) < 3:
        return {**nan, "clips": len(keys)}
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(mats == m) for m in sorted(set(mats))]
    diffs = np.empty(resamples)
    for i in range(resamples):
        idx = np.concatenate([rng.choice(g, len(g)) for g in groups])
        diffs[i] = spearman(va[idx], t[idx]) - spearman(vb[idx], t[idx])
    diffs = diffs[np.isfinite(diffs)]  # (a resample with one side constant: no rank)
    lo, hi = np.percentile(diffs, [2.5, 97.5]) if len(diffs) else (math.nan, math.nan)
    return {"diff": spearman(va, t) - spearman(vb, t), "lo": float(lo), "hi": float(hi),
            "share_above": float((diffs > 0).mean()) if len(diffs) else math.nan,
            "clips": len(keys)}  # fmt: skip


def score_latents(emb: Embedding, known: Known, cfg: CalibrationConfig) -> dict[str, Any]:
    """Calibrate on seen-train, score on the unseen materials: rhos, OOD rates, estimates."""
    cal = calibrate(emb, known, cfg)
    z = cal.normalize(emb.raw.astype(float))
    unseen = sorted({m for m, s in zip(emb.materials, emb.splits, strict=True) if s == "unseen"})
    size_p, dens_p = predict(cal, "size", z), predict(cal, "density", z)
    size_m = per_material(size_p, emb.materials)
    dens_m = per_material(dens_p, emb.materials)
    force_m = per_material(force_density(emb, cal, size_p, z), emb.materials)
    force_size_m = per_material(force_density(emb, cal, size_p), emb.materials)
    force_tracks_m = per_material(force_density(emb, cal, size_p, z, "tracks"), emb.materials)
    law = cal.force_law
    form = law.form if law is not None else None
    force_auto_m = per_material(force_density(emb, cal, size_p, z, form), emb.materials)
    level_m = per_material(np.log(emb.force_n / np.maximum(emb.depth_m, 1e-9) ** 2), emb.materials)
    true_size = true_sizes(known)
    true_dens = {m: math.log(v) for m, v in known.density_kg_m3.items()} or known.density_class
    flags = ood_flags(emb, cal, z)
    split = np.asarray(emb.splits)
    loo = loo_false_alarms(cal.ood_score)
    return {
        "unseen_materials": unseen,
        "unseen_size_rho": rho_on(size_m, true_size, unseen),
        "unseen_size_rho_clips": clip_rho(size_p, emb.materials, true_size, unseen),
        "unseen_size_by_clip": {
            k: float(v)
            for k, v, s in zip(emb.keys, size_p, emb.splits, strict=True)
            if s == "unseen" and math.isfinite(v)
        },
        "unseen_density_video_rho": rho_on(dens_m, true_dens, unseen),
        "unseen_density_force_rho": rho_on(force_m, true_dens, unseen),
        "unseen_density_force_size_rho": rho_on(force_size_m, true_dens, unseen),
        "unseen_density_force_tracks_rho": rho_on(force_tracks_m, true_dens, unseen),
        "unseen_density_force_auto_rho": rho_on(force_auto_m, true_dens, unseen),
        "force_form": form,
        "force_cv_rmse": None if law is None else law.cv_rmse,
        "unseen_force_level_rho": rho_on(level_m, true_dens, unseen),
        "all_size_rho": rho_on(size_m, true_size, sorted(size_m)),
        "ood_rate_unseen": _rate(flags[split == "unseen"]),
        # (the held-out seen clips against their own threshold read its alpha quantile by
        # construction, 0.045 of 200 for every method and seed: only leave-one-out rates)
        "ood_rate_seen_heldout_loo": _loo_rate(loo, "video"),
        "ood_rate_seen_heldout_loo_force": _loo_rate(loo, "video_force"),
        "tracking_failed_by_material": per_material(
            (np.asarray(emb.alive) < cfg.min_alive).astype(float), emb.materials
        )
        if emb.alive is not None
        else {},
        "size_estimate_by_material": size_m,
        "density_force_by_material": force_m,
    }


def ood_flags(emb: Embedding, cal: Calibration, z: np.ndarray) -> np.ndarray:
    """The OOD flag of each clip [K]: the calibrated score (latent, motion and appearance
    statistics, and force consistency where the clip has force) over its threshold, or
    tracking failed. Calibrations without the score (too few held-out clips) fall back to the
    latent distance rule."""
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    if cal.ood_score is not None:
        flags = ood_scores(cal.ood_score, ref, z, inv, emb.force_feats, emb.motion_feats,
                           emb.appearance_feats).flag  # fmt: skip
    else:
        flags = knn_distance(ref, z, inv, int(cal.config["knn"])) > cal.ood_threshold
    if emb.alive is not None:
        flags = flags | (np.asarray(emb.alive) < float(cal.config.get("min_alive", 0.1)))
    return np.asarray(flags)


def _loo_rate(loo: dict[str, Any] | None, part: str) -> float:
    """The leave-one-out false-alarm rate of the held-out seen clips, video alone or video +
    force (`part`, loo_false_alarms' keys; the latter over the clips with force)."""
    if not loo or part not in loo or not loo[part][1]:
        return math.nan
    return loo[part][0] / loo[part][1]


def _rate(flags: np.ndarray) -> float:
    return float(flags.mean()) if len(flags) else math.nan
