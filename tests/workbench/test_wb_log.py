"""A headless `.rrd` of one clip, read back: entities, timelines, counts of points and samples."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pytest
from wb_helpers import other_recordings, read_rrd

from gmvh_core.errors import GmvhError
from gmvh_core.tracking.result import TrackResult, tracks_path
from workbench import app
from workbench import log as L
from workbench.demo_data import DemoRun
from workbench.sources import load_run_data


def workbench_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    app.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(["workbench", *argv])


def test_headless_rrd_has_everything(demo: DemoRun, tmp_path: Path) -> None:
    key = demo.keys[3]
    out = tmp_path / "clip.rrd"
    args = workbench_args(
        str(demo.run),
        "--headless",
        "--save",
        str(out),
        "--clip",
        key,
        "--sessions-dir",
        str(tmp_path / "sessions"),
    )
    assert args.func(args) == 0
    ents = read_rrd(out)
    run = load_run_data(demo.run, with_model=False)
    clip = run.clip(key)
    tracks = TrackResult.load(tracks_path(demo.tracks, clip.material, clip.clip_id))

    # video: one static asset, one frame reference per frame, on both timelines
    assert ents[L.VIDEO].static
    assert ents[L.VIDEO].instances["VideoFrameReference:timestamp"] == clip.meta.n_frames
    assert {L.FRAME, L.TIME} <= ents[L.VIDEO].timelines
    # tracked points: one row per step; as many points as alive or just lost
    t_steps = tracks.points.shape[1]
    assert ents[L.POINTS].rows == t_steps + 2  # + the static radius, + none after the last
    alive = int(np.isfinite(tracks.points[0]).sum())
    n_points = ents[L.POINTS].instances["Points2D:positions"]
    assert alive <= n_points <= alive + L.TRAIL_STEPS * tracks.points[0, 0].size
    assert ents[L.POINTS].instances["Points2D:keypoint_ids"] == n_points
    # ... at the tracks' own frames, and none from the frame after the last step on (the last
    # step's points stayed drawn while the video played on)
    at = sorted(f for f, _ in ents[L.POINTS].rows_of["Points2D:positions"])
    stride = int(tracks.frame_index[-1] - tracks.frame_index[-2])
    assert at == [*tracks.frame_index.tolist(), int(tracks.frame_index[-1]) + stride]
    positions = ents[L.POINTS].series("Points2D:positions")
    assert positions[-1] == [] and ents[L.TRAILS].series("LineStrips2D:strips")[-1] == []
    # ... at the tracks' own positions (Rerun's pixel centres at +0.5): each logged id where
    # the track is, every step
    xy = np.stack([tracks.points[0], tracks.points[1]], axis=-1).reshape(t_steps, -1, 2)
    rows = zip(positions[:-1], ents[L.POINTS].series("Points2D:keypoint_ids")[:-1],
               strict=True)  # fmt: skip
    for step, (pos, ids) in enumerate(rows):
        alive_ids = np.flatnonzero(np.isfinite(xy[step, :, 0]))
        assert set(alive_ids) <= set(ids)
        logged = dict(zip(ids, map(tuple, pos), strict=True))
        np.testing.assert_allclose(
            [logged[i] for i in alive_ids], xy[step, alive_ids] + L.PIXEL_CENTER, atol=1e-4
        )
    assert ents[L.TRAILS].instances["LineStrips2D:strips"] == alive
    # force: every sample of force.csv, in one column, on frame and time
    force = clip.load_force()
    assert ents[L.FORCE_N].instances["Scalars:scalars"] == len(force.t_s)
    np.testing.assert_allclose(np.sort(ents[L.FORCE_N].scalars()), np.sort(force.resultant))
    at = [f for f, _ in ents[L.FORCE_N].rows_of["Scalars:scalars"] if f != -1]
    assert at and min(at) >= 0 and max(at) < clip.meta.n_frames  # (outside: time timeline only)
    assert {L.FRAME, L.TIME} <= ents[L.FORCE_N].timelines
    for q in (L.ALIVE, L.FB_MEDIAN, L.FB_P90):
        assert ents[q].instances["Scalars:scalars"] == t_steps
    # latent map: every clip once, the current one highlighted, unseen boxed
    assert ents[L.LATENT_CLIPS].instances["Points2D:positions"] == len(demo.keys)
    n_unseen = sum(k.startswith("macaroni/") for k in demo.keys)
    assert ents[L.LATENT_UNSEEN].instances["Boxes2D:half_sizes"] == n_unseen
    assert list(ents[L.LATENT_CURRENT].last["Points2D:labels"]) == [key]
    # its label stands above its ring, the axes' names at their ends (both sat on markers)
    ring = np.array(list(ents[L.LATENT_CURRENT].last["Points2D:positions"]), dtype=float)
    label = np.array(list(ents[L.LATENT_CURRENT_LABEL].last["Points2D:positions"]), dtype=float)
    np.testing.assert_allclose(label, ring - [0.0, L.LABEL_LIFT], atol=1e-6)
    assert list(ents[L.LATENT_CURRENT_LABEL].last["Points2D:labels"]) == [key]
    ends = np.array(list(ents[L.LATENT_AXIS_LABELS].last["Points2D:positions"]), dtype=float)
    assert ends[0, 0] > 0 == ends[0, 1] and ends[1, 1] < 0 == ends[1, 0]
    # the map's key, right of the axes' ends: every size colour and density radius it draws
    key_xy = np.array(list(ents[L.LATENT_LEGEND].last["Points2D:positions"]), dtype=float)
    assert list(ents[L.LATENT_LEGEND].last["Points2D:labels"]) == [
        "size small", "size medium", "size large", "density light", "density medium",
        "density heavy", "not marked"]  # fmt: skip
    assert (key_xy[:, 0] > ends[0, 0]).all()
    radii = list(ents[L.LATENT_LEGEND].last["Points2D:radii"])
    assert radii[3:6] == sorted(radii[3:6]) and len(set(radii[3:6])) == 3
    assert ents[L.LATENT_3D].instances["Points3D:positions"] == len(demo.keys)
    # no class label beside each tracked point (they hid a small ROI's grid)
    assert list(ents[L.POINTS].last["Points2D:show_labels"]) == [False]


def test_track_quality_classes() -> None:
    """A point with a high fb error is marked, a just-lost point is held, then hidden."""
    pts = np.zeros((2, 10, 1, 2), dtype=np.float32)
    pts[:, 5:, 0, 1] = np.nan  # the second track is lost after step 4
    fb = np.full((10, 1, 2), 0.1, dtype=np.float32)
    fb[2, 0, 0] = 5.0
    r = TrackResult(
        pts,
        np.isfinite(pts[0]),
        np.arange(10, dtype=np.int32),
        np.zeros(1, np.int32),
        fb,
        fb * 0,
        np.array([0, 0, 4, 4], np.int32),
        {},
    )
    held, shown, cls, _ = L._quality_classes(r)
    assert cls[2, 0] == L.CLASS_BAD_FB and cls[3, 0] == L.CLASS_GOOD
    assert cls[5, 1] == L.CLASS_LOST and np.isfinite(shown[5, 1]).all()
    gone = 4 + L.TRAIL_STEPS + 1  # last alive at step 4
    assert cls[gone - 1, 1] == L.CLASS_LOST
    assert cls[gone, 1] == L.HIDDEN and np.isnan(shown[gone, 1]).all()


def test_run_without_latents_degrades(
    demo: DemoRun, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    (demo.run / "latents.csv").unlink()
    (demo.run / "axis_pairs.json").unlink()
    out = tmp_path / "x.rrd"
    args = workbench_args(
        str(demo.run), "--headless", "--save", str(out), "--sessions-dir", str(tmp_path / "s")
    )
    assert args.func(args) == 0
    ents = read_rrd(out)
    assert L.POINTS in ents and L.LATENT_CLIPS not in ents
    assert "no latent map" in caplog.text
    assert "no predicted force" in caplog.text


def test_headless_export_folder(
    demo: DemoRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from workbench import state as S

    out = tmp_path / "for_collaborators"
    out.mkdir()
    (out / "mine.txt").write_text("kept")  # the user's own file in the folder survives
    args = workbench_args(
        str(demo.run), "--headless", "--export", str(out), "--sessions-dir", str(tmp_path / "s")
    )
    assert args.func(args) == 0
    assert "replacing the export" not in capsys.readouterr().out
    assert sorted(f.name for f in out.iterdir()) == [
        "force_fit.png",
        "latent_map.png",
        "mine.txt",
        "report.md",
        "session.json",
        "workbench.rrd",
    ]
    ents = read_rrd(out / "workbench.rrd")
    assert L.VIDEO in ents and L.LATENT_CLIPS in ents
    report = (out / "report.md").read_text()
    assert "![latent map](latent_map.png)" in report
    assert "| millet | small | medium | no |" in report  # (the catalog's classes)
    assert "## What this export holds" in report and "--session NAME" in report
    assert "Axis pairs ranked by `gmvh embed`" in report
    assert "\n- the clip's split: " in report  # (a collaborator read no split, no word for rho)
    assert "(rho: Spearman's rank correlation" in report and "normalized units" in report
    assert "no predicted force (model not loadable" in report.split("## Missing")[1]  # (no model)
    exported = json.loads((out / "session.json").read_text())
    shown = exported["clip"]  # (null before)
    assert exported["provenance"]["git_commit"]  # (and it still opens as a session:)
    assert S.Session.from_json(exported, out / "session.json").clip == shown
    assert args.func(args) == 0  # again: said whose export it replaced, as the panel says
    assert f"(replacing the export of `{shown}` there)" in capsys.readouterr().out
    roi = json.loads((demo.data / shown / "meta.json").read_text())["roi_px"]
    assert f"clip shown: `{shown}`, ROI x {roi[0]}, y {roi[1]}, w {roi[2]}" in report
    from importlib.metadata import version

    from gmvh_core.provenance import git_commit

    assert f"at commit `{git_commit()}`" in report  # which code made what collaborators see
    assert f"a viewer of rerun-sdk {version('rerun-sdk')}" in report
    # the export given as a run says what it is (it said "config.json: file not found")
    from workbench.sources import load_run_data

    with pytest.raises(GmvhError, match=r"an exported workbench folder, not a run: open its "
                       r"recording with `rerun .*workbench.rrd`"):  # fmt: skip
        load_run_data(out)


def test_an_export_that_fails_over_an_earlier_one_leaves_it_whole(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A failed export over an earlier one left the new clip's report and figures beside the
    old clip's .rrd (renamed file by file; found by a QA sweep): a name that is not a file
    is refused before any rename, and a rename that fails puts the earlier files back."""
    import os

    from workbench import export

    out = tmp_path / "exp"
    base = [str(demo.run), "--headless", "--export", str(out), "--sessions-dir",
            str(tmp_path / "s")]  # fmt: skip
    args = workbench_args(*base, "--clip", demo.keys[0])
    assert args.func(args) == 0
    before = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    (out / "session.json").unlink()
    (out / "session.json").mkdir()  # (where the export writes its session)
    before.pop("session.json")
    args = workbench_args(*base, "--clip", demo.keys[1])
    with pytest.raises(GmvhError, match="is there and is not a file: the export writes its "
                       "session.json there"):  # fmt: skip
        args.func(args)
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == before
    (out / "session.json").rmdir()
    real, calls = os.replace, []

    def third_fails(src: object, dst: object) -> None:  # (an immutable report.md)
        calls.append(dst)
        if str(dst).endswith("report.md"):
            raise PermissionError(1, "Operation not permitted", str(dst))
        real(src, dst)

    monkeypatch.setattr(export.os, "replace", third_fails)
    with pytest.raises(PermissionError):
        args.func(args)
    monkeypatch.setattr(export.os, "replace", real)
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == before
    assert not [f for f in out.iterdir() if f.name.startswith(".")]  # (no temporary left)


