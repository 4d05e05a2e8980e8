"""Estimate relative size and density of one clip from its latent, with bootstrap uncertainty.

Each bootstrap draw (a) resamples the seen calibration materials with replacement (all clips
of a drawn material come along) and refits the regressions and the force law, and (b) adds a
draw of the clip's latent noise, N(0, pooled within-material covariance), to the clip's latent
(and likewise to its tracks' principal components, for the force law's tracks form): one clip
is one noisy sample of where its material sits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from gmvh_core.analysis.calibrate import (
    FORCE_KEYS,
    Calibration,
    ForceLaw,
    fit_force_law,
    fit_property,
    law_log_density,
    predict,
)
from gmvh_core.analysis.ood import knn_distance
from gmvh_core.analysis.stats import pooled_within_cov
from gmvh_core.errors import GmvhError
from gmvh_core.presets import BOOTSTRAP_DRAWS, MIN_BOOTSTRAP
from gmvh_core.progress import hidden


@dataclass
class Interval:
    """A point estimate with a bootstrap interval (in the calibration's units)."""

    value: float  # point estimate (calibration on all seen materials, the clip's own latent)
    lo: float  # 5% bootstrap quantile
    hi: float  # 95% bootstrap quantile
    relative: float  # value placed on the seen materials' range: 0 = smallest, 1 = largest
    unit: str  # "log_mm", "log_kg_m3" or "class"
    draws: int = 0  # bootstrap draws the interval is over (a draw whose refit gave no fit is
    # left out: a resample of materials that all share one class)


@dataclass
class PropertyEstimate:
    """What `gmvh estimate` reports for one clip."""

    size: Interval | None  # from video
    density_video: Interval | None  # from video alone (weak by physics; see FINDINGS)
    density_force: Interval | None  # from the force magnitude against the size estimate
    nearest: list[tuple[str, float, str]]  # (material, distance, "seen"): calibrated ones only
    ood_distance: float  # kNN Mahalanobis distance to seen-train clips
    ood_threshold: float  # calibrated threshold
    ood: bool  # out of distribution
    extra: dict[str, Any] = field(default_factory=dict)  # mm / kg m^-3 conversions
    nearest_heldout: list[tuple[str, float, str]] = field(default_factory=list)  # embedded
    # materials the calibration did not use (unseen/external): (material, distance, kind)
    density_force_form: str | None = None  # the force law's form used (calibrate.ForceLaw)
    # why density from force is not available, or a warning that its level is implausible
    density_force_note: str | None = None
    force_level_out: bool = False  # the force's level lies far outside the seen materials'
    depth_note: str | None = None  # the force's probe depth is outside the seen clips' depths
    interval_note: str | None = None  # what the intervals leave out (bootstrap_note)


# a density from force further outside the seen materials' range than this many times the
# force law's held-out error, and than a factor LEVEL_FACTOR, is reported as a force level out
# of distribution: a force in mN or kN read as N is a factor 1000 off, and flagged; one in kgf
# (9.8) or lbf (4.4) read as N is flagged only where it takes the density that far out of the
# seen range, not where it lands inside it (measured: a kgf record read 293 kg/m^3 against
# 2877, in distribution); a new material a little denser than every seen one is not flagged
LEVEL_ERRORS = 4.0
LEVEL_FACTOR = 3.0


def force_level_check(
    law: ForceLaw, form: str, log_density: float, known: dict[str, float]
) -> str | None:
    """A warning when log density `log_density` lies outside the range of `known` (log
    densities of the seen materials) by more than LEVEL_ERRORS held-out errors of the law's
    form and more than a factor LEVEL_FACTOR."""
    cv = (law.cv_rmse or {}).get(form)
    fit = {"size": law.rmse, "latent": law.latent_rmse, "tracks": law.track_rmse}.get(form)
    held_out = cv is not None and math.isfinite(cv)
    err = cv if held_out else fit
    if err is None or not math.isfinite(err) or not known:
        return None
    said = ("held-out error" if held_out
            else "fit error (in-sample: too few seen materials for a held-out one)")  # fmt: skip
    lo, hi = min(known.values()), max(known.values())
    off = max(lo - log_density, log_density - hi, 0.0)
    if off <= max(LEVEL_ERRORS * err, math.log(LEVEL_FACTOR)):
        return None
    factor = math.exp(off)
    side = "above the largest" if log_density > hi else "below the smallest"
    return (
        f"the force implies a density {factor:.3g} times {side} seen material's "
        f"({off:.1f} log units, the force law's {said} is {err:.2f}): check that the "
        "force is in newtons (or give its --force-unit) and the probe depth in metres; if they "
        "are, the material is unlike the seen ones (cohesion or friction adding force), and "
        "its density from force is outside what the law was fit on"
    )


def _interval(value: float, draws: np.ndarray, known: dict[str, float], unit: str) -> Interval:
    vals = np.array(list(known.values()))
    span = float(np.ptp(vals)) if len(vals) else 0.0
    rel = (value - float(vals.min())) / span if span > 0 else math.nan
    draws = draws[np.isfinite(draws)]
    lo, hi = np.quantile(draws, [0.05, 0.95]) if len(draws) else (math.nan, math.nan)
    return Interval(float(value), float(lo), float(hi), float(rel), unit, len(draws))


def bootstrap_note(cal: Calibration, n: int, intervals: dict[str, Interval | None]) -> str | None:
    """What the intervals of `n` draws leave out: the calibration's uncertainty with only two
    seen materials (every resample of two that holds two is the same pair), and the draws
    whose refit gave no fit (the interval is over the others)."""
    notes = []
    if len(set(cal.ref_materials)) == 2:
        notes.append("with 2 seen materials every bootstrap draw refits on the same two: the "
                     "intervals hold the clip's latent noise, not the calibration's "
                     "uncertainty")  # fmt: skip
    for name, iv in intervals.items():
        if iv is not None and iv.draws < n:
            notes.append(f"{name}: {iv.draws} of {n} draws gave a fit (the others drew "
                         "seen materials without two values to fit); the interval is over "
                         "those")  # fmt: skip
    return "; ".join(notes) or None


def _refit(cal: Calibration, rng: np.random.Generator) -> tuple[Calibration, np.ndarray]:
    """A copy of `cal` refit on materials resampled with replacement; and the clip indices."""
    ref_m = np.asarray(cal.ref_materials)
    names = sorted(set(cal.ref_materials))
    for _ in range(100):
        drawn = rng.choice(names, size=len(names), replace=True)
        if len(set(drawn)) >= 2:
            break
    idx = np.concatenate([np.flatnonzero(ref_m == m) for m in drawn])
    z = np.asarray(cal.ref_latents)[idx]
    mats = [str(m) for m in ref_m[idx]]
    cfg = cal.settings()
    sw = fit_property(z, mats, cal.size_known, cfg)
    dw = fit_property(z, mats, cal.density_known, cfg)
    boot = Calibration(**{**cal.__dict__})
    boot.size_weights = None if sw is None else sw.tolist()
    boot.density_weights = None if dw is None else dw.tolist()
    if cal.ref_forces is not None:
        arrs = [np.asarray(cal.ref_forces[k])[idx] for k in FORCE_KEYS]
        pcs = None if cal.ref_track_pcs is None else np.asarray(cal.ref_track_pcs)[idx]
        law = fit_force_law(arrs[0], arrs[1], arrs[2], arrs[3], z, cfg.ridge, pcs)
        if law is not None and cal.force_law is not None:
            law.form = cal.force_law.form
        boot.force_law = law or cal.force_law
    return boot, idx


def density_from_force(
    law: ForceLaw,
    force_n: float,
    depth_m: float,
    size_mm: float,
    z: np.ndarray | None = None,
    form: str | None = None,
    pcs: np.ndarray | None = None,
) -> float:
    """log rho = log(F / (g H^2)) minus the law's per-unit-density level: ridge(z) in the latent
    form, ridge(pcs) in the tracks form, log c + beta log d in the size form; `form` overrides
    the law's own."""
    log_size = np.array([math.log(size_mm) if size_mm > 0 else math.nan])
    return float(law_log_density(law, form or law.form, np.array([force_n]), np.array([depth_m]),
                                 log_size, None if z is None else np.asarray(z)[None],
                                 None if pcs is None else np.asarray(pcs)[None])[0])  # fmt: skip


def law_form(law: ForceLaw, pcs: np.ndarray | None) -> str:
    """The law's form, or "latent" for the tracks form when the clip's components are unknown
    (a caller without the run's tracks basis); reports say which form was used."""
    return "latent" if law.form == "tracks" and pcs is None else law.form


def _size_mm(cal: Calibration, size_value: float) -> float:
    return math.exp(size_value) if cal.size_kind == "log_mm" else math.nan


def bootstrap_draws(
    cal: Calibration,
    z: np.ndarray,
    n: int,
    seed: int,
    force: tuple[float, float] | None,
    pcs: np.ndarray | None = None,
) -> np.ndarray:
    """Draws [n, 3] of (size, density from video, density from force) for a clip latent z [l].

    `force` is (mean force N, depth m) of the clip, or None; `pcs` [P] its tracks' principal
    components (trackpca.py), or None.
    """
    rng = np.random.default_rng(seed)
    cov = np.asarray(cal.within_cov)
    pcov = None
    if pcs is not None and cal.ref_track_pcs is not None:
        pcov = pooled_within_cov(np.asarray(cal.ref_track_pcs), cal.ref_materials)
    out = np.full((n, 3), math.nan)
    for b in tqdm(range(n), desc="bootstrap", unit="draw", disable=hidden(n < 200), leave=False):
        boot, _ = _refit(cal, rng)
        zb = z + rng.multivariate_normal(np.zeros(len(z)), cov)
        pb = None if pcov is None or pcs is None else pcs + rng.multivariate_normal(
            np.zeros(len(pcs)), pcov)  # fmt: skip
        out[b, 0] = predict(boot, "size", zb[None])[0]
        out[b, 1] = predict(boot, "density", zb[None])[0]
        if force is not None and boot.force_law is not None:
            size_mm = _size_mm(cal, out[b, 0])
            form = law_form(boot.force_law, pb)
            out[b, 2] = density_from_force(boot.force_law, *force, size_mm, zb, form, pb)
    return out


def nearest_materials(
    cal: Calibration, z: np.ndarray, k: int = 3, seen: bool = True
) -> list[tuple[str, float, str]]:
    """The k materials whose mean latent is nearest (Mahalanobis, within-cov): the seen ones
    (the calibration's), or with `seen=False` the embedded materials it did not use."""
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    rows = []
    for name, mean in cal.material_means.items():
        if (cal.material_split[name] == "seen") != seen:
            continue
        d = z - np.asarray(mean)
        rows.append((name, float(np.sqrt(d @ inv @ d)), cal.material_split[name]))
    return sorted(rows, key=lambda r: r[1])[:k]


MAX_EXP = 700.0  # math.exp's range (e^709.8 overflows)


def estimate_latent(
    cal: Calibration,
    z: np.ndarray,
    n_bootstrap: int = BOOTSTRAP_DRAWS,
    seed: int = 0,
    force: tuple[float, float] | None = None,
    pcs: np.ndarray | None = None,
) -> PropertyEstimate:
    """Estimate properties of one clip from its normalized latent z [l] (and force, depth; and
    its tracks' principal components `pcs` [P] for the force law's tracks form)."""
    if n_bootstrap < MIN_BOOTSTRAP:
        raise GmvhError(None, f"{n_bootstrap} bootstrap draws give no 5-95% interval: take at "
                        f"least {MIN_BOOTSTRAP}")  # fmt: skip
    draws = bootstrap_draws(cal, z, n_bootstrap, seed, force, pcs)
    size_v = float(predict(cal, "size", z[None])[0])
    dens_v = float(predict(cal, "density", z[None])[0])
    size = (
        None
        if math.isnan(size_v)
        else _interval(size_v, draws[:, 0], cal.size_known, cal.size_kind)
    )
    dens = (
        None
        if math.isnan(dens_v)
        else _interval(dens_v, draws[:, 1], cal.density_known, cal.density_kind)
    )
    dforce, form, note = _force_estimate(cal, force, size_v, z, pcs, draws[:, 2])
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    dist = float(knn_distance(np.asarray(cal.ref_latents), z[None], inv, int(cal.config["knn"]))[0])
    extra = {}  # (in units: where a log is past exp's range, an extreme clip, left out)
    for name, iv, unit in (("size_mm", size, "log_mm"), ("density_video_kg_m3", dens, "log_kg_m3"),
                           ("density_force_kg_m3", dforce, "log_kg_m3")):  # fmt: skip
        if iv is not None and iv.unit == unit and max(iv.value, iv.lo, iv.hi) < MAX_EXP:
            extra[name] = [math.exp(v) for v in (iv.value, iv.lo, iv.hi)]
    return PropertyEstimate(
        size=size,
        density_video=dens,
        density_force=dforce,
        nearest=nearest_materials(cal, z),
        nearest_heldout=nearest_materials(cal, z, seen=False),
        ood_distance=dist,
        ood_threshold=cal.ood_threshold,
        ood=dist > cal.ood_threshold,
        extra=extra,
        density_force_form=form,
        density_force_note=note,
        depth_note=None if dforce is None or force is None else depth_note(cal, force[1]),
        force_level_out=dforce is not None and note is not None,
        interval_note=bootstrap_note(
            cal, n_bootstrap, {"size": size, "density (video)": dens, "density (force)": dforce}
        ),
    )


DEPTH_SLACK = 0.1  # a depth within 10% of the seen clips' range is not an extrapolation


def depth_note(cal: Calibration, depth_m: float) -> str | None:
    """Why a density from force at probe depth `depth_m` rests on an untested assumption: the
    depth lies outside the seen clips' depths, and the force law scales the force with H^2 from
    there (a review measured the simulator's phase-mean force growing as H^1.6 over 2-6 cm:
    its phase is a fixed travel, not one of H..2H, so a clip half as deep as the calibration's
    reads 1.4 times denser). None: inside, or no seen clip's depth is known."""
    if cal.ref_forces is None:
        return None
    depths = np.asarray(cal.ref_forces["depth_m"], dtype=float)
    depths = depths[np.isfinite(depths) & (depths > 0)]
    if not len(depths):
        return None
    lo, hi = float(depths.min()), float(depths.max())
    if lo * (1 - DEPTH_SLACK) <= depth_m <= hi * (1 + DEPTH_SLACK):
        return None
    seen = f"{lo:g} m" if hi - lo < 1e-9 else f"{lo:g}-{hi:g} m"
    return (f"the probe depth, {depth_m:g} m, is outside the seen clips' {seen}: the force law "
            "takes the force as growing with depth squared there, untested (over a drag of "
            "fixed length the simulated force grows more slowly, so a clip shallower than the "
            "calibration's reads denser, a deeper one lighter)")  # fmt: skip


def _force_estimate(
    cal: Calibration,
    force: tuple[float, float] | None,
    size_v: float,
    z: np.ndarray,
    pcs: np.ndarray | None,
    draws: np.ndarray,
) -> tuple[Interval | None, str | None, str | None]:
    """Density from a force recording: (interval or None, the law's form, a note or None)."""
    if force is None:
        return None, None, None
    if cal.force_law is None:
        why = "this run's calibration has no force law (no seen clip with force and depth)"
        return None, None, why
    form = law_form(cal.force_law, pcs)
    df = density_from_force(cal.force_law, *force, _size_mm(cal, size_v), z, form, pcs)
    if not force[0] > 0:
        return None, form, f"the mean force over the phase is {force[0]:.3g} N (a drag pushes: > 0)"
    if not force[1] > 0:  # (the Python API's: the CLI and meta.json refuse such a depth)
        return None, form, f"the probe depth is {force[1]:.3g} m (the force law needs > 0)"
    if math.isnan(df):
        return None, form, f"the {form} form of the force law needs a size estimate"
    known = dict(cal.density_known)
    in_log_density = cal.density_kind == "log_kg_m3"
    true_log: dict[str, float] = {}  # the seen clips' true log densities (NaN: not known)
    if cal.ref_forces is not None:
        rho = zip(cal.ref_materials, cal.ref_forces["density"], strict=True)
        true_log = {m: math.log(v) for m, v in rho if v > 0}
    if not in_log_density and true_log:  # class marks: the seen clips' true densities
        known, in_log_density = true_log, True
    dforce = _interval(df, draws, known, "log_kg_m3")
    note = force_level_check(cal.force_law, form, df, known) if in_log_density else None
    return dforce, form, note
