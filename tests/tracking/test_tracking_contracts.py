"""Documented behaviour of the tracker that the other tracking tests left unchecked.

Each test states the contract it holds the code to (docs/FORMAT.md, docs/CLI.md, the README or
the module docstrings of `gmvh_core.tracking`), through the public functions or `gmvh track`.
"""

from __future__ import annotations

import json
import re
from dataclasses import fields
from pathlib import Path

import cv2
import numpy as np
import pytest
from tracking_helpers import TINY, cut_frames, plain_clip

from gmvh_core.recording import Clip
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.core import track_clip, truth_like
from gmvh_core.tracking.grid import tracked_frames
from gmvh_core.tracking.quality import diagnose, truth_errors
from gmvh_core.tracking.result import TrackResult
from workbench.cli import main


@pytest.fixture(scope="module")
def drifting(tmp_path_factory: pytest.TempPathFactory) -> Clip:
    """A plain clip of smooth texture drifting exactly 1 px per frame to the left."""
    root = tmp_path_factory.mktemp("drift")
    return plain_clip(root, "drift", cut_frames(40, cut=99, seed=7), phase=(4, 36))


def test_a_given_frame_stride_is_the_tracked_step(clip: Clip) -> None:
    """`--frame-stride` / `frame_stride` is the number of video frames per time step (docs/CLI.md;
    0 alone picks the largest that fits): a stride of 2 tracks every second frame from the
    start of the phase, even where a larger one would fit."""
    cfg = TINY.with_(steps=10, extra_rows=2, frame_stride=2)  # (auto would pick 3 here)
    res = track_clip(clip, cfg)
    assert res.frame_index.tolist() == list(range(4, 24, 2))
    assert res.frame_stride == 2


