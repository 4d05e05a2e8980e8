"""Appearance statistics of a video (appearance.py) and the appearance part of the OOD score."""

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.analysis.appearance import (
    BACKDROP_LEVELS,
    SHARE_FLOOR,
    backdrop_colour,
    clip_appearance,
    pore_share,
)
from gmvh_core.analysis.calibrate import Calibration, CalibrationConfig, build_calibration
from gmvh_core.analysis.ood import ood_scores
from gmvh_core.errors import GmvhError
from gmvh_core.video import write_video

H, W = 120, 160
BACK = np.array([60, 70, 90], dtype=np.uint8)
ROI = np.array([40, 30, 80, 80])  # x y w h
SURFACE = 40  # first grain row


def _frame(pores: float, rng: np.random.Generator, block: int = 4) -> np.ndarray:
    """A frame: backdrop above row SURFACE, grains below it with a `pores` share of backdrop
    pixels (block x block pieces) and a plain backdrop on top."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = BACK
    bed = rng.integers(150, 230, (H - SURFACE, W, 3)).astype(np.uint8)
    blocks = rng.random(((H - SURFACE) // block, W // block)) < pores
    holes = np.kron(blocks, np.ones((block, block), bool))
    bed[holes] = BACK
    img[SURFACE:] = bed
    return img


def test_pore_share_reads_the_backdrop_through_the_bed() -> None:
    rng = np.random.default_rng(0)
    for pores in (0.0, 0.05, 0.2):
        img = _frame(pores, rng)
        back = backdrop_colour(img)
        assert back is not None and np.allclose(back, BACK)
        share = pore_share(img, ROI, back)
        assert share == pytest.approx(pores, abs=0.03)
    # a colour just outside the gap tolerance is a grain
    img = _frame(0.0, rng)
    img[60:80, 50:90] = np.clip(BACK.astype(int) + int(BACKDROP_LEVELS) + 5, 0, 255)
    assert pore_share(img, ROI, BACK.astype(np.float32)) < 0.01


def test_no_plain_backdrop_or_no_bed_gives_nan() -> None:
    rng = np.random.default_rng(1)
    busy = _frame(0.1, rng)
    busy[:20] = rng.integers(0, 255, (20, W, 3)).astype(np.uint8)  # a textured top: no backdrop
    assert backdrop_colour(busy) is None
    empty = np.empty((H, W, 3), np.uint8)
    empty[:] = BACK  # no grains at all: the "bed" starts below the frame
    assert math.isnan(pore_share(empty, ROI, BACK.astype(np.float32)))


def test_clip_appearance_over_the_tracked_frames_of_a_video() -> None:
    rng = np.random.default_rng(2)
    frames = [_frame(0.1, rng, block=8) for _ in range(30)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "video.mp4"
        write_video(path, frames, fps=30.0)
        a = clip_appearance(path, ROI, np.arange(5, 30))
        raw = np.median([pore_share(f, ROI, BACK.astype(np.float32)) for f in frames[5::10]])
        # the same share as on the frames before encoding, to what the encoder blurs
        assert a.shape == (1,) and a[0] == pytest.approx(math.log(raw + SHARE_FLOOR), abs=0.15)
        busy = [f.copy() for f in frames]
        for f in busy:
            f[:20] = rng.integers(0, 255, (20, W, 3)).astype(np.uint8)
        write_video(path, busy, fps=30.0)
        assert np.isnan(clip_appearance(path, ROI, np.arange(5, 30))).all()
        with pytest.raises(GmvhError, match="not found"):
            clip_appearance(Path(tmp) / "missing.mp4", ROI, np.arange(5, 30))


def _clips() -> tuple[np.ndarray, list[str], list[str], np.ndarray]:
    """Latents [K, 3] of four seen materials and a "wet" one that encodes like "b" but shows
    three times b's pore share, and the clips' appearance statistics [K, 1]."""
    rng = np.random.default_rng(0)
    raw, mats, splits, appear = [], [], [], []
    shares = {"a": 0.01, "b": 0.02, "c": 0.06, "d": 0.15, "wet": 0.06}
    centre = {"a": 0.0, "b": 1.0, "c": 2.0, "d": 3.0, "wet": 1.0}
    for name, share in shares.items():
        for k in range(20):
            raw.append(np.array([3 * centre[name], -centre[name], 0.0]) + rng.normal(0, 0.3, 3))
            mats.append(name)
            splits.append("external" if name == "wet" else ("train" if k < 15 else "val"))
            appear.append([math.log(share * math.exp(rng.normal(0, 0.1)) + SHARE_FLOOR)])
    return np.array(raw), mats, splits, np.array(appear)


def test_appearance_part_flags_pores_unlike_the_latent_neighbours() -> None:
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
    assert with_a.flag[wet].all()  # its pores are c's, its latent is b's: no seen clip has both
    assert not latent_only.flag[wet].any()
    assert appear[wet].min() < appear[m == "d"].min()  # the share alone is inside the seen range
    assert with_a.flag[held].mean() <= o.alpha
    assert np.allclose(with_a.score, np.fmax(with_a.latent, with_a.appearance))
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
    assert np.isnan(res.appearance).all() and np.allclose(res.score, res.latent)
