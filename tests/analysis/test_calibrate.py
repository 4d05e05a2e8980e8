"""Calibration, bootstrap and OOD threshold on synthetic latents with known size."""

import json
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.analysis.bootstrap import estimate_latent
from gmvh_core.analysis.calibrate import (
    Calibration,
    CalibrationConfig,
    ClipForces,
    G,
    build_calibration,
)
from gmvh_core.analysis.stats import spearman
from gmvh_core.errors import GmvhError

SEEN = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.5, "e": 6.0}  # size mm
UNSEEN = {"u1": 1.5, "u2": 3.5, "u3": 5.0}
DENS = {"a": 800.0, "b": 1500.0, "c": 600.0, "d": 1200.0, "e": 1000.0}


def _clip_latent(rng: np.random.Generator, size_mm: float) -> np.ndarray:
    """Raw latent: log size along (1, 1, 0) with a scale and offset, small clip noise."""
    s = math.log(size_mm)
    return np.array([3 * s + 1, 3 * s - 2, 0.0]) + rng.normal(0, 0.15, 3)


def _embedding(seed: int = 0, far: bool = False):
    rng = np.random.default_rng(seed)
    raw, mats, splits = [], [], []
    for name, size in {**SEEN, **UNSEEN}.items():
        for k in range(20):
            raw.append(_clip_latent(rng, size))
            mats.append(name)
            splits.append(("train" if k < 16 else "val") if name in SEEN else "unseen")
    if far:  # a material off the size line (like wet sand): offset on z2
        for _ in range(10):
            raw.append(_clip_latent(rng, 3.0) + np.array([0, 0, 3.0]))
            mats.append("wet")
            splits.append("external")
    return np.array(raw), mats, splits


def _cal(raw, mats, splits, forces=None, mode="materials") -> Calibration:
    size = ({m: math.log(v) for m, v in {**SEEN, **UNSEEN}.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    cfg = CalibrationConfig(ood_mode=mode)
    return build_calibration(raw, mats, splits, size, dens, cfg, forces)


def test_calibration_uses_seen_only_and_sorts_unseen(tmp_path) -> None:
    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits)
    assert set(cal.size_known) == set(SEEN)  # unseen sizes never enter the fit
    assert cal.material_split["u1"] == "unseen" and cal.material_split["a"] == "seen"
    cal.save(tmp_path / "c.json")
    cal = Calibration.load(tmp_path / "c.json")
    est = {}
    for name, size in UNSEEN.items():
        z = cal.normalize(raw[np.asarray(mats) == name][0])
        e = estimate_latent(cal, z, n_bootstrap=100, seed=1)
        assert e.size is not None
        assert e.size.lo <= e.size.value <= e.size.hi
        assert e.size.lo - 0.3 < math.log(size) < e.size.hi + 0.3
        est[name] = e.size.value
        assert not e.ood
    assert spearman(np.array(list(est.values())), np.array(list(UNSEEN.values()))) == 1.0


def test_bootstrap_is_seeded_and_interval_grows_with_noise() -> None:
    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits)
    z = cal.normalize(raw[0])
    e1 = estimate_latent(cal, z, n_bootstrap=50, seed=3)
    e2 = estimate_latent(cal, z, n_bootstrap=50, seed=3)
    assert e1.size == e2.size
    wide = Calibration(**{**cal.__dict__, "within_cov": (np.asarray(cal.within_cov) * 25).tolist()})
    e3 = estimate_latent(wide, z, n_bootstrap=50, seed=3)
    assert e3.size is not None and e1.size is not None
    assert e3.size.hi - e3.size.lo > 2 * (e1.size.hi - e1.size.lo)


def test_the_intervals_say_what_they_leave_out() -> None:
    """Two seen materials: every draw refit on the same pair, and nothing said so; draws
    whose refit gave no fit were dropped in silence; one draw gave a one-point interval."""
    raw, mats, splits = _embedding()
    keep = np.isin(mats, ["a", "e", "u1"])
    two = _cal(raw[keep], [m for m, k in zip(mats, keep, strict=True) if k],
               [s for s, k in zip(splits, keep, strict=True) if k])  # fmt: skip
    e = estimate_latent(two, two.normalize(raw[0]), n_bootstrap=40, seed=1)
    assert e.interval_note is not None and "with 2 seen materials" in e.interval_note
    assert e.size is not None and e.size.draws == 40
    cal = _cal(raw, mats, splits)
    classes = Calibration(**{**cal.__dict__, "size_known": {"a": 0.0, "b": 0.0, "c": 0.0,
                                                            "d": 2.0, "e": 2.0}})  # fmt: skip
    e = estimate_latent(classes, cal.normalize(raw[0]), n_bootstrap=200, seed=1)
    assert e.size is not None and 0 < e.size.draws < 200  # (a resample of only a, b and c)
    assert e.interval_note == (
        f"size: {e.size.draws} of 200 draws gave a fit (the others drew seen materials "
        "without two values to fit); the interval is over those"
    )
    assert estimate_latent(cal, cal.normalize(raw[0]), n_bootstrap=50).interval_note is None
    with pytest.raises(GmvhError, match="1 bootstrap draws give no 5-95% interval"):
        estimate_latent(cal, cal.normalize(raw[0]), n_bootstrap=1)