def test_a_phase_of_exactly_steps_x_stride_frames_is_enough(clip: Clip) -> None:
    """Tracking needs `steps x frame_stride` frames of the constant-velocity phase (the error
    says so): a phase of exactly that many is tracked to its last frame, not refused."""
    first, stop = clip.meta.phase_frames()
    n = stop - first
    frames = tracked_frames(clip, TINY.with_(steps=n, extra_rows=0))
    assert frames.tolist() == list(range(first, stop))
    half = tracked_frames(clip, TINY.with_(steps=n // 2, extra_rows=0, frame_stride=2))
    assert half.tolist() == list(range(first, first + 2 * (n // 2), 2))


def test_without_roi_the_entry_half_of_the_frame_is_tracked(tmp_path: Path) -> None:
    """A clip without `roi_px` is tracked in the entry half of the frame (README: "a raw
    video's default (the entry half of the frame)"), of the clip's entry edge or of the
    config's `entry_edge` where that is given."""
    frames = cut_frames(40, cut=99, seed=5)
    clip = plain_clip(tmp_path, "noroi", frames, phase=(4, 36), roi_px=None)
    w = clip.meta.width
    cfg = TINY.with_(steps=6, extra_rows=1)
    x, y, rw, rh = (int(v) for v in track_clip(clip, cfg).roi)  # entry edge: right (meta)
    assert x >= w // 2 and x + rw <= w and rw >= w // 3, (x, rw)
    left = track_clip(clip, cfg.with_(entry_edge="left"))
    x, y, rw, rh = (int(v) for v in left.roi)
    assert x + rw <= w // 2 and rw >= w // 3, (x, rw)
    assert left.config["entry_edge"] == "left"


def test_every_step_follows_the_motion_from_the_step_before(drifting: Clip) -> None:
    """The lk backend tracks every live point from step t-1 to step t (gmvh_core.tracking.lk):
    on texture drifting 1 px a frame to the left, each initial point moves 1 px left at every
    step, the first included."""
    res = track_clip(drifting, TINY.with_(steps=8, extra_rows=1))
    x = res.points[0][:, res.row_start_step == 0]  # T R N
    dx = np.diff(x, axis=0)  # T-1 R N
    live = np.isfinite(dx)
    assert live[0].mean() > 0.9
    np.testing.assert_allclose(np.nanmedian(dx, axis=(1, 2)), -1.0, atol=0.15)


def test_the_appearance_error_is_a_fraction_of_the_gray_range(drifting: Clip) -> None:
    """`app_error` is the mean abs patch difference as a fraction, 0..1 (docs/FORMAT.md): on a
    clip LK follows well (smooth texture, pure shift) it is small, not pinned at 1."""
    res = track_clip(drifting, TINY.with_(steps=8, extra_rows=1))
    after = np.arange(8)[:, None] > res.row_start_step[None, :]  # T R: after seeding
    err = res.app_error[after][res.visible[after]]
    assert err.size > 100
    assert ((err >= 0) & (err <= 1)).all()
    assert float(np.median(err)) < 0.2


def test_a_realignment_within_refine_max_px_is_taken() -> None:
    """`refine_max_px` is the largest move (px) from the LK position a re-alignment may make
    (gmvh_core.tracking.refine): a fit that moves the point 1.7 px with the default 2 px is
    taken, and refused with a limit of 1.5 px."""
    from gmvh_core.tracking.refine import Refiner

    rng = np.random.default_rng(2)
    t = cv2.GaussianBlur(rng.random((96, 96)).astype(np.float32), (0, 0), 2.5)
    img = np.clip(128 + (t - t.mean()) / t.std() * 40, 0, 255).astype(np.uint8)
    p = np.array([[40.0, 40.0], [56.0, 50.0]], np.float32)
    shifted = np.roll(img, 2, axis=1)  # the image moved 2 px right
    lk_at = (p + [0.3, 0.0]).astype(np.float32)  # LK stopped 1.7 px short
    idx = np.array([[0, 0], [0, 1]])
    for limit, taken in ((2.0, True), (1.5, False)):
        refiner = Refiner(TrackConfig(refine_iters=8, refine_max_px=limit), 1, 2)
        refiner.seed(img, np.ones((1, 2), bool), p)
        out = refiner.refine(shifted, idx, lk_at)
        if taken:
            np.testing.assert_allclose(out, p + [2.0, 0.0], atol=0.15)
        else:
            np.testing.assert_array_equal(out, lk_at)


def _result(points: np.ndarray, row_start_step: np.ndarray, **config: object) -> TrackResult:
    """A TrackResult of given points [2, T, R, N] (visible where finite)."""
    visible = np.isfinite(points).all(axis=0)
    zeros = np.where(visible, 0.0, np.nan).astype(np.float32)
    return TrackResult(
        points=points.astype(np.float32),
        visible=visible,
        frame_index=np.arange(points.shape[1], dtype=np.int32),
        row_start_step=row_start_step.astype(np.int32),
        fb_error=zeros,
        app_error=zeros.copy(),
        roi=np.array([10, 10, 100, 100], np.int32),
        config={"image_size": [200, 200], "grid_rows": 2, "entry_edge": "right", **config},
    )


def test_truth_errors_count_only_the_steps_after_each_query() -> None:
    """The error against the true tracks is TAP-Vid's: over the points visible in the truth
    after their query step (gmvh_core.tracking.quality), where a tracker trivially sits on its
    own query point. Tracks 10 px off the truth at every later step are within no threshold."""
    t_n, r_n, n_n = 6, 3, 4
    starts = np.array([0, 2, 4])
    rng = np.random.default_rng(0)
    truth_xy = rng.uniform(20, 100, (2, t_n, r_n, n_n))
    truth_xy[:, np.arange(t_n)[:, None] < starts[None, :]] = np.nan  # not seeded yet
    tracked = truth_xy.copy()
    after = np.arange(t_n)[:, None] > starts[None, :]  # T R
    tracked[0][after] += 10.0  # 10 px off after every query, on the query point at it
    q = truth_errors(_result(tracked, starts), _result(truth_xy, starts))
    assert q["truth_points"] == int(after.sum()) * n_n
    assert q["tracked_share"] == 1.0
    assert q["median_error_px"] == pytest.approx(10.0, abs=1e-3)
    assert q["within_8px"] == 0.0 and q["within_1px"] == 0.0


def test_a_well_tracked_clip_with_drift_spacing_is_not_failed_for_coverage(clip: Clip) -> None:
    """`coverage` is the share of the ROI grid cells that the seeded rows should reach (from
    the entry edge) holding a live point, and under 0.5 fails the clip (docs/FORMAT.md,
    quality.py): with `row_spacing="drift"` the rows fill the ROI from the entry edge as they
    are added, and LK tracking the synthetic clip well covers those cells."""
    res = track_clip(clip, TINY.with_(row_spacing="drift"))
    q = diagnose(res, truth_like(clip, res))
    assert q["truth"]["median_error_px"] < 1.0  # (tracked well)
    assert q["coverage"] > 0.8, q["coverage"]
    assert not q["failed"], q["fail_reasons"]


@pytest.mark.parametrize("name", [f.name for f in fields(TrackConfig)])
def test_the_cache_key_follows_every_setting(name: str) -> None:
    """A cached result is reused only for the same key (docs/FORMAT.md), the "stable hash of
    everything that changes the result" (TrackConfig.key): changing any setting, the
    CoTracker checkpoint's SHA-1 included, gives another key."""
    base = TrackConfig(backend="cotracker", cotracker_weights="a" * 40, entry_edge="right")
    value = getattr(base, name)
    other = {
        bool: lambda v: not v,
        int: lambda v: v + 1,
        float: lambda v: v + 0.5,
    }.get(type(value), lambda v: "left" if name == "entry_edge" else f"{v}-other")(value)
    assert base.key() != base.with_(**{name: other}).key()


def test_tracks_of_another_roi_are_not_taken_from_the_cache(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A tracks folder holds one setting, `--roi` included (docs/FORMAT.md: `gmvh track`
    refuses to add tracks of another setting to it): tracking again with another --roi into
    it is refused, never answered with the cached tracks of the first ROI."""
    out = tmp_path / "tracks"
    args = ["track", str(data_root), "--out", str(out), "--preset", "tiny", "--max-clips", "1"]
    assert main(args) == 0
    capsys.readouterr()
    saved = out / "disks" / "c0" / "tracks.npz"
    own = TrackResult.load(saved).roi.tolist()
    roi = [30, 10, 110, 100]
    assert own != roi
    assert main([*args, "--roi", ",".join(map(str, roi))]) == 2
    assert "other settings" in capsys.readouterr().err
    assert json.loads((out / "tracking.json").read_text())["roi"] is None
    assert TrackResult.load(saved).roi.tolist() == own


def test_a_point_refined_past_the_border_has_left_the_view(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A point has left the view when it comes within `border_px` of the image border, and a
    lost point stays lost (gmvh_core.tracking.lk): also where the re-alignment, not LK, puts it
    there. LK (scripted) stops a point 1 px short of a texture shifted 4 px left, 2.5 px from
    the left edge; the re-alignment finds it at 1.5 px, past the 2 px border."""
    from gmvh_core.tracking import lk
    from gmvh_core.tracking.refine import Refiner

    rng = np.random.default_rng(2)
    t = cv2.GaussianBlur(rng.random((48, 64)).astype(np.float32), (0, 0), 2.5)
    img = np.clip(128 + (t - t.mean()) / t.std() * 40, 0, 255).astype(np.uint8)
    cur = np.roll(img, -4, axis=1)  # the texture moved 4 px left
    cfg = TINY  # (refinement on, as by default)
    xy = np.array([[[5.5, 20.0], [30.0, 24.0]]], np.float32)
    alive = np.ones((1, 2), bool)
    refiner = Refiner(cfg, 1, 2)
    refiner.seed(img, alive, xy[alive])
    move = np.array([[-3.0, 0.0], [-4.0, 0.0]])  # LK: 1 px short on the first, exact on the other
    calls: list[str] = []

    def flow(a: np.ndarray, b: np.ndarray, p0: np.ndarray, config: object) -> tuple:
        ok, err = np.ones(len(p0), bool), np.zeros(len(p0), np.float32)
        calls.append("forward" if len(calls) % 2 == 0 else "backward")
        sign = 1.0 if calls[-1] == "forward" else -1.0
        return (p0 + sign * move).astype(np.float32), ok, err

    monkeypatch.setattr(lk, "_flow", flow)
    live, pos, _, _ = lk._step(img, cur, xy, alive, cfg, refiner)
    assert alive.tolist() == [[False, True]]
    assert live.tolist() == [[0, 1]]
    np.testing.assert_allclose(pos, [[26.0, 24.0]], atol=0.1)
    assert np.isnan(xy[0, 0]).all()


def test_the_realignment_turns_with_the_grain() -> None:
    """The re-alignment follows the grain's rotation: "the warp's angle is kept from step to
    step, so the patch turns with the grain" (gmvh_core.tracking.refine). Material points of a
    texture turning 0.06 rad a step about a centre 4-5 px away, given 0.7 px off (LK), are
    found within 0.3 px at every step over 8 steps (half a radian)."""
    from gmvh_core.tracking.refine import Refiner

    rng = np.random.default_rng(1)
    t = cv2.GaussianBlur(rng.random((96, 96)).astype(np.float32), (0, 0), 2.5)
    img = np.clip(128 + (t - t.mean()) / t.std() * 40, 0, 255).astype(np.uint8)
    c = np.array([48.0, 48.0])
    p = np.array([[44.0, 48.0], [52.0, 46.0], [48.0, 53.0]], np.float32)
    refiner = Refiner(TrackConfig(), 1, 3)
    refiner.seed(img, np.ones((1, 3), bool), p)
    idx = np.array([[0, 0], [0, 1], [0, 2]])
    for k in range(1, 9):
        a = 0.06 * k
        m = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), -np.degrees(a), 1.0)
        turned = cv2.warpAffine(img.astype(np.float32), m, img.shape[::-1], flags=cv2.INTER_CUBIC)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        true = ((p - c) @ rot.T + c).astype(np.float32)
        out = refiner.refine(turned.astype(np.uint8), idx, true + np.array([0.5, -0.5], np.float32))
        assert np.linalg.norm(out - true, axis=1).max() < 0.3, k


def test_a_truth_track_ends_once_its_point_is_hidden(clip: Clip) -> None:
    """The truth backend: "a track ends once its point is hidden" (a point is visible while
    its grain is visible, inside the image and not under the probe; gmvh_core.tracking.truth).
    Every grain hidden for one frame ends every track seeded before it; rows seeded after it
    are tracked."""
    from gmvh_core.tracking.grid import make_plan
    from gmvh_core.tracking.truth import track_truth

    cfg = TINY.with_(backend="truth")
    frames = tracked_frames(clip, cfg)
    assert clip.meta.roi_px is not None
    roi = tuple(int(v) for v in clip.meta.roi_px)
    plan = make_plan(cfg, roi, "right", frames, 0.0)  # type: ignore[arg-type]
    truth = dict(clip.load_truth())
    hidden = 10  # step
    vis = truth["grain_visible"].copy()
    vis[frames[hidden]] = False
    truth["grain_visible"] = vis
    out = track_truth(truth, plan, cfg, (clip.meta.width, clip.meta.height))
    before = plan.row_start_step < hidden
    assert out.visible[hidden - 1, before].mean() > 0.5
    assert not out.visible[hidden:, before].any()
    assert out.visible[-1, ~before].mean() > 0.5


def test_a_failed_write_of_a_clips_quality_leaves_its_old_tracks(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """A clip folder of the tracks is replaced as a whole (docs/FORMAT.md: "a clip folder is
    built under a temporary name and renamed as a whole"), so its quality.json is always that
    of its tracks.npz: a run that fails writing a re-tracked clip's quality leaves the old
    pair, and the next run tracks the changed clip again rather than taking the new tracks
    with the old verdict from the cache."""
    import errno
    import shutil

    from gmvh_core.tracking import dataset

    data = tmp_path / "data"
    shutil.copytree(data_root, data)
    out = tmp_path / "tracks"
    args = ["track", str(data), "--out", str(out), "--preset", "tiny", "--max-clips", "1"]
    assert main(args) == 0
    capsys.readouterr()
    folder = out / "disks" / "c0"
    old = {n: (folder / n).read_bytes() for n in ("tracks.npz", "quality.json")}
    # the clip is made again in place with another video
    (data / "disks" / "c0" / "video.mp4").write_bytes(
        (data / "disks" / "c1" / "video.mp4").read_bytes()
    )
    write = dataset.atomic_write_json

    def failing(path: Path, obj: object) -> Path:
        if Path(path).name == "quality.json":
            raise OSError(errno.EIO, "I/O error", str(path))
        return write(path, obj)

    monkeypatch.setattr(dataset, "atomic_write_json", failing)
    assert main(args) == 2
    capsys.readouterr()
    monkeypatch.setattr(dataset, "atomic_write_json", write)
    assert {n: (folder / n).read_bytes() for n in old} == old
    assert main(args) == 0
    assert "1 clips tracked, 0 cached" in capsys.readouterr().out


def test_the_clips_whose_tracking_failed_are_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`failed_clips` names the clips whose quality.json says `gmvh track`'s quality check
    failed them (the clips training leaves out), and only those."""
    from gmvh_core.tracking.result import failed_clips

    data = tmp_path / "data"
    plain_clip(data, "cut", cut_frames(40, cut=16, seed=3), phase=(4, 36))  # lost at the cut
    plain_clip(data, "smooth", cut_frames(40, cut=99, seed=3), phase=(4, 36))
    out = tmp_path / "tracks"
    assert main(["track", str(data), "--out", str(out), "--preset", "tiny"]) == 0
    capsys.readouterr()
    verdicts = {
        c: json.loads((out / "plain" / c / "quality.json").read_text())["failed"]
        for c in ("cut", "smooth")
    }
    assert verdicts == {"cut": True, "smooth": False}
    assert failed_clips(out, ["plain/cut", "plain/smooth"]) == ["plain/cut"]


@pytest.mark.parametrize(
    ("changes", "said"),
    [
        ({"levels": -1}, "tracking option levels -1 (must be 0 or more)"),
        ({"lk_iters": 0}, "lk_iters 0 (must be at least 1)"),
        ({"fb_threshold_px": -1.0}, "fb_threshold_px -1 (must be positive)"),
        ({"fb_threshold_px": float("nan")}, "option fb_threshold_px must be a finite number"),
        ({"min_cell_px": 0.0}, "min_cell_px 0 (must be positive)"),
        ({"border_px": -5.0}, "border_px -5 (must be 0 or more)"),
        ({"entry_edge": "diagonal"}, "entry_edge must be one of right, left, top, bottom"),
        ({"steps": "24"}, "tracking option steps must be of type int, not '24'"),
        ({"grid_rows": 4.0}, "tracking option grid_rows must be of type int, not 4.0"),
    ],
)
def test_a_scripts_bad_tracking_config_is_one_line_before_any_tracking(
    changes: dict[str, object], said: str, tmp_path: Path
) -> None:
    """A script's TrackConfig: OpenCV's assertion for levels -1, a KeyError for an unknown
    edge, TypeErrors for a string or float count, and a negative or NaN forward-backward
    threshold tracked every clip with every point lost (QA sweep)."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.tracking.dataset import track_dataset

    cfg = TINY.with_(**changes)
    with pytest.raises(GmvhError, match=re.escape(said)):
        cfg.validate()
    with pytest.raises(GmvhError, match=re.escape(said)):
        track_dataset(tmp_path / "data", tmp_path / "t", cfg)
    assert not (tmp_path / "t").exists()


def test_a_given_roi_and_config_of_another_kind_are_refused(tmp_path: Path) -> None:
    """roi (10.5, 0, 100, 100) was cut to 10 without a word, (1, 2, 3) was a ValueError, and
    a preset's name for track_dataset's config an AttributeError."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.tracking.dataset import track_dataset
    from gmvh_core.tracking.grid import checked_roi

    assert checked_roi(None) is None and checked_roi((1, 2, 30.0, np.int64(40))) == (1, 2, 30, 40)
    for roi in ((10.5, 0, 100, 100), (1, 2, 3), "0,0,8,8x", (0, 0, float("inf"), 4)):
        with pytest.raises(GmvhError, match="roi must be four whole pixel numbers x, y, w, h"):
            checked_roi(roi)
    with pytest.raises(GmvhError, match="config must be a TrackConfig .* not str"):
        track_dataset(tmp_path / "data", tmp_path / "t", "tiny")  # type: ignore[arg-type]
