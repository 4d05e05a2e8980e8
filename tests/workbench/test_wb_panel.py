"""The viser panel in process: GUI events -> state -> what is logged to Rerun."""

from __future__ import annotations

import json
import os
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
from wb_helpers import make_bench

from gmvh_core.errors import GmvhError
from workbench import log as L
from workbench import state as S
from workbench.demo_data import DemoRun
from workbench.export import export
from workbench.panel import ALL, FAILED_MARK, Panel, parse_roi
from workbench.viewer import free_port


@pytest.fixture
def panel(demo: DemoRun, tmp_path: Path) -> Iterator[tuple[Panel, Any]]:
    state, bench, mems = make_bench(demo.run, tmp_path / "sessions", "gui")
    server = viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"), verbose=False)
    p = Panel(server, bench, export=lambda folder: export(bench, folder))
    yield p, mems
    server.stop()


def test_axis_pair_dropdowns_relog_the_map(panel: tuple[Panel, Any], tmp_path: Path) -> None:
    p, mems = panel
    mems.read_last(tmp_path / "before.rrd")  # drain what showing the clip logged
    p.axis_i.value = "z2"
    assert p.state.axis_pair == (2, 1)
    assert S.load_session(tmp_path / "sessions", "gui").axis_pair == [2, 1]
    ents = mems.read_last(tmp_path / "after.rrd")
    table = p.bench.run.latents
    xy = np.array(list(ents[L.LATENT_CLIPS].last["Points2D:positions"]), dtype=float)
    # latents.csv as it is (the map normalized it again over the clips shown)
    np.testing.assert_allclose(xy[:, 0], table.z[:, 2], atol=1e-5)
    np.testing.assert_allclose(xy[:, 1], -table.z[:, 1], atol=1e-5)
    p.axis_j.value = "z2"  # y set to x's dim: the two swap (the same dim twice is no pair)
    assert p.state.axis_pair == (1, 2)
    assert (p.axis_i.value, p.axis_j.value) == ("z1", "z2")  # the dropdowns show the state
    p.axis_i.value = "z2"  # and back, from the other side
    assert p.state.axis_pair == (2, 1) and (p.axis_i.value, p.axis_j.value) == ("z2", "z1")
    p.axis_j.value = "z3"
    assert p.state.axis_pair == (2, 3) and p.session_msg.content == ""
    p.axis_i.value = "junk"  # (a crafted client's value raised out of the callback)
    assert "latent axis 'junk' is not one of z0" in p.session_msg.content
    assert p.state.axis_pair == (2, 3) and (p.axis_i.value, p.axis_j.value) == ("z2", "z3")
    p.session_name.value = "no-such-session"
    p.load.value = True  # a typed name that fails stays in its field to be corrected
    assert "no-such-session" in p.session_msg.content and p.session_name.value == "no-such-session"
    p.notes.value = "after"
    assert p.session_msg.content == ""


def test_class_marks_recolour_and_rerank(panel: tuple[Panel, Any], tmp_path: Path) -> None:
    p, mems = panel
    mems.read_last(tmp_path / "before.rrd")
    before = p.ranking.content
    p.size["millet"].value = "large"
    p.density["coffee_bean"].value = "heavy"
    ents = mems.read_last(tmp_path / "after.rrd")
    table = p.bench.run.latents
    colors = ents[L.LATENT_CLIPS].last["Points2D:colors"]
    radii = ents[L.LATENT_CLIPS].last["Points2D:radii"]
    for n, m in enumerate(table.materials):
        if m == "millet":
            want = L.SIZE_COLORS["large"]
            assert int(colors[n]) == (want[0] << 24 | want[1] << 16 | want[2] << 8 | want[3])
        if m == "coffee_bean":
            assert radii[n] == pytest.approx(L.DENSITY_RADII["heavy"])
    assert p.state.classes()["millet"][0] == "large"
    assert p.ranking.content.startswith("**ranking") and p.ranking.content != before


