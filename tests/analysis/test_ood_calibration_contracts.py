"""Contracts of the OOD score and threshold (ood.py), the calibration on the seen materials
(calibrate.py) and the bootstrap intervals (bootstrap.py), each number computed here from
its definition in the docstrings and docs/FORMAT.md, not with the code under test."""

import math

import numpy as np
import pytest

from gmvh_core.analysis.bootstrap import bootstrap_draws, estimate_latent, force_level_check
from gmvh_core.analysis.calibrate import (
    Calibration,
    CalibrationConfig,
    ForceLaw,
    G,
    build_calibration,
    fit_force_law,
)
from gmvh_core.analysis.ood import (
    OodScore,
    fit_ood_score,
    force_features,
    loo_false_alarms,
    ood_scores,
    scaled_scores,
)

SIZES = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.5, "e": 6.0}  # seen, mm
DENS = {"a": 800.0, "b": 1500.0, "c": 600.0, "d": 1200.0, "e": 1000.0}  # kg/m^3


def _embedding(seed: int = 0, clips: int = 10, held: tuple[str, ...] = ("val", "val", "test")):
    """Raw latents [K, 3] on one size line; each material's last clips are held out."""
    rng = np.random.default_rng(seed)
    raw, mats, splits = [], [], []
    for name, size in SIZES.items():
        for k in range(clips):
            s = math.log(size)
            raw.append(np.array([3 * s + 1, 3 * s - 2, 0.0]) + rng.normal(0, 0.15, 3))
            mats.append(name)
            back = clips - k
            splits.append(held[-back] if back <= len(held) else "train")
    return np.array(raw), mats, splits


def _cal(raw: np.ndarray, mats: list[str], splits: list[str], **cfg: object) -> Calibration:
    size = ({m: math.log(v) for m, v in SIZES.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    return build_calibration(raw, mats, splits, size, dens, CalibrationConfig(**cfg))  # type: ignore[arg-type]


def _mean_knn(ref: np.ndarray, q: np.ndarray, inv: np.ndarray, k: int) -> float:
    """Mean Mahalanobis distance of one query [l] to its k nearest rows of ref [K, l]."""
    d = np.sqrt(np.einsum("ki,ij,kj->k", q - ref, inv, q - ref))
    return float(np.sort(d)[:k].mean())


def _loo_median(ref: np.ndarray, inv: np.ndarray, k: int) -> float:
    """Median over rows of their mean distance to the k nearest OTHER rows."""
    return float(np.median([_mean_knn(np.delete(ref, i, 0), ref[i], inv, k)
                            for i in range(len(ref))]))  # fmt: skip


def _nbr_part(ref_z, ref_f, z, f, k, scale, one_sided=False) -> np.ndarray:
    """Norm of (f - mean f of the k latent-nearest refs) / scale, per query (Euclidean)."""
    out = []
    for zi, fi in zip(z, f, strict=True):
        idx = np.argsort(np.linalg.norm(ref_z - zi, axis=1))[:k]
        res = fi - ref_f[idx].mean(axis=0)
        res = np.maximum(res, 0.0) if one_sided else res
        out.append(float(np.sqrt(((res / np.asarray(scale)) ** 2).sum())))
    return np.array(out)


def test_both_ood_thresholds_are_the_configured_quantile_of_their_held_out_distances() -> None:
    """calibration.json `ood_thresholds`: "clips" is the ood_quantile of the held-out seen
    clips' kNN distances to the seen-train clips, "materials" that of each seen material's
    clips to the other materials'; `ood_threshold` is the configured mode's."""
    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits, ood_mode="clips", ood_quantile=0.8, knn=3)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref, ref_m = np.asarray(cal.ref_latents), np.asarray(cal.ref_materials)
    held = cal.normalize(raw[np.isin(splits, ("val", "test"))])
    clips = [_mean_knn(ref, q, inv, 3) for q in held]
    per_mat = [_mean_knn(ref[ref_m != m], q, inv, 3) for m in SIZES for q in ref[ref_m == m]]
    assert cal.ood_thresholds["clips"] == pytest.approx(np.quantile(clips, 0.8))
    assert cal.ood_thresholds["materials"] == pytest.approx(np.quantile(per_mat, 0.8))
    assert cal.ood_threshold == cal.ood_thresholds["clips"]


def test_test_clips_are_held_out_and_no_held_out_clip_leaves_the_materials_threshold() -> None:
    """build_calibration: the held-out sample is the seen val AND test clips; a split with
    none still calibrates, with the "materials" threshold only and no OOD score."""
    raw, mats, splits = _embedding(held=("val", "test", "test"))
    cal = _cal(raw, mats, splits)
    assert cal.ood_score is not None and cal.ood_score.n_heldout_video == 15
    train_only = _cal(raw, mats, ["train"] * len(mats))
    assert set(train_only.ood_thresholds) == {"materials"} and train_only.ood_score is None


def test_the_latent_unit_is_the_median_leave_one_out_distance_of_seen_train_clips() -> None:
    """OodScore.latent_unit: the median over seen-train clips of their mean Mahalanobis
    distance to the k nearest OTHER seen-train clips (k capped at the others' count)."""
    rng = np.random.default_rng(0)
    inv = np.diag([1.0, 4.0])
    ref_z, held_z = rng.normal(size=(20, 2)), rng.normal(size=(8, 2))
    o = fit_ood_score(ref_z, held_z, inv, 3, 0.05)
    assert o.latent_unit == pytest.approx(_loo_median(ref_z, inv, 3))
    few = fit_ood_score(ref_z[:4], held_z, inv, 5, 0.05)  # 4 clips, k 5: the 3 others
    assert math.isfinite(few.latent_unit)
    assert few.latent_unit == pytest.approx(_loo_median(ref_z[:4], inv, 3))


def test_the_motion_part_is_the_standardized_knn_distance_in_its_seen_train_unit() -> None:
    """ood.py motion part: statistics standardized by the seen-train mean and std (rows with
    a NaN left out), the mean distance to the k nearest seen-train clips, over the median
    leave-one-out distance of those clips."""
    rng = np.random.default_rng(1)
    ref_z, held_z = rng.normal(size=(25, 2)), rng.normal(size=(10, 2))
    ref_m = rng.normal([1.0, 5.0, -2.0], [0.5, 3.0, 0.1], (25, 3))
    ref_m[0, 1] = math.nan  # a clip whose tracks gave no statistic
    held_m = rng.normal([1.0, 5.0, -2.0], [0.5, 3.0, 0.1], (10, 3))
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_m=ref_m, held_m=held_m)
    good = ref_m[1:]
    mean, std = good.mean(axis=0), good.std(axis=0)
    zs = (good - mean) / std
    unit = _loo_median(zs, np.eye(3), 3)
    assert o.motion_mean == pytest.approx(mean.tolist())
    assert o.motion_unit == pytest.approx(unit)
    q = np.array([[1.2, 9.0, -2.1], [0.0, 0.0, 0.0]])
    res = ood_scores(o, ref_z, rng.normal(size=(2, 2)), np.eye(2), None, q)
    want = [_mean_knn(zs, (row - mean) / std, np.eye(3), 3) / unit for row in q]
    assert res.motion == pytest.approx(want)


