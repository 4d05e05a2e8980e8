"""Re-alignment against the seeding patch: recovers known warps, refuses far fits, and cuts the
lk backend's error on rotating grains."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tracking_helpers import TINY

from gmvh_core.recording import load_clip
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.core import track_clip, truth_like
from gmvh_core.tracking.quality import diagnose
from gmvh_core.tracking.refine import Refiner, Templates, Windows, align, seed
from gmvh_core.tracking.synthetic import SynthConfig, write_synthetic_clip


def _texture(seed_: int, size: int = 96) -> np.ndarray:
    """Smooth random texture (blobs of ~2.5 px, so interpolation errors stay small)."""
    rng = np.random.default_rng(seed_)
    t = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), 2.5)
    return np.clip(128 + (t - t.mean()) / t.std() * 40, 0, 255).astype(np.uint8)


def _warp(img: np.ndarray, centre: np.ndarray, angle: float, shift: np.ndarray) -> np.ndarray:
    """img turned by angle (rad, as the warp's x -> R x convention) about centre, then shifted."""
    m = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), -np.degrees(angle), 1.0)
    m[:, 2] += shift
    return cv2.warpAffine(img.astype(np.float32), m, img.shape[::-1], flags=cv2.INTER_CUBIC)


@settings(max_examples=15, deadline=None)
@given(
    angle=st.floats(-0.15, 0.15),
    sx=st.floats(-0.8, 0.8),
    sy=st.floats(-0.8, 0.8),
    gain=st.floats(0.9, 1.1),
    bias=st.floats(-8, 8),
)
def test_align_recovers_a_known_turn_shift_and_brightness(
    angle: float, sx: float, sy: float, gain: float, bias: float
) -> None:
    img = _texture(1)
    p = np.array([[48.0, 48.0]])
    moved = (_warp(img, p[0], angle, np.array([sx, sy])) * gain + bias).astype(np.float32)
    # (window sample spacing, position and angle tolerances): the fine window sees 3 px only;
    # the worst cases of a grid over the ranges above are 0.12 px, 0.020 rad and 0.06, 0.010
    for spacing, xy_tol, angle_tol in ((1.0, 0.15, 0.03), (2.0, 0.08, 0.015)):
        win = Windows.square([spacing])
        tpl = Templates.empty(1, 1, 1, win.dx.shape[-1])
        seed(tpl, win, img, np.ones((1, 1), bool), p)
        xy, ang = p, tpl.angle[:, 0]
        for _ in range(6):  # one step per frame in the tracker; a few here from a cold start
            q, ang, _ = align(win, moved, tpl.value[:, 0], tpl.sd[:, 0], xy, ang, 1)
            xy = q[0]
        assert np.abs(xy[0] - p[0] - [sx, sy]).max() < xy_tol
        assert abs(ang[0, 0] - angle) < angle_tol


def test_refiner_keeps_the_lk_position_when_the_fit_runs_off() -> None:
    img = _texture(2)
    refiner = Refiner(TrackConfig(refine_max_px=0.5), 1, 2)
    p = np.array([[40.0, 40.0], [56.0, 50.0]], np.float32)
    refiner.seed(img, np.ones((1, 2), bool), p)
    shifted = np.roll(img, 2, axis=1)  # the image moved 2 px: beyond refine_max_px from p
    out = refiner.refine(shifted, np.array([[0, 0], [0, 1]]), p)
    assert np.array_equal(out, p)
    near = refiner.refine(shifted, np.array([[0, 0], [0, 1]]), p + [1.7, 0])  # LK nearly there
    assert np.allclose(near, p + [2.0, 0], atol=0.1)


