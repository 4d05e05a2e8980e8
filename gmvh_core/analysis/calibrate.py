"""Calibration of latent -> relative size/density on the seen materials, with bootstrap.

Everything here is fit ONLY on seen-material clips: a ridge regression from the normalized
latent to the known size (log mm from the catalog, or the class ordinal 0/1/2 from class marks),
the same for density (video alone; expected weak, see FINDINGS), the pooled within-material
covariance (the latent noise of one clip), the OOD threshold and, when forces are known, the
force law log(F / (g H^2)) = log c + log rho + beta log d (and its latent and tracks forms; the
form `gmvh estimate` uses is the one with the smallest leave-one-seen-material-out error).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.analysis.ood import OOD_SCORE_VERSION, OodScore, fit_ood_score, heldout_distances
from gmvh_core.analysis.stats import material_means, pooled_within_cov, ridge_fit, ridge_predict
from gmvh_core.errors import GmvhError
from gmvh_core.fields import check_fields, finite_number, nan_for_null, nan_for_null_fields, of_kind
from gmvh_core.io import atomic_write_json, read_json

log = logging.getLogger(__name__)

G = 9.81
CALIBRATION_NAME = "calibration.json"
FORCE_KEYS = ("force_n", "depth_m", "size_mm", "density")


def _checkpoint_of(run_dir: str | Path) -> Path | None:
    """The checkpoint `learn.run.load_run` loads (best.pt, else last.pt); None without one."""
    for name in ("best.pt", "last.pt"):
        path = Path(run_dir) / "checkpoints" / name
        if path.is_file():
            return path
    return None


def model_id(run_dir: str | Path) -> str | None:
    """The identity of the model a run's results are made from: a SHA-1 (16 hex digits) of the
    weights, architecture, force scale and classes of the checkpoint `learn.run.load_run` loads
    (not of the file, which holds times and paths: two runs of one seed have one id, and a
    resume that trains nothing keeps it); None without one, or an unreadable one (whose
    reader says so)."""
    import hashlib

    from gmvh_core.learn.train import read_checkpoint

    path = _checkpoint_of(run_dir)
    if path is None:
        return None
    try:
        blob = read_checkpoint(path)
    except GmvhError:
        return None
    h = hashlib.sha1()
    weights = blob.get("model")
    for key, tensor in sorted(weights.items()) if isinstance(weights, dict) else []:
        t = tensor.detach().cpu().contiguous()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes() if t.numel() else b"")
    rest = {k: blob.get(k) for k in ("arch", "norm", "classes")}
    h.update(json.dumps(rest, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def made_from(run_dir: str | Path, recorded: str, current: str | None = None) -> bool:
    """Whether a result that recorded `recorded` (a `model_id`) was made from the run's
    checkpoint now (`current`: its `model_id`, when the caller has it); results of gmvh
    before 2026-12-22 recorded the SHA-1 of its file."""
    import hashlib

    if recorded == (current if current is not None else model_id(run_dir)):
        return True
    path = _checkpoint_of(run_dir)
    return path is not None and recorded == hashlib.sha1(path.read_bytes()).hexdigest()[:16]


@dataclass
class CalibrationConfig:
    """How the calibration is fit."""

    ridge: float = 1e-2  # ridge penalty per clip of the latent -> property regression
    knn: int = 5  # neighbours in the OOD distance
    ood_quantile: float = 0.99  # the OOD threshold is this quantile of held-out distances
    ood_mode: str = "materials"  # held-out sample: "materials" (leave one out) or "clips"
    ood_alpha: float = 0.05  # false-alarm level of the calibrated OOD score (held-out seen)
    ood_scale_quantile: float = 0.75  # each part of that score over (at most) this
    # quantile of it over held-out seen clips (ood.scale_quantile)
    min_materials: int = 2  # fewest seen materials with a known value to fit a regression
    min_alive: float = 0.1  # a clip with fewer alive track entries is "tracking failed" (OOD)
    # density from force: "size" (beta log d), "latent" (ridge on z), "tracks" (ridge on the
    # tracks' principal components, trackpca.py) or "auto": the form with the smallest
    # leave-one-seen-material-out error of log density (ForceLaw.cv_rmse)
    force_form: str = "auto"


@dataclass
class ForceLaw:
    """log(F / (g H^2)) = log_c + log(rho) + beta * log(d_mm), fit on seen clips.

    With `latent_weights`, the per-unit-density force is predicted from the clip's latent
    instead (log(F / (g H^2 rho)) = ridge(z)): the latent carries size, friction and shape,
    which change the force at equal density; density = measured / predicted-per-unit-density.
    With `track_weights`, the same from the principal components of the clip's tracks.
    `cv_rmse` holds each form's leave-one-seen-material-out RMSE of the held-out material's
    mean log density; form "auto" resolves to the smallest when the calibration is built.
    """

    log_c: float  # log of the shape constant (F in N, H in m, rho in kg/m^3)
    beta: float  # exponent of size (0: force independent of size)
    rmse: float  # residual of the fit (log units)
    n_clips: int  # clips it was fit on
    latent_weights: list[float] | None = None  # ridge weights of log(F/(g H^2 rho)) on z
    latent_rmse: float | None = None  # residual of the latent fit (log units)
    form: str = "size"  # which form `gmvh estimate` uses: "size", "latent" or "tracks"
    track_weights: list[float] | None = None  # ridge weights of log(F/(g H^2 rho)) on the
    # tracks' principal components
    track_rmse: float | None = None  # residual of the tracks fit (log units)
    cv_rmse: dict[str, float] | None = None  # form -> leave-one-seen-material-out RMSE


@dataclass
class Calibration:
    """Everything `gmvh estimate` needs besides the model (saved as RUN/calibration.json)."""

    latent_mean: list[float]  # raw latent mean of the seen-train clips
    latent_std: list[float]  # raw latent std of the seen-train clips
    ref_latents: list[list[float]]  # normalized latents of the seen-train clips [K, l]
    ref_materials: list[str]  # material of each reference clip [K]
    size_known: dict[str, float]  # seen material -> known size target
    size_kind: str  # "log_mm" (catalog) or "class" (ordinal 0..2 from marks)
    density_known: dict[str, float]  # seen material -> known density target
    density_kind: str  # "log_kg_m3" or "class"
    size_weights: list[float] | None  # ridge weights (last = intercept) or None
    density_weights: list[float] | None  # ridge weights from video alone, or None
    within_cov: list[list[float]]  # pooled within-material latent covariance [l, l]
    ood_threshold: float  # OOD when the kNN distance exceeds this
    ood_thresholds: dict[str, float]  # threshold for each OOD mode, for comparison
    material_means: dict[str, list[float]]  # every embedded material -> mean normalized latent
    material_split: dict[str, str]  # every embedded material -> "seen" | "unseen" | "external"
    force_law: ForceLaw | None = None  # density from force, or None when forces are unknown
    ref_forces: dict[str, list[float]] | None = None  # ClipForces fields of the reference clips
    config: dict[str, Any] = field(default_factory=dict)  # the CalibrationConfig used
    ood_score: OodScore | None = None  # the calibrated OOD score (ood.py); None in old files
    ref_track_pcs: list[list[float]] | None = None  # tracks' principal components of the
    # seen-train clips [K, P] (trackpca.py), for the force law's tracks form
    provenance: dict[str, Any] = field(default_factory=dict)  # the code and command that
    # saved it (provenance.provenance); empty in older files
    model: str = ""  # the run's checkpoint it was made from (model_id); empty in older files

    def normalize(self, raw: np.ndarray) -> np.ndarray:
        """Raw latents [..., l] (TrainedRun.encode's) in the calibration's units."""
        raw = np.asarray(raw)
        if raw.ndim == 0 or raw.shape[-1] != len(self.latent_mean):
            raise GmvhError(None, f"a latent of shape {raw.shape} for a calibration of "
                            f"{len(self.latent_mean)} dimensions: give the run's raw latents "
                            "[..., l]")  # fmt: skip
        return (raw - np.asarray(self.latent_mean)) / np.asarray(self.latent_std)

    def save(self, path: str | Path) -> Path:
        from gmvh_core.provenance import provenance

        self.provenance = provenance()
        self.model = model_id(Path(path).parent) or ""
        return atomic_write_json(path, asdict(self))

    def stale(self, run_dir: str | Path | None = None) -> str | None:
        """Why an older gmvh's calibration, or one made from an earlier checkpoint of the run
        in `run_dir` (trained further since: `gmvh train --resume`), must be made again (None:
        it is current)."""
        if run_dir is not None and self.model and not made_from(run_dir, self.model):
            return "was made from an earlier checkpoint of this run (it was trained since)"
        if self.ood_score is None or self.ood_score.version < OOD_SCORE_VERSION:
            return f"predates the OOD score's version {OOD_SCORE_VERSION}"
        if self.force_law is not None and self.force_law.cv_rmse is None:
            return "predates the force law's tracks form"
        if self.force_law is not None and self.ref_forces is None:  # (under class density
            # marks the force's density was then placed on the class scale, unflagged)
            return "predates the seen clips' forces kept beside its force law"
        return None

    def settings(self) -> CalibrationConfig:
        """The CalibrationConfig it was made with (settings this gmvh no longer has are left
        out; newer ones take their defaults)."""
        names = {f.name for f in fields(CalibrationConfig)}
        return CalibrationConfig(**{k: v for k, v in self.config.items() if k in names})

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        d = read_json(path)
        if not isinstance(d, dict):
            raise GmvhError(path, "not a calibration file (not a JSON object)")
        # (an unknown number is null in the file: NaN here)
        law = nan_for_null_fields(ForceLaw, d.pop("force_law", None))
        score = nan_for_null_fields(OodScore, d.pop("ood_score", None))
        known = {f.name for f in fields(OodScore)}
        if isinstance(score, dict) and set(score) - known:  # another gmvh's: made again
            log.info("%s: an OOD score of another gmvh version; it is fit again", path)
            score = None
        what, fix = "a calibration file", "run `gmvh embed RUN` to make the calibration again"
        # (the latent's own arrays must be finite; the force records, force law and OOD score
        # hold NaN where a value is not known: a clip without force, a material without size)
        check_fields(cls, d, path, what, fix, skip={"force_law", "ood_score", "ref_forces"})
        forces = d["ref_forces"] = nan_for_null(d.get("ref_forces"), "dict[str, list[float]]")
        if forces is not None and not of_kind(forces, "dict[str, list[float]]", finite=False):
            raise GmvhError(
                path, f"ref_forces is not a dict[str, list[float]] (a hand edit?): {fix}"
            )
        if law is not None:
            check_fields(ForceLaw, law, path, what, fix, "force_law.", finite=False)
        if score is not None:
            check_fields(OodScore, score, path, what, fix, "ood_score.", finite=False)
        cal = cls(**d, force_law=ForceLaw(**law) if law else None,
                  ood_score=OodScore(**score) if score else None)  # fmt: skip
        cal.check_shapes(path)
        check_values(cal, path)
        return cal

    def check_shapes(self, path: str | Path) -> None:
        """GmvhError unless the arrays fit each other (a hand edit, another run's file)."""
        # the latent size most arrays say (one cut array was blamed on the others, latent_mean's
        # length taken as the truth)
        says = [
            len(self.latent_mean),
            len(self.latent_std),
            len(self.within_cov),
            *(len(r) for r in self.ref_latents),
            *(len(v) for v in self.material_means.values()),
            *(len(w) - 1 for w in (self.size_weights, self.density_weights) if w is not None),
        ]
        dim, k = max(says, key=lambda n: (says.count(n), n)), len(self.ref_latents)
        problems = []
        for name in ("latent_mean", "latent_std"):
            if len(getattr(self, name)) != dim or dim < 2:
                problems.append(f"{name} must be {max(dim, 2)} numbers")
        if any(v <= 0 for v in self.latent_std):
            problems.append("latent_std must be positive")
        if any(len(r) != dim for r in self.ref_latents) or len(self.ref_materials) != k:
            problems.append(f"ref_latents must be {k} rows of {dim} and ref_materials {k} names")
        if len(self.within_cov) != dim or any(len(r) != dim for r in self.within_cov):
            problems.append(f"within_cov must be {dim} x {dim}")
        for name in ("size_weights", "density_weights"):
            w = getattr(self, name)
            if w is not None and len(w) != dim + 1:
                problems.append(f"{name} must be {dim + 1} numbers")
        if any(len(v) != dim for v in self.material_means.values()):
            problems.append(f"material_means must be {dim} numbers each")
        if self.ref_track_pcs is not None and len(self.ref_track_pcs) != k:
            problems.append(f"ref_track_pcs must be {k} rows")
        if problems:
            raise GmvhError(path, f"not a calibration of this shape ({'; '.join(problems)}): "
                            "run `gmvh embed RUN` to make it again")  # fmt: skip


MAX_LATENT = 1e6  # normalized latents (in seen-train std units) are at most this in size
MAX_PREDICTION_SPANS = 20.0  # a ridge's prediction for its own training clips stays within
# this many spans of the known values (at least one unit) of their mean


def check_values(cal: Calibration, path: str | Path) -> None:
    """GmvhError unless the numbers can be what `gmvh embed` writes (a hand edit: weights of
    1000 overflowed exp() in a traceback; a within_cov of -I gave NaN distances and numpy's
    warnings): a covariance that is one, normalized latents of a sane size, and ridge weights
    whose predictions for the calibration's own clips lie near the known values."""
    fix = "run `gmvh embed RUN` to make it again"
    cov = np.asarray(cal.within_cov, dtype=float)
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12) or np.linalg.eigvalsh(cov).min() <= 0:
        raise GmvhError(path, "within_cov is not a covariance (symmetric, positive definite; a "
                        f"hand edit?): {fix}")  # fmt: skip
    ref = np.asarray(cal.ref_latents, dtype=float)
    for name, arr in (("ref_latents", ref), ("material_means", list(cal.material_means.values()))):
        if len(arr) and float(np.abs(np.asarray(arr, dtype=float)).max()) > MAX_LATENT:
            raise GmvhError(path, f"{name} holds a latent over {MAX_LATENT:g} in size (they are "
                            f"normalized: a hand edit?): {fix}")  # fmt: skip
    for which, known in (("size", cal.size_known), ("density", cal.density_known)):
        vals = np.asarray([v for v in known.values() if finite_number(v)], dtype=float)
        if getattr(cal, f"{which}_weights") is None or not len(vals) or not len(ref):
            continue
        with np.errstate(all="ignore"):
            pred = predict(cal, which, ref)
        reach = MAX_PREDICTION_SPANS * max(float(vals.max() - vals.min()), 1.0)
        if not (np.isfinite(pred).all() and (np.abs(pred - vals.mean()) <= reach).all()):
            raise GmvhError(path, f"{which}_weights predict values far from every known {which} "
                            f"for the calibration's own clips (a hand edit?): {fix}")  # fmt: skip


def latent_norm(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (floored) of raw latents [K, l]."""
    if len(raw) < 2:
        raise GmvhError(None, f"need at least 2 clips to normalize latents, got {len(raw)}")
    std = raw.std(axis=0)
    return raw.mean(axis=0), np.where(std > 1e-8, std, 1.0)


SAME = 1e-6  # latents closer than this, relative to their size, are one point (float32 noise)


def check_latent_spread(
    raw: np.ndarray, where: Path | str | None, materials: list[str] | None = None
) -> None:
    """GmvhError when a run's seen-train latents [K, l] are all one point (a collapsed
    encoder: every clip read "in distribution" at distance 0 of a threshold 0), or (given
    their `materials`) when every material's clips share one latent (copies of one clip: the
    spread within a material, which distances, intervals and the OOD threshold are measured
    in, is 0; its covariance read 1e-15 and distances 1e7, without a word). For the run's own
    calibration only: a control whose latent is constant (a visibility mask of tracks that
    lose no point) scores n/a, as before."""
    raw = np.asarray(raw, dtype=np.float64)  # (float32 copies of one value read a std of 1.5e-8)
    tol = SAME * max(float(np.abs(raw).max(initial=0.0)), 1.0)
    if len(raw) >= 2 and not (np.ptp(raw, axis=0) > tol).any():
        raise GmvhError(where, f"the latent is the same for all {len(raw)} seen-train clips (a "
                        "collapsed encoder, or tracks that do not differ): nothing to "
                        "calibrate on")  # fmt: skip
    if materials is None or len(set(materials)) == len(materials):
        return
    mats = np.asarray(materials)
    resid = np.concatenate([raw[mats == m] - raw[mats == m].mean(axis=0) for m in set(materials)])
    if not np.abs(resid).max() > tol:
        raise GmvhError(where, "the training clips of every seen material have the same latent "
                        "(copies of one clip?): the spread within a material, which distances, "
                        "intervals and the OOD threshold are measured in, is 0; use clips "
                        "recorded apart")  # fmt: skip


def fit_property(
    z: np.ndarray, materials: list[str], known: dict[str, float], cfg: CalibrationConfig
) -> np.ndarray | None:
    """Ridge weights from latent [K, l] to the known value of each clip's material (or None)."""
    mask = np.array([m in known for m in materials])
    have = {m for m in materials if m in known}
    if len(have) < cfg.min_materials or len({known[m] for m in have}) < 2:
        return None
    y = np.array([known[m] for m, ok in zip(materials, mask, strict=True) if ok])
    return ridge_fit(z[mask], y, cfg.ridge)


