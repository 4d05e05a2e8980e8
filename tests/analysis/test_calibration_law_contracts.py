"""Contracts of the force law (calibrate.py: its fit, its leave-one-seen-material-out errors,
its forms under class marks) and of the bootstrap intervals of density from force
(bootstrap.py), each number computed here from its definition in the docstrings and
docs/FORMAT.md, not with the code under test."""

import math

import numpy as np
import pytest
from test_ood_calibration_contracts import DENS, SIZES
from test_ood_calibration_contracts import _embedding as _ood_embedding

from gmvh_core.analysis.bootstrap import bootstrap_draws, estimate_latent, force_level_check
from gmvh_core.analysis.calibrate import (
    Calibration,
    CalibrationConfig,
    ClipForces,
    ForceLaw,
    G,
    build_calibration,
    fit_force_law,
    law_log_density,
)

SIZE_CLASS = {"a": 0.0, "b": 0.0, "c": 1.0, "d": 1.0, "e": 2.0}  # marks: small..large
DENS_CLASS = {"a": 0.0, "b": 2.0, "c": 0.0, "d": 1.0, "e": 1.0}  # marks: light..heavy
DEPTH = 0.06


def _embedding(seed: int = 0, clips: int = 10) -> tuple[np.ndarray, list[str], list[str]]:
    """Raw latents [K, 3] on one log-size line plus clip noise; 2 clips a material held out."""
    return _ood_embedding(seed, clips, ("val", "val"))


def _forces(
    mats: list[str], beta: float, dens: dict[str, float] = DENS, seed: int = 0
) -> tuple[np.ndarray, ClipForces]:
    """F = 2 rho g H^2 d^beta (3% noise) at 6 cm; the catalog's sizes and densities (NaN for
    a material the catalog lacks)."""
    rng = np.random.default_rng(seed)
    rho = np.array([dens.get(m, math.nan) for m in mats])
    true_rho = np.array([DENS[m] for m in mats])
    size = np.array([SIZES[m] for m in mats])
    depth = np.full(len(mats), DEPTH)
    force = 2.0 * G * true_rho * depth**2 * size**beta * np.exp(rng.normal(0, 0.03, len(mats)))
    return force, ClipForces(force, depth, size, rho)


def _build(
    raw: np.ndarray,
    mats: list[str],
    splits: list[str],
    forces: ClipForces | None,
    size: tuple[dict[str, float], str] | None = None,
    density: tuple[dict[str, float], str] | None = None,
    **cfg: object,
) -> Calibration:
    size = size or ({m: math.log(v) for m, v in SIZES.items()}, "log_mm")
    density = density or ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    config = CalibrationConfig(**cfg)  # type: ignore[arg-type]
    return build_calibration(raw, mats, splits, size, density, config, forces)


def _ridge(x: np.ndarray, y: np.ndarray, lam: float) -> tuple[np.ndarray, float]:
    """Ridge weights and intercept minimizing |y - x w - b|^2 + lam n |w|^2 (b unpenalized),
    by least squares on the augmented system."""
    n, p = x.shape
    a = np.block([[x, np.ones((n, 1))], [math.sqrt(lam * n) * np.eye(p), np.zeros((p, 1))]])
    sol, *_ = np.linalg.lstsq(a, np.concatenate([y, np.zeros(p)]), rcond=None)
    return sol[:p], float(sol[p])


def test_the_size_law_is_fit_on_clips_of_known_size_and_the_latent_form_on_all() -> None:
    """fit_force_law: log c, beta and their residual come from the clips whose size is known;
    the latent form's ridge (and its residual) from every clip with force, depth and density,
    a material without a catalog size included."""
    rng = np.random.default_rng(1)
    n = 30
    size = np.repeat([1.0, 2.0, 4.0, math.nan, math.nan], 6)
    rho = rng.uniform(600, 1600, n)
    z = rng.normal(size=(n, 2))
    level = np.where(np.isnan(size), 0.0, 0.6 * np.log(np.nan_to_num(size, nan=1.0)))
    level = level + 0.4 * z[:, 0] + rng.normal(0, 0.05, n)
    force = G * DEPTH**2 * rho * np.exp(level)
    law = fit_force_law(force, np.full(n, DEPTH), size, rho, z, 0.1)
    assert law is not None and law.n_clips == 18
    y = np.log(force / (G * DEPTH**2 * rho))
    known = np.isfinite(size)
    beta, log_c = np.polyfit(np.log(size[known]), y[known], 1)
    assert (law.log_c, law.beta) == pytest.approx((log_c, beta))
    resid = y[known] - log_c - beta * np.log(size[known])
    assert law.rmse == pytest.approx(float(np.sqrt(np.mean(resid**2))))
    w, b = _ridge(z, y, 0.1)
    assert law.latent_weights == pytest.approx([*w, b])
    assert law.latent_rmse == pytest.approx(float(np.sqrt(np.mean((y - z @ w - b) ** 2))))