def test_an_export_says_what_its_view_lacks_and_why(demo: DemoRun, tmp_path: Path) -> None:
    """No latents: no axes nor ranking (the report printed both beside "no latents"); a clip
    without tracks: said, and the force figure says why there is no prediction (it blamed a
    missing model); the user's marks are told apart from the catalog's."""
    import shutil

    from workbench import state as S

    run, tracks = tmp_path / "run_without_latents", tmp_path / "tracks"
    shutil.copytree(demo.run, run)
    shutil.copytree(demo.tracks, tracks)
    (run / "latents.csv").unlink()
    key = demo.keys[2]
    tracks_path(tracks, *key.split("/")).unlink()
    sessions = tmp_path / "s"
    S.save_session(sessions, "m", S.Session(run=str(run), size_class={"millet": "large"}))
    out = tmp_path / "out"
    argv = [str(run), "--tracks", str(tracks), "--clip", key, "--session", "m", "--headless"]
    args = workbench_args(*argv, "--export", str(out), "--sessions-dir", str(sessions))
    assert args.func(args) == 0
    report = (out / "report.md").read_text()
    assert "_no latents in this run_" in report
    assert "latent axes:" not in report and "| pair | score |" not in report
    missing = report.split("## Missing from this view")[1].split("##")[0]
    assert "latents.csv" in missing and "no tracks for this clip" in missing
    assert "measured force only: no tracks for this clip" in report
    assert "| millet | large | medium | size |" in report