def test_clip_filter_roi_and_notes(panel: tuple[Panel, Any], demo: DemoRun, tmp_path: Path) -> None:
    p, mems = panel
    p.material.value = "macaroni"
    assert all(k.startswith("macaroni/") for k in p.clip.options)
    assert p.state.session.clip.startswith("macaroni/")
    assert mems.recordings[-1][0] == p.state.session.clip  # a fresh recording for the clip
    p.clip.value = p.clip.options[-1]
    assert mems.recordings[-1][0] == p.clip.options[-1]
    p.material.value = ALL
    assert len(p.clip.options) == len(demo.keys)
    mems.read_last(tmp_path / "drain.rrd")
    p.roi.value = "10, 20, 50, 40"
    p.apply_roi.value = True
    assert p.state.roi_for(p.state.session.clip) == [10, 20, 50, 40]
    box = mems.read_last(tmp_path / "roi.rrd")[L.ROI]
    assert list(box.last["Boxes2D:half_sizes"][0]) == [25.0, 20.0]
    assert p.roi_msg.content == ""  # fits the grid it was tracked with
    p.roi.value = "3, 4, 2, 2"  # inside the frame, kept; too small for the tracker's grid, said
    p.apply_roi.value = True
    assert p.state.roi_for(p.state.session.clip) == [3, 4, 2, 2]
    msg = p.roi_msg.content
    assert msg.startswith("**warning:**") and "ROI 2x2 is too small for a" in msg
    assert msg.endswith("re-tracking it with the 'as tracked' grid would be refused. No preset "
                        "fits it as it is.")  # fmt: skip
    assert p.retrack.disabled  # (it would only fail)
    p.roi.value = "10, 20, 50, 40"  # one that fits clears the warning
    p.apply_roi.value = True
    assert p.roi_msg.content == "" and not p.retrack.disabled
    p.preset.value = "default"  # 11 x 12 cells of 4 px: 48 px across the right edge, not 40
    assert "ROI 50x40 is too small for a 11 x 12 grid" in p.roi_msg.content
    assert "with the 'default' grid would be refused" in p.roi_msg.content
    assert "Presets that fit this clip as it is: as tracked" in p.roi_msg.content
    assert p.retrack.disabled
    p.preset.value = "as tracked"
    assert p.roi_msg.content == "" and not p.retrack.disabled
    p.roi.value = "1, 2, 3"
    p.apply_roi.value = True
    assert "four numbers" in p.roi_msg.content
    p.notes.value = "grains stick"
    assert S.load_session(tmp_path / "sessions", "gui").notes == "grains stick"


def test_save_load_export(panel: tuple[Panel, Any], tmp_path: Path) -> None:
    p, _ = panel
    p.notes.value = "first"
    p.session_name.value = "kept"
    p.save.value = True
    assert (tmp_path / "sessions" / "kept.json").is_file()
    key = p.bench.current_key().replace("/", "-")  # (its default follows the session's name)
    assert p.export_dir.value == f"exports/kept/{key}"
    p.notes.value = "second"
    p.load.value = True
    assert p.state.session.notes == "second"  # autosave went to kept.json after save-as
    S.save_session(tmp_path / "sessions", "old", S.Session(run=str(p.bench.run.run), notes="old"))
    p.session_name.value = "old.json"  # (a file name typed whole)
    p.load.value = True
    assert p.notes.value == "old" and p.state.name == "old" and p.session_name.value == "old"
    assert p.session_msg.content == f"loaded `{tmp_path / 'sessions' / 'old.json'}`"
    p.export_dir.value = str(tmp_path / "exp")
    p.export_button.value = True
    assert {f.name for f in (tmp_path / "exp").iterdir()} >= {
        "workbench.rrd",
        "latent_map.png",
        "force_fit.png",
        "report.md",
        "session.json",
    }
    assert "old" in (tmp_path / "exp" / "report.md").read_text()
    assert (tmp_path / "exp" / "latent_map.png").read_bytes()[:4] == b"\x89PNG"
    # another clip: a folder of its own by default; an export over an earlier one says so
    first = p.bench.current_key()
    p.export_dir.value = p._export_default
    other = next(k for k in p.state.clip_keys() if k != first)
    p.clip.value = other
    assert p.export_dir.value == f"exports/old/{other.replace('/', '-')}"
    p.export_dir.value = str(tmp_path / "exp")  # (typed: it stays)
    p.export_button.value = True
    assert p.session_msg.content.endswith(f"(replacing the export of `{first}` there)")
    assert p.session_msg.content.startswith(f"exported `{other}` to `{tmp_path / 'exp'}`")
    p.clip.value = first
    assert p.export_dir.value == str(tmp_path / "exp")


def _retrack_tiny(p: Panel) -> None:
    """Re-track the current clip with the tiny preset from the panel and wait for it."""
    p.preset.value = "tiny"
    p.retrack.value = True
    thread = p.bench.retrack.thread
    assert thread is not None
    thread.join(timeout=60)
    p.poll()


def test_an_roi_typed_and_not_applied_is_what_retrack_tracks(
    panel: tuple[Panel, Any],
) -> None:
    """Re-track used the last applied ROI while the field showed another, with no word."""
    p, _ = panel
    key = p.bench.current_key()
    x, y, w, h = p.state.roi_for(key) or p._roi() or [0, 0, 0, 0]
    typed = [x, y, w - 2, h]
    p.roi.value = ", ".join(map(str, typed))  # (typed; Apply not pressed)
    _retrack_tiny(p)
    assert p.state.roi_for(key) == typed
    assert [int(v) for v in p.bench.tracks[key].roi] == typed


def test_retrack_in_background(panel: tuple[Panel, Any], tmp_path: Path) -> None:
    p, mems = panel
    n_before = len(mems.recordings)
    _retrack_tiny(p)
    key = p.state.session.clip or p.bench.current_key()
    assert p.progress.value == 100.0, p.bench.retrack.message
    assert "re-tracked" in p.retrack_msg.content
    result = p.bench.tracks[key]
    assert result.points.shape[1] == 24  # the tiny preset's steps
    assert len(mems.recordings) == n_before + 1
    assert mems.recordings[-1][0] == f"{key} (re-tracked)"  # (named apart in the viewer)
    ents = mems.read_last(tmp_path / "retracked.rrd")
    assert ents[L.POINTS].rows == result.points.shape[1] + 2  # (+ static, + none after)


