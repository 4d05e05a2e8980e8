"""Motion statistics of tracked grids (motion.py) and the motion part of the OOD score."""

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.analysis.calibrate import Calibration, CalibrationConfig, build_calibration
from gmvh_core.analysis.motion import (
    LAG,
    MIN_EDGES,
    MOTION_FEATURES,
    clip_motion_features,
    grid_edges,
    motion_features,
)
from gmvh_core.analysis.ood import fit_motion, ood_scores
from gmvh_core.errors import GmvhError

ROWS, COLS, STEPS = 12, 12, 40
TOP10, KURT, COHERENT = (MOTION_FEATURES.index(n) for n in
                         ("strain_top10", "log_strain_kurtosis", "coherent_fraction"))  # fmt: skip


def _tracks(disp, rng: np.random.Generator, noise: float = 1e-4) -> np.ndarray:
    """Featurized tracks [3, T, R, N] of a grid moved by disp(r, n) -> (dx, dy) per step."""
    r, n = np.meshgrid(np.arange(ROWS), np.arange(COLS), indexing="ij")
    x0 = np.stack([r / ROWS * 2 - 1, n / COLS * 2 - 1]).astype(float)  # 2 R N
    step = np.stack(disp(r, n)).astype(float)  # 2 R N
    t = np.arange(STEPS)[None, :, None, None]
    pos = x0[:, None] + step[:, None] * t + rng.normal(0, noise, (2, STEPS, ROWS, COLS))
    return np.concatenate([pos, np.ones((1, STEPS, ROWS, COLS))]).astype(np.float32)