def test_law_log_density_is_nan_where_the_depth_is_not_positive() -> None:
    """law_log_density: log(F / (g H^2)) - log c - beta log d per clip, NaN where it cannot be
    had (a depth of 0 or below, no force), not an infinite or negative-depth level."""
    law = ForceLaw(log_c=0.7, beta=0.5, rmse=0.05, n_clips=10)
    force = np.array([2.0, 2.0, 2.0, 0.0])
    depth = np.array([0.05, 0.0, -0.05, 0.05])
    got = law_log_density(law, "size", force, depth, np.full(4, math.log(3.0)))
    assert got[0] == pytest.approx(math.log(2.0 / (G * 0.05**2)) - 0.7 - 0.5 * math.log(3.0))
    assert np.isnan(got[1:]).all()


def test_the_latent_forms_held_out_error_is_its_leave_one_material_out_rmse() -> None:
    """ForceLaw.cv_rmse["latent"]: per seen material, the latent form refit on the other
    materials' clips, the held-out clips' mean log density less the material's true log
    density; the RMSE of those over the materials."""
    raw, mats, splits = _embedding()
    _, forces = _forces(mats, 0.3)
    cal = _build(raw, mats, splits, forces)
    assert cal.force_law is not None and cal.force_law.cv_rmse is not None
    train = np.asarray(splits) == "train"
    z = cal.normalize(raw[train])
    m = np.asarray(mats)[train]
    f, rho = forces.force_n[train], forces.density[train]
    level = np.log(f / (G * DEPTH**2))
    errs = []
    for name in SIZES:
        out = m != name
        w, b = _ridge(z[out], level[out] - np.log(rho[out]), cal.settings().ridge)
        est = level[~out] - (z[~out] @ w + b)
        errs.append(float(est.mean()) - math.log(DENS[name]))
    want = math.sqrt(float(np.mean(np.square(errs))))
    assert cal.force_law.cv_rmse["latent"] == pytest.approx(want)


def test_a_form_missing_a_fold_has_no_held_out_error() -> None:
    """cross_validate_law: a form that cannot be had for every seen material's fold (the size
    form, where holding out one of the only two materials of known size leaves no size
    regression) has no held-out error, so "auto" does not choose it on part of the folds."""
    raw, mats, splits = _embedding()
    sizes = {"a": math.log(1.0), "e": math.log(6.0)}  # the catalog knows two sizes
    _, forces = _forces(mats, 0.3)
    forces.size_mm = np.array([SIZES[m] if m in sizes else math.nan for m in mats])
    cal = _build(raw, mats, splits, forces, size=(sizes, "log_mm"))
    law = cal.force_law
    assert cal.size_weights is not None and law is not None and law.cv_rmse is not None
    assert set(law.cv_rmse) == {"latent"} and law.form == "latent"


def test_a_seen_material_without_a_known_density_is_no_fold() -> None:
    """cross_validate_law: only materials with a usable force AND a known density are folds:
    one the catalog has no density for leaves every form a finite held-out error."""
    raw, mats, splits = _embedding()
    dens = {m: v for m, v in DENS.items() if m != "c"}
    _, forces = _forces(mats, 0.3, dens)
    cal = _build(raw, mats, splits, forces, density=({m: math.log(v) for m, v in dens.items()},
                                                     "log_kg_m3"))  # fmt: skip
    law = cal.force_law
    assert law is not None and law.cv_rmse is not None
    assert set(law.cv_rmse) == {"size", "latent"}
    assert all(math.isfinite(v) for v in law.cv_rmse.values()), law.cv_rmse


def test_class_size_marks_leave_the_size_form_out() -> None:
    """With class size marks (`gmvh embed --marks`) there is no size in mm: the size form is
    not cross-validated (the class ordinals are not log millimetres), "auto" does not choose
    it, and a forced size form says it needs a size estimate instead of a density."""
    raw, mats, splits = _embedding()
    force, forces = _forces(mats, 0.3)
    marks = (SIZE_CLASS, "class")
    cal = _build(raw, mats, splits, forces, size=marks)
    assert cal.force_law is not None and cal.force_law.cv_rmse is not None
    assert set(cal.force_law.cv_rmse) == {"latent"} and cal.force_law.form == "latent"
    forced = _build(raw, mats, splits, forces, size=marks, force_form="size")
    i = mats.index("c")
    e = estimate_latent(forced, forced.normalize(raw[i]), 20, 0, (float(force[i]), DEPTH))
    assert e.size is not None and e.size.unit == "class"
    assert e.density_force is None and e.density_force_form == "size"
    assert e.density_force_note == "the size form of the force law needs a size estimate"