def test_parse_roi() -> None:
    assert parse_roi("1,2, 3 4") == [1, 2, 3, 4]
    assert parse_roi("1.4 2 3 4.6") == [1, 2, 3, 5]
    for text in ("inf,0,10,10", "1e400,0,1,1", "nan 0 1 1"):  # (inf raised OverflowError)
        with pytest.raises(GmvhError, match="type four numbers"):
            parse_roi(text)


def test_failed_retrack_is_reported(panel: tuple[Panel, Any]) -> None:
    p, _ = panel
    p.roi.value = "0, 0, 2, 2"  # too small for the grid: the tracker refuses it
    p.apply_roi.value = True
    _retrack_tiny(p)
    assert p.retrack_msg.content.startswith("failed:")
    assert p.retrack.disabled is True  # (said before: it stays off while the ROI does not fit)
    p.preset.value = "default"  # another preset: the failure of the last one goes; this
    assert p.retrack_msg.content == ""  # one's phase is too long for the clip: said before
    assert "constant-velocity phase has" in p.roi_msg.content
    assert "re-tracking it with the 'default' preset would be refused" in p.roi_msg.content
    p.roi.value = "10, 20, 50, 40"
    p.apply_roi.value = True  # (fits 'as tracked' and 'tiny' but not the default's steps)
    assert p.retrack.disabled and "Presets that fit this clip as it is:" in p.roi_msg.content
    p.preset.value = "tiny"
    assert p.roi_msg.content == "" and p.retrack.disabled is False  # the button comes back


def test_panel_without_latents(demo: DemoRun, tmp_path: Path) -> None:
    """A run not yet embedded: the panel says so, marks still save, nothing crashes."""
    (demo.run / "latents.csv").unlink()
    (demo.run / "axis_pairs.json").unlink()
    state, bench, mems = make_bench(demo.run, tmp_path / "sessions", "bare")
    server = viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"), verbose=False)
    try:
        p = Panel(server, bench)
        assert "no latent map" in p.status.content
        assert p.axis_i.disabled and p.axis_j.disabled
        p.size["millet"].value = "large"
        assert S.load_session(tmp_path / "sessions", "bare").size_class == {"millet": "large"}
        assert "no axis-pair ranking" in p.ranking.content
        assert L.LATENT_CLIPS not in mems.read_last(tmp_path / "bare.rrd")
    finally:
        server.stop()


def test_a_session_with_marks_ranks_by_them_when_loaded_or_opened(
    panel: tuple[Panel, Any], demo: DemoRun, tmp_path: Path
) -> None:
    p, _ = panel
    own = p.ranking.content  # the run's own ranking (`gmvh embed`): the session has no marks
    p.state.save_as("plain")
    p.state.save_as("marked")  # the marks below are saved to it
    p.size["millet"].value = "large"
    p.density["coffee_bean"].value = "heavy"
    marked = [q.label() for q in p.bench.ranking]
    p.state.load("plain")  # a session without marks: back to the run's ranking
    assert p.ranking.content == own and "ranking by `gmvh embed`" in own
    p.state.load("marked")  # the panel shows the loaded session's ranking, not the last one
    assert [q.label() for q in p.bench.ranking] == marked
    assert p.ranking.content != own and "ranking by the class marks" in p.ranking.content
    # a workbench opened on the saved session ranks by its marks from the start
    from workbench.controller import Workbench
    from workbench.sources import load_run_data

    session = S.load_session(tmp_path / "sessions", "marked")
    state = S.WorkbenchState(session, "marked", tmp_path / "sessions", load_run_data(demo.run))
    assert [q.label() for q in Workbench(state, lambda key: None).ranking] == marked


def test_roi_of_the_first_clip_reaches_rerun_and_the_export(
    panel: tuple[Panel, Any], tmp_path: Path
) -> None:
    """A new session shows the first clip with no clip chosen: an ROI typed for it is logged
    to the live recording, drawn on frame 0, and in the exported .rrd."""
    p, mems = panel
    assert p.state.session.clip is None
    mems.read_last(tmp_path / "drain.rrd")
    p.roi.value = "12, 22, 60, 30"
    p.apply_roi.value = True
    assert p.state.roi_for(p.bench.current_key()) == [12, 22, 60, 30]
    box = mems.read_last(tmp_path / "roi.rrd")[L.ROI]
    assert list(box.last["Boxes2D:half_sizes"][0]) == [30.0, 15.0]
    assert p.roi_scene.roi_handle is not None
    p.export_dir.value = str(tmp_path / "exp")
    p.export_button.value = True
    from wb_helpers import read_rrd

    exported = read_rrd(tmp_path / "exp" / "workbench.rrd")[L.ROI]
    assert list(exported.last["Boxes2D:half_sizes"][0]) == [30.0, 15.0]
    p.roi_scene.show_roi(None)  # a clip without an ROI: the earlier rectangle goes
    assert p.roi_scene.roi_handle is None


