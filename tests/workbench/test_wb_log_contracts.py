"""Contracts of what is logged to Rerun (timelines, tracked points and trails, force, quality,
the latent map), of the live training stream and of the panel's first view that the other
workbench tests leave open: each test names the one it checks."""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import viser
from rerun.chunk import RrdReader
from wb_helpers import MemoryRecordings

from gmvh_core.errors import GmvhError
from gmvh_core.learn.train import EpochInfo
from gmvh_core.recording import Clip, load_clip
from gmvh_core.tracking.result import TrackResult
from workbench import live
from workbench import log as L
from workbench import state as S
from workbench.controller import Workbench
from workbench.demo_data import DemoRun
from workbench.panel import Panel, parse_roi
from workbench.sources import load_run_data
from workbench.viewer import free_port

Rows = dict[str, list[dict[str, Any]]]


def _rows_of(path: Path) -> Rows:
    """Entity path -> every row logged to it, each a dict of its index values (frame, time in
    seconds, epoch) and components (static rows have no index)."""
    out: Rows = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols: dict[str, list[Any]] = {}
        for name in (L.FRAME, L.EPOCH):
            if name in batch.schema.names:
                cols[name] = batch.column(name).to_pylist()
        if L.TIME in batch.schema.names:  # (duration[ns] -> seconds)
            ns = batch.column(L.TIME).cast(pa.int64()).to_pylist()
            cols[L.TIME] = [None if v is None else v / 1e9 for v in ns]
        for name, field in zip(batch.schema.names, batch.schema, strict=True):
            if (field.metadata or {}).get(b"rerun:kind") == b"data":
                cols[name] = batch.column(name).to_pylist()
        for i in range(batch.num_rows):
            out[chunk.entity_path.lstrip("/")].append({n: v[i] for n, v in cols.items()})
    return dict(out)


class Memory:
    """A recording in memory, read back as rows."""

    def __init__(self, tmp_path: Path) -> None:
        self.rec = rr.RecordingStream("gmvh_test_contracts")
        self.mem = self.rec.memory_recording()
        self.path = tmp_path / "memory.rrd"

    def rows(self) -> Rows:
        self.rec.flush()
        self.path.write_bytes(self.mem.drain_as_bytes())
        return _rows_of(self.path)


def _timed(rows: list[dict[str, Any]], component: str) -> list[dict[str, Any]]:
    """The rows on the frame timeline, in frame order."""
    return sorted((r for r in rows if r.get(L.FRAME) is not None and r.get(component) is not None),
                  key=lambda r: r[L.FRAME])  # fmt: skip


def _packed(rgba: tuple[int, ...]) -> int:
    r, g, b, a = rgba
    return r << 24 | g << 16 | b << 8 | a


@pytest.fixture
def clip(demo_master: DemoRun) -> Clip:
    return load_clip(demo_master.data / demo_master.keys[0])