def test_outputs_never_replace_a_users_files(demo: DemoRun, tmp_path: Path) -> None:
    sessions = tmp_path / "s"
    from workbench import state as S

    S.save_session(sessions, "session", S.Session(run=str(demo.run)))
    kept = (sessions / "session.json").read_bytes()
    base = [str(demo.run), "--headless", "--sessions-dir", str(sessions)]
    cases = {  # output -> what the one line says
        ("--save", str(sessions / "session.json")): "give a FILE.rrd",
        ("--save", str(demo.run / "config.json")): "give a FILE.rrd",
        ("--save", str(demo.run / "x.rrd")): "--save lies inside a training run",
        ("--save", str(demo.data / "x.rrd")): "--save lies inside a data set",
        ("--save", str(tmp_path / "notes.rrd")): "notes.rrd: exists and is not a Rerun recording",
        ("--export", str(sessions)): "apart from the sessions folder",
        ("--export", str(demo.run)): "apart from the run folder",
        ("--export", str(demo.data)): "the export folder is a data set",
        ("--export", str(demo.data / "new")): "lies inside",
        ("--export", str(tmp_path / "tracks")): "is a tracks folder",
    }
    (tmp_path / "tracks").mkdir()  # (as `gmvh track` writes one)
    (tmp_path / "tracks" / "tracking.json").write_text("{}")
    (tmp_path / "notes.rrd").write_text("keep me")  # (a user's file, named so)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("my own report")
    cases[("--export", str(mine))] = "would replace your report.md"
    for (flag, where), message in cases.items():
        args = workbench_args(*base, flag, where)
        with pytest.raises(GmvhError, match=message):
            args.func(args)
    assert (sessions / "session.json").read_bytes() == kept
    assert (mine / "report.md").read_text() == "my own report"
    assert (tmp_path / "notes.rrd").read_text() == "keep me"


