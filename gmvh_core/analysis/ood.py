"""Out-of-distribution scores: the kNN latent distance, and the calibrated score (latent, track
motion statistics, video appearance and video-force consistency) with a conformal threshold on
held-out seen clips."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError


def knn_distance(ref: np.ndarray, query: np.ndarray, inv_cov: np.ndarray, k: int) -> np.ndarray:
    """Mean Mahalanobis distance of each query [Q, l] to its k nearest references [K, l]: [Q]."""
    if len(ref) == 0:
        raise GmvhError(None, "no reference clips for the out-of-distribution distance")
    diff = query[:, None, :] - ref[None, :, :]  # Q K l
    d2 = np.einsum("qki,ij,qkj->qk", diff, inv_cov, diff)
    d = np.sqrt(np.maximum(d2, 0.0))
    k = min(k, len(ref))
    return np.sort(d, axis=1)[:, :k].mean(axis=1)


def heldout_distances(
    ref: np.ndarray,
    ref_materials: list[str],
    inv_cov: np.ndarray,
    k: int,
    mode: str,
    heldout: np.ndarray | None = None,
) -> np.ndarray:
    """Distances of held-out seen clips, the sample the OOD threshold is a quantile of.

    mode "materials": each seen material's clips against the other materials' clips (how far a
    new, ordinary material lies). mode "clips": the given held-out seen clips against `ref`.
    """
    if mode == "clips":
        if heldout is None or len(heldout) == 0:
            raise GmvhError(None, "OOD mode 'clips' needs held-out seen clips (val/test)")
        return knn_distance(ref, heldout, inv_cov, k)
    if mode != "materials":
        raise GmvhError(None, f"unknown OOD mode {mode!r} (choose 'materials' or 'clips')")
    mats = np.asarray(ref_materials)
    names = sorted(set(ref_materials))
    if len(names) < 2:
        raise GmvhError(None, "OOD mode 'materials' needs at least 2 seen materials")
    parts = [knn_distance(ref[mats != m], ref[mats == m], inv_cov, k) for m in names]
    return np.concatenate(parts)


# --- The calibrated OOD score -------------------------------------------------------------
# Four parts, each in units of its typical value among seen-train clips (median of their
# leave-one-out values):
#   latent:  mean Mahalanobis distance to the k nearest seen-train latents (knn_distance);
#   motion:  mean distance to the k nearest seen-train clips in the space of the tracks' motion
#            statistics (motion.py: strain localization, coherent motion, moving extent),
#            each standardized by its seen-train mean and std; it needs the video alone;
#   appearance: how far the video's appearance statistics (appearance.py: how much the holes
#            in the bed grow during the drag) lie ABOVE those of the seen-train clips nearest
#            to it in latent space, scaled as the force part (one-sided: a bed that cracks open
#            more than its look-alikes, as wet sand does; less growth than theirs scores 0. Its
#            unit stays the two-sided median, which a one-sided part would put near 0); it
#            needs the video alone;
#   force:   when the clip has a force recording, how far its force statistics (FORCE_FEATURES)
#            lie from those of the seen-train clips nearest to it in latent space: the video
#            says "this behaves like those clips", the force says whether it does.
# The score is the largest known part (no force part without force, no appearance part where
# the video has no plain backdrop), each part first divided by a quantile of it over the
# held-out SEEN clips (val/test) and the clip itself (scale_quantile: the 75th percentile, or
# lower for few clips). So a part that runs larger on held-out clips than its seen-train unit
# (a latent that generalizes worse than it fits) does not raise the threshold of the others. The
# threshold is the split-conformal quantile of the held-out clips' scores under the same
# scales: full conformal, since the scales are a symmetric function of the held-out clips and
# the clip, so for a new clip of a seen material P(score > threshold) <= `false_alarm_bound`
# (exchangeability).
FORCE_FEATURES = ("log_rel_fluctuation", "log_reconstruction_mse")
OOD_SCORE_VERSION = 5  # 2: the motion part; 3: the appearance part; 4: per-part held-out
# scales; 5: the appearance part one-sided
SCALE_QUANTILE = 0.75  # each part's scale in the score: this quantile over held-out clips ...
MIN_ABOVE = 6  # ... or a lower one, so that at least this many held-out clips lie above it


def scale_quantile(n: int, q_max: float = SCALE_QUANTILE) -> float:
    """The quantile that scales each part over n held-out clips: q_max, lowered so that at
    least MIN_ABOVE of them lie above it, but not below the median. A quantile with few clips
    above it jumps by a whole gap between clips when one clip joins (full conformal counts the
    new clip in): with 12 clips, the 75th percentile has 3 above it."""
    return min(q_max, max(0.5, 1.0 - MIN_ABOVE / max(n, 1)))


def force_features(force_n: np.ndarray, pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-clip force statistics [K, 2]: log(std/mean) of the raw phase force [K, S] (N) and
    log MSE of the model's force prediction `pred` [K, S] against `target` [K, S] (both in the
    model's normalized units). NaN rows where the force is not known (NaN)."""
    f = np.asarray(force_n, dtype=float)
    mean = f.mean(axis=1)
    rel = f.std(axis=1) / np.where(np.abs(mean) > 1e-12, np.abs(mean), np.nan)
    mse = ((np.asarray(pred, dtype=float) - np.asarray(target, dtype=float)) ** 2).mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([np.log(rel), np.log(np.maximum(mse, 1e-12))], axis=1)
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out