def test_class_density_marks_measure_the_force_density_on_the_true_densities() -> None:
    """Under class density marks the density from force is in log kg/m^3: its `relative` is
    placed on the seen clips' true densities (600..1500), and a force 1000 times the level is
    flagged as a force level out of the seen range."""
    raw, mats, splits = _embedding()
    force, forces = _forces(mats, 0.3)
    cal = _build(raw, mats, splits, forces, density=(DENS_CLASS, "class"))
    i = mats.index("d")
    e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (float(force[i]), DEPTH))
    iv = e.density_force
    assert iv is not None and iv.unit == "log_kg_m3" and e.density_force_note is None
    lo, hi = math.log(600.0), math.log(1500.0)
    assert iv.relative == pytest.approx((iv.value - lo) / (hi - lo))
    assert math.exp(iv.value) == pytest.approx(1200.0, rel=0.15)
    far = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (1000 * float(force[i]), DEPTH))
    assert far.density_force is not None and far.force_level_out
    assert far.density_force_note is not None and "above the largest" in far.density_force_note


def test_one_seen_density_places_the_force_density_nowhere() -> None:
    """`relative` is the place on the seen range: with every seen material of one density
    that range has no span and `relative` is NaN (null), not 0 (the smallest); no density
    from video is fit on one value."""
    raw, mats, splits = _embedding()
    one = dict.fromkeys(SIZES, 1000.0)
    force, forces = _forces(mats, 0.3, one)
    cal = _build(raw, mats, splits, forces,
                 density=({m: math.log(v) for m, v in one.items()}, "log_kg_m3"))  # fmt: skip
    assert cal.density_weights is None
    i = mats.index("b")
    e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (float(force[i]), DEPTH))
    assert e.density_video is None
    assert e.density_force is not None and math.isfinite(e.density_force.value)
    assert math.isnan(e.density_force.relative)


def test_each_size_form_draw_divides_out_that_draws_size() -> None:
    """bootstrap_draws, size form: each draw's density from force is log(F / (g H^2)) - log c
    - beta log d with d that draw's size (here with the law held fixed: a calibration without
    reference forces), so the interval carries the size's uncertainty."""
    raw, mats, splits = _embedding()
    force, forces = _forces(mats, 0.8)
    cal = _build(raw, mats, splits, forces, force_form="size")
    law = cal.force_law
    assert law is not None and law.form == "size"
    fixed = Calibration(**{**cal.__dict__, "ref_forces": None})
    i = mats.index("c")
    z = fixed.normalize(raw[i])
    draws = bootstrap_draws(fixed, z, 40, 3, (float(force[i]), DEPTH))
    level = math.log(float(force[i]) / (G * DEPTH**2))
    want = level - law.log_c - law.beta * draws[:, 0]
    assert np.ptp(draws[:, 0]) > 0.05
    assert draws[:, 2] == pytest.approx(want)
    e = estimate_latent(fixed, z, 40, 3, (float(force[i]), DEPTH))
    assert e.density_force is not None
    assert (e.density_force.lo, e.density_force.hi) == pytest.approx(
        tuple(np.quantile(want, [0.05, 0.95]))
    )


def test_a_latent_form_draw_takes_that_draws_latent_noise() -> None:
    """bootstrap_draws, latent form: each draw reads the per-unit-density level at the clip's
    latent plus that draw's noise, so with the law held fixed the draws still spread."""
    raw, mats, splits = _embedding()
    force, forces = _forces(mats, 0.8)
    cal = _build(raw, mats, splits, forces, force_form="latent")
    law = cal.force_law
    assert law is not None and law.form == "latent" and law.latent_weights is not None
    fixed = Calibration(**{**cal.__dict__, "ref_forces": None})
    i = mats.index("c")
    draws = bootstrap_draws(fixed, fixed.normalize(raw[i]), 40, 3, (float(force[i]), DEPTH))
    assert np.ptp(draws[:, 2]) > 0.01


def test_an_unknown_held_out_error_falls_back_to_the_fit_error() -> None:
    """force_level_check: a held-out error that is not known (null in the file: NaN) is not
    taken as one: the warning measures by the form's in-sample fit error and says so."""
    known = {"a": math.log(500.0), "b": math.log(900.0)}
    law = ForceLaw(log_c=0.0, beta=0.0, rmse=0.08, n_clips=8, cv_rmse={"size": math.nan})
    line = force_level_check(law, "size", math.log(30000.0), known)
    assert line is not None and "the force law's fit error (in-sample" in line
    assert "is 0.08" in line