def test_nearest_materials_are_the_k_nearest_nearest_first() -> None:
    """With more seen materials than k, the list is the k nearest in order: sorted on the
    negated distance it listed the farthest ones (and not the clip's own material)."""
    from gmvh_core.analysis.bootstrap import nearest_materials

    raw, mats, splits = _embedding()
    cal = _cal(raw, mats, splits)
    z = cal.normalize(raw[np.asarray(mats) == "a"][0])  # a clip of the smallest material
    near = nearest_materials(cal, z, k=3)
    assert [n for n, _, _ in near] == ["a", "b", "c"]  # sizes 1, 2, 3 mm of 1 .. 6
    dist = [d for _, d, _ in near]
    assert dist == sorted(dist) and dist[0] < 0.5 * dist[1]
    assert {s for _, _, s in near} == {"seen"}
    far = nearest_materials(cal, z, k=5)  # every seen one: the same order, extended
    assert [n for n, _, _ in far] == ["a", "b", "c", "d", "e"]
    assert [n for n, _, _ in nearest_materials(cal, z, k=1, seen=False)] == ["u1"]


def test_a_collapsed_latent_is_not_calibrated() -> None:
    """Every clip at one latent read "in distribution" at distance 0 of a threshold 0: a run's
    own is refused; a control's constant latent still calibrates (and scores n/a)."""
    from gmvh_core.analysis.calibrate import check_latent_spread

    raw, mats, splits = _embedding()
    train = np.asarray(splits) == "train"
    with pytest.raises(GmvhError, match="the latent is the same for all 80 seen-train clips"):
        check_latent_spread(np.ones_like(raw)[train], "run")
    check_latent_spread(raw[train], "run")
    assert _cal(np.ones_like(raw), mats, splits).latent_std == [1.0, 1.0, 1.0]
    # float32 copies of one clip read a std of 1.5e-8, over the 1e-8 the check took: passed
    same = np.tile(np.float32([0.3, -1.7, 2.9]), (80, 1)) * np.float32(1.0000001)
    with pytest.raises(GmvhError, match="the latent is the same for all 80 seen-train clips"):
        check_latent_spread(same.astype(np.float32), "run")
    # every material's clips one latent each (copies of one clip per material): refused too
    train_mats = [m for m, t in zip(mats, train, strict=True) if t]
    means = {m: raw[train][np.asarray(train_mats) == m].mean(axis=0) for m in set(train_mats)}
    copies = np.stack([means[m] for m in train_mats]).astype(np.float32)
    check_latent_spread(copies, "run")  # (without the materials: the clips differ)
    with pytest.raises(GmvhError, match="the training clips of every seen material have the same"):
        check_latent_spread(copies, "run", train_mats)
    check_latent_spread(raw[train], "run", train_mats)


def test_ood_flags_off_manifold_cluster_only() -> None:
    raw, mats, splits = _embedding(far=True)
    cal = _cal(raw, mats, splits)
    m = np.asarray(mats)
    flags = {}
    for name in ("wet", "u2", "c"):
        zs = cal.normalize(raw[m == name])
        flags[name] = np.mean([estimate_latent(cal, z, n_bootstrap=20).ood for z in zs])
    assert flags["wet"] == 1.0
    assert flags["u2"] <= 0.1 and flags["c"] <= 0.1
    assert set(cal.ood_thresholds) == {"materials", "clips"}
    assert cal.ood_thresholds["clips"] < cal.ood_thresholds["materials"]


DENS_ALL = {**DENS, "u1": 700.0, "u2": 1800.0, "u3": 900.0}


def _forces_of(mats: list[str], beta: float) -> tuple[np.ndarray, ClipForces]:
    """Forces F = 2 rho g H^2 d^beta (3% noise) of clips of `mats` at 6 cm, and what the
    calibration knows of them (sizes and densities of the seen materials only)."""
    rng = np.random.default_rng(0)
    true_size = {**SEEN, **UNSEEN}
    depth = np.full(len(mats), 0.06)
    rho = np.array([DENS_ALL[m] for m in mats])
    size = np.array([true_size[m] for m in mats])
    force = 2.0 * G * rho * depth**2 * size**beta * np.exp(rng.normal(0, 0.03, len(mats)))
    known = np.array([m in SEEN for m in mats])
    return force, ClipForces(force, depth, np.where(known, size, np.nan),
                             np.where(known, rho, np.nan))  # fmt: skip