FORCE_FORMS = ("size", "latent", "tracks")


def fit_force_law(
    force_n: np.ndarray,
    depth_m: np.ndarray,
    size_mm: np.ndarray,
    density: np.ndarray,
    z: np.ndarray | None = None,
    ridge: float = 1e-2,
    pcs: np.ndarray | None = None,
) -> ForceLaw | None:
    """Least squares of log(F / (g H^2 rho)) on log d over clips (arrays [K]); and ridge fits
    on the latents z [K, l] and on the tracks' principal components pcs [K, P] when given."""
    law = _fit_size_law(force_n, depth_m, size_mm, density)
    if law is None:
        return law
    ok = (force_n > 0) & (depth_m > 0) & (density > 0)
    y = np.log(force_n[ok] / (G * depth_m[ok] ** 2 * density[ok]))
    for feats, name in ((z, "latent"), (pcs, "track")):
        if feats is None:
            continue
        w = ridge_fit(feats[ok], y, ridge)
        setattr(law, f"{name}_weights", w.tolist())
        resid = y - ridge_predict(w, feats[ok])
        setattr(law, f"{name}_rmse", float(np.sqrt(np.mean(resid**2))))
    return law


def law_log_density(
    law: ForceLaw,
    form: str,
    force_n: np.ndarray,
    depth_m: np.ndarray,
    log_size: np.ndarray | None = None,
    z: np.ndarray | None = None,
    pcs: np.ndarray | None = None,
) -> np.ndarray:
    """log density of clips [K] from their force and the law's `form` (NaN where it cannot)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        level = np.log(force_n / (G * depth_m**2))
    level = np.where((force_n > 0) & (depth_m > 0), level, math.nan)
    if form == "latent" and law.latent_weights is not None and z is not None:
        return level - ridge_predict(np.asarray(law.latent_weights), z)
    if form == "tracks" and law.track_weights is not None and pcs is not None:
        return level - ridge_predict(np.asarray(law.track_weights), pcs)
    if form == "size" and log_size is not None:
        return level - law.log_c - law.beta * log_size
    return np.full(len(level), math.nan)


def cross_validate_law(
    forces: ClipForces,
    materials: list[str],
    ridge: float,
    log_size: np.ndarray | None,
    z: np.ndarray | None,
    pcs: np.ndarray | None,
    size_known: dict[str, float] | None = None,
    cfg: CalibrationConfig | None = None,
) -> dict[str, float]:
    """Each form's leave-one-material-out RMSE of the held-out material's mean log density
    (seen clips only; the size form uses the video size estimate `log_size` [K] of each clip,
    as `gmvh estimate` does). Forms without their inputs are left out. The latents and the
    tracks' components are fit once on all seen materials; the force law is refit per fold,
    and so is the size regression behind the size form when `size_known` and `cfg` are given
    (from the latents z), so that the held-out material's size plays no part in its fold.
    Only materials with a usable force (force and depth > 0 on some clip) are folds."""
    mats = np.asarray(materials)
    f, h, d, rho = (np.asarray(getattr(forces, k), dtype=float) for k in FORCE_KEYS)
    usable = (f > 0) & (h > 0) & (rho > 0)  # (NaN compares False)
    names = sorted({m for m, ok in zip(materials, usable, strict=True) if ok})
    have = {"size": log_size, "latent": z, "tracks": pcs}
    errs: dict[str, list[float]] = {k: [] for k, v in have.items() if v is not None}
    if len(names) < 3:
        return {}
    for name in names:
        out, held = mats != name, mats == name
        law = fit_force_law(f[out], h[out], d[out], rho[out],
                            None if z is None else z[out], ridge,
                            None if pcs is None else pcs[out])  # fmt: skip
        if law is None:
            return {}
        truth = math.log(float(np.mean(rho[held])))
        fold_size = log_size
        if log_size is not None and z is not None and size_known is not None and cfg:
            w = fit_property(z[out], list(mats[out]), size_known, cfg)
            fold_size = None if w is None else ridge_predict(w, z)
        for form in errs:
            if form == "size" and fold_size is None:
                continue  # too few other materials of known size for this fold
            est = law_log_density(law, form, f[held], h[held],
                                  None if fold_size is None else fold_size[held],
                                  None if z is None else z[held],
                                  None if pcs is None else pcs[held])  # fmt: skip
            est = est[np.isfinite(est)]
            if len(est):
                errs[form].append(float(est.mean()) - truth)
    full = {k: v for k, v in errs.items() if len(v) == len(names)}
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in full.items()}


def choose_form(law: ForceLaw, wanted: str) -> str:
    """The form `gmvh estimate` uses: `wanted`, or for "auto" the smallest cross-validated error."""
    if wanted != "auto":
        if wanted not in FORCE_FORMS:
            known = ", ".join(("auto", *FORCE_FORMS))
            raise GmvhError(None, f"unknown force form {wanted!r} (known: {known})")
        return wanted
    cv = {k: v for k, v in (law.cv_rmse or {}).items() if math.isfinite(v)}
    return min(cv, key=lambda k: cv[k]) if cv else "size"


def _fit_size_law(
    force_n: np.ndarray, depth_m: np.ndarray, size_mm: np.ndarray, density: np.ndarray
) -> ForceLaw | None:
    ok = (force_n > 0) & (depth_m > 0) & (size_mm > 0) & (density > 0)
    if ok.sum() < 2:
        return None
    y = np.log(force_n[ok] / (G * depth_m[ok] ** 2 * density[ok]))
    x = np.log(size_mm[ok])
    if np.ptp(x) > 0:
        a = np.stack([np.ones_like(x), x], axis=1)
        (log_c, beta), *_ = np.linalg.lstsq(a, y, rcond=None)
    else:
        log_c, beta = float(y.mean()), 0.0
    rmse = float(np.sqrt(np.mean((y - log_c - beta * x) ** 2)))
    return ForceLaw(float(log_c), float(beta), rmse, int(ok.sum()))


@dataclass
class ClipForces:
    """Force level of each embedded clip, for the force law (NaN where unknown)."""

    force_n: np.ndarray  # [K] mean resultant force over the constant-velocity phase (N)
    depth_m: np.ndarray  # [K] probe depth (m)
    size_mm: np.ndarray  # [K] true size of the clip's material (catalog), NaN if unknown
    density: np.ndarray  # [K] true density of the clip's material (kg/m^3), NaN if unknown


def build_calibration(
    raw: np.ndarray,
    materials: list[str],
    splits: list[str],
    size: tuple[dict[str, float], str],
    density: tuple[dict[str, float], str],
    cfg: CalibrationConfig,
    forces: ClipForces | None = None,
    force_feats: np.ndarray | None = None,
    motion_feats: np.ndarray | None = None,
    track_pcs: np.ndarray | None = None,
    appearance_feats: np.ndarray | None = None,
) -> Calibration:
    """Fit the calibration on the seen clips (split train / val / test) of an embedding.

    `size` and `density` are (known values by material, kind); values of materials that are
    not seen are dropped here, so no unseen property ever enters the fit. `force_feats`
    [K, 2] (ood.force_features, NaN rows without force) enable the force part of the OOD score,
    `motion_feats` [K, F] (motion.motion_features of the tracks) its motion part,
    `appearance_feats` [K, A] (appearance.track_appearance, NaN rows where not known) its
    appearance part, `track_pcs` [K, P] (trackpca.py) the force law's tracks form.
    """
    split_arr = np.asarray(splits)
    train = split_arr == "train"
    held = np.isin(split_arr, ("val", "test"))
    if train.sum() < 2:
        raise GmvhError(None, f"need at least 2 seen-train clips to calibrate, got {train.sum()}")
    mean, std = latent_norm(raw[train])
    z = (raw - mean) / std
    mats_train = [m for m, t in zip(materials, train, strict=True) if t]
    seen = set(mats_train)
    size_known = {m: v for m, v in size[0].items() if m in seen}
    dens_known = {m: v for m, v in density[0].items() if m in seen}
    if len(seen) < 2:
        raise GmvhError(None, f"need at least 2 seen materials to calibrate, got {sorted(seen)}")
    if len(mats_train) == len(seen):  # the spread within a material is then unknown
        raise GmvhError(
            None,
            f"every seen material has 1 training clip ({len(seen)} materials): calibration "
            "needs 2 or more of some material to measure the spread within a material "
            "(distances, intervals and the OOD threshold rest on it); use more clips",
        )
    dof = len(mats_train) - len(seen)
    if dof < 2 * z.shape[1]:  # (l 20 over 5 degrees of freedom: distances 20 times as large)
        log.warning("the spread within a material rests on %d degrees of freedom (%d training "
                    "clips of %d seen materials) for a latent of %d: the covariance distances, "
                    "intervals and the OOD threshold are measured in is poorly known; use more "
                    "clips, or a smaller latent", dof, len(mats_train), len(seen),
                    z.shape[1])  # fmt: skip
    cov = pooled_within_cov(z[train], mats_train)
    thresholds = _ood_thresholds(z[train], mats_train, z[held], np.linalg.inv(cov), cfg)
    score = _fit_score(z, train, held, cov, cfg, force_feats, motion_feats, appearance_feats)
    names, means = material_means(z, materials)
    split_of = {m: _material_split(m, materials, splits) for m in names}
    size_w = fit_property(z[train], mats_train, size_known, cfg)
    dens_w = fit_property(z[train], mats_train, dens_known, cfg)
    pcs = None if track_pcs is None else np.asarray(track_pcs, dtype=float)[train]
    law, ref_forces = None, None
    if forces is not None:
        train_forces = ClipForces(*(np.asarray(getattr(forces, k))[train] for k in FORCE_KEYS))
        ref_forces = {k: getattr(train_forces, k).tolist() for k in FORCE_KEYS}
        log_size = None
        if size_w is not None and size[1] == "log_mm":
            log_size = ridge_predict(size_w, z[train])
        law = _fit_law(train_forces, z[train], mats_train, log_size, pcs, cfg, size_known)
    return Calibration(
        latent_mean=mean.tolist(),
        latent_std=std.tolist(),
        ref_latents=z[train].tolist(),
        ref_materials=mats_train,
        size_known=size_known,
        size_kind=size[1],
        density_known=dens_known,
        density_kind=density[1],
        size_weights=None if size_w is None else size_w.tolist(),
        density_weights=None if dens_w is None else dens_w.tolist(),
        within_cov=cov.tolist(),
        ood_threshold=thresholds[cfg.ood_mode],
        ood_thresholds=thresholds,
        material_means={n: m.tolist() for n, m in zip(names, means, strict=True)},
        material_split=split_of,
        force_law=law,
        ref_forces=ref_forces,
        config=asdict(cfg),
        ood_score=score,
        ref_track_pcs=None if pcs is None else pcs.tolist(),
    )


def _fit_law(
    train: ClipForces, z: np.ndarray, mats: list[str], log_size: np.ndarray | None,
    pcs: np.ndarray | None, cfg: CalibrationConfig, size_known: dict[str, float] | None = None,
) -> ForceLaw | None:  # fmt: skip
    """The force law on the seen-train clips' forces (latents z [n, l], their size estimates
    log_size [n] or None, track PCs [n, P] or None), its leave-one-material-out errors (the
    size regression refit per fold from `size_known`) and the form chosen by them; None where
    too few clips have a force."""
    law = fit_force_law(train.force_n, train.depth_m, train.size_mm, train.density, z,
                        cfg.ridge, pcs)  # fmt: skip
    if law is not None:
        law.cv_rmse = cross_validate_law(train, mats, cfg.ridge, log_size, z, pcs,
                                         size_known, cfg)  # fmt: skip
        law.form = choose_form(law, cfg.force_form)
    return law


def _fit_score(
    z: np.ndarray, train: np.ndarray, held: np.ndarray, cov: np.ndarray, cfg: CalibrationConfig,
    force_feats: np.ndarray | None, motion_feats: np.ndarray | None = None,
    appearance_feats: np.ndarray | None = None,
) -> OodScore | None:  # fmt: skip
    """The calibrated OOD score (None without held-out seen clips)."""
    if not held.any():
        return None
    ff = None if force_feats is None else np.asarray(force_feats, dtype=float)
    mf = None if motion_feats is None else np.asarray(motion_feats, dtype=float)
    af = None if appearance_feats is None else np.asarray(appearance_feats, dtype=float)
    return fit_ood_score(
        z[train], z[held], np.linalg.inv(cov), cfg.knn, cfg.ood_alpha,
        None if ff is None else ff[train], None if ff is None else ff[held],
        None if mf is None else mf[train], None if mf is None else mf[held],
        None if af is None else af[train], None if af is None else af[held],
        cfg.ood_scale_quantile,
    )  # fmt: skip


def _ood_thresholds(
    ref: np.ndarray,
    ref_materials: list[str],
    held: np.ndarray,
    inv: np.ndarray,
    cfg: CalibrationConfig,
) -> dict[str, float]:
    """The threshold of each OOD mode that this split allows (the configured one must be)."""
    thresholds = {}
    for mode in ("materials", "clips"):
        if mode == "clips" and len(held) == 0:
            continue
        d = heldout_distances(ref, ref_materials, inv, cfg.knn, mode, held)
        thresholds[mode] = float(np.quantile(d, cfg.ood_quantile))
    if cfg.ood_mode not in thresholds:
        raise GmvhError(None, f"cannot calibrate OOD mode {cfg.ood_mode!r} on this split")
    return thresholds


def _material_split(name: str, materials: list[str], splits: list[str]) -> str:
    kinds = {s for m, s in zip(materials, splits, strict=True) if m == name}
    if kinds & {"train", "val", "test"}:
        return "seen"
    return "external" if "external" in kinds else "unseen"


def predict(cal: Calibration, which: str, z: np.ndarray) -> np.ndarray:
    """Point prediction of "size" or "density" from normalized latents [Q, l]: [Q]."""
    w = cal.size_weights if which == "size" else cal.density_weights
    if w is None:
        return np.full(len(z), math.nan)
    return ridge_predict(np.asarray(w), z)