def test_an_roi_its_tracks_were_not_made_in_is_drawn_and_said_so(
    panel: tuple[Panel, Any], tmp_path: Path
) -> None:
    """A user changed a clip's ROI and saw the new box over points tracked in the old one (some
    above it), and the export named the new ROI alone. Until it is re-tracked, the new box is
    amber and labelled, the tracks' own ROI is drawn beside it, and the panel and the export
    say so; re-tracked, all three go."""
    from wb_helpers import read_rrd

    p, mems = panel
    key = p.bench.current_key()
    old = p.bench.tracked_roi(key)
    assert old is not None and p.state.roi_for(key) == old and p.bench.roi_change(key) is None
    mems.read_last(tmp_path / "drain.rrd")
    p.roi.value = "12, 22, 60, 30"
    p.apply_roi.value = True
    p.poll()
    ents = mems.read_last(tmp_path / "roi.rrd")
    assert list(ents[L.ROI].last["Boxes2D:labels"]) == ["ROI not tracked yet (re-track)"]
    assert list(ents[L.ROI].last["Boxes2D:show_labels"]) == [True]
    tracked = ents[L.ROI_TRACKED].last["Boxes2D:half_sizes"][0]
    assert list(tracked) == [old[2] / 2, old[3] / 2]
    said = f"tracked in ROI {','.join(map(str, old))}, not in its ROI 12,22,60,30"
    assert said in p.clip_msg.content
    p.export_dir.value = str(tmp_path / "exp")
    p.export_button.value = True
    report = (tmp_path / "exp" / "report.md").read_text(encoding="utf-8")
    assert f"ROI x 12, y 22, w 60, h 30 px: the points shown were {said}" in report
    assert L.ROI_TRACKED in read_rrd(tmp_path / "exp" / "workbench.rrd")
    _retrack_tiny(p)
    assert p.bench.tracked_roi(key) == [12, 22, 60, 30] and p.bench.roi_change(key) is None
    assert "not in its ROI" not in p.clip_msg.content
    ents = mems.read_last(tmp_path / "retracked.rrd")
    assert list(ents[L.ROI].last["Boxes2D:labels"]) == ["ROI"]
    assert "Boxes2D:half_sizes" not in ents[L.ROI_TRACKED].last  # (cleared)


def test_marks_of_held_out_materials_do_not_move_the_ranking(panel: tuple[Panel, Any]) -> None:
    """The panel ranks on the seen materials' clips, as `gmvh embed` does."""
    p, _ = panel
    p.size["millet"].value = "large"
    ranked = [q.label() for q in p.bench.ranking]
    for value in ("small", "medium"):  # macaroni is the demo run's unseen material
        p.size["macaroni"].value = value
        assert [q.label() for q in p.bench.ranking] == ranked


def test_the_panel_says_what_the_shown_clips_view_lacks(panel: tuple[Panel, Any]) -> None:
    """It was a log line only (no tracks, no predicted force and why)."""
    p, _ = panel
    assert p.bench.run.model is None  # (the demo run has no trained model)
    key = p.bench.current_key()
    part = next(n for n in ("train", "val", "test", "unseen") if key in p.bench.run.split[n])
    assert p.clip_msg.content == f"split: {part}\n\n⚠ no predicted force: no model in the run"
    other = next(k for k in p.state.clip_keys() if k != p.bench.current_key())
    p.clip.value = other
    assert p.bench.current_key() == other and "no model in the run" in p.clip_msg.content


def test_the_force_figure_of_a_clip_without_force_draws_no_empty_legend(
    demo: DemoRun, tmp_path: Path
) -> None:
    """A video-only clip's export printed matplotlib's "No artists with labels" warning."""
    import warnings

    from workbench.export import plot_force_fit

    _, bench, _ = make_bench(demo.run, tmp_path / "sessions")
    bench.run.clip(bench.current_key()).meta.has_force = False  # (as an ingested video alone)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert plot_force_fit(bench, tmp_path / "force.png") == "no force recorded"
    assert (tmp_path / "force.png").stat().st_size > 0


def test_panel_messages_stand_where_they_belong(panel: tuple[Panel, Any], tmp_path: Path) -> None:
    """From a walkthrough: an empty export folder exported into the server's working folder;
    a refused path (OSError) was a traceback in the server's log with a stale message in the
    panel; an ROI error showed under the session folder; a re-tracking's message stayed on
    another clip; a failed tracking showed as if fine."""
    p, _ = panel
    p.export_dir.value = "  "
    p.export_button.value = True
    assert p.session_msg.content == "**error:** give an export folder (a new one)"
    (tmp_path / "afile").write_text("x")
    p.export_dir.value = str(tmp_path / "afile" / "exp")
    p.export_button.value = True
    assert p.session_msg.content.startswith("**error:**")
    assert str(tmp_path / "afile") in p.session_msg.content
    before = p.session_msg.content
    p.roi.value = "700, 0, 10, 10"
    p.apply_roi.value = True
    assert "is not inside the" in p.roi_msg.content
    assert p.session_msg.content == before  # (not written there)
    p.retrack.value = True  # (the refused ROI still typed: Re-track applies it, and says why not)
    assert "is not inside the" in p.roi_msg.content and p.bench.retrack.thread is None
    p.roi.value = p._roi_text()  # (corrected: the one applied)
    _retrack_tiny(p)
    assert "re-tracked" in p.retrack_msg.content
    first = p.bench.current_key()
    p.clip.value = next(k for k in p.clip.options if k != first)
    p.poll()
    assert p.retrack_msg.content == "" and p.roi_msg.content == ""
    p.clip.value = first
    p.poll()
    assert p.retrack_msg.content != ""  # its own clip's message is back