def test_density_from_force_recovers_density() -> None:
    raw, mats, splits = _embedding()
    dens_all = DENS_ALL
    force, forces = _forces_of(mats, 0.1)
    cal = _cal(raw, mats, splits, forces)
    assert cal.force_law is not None
    assert cal.force_law.beta == pytest.approx(0.1, abs=0.05)
    got = {}
    for name in UNSEEN:
        i = int(np.flatnonzero(np.asarray(mats) == name)[0])
        e = estimate_latent(cal, cal.normalize(raw[i]), 50, 0, (float(force[i]), 0.06))
        assert e.density_force is not None
        got[name] = math.exp(e.density_force.value)
        assert got[name] == pytest.approx(dens_all[name], rel=0.15)
        assert e.density_force_note is None and not e.force_level_out
    # a force in mN read as N: still an estimate, but flagged with the likely cause
    i = int(np.flatnonzero(np.asarray(mats) == "u2")[0])
    e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (1000 * float(force[i]), 0.06))
    assert e.density_force is not None and e.force_level_out
    assert e.density_force_note is not None and "newtons" in e.density_force_note
    assert "above the largest" in e.density_force_note
    assert "the material is unlike the seen ones" in e.density_force_note  # (or it is that)
    # no drag force at all: no estimate, and the reason
    e = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (0.0, 0.06))
    assert e.density_force is None and not e.force_level_out
    assert e.density_force_note is not None and "mean force over the phase is 0 N" in (
        e.density_force_note
    )


def test_density_from_force_of_the_size_form_divides_out_the_size() -> None:
    """F = c rho d^beta g H^2 with a large beta (0.8), the size form forced: the density is
    the level less log c less beta log d. With + beta log d it came out a factor d^(2 beta)
    too large (1.9x for u1 at 1.5 mm, 13x for u3 at 5 mm)."""
    raw, mats, splits = _embedding()
    dens_all = DENS_ALL
    force, forces = _forces_of(mats, 0.8)
    cal = _cal_pcs(raw, mats, splits, forces, None, form="size")
    law = cal.force_law
    assert law is not None and law.form == "size"
    assert law.beta == pytest.approx(0.8, abs=0.05) and law.log_c == pytest.approx(
        math.log(2.0), abs=0.1
    )
    for name in UNSEEN:
        i = int(np.flatnonzero(np.asarray(mats) == name)[0])
        e = estimate_latent(cal, cal.normalize(raw[i]), 50, 0, (float(force[i]), 0.06))
        assert e.density_force is not None and e.density_force_form == "size"
        assert math.exp(e.density_force.value) == pytest.approx(dens_all[name], rel=0.15)


def test_bad_calibration_input() -> None:
    raw, mats, splits = _embedding()
    with pytest.raises(GmvhError, match="2 seen materials"):
        only_a = [s if m == "a" else "unseen" for m, s in zip(mats, splits, strict=True)]
        _cal(raw, mats, only_a)
    with pytest.raises(GmvhError, match="seen-train clips"):
        _cal(raw, mats, ["unseen"] * len(mats))
    # one training clip per seen material: no spread within a material to measure distances by
    first: dict[str, int] = {}
    for i, (m, sp) in enumerate(zip(mats, splits, strict=True)):
        if sp == "train":
            first.setdefault(m, i)
    one_each = [
        ("train" if first.get(m) == i else "val") if sp == "train" else sp
        for i, (m, sp) in enumerate(zip(mats, splits, strict=True))
    ]
    with pytest.raises(GmvhError, match="every seen material has 1 training clip"):
        _cal(raw, mats, one_each)
    one_each[max(first.values()) + 1] = "train"  # a second clip of one material is enough
    assert _cal(raw, mats, one_each).within_cov is not None


def test_density_only_groups_and_report() -> None:
    from gmvh_core.analysis.analyze import density_only_groups_report
    from gmvh_core.analysis.known import Known, density_only_groups

    base = {"size_mm": 5.0, "friction": 0.5, "density_kg_m3": 1000.0, "name": "base"}
    params = {
        "base": base,
        "heavy": {**base, "density_kg_m3": 2000.0, "name": "heavy"},
        "small": {**base, "size_mm": 3.0, "name": "small"},
    }
    groups = density_only_groups(params)
    assert groups == [["base", "heavy"]]
    unknown = {"name": "u", "size_mm": None, "friction": 0.5}  # (recorded: no size, density)
    assert density_only_groups({**params, "u": {**unknown, "density_kg_m3": 800.0},
                                "v": {**unknown, "density_kg_m3": None}}) == groups  # fmt: skip
    assert density_only_groups({**params, "w": {**base, "density_kg_m3": None}}) == groups
    rng = np.random.default_rng(0)
    mats = ["base"] * 10 + ["heavy"] * 10
    z = rng.normal(size=(20, 3))  # the video latent cannot tell them apart
    fd = np.log([1000.0] * 10 + [2000.0] * 10) + rng.normal(0, 0.05, 20)
    known = Known(density_kg_m3={"base": 1000.0, "heavy": 2000.0})
    rep = density_only_groups_report(z, fd, mats, known, groups)[0]
    assert rep["force_assignment_accuracy"] == 1.0
    assert rep["video_nearest_centroid_accuracy"] <= 0.8
    assert rep["force_density_estimate_kg_m3"]["heavy"] == pytest.approx(2000.0, rel=0.05)