def test_session_of_another_run_and_out_of_frame_values(demo: DemoRun, tmp_path: Path) -> None:
    from workbench import state as S

    sessions, other = tmp_path / "s", tmp_path / "other_run"
    other.mkdir()
    S.save_session(sessions, "theirs", S.Session(run=str(other)))
    key = demo.keys[0]
    S.save_session(sessions, "far", S.Session(run=str(demo.run), rois={key: [900, 900, 10, 10]}))
    S.save_session(sessions, "dims", S.Session(run=str(demo.run), axis_pair=[0, 9]))
    base = [str(demo.run), "--headless", "--save", str(tmp_path / "x.rrd")]
    for name, message in (
        ("theirs", "saved for the run"),
        ("far", "ROI 900,900,10,10 is not inside"),
        ("dims", "outside the run's 4-D latent"),
    ):
        args = workbench_args(*base, "--session", name, "--sessions-dir", str(sessions))
        with pytest.raises(GmvhError, match=message):
            args.func(args)
    assert S.load_session(sessions, "theirs").run == str(other)  # not taken over
    assert not (tmp_path / "x.rrd").exists()


def test_headless_needs_an_output(demo: DemoRun, tmp_path: Path) -> None:
    args = workbench_args(str(demo.run), "--headless", "--sessions-dir", str(tmp_path / "s"))
    with pytest.raises(GmvhError, match="--headless needs --save"):
        args.func(args)


def test_session_is_reopened(demo: DemoRun, tmp_path: Path) -> None:
    """A session saved earlier comes back: its clip, axes and marks drive the recording."""
    from workbench import state as S

    key = demo.keys[1]
    saved = S.Session(run=str(demo.run), clip=key, axis_pair=[3, 2], size_class={"millet": "large"})
    S.save_session(tmp_path / "s", "again", saved)
    out = tmp_path / "again.rrd"
    args = workbench_args(
        str(demo.run),
        "--headless",
        "--save",
        str(out),
        "--session",
        "again",
        "--sessions-dir",
        str(tmp_path / "s"),
    )
    state = app.open_state(args)
    assert state.session.clip == key and state.axis_pair == (3, 2)
    assert state.classes()["millet"] == ("large", "medium")
    assert args.func(args) == 0
    assert list(read_rrd(out)[L.LATENT_CURRENT].last["Points2D:labels"]) == [key]