def test_a_failed_tracking_is_noted_beside_the_clip(demo: DemoRun, tmp_path: Path) -> None:
    from workbench.controller import tracking_failed

    state, bench, _ = make_bench(demo.run, tmp_path / "sessions", "failed")
    key = bench.current_key()
    tracks = bench.tracks_of(key)
    assert tracks is not None and tracking_failed(tracks) is None
    lost = type(tracks)(**{**tracks.__dict__})
    lost.points = tracks.points.copy()
    lost.points[:, 1:] = np.nan  # every track lost after the first step, inside the frame
    why = tracking_failed(lost)
    assert why is not None and why.startswith("tracking failed (")
    assert "grains that stick in clumps, an oil film" in why  # (what may cause it)
    bench.tracks[key] = lost
    bench.log_tracks(key)
    assert bench.clip_notes[key].startswith(why)


def _reopen(run: Path, sessions: Path, name: str) -> Any:
    """A second workbench on the saved session `name` (as `gmvh workbench --session` opens)."""
    from wb_helpers import MemoryRecordings

    from workbench.controller import Workbench
    from workbench.sources import load_run_data

    state = S.WorkbenchState(S.load_session(sessions, name), name, sessions, load_run_data(run))
    return Workbench(state, MemoryRecordings())


def test_retracking_is_kept_with_the_session(
    panel: tuple[Panel, Any], demo: DemoRun, tmp_path: Path
) -> None:
    """A re-tracking outlives the workbench: saved beside the session, shown again when it is
    opened, copied into an export, and dropped from the session by its button."""
    p, _ = panel
    sessions = tmp_path / "sessions"
    key = p.bench.current_key()
    assert p.drop.disabled  # nothing re-tracked yet
    _retrack_tiny(p)
    name = S.load_session(sessions, "gui").retracked[key]
    assert (sessions / name).is_file() and "kept with the session" in p.clip_msg.content
    again = _reopen(demo.run, sessions, "gui")
    shown = again.tracks_of(key)
    assert shown is not None and shown.digest() == p.bench.tracks[key].digest()
    assert shown.points.shape[1] == 24  # the tiny preset's, not the tracks folder's
    from workbench.panel import _made_with

    made = _made_with(shown)  # what it was made with, said again after a restart
    assert made in p.clip_msg.content and ", 24 steps of " in made and made.startswith("lk, ")
    folder = tmp_path / "exp"
    p.export_dir.value = str(folder)
    p.export_button.value = True
    saved = S.Session.from_json(json.loads((folder / "session.json").read_text()), folder)
    assert (
        saved.retracked == {key: name}
        and (folder / name).read_bytes() == (sessions / name).read_bytes()
    )
    assert f"kept as `{name}`" in (folder / "report.md").read_text()
    p.poll()
    assert not p.drop.disabled
    p.drop.value = True  # back to the tracks folder's
    assert key not in p.bench.tracks and S.load_session(sessions, "gui").retracked == {}
    folder_tracks = p.bench.tracks_of(key)
    assert folder_tracks is not None and folder_tracks.points.shape[1] != 24
    assert (sessions / name).is_file()  # (other sessions may name it)


def test_an_export_after_the_retracking_file_went_carries_the_tracks_shown(
    panel: tuple[Panel, Any], demo: DemoRun, tmp_path: Path
) -> None:
    """The session's re-tracking file deleted while it is shown: the export failed and left an
    empty tracks/ folder in the new export folder (found by a walkthrough). It now writes the
    tracks shown; a session naming a missing file says to re-track, not to run `gmvh track`."""
    p, _ = panel
    sessions = tmp_path / "sessions"
    key = p.bench.current_key()
    _retrack_tiny(p)
    name = S.load_session(sessions, "gui").retracked[key]
    shown = p.bench.tracks[key].digest()
    (sessions / name).unlink()
    folder = tmp_path / "new" / "exp"
    p.export_dir.value = str(folder)
    p.export_button.value = True
    assert "exported" in p.session_msg.content, p.session_msg.content
    saved = S.Session.from_json(json.loads((folder / "session.json").read_text()), folder)
    assert saved.retracked == {key: name}
    from gmvh_core.tracking.result import TrackResult

    assert TrackResult.load(folder / name).digest() == shown
    assert not [p.name for p in folder.iterdir() if p.name.startswith(".")]
    again = _reopen(demo.run, sessions, "gui")
    assert key not in again.tracks
    said = " | ".join(again.retrack_warnings)
    assert f"{sessions / name}: the session's re-tracking of {key} is not there (re-track" in said
    assert "gmvh track" not in said