def test_conformal_threshold_rank_and_bound() -> None:
    from gmvh_core.analysis.ood import conformal_threshold

    scores = np.arange(1.0, 20.0)  # n = 19: rank ceil(20 * 0.95) = 19, bound 1 - 19/20
    assert conformal_threshold(scores, 0.05) == (19.0, pytest.approx(0.05))
    thr, bound = conformal_threshold(scores, 0.2)  # rank 16
    assert thr == 16.0 and bound == pytest.approx(0.2)
    thr, bound = conformal_threshold(np.array([3.0, 1.0, 2.0]), 0.05)  # too few: the max
    assert thr == 3.0 and bound == pytest.approx(0.25)
    with pytest.raises(GmvhError, match="no held-out seen clips"):
        conformal_threshold(np.array([]), 0.05)


def test_held_out_scales_keep_a_part_that_runs_large_from_hiding_another() -> None:
    from gmvh_core.analysis.ood import conformal_threshold, scale_quantile, scaled_scores

    rng = np.random.default_rng(0)
    n = 39  # conformal rank 38 of 39 at alpha 0.05: bound 1 - 38/40 = 0.05
    # a latent part that runs larger on held-out clips than its seen-train unit (a latent that
    # generalizes worse than it fits), beside a part that does not
    held = np.column_stack([2.5 * rng.lognormal(0.0, 0.3, n), rng.lognormal(0.0, 0.3, n)])
    query = np.array([[2.5, 3.0]])  # a typical latent, a second part 3x its typical value
    one_scale, _ = conformal_threshold(held.max(axis=1), 0.05)  # every part in one unit
    assert query.max() < one_scale  # the latent's spread hides the second part
    score, thr, scales, bound = scaled_scores(held, query, 0.75, 0.05)
    assert score[0] > thr[0] and bound == pytest.approx(0.05)
    assert scales[0, 0] > scales[0, 1]  # each part over its own held-out quantile
    bag = np.vstack([held, query])
    assert scale_quantile(n) == 0.75  # 9 of 39 clips above it
    assert np.allclose(scales[0], np.quantile(bag, 0.75, axis=0))
    # fewer clips: lowered until 6 lie above it, never below the median
    assert scale_quantile(20) == pytest.approx(0.7) and scale_quantile(12) == 0.5
    assert scale_quantile(4) == 0.5 and scale_quantile(400, 0.9) == 0.9
    assert score[0] == pytest.approx((query[0] / scales[0]).max())


def test_scaled_scores_false_alarms_at_most_alpha_and_unknown_parts_left_out() -> None:
    from gmvh_core.analysis.ood import fit_ood_score, scaled_scores

    rng = np.random.default_rng(1)
    flags = []
    for _ in range(1500):  # exchangeable: the query is drawn as the held-out clips are
        bag = rng.lognormal(0.0, [0.2, 0.6, 1.0], (40, 3))
        bag[rng.random(40) < 0.3, 2] = np.nan  # a part some clips do not have
        score, thr, _, _ = scaled_scores(bag[:-1], bag[-1:], 0.75, 0.05)
        flags.append(score[0] > thr[0])
    assert 0.02 < np.mean(flags) <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / 1500)
    held = np.column_stack([rng.lognormal(0, 0.2, 20), np.full(20, np.nan)])
    score, _, scales, _ = scaled_scores(held, np.array([[1.0, 50.0]]), 0.75, 0.05)
    assert np.isnan(scales[0, 1]) and score[0] == pytest.approx(1.0 / scales[0, 0])
    z = rng.normal(size=(12, 2))
    with pytest.raises(GmvhError, match="scale quantile 0.2 is not in"):
        fit_ood_score(z[:8], z[8:], np.eye(2), 3, 0.05, q_max=0.2)


def _force_feats(rng: np.random.Generator, mats: list[str], off: dict[str, float]) -> np.ndarray:
    """Force features that follow size (as the relative fluctuation does), shifted for `off`."""
    sizes = {**SEEN, **UNSEEN, "wet": 3.0}
    f = np.array([[0.5 * math.log(sizes[m]), -3.0] for m in mats])
    f += rng.normal(0, 0.05, f.shape)
    f[:, 0] += np.array([off.get(m, 0.0) for m in mats])
    return f


