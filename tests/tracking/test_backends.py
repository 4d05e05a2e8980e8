"""The lk and truth backends on tiny synthetic clips with known motion."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from tracking_helpers import TINY, cut_frames, plain_clip

from gmvh_core.errors import GmvhError
from gmvh_core.recording import Clip
from gmvh_core.tracking.core import track_clip, truth_like
from gmvh_core.tracking.quality import diagnose
from gmvh_core.tracking.result import TrackResult


@pytest.fixture(scope="module")
def lk_result(clip: Clip) -> TrackResult:
    return track_clip(clip, TINY)


def test_shapes_and_reseeding_schedule(clip: Clip, lk_result: TrackResult) -> None:
    r = lk_result
    assert r.shape == (2, 24, 10, 5)
    assert r.frame_index.tolist() == list(range(4, 28))  # phase starts at frame 4, stride 1
    assert r.row_start_step.tolist() == [0, 0, 0, 0, 3, 6, 9, 12, 15, 18]
    t = np.arange(24)[:, None]
    before = t < r.row_start_step[None, :]  # T R
    assert np.isnan(r.points[:, before]).all() and not r.visible[before].any()
    assert r.visible[r.row_start_step, np.arange(10)].all()  # every row alive when seeded
    entry_x = r.points[0, r.row_start_step[4:], np.arange(4, 10)]
    assert np.allclose(entry_x, entry_x[0, 0])  # added rows seeded on one line at the edge
    assert np.isnan(r.points[:, ~r.visible]).all()


def test_a_clip_folder_as_str_and_a_config_that_is_not_one(
    clip: Clip, lk_result: TrackResult
) -> None:
    again = track_clip(str(clip.path), TINY)  # (a script's path, not a loaded Clip)
    assert np.array_equal(again.points, lk_result.points, equal_nan=True)
    with pytest.raises(GmvhError, match="config must be a TrackConfig .* not str"):
        track_clip(clip, "tiny")  # type: ignore[arg-type]


def test_lk_matches_truth_within_a_pixel(clip: Clip, lk_result: TrackResult) -> None:
    truth = truth_like(clip, lk_result)
    q = diagnose(lk_result, truth)
    assert q["truth"]["truth_points"] > 300
    assert q["truth"]["median_error_px"] < 1.0
    assert q["truth"]["within_4px"] > 0.85  # LK's translation model lags rotating grains
    assert q["truth"]["within_8px"] > 0.95
    assert not q["failed"]


def test_truth_follows_the_material_point_not_the_centre(clip: Clip) -> None:
    res = track_clip(clip, TINY.with_(backend="truth"))
    truth = clip.load_truth()
    # every visible truth point keeps its distance to the centre of the grain it started on
    from gmvh_core.tracking.truth import attach

    r, s = 0, int(res.row_start_step[0])
    q = res.points[:, s, r, :].T  # N 2
    g, uv = attach(truth, int(res.frame_index[s]), q.astype(np.float64))
    on = g >= 0
    assert on.any() and (np.linalg.norm(uv[on], axis=1) > 0.5).any()  # not snapped to centres
    for t in range(res.points.shape[1]):
        vis = res.visible[t, r] & on
        centre = truth["grain_xy"][res.frame_index[t], g[vis]]
        d = np.linalg.norm(res.points[:, t, r, vis].T - centre, axis=1)
        assert np.allclose(d, np.linalg.norm(uv[vis], axis=1), atol=1e-3)
    # points off every grain are never visible
    assert not res.visible[:, r, ~on].any()


def test_forward_backward_check_drops_points_at_a_cut(tmp_path: Path) -> None:
    clip = plain_clip(tmp_path, "cut", cut_frames(40, cut=16, seed=3), phase=(4, 36))
    res = track_clip(clip, TINY)
    step = 16 - 4  # the cut, in steps
    seeded_before = res.row_start_step < step
    assert res.visible[step - 1, seeded_before].mean() > 0.95  # smooth drift: all alive
    assert res.visible[step, seeded_before].mean() < 0.3  # cut: forward-backward fails
    fb = res.fb_error[1:step][res.visible[1:step]]
    assert np.nanmax(fb) <= TINY.fb_threshold_px
    q = diagnose(res)
    assert q["lost_fraction"] > 0.35 and q["failed"]


def _scripted_flow(
    monkeypatch: pytest.MonkeyPatch, move: np.ndarray, back_off: np.ndarray
) -> list[str]:
    """Replace LK by a scripted flow: forward moves each point by `move` [K, 2], backward
    returns it to its start plus `back_off` [K, 2] (its forward-backward error)."""
    from gmvh_core.tracking import lk

    calls: list[str] = []

    def flow(
        a: np.ndarray, b: np.ndarray, p0: np.ndarray, config: object
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ok, err = np.ones(len(p0), bool), np.zeros(len(p0), np.float32)
        calls.append("forward" if not calls else "backward")
        if calls[-1] == "forward":
            return (p0 + move).astype(np.float32), ok, err
        return (p0 - move + back_off).astype(np.float32), ok, err

    monkeypatch.setattr(lk, "_flow", flow)
    return calls


def test_a_point_is_lost_once_its_forward_backward_error_passes_the_threshold(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """fb_threshold_px is the largest forward-backward error a point survives: a point 1.5x
    past it must be lost (a check at twice the threshold kept it)."""
    from gmvh_core.tracking.lk import _step

    cfg = TINY.with_(refine_iters=0)
    thr = cfg.fb_threshold_px
    xy = np.array([[[20.0, 20.0], [30.0, 30.0], [40.0, 25.0]]], np.float32)  # R=1, N=3
    alive = np.ones((1, 3), bool)
    move = np.array([[1.0, 0.0]] * 3)
    back_off = np.array([[0.5 * thr, 0.0], [0.0, 1.5 * thr], [thr, 0.0]])
    calls = _scripted_flow(monkeypatch, move, back_off)
    frame = np.zeros((48, 64), np.uint8)
    live, pos, fb, _ = _step(frame, frame, xy, alive, cfg, None)
    assert calls == ["forward", "backward"]
    assert alive.tolist() == [[True, False, True]]  # (an error of exactly the threshold stays)
    assert live.tolist() == [[0, 0], [0, 2]]
    np.testing.assert_allclose(fb, [0.5 * thr, thr], rtol=1e-5)
    np.testing.assert_allclose(pos, [[21.0, 20.0], [41.0, 25.0]])
    assert np.isnan(xy[0, 1]).all() and xy[0, 0].tolist() == [21.0, 20.0]


def test_a_point_that_leaves_the_view_is_lost_without_refinement(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With refine_iters 0 there is no re-alignment (nor its border check after it): the
    check right after LK is the only one that drops a point moved within border_px of the
    image's edge."""
    from gmvh_core.tracking.lk import _step

    cfg = TINY.with_(refine_iters=0)
    w, h, border = 64, 48, cfg.border_px
    xy = np.array([[[w - 4.0, 20.0], [30.0, 30.0], [20.0, 3.0]]], np.float32)
    alive = np.ones((1, 3), bool)
    # to 1 px past the right margin, 1 px on, and to half a pixel above the top margin
    move = np.array([[(w - 1 - border + 1.0) - (w - 4.0), 0.0], [1.0, 0.0], [0.0, border - 3.5]])
    _scripted_flow(monkeypatch, move, np.zeros((3, 2)))  # (a perfect forward-backward)
    frame = np.zeros((h, w), np.uint8)
    live, pos, _, _ = _step(frame, frame, xy, alive, cfg, None)
    assert alive.tolist() == [[False, True, False]]
    assert live.tolist() == [[0, 1]] and pos.tolist() == [[31.0, 30.0]]
    assert np.isnan(xy[0, [0, 2]]).all()


