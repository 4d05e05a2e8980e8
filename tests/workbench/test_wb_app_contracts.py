"""Contracts of `gmvh workbench` (open_state, the panel's host and origins), the viewer's .rrd
file, the ROI scene's drag and drawing, the study's stage commands, and the demo triple."""

from __future__ import annotations

import json
import math
import re
import socket
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from test_wb_log import workbench_args

from gmvh_core.errors import GmvhError
from gmvh_core.presets import get_preset
from workbench import app
from workbench import state as S
from workbench.demo_data import DemoRun

# ---------------------------------------------------------------- open_state


def test_data_given_wins_over_the_sessions_data(demo: DemoRun, tmp_path: Path) -> None:
    """`--data` wins over the data set a saved session names (here one that is gone)."""
    sessions = tmp_path / "s"
    S.save_session(sessions, "old", S.Session(run=str(demo.run), data=str(tmp_path / "nope")))
    args = workbench_args(str(demo.run), "--data", str(demo.data), "--sessions-dir",
                          str(sessions), "--session", "old")  # fmt: skip
    state = app.open_state(args)
    assert state.session.data == str(demo.data.resolve())
    assert sorted(state.clip_keys()) == sorted(demo.keys)


def test_a_saved_session_is_not_moved_onto_another_data_set(demo: DemoRun, tmp_path: Path) -> None:
    """`--session mine --data OTHER` applied the session's ROIs and marks, made on the run's own
    clips, to OTHER's clips of those names, and its first edit rewrote the file onto OTHER (found
    by a QA sweep): refused now, as the panel's Load refuses it, and the file is kept."""
    import shutil

    sessions = tmp_path / "s"
    saved = S.save_session(sessions, "mine", S.Session(run=str(demo.run), notes="mine"))
    before = saved.read_bytes()
    other = tmp_path / "other"
    shutil.copytree(demo.data, other)
    meta = sorted(other.glob("*/*/meta.json"))[0]  # other recordings under the same names
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "seed": 12345}))
    args = workbench_args(str(demo.run), "--data", str(other), "--sessions-dir", str(sessions),
                          "--session", "mine")  # fmt: skip
    with pytest.raises(GmvhError, match="saved with --data the run's own, but --data") as err:
        app.open_state(args)
    assert "give another --session NAME" in str(err.value) and saved.read_bytes() == before
    S.save_session(sessions, "on", S.Session(run=str(demo.run), data=str(other.resolve())))
    args = workbench_args(str(demo.run), "--data", str(demo.data), "--sessions-dir",
                          str(sessions), "--session", "on")  # fmt: skip
    with pytest.raises(GmvhError, match=f"saved with --data {other.resolve()}, but --data"):
        app.open_state(args)
    for same in (str(demo.data), ""):  # the run's own data set, given or not: opened
        args = workbench_args(str(demo.run), *(["--data", same] if same else []),
                              "--sessions-dir", str(sessions), "--session", "mine")  # fmt: skip
        assert app.open_state(args).session.notes == "mine"


def test_a_moved_runs_default_session_is_pointed_to(demo: DemoRun, tmp_path: Path) -> None:
    """A run's default session is named by its path: a moved run opened a new, blank one with
    no word, and its notes and marks looked lost (found by a QA sweep). The new session's
    warning names the sessions whose run is gone, and `--session NAME` takes one over."""
    import shutil

    sessions, run_a, run_b = tmp_path / "s", tmp_path / "runA", tmp_path / "runB"
    shutil.copytree(demo.run, run_a)
    state = app.open_state(workbench_args(str(run_a), "--sessions-dir", str(sessions)))
    state.set_notes("my notes")
    old = state.name
    assert not state.session_warnings or "name a run that is not there" not in str(
        state.session_warnings)  # fmt: skip
    run_a.rename(run_b)
    moved = app.open_state(workbench_args(str(run_b), "--sessions-dir", str(sessions)))
    assert moved.name != old and moved.session.notes == ""
    said = moved.session_warnings[0]
    assert f"{old} (of {run_a.resolve()})" in said and "open it with --session NAME" in said
    taken = app.open_state(workbench_args(str(run_b), "--sessions-dir", str(sessions),
                                          "--session", old))  # fmt: skip
    assert taken.session.notes == "my notes"
    assert Path(taken.session.run).resolve() == run_b.resolve()