def test_ood_score_sees_force_inconsistency_at_its_false_alarm_level() -> None:
    from gmvh_core.analysis.ood import ood_scores

    raw, mats, splits = _embedding()
    rng = np.random.default_rng(1)
    for _ in range(10):  # like wet sand: the video of a seen material, a force that is not
        raw = np.vstack([raw, _clip_latent(rng, 3.0)])
        mats.append("wet")
        splits.append("external")
    feats = _force_feats(rng, mats, {"wet": -0.8})
    size = ({m: math.log(v) for m, v in SEEN.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    cal = build_calibration(raw, mats, splits, size, dens, CalibrationConfig(), None, feats)
    o = cal.ood_score
    assert o is not None and o.n_heldout_force == 20 and o.bound_force == pytest.approx(1 / 21)
    z, m = cal.normalize(raw), np.asarray(mats)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    res = ood_scores(o, np.asarray(cal.ref_latents), z, inv, feats)
    video = ood_scores(o, np.asarray(cal.ref_latents), z, inv, None)
    assert res.flag[m == "wet"].mean() == 1.0  # the force part sees it
    assert video.flag[m == "wet"].mean() == 0.0  # the video alone does not
    held = np.isin(splits, ("val",))
    assert res.flag[held].mean() <= 0.05 and np.isnan(video.force).all()
    assert np.allclose(res.score, np.nanmax(res.scaled, axis=1))
    assert np.isfinite(res.scaled[:, [0, 3]]).all()  # latent and force in every score
    back = Calibration.load(cal.save(Path(tempfile.mkdtemp()) / "cal.json"))
    assert back.ood_score == o


def _friction_forces(seed: int = 0):
    """Forces whose per-unit-density level (a per-material factor, like friction) shows in the
    tracks' components but not in the latent: (raw, mats, splits, forces, pcs, force, rho)."""
    raw, mats, splits = _embedding(seed)
    rng = np.random.default_rng(seed + 1)
    names = sorted({*SEEN, *UNSEEN})
    level = dict(zip(names, rng.uniform(-0.8, 0.8, len(names)), strict=True))
    dens_all = {**DENS, "u1": 700.0, "u2": 1800.0, "u3": 900.0}
    rho = np.array([dens_all[m] for m in mats])
    c = np.array([level[m] for m in mats])
    depth = np.full(len(mats), 0.06)
    force = G * rho * depth**2 * np.exp(c + rng.normal(0, 0.03, len(mats)))
    pcs = np.stack([c + rng.normal(0, 0.05, len(mats)), rng.normal(0, 1, len(mats))], 1)
    seen = np.array([m in SEEN for m in mats])
    size = np.array([{**SEEN, **UNSEEN}[m] for m in mats])
    forces = ClipForces(force, depth, np.where(seen, size, np.nan), np.where(seen, rho, np.nan))
    return raw, mats, splits, forces, pcs, force, dens_all


def _cal_pcs(raw, mats, splits, forces, pcs, form="auto") -> Calibration:
    size = ({m: math.log(v) for m, v in {**SEEN, **UNSEEN}.items()}, "log_mm")
    dens = ({m: math.log(v) for m, v in DENS.items()}, "log_kg_m3")
    cfg = CalibrationConfig(force_form=form)
    return build_calibration(raw, mats, splits, size, dens, cfg, forces, track_pcs=pcs)


def test_force_law_form_is_chosen_on_seen_materials_and_reads_unseen_density() -> None:
    raw, mats, splits, forces, pcs, force, dens_all = _friction_forces()
    cal = _cal_pcs(raw, mats, splits, forces, pcs)
    law = cal.force_law
    assert law is not None and law.cv_rmse is not None
    assert set(law.cv_rmse) == {"size", "latent", "tracks"}
    # the level is in the tracks' components only: their form wins the seen-only CV
    assert law.form == "tracks"
    assert law.cv_rmse["tracks"] < 0.5 * min(law.cv_rmse["size"], law.cv_rmse["latent"])
    assert cal.ref_track_pcs is not None and len(cal.ref_track_pcs) == splits.count("train")
    for name in UNSEEN:
        i = int(np.flatnonzero(np.asarray(mats) == name)[0])
        e = estimate_latent(cal, cal.normalize(raw[i]), 50, 0, (float(force[i]), 0.06), pcs[i])
        assert e.density_force is not None and e.density_force_form == "tracks"
        assert math.exp(e.density_force.value) == pytest.approx(dens_all[name], rel=0.15)
        assert e.density_force.lo <= e.density_force.value <= e.density_force.hi
        # without the clip's components the estimate says it fell back to the latent form
        e2 = estimate_latent(cal, cal.normalize(raw[i]), 20, 0, (float(force[i]), 0.06))
        assert e2.density_force_form == "latent"
    # the saved calibration keeps the law, its CV table and the reference components
    with tempfile.TemporaryDirectory() as tmp:
        back = Calibration.load(cal.save(Path(tmp) / "c.json"))
    assert back.force_law == law and back.ref_track_pcs == cal.ref_track_pcs


def test_force_law_form_can_be_forced_and_unknown_forms_fail() -> None:
    raw, mats, splits, forces, pcs, *_ = _friction_forces()
    cal = _cal_pcs(raw, mats, splits, forces, pcs, form="size")
    assert cal.force_law is not None and cal.force_law.form == "size"
    no_pcs = _cal_pcs(raw, mats, splits, forces, None)
    assert no_pcs.force_law is not None and no_pcs.force_law.cv_rmse is not None
    assert "tracks" not in no_pcs.force_law.cv_rmse and no_pcs.force_law.form != "tracks"
    with pytest.raises(GmvhError, match="unknown force form 'pressure'"):
        _cal_pcs(raw, mats, splits, forces, pcs, form="pressure")


def test_force_bootstrap_refits_the_law_on_the_kept_reference_forces() -> None:
    """The calibration keeps the seen-train clips' forces, so each bootstrap draw refits the
    force law on its resampled materials: the density-from-force interval then carries the
    law's own uncertainty and is wider than with the law held fixed (as it was while the
    calibration did not keep them)."""
    raw, mats, splits, forces, pcs, force, dens_all = _friction_forces()
    cal = _cal_pcs(raw, mats, splits, forces, pcs)
    assert cal.ref_forces is not None
    assert {k: len(v) for k, v in cal.ref_forces.items()} == dict.fromkeys(
        ("force_n", "depth_m", "size_mm", "density"), splits.count("train")
    )
    fixed = Calibration(**{**cal.__dict__, "ref_forces": None})
    for name in UNSEEN:
        i = int(np.flatnonzero(np.asarray(mats) == name)[0])
        args = (50, 0, (float(force[i]), 0.06), pcs[i])
        e = estimate_latent(cal, cal.normalize(raw[i]), *args).density_force
        e0 = estimate_latent(fixed, fixed.normalize(raw[i]), *args).density_force
        assert e is not None and e0 is not None and e.value == e0.value
        assert e.hi - e.lo > 1.1 * (e0.hi - e0.lo)
        assert e.lo <= math.log(dens_all[name]) <= e.hi
    with tempfile.TemporaryDirectory() as tmp:
        assert Calibration.load(cal.save(Path(tmp) / "c.json")).ref_forces == cal.ref_forces


@pytest.mark.parametrize("text", ["{}", "[]", '{"force_law": 5}'])
def test_a_file_that_is_not_a_calibration_names_itself(tmp_path: Path, text: str) -> None:
    path = tmp_path / "calibration.json"
    path.write_text(text)
    with pytest.raises(GmvhError, match="not a calibration file") as err:
        Calibration.load(path)
    assert str(path) in str(err.value)


def test_leave_one_out_false_alarms_see_what_the_in_sample_rate_cannot() -> None:
    """With fewer than 1/alpha held-out clips the threshold is their largest score, so scored
    in-sample none can be flagged; scored against the others, an outlying clip is."""
    from gmvh_core.analysis.ood import OodScore, leave_one_out_flags, loo_false_alarms

    rng = np.random.default_rng(4)
    held = np.abs(rng.normal(1.0, 0.2, size=(12, 3)))
    held[5] = [9.0, 1.0, 1.0]  # one held-out clip far out in its latent part
    rows = [[float(v) for v in r] for r in held]
    o = OodScore(alpha=0.05, k=3, latent_unit=1.0, threshold_video=0.0, bound_video=0.0,
                 n_heldout_video=12, heldout_video=rows)  # fmt: skip
    from gmvh_core.analysis.ood import scaled_scores

    score, thr, _, _ = scaled_scores(held, held, o.scale_quantile, o.alpha)
    assert not (score > thr).any()  # in-sample: 0 by construction
    flags = leave_one_out_flags(o)
    assert flags.tolist() == [i == 5 for i in range(12)]
    assert loo_false_alarms(o) == {"video": [1, 12]}  # no held-out force parts: video only
    assert loo_false_alarms(None) is None


def test_force_law_cv_skips_a_material_without_usable_force_and_holds_out_its_size() -> None:
    """A seen material whose clips have no force (no depth at ingest) is no fold, rather than
    emptying the table (so "auto" fell back to the size form); and the size form's folds
    refit the size regression without the held-out material."""
    from gmvh_core.analysis.calibrate import cross_validate_law, fit_property, ridge_predict

    raw, mats, splits, forces, pcs, *_ = _friction_forces()
    full = _cal_pcs(raw, mats, splits, forces, pcs).force_law
    assert full is not None and set(full.cv_rmse or {}) == {"size", "latent", "tracks"}
    gone = sorted(SEEN)[0]
    no_force = np.where(np.asarray(mats) == gone, np.nan, forces.force_n)
    cut = ClipForces(no_force, forces.depth_m, forces.size_mm, forces.density)
    law = _cal_pcs(raw, mats, splits, cut, pcs).force_law
    assert law is not None and set(law.cv_rmse or {}) == {"size", "latent", "tracks"}
    assert law.form == "tracks"
    # the size form: held out with its size regression, or (as before) with one fit on all
    train = [i for i, s in enumerate(splits) if s == "train"]
    tf = ClipForces(*(np.asarray(getattr(forces, k))[train] for k in ("force_n", "depth_m",
                    "size_mm", "density")))  # fmt: skip
    tm, z = [mats[i] for i in train], raw[train]
    cfg = CalibrationConfig()
    known = {m: math.log(v) for m, v in SEEN.items()}
    w = fit_property(z, tm, known, cfg)
    assert w is not None
    once = cross_validate_law(tf, tm, cfg.ridge, ridge_predict(w, z), z, None)
    held = cross_validate_law(tf, tm, cfg.ridge, ridge_predict(w, z), z, None, known, cfg)
    assert set(once) == set(held) == {"size", "latent"}
    assert held["latent"] == once["latent"] and held["size"] != once["size"]


def test_an_appearance_no_seen_clip_shows_is_left_out_not_scaled_by_nothing() -> None:
    """Seen-train clips whose beds never open a hole (all 0) give no unit for the part: it is
    left out (n/a), not read as 4e17 'typical values' for a clip that does."""
    from gmvh_core.analysis.ood import fit_ood_score

    rng = np.random.default_rng(2)
    ref_z, held_z = rng.normal(size=(20, 2)), rng.normal(size=(8, 2))
    ref_a, held_a = np.zeros((20, 2)), np.zeros((8, 2))
    held_a[0] = [0.4, 0.1]
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_a=ref_a, held_a=held_a)
    assert o.appearance_ref is None and o.appearance_unit is None
    assert all(row[2] is None for row in o.heldout_video)  # the appearance column: unknown
    ref_a[:, 0] = rng.lognormal(0, 0.3, 20)  # a part the seen clips do show is kept
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.05, ref_a=ref_a, held_a=held_a)
    assert o.appearance_unit is not None and o.appearance_unit > 1e-6