def test_unreadable_video_is_named(demo: DemoRun, tmp_path: Path) -> None:
    import shutil

    from gmvh_core.recording import load_clip

    src = load_run_data(demo.run, with_model=False).dataset.clips[0]
    broken = tmp_path / "clip"
    shutil.copytree(src.path, broken)
    (broken / "video.mp4").write_bytes(b"not a video at all")
    clip = load_clip(broken, check_video=False)
    import rerun as rr

    rec = rr.RecordingStream("t")
    rec.memory_recording()
    with pytest.raises(GmvhError, match="video not readable by Rerun") as err:
        L.log_clip(rec, clip)
    assert str(broken / "video.mp4") in str(err.value)


def test_a_bad_chosen_pair_falls_back_with_a_warning(demo: DemoRun, tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "copied_run"
    shutil.copytree(demo.run, run)
    pairs = json.loads((run / "axis_pairs.json").read_text())
    pairs["chosen"] = [0, 9]  # a hand edit past the 4-D latent
    (run / "axis_pairs.json").write_text(json.dumps(pairs))
    state = app.open_state(workbench_args(str(run), "--sessions-dir", str(tmp_path / "s")))
    best = state.run.axis_pairs[0]
    assert state.axis_pair == (best.i, best.j)
    assert any("outside the run's 4-D latent; showing the best ranked pair" in w
               for w in state.run.warnings)  # fmt: skip


def test_two_runs_of_one_name_get_sessions_of_their_own(demo: DemoRun, tmp_path: Path) -> None:
    """Every `gmvh demo --out DIR` writes DIR/run: a session saved for one must not stop the
    other from opening; a session saved under the bare name for this run still opens."""
    import shutil

    from workbench import state as S

    sessions = tmp_path / "s"
    twin = tmp_path / "b" / "run"
    shutil.copytree(demo.run, twin)
    names = []
    for run in (demo.run, twin):
        state = app.open_state(workbench_args(str(run), "--sessions-dir", str(sessions)))
        state.set_notes(f"mine: {run}")
        names.append(state.name)
    assert names[0] != names[1] and all(n.startswith("run-") for n in names)
    assert S.load_session(sessions, names[0]).notes == f"mine: {demo.run}"
    S.save_session(sessions, "run", S.Session(run=str(twin.resolve()), notes="bare"))
    again = app.open_state(workbench_args(str(twin), "--sessions-dir", str(sessions)))
    assert again.name == "run" and again.session.notes == "bare"


def test_outputs_without_headless_are_refused(demo: DemoRun, tmp_path: Path) -> None:
    for flag, where in (("--save", tmp_path / "x.rrd"), ("--export", tmp_path / "exp")):
        args = workbench_args(str(demo.run), flag, str(where), "--sessions-dir", str(tmp_path))
        with pytest.raises(GmvhError, match="written by a --headless run"):
            args.func(args)
        assert not where.exists()


def test_clip_of_another_material_than_the_saved_filter(demo: DemoRun, tmp_path: Path) -> None:
    from workbench import state as S

    other = next(k for k in demo.keys if not k.startswith("millet/"))
    S.save_session(tmp_path, "f", S.Session(run=str(demo.run), material_filter="millet"))
    args = workbench_args(str(demo.run), "--session", "f", "--sessions-dir", str(tmp_path),
                          "--clip", other)  # fmt: skip
    state = app.open_state(args)
    assert state.session.clip == other and state.session.material_filter is None
    assert other in state.clip_keys()


def test_a_session_the_data_set_outgrew_is_kept_and_the_error_says_the_ways_out(
    demo: DemoRun, tmp_path: Path
) -> None:
    from workbench import state as S

    sessions = tmp_path / "s"
    S.save_session(sessions, "old", S.Session(run=str(demo.run), clip="gravel/gone"))
    kept = (sessions / "old.json").read_bytes()
    args = workbench_args(str(demo.run), "--sessions-dir", str(sessions), "--session", "old")
    with pytest.raises(GmvhError, match=r"old\.json: clip 'gravel/gone' is not in the data set"
                       r".*open the run with another --session NAME") as exc:  # fmt: skip
        app.open_state(args)
    assert "\n" not in str(exc.value)
    assert (sessions / "old.json").read_bytes() == kept


def test_an_adopted_session_and_marks_of_absent_materials_are_said_in_the_panel(
    demo: DemoRun, tmp_path: Path
) -> None:
    from workbench import state as S

    sessions = tmp_path / "s"
    gone = tmp_path / "gone_run"
    S.save_session(sessions, "old", S.Session(run=str(gone), size_class={"snad": "small"}))
    args = workbench_args(str(demo.run), "--sessions-dir", str(sessions), "--session", "old")
    state = app.open_state(args)
    assert state.session.size_class == {"snad": "small"}  # kept, as the user wrote it
    said = " | ".join(state.session_warnings)
    assert f"saved for the run {gone}, which is gone; now this run's" in said
    assert "class marks for materials not in the data set: snad" in said
    assert not any("snad" in w or "gone" in w for w in state.run.warnings)
    # what is said is of the session shown: replaced by each load, kept by a refused one
    key = demo.keys[0]
    S.save_session(sessions, "refused", S.Session(
        run=str(demo.run), size_class={"sand": "large"}, rois={key: [0, 0, 9999, 10]}))  # fmt: skip
    with pytest.raises(GmvhError, match="not inside"):
        state.load("refused")
    assert state.name == "old" and " | ".join(state.session_warnings) == said
    S.save_session(sessions, "plain", S.Session(run=str(demo.run)))
    state.load("plain")
    assert state.session_warnings == []
    S.save_session(sessions, "adopted", S.Session(run=str(gone), notes="x"))
    state.load("adopted")  # (the panel said only "loaded")
    assert state.session_warnings == [
        f"{sessions / 'adopted.json'}: saved for the run {gone}, which is gone; now this run's"
    ]


def test_a_session_with_no_clip_loads_whole_into_a_folder_that_takes_no_file(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A session saved before any clip was picked (clip null) into a sessions folder that
    could not be written: the load went through, then the panel's pick of the first clip
    failed to save, so the panel kept the other session's notes, which the next edit wrote
    into the loaded one's file (found by a walkthrough). The first clip is now chosen by the
    load itself, which writes nothing."""
    from workbench import state as S

    sessions = tmp_path / "s"
    S.save_session(sessions, "b", S.Session(run=str(demo.run), notes="B's notes"))
    assert json.loads((sessions / "b.json").read_text())["clip"] is None
    args = workbench_args(str(demo.run), "--sessions-dir", str(sessions), "--session", "a")
    state = app.open_state(args)
    seen: list[str] = []
    state.listeners.append(seen.append)

    def refused(path: object, *_: object) -> None:
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(S, "atomic_write_json", refused)
    state.load("b")
    assert seen == [S.LOADED]  # (no change to save after it)
    assert state.session.clip == state.clip_keys()[0] and state.session.notes == "B's notes"
    monkeypatch.undo()
    state.set_notes("B's notes, more")
    assert json.loads((sessions / "b.json").read_text())["notes"] == "B's notes, more"


def test_a_clip_whose_tracks_cannot_be_shown_is_shown_without_them_and_re_tracked(
    demo: DemoRun, tmp_path: Path
) -> None:
    """A cut tracks.npz: its clip could not be picked in the panel, so not re-tracked there
    either, and a session naming it did not open. Now the view says why it has no tracks, and
    "as tracked" re-tracks it with the run's own tracking (inputs.json)."""
    import shutil

    from wb_helpers import MemoryRecordings

    from gmvh_core.io import atomic_write_json
    from gmvh_core.tracking.config import preset
    from workbench.controller import Workbench

    tracks = tmp_path / "tracks"
    shutil.copytree(demo.tracks, tracks)
    sessions = tmp_path / "s"
    base = [str(demo.run), "--tracks", str(tracks), "--sessions-dir", str(sessions)]
    bad = demo.keys[1]
    path = tracks_path(tracks, *bad.split("/"))
    path.write_bytes(path.read_bytes()[:1000])
    tiny = preset("tiny")
    atomic_write_json(demo.run / "inputs.json", {"view": None, "track_config": tiny.to_json(),
                                                 "frame_stride": 1})  # fmt: skip
    state = app.open_state(workbench_args(*base, "--session", "t", "--clip", bad))
    mems = MemoryRecordings()
    bench = Workbench(state, mems)
    bench.show_clip()
    assert state.session.clip == bad and bench.tracks_of(bad) is None
    ents = mems.read_last(tmp_path / "bad.rrd")
    assert L.VIDEO in ents and L.POINTS not in ents
    note = bench.clip_notes[bad]
    assert note.startswith(f"its tracks cannot be shown ({path}: unreadable tracks file")
    assert note.endswith("re-track it here, or run `gmvh track` again")
    state.set_clip(demo.keys[0])  # picked again from another clip, as the panel does
    state.set_clip(bad)
    assert state.session.clip == bad
    bench.start_retrack().join(timeout=120)
    assert bench.retrack.message.startswith(f"re-tracked {bad}"), bench.retrack.message
    used = bench.tracks[bad].config  # (with what tracking found: the edge, the drift)
    assert {k: used[k] for k in ("grid_rows", "grid_cols", "extra_rows", "steps")} == {
        "grid_rows": 4, "grid_cols": 5, "extra_rows": 6, "steps": 24}  # fmt: skip
    assert bad not in bench.tracks_problems
    assert L.POINTS in mems.read_last(tmp_path / "retracked.rrd")
    assert app.open_state(workbench_args(*base, "--session", "t")).session.clip == bad


def test_paths_that_came_from_the_session_are_named_as_such(demo: DemoRun, tmp_path: Path) -> None:
    """The user typed neither: the error named a data set folder alone."""
    import shutil

    from workbench import state as S

    sessions = tmp_path / "s"
    S.save_session(sessions, "gone", S.Session(run=str(demo.run), data=str(tmp_path / "nope")))
    base = [str(demo.run), "--sessions-dir", str(sessions), "--session"]
    with pytest.raises(GmvhError, match=r"names the data set .*nope, which is not there") as err:
        app.open_state(workbench_args(*base, "gone"))
    assert str(err.value.where) == str(sessions / "gone.json")
    other = other_recordings(demo.data, tmp_path / "other")
    tracks = tmp_path / "tracks"
    shutil.copytree(demo.tracks, tracks)
    (tracks / "tracking.json").write_text(json.dumps({"data": str(demo.data.resolve())}))
    S.save_session(sessions, "mixed", S.Session(run=str(demo.run), data=str(other),
                                                tracks=str(tracks)))  # fmt: skip
    with pytest.raises(GmvhError, match=r"these tracks are of .*: from the session .*mixed"):
        app.open_state(workbench_args(*base, "mixed"))


def _damaged_copy(
    demo: DemoRun, tmp_path: Path, at: float = 1 / 3, width: int = 2000
) -> tuple[Path, str]:
    """A copy of the data set with one clip's video garbled inside (its header and index
    intact, so that Rerun reads its frame times and would show it broken): `width` random
    bytes from `at` of its length on."""
    import random
    import shutil

    data = tmp_path / "data"
    shutil.copytree(demo.data, data)
    key = demo.keys[1]
    video = data / key / "video.mp4"
    raw = bytearray(video.read_bytes())
    rng = random.Random(0)
    start = int(len(raw) * at)
    for i in range(start, start + width):
        raw[i] = rng.randrange(256)
    video.write_bytes(bytes(raw))
    return data, key


def test_a_video_damaged_and_concealed_is_named(demo: DemoRun, tmp_path: Path) -> None:
    """8 garbled bytes: FFmpeg decodes on past them, and marks the frame it concealed them in
    (each frame's own mark: another thread's decoding cannot be blamed on this clip)."""
    from gmvh_core.video import video_damage

    data, key = _damaged_copy(demo, tmp_path, at=0.5, width=8)
    assert video_damage(data / key / "video.mp4") == (
        "corrupt video: 1 of its 60 frames decode damaged (FFmpeg concealed the damage and "
        "decoded on)"
    )
    assert video_damage(demo.data / key / "video.mp4") is None


def test_a_damaged_video_is_not_exported_and_is_said_in_the_panel(
    demo: DemoRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An export held the garbled video and its report said it held "the clip shown"."""
    from wb_helpers import MemoryRecordings

    from workbench import state as S
    from workbench.cli import main
    from workbench.controller import Workbench
    from workbench.sources import load_run_data

    data, key = _damaged_copy(demo, tmp_path)
    out = tmp_path / "out"
    argv = ["workbench", str(demo.run), "--data", str(data), "--clip", key, "--headless",
            "--export", str(out), "--sessions-dir", str(tmp_path / "s")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"gmvh: error: {data / key / 'video.mp4'}: unreadable or corrupt video")
    assert err.endswith(f"{key} not exported (ingest or simulate it again, or choose another "
                        "clip)")  # fmt: skip
    assert not out.exists()
    rrd = tmp_path / "x.rrd"  # --save wrote it without a word (its check ran in a thread that
    # the exit ended), and with --export too, before the export refused
    for more in ([], ["--export", str(out)]):
        assert main([*argv[:7], "--save", str(rrd), *more, *argv[9:]]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.endswith(f"{key} not saved (ingest or simulate it again, or choose another "
                            "clip)")  # fmt: skip
        assert not rrd.exists() and not out.exists()
    run_data = load_run_data(demo.run, data)  # live: said beside the clip, once decoded
    state = S.WorkbenchState(S.Session(run=str(demo.run), data=str(data), clip=key), "d",
                             tmp_path / "s", run_data)  # fmt: skip
    bench = Workbench(state, MemoryRecordings())
    bench.show_clip()
    end = time.monotonic() + 30
    while "its video" not in bench.clip_notes.get(key, "") and time.monotonic() < end:
        time.sleep(0.05)
    assert bench.clip_notes[key].startswith("its video: unreadable or corrupt video")
    other = demo.keys[0]
    assert bench.video_problem(other) is None
    state.set_clip(other)
    assert "its video" not in bench.clip_notes.get(other, "")


def test_the_exported_latent_map_rings_the_clip_shown(demo: DemoRun, tmp_path: Path) -> None:
    import matplotlib.pyplot as plt
    from wb_helpers import make_bench

    from workbench.export import latent_map_figure

    state, bench, _ = make_bench(demo.run, tmp_path / "s")
    table = bench.run.latents
    zn, (i, j) = table.z, state.axis_pair
    for key in (bench.current_key(), demo.keys[-1]):
        state.set_clip(key)
        fig = latent_map_figure(bench)
        try:
            rings = [c for c in fig.axes[0].collections
                     if str(c.get_label()).startswith("this clip:")]  # fmt: skip
            assert [r.get_label() for r in rings] == [f"this clip: {key}"]
            k = table.keys.index(key)
            np.testing.assert_allclose(rings[0].get_offsets(), [[zn[k, i], zn[k, j]]])
        finally:
            plt.close(fig)


def test_a_big_video_goes_into_the_recording_as_its_phase(
    demo: DemoRun, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
    tmp_path: Path,
) -> None:  # fmt: skip
    """An 816 MB clip went into the recording whole: an 820 MB .rrd and a 3.85 GB peak, for
    the 5 s tracked. A big one goes in as its phase and a margin, at its own frame numbers."""
    import rerun as rr
    from wb_helpers import rrd_from_memory

    from gmvh_core.recording import load_clip

    clip = load_clip(next(demo.data.glob("*/*/meta.json")).parent)

    def logged(name: str) -> tuple[int, list[int]]:
        rec = rr.RecordingStream(f"gmvh_test_{name}")
        mem = rec.memory_recording()
        n = L.log_clip(rec, clip)
        rec.flush()
        ents = rrd_from_memory(mem, tmp_path / f"{name}.rrd")
        return n, sorted(f for f, _ in ents[L.VIDEO].rows_of["VideoFrameReference:timestamp"])

    with caplog.at_level("WARNING", logger="workbench.log"):
        n, at = logged("small")
    assert n == clip.meta.n_frames and at == list(range(n))
    assert "go into the Rerun recording" not in caplog.text  # (a small one: whole, no word)
    monkeypatch.setattr(L, "BIG_VIDEO_BYTES", 1)
    monkeypatch.setattr(L, "SHOWN_MARGIN_S", 2 / clip.meta.fps)  # (two frames)
    with caplog.at_level("WARNING", logger="workbench.log"):
        n, at = logged("big")
    first, stop = clip.meta.phase_frames()
    want = list(range(max(first - 2, 0), min(stop + 2, clip.meta.n_frames)))
    assert at == want and n == len(want) < clip.meta.n_frames
    assert f"(frames {want[0]}..{want[-1]}) go into the Rerun recording, not the whole" in (
        caplog.text
    )
    from dataclasses import replace  # a phase outside the video (a hand edit): shown whole

    late = replace(clip.meta, phase_start_s=100.0, phase_end_s=101.0)
    clip = replace(clip, meta=late)
    assert logged("outside") == (clip.meta.n_frames, list(range(clip.meta.n_frames)))