def test_unreadable_retracking_is_said(
    panel: tuple[Panel, Any], demo: DemoRun, tmp_path: Path
) -> None:
    p, _ = panel
    sessions = tmp_path / "sessions"
    key = p.bench.current_key()
    _retrack_tiny(p)
    name = S.load_session(sessions, "gui").retracked[key]
    (sessions / name).write_bytes(b"cut")
    again = _reopen(demo.run, sessions, "gui")
    assert key not in again.tracks  # the tracks folder's are shown
    p.session_name.value = "gui"  # loaded in the panel: said at its top
    p.load.value = True
    assert str(sessions / name) in p.status.content and "unreadable" in p.status.content
    assert any(str(sessions / name) in w and "unreadable" in w for w in again.retrack_warnings)
    folder = tmp_path / "exp"  # an export carries no re-tracking, and its report names none
    p.export_dir.value = str(folder)
    p.export_button.value = True
    assert json.loads((folder / "session.json").read_text()).get("retracked") is None
    assert "re-trackings" not in (folder / "report.md").read_text()


def test_retracked_names_are_checked(demo: DemoRun, tmp_path: Path) -> None:
    base = {"schema_version": 2, "run": str(demo.run)}
    for bad in ("../../etc/passwd", "tracks/x.npz", 3):
        with pytest.raises(GmvhError, match="retracked"):
            S.Session.from_json({**base, "retracked": {demo.keys[0]: bad}}, tmp_path / "s.json")
    with pytest.raises(GmvhError, match="schema version 2, not 1"):
        S.Session.from_json({**base, "schema_version": 1, "retracked": {}}, tmp_path / "s.json")
    old = S.Session.from_json({**base, "schema_version": 1}, tmp_path / "s.json")
    assert old.retracked == {} and old.to_json()["schema_version"] == 1


def test_marks_that_repeat_the_catalog_keep_the_runs_ranking(panel: tuple[Panel, Any]) -> None:
    """Marking a material's class as the catalog has it re-ranked by class (with ties) and
    changed the ranking without a change of any class (found by a walkthrough)."""
    p, _ = panel
    own = p.ranking.content
    size = p.size["millet"].value  # (the catalog's class, shown before any mark)
    p.size["millet"].value = "large" if size != "large" else "small"
    assert "ranking by the class marks" in p.ranking.content and p.bench.ranked_by == "marks"
    p.size["millet"].value = size  # a mark again, but the catalog's class
    assert p.state.session.size_class == {"millet": size}
    assert p.bench.ranked_by == "run" and p.ranking.content == own
    held = sorted(p.state.held_out() & set(p.bench.run.dataset.materials))
    assert held, "the demo run holds materials out"
    label = p.size[held[0]].label
    assert label == f"{held[0]} (held out) size"


def test_a_drag_beside_or_past_the_frame_is_said(panel: tuple[Panel, Any]) -> None:
    """A rectangle dragged beside frame 0 did nothing without a word; one reaching past it
    was cut to the frame silently (found by a walkthrough)."""
    p, _ = panel
    key = p.bench.current_key()
    before = p.state.roi_for(key)
    p.roi_scene.on_roi(None, True)  # (as RoiScene calls it for such a drag)
    assert "lies outside frame 0" in p.roi_msg.content and p.state.roi_for(key) == before
    p.roi_scene.on_roi([0, 10, 40, 30], True)
    assert p.state.roi_for(key) == [0, 10, 40, 30]
    assert p.roi_msg.content.startswith("note: the dragged rectangle was cut to frame 0")
    p.roi_scene.on_roi([5, 10, 40, 30], False)
    assert "cut to frame 0" not in p.roi_msg.content


def test_the_panel_says_where_the_viewer_is(demo: DemoRun, tmp_path: Path) -> None:
    """The viewer's address was printed in the terminal only."""
    _, bench, _ = make_bench(demo.run, tmp_path / "sessions", "where")
    server = viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"), verbose=False)
    try:
        url = "http://127.0.0.1:9090/?url=rerun%2Bhttp://127.0.0.1:9876/proxy"
        assert f"]({url})" in Panel(server, bench, viewer=url).title.content
        native = "native window (gRPC rerun+http://127.0.0.1:9876/proxy)"
        assert native in Panel(server, bench, viewer=native).title.content
    finally:
        server.stop()


