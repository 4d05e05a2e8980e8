"""Appearance statistics of a video (appearance.py) and the appearance part of the OOD score."""

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.analysis.appearance import (
    BACKDROP_LEVELS,
    backdrop_colour,
    clip_appearance,
    count_holes,
    region_columns,
)
from gmvh_core.analysis.calibrate import Calibration, CalibrationConfig, build_calibration
from gmvh_core.analysis.ood import OOD_SCORE_VERSION, OodScore, ood_scores, scaled_scores
from gmvh_core.errors import GmvhError
from gmvh_core.video import write_video

H, W = 120, 160
BACK = np.array([60, 70, 90], dtype=np.uint8)
ROI = np.array([40, 30, 60, 80])  # x y w h
SURFACE = 40  # first grain row
CELL = 6.0  # grid spacing (px): holes of at least 36 px count


def _frame(holes: int, rng: np.random.Generator, pores: int = 30) -> np.ndarray:
    """A frame: backdrop above row SURFACE, grains below it with `pores` 2x2 pores (smaller
    than a grid cell) and `holes` 8x8 holes (larger) at random places right of the ROI's left
    edge, and a plain backdrop on top."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = BACK
    img[SURFACE:] = rng.integers(150, 230, (H - SURFACE, W, 3)).astype(np.uint8)
    spots = rng.permutation([(r, c) for r in range(SURFACE + 16, 100, 12)
                             for c in range(44, W - 10, 12)])  # fmt: skip
    for k, (r, c) in enumerate(spots[: holes + pores]):
        size = 8 if k < holes else 2
        img[r : r + size, c : c + size] = BACK
    return img


def test_holes_larger_than_a_grid_cell_are_counted_pores_are_not() -> None:
    rng = np.random.default_rng(0)
    for holes in (0, 3, 12):
        img = _frame(holes, rng)
        back = backdrop_colour(img)
        assert back is not None and np.allclose(back, BACK)
        cols = region_columns(ROI, W, "right")
        assert count_holes(img, ROI, back, cols, CELL**2) == holes
    # a colour just outside the backdrop tolerance is a grain, not a hole
    img = _frame(0, rng, pores=0)
    img[60:80, 50:90] = np.clip(BACK.astype(int) + int(BACKDROP_LEVELS) + 5, 0, 255)
    assert count_holes(img, ROI, BACK.astype(np.float32), (40, W), CELL**2) == 0


def test_region_reaches_the_frame_edge_ahead_of_the_probe() -> None:
    assert region_columns(ROI, W, "right") == (40, W)
    assert region_columns(ROI, W, "left") == (0, 100)
    assert region_columns(ROI, W, "bottom") == (40, 100)


def test_no_plain_backdrop_or_no_bed_gives_nan() -> None:
    rng = np.random.default_rng(1)
    busy = _frame(2, rng)
    busy[:20] = rng.integers(0, 255, (20, W, 3)).astype(np.uint8)  # a textured top: no backdrop
    assert backdrop_colour(busy) is None
    empty = np.empty((H, W, 3), np.uint8)
    empty[:] = BACK  # no grains at all: no bed
    assert math.isnan(count_holes(empty, ROI, BACK.astype(np.float32), (40, W), CELL**2))


def test_clip_appearance_measures_how_the_holes_grow_in_a_video() -> None:
    rng = np.random.default_rng(2)
    # cracks open late in the drag: none in the first 40 frames, 10 after
    frames = [_frame(0 if i < 40 else 10, rng) for i in range(60)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "video.mp4"
        write_video(path, frames, fps=30.0)
        a = clip_appearance(path, ROI, np.arange(5, 60), CELL, "right")
        assert a.shape == (1,) and a[0] == pytest.approx(math.log1p(10) - math.log1p(0), abs=0.1)
        steady = [_frame(10, rng) for _ in range(60)]  # as many holes from the start: no growth
        write_video(path, steady, fps=30.0)
        assert clip_appearance(path, ROI, np.arange(5, 60), CELL, "right")[0] == pytest.approx(
            0.0, abs=0.1
        )
        busy = [f.copy() for f in frames]
        for f in busy:
            f[:20] = rng.integers(0, 255, (20, W, 3)).astype(np.uint8)
        write_video(path, busy, fps=30.0)
        assert np.isnan(clip_appearance(path, ROI, np.arange(5, 60), CELL, "right")).all()
        with pytest.raises(GmvhError, match="not found"):
            clip_appearance(Path(tmp) / "missing.mp4", ROI, np.arange(5, 60), CELL, "right")


def _clips() -> tuple[np.ndarray, list[str], list[str], np.ndarray]:
    """Latents [K, 3] of four seen materials and a "wet" one that encodes like "b" but whose
    holes grow like c's, and the clips' appearance statistics [K, 1] (hole growth)."""
    rng = np.random.default_rng(0)
    raw, mats, splits, appear = [], [], [], []
    growth = {"a": 0.0, "b": 0.3, "c": 2.0, "d": 4.0, "wet": 2.0}
    centre = {"a": 0.0, "b": 1.0, "c": 2.0, "d": 3.0, "wet": 1.0}
    for name, g in growth.items():
        for k in range(20):
            raw.append(np.array([3 * centre[name], -centre[name], 0.0]) + rng.normal(0, 0.3, 3))
            mats.append(name)
            splits.append("external" if name == "wet" else ("train" if k < 15 else "val"))
            appear.append([g + rng.normal(0, 0.2)])
    return np.array(raw), mats, splits, np.array(appear)


def test_appearance_part_flags_holes_unlike_the_latent_neighbours() -> None:
    raw, mats, splits, appear = _clips()
    size = ({m: float(i) for i, m in enumerate("abcd")}, "class")
    cal = build_calibration(raw, mats, splits, size, size, CalibrationConfig(), None, None,
                            None, None, appear)  # fmt: skip
    o = cal.ood_score
    assert o is not None and o.appearance_ref is not None and o.appearance_unit
    z, m = cal.normalize(raw), np.asarray(mats)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    with_a = ood_scores(o, ref, z, inv, None, None, appear)
    latent_only = ood_scores(o, ref, z, inv, None, None, None)
    wet, held = m == "wet", np.asarray(splits) == "val"
    assert with_a.flag[wet].all()  # its holes grow as c's, its latent is b's: no seen clip has both
    assert not latent_only.flag[wet].any()
    assert appear[wet].max() < appear[m == "d"].min()  # growth alone is inside the seen range
    assert with_a.flag[held].mean() <= o.alpha
    assert np.allclose(with_a.score, np.nanmax(with_a.scaled, axis=1))
    assert np.isfinite(with_a.scaled[:, [0, 2]]).all()
    back = Calibration.load(cal.save(Path(tempfile.mkdtemp()) / "cal.json"))
    assert back.ood_score == o
    again = ood_scores(back.ood_score, ref, z, inv, None, None, appear)
    assert np.allclose(again.score, with_a.score)


def test_appearance_part_left_out_where_the_backdrop_is_not_plain() -> None:
    raw, mats, splits, appear = _clips()
    appear[:] = np.nan  # e.g. real recordings of a 3-D bed
    size = ({m: float(i) for i, m in enumerate("abcd")}, "class")
    cal = build_calibration(raw, mats, splits, size, size, CalibrationConfig(), None, None,
                            None, None, appear)  # fmt: skip
    assert cal.ood_score is not None and cal.ood_score.appearance_ref is None
    z = cal.normalize(raw)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    res = ood_scores(cal.ood_score, np.asarray(cal.ref_latents), z, inv, None, None, appear)
    assert np.isnan(res.appearance).all() and np.allclose(res.score, res.scaled[:, 0])


def test_appearance_part_counts_only_more_cracking_than_the_neighbours() -> None:
    """One-sided: a clip whose holes grow less than its latent neighbours' scores 0 (a wet bed
    cracks open; a bed that closes more than its look-alikes is not what the part is for), one
    whose holes grow more scores as before. A calibration of version 4, fit two-sided, keeps
    scoring both sides."""
    raw, mats, splits, appear = _clips()
    dry = np.flatnonzero(np.asarray(mats) == "c")[15:]  # c's val clips, their growth lowered
    appear_ext = appear.copy()
    appear_ext[dry] -= 3.0
    size = ({m: float(i) for i, m in enumerate("abcd")}, "class")
    cal = build_calibration(raw, mats, splits, size, size, CalibrationConfig(), None, None,
                            None, None, appear)  # fmt: skip
    o = cal.ood_score
    assert o is not None and o.appearance_one_sided and o.version == OOD_SCORE_VERSION
    z, m = cal.normalize(raw), np.asarray(mats)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    one = ood_scores(o, ref, z, inv, None, None, appear_ext)
    assert np.all(one.appearance[dry] == 0.0) and not one.flag[dry].any()
    assert one.flag[m == "wet"].all() and (one.appearance[m == "wet"] > 0).all()
    old = OodScore(**{**o.to_json(), "appearance_one_sided": False, "version": 4})
    two = ood_scores(old, ref, z, inv, None, None, appear_ext)
    assert (two.appearance[dry] > 5 * np.median(two.appearance[m == "a"])).all()
    wet = m == "wet"
    assert np.allclose(two.appearance[wet], one.appearance[wet])  # the same above 0
    d = o.to_json()
    del d["appearance_one_sided"]  # a file written before the field: two-sided, as it was fit
    assert OodScore(**d).appearance_one_sided is False


def test_a_part_most_clips_score_0_on_is_scaled_by_its_positive_values() -> None:
    held = np.zeros((40, 3))
    held[:, 0] = np.linspace(1.0, 2.0, 40)
    held[:, 1] = np.nan  # a part no held-out clip has: left out
    held[:4, 2] = [1.0, 2.0, 3.0, 4.0]  # 36 of 40 held-out clips show no excess cracking
    clip = np.array([[1.5, np.nan, 6.0]])
    score, thr, scales, _ = scaled_scores(held, clip, 0.75, 0.05)
    assert scales[0, 2] == np.median([1.0, 2.0, 3.0, 4.0, 6.0])  # not 0: no division by nothing
    assert np.isnan(scales[0, 1]) and score[0] == 6.0 / scales[0, 2] and np.isfinite(thr[0])