def test_the_force_level_warning_measures_by_the_forms_own_fit_error() -> None:
    """force_level_check without held-out errors: the latent form is measured by its own fit
    residual (latent_rmse), not the size law's."""
    known = {"a": math.log(500.0), "b": math.log(900.0)}
    law = ForceLaw(log_c=0.0, beta=0.0, rmse=0.05, n_clips=8, latent_rmse=0.9, cv_rmse={})
    far = math.log(900.0) + 3.0  # 3 log units out: beyond 4 x 0.05, within 4 x 0.9
    assert force_level_check(law, "latent", far, known) is None
    line = force_level_check(law, "size", far, known)
    assert line is not None and "is 0.05" in line


def test_a_density_far_below_the_seen_range_is_flagged_with_its_factor() -> None:
    """force_level_check: a density 1000 times below the lightest seen material (a force in
    mN read as kN) is flagged the same as one above, saying the factor and the side."""
    known = {"a": math.log(500.0), "b": math.log(900.0)}
    law = ForceLaw(log_c=0.0, beta=0.0, rmse=0.05, n_clips=8, cv_rmse={"size": 0.05})
    line = force_level_check(law, "size", math.log(0.5), known)
    assert line is not None
    assert line.startswith("the force implies a density 1e+03 times below the smallest seen")
    assert "(6.9 log units" in line
    up = force_level_check(law, "size", math.log(900.0 * 1000), known)
    assert up is not None and "1e+03 times above the largest" in up


def test_a_constant_latent_dimension_is_not_divided_by_zero() -> None:
    """latent_norm: a latent dimension that does not vary over the seen-train clips (a dead
    unit) keeps a std of 1, so the calibration's latents stay finite."""
    raw, mats, splits = _embedding()
    raw[:, 2] = 0.25
    cal = _build(raw, mats, splits, None)
    assert cal.latent_std[2] == 1.0
    assert np.isfinite(np.asarray(cal.ref_latents)).all()
    assert [r[2] for r in cal.ref_latents] == [0.0] * len(cal.ref_latents)


def test_without_held_out_errors_auto_keeps_the_size_law() -> None:
    """choose_form "auto": with forces for only 2 seen materials there is no leave-one-out
    error (`cv_rmse` empty) and the law's own form, the size law, is used."""
    raw, mats, splits = _embedding()
    force, forces = _forces(mats, 0.3)
    two = np.isin(mats, ["a", "e"])
    forces.force_n = np.where(two, force, math.nan)
    cal = _build(raw, mats, splits, forces)
    assert cal.force_law is not None and cal.force_law.cv_rmse == {}
    assert cal.force_law.form == "size"


def test_an_unseen_materials_density_is_dropped_and_places_nothing() -> None:
    """build_calibration: values of materials that are not seen are dropped (no unseen
    property enters the fit): an unseen material of 5000 kg/m^3 in the catalog is not in
    `density_known`, and `relative` stays on the seen range (600..1500)."""
    raw, mats, splits = _embedding()
    rng = np.random.default_rng(9)
    raw = np.vstack([raw, raw[:4] + rng.normal(0, 0.1, (4, 3))])
    mats, splits = [*mats, *["u"] * 4], [*splits, *["unseen"] * 4]
    catalog = {**{m: math.log(v) for m, v in DENS.items()}, "u": math.log(5000.0)}
    cal = _build(raw, mats, splits, None, density=(catalog, "log_kg_m3"))
    assert set(cal.density_known) == set(SIZES)
    e = estimate_latent(cal, cal.normalize(raw[mats.index("d")]), 20)
    assert e.density_video is not None
    lo, hi = math.log(600.0), math.log(1500.0)
    assert e.density_video.relative == pytest.approx((e.density_video.value - lo) / (hi - lo))


def test_class_density_marks_skip_a_material_of_unknown_true_density() -> None:
    """Under class density marks the force density's range is that of the seen clips whose
    true density is known: a material the catalog has no density for (NaN) is left out of
    it, not made NaN of the whole `relative`."""
    raw, mats, splits = _embedding()
    dens = {m: v for m, v in DENS.items() if m != "e"}
    force, forces = _forces(mats, 0.3, dens)
    cal = _build(raw, mats, splits, forces, density=(DENS_CLASS, "class"))
    i = mats.index("d")
    e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (float(force[i]), DEPTH))
    iv = e.density_force
    assert iv is not None and math.isfinite(iv.relative)
    lo, hi = math.log(600.0), math.log(1500.0)
    assert iv.relative == pytest.approx((iv.value - lo) / (hi - lo))