def test_a_part_most_seen_clips_read_0_has_a_unit_of_its_values_not_1e9() -> None:
    """Beds of which most seen-train clips open no hole gave the appearance part a unit of
    1e-9 (the median): an estimate printed a held-out scale of 2.1e9. The unit is now the
    median of the positive values, and the scores and flags are the same under either unit."""
    from gmvh_core.analysis.ood import fit_ood_score, ood_scores

    rng = np.random.default_rng(4)
    ref_z, held_z = rng.normal(size=(30, 2)), rng.normal(size=(12, 2))
    ref_a, held_a = np.zeros((30, 1)), np.zeros((12, 1))
    ref_a[:6, 0] = rng.uniform(0.5, 1.5, 6)  # 6 of 30 beds open holes
    held_a[:3, 0] = rng.uniform(0.5, 1.5, 3)
    o = fit_ood_score(ref_z, held_z, np.eye(2), 3, 0.1, ref_a=ref_a, held_a=held_a)
    assert o.appearance_unit is not None and 0.1 < o.appearance_unit < 10
    held_parts = np.array([row[2] for row in o.heldout_video], dtype=float)
    assert np.nanmax(held_parts) < 100
    z = rng.normal(size=(5, 2))
    a = np.array([[0.0], [0.3], [1.0], [3.0], [math.nan]])
    got = ood_scores(o, ref_z, z, np.eye(2), None, None, a)
    unit = o.appearance_unit
    rows = [[r[0], r[1], None if r[2] is None else r[2] * unit / 1e-9] for r in o.heldout_video]
    tiny_unit = replace(o, appearance_unit=1e-9, heldout_video=rows)  # (as it was fit before)
    old = ood_scores(tiny_unit, ref_z, z, np.eye(2), None, None, a)
    assert np.allclose(got.score, old.score) and (got.flag == old.flag).all()
    assert np.nanmax(got.scales[:, 2]) < 100