def _blocks(rng: np.random.Generator, speed: float = 0.01, noise: float = 1e-4) -> np.ndarray:
    """Two rigid blocks (columns below / above the middle) sliding past each other."""
    return _tracks(lambda r, n: (np.where(n < COLS // 2, speed, 0.3 * speed), 0.0 * n), rng,
                   noise)  # fmt: skip


def _shear(rng: np.random.Generator, rate: float = 0.01) -> np.ndarray:
    """A smooth shear flow: the displacement grows linearly across the rows' points."""
    return _tracks(lambda r, n: (rate * (0.3 + n / COLS), 0.0 * n), rng)


def test_grid_edges_join_neighbours_once() -> None:
    e = grid_edges(3, 4)
    assert len(e) == 3 * 3 + 2 * 4 and len({tuple(sorted(p)) for p in e.tolist()}) == len(e)
    r, n = np.divmod(e, 4)
    assert (np.abs(r[:, 0] - r[:, 1]) + np.abs(n[:, 0] - n[:, 1]) == 1).all()


def test_rigid_blocks_localize_strain_and_move_coherently() -> None:
    rng = np.random.default_rng(0)
    blocks, shear = motion_features(_blocks(rng)), motion_features(_shear(rng))
    assert np.isfinite(blocks).all() and np.isfinite(shear).all()
    assert blocks[TOP10] > 2 * shear[TOP10]  # strain on the crack edges only
    assert blocks[KURT] > shear[KURT]
    assert blocks[COHERENT] > shear[COHERENT]
    for f in (blocks, shear):  # shares and fractions
        assert 0 <= f[TOP10] <= 1 and 0 <= f[COHERENT] <= 1


def test_statistics_ignore_speed_without_noise() -> None:
    rng = np.random.default_rng(1)
    slow = motion_features(_blocks(rng, 0.005, noise=0.0))
    fast = motion_features(_blocks(rng, 0.02, noise=0.0))
    assert np.allclose(slow, fast)


def test_dead_or_tiny_tracks_give_nan_and_bad_shapes_an_error() -> None:
    rng = np.random.default_rng(2)
    x = _shear(rng)
    dead = x.copy()
    dead[:2] = np.nan  # all-NaN positions
    assert np.isnan(motion_features(dead)).all()
    masked = x.copy()
    masked[-1] = 0.0  # nothing alive
    assert np.isnan(motion_features(masked)).all()
    tiny = x[:, :, :2, :3]  # 7 edges: fewer than MIN_EDGES
    assert len(grid_edges(2, 3)) < MIN_EDGES and np.isnan(motion_features(tiny)).all()
    assert np.isnan(motion_features(x[:, : LAG + 1])).all()  # too few windows
    with pytest.raises(GmvhError, match="expected"):
        motion_features(x[0])
    assert clip_motion_features(np.stack([x, dead])).shape == (2, len(MOTION_FEATURES))


def test_fit_motion_needs_more_clips_than_neighbours() -> None:
    with pytest.raises(GmvhError, match="too few"):
        fit_motion(np.ones((5, len(MOTION_FEATURES))), k=5)


def _clips(seed: int = 0):
    """Latents (on one size line, as in test_calibrate) and featurized tracks of shear flows
    with random rates for 4 seen materials (15 train and 5 val clips each), plus 20 'wet'
    clips whose latent is a seen material's but whose grid moves as rigid blocks."""
    rng = np.random.default_rng(seed)
    raw, mats, splits, xs = [], [], [], []
    sizes = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 5.0, "wet": 3.0}
    for name, size in sizes.items():
        for k in range(20):
            s = math.log(size)
            raw.append(np.array([3 * s + 1, 3 * s - 2, 0.0]) + rng.normal(0, 0.15, 3))
            mats.append(name)
            splits.append("external" if name == "wet" else ("train" if k < 15 else "val"))
            rate = 0.01 * rng.uniform(0.5, 1.5)
            xs.append(_blocks(rng, rate) if name == "wet" else _shear(rng, rate))
    return np.array(raw), mats, splits, clip_motion_features(np.stack(xs))


def test_motion_part_flags_blocks_from_video_alone_and_round_trips() -> None:
    raw, mats, splits, motion = _clips()
    size = ({m: math.log(v) for m, v in {"a": 1.0, "b": 2.0, "c": 3.0, "d": 5.0}.items()},
            "log_mm")  # fmt: skip
    dens = ({m: 0.0 for m in "abcd"}, "class")
    cfg = CalibrationConfig()
    cal = build_calibration(raw, mats, splits, size, dens, cfg, None, None, motion)
    o = cal.ood_score
    assert o is not None and o.motion_ref is not None and o.motion_unit and o.motion_unit > 0
    z, m = cal.normalize(raw), np.asarray(mats)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    with_motion = ood_scores(o, ref, z, inv, None, motion)
    latent_only = ood_scores(o, ref, z, inv, None, None)
    wet, held = m == "wet", np.asarray(splits) == "val"
    assert with_motion.flag[wet].all()  # the blocks are seen by their motion
    assert not latent_only.flag[wet].any()  # their latent is a seen material's
    assert with_motion.flag[held].mean() <= o.alpha  # the conformal threshold's promise
    assert np.allclose(with_motion.score, np.nanmax(with_motion.scaled, axis=1))
    assert np.isfinite(with_motion.scaled[:, :2]).all()
    assert np.isnan(latent_only.motion).all()
    back = Calibration.load(cal.save(Path(tempfile.mkdtemp()) / "cal.json"))
    assert back.ood_score == o
    again = ood_scores(back.ood_score, ref, z, inv, None, motion)
    assert np.array_equal(again.flag, with_motion.flag)
    assert np.allclose(again.score, with_motion.score)


def test_motion_part_left_out_without_enough_seen_clips() -> None:
    raw, mats, splits, motion = _clips()
    motion[np.asarray(splits) == "train"] = np.nan  # no seen-train statistics
    size = ({m: float(i) for i, m in enumerate("abcd")}, "class")
    cal = build_calibration(raw, mats, splits, size, size, CalibrationConfig(), None, None,
                            motion)  # fmt: skip
    assert cal.ood_score is not None and cal.ood_score.motion_ref is None
    z = cal.normalize(raw)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    res = ood_scores(cal.ood_score, np.asarray(cal.ref_latents), z, inv, None, motion)
    assert np.isnan(res.motion).all() and np.allclose(res.score, res.scaled[:, 0])


def test_files_without_the_motion_part_load_as_an_older_version() -> None:
    import json

    from gmvh_core.analysis.ood import OOD_SCORE_VERSION

    raw, mats, splits, motion = _clips()
    size = ({m: float(i) for i, m in enumerate("abcd")}, "class")
    cal = build_calibration(raw, mats, splits, size, size, CalibrationConfig(), None, None,
                            motion)  # fmt: skip
    assert cal.ood_score is not None and cal.ood_score.version == OOD_SCORE_VERSION
    path = cal.save(Path(tempfile.mkdtemp()) / "cal.json")
    d = json.loads(path.read_text())
    for key in ("motion_ref", "motion_mean", "motion_std", "motion_unit", "version"):
        d["ood_score"].pop(key)
    path.write_text(json.dumps(d))
    old = Calibration.load(path).ood_score
    assert old is not None and old.version < OOD_SCORE_VERSION and old.motion_ref is None
    # a score written by another gmvh (a field this one does not know) is left out, to fit again
    d["ood_score"]["a_later_field"] = 1.0
    path.write_text(json.dumps(d))
    back = Calibration.load(path)
    assert back.ood_score is None and back.ref_latents == cal.ref_latents