def test_held_out_marks_rank_nothing_and_load_waits_for_a_retracking(
    panel: tuple[Panel, Any], tmp_path: Path
) -> None:
    """A mark of a held-out material switched the ranking to one by class (which reads seen
    materials only); a Load while re-tracking showed, and saved, the result in the other
    session (found by a review)."""
    p, _ = panel
    own = p.ranking.content
    held = sorted(p.state.held_out() & set(p.bench.run.dataset.materials))[0]
    size = p.size[held].value
    p.size[held].value = "large" if size != "large" else "small"
    assert p.bench.ranked_by == "run" and p.ranking.content == own
    S.save_session(tmp_path / "sessions", "other", S.Session(run=str(p.bench.run.run)))
    gate = threading.Event()
    from gmvh_core.tracking import core

    real = core.track_clip

    def held_back(*args: Any, **kwargs: Any) -> Any:
        gate.wait(30)
        return real(*args, **kwargs)

    core.track_clip = held_back  # type: ignore[assignment]
    try:
        p.preset.value = "tiny"
        p.retrack.value = True
        p.session_name.value = "other"
        p.load.value = True
        assert "wait for the re-tracking of" in p.session_msg.content and p.state.name == "gui"
    finally:
        gate.set()
        thread = p.bench.retrack.thread
        assert thread is not None
        thread.join(timeout=60)
        core.track_clip = real  # type: ignore[assignment]
    assert S.load_session(tmp_path / "sessions", "other").retracked == {}
    p.load.value = True  # now it loads
    assert p.state.name == "other" and p.bench.tracks == {}


def test_a_preset_re_tracks_with_the_clips_own_tracker(demo: DemoRun, tmp_path: Path) -> None:
    """A clip tracked by CoTracker, re-tracked with the 'tiny' preset, keeps CoTracker and its
    checkpoint (it was switched to LK without a word); 'as tracked' keeps it too."""
    _, bench, _ = make_bench(demo.run, tmp_path / "sessions", "cot")
    key = bench.current_key()
    tracks = bench.tracks_of(key)
    assert tracks is not None
    theirs = {"backend": "cotracker", "cotracker_checkpoint": "/ckpt/scaled_online.pth",
              "cotracker_device": "cuda", "cotracker_weights": "ab" * 20}  # fmt: skip
    tracks.config = {**tracks.config, **theirs}
    bench.tracks[key] = tracks
    for preset in ("tiny", "as tracked"):
        cfg = bench._track_config(key, preset)
        assert {k: getattr(cfg, k) for k in theirs} == theirs, preset
    assert bench._track_config(key, "tiny").steps == 24  # the preset's grid and steps
    # a clip without tracks that can be read: the run's tracker (inputs.json), not LK
    from gmvh_core.io import atomic_write_json

    atomic_write_json(demo.run / "inputs.json", {"view": None, "track_config": {
        **tracks.config, **theirs}, "frame_stride": 1})  # fmt: skip
    bench.tracks.pop(key)
    bench.tracks_of = lambda k: None  # type: ignore[method-assign]
    cfg = bench._track_config(key, "default")
    assert {k: getattr(cfg, k) for k in theirs} == theirs


def test_a_moved_cotracker_checkpoint_is_given_for_re_tracking(
    demo: DemoRun, tmp_path: Path
) -> None:
    """`gmvh workbench --cotracker-checkpoint PATH`: a CoTracker clip re-tracks with the
    checkpoint where it is now, which must hold the weights its tracks recorded."""
    import torch

    from gmvh_core.errors import GmvhError
    from gmvh_core.tracking.cotracker import weights_digest

    ckpt = tmp_path / "moved.pth"
    torch.save({"model": {"w": torch.zeros(2)}}, ckpt)
    _, bench, _ = make_bench(demo.run, tmp_path / "sessions", "moved")
    key = bench.current_key()
    tracks = bench.tracks_of(key)
    assert tracks is not None
    theirs = {"backend": "cotracker", "cotracker_weights": weights_digest(ckpt),
              "cotracker_checkpoint": "/gone/scaled_online.pth"}  # fmt: skip
    tracks.config = {**tracks.config, **theirs}
    bench.tracks[key] = tracks
    assert bench._track_config(key, "tiny").cotracker_checkpoint == "/gone/scaled_online.pth"
    bench.cotracker_checkpoint = str(ckpt)
    assert bench._track_config(key, "tiny").cotracker_checkpoint == str(ckpt.resolve())
    torch.save({"model": {"w": torch.ones(2)}}, ckpt)  # other weights
    with pytest.raises(GmvhError, match="holds other weights"):
        bench._track_config(key, "as tracked")


def test_a_mark_saved_after_another_tabs_sync_is_shown(panel: tuple[Panel, Any]) -> None:
    """Another tab's clip change rewrote the dropdowns from the state before a mark was saved:
    they showed the old class while the session held the new. A saved mark writes them again."""
    p, _ = panel
    p.size["millet"].value = "large"
    with p._mute():  # (as a sync from the state before the next mark leaves them)
        p.size["millet"].value = "small"
    p.state.set_density_class("millet", "heavy")  # (the mark that waited for the lock)
    assert p.size["millet"].value == "large" and p.density["millet"].value == "heavy"


def test_another_tabs_mark_is_not_dropped_while_the_panel_writes_its_handles(
    panel: tuple[Panel, Any],
) -> None:
    """The panel mutes the callbacks its own writes of state into the handles fire (viser
    calls them in the writing thread); a mark coming from another tab on viser's thread pool
    meanwhile was dropped by the shared flag, its dropdown showing it, the session without."""
    import threading

    p, _ = panel
    with p._mute():  # (this thread is syncing the handles)
        other = threading.Thread(target=lambda: setattr(p.size["millet"], "value", "large"))
        other.start()
        other.join()
    assert p.state.session.size_class.get("millet") == "large"


