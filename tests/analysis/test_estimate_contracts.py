"""Contracts of the property estimate, as docs/FORMAT.md states them, on small synthetic
latents: the interval's quantiles, `relative`, the depth note, the OOD flag's sample, the
chosen axis pair."""

import math
from pathlib import Path

import numpy as np
import pytest
from analysis_helpers import TinyRun

from gmvh_core.analysis.bootstrap import bootstrap_draws, depth_note, estimate_latent
from gmvh_core.analysis.calibrate import (
    Calibration,
    CalibrationConfig,
    ClipForces,
    G,
    build_calibration,
)

SIZES = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.5, "e": 6.0}  # seen, size mm
DENS = {"a": 800.0, "b": 1500.0, "c": 600.0, "d": 1200.0, "e": 1000.0}  # kg/m^3
UNSEEN = {"u1": 1.5, "u2": 9.0}  # u2: larger than every seen material


def _embedding(seed: int = 0, clips: int = 12) -> tuple[np.ndarray, list[str], list[str]]:
    """Raw latents [K, 3]: log size along (1, 1, 0) plus clip noise; 3 of each seen
    material's clips are held out (val)."""
    rng = np.random.default_rng(seed)
    raw, mats, splits = [], [], []
    for name, size in {**SIZES, **UNSEEN}.items():
        for k in range(clips):
            s = math.log(size)
            raw.append(np.array([3 * s + 1, 3 * s - 2, 0.0]) + rng.normal(0, 0.15, 3))
            mats.append(name)
            splits.append(("train" if k < clips - 3 else "val") if name in SIZES else "unseen")
    return np.array(raw), mats, splits