def test_progress_reaches_one_and_stride_picks_frames(clip: Clip) -> None:
    seen: list[float] = []
    cfg = TINY.with_(steps=10, extra_rows=2, frame_stride=0)  # auto: phase 4..36 -> stride 3
    res = track_clip(clip, cfg, progress=seen.append)
    assert res.frame_index.tolist() == list(range(4, 34, 3))
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    assert res.shape == (2, 10, 6, 5)


def test_lk_on_the_points_bounding_box_matches_lk_on_whole_frames(
    clip: Clip, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gmvh_core.tracking import lk

    cfg = TINY.with_(refine_iters=0)
    crop, widths = lk._crop, []

    def recorded(a, b, p0, c):  # type: ignore[no-untyped-def]
        out = crop(a, b, p0, c)
        widths.append(out[0].shape[1])
        return out

    monkeypatch.setattr(lk, "_crop", recorded)
    cut = track_clip(clip, cfg)
    assert min(widths) < clip.meta.width  # the frames were cut
    monkeypatch.setattr(lk, "_crop", lambda a, b, p0, c: (a, b, np.zeros(2, np.float32)))
    whole = track_clip(clip, cfg)
    assert np.array_equal(cut.visible, whole.visible)
    assert np.nanmax(np.abs(cut.points - whole.points)) < 0.02


@pytest.mark.parametrize("where", ["gmvh_core.tracking.lk.track_lk",
                                   "gmvh_core.tracking.core.measure_drift"])  # fmt: skip
def test_a_failed_track_stops_its_decoding_thread_at_once(
    clip: Clip, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    """While the error is still held (its traceback keeps the frames' generator alive), no
    decoding thread runs on: the frames are closed where tracking fails."""
    import threading

    def fail(*args: object, **kwargs: object) -> None:
        raise RuntimeError("backend failed")

    monkeypatch.setattr(where, fail)
    with pytest.raises(RuntimeError, match="backend failed") as info:
        track_clip(clip, TINY)
    assert info.value.__traceback__ is not None  # (held here, with its frames)
    assert not [t for t in threading.enumerate() if t.name == "gmvh-decode"]


def test_lk_runs_opencv_on_one_thread_with_the_same_points(clip: Clip) -> None:
    """Its thread pool splits the points, each tracked alone: the flow is the same on one
    thread, and tracking puts the caller's thread count back."""
    import cv2

    from gmvh_core.tracking.lk import _flow

    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur(rng.integers(0, 256, (240, 320), dtype=np.uint8), (5, 5), 1.5)
    b = np.roll(a, (1, 2), axis=(0, 1))
    p0 = (rng.random((600, 2)) * [280, 200] + 20).astype(np.float32)
    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(4)
        many = _flow(a, b, p0, TINY)
        cv2.setNumThreads(1)
        one = _flow(a, b, p0, TINY)
        for x, y in zip(many, one, strict=True):
            np.testing.assert_array_equal(x, y)
        assert np.median(np.abs(one[0] - p0 - [2, 1])) < 0.1  # and it did track the shift
        cv2.setNumThreads(3)
        track_clip(clip, TINY)
        assert cv2.getNumThreads() == 3
    finally:
        cv2.setNumThreads(before)


@pytest.mark.parametrize(("share", "threads"), [("1", 1), ("2", 1), ("5", 4)])
def test_lk_gives_opencv_the_cores_the_decoding_thread_leaves(
    clip: Clip, monkeypatch: pytest.MonkeyPatch, share: str, threads: int
) -> None:
    import cv2

    import gmvh_core.tracking.lk as lk
    from gmvh_core.parallel import SHARE_ENV

    seen: list[int] = []
    flow = lk._flow

    def spy(*a: Any) -> Any:
        seen.append(cv2.getNumThreads())
        return flow(*a)

    monkeypatch.setattr(lk, "_flow", spy)
    monkeypatch.setenv(SHARE_ENV, share)
    track_clip(clip, TINY)
    assert seen and set(seen) == {threads}


def test_a_failed_verdict_tells_its_value_from_the_limit() -> None:
    """The workbench read "mean coverage 0.50 < 0.5" (it was 0.497)."""
    from gmvh_core.tracking.quality import _past

    assert _past(0.4996, 0.5) == "0.4996" and _past(0.497, 0.5) == "0.497"
    assert _past(0.82, 0.35) == "0.82" and _past(0.3501, 0.35) == "0.3501"