def test_with_two_seen_materials_the_draws_spread_by_the_latent_noise() -> None:
    """bootstrap_draws: each draw adds N(0, within_cov) to the clip's latent; with 2 seen
    materials every refit is the same pair, so the size draws' variance is w' C w (w the size
    direction, C the within-material covariance)."""
    raw, mats, splits = _embedding()
    keep = [i for i, m in enumerate(mats) if m in ("a", "e")]
    raw2, mats2, splits2 = raw[keep], [mats[i] for i in keep], [splits[i] for i in keep]
    cal = _build(raw2, mats2, splits2, None)
    assert cal.size_weights is not None
    w, cov = np.asarray(cal.size_weights[:-1]), np.asarray(cal.within_cov)
    draws = bootstrap_draws(cal, cal.normalize(raw2[0]), 400, 5, None)
    assert float(np.var(draws[:, 0])) == pytest.approx(float(w @ cov @ w), rel=0.2)


def test_the_force_level_warning_measures_by_the_form_that_was_used() -> None:
    """A tracks-form calibration read without the clip's track components uses the latent
    form (`density_force_form`), and its force level warning gives that form's held-out
    error, not the tracks form's."""
    raw, mats, splits = _embedding()
    rng = np.random.default_rng(4)
    shift = dict(zip(SIZES, rng.uniform(-0.8, 0.8, len(SIZES)), strict=True))
    c = np.array([shift[m] for m in mats])
    pcs = np.stack([c + rng.normal(0, 0.05, len(mats)), rng.normal(0, 1, len(mats))], 1)
    force, forces = _forces(mats, 0.0)
    forces.force_n = force * np.exp(c)
    size = ({m: math.log(v) for m, v in SIZES.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    cfg = CalibrationConfig(force_form="tracks")
    cal = build_calibration(raw, mats, splits, size, dens, cfg, forces, track_pcs=pcs)
    law = cal.force_law
    assert law is not None and law.form == "tracks" and law.cv_rmse is not None
    cv = law.cv_rmse
    assert f"{cv['latent']:.2f}" != f"{cv['tracks']:.2f}"
    i = mats.index("c")
    e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (1e4 * float(forces.force_n[i]), DEPTH))
    assert e.density_force_form == "latent" and e.density_force_note is not None
    assert f"the force law's held-out error is {cv['latent']:.2f}" in e.density_force_note


def test_one_draw_without_a_fit_is_said() -> None:
    """bootstrap_note: an interval over fewer draws than were asked for says so, even one
    short (19 of 20)."""
    from gmvh_core.analysis.bootstrap import Interval, bootstrap_note

    raw, mats, splits = _embedding()
    cal = _build(raw, mats, splits, None)
    iv = Interval(value=1.0, lo=0.5, hi=1.5, relative=0.5, unit="log_mm", draws=19)
    note = bootstrap_note(cal, 20, {"size": iv})
    assert note is not None and note.startswith("size: 19 of 20 draws gave a fit")
    assert bootstrap_note(cal, 20, {"size": Interval(1.0, 0.5, 1.5, 0.5, "log_mm", 20)}) is None


def test_a_force_law_without_the_seen_clips_forces_is_stale() -> None:
    """A calibration of a gmvh that kept no `ref_forces` beside its force law placed the
    density from a force on the class marks' 0..2 scale (relative 3.5 where it is 0.7) and
    flagged no force level 1000 times the seen ones: it is made again (stale), not read."""
    import dataclasses

    raw, mats, splits = _embedding()
    _, forces = _forces(mats, 0.3)
    cal = _build(raw, mats, splits, forces, density=(DENS_CLASS, "class"))
    assert cal.stale() is None and cal.ref_forces is not None
    old = dataclasses.replace(cal, ref_forces=None)
    assert old.stale() == "predates the seen clips' forces kept beside its force law"


def test_a_depth_that_is_not_positive_is_named_as_the_reason() -> None:
    """estimate_latent with a depth of 0 or below said "the size form of the force law needs a
    size estimate"; it names the depth."""
    raw, mats, splits = _embedding()
    force, forces = _forces(mats, 0.3)
    cal = _build(raw, mats, splits, forces)
    i = mats.index("d")
    for depth in (0.0, -0.06):
        e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (float(force[i]), depth))
        assert e.density_force is None
        assert e.density_force_note == f"the probe depth is {depth:.3g} m (the force law needs > 0)"