def test_workbench_checks_a_given_cotracker_checkpoint_before_serving(
    demo: DemoRun, tmp_path: Path, capsys
) -> None:
    """Given for an LK run it was ignored; of the wrong weights it showed only when a
    re-tracking started: both are one line before any server starts."""
    import torch

    from gmvh_core.io import atomic_write_json
    from gmvh_core.tracking.cotracker import weights_digest
    from workbench.cli import main

    ckpt = tmp_path / "c.pth"
    torch.save({"model": {"w": torch.zeros(2)}}, ckpt)
    base = ["workbench", str(demo.run), "--sessions-dir", str(tmp_path / "s"), "--seconds",
            "0.1", "--cotracker-checkpoint", str(ckpt)]  # fmt: skip
    inputs = demo.run / "inputs.json"
    rec = json.loads(inputs.read_text()) if inputs.is_file() else None
    if rec is None:  # (the demo run's own record, as train writes it)
        from gmvh_core.tracking.config import preset

        rec = {"view": None, "track_config": preset("tiny").to_json(), "frame_stride": 1}
    atomic_write_json(inputs, rec)
    assert main(base) == 2
    assert "is for a run tracked with CoTracker; this run's tracks are lk's" in (
        capsys.readouterr().err
    )
    other = {**rec["track_config"], "backend": "cotracker", "cotracker_weights": "ab" * 20}
    atomic_write_json(inputs, {**rec, "track_config": other})
    assert main(base) == 2
    assert "holds other weights" in capsys.readouterr().err
    assert weights_digest(ckpt) != "ab" * 20


def test_a_session_reopened_with_an_roi_that_cannot_be_re_tracked_says_so_at_once(
    demo: DemoRun, tmp_path: Path
) -> None:
    """Re-track was offered until the first ROI or preset change: the refusal was only
    worked out then. A panel built on such a session disables it at once, with the warning."""
    state, bench, _ = make_bench(demo.run, tmp_path / "sessions", "small")
    state.set_roi(bench.current_key(), [3, 4, 2, 2])
    server = viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"), verbose=False)
    try:
        p = Panel(server, bench)
        assert p.retrack.disabled and "ROI 2x2 is too small" in p.roi_msg.content
        p.poll()
        assert p.retrack.disabled
    finally:
        server.stop()


def test_the_clip_picker_marks_clips_whose_tracking_failed(demo: DemoRun, tmp_path: Path) -> None:
    from wb_helpers import MemoryRecordings

    from gmvh_core.tracking.result import QUALITY_NAME, tracks_path
    from workbench.controller import Workbench, tracking_failed
    from workbench.sources import load_run_data

    tracks = tmp_path / "tracks"  # (a copy: the demo's tracks folder is shared)
    shutil.copytree(demo.tracks, tracks)
    good, bad = demo.keys[0], demo.keys[1]
    for key, failed in ((good, False), (bad, True)):  # `gmvh track`'s verdicts
        where = tracks_path(tracks, *key.split("/")).parent / QUALITY_NAME
        where.write_text(json.dumps({"failed": failed, "fail_reasons": ["lost 0.56"]}))
    data = load_run_data(demo.run, tracks=tracks, with_model=False)
    state = S.WorkbenchState(S.Session(run=str(demo.run)), "marks", tmp_path / "s", data)
    bench = Workbench(state, MemoryRecordings())
    bench.show_clip()
    server = viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"), verbose=False)
    try:
        p = Panel(server, bench, export=lambda folder: export(bench, folder))
        marked = [o for o in p.clip.options if o.endswith(FAILED_MARK)]
        assert marked == [bad + FAILED_MARK] and good in p.clip.options
        assert len(p.clip.options) == len(demo.keys)
        p.clip.value = bad + FAILED_MARK  # picking a marked clip shows that clip
        assert p.state.session.clip == bad and p.clip.value == bad + FAILED_MARK
        p.material.value = bad.split("/")[0]  # the filter keeps the marks
        assert bad + FAILED_MARK in p.clip.options
        # a re-tracking's own verdict replaces the folder's; undone, the folder's is back
        retracked = bench.run.load_tracks(bench.run.clip(bad))
        assert retracked is not None
        bench.tracks[bad] = retracked
        p._mark_clips()
        now = bad + FAILED_MARK if tracking_failed(retracked) else bad
        assert now in p.clip.options and p.clip.value == now
        bench.tracks.pop(bad)
        p._mark_clips()
        assert p.clip.value == bad + FAILED_MARK
        # `gmvh track` run again into the folder (the tracks file changes): its new verdict
        folder = tracks_path(tracks, *bad.split("/"))
        (folder.parent / QUALITY_NAME).write_text(json.dumps({"failed": False}))
        st = folder.stat()
        os.utime(folder, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        p._mark_clips()
        assert p.clip.value == bad and not any(o.endswith(FAILED_MARK) for o in p.clip.options)
    finally:
        server.stop()