def test_a_calibration_with_unknown_force_values_loads_back(tmp_path: Path) -> None:
    """Clips without force or materials without a catalog size are NaN in ref_forces (by
    design): the field check refused the file gmvh had just written (found by a review)."""
    rng = np.random.default_rng(0)
    mats = [m for m in "abc" for _ in range(8)]
    splits = (["train"] * 6 + ["val", "test"]) * 3
    raw = rng.normal(size=(24, 4)) + np.repeat(np.arange(3), 8)[:, None]
    force = rng.uniform(1, 2, 24)
    force[0] = math.nan  # a video-only clip
    forces = ClipForces(force, np.full(24, 0.02), np.full(24, math.nan), np.full(24, 1500.0))
    cal = build_calibration(raw, mats, splits, ({"a": 0.0, "b": 0.7, "c": 1.1}, "log_mm"),
                            ({"a": 7.3, "b": 7.3, "c": 7.3}, "log_kg_m3"), CalibrationConfig(),
                            forces)  # fmt: skip
    path = cal.save(tmp_path / "calibration.json")
    text = path.read_text()
    assert "NaN" not in text and json.loads(text, parse_constant=_refuse)["ref_forces"]
    assert json.loads(text)["ref_forces"]["force_n"][0] is None  # (standard JSON: null)
    back = Calibration.load(path)
    assert back.ref_forces is not None and math.isnan(back.ref_forces["force_n"][0])
    assert np.isfinite(back.ref_forces["force_n"][1:]).all()  # (only the unknown one)


def _refuse(token: str) -> None:
    raise ValueError(f"{token} is not JSON")