@pytest.fixture(scope="module")
def spinning(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("spin")
    cfg = SynthConfig(radius_px=9.0, spin_rad=0.06, wobble_px=0.3, n_frames=56, phase=(4, 52))
    write_synthetic_clip(root, "s0", seed=5, cfg=cfg)
    return root / "disks" / "s0"


def test_refinement_follows_rotating_grains_better_than_plain_lk(spinning: Path) -> None:
    clip = load_clip(spinning)
    cfg = TINY.with_(steps=44, extra_rows=4, reseed_every=8)
    plain = track_clip(clip, cfg.with_(refine_iters=0))
    refined = track_clip(clip, cfg)
    q_plain = diagnose(plain, truth_like(clip, plain))
    q_ref = diagnose(refined, truth_like(clip, refined))
    t_plain, t_ref = q_plain["truth"], q_ref["truth"]
    assert t_ref["median_error_px"] < 0.7 * t_plain["median_error_px"]
    assert t_ref["within_1px"] > t_plain["within_1px"] + 0.1  # over all true points
    assert q_ref["lost_fraction"] == pytest.approx(q_plain["lost_fraction"], abs=0.05)


def test_refine_options_are_checked() -> None:
    from gmvh_core.errors import GmvhError

    for bad in ({"refine_iters": -1}, {"refine_coarse": -1.0}, {"refine_max_px": 0.0}):
        with pytest.raises(GmvhError):
            TrackConfig(**bad).validate()  # type: ignore[arg-type]


def _reference_align(
    win: Windows,
    img: np.ndarray,
    value: np.ndarray,
    sd: np.ndarray,
    xy: np.ndarray,
    angle: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Gauss-Newton step of the module's docstring in plain float64 numpy, sampling with
    scipy's bilinear interpolation (edge pixels replicated): the compiled fit's reference."""
    from scipy.ndimage import map_coordinates

    ref = img.astype(np.float64)
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    x = c * win.dx - s * win.dy + xy[None, :, 0, None]
    y = s * win.dx + c * win.dy + xy[None, :, 1, None]
    got = map_coordinates(ref, [y.ravel(), x.ravel()], order=1, mode="nearest").reshape(x.shape)
    resid = got - value
    w = win.weight / np.maximum(1.0, np.abs(resid) / 5.0)
    sdw = sd * w[..., None, :]
    h = sdw @ np.swapaxes(sd, -1, -2) + 1e-3 * np.eye(5)
    d = np.linalg.solve(h, sdw @ resid[..., None])[..., 0]
    a = angle - d[..., 2]
    x0 = xy[None, :, 0] - (np.cos(a) * d[..., 0] - np.sin(a) * d[..., 1])
    y0 = xy[None, :, 1] - (np.sin(a) * d[..., 0] + np.cos(a) * d[..., 1])
    return np.stack([x0, y0], -1), a, np.sqrt((win.weight * resid**2).sum(-1))


def test_the_compiled_fit_matches_a_plain_numpy_reference_inside_and_at_the_border() -> None:
    img = _texture(3)
    win = Windows.square([1.0, 2.0])
    rng = np.random.default_rng(0)
    # points well inside, and points whose windows reach over every image edge
    xy = np.concatenate([rng.uniform(20, 76, (20, 2)), [[1.0, 50.0], [94.5, 3.0], [50.0, 95.0]]])
    tpl = Templates.empty(2, 1, len(xy), win.dx.shape[-1])
    seed(tpl, win, img, np.ones((1, len(xy)), bool), xy)
    moved = np.roll(img, (1, -1), axis=(0, 1))
    start, angle = xy + rng.uniform(-0.4, 0.4, xy.shape), rng.uniform(-0.1, 0.1, (2, len(xy)))
    for frame in (moved, moved.astype(np.float32)):  # the tracker's uint8 frames and float
        q, ang, rms = align(win, frame, tpl.value[:, 0], tpl.sd[:, 0], start, angle, 1)
        q_ref, ang_ref, rms_ref = _reference_align(
            win, moved, tpl.value[:, 0], tpl.sd[:, 0], start, angle
        )
        assert np.abs(q - q_ref).max() < 2e-3
        assert np.abs(ang - ang_ref).max() < 2e-4
        assert np.allclose(rms, rms_ref, rtol=1e-3, atol=1e-3)


def test_a_fit_from_a_non_finite_start_is_refused_and_the_lk_position_kept() -> None:
    img = _texture(4)
    win = Windows.square([1.0])
    tpl = Templates.empty(1, 1, 1, win.dx.shape[-1])
    seed(tpl, win, img, np.ones((1, 1), bool), np.array([[48.0, 48.0]]))
    q, ang, rms = align(win, img, tpl.value[:, 0], tpl.sd[:, 0], np.array([[np.nan, 48.0]]),
                        tpl.angle[:, 0], 1)  # fmt: skip
    assert np.isnan(q).all() and np.isnan(ang).all() and np.isnan(rms).all()
    refiner = Refiner(TrackConfig(), 1, 1)
    refiner.seed(img, np.ones((1, 1), bool), np.array([[48.0, 48.0]], np.float32))
    refiner.tpl.angle[:] = np.inf  # a fit that ran off on an earlier step
    out = refiner.refine(img, np.array([[0, 0]]), np.array([[48.0, 48.0]], np.float32))
    assert np.array_equal(out, [[48.0, 48.0]])