def test_force_parts_use_the_train_clips_with_force_and_their_own_bound() -> None:
    """The force part is the residual of the clip's force features from its latent
    neighbours among the seen-train clips WITH force (force_ref_index), over force_scale and
    in units of force_unit; `n_heldout_force` counts the held-out clips with force, and a
    clip with force gets the video + force threshold's bound, one without the video one's."""
    rng = np.random.default_rng(2)
    ref_z, held_z = rng.normal(size=(30, 2)), rng.normal(size=(12, 2))

    def feats(z: np.ndarray) -> np.ndarray:
        return np.column_stack([z[:, 0], -z[:, 1]]) + rng.normal(0, 0.1, (len(z), 2))

    ref_f, held_f = feats(ref_z), feats(held_z)
    ref_f[:6] = math.nan  # seen-train clips without force
    held_f[:3] = math.nan
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_f=ref_f, held_f=held_f)
    assert o.force_ref_index == list(range(6, 30))
    assert o.n_heldout_force == 9 and o.heldout_force is not None and len(o.heldout_force) == 9
    assert o.force_unit is not None and o.force_scale is not None
    z = rng.normal(size=(4, 2))
    f = feats(z)
    f[1] = math.nan
    res = ood_scores(o, ref_z, z, np.eye(2), f)
    ok = np.isfinite(f).all(axis=1)
    want = _nbr_part(ref_z[6:], ref_f[6:], z[ok], f[ok], 3, o.force_scale) / o.force_unit
    assert res.force[ok] == pytest.approx(want) and np.isnan(res.force[1])
    assert o.bound_force == pytest.approx(1 - 9 / 10) and o.bound_video == pytest.approx(1 / 13)
    assert res.bound[ok] == pytest.approx([o.bound_force] * 3)
    assert res.bound[1] == pytest.approx(o.bound_video)