def knn_index(
    ref: np.ndarray, query: np.ndarray, inv_cov: np.ndarray, k: int, self_ref: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Indices [Q, k] of the k nearest references (Mahalanobis) and their mean distance [Q];
    `self_ref`: the query is `ref` itself and each clip leaves itself out."""
    diff = query[:, None, :] - ref[None, :, :]  # Q K l
    d = np.sqrt(np.maximum(np.einsum("qki,ij,qkj->qk", diff, inv_cov, diff), 0.0))
    if self_ref:
        np.fill_diagonal(d, np.inf)
    k = min(k, len(ref) - (1 if self_ref else 0))
    if k < 1:
        raise GmvhError(None, "too few reference clips for the out-of-distribution score")
    idx = np.argsort(d, axis=1)[:, :k]
    return idx, np.take_along_axis(d, idx, axis=1).mean(axis=1)


def conformal_threshold(scores: np.ndarray, alpha: float) -> tuple[float, float]:
    """Split-conformal threshold of held-out scores [n] at false-alarm level `alpha`, and the
    bound it achieves (1 - r/(n+1), r the rank used; above alpha when n is too small)."""
    s = np.sort(np.asarray(scores, dtype=float))
    if len(s) == 0:
        raise GmvhError(None, "no held-out seen clips (val/test) to calibrate the OOD threshold")
    n = len(s)
    r = min(n, int(np.ceil((n + 1) * (1 - alpha))))
    return float(s[r - 1]), 1.0 - r / (n + 1)


@dataclass
class OodScore:
    """The calibrated OOD score (saved in calibration.json as `ood_score`)."""

    alpha: float  # false-alarm level asked for
    k: int  # neighbours in every part
    latent_unit: float  # median leave-one-out latent kNN distance of seen-train clips
    threshold_video: float  # conformal threshold of the video-alone score (scales from the
    # held-out clips alone; a clip's own threshold also counts the clip in its scales)
    bound_video: float  # false-alarm bound that threshold achieves
    n_heldout_video: int  # held-out seen clips it was calibrated on
    force_ref: list[list[float]] | None = None  # FORCE_FEATURES of seen-train clips with force
    force_ref_index: list[int] | None = None  # their rows in the calibration's ref_latents
    force_scale: list[float] | None = None  # std of their leave-one-out residuals [2]
    force_unit: float | None = None  # median leave-one-out force part of seen-train clips
    threshold_force: float | None = None  # conformal threshold of the score of all four parts
    bound_force: float | None = None  # false-alarm bound of that threshold
    n_heldout_force: int = 0  # held-out seen clips with force it was calibrated on
    motion_ref: list[list[float]] | None = None  # standardized motion stats of seen-train clips
    motion_mean: list[float] | None = None  # seen-train mean of each motion statistic [F]
    motion_std: list[float] | None = None  # seen-train std of each motion statistic [F]
    motion_unit: float | None = None  # median leave-one-out motion part of seen-train clips
    appearance_ref: list[list[float]] | None = None  # appearance stats of seen-train clips
    appearance_ref_index: list[int] | None = None  # their rows in the calibration's ref_latents
    appearance_scale: list[float] | None = None  # std of their leave-one-out residuals [A]
    appearance_unit: float | None = None  # median leave-one-out appearance part (seen-train)
    appearance_one_sided: bool = False  # only growth above the neighbours' counts (False in
    # files of version 4 and before, whose parts were fit two-sided)
    heldout_video: list[list[float | None]] | None = None  # [n, 3] latent, motion, appearance
    # parts of the held-out seen clips (None: not known), the sample of the video-alone score
    heldout_force: list[list[float | None]] | None = None  # [n_f, 4] the same and the force
    # part of the held-out clips with force, the sample of the video + force score
    scale_quantile: float = SCALE_QUANTILE  # the largest quantile that scales each part
    n_heldout_beds: int | None = None  # settled beds the held-out seen clips lie on (None:
    # not counted). The bound is per clip of these beds; clips of a new bed can be flagged more
    # often where beds differ more than the clips of one bed do.
    n_heldout_beds_force: int | None = None  # the settled beds of the held-out clips with
    # force (the video + force sample; None: not counted)
    version: int = 1  # OOD_SCORE_VERSION of the code that fit it (1: files without the field)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def heldout_parts(self, force: bool = False) -> np.ndarray:
        """The held-out seen clips' parts: [n, 3] latent, motion, appearance (video alone) or
        [n_f, 4] with the force part; NaN where not known."""
        rows = self.heldout_force if force else self.heldout_video
        if rows is None:
            raise GmvhError(None, f"this OOD score (version {self.version}) keeps no held-out "
                            "parts: calibrate again (`gmvh embed RUN`)")  # fmt: skip
        return np.array([[np.nan if v is None else v for v in r] for r in rows], dtype=float)


def _neighbour_part(
    ref_z: np.ndarray, ref_f: np.ndarray, z: np.ndarray, f: np.ndarray, inv: np.ndarray,
    k: int, scale: np.ndarray | None, self_ref: bool = False, one_sided: bool = False,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Residuals [Q, F] of features f (force or appearance) from the mean of the latent
    neighbours' features ref_f, and their scaled norm [Q] (NaN where f is NaN); `one_sided`:
    the norm of the residuals above 0 only."""
    idx, _ = knn_index(ref_z, z, inv, k, self_ref)
    res = f - ref_f[idx].mean(axis=1)
    s = np.ones(res.shape[1]) if scale is None else scale
    counted = np.maximum(res, 0.0) if one_sided else res  # NaN stays NaN
    return res, np.sqrt(((counted / s) ** 2).sum(axis=1))


def fit_motion(ref_m: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Standardization (mean, std [F]) of seen-train motion statistics [n, F] (NaN rows left
    out), their standardized rows [n', F] and the median leave-one-out kNN distance (unit)."""
    m = np.asarray(ref_m, dtype=float)
    m = m[np.isfinite(m).all(axis=1)]
    if len(m) <= k:
        raise GmvhError(None, f"{len(m)} seen-train clips with motion statistics are too few for "
                        f"the motion part (need more than k = {k})")  # fmt: skip
    mean, std = m.mean(axis=0), np.maximum(m.std(axis=0), 1e-9)
    z = (m - mean) / std
    _, loo = knn_index(z, z, np.eye(z.shape[1]), k, self_ref=True)
    return mean, std, z, float(max(np.median(loo), 1e-9))


def motion_part(o: OodScore, m: np.ndarray) -> np.ndarray:
    """Motion part [Q] of clips with motion statistics m [Q, F] (NaN rows: NaN; all NaN
    without a motion fit)."""
    m = np.asarray(m, dtype=float)
    out = np.full(len(m), np.nan)
    if o.motion_ref is None or o.motion_mean is None or o.motion_std is None or not o.motion_unit:
        return out
    ok = np.isfinite(m).all(axis=1)
    if ok.any():
        z = (m[ok] - np.asarray(o.motion_mean)) / np.asarray(o.motion_std)
        ref = np.asarray(o.motion_ref)
        _, d = knn_index(ref, z, np.eye(ref.shape[1]), o.k)
        out[ok] = d / o.motion_unit
    return out


def _fit_neighbour(
    ref_z: np.ndarray, ref_f: np.ndarray, inv: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """The fit of a latent-neighbour part (force or appearance) on seen-train clips: rows of
    ref_f [n, F] with known values, those values, the std of their leave-one-out residuals [F]
    and the median leave-one-out part (unit); None when k or fewer rows are known, or when
    their values do not vary from their neighbours' at all (e.g. no seen-train clip's bed
    opens a hole: a typical value of 0, so a part in its units would read 1e17, not a
    measure)."""
    ok = np.isfinite(ref_f).all(axis=1)
    if ok.sum() <= k:
        return None
    rz, rf = ref_z[ok], ref_f[ok]
    res, _ = _neighbour_part(rz, rf, rz, rf, inv, k, None, self_ref=True)
    if (res.std(axis=0) <= 1e-9).all():
        return None
    scale = np.maximum(res.std(axis=0), 1e-9)
    _, loo = _neighbour_part(rz, rf, rz, rf, inv, k, scale, self_ref=True)
    return np.flatnonzero(ok), rf, scale, _typical(loo)


def _typical(loo: np.ndarray) -> float:
    """The unit of a part: the median of its leave-one-out values, or where that is 0 (most
    seen-train clips and their neighbours read the same, e.g. no hole in most beds) the median
    of the positive ones: a part in units of 1e-9 read 2.1e9 in an estimate's printout. (The
    score divides each part by its held-out scale, so the unit changes no score or flag.)"""
    med = float(np.median(loo))
    if med > 1e-9:
        return med
    pos = loo[loo > 1e-9]
    return float(np.median(pos)) if len(pos) else 1.0


def appearance_part(o: OodScore, ref_z: np.ndarray, z: np.ndarray, a: np.ndarray,
                    inv: np.ndarray) -> np.ndarray:  # fmt: skip
    """Appearance part [Q] of clips with latents z [Q, l] and appearance statistics a [Q, A]
    (NaN rows: NaN; all NaN without an appearance fit); ref_z: the calibration's latents."""
    a = np.asarray(a, dtype=float)
    out = np.full(len(z), np.nan)
    if o.appearance_ref is None or not o.appearance_unit or o.appearance_scale is None:
        return out
    ok = np.isfinite(a).all(axis=1)
    if ok.any():
        rz = ref_z[np.asarray(o.appearance_ref_index, dtype=int)]
        _, part = _neighbour_part(rz, np.asarray(o.appearance_ref), z[ok], a[ok], inv, o.k,
                                  np.asarray(o.appearance_scale),
                                  one_sided=o.appearance_one_sided)  # fmt: skip
        out[ok] = part / o.appearance_unit
    return out


def _rows(a: np.ndarray) -> list[list[float | None]]:
    """Parts [n, P] as JSON rows (None: not known)."""
    return [[float(v) if np.isfinite(v) else None for v in row] for row in np.asarray(a)]


def scaled_scores(
    held: np.ndarray, parts: np.ndarray, q: float, alpha: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Scores [Q] of clips with parts [Q, P] (NaN: not known) against the held-out seen clips'
    parts [n, P], each clip's threshold [Q], its scales [Q, P] and the false-alarm bound. For
    each clip, every part is divided by its quantile scale_quantile(n, q) over the held-out
    clips and the clip;
    the score is the largest scaled part, the threshold the conformal quantile of the held-out
    clips' scores under the same scales. Parts known for no held-out clip are left out (NaN
    scale)."""
    held, parts = np.asarray(held, dtype=float), np.asarray(parts, dtype=float)
    use = np.isfinite(held).any(axis=0)
    h, p = held[:, use], parts[:, use]
    q = scale_quantile(len(held), q)
    score, thr, bound = np.empty(len(p)), np.empty(len(p)), math.nan
    scales = np.full(parts.shape, np.nan)
    for i, row in enumerate(p):
        scale = _scale(np.vstack([h, row[None]]), q)
        score[i] = np.nanmax(row / scale)
        thr[i], bound = conformal_threshold(np.nanmax(h / scale, axis=1), alpha)
        scales[i, use] = scale
    return score, thr, scales, bound


def leave_one_out_flags(o: OodScore, force: bool = False) -> np.ndarray:
    """Whether each held-out seen clip [n] is flagged by a score whose scales and threshold
    come from the OTHER held-out clips: the false-alarm rate a new clip of a seen material
    meets. Scored against the sample it belongs to, a clip is part of its own threshold, and
    with fewer than 1/alpha clips that threshold is their largest score: 0 by construction."""
    held = o.heldout_parts(force)
    flags = np.zeros(len(held), dtype=bool)
    if len(held) < 2:
        return flags[:0]
    for i in range(len(held)):
        score, thr, _, _ = scaled_scores(np.delete(held, i, axis=0), held[i : i + 1],
                                         o.scale_quantile, o.alpha)  # fmt: skip
        flags[i] = score[0] > thr[0]
    return flags


def loo_false_alarms(o: OodScore | None) -> dict[str, Any] | None:
    """Leave-one-out false alarms on the held-out seen clips, video alone and (where they have
    force) video + force: {"video": [flagged, n], "video_force": [flagged, n]}."""
    if o is None or o.heldout_video is None:
        return None
    out: dict[str, Any] = {}
    for key, force in (("video", False), ("video_force", True)):
        if force and not o.heldout_force:
            continue
        f = leave_one_out_flags(o, force)
        out[key] = [int(f.sum()), len(f)]
    return out


def _heldout_threshold(held: np.ndarray, q: float, alpha: float) -> tuple[float, float]:
    """The conformal threshold with scales from the held-out clips alone (for reports)."""
    use = np.isfinite(held).any(axis=0)
    h = held[:, use]
    scale = _scale(h, scale_quantile(len(held), q))
    return conformal_threshold(np.nanmax(h / scale, axis=1), alpha)


def _scale(sample: np.ndarray, q: float) -> np.ndarray:
    """Each part's (column's) quantile q over `sample`, NaN left out; where that is 0 (a
    one-sided part that most of the sample does not show), the median of its positive values
    (1 without any), so that one clip's part cannot be divided by nothing. Either way a
    symmetric function of the sample, as full conformal needs."""
    scale = np.nanquantile(sample, q, axis=0)
    for j in np.flatnonzero(np.isfinite(scale) & (scale <= 1e-9)):
        col = sample[:, j]
        pos = col[np.isfinite(col) & (col > 1e-9)]
        scale[j] = float(np.median(pos)) if len(pos) else 1.0
    return scale


def fit_ood_score(
    ref_z: np.ndarray, held_z: np.ndarray, inv: np.ndarray, k: int, alpha: float,
    ref_f: np.ndarray | None = None, held_f: np.ndarray | None = None,
    ref_m: np.ndarray | None = None, held_m: np.ndarray | None = None,
    ref_a: np.ndarray | None = None, held_a: np.ndarray | None = None,
    q_max: float = SCALE_QUANTILE,
) -> OodScore:  # fmt: skip
    """Fit the units on seen-train clips (leave-one-out) and keep the parts of the held-out
    seen clips, the sample of the thresholds (latents [n, l], force features [n, 2], motion
    statistics [n, F] and appearance statistics [n, A], each or None). A part whose seen-train
    clips are too few (k or fewer with known values) is left out."""
    _, lat_loo = knn_index(ref_z, ref_z, inv, k, self_ref=True)
    unit = float(max(np.median(lat_loo), 1e-9))
    _, held_lat = knn_index(ref_z, held_z, inv, k)
    if not 0.5 <= q_max <= 1.0:
        raise GmvhError(None, f"OOD scale quantile {q_max} is not in [0.5, 1]")
    out = OodScore(alpha, k, unit, math.nan, math.nan, len(held_z), version=OOD_SCORE_VERSION,
                   scale_quantile=q_max)  # fmt: skip
    nan = np.full(len(held_z), np.nan)
    held_mot, held_app = nan, nan
    if ref_m is not None and held_m is not None and np.isfinite(ref_m).all(axis=1).sum() > k:
        mean, std, mz, out.motion_unit = fit_motion(ref_m, k)
        out.motion_ref, out.motion_mean, out.motion_std = mz.tolist(), mean.tolist(), std.tolist()
        held_mot = motion_part(out, held_m)
    fit_a = None if ref_a is None or held_a is None else _fit_neighbour(ref_z, ref_a, inv, k)
    if fit_a is not None and held_a is not None:
        idx, ra, scale, out.appearance_unit = fit_a
        out.appearance_one_sided = True
        out.appearance_ref, out.appearance_scale = ra.tolist(), scale.tolist()
        out.appearance_ref_index = idx.tolist()
        held_app = appearance_part(out, ref_z, held_z, held_a, inv)
    held_video = np.stack([held_lat / unit, held_mot, held_app], axis=1)
    out.heldout_video = _rows(held_video)
    out.threshold_video, out.bound_video = _heldout_threshold(held_video, q_max, alpha)
    fit_f = None if ref_f is None or held_f is None else _fit_neighbour(ref_z, ref_f, inv, k)
    if fit_f is None or held_f is None:
        return out
    ok_h = np.isfinite(held_f).all(axis=1)
    if ok_h.sum() == 0:
        return out
    idx, rf, scale, out.force_unit = fit_f
    out.force_ref, out.force_scale, out.force_ref_index = rf.tolist(), scale.tolist(), idx.tolist()
    _, held_force = _neighbour_part(ref_z[idx], rf, held_z[ok_h], held_f[ok_h], inv, k, scale)
    held_all = np.column_stack([held_video[ok_h], held_force / out.force_unit])
    out.heldout_force = _rows(held_all)
    out.threshold_force, out.bound_force = _heldout_threshold(held_all, q_max, alpha)
    out.n_heldout_force = int(ok_h.sum())
    return out


@dataclass
class OodResult:
    """The OOD score of Q clips."""

    latent: np.ndarray  # [Q] latent part (units of the seen-train typical value)
    force: np.ndarray  # [Q] force part, NaN where the clip has no force (or no force model)
    motion: np.ndarray  # [Q] motion part, NaN where not known (no statistics or no motion fit)
    appearance: np.ndarray  # [Q] appearance part, NaN where not known (no plain backdrop or fit)
    score: np.ndarray  # [Q] max of the known parts, each over its held-out scale
    threshold: np.ndarray  # [Q] the threshold that applies (video alone or video + force)
    bound: np.ndarray  # [Q] its false-alarm bound on held-out seen clips
    scales: np.ndarray  # [Q, 4] each part's scale in the score (latent, motion, appearance,
    # force; NaN where the part is not in it): score = max(part / scale)

    @property
    def flag(self) -> np.ndarray:
        return np.asarray(self.score > self.threshold)

    @property
    def scaled(self) -> np.ndarray:
        """[Q, 4] each part over its scale (NaN where it is not in the score)."""
        return (
            np.column_stack([self.latent, self.motion, self.appearance, self.force]) / self.scales
        )


def ood_scores(
    o: OodScore, ref_z: np.ndarray, z: np.ndarray, inv: np.ndarray, f: np.ndarray | None = None,
    m: np.ndarray | None = None, a: np.ndarray | None = None,
) -> OodResult:  # fmt: skip
    """Score clips with latents z [Q, l] (normalized), force features f [Q, 2], motion
    statistics m [Q, F] and appearance statistics a [Q, A] (each or None)."""
    _, dist = knn_index(ref_z, z, inv, o.k)
    lat = dist / o.latent_unit
    force = np.full(len(z), np.nan)
    has_f = np.zeros(len(z), dtype=bool)
    if f is not None and o.force_ref is not None and o.force_unit and o.force_scale:
        has_f = np.isfinite(f).all(axis=1)
        if has_f.any():
            rz = ref_z[np.asarray(o.force_ref_index, dtype=int)]
            _, part = _neighbour_part(rz, np.asarray(o.force_ref), z[has_f], f[has_f], inv,
                                      o.k, np.asarray(o.force_scale))  # fmt: skip
            force[has_f] = part / o.force_unit
    motion = np.full(len(z), np.nan) if m is None else motion_part(o, m)
    appear = np.full(len(z), np.nan) if a is None else appearance_part(o, ref_z, z, a, inv)
    parts = np.stack([lat, motion, appear], axis=1)
    scales = np.full((len(z), 4), np.nan)
    score, thr, scales[:, :3], b = scaled_scores(o.heldout_parts(), parts, o.scale_quantile,
                                                 o.alpha)  # fmt: skip
    bound = np.full(len(z), b)
    if has_f.any():  # a force part is fit only with held-out clips with force
        fp = np.column_stack([parts, force])[has_f]
        sf, tf, sc, bf = scaled_scores(o.heldout_parts(force=True), fp, o.scale_quantile, o.alpha)
        score[has_f], thr[has_f], bound[has_f], scales[has_f] = sf, tf, bf, sc
    scales[~np.isfinite(np.column_stack([parts, force]))] = np.nan
    return OodResult(lat, force, motion, appear, score, thr, bound, scales)