def _calibration(
    raw: np.ndarray, mats: list[str], splits: list[str], forces: ClipForces | None = None
) -> Calibration:
    size = ({m: math.log(v) for m, v in {**SIZES, **UNSEEN}.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    return build_calibration(raw, mats, splits, size, dens, CalibrationConfig(), forces)


def _clip(raw: np.ndarray, mats: list[str], name: str) -> np.ndarray:
    return raw[mats.index(name)]


def test_the_interval_is_the_5_and_95_percent_quantiles_of_the_draws() -> None:
    """FORMAT.md: `lo`, `hi` are the 5-95% bootstrap interval over `draws` draws, and the
    same seed gives the same draws (`--seed`)."""
    raw, mats, splits = _embedding()
    cal = _calibration(raw, mats, splits)
    z = cal.normalize(_clip(raw, mats, "c"))
    draws = bootstrap_draws(cal, z, 60, 7, None)
    e = estimate_latent(cal, z, n_bootstrap=60, seed=7)
    assert e.size is not None and e.size.draws == 60
    lo, hi = np.quantile(draws[:, 0], [0.05, 0.95])
    assert (e.size.lo, e.size.hi) == pytest.approx((lo, hi), abs=1e-12)
    assert e.density_video is not None
    lo, hi = np.quantile(draws[:, 1], [0.05, 0.95])
    assert (e.density_video.lo, e.density_video.hi) == pytest.approx((lo, hi), abs=1e-12)


def test_relative_places_the_estimate_on_the_seen_materials_range() -> None:
    """FORMAT.md: `relative` is the estimate's place on the seen materials' range, 0 the
    smallest, 1 the largest, beyond 1 above it (an unseen material larger than every seen
    one)."""
    raw, mats, splits = _embedding()
    cal = _calibration(raw, mats, splits)
    lo, hi = math.log(min(SIZES.values())), math.log(max(SIZES.values()))
    for name in ("a", "c", "e", "u2"):
        e = estimate_latent(cal, cal.normalize(_clip(raw, mats, name)), n_bootstrap=20)
        assert e.size is not None
        assert e.size.relative == pytest.approx((e.size.value - lo) / (hi - lo))
    small = estimate_latent(cal, cal.normalize(_clip(raw, mats, "a")), n_bootstrap=20).size
    large = estimate_latent(cal, cal.normalize(_clip(raw, mats, "u2")), n_bootstrap=20).size
    assert small is not None and large is not None
    assert abs(small.relative) < 0.2 and large.relative > 1.1


def test_the_depth_note_is_said_only_more_than_10_percent_outside_the_seen_depths() -> None:
    """FORMAT.md `depth_note`: a warning when the probe depth lies more than 10% outside the
    seen clips' depths, null inside them (within 10% of either end)."""
    raw, mats, splits = _embedding()
    rng = np.random.default_rng(3)
    depth = rng.choice([0.04, 0.05, 0.06], len(mats))
    rho = np.array([DENS.get(m, 1000.0) for m in mats])
    size = np.array([{**SIZES, **UNSEEN}[m] for m in mats])
    force = 2.0 * G * rho * depth**2 * np.exp(rng.normal(0, 0.03, len(mats)))
    seen = np.array([m in SIZES for m in mats])
    forces = ClipForces(force, depth, np.where(seen, size, np.nan), np.where(seen, rho, np.nan))
    cal = _calibration(raw, mats, splits, forces)
    for d in (0.04, 0.037, 0.05, 0.06, 0.065):
        assert depth_note(cal, d) is None, d
    for d in (0.034, 0.067, 0.1, 0.02):
        note = depth_note(cal, d)
        assert note is not None and "outside the seen clips' 0.04-0.06 m" in note, d
    e = estimate_latent(cal, cal.normalize(_clip(raw, mats, "c")), 20, 0, (1.0, 0.09))
    assert e.density_force is not None and e.depth_note is not None


def test_unseen_clips_change_nothing_the_calibration_fits() -> None:
    """calibrate.py: everything is fit on seen-material clips only (the OOD threshold on the
    held-out SEEN clips, val/test): adding unseen clips, however far out, changes no weight,
    covariance, threshold or held-out sample, only the list of embedded materials."""
    raw, mats, splits = _embedding()
    seen = [i for i, s in enumerate(splits) if s != "unseen"]
    alone = _calibration(raw[seen], [mats[i] for i in seen], [splits[i] for i in seen])
    far = raw.copy()
    far[np.asarray(splits) == "unseen"] += np.array([0.0, 0.0, 6.0])  # off the size line
    cal = _calibration(far, mats, splits)
    assert alone.ood_score is not None and cal.ood_score is not None
    assert cal.ood_score.n_heldout_video == splits.count("val")
    assert cal.ood_score == alone.ood_score
    for key in ("size_weights", "density_weights", "within_cov", "ref_latents",
                "ood_threshold", "ood_thresholds", "size_known", "density_known"):  # fmt: skip
        assert getattr(cal, key) == getattr(alone, key), key
    assert set(cal.size_known) == set(cal.density_known) == set(SIZES)  # (no unseen value)
    assert set(cal.material_split) - set(alone.material_split) == set(UNSEEN)
    assert {cal.material_split[m] for m in UNSEEN} == {"unseen"}


def _size_form_forces(mats: list[str], beta: float) -> tuple[np.ndarray, ClipForces]:
    """F = 2 rho g H^2 d^beta (3% noise) at 6 cm; sizes and densities known for seen only."""
    rng = np.random.default_rng(0)
    depth = np.full(len(mats), 0.06)
    dens = {**DENS, "u1": 700.0, "u2": 1800.0}
    rho = np.array([dens[m] for m in mats])
    size = np.array([{**SIZES, **UNSEEN}[m] for m in mats])
    force = 2.0 * G * rho * depth**2 * size**beta * np.exp(rng.normal(0, 0.03, len(mats)))
    seen = np.array([m in SIZES for m in mats])
    return force, ClipForces(force, depth, np.where(seen, size, np.nan),
                             np.where(seen, rho, np.nan))  # fmt: skip


def test_the_size_form_interval_is_of_the_same_density_as_its_value() -> None:
    """The density from force (size form: log rho = level - log c - beta log d, d the clip's
    size estimate in mm) has a bootstrap interval of that same estimate: it holds the value
    and the true density of an unseen material, each draw dividing out the draw's size."""
    raw, mats, splits = _embedding()
    force, forces = _size_form_forces(mats, 0.8)
    size = ({m: math.log(v) for m, v in {**SIZES, **UNSEEN}.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    cfg = CalibrationConfig(force_form="size")
    cal = build_calibration(raw, mats, splits, size, dens, cfg, forces)
    assert cal.force_law is not None and cal.force_law.form == "size"
    for name, rho in (("u1", 700.0), ("u2", 1800.0)):
        i = mats.index(name)
        e = estimate_latent(cal, cal.normalize(raw[i]), 40, 0, (float(force[i]), 0.06))
        iv = e.density_force
        assert iv is not None and iv.draws == 40
        assert iv.lo <= iv.value <= iv.hi
        assert iv.lo - 0.1 < math.log(rho) < iv.hi + 0.1
        assert iv.hi - iv.lo < 1.0


def test_the_latent_ood_distance_is_the_mean_over_the_configured_k_nearest() -> None:
    """PropertyEstimate: `ood_distance` is the mean Mahalanobis distance (within-material
    covariance) to the k nearest seen-train clips, k the calibration's `knn`, and `ood` is
    that distance over `ood_threshold`."""
    raw, mats, splits = _embedding()
    cal = _calibration(raw, mats, splits)
    k = int(cal.config["knn"])
    assert k == 5
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    for name in ("a", "u1", "u2"):
        z = cal.normalize(_clip(raw, mats, name))
        d = np.sqrt(np.einsum("ki,ij,kj->k", z - ref, inv, z - ref))
        e = estimate_latent(cal, z, n_bootstrap=20)
        assert e.ood_distance == pytest.approx(np.sort(d)[:k].mean())
        assert e.ood == (e.ood_distance > cal.ood_threshold)
    far = estimate_latent(cal, cal.normalize(raw[0] + np.array([0.0, 0.0, 5.0])), 20)
    assert far.ood and far.ood_distance > far.ood_threshold


def test_the_appearance_part_counts_growth_above_the_latent_neighbours_only() -> None:
    """ood.py: the appearance part is one-sided: a bed whose holes grow more than those of
    its latent neighbours among the seen-train clips scores above 0 (and is flagged when far
    above), one whose holes grow less scores 0."""
    from gmvh_core.analysis.ood import fit_ood_score, ood_scores

    rng = np.random.default_rng(5)
    ref_z, held_z = rng.normal(size=(40, 2)), rng.normal(size=(20, 2))
    ref_a, held_a = rng.lognormal(0, 0.3, (40, 1)), rng.lognormal(0, 0.3, (20, 1))
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_a=ref_a, held_a=held_a)
    assert o.appearance_one_sided and o.appearance_unit is not None
    z = np.zeros((3, 2))
    a = np.array([[0.05], [1.0], [20.0]])  # far less growth, typical, far more
    res = ood_scores(o, ref_z, z, np.eye(2), None, None, a)
    assert res.appearance[0] == 0.0
    assert res.appearance[2] > 10 * max(res.appearance[1], 1e-9)
    assert res.flag.tolist() == [False, False, True]


def test_a_csv_row_holds_the_reports_values_interval_and_relative() -> None:
    """FORMAT.md `--out FILE.csv`: each row's size, size_lo, size_hi, size_unit and
    size_relative, the density columns and the mm / kg m^-3 ones are the report's."""
    from dataclasses import asdict

    from gmvh_core.analysis.estimate import summary_row

    raw, mats, splits = _embedding()
    cal = _calibration(raw, mats, splits)
    e = estimate_latent(cal, cal.normalize(_clip(raw, mats, "d")), n_bootstrap=20)
    rep = {**asdict(e), "video": "v.mp4", "clip": "d/c00", "ood_score": None}
    row = summary_row(rep)
    assert e.size is not None and e.density_video is not None
    assert (row["size"], row["size_lo"], row["size_hi"]) == (e.size.value, e.size.lo, e.size.hi)
    assert row["size_relative"] == e.size.relative and row["size_unit"] == "log_mm"
    assert row["density_video_lo"] == e.density_video.lo
    assert row["size_mm"] == pytest.approx(math.exp(e.size.value))
    assert row["size_mm_hi"] == pytest.approx(math.exp(e.size.hi))
    assert row["material"] == "d" and row["ood"] is e.ood
    assert row["nearest"].split(";")[0] == "d"


def test_the_force_laws_held_out_error_is_of_the_held_out_materials_density() -> None:
    """ForceLaw.cv_rmse: each form's leave-one-seen-material-out RMSE of the held-out
    material's mean log density (what "auto" chooses the form by). Forces that follow the
    law to 3% give every form an error of a few hundredths, not the spread of the densities."""
    raw, mats, splits = _embedding()
    force, forces = _size_form_forces(mats, 0.0)
    cal = _calibration(raw, mats, splits, forces)
    law = cal.force_law
    assert law is not None and law.cv_rmse is not None and set(law.cv_rmse) == {"size", "latent"}
    assert max(law.cv_rmse.values()) < 0.05
    spread = float(np.std(np.log(list(DENS.values()))))
    assert spread > 0.2  # (an error of the wrong density would be about this)


def test_the_within_material_covariance_is_the_pooled_unbiased_one() -> None:
    """stats.pooled_within_cov, the latent noise of one clip (the bootstrap's draws, every
    Mahalanobis distance): the covariance of clips around their own material's mean, pooled
    with one degree of freedom per material taken by its mean (few clips a material would
    otherwise read a smaller spread, and narrower intervals, than they have)."""
    from gmvh_core.analysis.stats import pooled_within_cov

    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, (3, 2)), rng.normal(5, 1, (4, 2))
    got = pooled_within_cov(np.vstack([a, b]), ["a"] * 3 + ["b"] * 4, ridge=0.0)
    want = (2 * np.cov(a.T) + 3 * np.cov(b.T)) / (7 - 2)
    assert np.allclose(got, want)


def test_a_part_some_held_out_clips_lack_still_counts_in_the_score() -> None:
    """ood.scaled_scores: only a part known for NO held-out clip is left out; one that some
    held-out clips lack (no plain backdrop above their bed) keeps its scale, and a clip far
    out in it alone is flagged."""
    from gmvh_core.analysis.ood import scaled_scores

    rng = np.random.default_rng(2)
    held = rng.lognormal(0.0, 0.3, (40, 3))
    held[::3, 2] = np.nan  # a third of the held-out clips lack the appearance part
    query = np.array([[1.0, 1.0, 30.0], [1.0, 1.0, np.nan]])
    score, thr, scales, _ = scaled_scores(held, query, 0.75, 0.05)
    assert np.isfinite(scales[0]).all()
    assert score[0] == pytest.approx(30.0 / scales[0, 2])
    assert score[0] > thr[0] and not score[1] > thr[1]


def test_a_clip_whose_tracking_failed_is_out_of_distribution(
    tiny_run: TinyRun, tmp_path: Path
) -> None:
    """FORMAT.md `ood`: the verdict is the score's flag, or tracking failed (fewer live track
    entries than the run's `min_alive`), or the force's level, or the view: a clip whose
    tracking failed is flagged whatever its score."""
    import shutil
    from dataclasses import replace

    from gmvh_core.analysis.estimate import EstimateConfig, estimate, load_estimator

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    run, cal = load_estimator(run_dir)
    cfg = EstimateConfig(video=tiny_run.data / "fine" / "c00", n_bootstrap=20)
    ok = estimate(run_dir, cfg, (run, cal))
    assert not ok["tracking_failed"]
    strict = replace(cal, config={**cal.config, "min_alive": 1.01})  # (no clip has 101%)
    rep = estimate(run_dir, cfg, (run, strict))
    assert rep["tracking_failed"] and rep["ood"]
    assert rep["ood_score"]["flag"] == ok["ood_score"]["flag"]