def test_the_force_level_warning_says_which_error_it_measures_by() -> None:
    """With too few seen materials for a leave-one-out error, the warning called the force
    law's in-sample fit residual its "held-out error"."""
    from gmvh_core.analysis.bootstrap import force_level_check
    from gmvh_core.analysis.calibrate import ForceLaw

    known = {"a": math.log(500.0), "b": math.log(900.0)}
    far = math.log(30000.0)
    fit_only = ForceLaw(log_c=0.0, beta=0.0, rmse=0.08, n_clips=8, cv_rmse={})
    line = force_level_check(fit_only, "size", far, known)
    assert line is not None and "the force law's fit error (in-sample: too few seen" in line
    held = ForceLaw(log_c=0.0, beta=0.0, rmse=0.08, n_clips=8, cv_rmse={"size": 0.3})
    line = force_level_check(held, "size", far, known)
    assert line is not None and "the force law's held-out error is 0.30" in line
    assert force_level_check(held, "size", math.log(700.0), known) is None  # (inside: no word)


def test_a_latent_larger_than_its_within_material_spread_is_said(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A latent of 20 over 3 seen materials of 3 training clips (6 degrees of freedom) gave
    distances 20 times those at l = 4, with no word."""
    raw, mats, splits = _embedding()
    keep = [i for i, (m, s) in enumerate(zip(mats, splits, strict=True))
            if m in ("a", "b", "c") and (s != "train" or i % 20 < 3)]  # fmt: skip
    rng = np.random.default_rng(1)
    wide = np.column_stack([raw[keep], rng.normal(size=(len(keep), 17))])
    sub_m, sub_s = [mats[i] for i in keep], [splits[i] for i in keep]
    with caplog.at_level("WARNING"):
        _cal(wide, sub_m, sub_s)
    assert "rests on 6 degrees of freedom (9 training clips of 3 seen materials) for a latent " \
        "of 20" in caplog.text  # fmt: skip
    caplog.clear()
    with caplog.at_level("WARNING"):
        _cal(raw, mats, splits)  # (16 clips each of 5 materials, l = 3: no word)
    assert "degrees of freedom" not in caplog.text


def test_clip_rho_orders_single_clips_not_the_means() -> None:
    from gmvh_core.analysis.evaluate import clip_rho, per_material, rho_on

    truth = {"u1": 1.0, "u2": 2.0, "u3": 3.0, "seen": 9.0}
    mats = ["u1"] * 3 + ["u2"] * 3 + ["u3"] * 3 + ["seen"] * 2
    # every material's mean in order, but its clips spread over the others' ranges
    pred = np.array([0.0, 1.0, 2.6, 1.5, 2.0, 2.5, 1.2, 3.0, 4.5, 0.0, 0.0])
    names = ["u1", "u2", "u3"]
    assert rho_on(per_material(pred, mats), truth, names) == pytest.approx(1.0)
    got = clip_rho(pred, mats, truth, names)  # (the seen clips are left out)
    want = spearman(pred[:9], np.repeat([1.0, 2.0, 3.0], 3))
    assert got == pytest.approx(want) and 0.0 < got < 0.9
    pred[1] = math.nan  # a clip without an estimate is left out, not ranked
    assert clip_rho(pred, mats, truth, names) == pytest.approx(
        spearman(np.delete(pred[:9], 1), np.delete(np.repeat([1.0, 2.0, 3.0], 3), 1))
    )


def test_paired_clip_bootstrap_tells_a_better_order_from_a_tie() -> None:
    from gmvh_core.analysis.evaluate import paired_clip_bootstrap

    rng = np.random.default_rng(0)
    truth = {"u1": 1.0, "u2": 2.0, "u3": 3.0, "u4": 4.0}
    keys = [f"{m}/c{i}" for m in truth for i in range(20)]
    size = np.array([truth[k.split("/")[0]] for k in keys])
    good = dict(zip(keys, size + rng.normal(0, 0.3, len(keys)), strict=True))
    poor = dict(zip(keys, size + rng.normal(0, 2.0, len(keys)), strict=True))
    r = paired_clip_bootstrap(good, poor, truth, 500, seed=1)
    assert r["clips"] == 80 and r["lo"] > 0 and r["share_above"] > 0.99
    assert r["lo"] <= r["diff"] <= r["hi"]
    assert r == paired_clip_bootstrap(good, poor, truth, 500, seed=1)  # seeded
    tie = paired_clip_bootstrap(good, dict(good), truth, 500, seed=1)
    assert tie["diff"] == 0.0 and tie["lo"] == 0.0 == tie["hi"] and tie["share_above"] == 0.0
    # only the clips both sides have, of materials with a truth; under 3 materials: no rank
    part = paired_clip_bootstrap(good, {k: v for k, v in poor.items() if "u4" not in k},
                                 truth, 100, seed=1)  # fmt: skip
    assert part["clips"] == 60
    few = paired_clip_bootstrap(good, good, {"u1": 1.0, "u2": 2.0}, 100, seed=1)
    assert few["clips"] == 40 and math.isnan(few["diff"]) and math.isnan(few["lo"])