# ---- the video -------------------------------------------------------------------------------
def test_a_big_videos_margin_reaching_past_the_end_keeps_the_last_frame(
    clip: Clip, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A big clip whose phase plus margin covers the whole video goes in with every frame."""
    monkeypatch.setattr(L, "BIG_VIDEO_BYTES", 1)
    monkeypatch.setattr(L, "SHOWN_MARGIN_S", 1000.0)
    m = Memory(tmp_path)
    assert L.log_clip(m.rec, clip) == clip.meta.n_frames
    frames = [r[L.FRAME] for r in _timed(m.rows()[L.VIDEO], "VideoFrameReference:timestamp")]
    assert frames == list(range(clip.meta.n_frames))


# ---- the ROI ---------------------------------------------------------------------------------
def test_an_roi_changed_since_tracking_is_amber_and_an_unchanged_one_white(tmp_path: Path) -> None:
    """The pending ROI is drawn in ROI_PENDING_COLOR beside the tracks' own; a tracked one white."""
    m = Memory(tmp_path)
    L.log_roi(m.rec, [10, 20, 30, 40], tracked=[1, 2, 3, 4])
    rows = m.rows()
    assert rows[L.ROI][-1]["Boxes2D:colors"] == [_packed(L.ROI_PENDING_COLOR)]
    assert rows[L.ROI_TRACKED][-1]["Boxes2D:half_sizes"] == [[1.5, 2.0]]
    assert rows[L.ROI_TRACKED][-1]["Boxes2D:centers"] == [[2.5, 4.0]]
    L.log_roi(m.rec, [10, 20, 30, 40], tracked=[10, 20, 30, 40])
    assert m.rows()[L.ROI][-1]["Boxes2D:colors"] == [_packed(L.ROI_COLOR)]


# ---- tracked points and trails -----------------------------------------------------------------
def _two_tracks() -> TrackResult:
    """1 row of 2 points over 4 steps (frames 0, 2, 4, 6): x = 10 + step, y = 20 + 5 * point;
    point 0's fb error is 5 px at step 2, point 1's exactly 1 px at step 1."""
    t = 4
    pts = np.zeros((2, t, 1, 2), dtype=np.float32)
    pts[0] = (10 + np.arange(t))[:, None, None]
    pts[1] = np.array([20.0, 25.0])[None, None, :]
    fb = np.full((t, 1, 2), 0.1, dtype=np.float32)
    fb[2, 0, 0] = 5.0
    fb[1, 0, 1] = L.FB_BAD_PX
    frames = np.array([0, 2, 4, 6], dtype=np.int32)
    roi = np.array([0, 0, 40, 40], np.int32)
    return TrackResult(pts, np.ones((t, 1, 2), bool), frames, np.zeros(1, np.int32), fb, fb * 0,
                       roi, {})  # fmt: skip


def test_points_are_classed_by_an_fb_error_over_the_threshold_on_both_timelines(
    clip: Clip, tmp_path: Path
) -> None:
    """Class ids: 'fb error > 1 px' is strictly over (1 px is tracked); time = frame / fps."""
    m = Memory(tmp_path)
    L.log_tracks(m.rec, clip, _two_tracks())
    rows = _timed(m.rows()[L.POINTS], "Points2D:class_ids")
    assert [r[L.FRAME] for r in rows] == [0, 2, 4, 6, 8]
    for r in rows:
        assert r[L.TIME] == pytest.approx(r[L.FRAME] / clip.meta.fps)
    good, bad = L.CLASS_GOOD, L.CLASS_BAD_FB
    assert [r["Points2D:class_ids"] for r in rows] == [
        [good, good], [good, good], [bad, good], [good, good], []]  # fmt: skip
    np.testing.assert_allclose(rows[1]["Points2D:positions"], [[11.5, 20.5], [11.5, 25.5]])


def test_trails_hold_the_last_three_positions_of_every_point_alive(
    clip: Clip, tmp_path: Path
) -> None:
    """A trail is the point's positions at steps s-2..s (the first step repeated before it),
    at Rerun's pixel centres (+0.5), for a point with a high fb error too."""
    m = Memory(tmp_path)
    L.log_tracks(m.rec, clip, _two_tracks())
    rows = _timed(m.rows()[L.TRAILS], "LineStrips2D:strips")
    assert [r[L.FRAME] for r in rows] == [0, 2, 4, 6, 8]
    for step, r in enumerate(rows[:-1]):
        xs = [10.5 + max(step - back, 0) for back in (2, 1, 0)]
        want = [[[x, y] for x in xs] for y in (20.5, 25.5)]
        np.testing.assert_allclose(r["LineStrips2D:strips"], want, err_msg=f"step {step}")
    assert rows[-1]["LineStrips2D:strips"] == []


# ---- force and quality -----------------------------------------------------------------------
def test_force_is_on_the_videos_clock(clip: Clip, tmp_path: Path) -> None:
    """A force sample at t_s is at t_s - video_start_s on the time timeline (frame: x fps)."""
    start = 0.25
    late = replace(clip, meta=replace(clip.meta, video_start_s=start))
    m = Memory(tmp_path)
    force = late.load_force()
    assert L.log_force(m.rec, late) == len(force.t_s)
    rows = [r for r in m.rows()[L.FORCE_N] if r.get("Scalars:scalars") is not None]
    got = sorted((r[L.TIME], r["Scalars:scalars"][0]) for r in rows if r.get(L.TIME) is not None)
    want = sorted(zip((force.t_s - start).tolist(), force.resultant.tolist(), strict=True))
    np.testing.assert_allclose(got, want, atol=1e-6)
    for r in _timed(rows, "Scalars:scalars"):
        assert r[L.FRAME] == round(r[L.TIME] * clip.meta.fps)


def test_the_force_fit_spans_the_window_given(clip: Clip, tmp_path: Path) -> None:
    """True and predicted go to their own series, evenly over `span` (on the force's clock)."""
    late = replace(clip, meta=replace(clip.meta, video_start_s=0.5))
    m = Memory(tmp_path)
    true, pred = np.arange(5.0), 10 + np.arange(5.0)
    assert L.log_force_fit(m.rec, late, true, pred, span=(1.0, 2.0)) == 10
    rows = m.rows()
    for entity, values in ((L.FIT_TRUE, true), (L.FIT_PRED, pred)):
        got = sorted((r[L.TIME], r["Scalars:scalars"][0]) for r in rows[entity]
                     if r.get(L.TIME) is not None)  # fmt: skip
        np.testing.assert_allclose(got, [(0.5 + n / 4, v) for n, v in enumerate(values)])


def test_quality_counts_the_rows_seeded_so_far_and_the_alive_points_fb_error(
    clip: Clip, tmp_path: Path
) -> None:
    """Alive fraction over the points seeded by each step; fb median and p90 of alive points."""
    t = 3
    pts = np.full((2, t, 2, 5), 7.0, dtype=np.float32)
    pts[:, 0, 1] = np.nan  # row 1 is seeded at step 1
    pts[:, 2, 0, 0] = np.nan  # and one point of row 0 is lost at step 2
    fb = np.tile(np.arange(10, dtype=np.float32).reshape(2, 5), (t, 1, 1))
    fb[~np.isfinite(pts[0])] = np.nan
    steps, starts = np.array([0, 1, 2], np.int32), np.array([0, 1], np.int32)
    roi = np.zeros(4, np.int32)
    tracks = TrackResult(pts, np.isfinite(pts[0]), steps, starts, fb, fb * 0, roi, {})
    m = Memory(tmp_path)
    assert L.log_quality(m.rec, clip, tracks) == 9
    rows = m.rows()

    def series(entity: str) -> list[float]:
        return [r["Scalars:scalars"][0] for r in _timed(rows[entity], "Scalars:scalars")]

    np.testing.assert_allclose(series(L.ALIVE), [1.0, 1.0, 0.9])
    np.testing.assert_allclose(series(L.FB_MEDIAN), [2.0, 4.5, 5.0])
    np.testing.assert_allclose(series(L.FB_P90), [3.6, 8.1, 8.2])


# ---- the latent map --------------------------------------------------------------------------
Z = np.array([[-5.0, 0.5, 1.0, 2.0], [-4.0, 1.0, 3.0, 4.0]])


def test_the_maps_axes_reach_past_every_clip_even_all_on_one_side(tmp_path: Path) -> None:
    """The axes span 1.1 x the largest |coordinate|, clips left of the origin included."""
    m = Memory(tmp_path)
    L.log_latents(m.rec, ["a/1", "b/1"], ["a", "b"], Z, (0, 1), {}, set())
    axes = m.rows()[L.LATENT_AXES][-1]["LineStrips2D:strips"]
    np.testing.assert_allclose(axes, [[[-5.5, 0], [5.5, 0]], [[0, 5.5], [0, -5.5]]])


def test_3d_view_and_parallel_coordinates_of_the_latents(tmp_path: Path) -> None:
    """3-D: (z_i, z_j, lowest other dim); parallel: a line per clip through (d, -z_d)."""
    m = Memory(tmp_path)
    L.log_latents(m.rec, ["a/1", "b/1"], ["a", "b"], Z, (2, 0), {}, set())
    rows = m.rows()
    np.testing.assert_allclose(
        rows[L.LATENT_3D][-1]["Points3D:positions"], [[1.0, -5.0, 0.5], [3.0, -4.0, 1.0]]
    )
    strips = rows[L.LATENT_PARALLEL + "/clips"][-1]["LineStrips2D:strips"]
    np.testing.assert_allclose(strips[0], [[0, 5.0], [1, -0.5], [2, -1.0], [3, -2.0]])


def test_a_retracked_clip_gets_an_arrow_from_its_place_and_one_off_the_map_none(
    tmp_path: Path,
) -> None:
    """The arrow starts at the clip's point and ends at its new latent's; a re-tracked clip the
    map has no point for is drawn without one (no KeyError)."""
    m = Memory(tmp_path)
    moved = {"b/1": np.array([1.0, -2.0, 0.0, 0.0]), "gone/9": np.array([0.0, 1.0, 0.0, 0.0])}
    L.log_latents(m.rec, ["a/1", "b/1"], ["a", "b"], Z, (0, 1), {}, set(), moved=moved)
    rows = m.rows()
    np.testing.assert_allclose(rows[L.LATENT_MOVED][-1]["Points2D:positions"],
                               [[1.0, 2.0], [0.0, -1.0]])  # fmt: skip
    arrow = rows[L.LATENT_MOVES][-1]
    np.testing.assert_allclose(arrow["Arrows2D:origins"], [[-4.0, -1.0]])
    np.testing.assert_allclose(arrow["Arrows2D:vectors"], [[5.0, 3.0]])


# ---- the live training stream ----------------------------------------------------------------
def test_the_stream_logs_each_epochs_losses_and_a_2d_latent_at_its_epoch(tmp_path: Path) -> None:
    """Train and val loss values at the epoch given (a resumed run's 5, 6); a 2-D latent is
    mapped; a constant dim normalizes to 0, not NaN; unseen clips' boxes sit on their points."""
    out = tmp_path / "train.rrd"
    streamer = live.TrainingStreamer(save=out, unseen={"sand"})
    z = np.array([[1.0, 2.0], [1.0, 4.0], [1.0, 6.0]], np.float32)
    keys, materials = ["millet/a", "sand/a", "sand/b"], ["millet", "sand", "sand"]
    streamer(EpochInfo(5, 0.9, 1.1, z, keys, materials))
    streamer(EpochInfo(6, 0.8, float("nan"), z, keys, materials))
    streamer.close()
    rows = _rows_of(out)
    train = [r for r in rows[f"{L.LOSS}/train"] if r.get(L.EPOCH) is not None]
    assert [(r[L.EPOCH], r["Scalars:scalars"]) for r in train] == [(5, [0.9]), (6, [0.8])]
    val = [r for r in rows[f"{L.LOSS}/val"] if r.get(L.EPOCH) is not None]
    assert [(r[L.EPOCH], r["Scalars:scalars"]) for r in val] == [(5, [1.1])]
    s = np.sqrt(1.5)  # (2, 4, 6): mean 4, population sd sqrt(8/3); 2 / sd
    clips = [r for r in rows[L.LATENT_CLIPS] if r.get(L.EPOCH) is not None]
    assert [r[L.EPOCH] for r in clips] == [5, 6]
    np.testing.assert_allclose(clips[-1]["Points2D:positions"], [[0, s], [0, 0], [0, -s]],
                               atol=1e-5)  # fmt: skip
    boxes = rows[L.LATENT_UNSEEN][-1]["Boxes2D:centers"]
    np.testing.assert_allclose(boxes, [[0, 0], [0, -s]], atol=1e-5)


def test_the_stream_colours_clips_by_the_data_sets_catalog(
    demo_master: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gmvh train --data DATA --rerun-save`: clips take their material's size colour."""
    monkeypatch.delenv("RANK", raising=False)
    out = tmp_path / "train.rrd"
    args = argparse.Namespace(rerun=False, rerun_save=str(out), data=str(demo_master.data),
                              unseen=None, resume=False)  # fmt: skip
    streamer = live.streamer_from_args(args)
    z = np.array([[0.0, 1.0], [1.0, 0.0]], np.float32)
    streamer(EpochInfo(1, 0.5, 0.6, z, ["millet/a", "nothing/a"], ["millet", "nothing"]))
    streamer.close()
    colors = _rows_of(out)[L.LATENT_CLIPS][-1]["Points2D:colors"]
    assert colors == [_packed(L.SIZE_COLORS["small"]), _packed(L.UNMARKED_COLOR)]


# ---- the panel ---------------------------------------------------------------------------------
def test_an_roi_of_five_numbers_is_refused() -> None:
    """parse_roi takes exactly four numbers."""
    with pytest.raises(GmvhError, match="type four numbers x, y, w, h, not 5"):
        parse_roi("1 2 3 4 5")


@pytest.fixture
def open_panel(demo: DemoRun, tmp_path: Path) -> Iterator[Any]:
    """Builds a Panel over a given session (as `gmvh workbench --session` opens it)."""
    servers: list[viser.ViserServer] = []

    def build(session: S.Session) -> Panel:
        data = load_run_data(demo.run, with_model=False)
        state = S.WorkbenchState(session, "opened", tmp_path / "sessions", data)
        bench = Workbench(state, MemoryRecordings())
        bench.show_clip()
        servers.append(viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"),
                                         verbose=False))  # fmt: skip
        return Panel(servers[-1], bench)

    yield build
    for server in servers:
        server.stop()


def test_the_panel_opens_on_the_sessions_filter_axes_and_marks(
    open_panel: Any, demo: DemoRun
) -> None:
    """Its first view shows the session's material filter, axis pair and marks."""
    session = S.Session(run=str(demo.run), material_filter="millet", axis_pair=[3, 2],
                        size_class={"millet": "large"})  # fmt: skip
    p = open_panel(session)
    assert p.material.value == "millet"
    assert (p.axis_i.value, p.axis_j.value) == ("z3", "z2")
    assert (p.size["millet"].value, p.density["millet"].value) == ("large", "medium")


def test_marks_of_a_material_not_in_the_data_set_are_said_and_break_no_control(
    open_panel: Any, demo: DemoRun
) -> None:
    """Said at the panel's top; a later change writing the dropdowns back skips them."""
    p = open_panel(S.Session(run=str(demo.run), size_class={"snad": "small"}))
    assert "class marks for materials not in the data set: snad" in p.status.content
    p.axis_i.value = "z2"
    assert p.state.axis_pair == (2, 1) and p.session_msg.content == ""


def test_the_ranking_lists_the_six_best_pairs_and_a_drag_shows_in_the_roi_field(
    open_panel: Any, demo: DemoRun
) -> None:
    """A 4-D latent's six pairs are all listed; a dragged ROI is written into the typed field."""
    p = open_panel(S.Session(run=str(demo.run)))
    numbered = [ln for ln in p.ranking.content.splitlines() if ln[:1].isdigit()]
    assert [ln.split(".")[0] for ln in numbered] == ["1", "2", "3", "4", "5", "6"]
    p.roi_scene.on_roi([0, 10, 40, 30], False)
    assert p.roi.value == "0, 10, 40, 30"


def test_force_fit_samples_outside_the_video_are_on_the_time_timeline_only(
    clip: Clip, tmp_path: Path
) -> None:
    """log_force_fit put a sample before the video's start on frame -15 and one past its end
    on a frame after the last (log_force already kept them on the time timeline only)."""
    meta = clip.meta
    m = Memory(tmp_path)
    t0 = meta.video_start_s - 0.5
    t1 = meta.video_start_s + (meta.n_frames - 1) / meta.fps + 0.5
    L.log_force_fit(m.rec, clip, np.zeros(5), np.ones(5), span=(t0, t1))
    logged = m.rows()
    for entity in (L.FIT_TRUE, L.FIT_PRED):
        rows = [r for r in logged[entity] if r.get("Scalars:scalars") is not None]
        assert len([r for r in rows if r.get(L.TIME) is not None]) == 5
        frames = sorted(r[L.FRAME] for r in rows if r.get(L.FRAME) is not None)
        assert len(frames) == 3 and 0 <= frames[0] and frames[-1] < meta.n_frames


def test_a_map_of_clips_all_at_the_origin_keeps_axes_of_unit_length(tmp_path: Path) -> None:
    """One clip, or every clip, at the origin made a span of 0: axes of zero length and the
    legend's seven entries drawn on the clip. The map falls back to a span of 1, as an empty
    map does."""
    m = Memory(tmp_path)
    L.log_latents(m.rec, ["a/1"], ["a"], np.zeros((1, 4)), (0, 1), {}, set())
    axes = m.rows()[L.LATENT_AXES][-1]["LineStrips2D:strips"]
    np.testing.assert_allclose(axes, [[[-1, 0], [1, 0]], [[0, 1], [0, -1]]])