def test_appearance_parts_use_the_train_clips_that_have_one_and_unknown_parts_no_scale() -> None:
    """The appearance part compares the clip with its latent neighbours among the seen-train
    clips whose appearance is known (appearance_ref_index), one-sided; a clip whose part is
    not known has no scale for it (`part_scales` null)."""
    rng = np.random.default_rng(3)
    ref_z, held_z = rng.normal(size=(30, 2)), rng.normal(size=(12, 2))
    ref_a = (1 + ref_z[:, :1] ** 2) * rng.lognormal(0, 0.2, (30, 1))
    held_a = (1 + held_z[:, :1] ** 2) * rng.lognormal(0, 0.2, (12, 1))
    ref_a[:6] = math.nan  # no plain backdrop above these beds
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_a=ref_a, held_a=held_a)
    assert o.appearance_ref_index == list(range(6, 30)) and o.appearance_scale is not None
    assert o.appearance_unit is not None
    z = rng.normal(size=(4, 2))
    a = 1 + z[:, :1] ** 2 + np.array([[2.0], [0.0], [5.0], [0.0]])
    a[3] = math.nan
    res = ood_scores(o, ref_z, z, np.eye(2), None, None, a)
    want = _nbr_part(ref_z[6:], ref_a[6:], z[:3], a[:3], 3, o.appearance_scale, True)
    assert res.appearance[:3] == pytest.approx(want / o.appearance_unit)
    assert np.isnan(res.appearance[3]) and np.isnan(res.scales[3, 2])
    assert np.isfinite(res.scales[:3, 2]).all() and np.isnan(res.scales[:, 3]).all()


def test_a_part_known_for_k_or_fewer_seen_train_clips_is_left_out() -> None:
    """fit_ood_score: a part whose seen-train clips are too few (k or fewer known) is left
    out; with one more it is fit."""
    rng = np.random.default_rng(4)
    ref_z, held_z = rng.normal(size=(20, 2)), rng.normal(size=(8, 2))
    ref_a, held_a = rng.lognormal(0, 0.3, (20, 1)), rng.lognormal(0, 0.3, (8, 1))
    ref_a[3:] = math.nan  # 3 known, k = 3
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_a=ref_a, held_a=held_a)
    assert o.appearance_ref is None and o.appearance_unit is None
    ref_a[3] = 1.0
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_a=ref_a, held_a=held_a)
    assert o.appearance_ref_index == [0, 1, 2, 3]


def test_with_12_held_out_clips_each_part_is_scaled_by_its_median() -> None:
    """scale_quantile over n held-out clips: with 12 the 75th percentile is lowered to the
    median (6 above it), counted over the 12 and the clip; the video threshold of the file
    uses the same quantile over the 12 alone, and its bound is 1 - 12/13."""
    rng = np.random.default_rng(5)
    held = rng.lognormal(0, 0.4, (12, 2))
    query = np.array([[1.0, 2.0]])
    _, _, scales, _ = scaled_scores(held, query, 0.75, 0.05)
    assert scales[0] == pytest.approx(np.quantile(np.vstack([held, query]), 0.5, axis=0))
    ref_z, held_z = rng.normal(size=(20, 2)), rng.normal(size=(12, 2))
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05)
    lat = o.heldout_parts()[:, 0]
    assert o.threshold_video == pytest.approx(lat.max() / np.median(lat))  # rank 12 of 12
    assert o.bound_video == pytest.approx(1 / 13)


def _score(rows: list[list[float | None]]) -> OodScore:
    return OodScore(alpha=0.05, k=3, latent_unit=1.0, threshold_video=0.0, bound_video=0.0,
                    n_heldout_video=len(rows), heldout_video=rows)  # fmt: skip


def test_leave_one_out_flags_a_clip_only_above_the_others_threshold() -> None:
    """loo_false_alarms: a clip is flagged when its score is ABOVE (as OodResult.flag) the
    threshold of the others: held-out clips of equal parts flag none; one held-out clip has
    no others, and reads 0 of 0."""
    same: list[list[float | None]] = [[1.0, 1.0, 1.0] for _ in range(10)]
    assert loo_false_alarms(_score(same)) == {"video": [0, 10]}
    assert loo_false_alarms(_score([[1.0, 2.0, 3.0]])) == {"video": [0, 0]}