def test_a_data_set_given_as_tracks_is_refused(demo: DemoRun, tmp_path: Path) -> None:
    """`--tracks DATA` was taken, each clip's tracks "not there" (the mirror typo, `--data
    TRACKS`, was refused; found by a QA sweep)."""
    for wrong, kind in ((demo.data, "a data set (dataset.json)"),
                        (demo.run, "a training run (split.json)")):  # fmt: skip
        args = workbench_args(str(demo.run), "--tracks", str(wrong), "--sessions-dir",
                              str(tmp_path / "s"))  # fmt: skip
        with pytest.raises(GmvhError, match=re.escape(f"this tracks folder is {kind}, not")):
            app.open_state(args)


def test_a_tracks_folder_typed_that_is_not_there_is_an_error(demo: DemoRun, tmp_path: Path) -> None:
    """A `--tracks` typo is refused naming the folder (only a session's gone folder warns)."""
    missing = tmp_path / "trakcs"
    args = workbench_args(str(demo.run), "--tracks", str(missing), "--sessions-dir",
                          str(tmp_path / "s"))  # fmt: skip
    with pytest.raises(GmvhError, match="tracks folder not found") as err:
        app.open_state(args)
    assert Path(str(err.value.where)) == missing


def test_a_new_session_remembers_the_data_given_as_an_absolute_path(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A new session stores `--data` absolute, so it names the same folder from elsewhere."""
    monkeypatch.chdir(demo.data.parent)
    sessions = tmp_path / "s"
    args = workbench_args(str(demo.run), "--data", demo.data.name, "--sessions-dir",
                          str(sessions), "--session", "new")  # fmt: skip
    state = app.open_state(args)
    state.set_notes("typed")
    saved = json.loads((sessions / "new.json").read_text())
    assert saved["data"] == str(demo.data.resolve()) and saved["notes"] == "typed"


def test_a_session_name_typed_as_its_file_opens_that_session(demo: DemoRun, tmp_path: Path) -> None:
    """`--session s.json` opened a new session "s.json" (file s.json.json) beside the user's
    s.json, as the panel already took it for `s`; `--session ''` (or '.json') took the default
    one."""
    sessions = tmp_path / "sessions"
    S.save_session(sessions, "s", S.Session(run=str(demo.run), notes="mine"))
    args = workbench_args(str(demo.run), "--session", "s.json", "--sessions-dir", str(sessions))
    state = app.open_state(args)
    assert state.name == "s" and state.session.notes == "mine"
    assert sorted(p.name for p in sessions.iterdir()) == ["s.json"]
    for typed in ("", ".json"):  # (".json" opened the default one)
        args = workbench_args(str(demo.run), "--session", typed, "--sessions-dir", str(sessions))
        with pytest.raises(GmvhError, match=f"--session '{typed}': give a session name"):
            app.open_state(args)
    args = workbench_args(str(demo.run), "--session", "s.JSON", "--sessions-dir", str(sessions))
    assert app.open_state(args).name == "s"  # (s.JSON.json was made)
    args = workbench_args(str(demo.run), "--session", ".hidden", "--sessions-dir", str(sessions))
    with pytest.raises(GmvhError, match="'.hidden': use letters, digits, '_', '-', '.', starting "
                       "with a letter or digit"):  # fmt: skip
        app.open_state(args)  # (the message listed '.' as allowed, and no more)
    afile = tmp_path / "afile"
    afile.write_text("")
    args = workbench_args(str(demo.run), "--session", "s", "--sessions-dir", str(afile))
    with pytest.raises(GmvhError, match="not a folder: sessions are saved in a folder") as err:
        app.open_state(args)  # (taken: "session: afile/s.json", and no save could work)
    assert err.value.where == str(afile)


def test_a_clip_of_the_filtered_material_keeps_the_filter(demo: DemoRun, tmp_path: Path) -> None:
    """`--clip` of the material the saved filter keeps leaves the filter as it is."""
    millet = [k for k in demo.keys if k.startswith("millet/")]
    S.save_session(tmp_path, "f", S.Session(run=str(demo.run), material_filter="millet"))
    args = workbench_args(str(demo.run), "--session", "f", "--sessions-dir", str(tmp_path),
                          "--clip", millet[-1])  # fmt: skip
    state = app.open_state(args)
    assert state.session.clip == millet[-1] and state.session.material_filter == "millet"
    assert state.clip_keys() == millet


def test_a_bare_name_session_of_another_run_is_not_taken(demo: DemoRun, tmp_path: Path) -> None:
    """A session saved under the bare name `run` for another run is not this run's default."""
    sessions = tmp_path / "s"
    other = tmp_path / "elsewhere" / "run"
    other.mkdir(parents=True)  # (still there: a run gone is pointed to, as a moved one)
    S.save_session(sessions, "run", S.Session(run=str(other), notes="theirs"))
    state = app.open_state(workbench_args(str(demo.run), "--sessions-dir", str(sessions)))
    assert state.name != "run" and state.name.startswith("run-")
    assert state.session.notes == "" and state.session_warnings == []
    assert S.load_session(sessions, "run").run == str(other)


def test_a_long_run_folder_name_gives_a_session_name_the_folder_takes(tmp_path: Path) -> None:
    """The default session name of a run with a 70-character name is 64 characters at most."""
    name = app._default_name(tmp_path / ("r" * 70), tmp_path / "s")
    assert len(name) <= 64 and name.startswith("r" * 55 + "-")
    assert S.session_path(tmp_path / "s", name) == tmp_path / "s" / f"{name}.json"


def test_a_cotracker_checkpoint_for_a_headless_run_is_refused(
    demo: DemoRun, tmp_path: Path
) -> None:
    """`--cotracker-checkpoint` with `--headless` is refused (nothing is re-tracked there)."""
    out = tmp_path / "x.rrd"
    args = workbench_args(str(demo.run), "--headless", "--save", str(out), "--sessions-dir",
                          str(tmp_path / "s"), "--cotracker-checkpoint",
                          str(tmp_path / "ckpt.pth"))  # fmt: skip
    with pytest.raises(GmvhError, match="a --headless run tracks nothing"):
        args.func(args)
    assert not out.exists()


# ---------------------------------------------------------------- host and panel origins


def _resolving(monkeypatch: pytest.MonkeyPatch, host: str, addresses: list[str]) -> None:
    real = socket.getaddrinfo

    def resolve(name: str, *args: Any, **kwargs: Any) -> Any:  # (no DNS query from a test)
        if name == host:
            return [(socket.AF_INET, socket.SOCK_STREAM, 6, "", (a, 0)) for a in addresses]
        return real(name, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", resolve)


def test_a_host_with_any_address_of_another_machine_is_warned_about(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A name with one loopback and one network address is reachable from elsewhere: warned."""
    _resolving(monkeypatch, "dual.example", ["127.0.0.1", "192.0.2.5"])
    warning = app.host_warning("dual.example")
    assert warning is not None and warning.startswith("--host dual.example: the viewer")


def test_only_a_wildcard_bind_warns_of_pages_at_that_port_on_any_host(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The wildcard's warning names pages at that port on any host; a named host's does not."""
    _resolving(monkeypatch, "lab.example", ["192.0.2.5"])
    named = app.host_warning("lab.example")
    assert named is not None and named.endswith("can edit this session)")
    assert "any host" not in named
    wildcard = app.host_warning("0.0.0.0")
    assert wildcard is not None and "a web page at that port on any host" in wildcard


def test_an_ipv6_bind_takes_its_own_page_in_brackets() -> None:
    """A panel bound to an IPv6 address takes its page's origin `http://[addr]:port`."""
    origins = app.panel_origins("2001:db8::5", 8080)
    assert "http://[2001:db8::5]:8080" in origins and "https://[2001:db8::5]:8080" in origins
    assert "http://2001:db8::5:8080" not in origins


def test_one_port_given_to_two_servers_is_refused_before_any_starts(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`--rerun-port 45111 --web-port 45111` started the viewer, then said it "did not start";
    `--viser-port` and `--web-port` alike asked to start again, which could never help (found
    by a QA sweep)."""
    from workbench import viewer

    monkeypatch.setattr(viewer, "start_viewer", lambda *a, **k: pytest.fail("a server started"))
    for a, b in (("--rerun-port", "--web-port"), ("--web-port", "--viser-port"),
                 ("--rerun-port", "--viser-port")):  # fmt: skip
        args = workbench_args(str(demo.run), a, "45111", b, "45111", "--sessions-dir",
                              str(tmp_path / "s"))  # fmt: skip
        with pytest.raises(GmvhError, match=f"{a} and {b} are both 45111: each server needs"):
            app.run(args)
    assert not (tmp_path / "s").exists()


def test_a_panel_that_moved_to_another_port_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """viser on the next port (the asked one taken meanwhile) is stopped and said, and the
    Origin check reached websockets' serve."""
    import viser
    import websockets.asyncio.server as wss

    seen: list[Any] = []
    monkeypatch.setattr(wss, "serve", lambda *a, **kw: seen.append(kw.get("origins")))

    class Moved:
        def __init__(self, host: str, port: int, **kwargs: Any) -> None:
            self.port, self.stopped = port + 1, False
            serve: Any = wss.serve  # (the one panel_server put in place, now)
            serve(None, host, port)

        def get_port(self) -> int:
            return self.port

        def stop(self) -> None:
            self.stopped = True

    made: list[Moved] = []

    def moved(**kwargs: Any) -> Moved:
        made.append(Moved(**kwargs))
        return made[-1]

    monkeypatch.setattr(viser, "ViserServer", moved)
    with pytest.raises(GmvhError, match="panel port 8123 was taken meanwhile"):
        app.panel_server("127.0.0.1", 8123)
    assert made[0].stopped
    assert seen and "http://127.0.0.1:8123" in seen[0] and None in seen[0]


# ---------------------------------------------------------------- the .rrd file


def test_only_an_empty_file_or_a_recording_is_replaced_by_save(tmp_path: Path) -> None:
    """`--save FILE.rrd` replaces an empty file or a recording, never a user's other file."""
    from workbench import viewer

    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    viewer.check_rrd_out(empty, "--save")
    earlier = tmp_path / "earlier.rrd"
    earlier.write_bytes(b"RRF2" + bytes(20))
    viewer.check_rrd_out(earlier, "--save")
    mine = tmp_path / "mine.rrd"
    mine.write_text("my notes")
    with pytest.raises(GmvhError) as err:
        viewer.check_rrd_out(mine, "--save")
    assert str(mine) in str(err.value)
    assert mine.read_text() == "my notes"


def test_an_rrd_file_holds_one_recording_and_refuses_an_empty_write(tmp_path: Path) -> None:
    """RrdFile: a second `start` and a `write` before any are errors naming the file."""
    from workbench import viewer

    rrd = viewer.RrdFile(tmp_path / "x.rrd", None, "gmvh_test")
    with pytest.raises(RuntimeError, match=r"x\.rrd: nothing recorded"):
        rrd.write()
    rrd.start("a")
    with pytest.raises(RuntimeError, match=r"x\.rrd: one recording per file"):
        rrd.start("b")
    assert not (tmp_path / "x.rrd").exists()


def test_a_headless_recording_is_named_by_its_clip(tmp_path: Path) -> None:
    """The recording `RrdFile.factory(key)` starts carries the clip key as its name."""
    import rerun as rr
    from wb_helpers import read_rrd

    from workbench import viewer

    rrd = viewer.RrdFile(tmp_path / "clip.rrd", None, "gmvh_test")
    rrd.factory("millet/clip001").log("a", rr.Scalars(1.0))
    ents = read_rrd(rrd.write())
    assert list(ents["__properties"].last["RecordingInfo:name"]) == ["millet/clip001"]


# ---------------------------------------------------------------- the ROI scene


def _camera(d: float = 5.0) -> SimpleNamespace:
    """A camera at (0, 0, -d) looking at frame 0 (OpenCV frame, identity rotation)."""
    return SimpleNamespace(position=(0.0, 0.0, -d), wxyz=(1.0, 0.0, 0.0, 0.0),
                           fov=math.radians(60), aspect=2.0)  # fmt: skip


def _pixel(u: float, v: float, d: float = 5.0) -> tuple[float, float]:
    """Where screen (u, v) of `_camera` meets frame 0 (640 x 480), by hand: the half height of
    the view at distance d is d tan(30 deg), over SCALE 0.01 world units a pixel."""
    half_h = d * math.tan(math.radians(30)) / 0.01
    return 320 + (2 * u - 1) * 2.0 * half_h, 240 + (2 * v - 1) * half_h


def test_a_dragged_roi_is_rounded_not_cut(tmp_path: Path) -> None:
    """x, y, w, h of a drag are the nearest whole pixels of the corners' hits on frame 0."""
    from workbench.roi_scene import rect_to_roi

    (x0, y0), (x1, y1) = _pixel(0.45, 0.45), _pixel(0.55, 0.6)
    expected = [round(x0), round(y0), round(x1 - x0), round(y1 - y0)]
    assert y1 - y0 - math.floor(y1 - y0) > 0.5  # (so cutting would give another height)
    assert rect_to_roi(_camera(), (0.45, 0.45), (0.55, 0.6), 640, 480) == expected


def _scene(calls: list[tuple[Any, bool]]) -> Any:
    from workbench.roi_scene import RoiScene

    scene = RoiScene.__new__(RoiScene)
    scene.size = (640, 480)
    scene.on_roi = lambda roi, clipped: calls.append((roi, clipped))
    return scene


def _drag(lo: tuple[float, float], hi: tuple[float, float]) -> SimpleNamespace:
    return SimpleNamespace(client=SimpleNamespace(camera=_camera()), screen_min=lo, screen_max=hi)


def test_a_drag_without_area_inside_the_frame_is_ignored() -> None:
    """A click or a line dragged inside frame 0 has no area: no ROI, and nothing said."""
    calls: list[tuple[Any, bool]] = []
    scene = _scene(calls)
    scene._on_rect(_drag((0.5, 0.5), (0.5, 0.5)))  # a click
    scene._on_rect(_drag((0.5, 0.45), (0.5, 0.55)))  # a vertical line
    scene._on_rect(_drag((0.45, 0.5), (0.55, 0.5)))  # a horizontal line
    assert calls == []
    scene._on_rect(_drag((0.45, 0.45), (0.55, 0.55)))
    assert len(calls) == 1 and calls[0][1] is False and calls[0][0][2] > 0
    scene._on_rect(_drag((0.0, 0.0), (0.01, 0.01)))  # beside the frame (its left is at 0.22)
    assert calls[-1] == (None, True)


def test_the_drawn_roi_is_a_closed_rectangle() -> None:
    """show_roi draws four segments, each starting where the last ended, round the ROI."""
    from workbench.roi_scene import RoiScene

    drawn: list[Any] = []
    scene = RoiScene.__new__(RoiScene)
    scene.size, scene.roi_handle = (640, 480), None

    def add_line_segments(name: str, segs: Any, **kwargs: Any) -> str:
        drawn.append(segs)
        return name

    fake: Any = SimpleNamespace(scene=SimpleNamespace(add_line_segments=add_line_segments))
    scene.server = fake
    scene.show_roi([10, 20, 30, 40])
    segs = np.asarray(drawn[0])  # 4 2 3
    assert segs.shape == (4, 2, 3)
    assert all(np.allclose(segs[k, 1], segs[(k + 1) % 4, 0]) for k in range(4))
    corners = {(round(x / 0.01 + 320), round(y / 0.01 + 240)) for x, y, _ in segs[:, 0]}
    assert corners == {(10, 20), (40, 20), (40, 60), (10, 60)}


def test_show_takes_the_frames_size_and_aims_every_open_tab(demo: DemoRun) -> None:
    """show(): the scene's size is frame 0's (width, height); every connected tab is aimed."""
    from gmvh_core.recording import load_dataset
    from workbench.roi_scene import RoiScene

    clip = load_dataset(demo.data).clips[0]
    images: list[Any] = []
    tab = SimpleNamespace(fov=0.0, position=(0.0, 0.0, 0.0), look_at=(1, 1, 1), up=(0, 0, 0),
                          aspect=4 / 3)  # fmt: skip
    server: Any = SimpleNamespace(
        scene=SimpleNamespace(add_image=lambda name, frame, **kw: images.append(frame.shape),
                              add_line_segments=lambda *a, **kw: "roi"),
        initial_camera=SimpleNamespace(fov=0.0, position=(0, 0, 0), look_at=(1, 1, 1), up=0),
        get_clients=lambda: {1: SimpleNamespace(camera=tab)},
    )  # fmt: skip
    scene = RoiScene.__new__(RoiScene)
    scene.server, scene.roi_handle = server, None
    scene.show(clip, [0, 0, 10, 10])
    assert images == [(120, 160, 3)] and scene.size == (160, 120)
    assert tab.position[2] < 0 and tab.look_at == (0.0, 0.0, 0.0) and tab.fov > 0
    assert server.initial_camera.look_at == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------- the study's stages


def _option(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


def test_stage_commands_carry_catalog_unseen_and_lomo(tmp_path: Path) -> None:
    """gm15: the controlled set is simulated from the shipped catalog, train holds out every
    unseen material, analyze runs leave-one-material-out with the preset's clips and epochs."""
    from gmvh_core.catalog import shipped_catalog_path
    from workbench.demo import stages

    cfg = get_preset("gm15")
    plan = dict(stages(cfg, tmp_path))
    controlled = next(a for a in plan["simulate"] if str(tmp_path / "controlled_data") in a)
    assert Path(_option(controlled, "--catalog")) == Path(shipped_catalog_path("controlled"))
    assert all("--catalog" not in a for a in plan["simulate"] if a is not controlled)
    train = plan["train"][0]
    assert [train[i + 1] for i, a in enumerate(train) if a == "--unseen"] == list(cfg.unseen)
    analyze = plan["analyze"][0]
    assert "--lomo" in analyze
    assert _option(analyze, "--lomo-clips") == str(cfg.lomo_clips)
    assert _option(analyze, "--lomo-epochs") == str(cfg.lomo_epochs)
    assert "--lomo" not in dict(stages(get_preset("tiny"), tmp_path))["analyze"][0]


def test_train_resumes_only_a_run_with_a_checkpoint(tmp_path: Path) -> None:
    """The train stage adds `--resume` once RUN/checkpoints/last.pt is there, not before."""
    from workbench.demo import stages

    cfg = get_preset("tiny")
    assert "--resume" not in dict(stages(cfg, tmp_path))["train"][0]
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "last.pt").write_bytes(b"x")
    assert dict(stages(cfg, tmp_path))["train"][0][-1] == "--resume"


def _clip_folder(root: Path, material: str, clip: str) -> Path:
    folder = root / material / clip
    folder.mkdir(parents=True)
    (folder / "meta.json").write_text("{}")
    return folder


def test_the_estimate_stage_runs_video_alone_and_with_force_on_the_first_clip(
    tmp_path: Path,
) -> None:
    """estimates.json: the first unseen clip (by name) from video alone and with its force,
    and every extra material's first clip from video alone, each with the study's seed."""
    from workbench.demo import _estimate_all

    cfg = get_preset("tiny", seed=7)
    unseen, extra = cfg.unseen[0], cfg.extra
    _clip_folder(tmp_path / "data", unseen, "c001")
    first = _clip_folder(tmp_path / "data", unseen, "c000")
    for m in extra:
        _clip_folder(tmp_path / "extra_data", m, "c000")
    ran: list[list[str]] = []

    def gmvh(argv: list[str]) -> int:
        ran.append(argv)
        print(json.dumps({"n": len(ran)}))
        return 0

    _estimate_all(gmvh, cfg, tmp_path)
    saved = json.loads((tmp_path / "estimates.json").read_text())
    assert list(saved) == [f"{unseen}-video", f"{unseen}-force", *(f"{m}-video" for m in extra)]
    video, force = ran[0], ran[1]
    assert _option(video, "--video") == str(first / "video.mp4") and "--video-only" in video
    assert _option(force, "--force") == str(first / "force.csv") and "--video-only" not in force
    assert all(_option(argv, "--seed") == "7" for argv in ran)
    assert saved[f"{unseen}-force"]["estimate"] == {"n": 2}


def _pipeline(out: Path, cfg: Any, runs: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    made = {"preset": cfg.name, "config": json.loads(json.dumps(cfg.__dict__)),
            "stages": {"simulate": {"runs": runs, "seconds_total": 1.0}}}  # fmt: skip
    (out / "pipeline.json").write_text(json.dumps(made))


def test_a_study_resumes_with_other_workers_but_not_another_seed(tmp_path: Path) -> None:
    """Workers and executor are how a study runs: free on resume; a seed is what it made."""
    from workbench.demo import _load_state

    _pipeline(tmp_path, get_preset("tiny", workers=1), runs=1)
    state = _load_state(tmp_path, get_preset("tiny", workers=2, executor="ray"))
    assert state["stages"]["simulate"]["runs"] == 1
    with pytest.raises(GmvhError, match=r"made with --seed 0, not 3\)"):
        _load_state(tmp_path, get_preset("tiny", seed=3))
    _pipeline(tmp_path, get_preset("tiny", sim_frames=40), runs=1)
    with pytest.raises(GmvhError, match=r"made with --frames 40, not its default\)"):
        _load_state(tmp_path, get_preset("tiny"))


def test_a_study_with_no_stage_run_takes_new_settings(tmp_path: Path) -> None:
    """A pipeline.json whose stages never finished a run holds nothing made: not refused."""
    from workbench.demo import _load_state

    _pipeline(tmp_path, get_preset("tiny"), runs=0)
    state = _load_state(tmp_path, get_preset("tiny", seed=3))
    assert state["config"]["seed"] == 3


def test_no_stage_command_starts_once_the_study_is_stopped(tmp_path: Path) -> None:
    """_Children: after stop(), a next stage's command is not started (KeyboardInterrupt)."""
    from workbench.demo import _Children

    children = _Children()
    children.stop(terminate=False)
    marker = tmp_path / "started"
    with pytest.raises(KeyboardInterrupt):
        children.start(["touch", str(marker)], None, {})
    assert children.live == [] and not marker.exists()


# ---------------------------------------------------------------- the demo triple


def test_the_demo_split_is_disjoint_and_holds_every_clip(demo: DemoRun) -> None:
    """split.json of the demo run: train, test and unseen share no clip and cover them all."""
    split = json.loads((demo.run / "split.json").read_text())
    parts = [set(split[s]) for s in ("train", "val", "test", "unseen")]
    assert sum(map(len, parts)) == len(demo.keys) and set().union(*parts) == set(demo.keys)
    assert split["unseen"] == [k for k in demo.keys if k.startswith("macaroni/")]


def test_the_demo_tracks_hold_nan_where_a_point_is_not_visible(demo: DemoRun) -> None:
    """FORMAT: a point that is not visible at a step has NaN coordinates, a visible one not."""
    from gmvh_core.tracking.result import TrackResult, tracks_path

    tr = TrackResult.load(tracks_path(demo.tracks, *demo.keys[0].split("/")))
    assert (~tr.visible).any() and tr.visible.any()
    assert np.isnan(tr.points[:, ~tr.visible]).all()
    assert not np.isnan(tr.points[:, tr.visible]).any()


def test_a_drag_whose_rays_miss_the_frame_is_beside_it_not_an_error() -> None:
    """A view turned edge-on to frame 0 (rays along its plane) or away from it (the plane
    behind the camera) gives no ROI, said as beside the frame, not a NaN error or an ROI."""
    from workbench.roi_scene import dragged_roi, screen_to_pixel

    half = math.sqrt(0.5)
    edge_on = SimpleNamespace(position=(0.0, 0.0, -5.0), wxyz=(half, 0.0, half, 0.0),
                              fov=math.radians(60), aspect=2.0)  # fmt: skip
    away = SimpleNamespace(position=(0.0, 0.0, -5.0), wxyz=(0.0, 1.0, 0.0, 0.0),
                           fov=math.radians(60), aspect=2.0)  # fmt: skip
    assert all(math.isnan(v) for v in screen_to_pixel(edge_on, 0.5, 0.5, 640, 480))
    assert all(math.isnan(v) for v in screen_to_pixel(away, 0.45, 0.45, 640, 480))
    for camera in (edge_on, away):
        roi, clipped = dragged_roi(camera, (0.45, 0.45), (0.55, 0.55), 640, 480)
        assert roi[2] * roi[3] == 0 and clipped
    assert screen_to_pixel(_camera(), 0.5, 0.5, 640, 480) == (320.0, 240.0)  # (facing it)