def test_force_features_are_log_relative_fluctuation_and_log_mse() -> None:
    """ood.force_features: log(std/mean) of the phase force and log MSE of the prediction;
    a clip whose force is not known (NaN) is a NaN row."""
    force = np.array([[1.0, 3.0, 1.0, 3.0], [2.0, 2.0, 4.0, math.nan]])
    pred = np.array([[0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    target = np.zeros((2, 4))
    got = force_features(force, pred, target)
    assert got[0] == pytest.approx([math.log(1.0 / 2.0), math.log(0.5)])
    assert np.isnan(got[1]).all()


def test_one_size_gives_a_size_law_at_the_mean_level() -> None:
    """ForceLaw: with every clip of one size the exponent is 0 and log c the mean of
    log(F / (g H^2 rho)) over the clips."""
    rho = np.array([800.0, 1200.0, 1000.0, 900.0])
    depth = np.full(4, 0.05)
    level = np.array([0.1, 0.5, 0.3, 0.7])
    force = G * rho * depth**2 * np.exp(level)
    law = fit_force_law(force, depth, np.full(4, 2.0), rho)
    assert law is not None and law.beta == 0.0
    assert law.log_c == pytest.approx(level.mean())
    assert law.rmse == pytest.approx(float(np.std(level)))


def test_the_bootstrap_draws_follow_the_seed() -> None:
    """FORMAT.md: the intervals depend on the bootstrap's `seed`: other seeds draw other
    intervals, and an estimate's interval is that of its seed's draws."""
    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits)
    z = cal.normalize(raw[mats.index("c")])
    d1, d2 = bootstrap_draws(cal, z, 30, 1, None), bootstrap_draws(cal, z, 30, 2, None)
    assert not np.allclose(d1[:, 0], d2[:, 0])
    e = estimate_latent(cal, z, n_bootstrap=30, seed=2)
    assert e.size is not None
    assert (e.size.lo, e.size.hi) == pytest.approx(tuple(np.quantile(d2[:, 0], [0.05, 0.95])))


def test_the_estimates_ood_distance_takes_the_calibrations_k() -> None:
    """PropertyEstimate.ood_distance: the mean distance to the `knn` nearest seen-train
    clips of the calibration's own config (here 2, not the default 5)."""
    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits, knn=2)
    z = cal.normalize(raw[mats.index("b")] + np.array([0.5, -0.5, 0.3]))
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    e = estimate_latent(cal, z, n_bootstrap=20)
    assert e.ood_distance == pytest.approx(_mean_knn(np.asarray(cal.ref_latents), z, inv, 2))


def test_a_density_just_outside_the_seen_range_is_not_a_force_level_warning() -> None:
    """bootstrap.py: a density from force is flagged only more than LEVEL_ERRORS held-out
    errors AND more than a factor 3 outside the seen range: twice the densest seen material,
    with a small held-out error, is a new dense material, not a unit error."""
    known = {"a": math.log(500.0), "b": math.log(900.0)}
    law = ForceLaw(log_c=0.0, beta=0.0, rmse=0.05, n_clips=8, cv_rmse={"size": 0.05})
    assert force_level_check(law, "size", math.log(1800.0), known) is None
    assert force_level_check(law, "size", math.log(900.0 * 3.5), known) is not None


def test_a_calibration_of_the_wrong_shape_names_the_file_and_the_field() -> None:
    """Calibration.check_shapes: reference track components of another clip count, or a
    latent std that is not positive, are refused naming the file."""
    from dataclasses import replace

    from gmvh_core.errors import GmvhError

    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits)
    bad_pcs = replace(cal, ref_track_pcs=[[0.0, 1.0]] * 3)
    with pytest.raises(GmvhError, match="ref_track_pcs must be 35 rows") as err:
        bad_pcs.check_shapes("RUN/calibration.json")
    assert "RUN/calibration.json" in str(err.value)
    zero = replace(cal, latent_std=[1.0, 0.0, 1.0])
    with pytest.raises(GmvhError, match="latent_std must be positive"):
        zero.check_shapes("RUN/calibration.json")


def test_settings_leave_out_what_this_gmvh_no_longer_has_and_are_used() -> None:
    """Calibration.settings: a config key this gmvh does not know is left out; `min_materials`
    is the fewest seen materials with a value a regression is fit on."""
    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits, knn=4)
    old = Calibration(**{**cal.__dict__, "config": {**cal.config, "a_gone_setting": 1}})
    assert old.settings().knn == 4
    assert _cal(raw, mats, splits, min_materials=6).size_weights is None  # 5 seen materials


def test_auto_form_skips_a_form_whose_held_out_error_is_not_known() -> None:
    """choose_form "auto": the smallest finite cross-validated error (a null in the file,
    NaN, is not the smallest)."""
    from gmvh_core.analysis.calibrate import choose_form

    law = ForceLaw(0.0, 0.0, 0.1, 10, cv_rmse={"size": math.nan, "latent": 0.3, "tracks": 0.5})
    assert choose_form(law, "auto") == "latent"


def test_a_force_law_without_its_held_out_errors_is_stale() -> None:
    """Calibration.stale: a force law that predates `cv_rmse` (the tracks form) is made again."""
    from dataclasses import replace

    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits)
    assert cal.stale() is None
    old = replace(cal, force_law=ForceLaw(0.0, 0.0, 0.1, 10))
    assert old.stale() == "predates the force law's tracks form"
