"""Sessions: save/load round trip, validation that explains, corrupt files, autosave."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from wb_helpers import make_bench

from gmvh_core.errors import GmvhError
from workbench import state as S
from workbench.demo_data import DemoRun


def test_round_trip(tmp_path: Path) -> None:
    s = S.Session(
        run="/r",
        clip="a/b",
        rois={"a/b": [1, 2, 30, 40]},
        axis_pair=[2, 3],
        size_class={"sand": "small"},
        density_class={"sand": "heavy"},
        notes="wet",
    )
    path = S.save_session(tmp_path, "one", s)
    # without a re-tracking, saved as version 1 (an earlier gmvh, a collaborator's, reads it)
    assert json.loads(path.read_text())["schema_version"] == 1
    assert "retracked" not in json.loads(path.read_text())
    assert S.load_session(tmp_path, "one") == s
    s.retracked = {"a/b": "tracks/0123456789abcdef.npz"}
    S.save_session(tmp_path, "two", s)
    assert json.loads((tmp_path / "two.json").read_text())["schema_version"] == 2
    assert S.load_session(tmp_path, "two") == s
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left nothing behind


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"schema_version": 99}, "schema version 99 is not supported"),
        ({"axis_pair": [1, 1]}, "'axis_pair' must be two different dims"),
        ({"size_class": {"sand": "huge"}}, "size_class['sand'] = 'huge': choose from"),
        ({"density_class": []}, "'density_class' must map material names"),
        ({"rois": {"a/b": [0, 0, -3, 4]}}, "needs x, y >= 0 and w, h > 0"),
        ({"rois": {"a/b": [0, 0, 3]}}, "must be four integers"),
        ({"colour": 1}, "unknown keys: colour"),
        ({"run": None}, "'run' must be the path of a run folder"),
        ({"notes": 5}, "'notes' must be a string"),
        ({"axis_pair": [True, False]}, "'axis_pair' must be two different dims"),
        ({"schema_version": True}, "schema version True is not supported"),
        ({"rois": {"a/b": [True, 0, 3, 4]}}, "must be four integers"),
        (  # (markdown or HTML of a crafted session went into the panel and the report)
            {"size_class": {"<img src=x onerror=alert(1)>": "small"}},
            "'size_class': '<img src=x onerror=alert(1)>' is no material name",
        ),
        ({"density_class": {"X" * 1000: "light"}}, "... (1002 characters) is no material name"),
    ],
)
def test_validation_explains(tmp_path: Path, change: dict, message: str) -> None:
    d = {**S.Session(run="/r").to_json(), **change}
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(GmvhError) as err:
        S.load_session(tmp_path, "bad")
    assert message in str(err.value)
    assert str(tmp_path / "bad.json") in str(err.value)


def test_corrupt_and_missing_file(tmp_path: Path) -> None:
    (tmp_path / "cut.json").write_text('{"schema_version": 1, "run": "/r", "no')
    with pytest.raises(GmvhError, match="not valid JSON"):
        S.load_session(tmp_path, "cut")
    (tmp_path / "big.json").write_text('{"schema_version": ' + "9" * 5000 + "}")
    with pytest.raises(GmvhError, match="not valid JSON"):  # (a ValueError traceback)
        S.load_session(tmp_path, "big")
    with pytest.raises(GmvhError, match="file not found"):
        S.load_session(tmp_path, "nothere")
    with pytest.raises(GmvhError, match="session name"):
        S.session_path(tmp_path, "../escape")
    with pytest.raises(GmvhError, match="session name"):
        S.session_path(tmp_path, "abc\n")
    (tmp_path / "isdir.json").mkdir()  # was taken for no session, then its save failed
    with pytest.raises(GmvhError, match=r"isdir\.json: a folder, not a session file"):
        S.session_path(tmp_path, "isdir")


def test_every_change_is_saved_at_once(demo: DemoRun, tmp_path: Path) -> None:
    state, _, _ = make_bench(demo.run, tmp_path, "crash")
    state.set_size_class("millet", "large")
    state.set_density_class("millet", "light")
    state.set_notes("millet looks big")
    state.set_roi(demo.keys[0], [10, 10, 40, 30])
    saved = S.load_session(tmp_path, "crash")  # as if the process died right now
    assert saved.size_class == {"millet": "large"}
    assert saved.density_class == {"millet": "light"}
    assert saved.notes == "millet looks big"
    assert saved.rois == {demo.keys[0]: [10, 10, 40, 30]}
    assert state.classes()["millet"] == ("large", "light")


def test_a_linked_or_private_session_file_stays_so(demo: DemoRun, tmp_path: Path) -> None:
    """Autosave's rename replaced a symlinked session with a file (the shared one it named
    kept the old marks) and gave a 600 session file the umask's 644 (found by a QA sweep)."""
    sessions, shared = tmp_path / "sessions", tmp_path / "shared"
    shared.mkdir()
    S.save_session(shared, "real", S.Session(run=str(demo.run)))
    sessions.mkdir()
    (sessions / "link.json").symlink_to(shared / "real.json")
    state, _, _ = make_bench(demo.run, sessions, "link")
    state.set_notes("through the link")
    assert (sessions / "link.json").is_symlink()
    assert S.load_session(shared, "real").notes == "through the link"
    (shared / "real.json").chmod(0o600)
    state.set_notes("private")
    assert (shared / "real.json").stat().st_mode & 0o777 == 0o600
    assert S.load_session(sessions, "link").notes == "private"


def test_state_rejects_what_the_run_lacks(demo: DemoRun, tmp_path: Path) -> None:
    state, _, _ = make_bench(demo.run, tmp_path)
    with pytest.raises(GmvhError, match="no material 'gravel'"):
        state.set_size_class("gravel", "small")
    with pytest.raises(GmvhError, match="not inside the 160x120 frame"):
        state.set_roi(demo.keys[0], [150, 0, 40, 30])
    with pytest.raises(GmvhError, match=r"ROI 0,0,0,5 has no area \(its width and height"):
        state.set_roi(demo.keys[0], [0, 0, 0, 5])  # (it was "not inside the frame")
    with pytest.raises(GmvhError, match="two different dims below 4"):
        state.set_axis_pair(0, 4)
    with pytest.raises(GmvhError, match="no clip"):
        state.set_clip("gravel/clip000")
    bad = S.Session(run=str(demo.run), clip="gravel/x")
    S.save_session(tmp_path, "other", bad)
    with pytest.raises(GmvhError, match="clip 'gravel/x' is not in the data set"):
        state.load("other")
    assert state.name == "test"  # a failed load changes nothing


def test_load_and_save_as_keep_other_sessions(demo: DemoRun, tmp_path: Path) -> None:
    """Loading another run's session is refused (as opening it is); saving over another saved
    session is refused; a filter the data set lacks, or a clip outside it, is named."""
    state, _, _ = make_bench(demo.run, tmp_path)
    other = tmp_path / "other_run"
    other.mkdir()
    S.save_session(tmp_path, "theirs", S.Session(run=str(other), notes="theirs"))
    with pytest.raises(GmvhError, match="saved for the run"):
        state.load("theirs")
    assert state.name == "test" and S.load_session(tmp_path, "theirs").run == str(other)
    gone = S.Session(run=str(tmp_path / "gone_run"), notes="kept")
    S.save_session(tmp_path, "orphan", gone)
    state.load("orphan")  # a run that is gone: adopted by this one, as open_state does
    assert state.session.notes == "kept" and state.session.run == str(demo.run.resolve())
    kept = (tmp_path / "theirs.json").read_bytes()
    with pytest.raises(GmvhError, match="a saved session of that name exists"):
        state.save_as("theirs")
    assert (tmp_path / "theirs.json").read_bytes() == kept and state.name == "orphan"
    state.save_as("orphan")  # its own name: saved again
    bad = S.Session(run=str(demo.run), material_filter="gravel")
    S.save_session(tmp_path, "bad", bad)
    with pytest.raises(GmvhError, match="'gravel' is not a material"):
        state.load("bad")
    # a clip outside the filter (saved between a filter change and the clip change it brings)
    other = next(k for k in demo.keys if not k.startswith("millet/"))
    S.save_session(tmp_path, "mid", S.Session(run=str(demo.run), material_filter="millet",
                                              clip=other))  # fmt: skip
    state.load("mid")
    assert state.session.clip == other and state.session.material_filter is None
    assert other in state.clip_keys()


def test_a_session_that_cannot_be_saved_changes_nothing(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A full disk: the change is refused with the file named, the shown session and the
    listeners (panel, views) stay as they were, and the saved file keeps the last change."""
    state, _, _ = make_bench(demo.run, tmp_path)
    heard: list[str] = []
    state.listeners.append(heard.append)
    state.set_notes("first")

    def full(*_: object, **__: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(S, "atomic_write_json", full)
    with pytest.raises(GmvhError, match=r"test\.json: session not saved \(No space left"):
        state.set_notes("second")
    assert state.session.notes == "first" and heard == [S.NOTES]
    monkeypatch.undo()
    assert S.load_session(tmp_path, "test").notes == "first"


def test_two_workbenches_on_one_session_never_erase_each_other(
    demo: DemoRun, tmp_path: Path
) -> None:
    a, _, _ = make_bench(demo.run, tmp_path, "shared")
    a.set_size_class("millet", "large")
    b, _, _ = make_bench(demo.run, tmp_path, "shared")  # opened after a's first save
    a.set_roi(demo.keys[0], [10, 10, 40, 30])
    with pytest.raises(GmvhError, match=r"shared\.json: session not saved: the file was changed"):
        b.set_notes("b's notes")  # b read the file before a's ROI
    saved = S.load_session(tmp_path, "shared")
    assert saved.size_class == {"millet": "large"}
    assert saved.rois == {demo.keys[0]: [10, 10, 40, 30]}
    assert b.session.notes == ""  # a refused change is not shown either
    b.load("shared")  # the way out the message names: b now holds a's marks
    b.set_notes("b's notes")
    saved = S.load_session(tmp_path, "shared")
    assert saved.notes == "b's notes" and saved.rois == {demo.keys[0]: [10, 10, 40, 30]}
    with pytest.raises(GmvhError, match="changed by another workbench"):
        a.set_notes("a's")  # and now a is the one behind


def test_changes_from_several_threads_at_once_are_all_kept(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import threading

    state, _, _ = make_bench(demo.run, tmp_path)
    slow_save, started = S.save_session, threading.Barrier(2, timeout=5)

    def slow(*args: object) -> Path:
        import time

        time.sleep(0.05)  # a slow disk: the other change starts while this one saves
        return slow_save(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(S, "save_session", slow)
    materials = sorted({k.split("/")[0] for k in demo.keys})[:2]

    def mark(m: str) -> None:
        started.wait()  # both threads start their change together (viser's GUI thread pool)
        state.set_size_class(m, "large")

    threads = [threading.Thread(target=mark, args=(m,)) for m in materials]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert state.session.size_class == {m: "large" for m in materials}
    assert S.load_session(tmp_path, "test").size_class == {m: "large" for m in materials}


@pytest.mark.parametrize("flag", ["data", "tracks"])
def test_loading_a_session_of_another_data_set_is_refused(
    demo: DemoRun, tmp_path: Path, flag: str
) -> None:
    """A session saved with another --data or --tracks is refused on load (its ROIs and marks
    were made on those)."""
    state, _, _ = make_bench(demo.run, tmp_path)
    other = S.Session(run=str(demo.run), notes="phone", **{flag: str(tmp_path / f"phone_{flag}")})
    S.save_session(tmp_path, "phone", other)
    with pytest.raises(GmvhError, match=rf"phone\.json: saved with --{flag} .*phone_{flag}, but"):
        state.load("phone")
    assert state.name == "test" and state.session.notes == ""


def test_default_session_names_are_ascii(tmp_path: Path) -> None:
    from workbench.app import _default_name

    name = _default_name(tmp_path / "Messung_für_Sand", tmp_path)
    assert name.startswith("Messung_f_r_Sand-")
    S.session_path(tmp_path, name)  # a name the sessions folder takes


def test_save_as_onto_a_folder_is_one_error(demo: DemoRun, tmp_path: Path) -> None:
    state, _, _ = make_bench(demo.run, tmp_path)
    (tmp_path / "taken.json").mkdir()
    with pytest.raises(GmvhError, match=r"taken\.json: "):
        state.save_as("taken")
    assert state.name == "test"


def test_a_hand_written_session_loads_and_takes_changes(demo: DemoRun, tmp_path: Path) -> None:
    state, _, _ = make_bench(demo.run, tmp_path)
    (tmp_path / "hand.json").write_text(json.dumps(
        {"schema_version": 1, "run": str(demo.run), "notes": "x"}))  # fmt: skip
    state.load("hand")  # (it leaves out every optional key)
    state.set_notes("edited")
    assert S.load_session(tmp_path, "hand").notes == "edited"


def test_save_under_its_own_name_does_not_erase_the_other_workbenchs_marks(
    demo: DemoRun, tmp_path: Path
) -> None:
    a, _, _ = make_bench(demo.run, tmp_path, "shared")
    b, _, _ = make_bench(demo.run, tmp_path, "shared")
    a.set_size_class("millet", "large")
    with pytest.raises(GmvhError, match="changed by another workbench"):
        b.save_as("shared")  # the panel's Save box holds the current name
    assert S.load_session(tmp_path, "shared").size_class == {"millet": "large"}
    b.save_as("b_copy")  # another name is the way out
    assert S.load_session(tmp_path, "b_copy").size_class == {}


def test_load_counts_the_runs_own_data_as_the_same_folder(demo: DemoRun, tmp_path: Path) -> None:
    state, _, _ = make_bench(demo.run, tmp_path)
    own = json.loads((demo.run / "config.json").read_text())["data"]
    S.save_session(tmp_path, "named", S.Session(run=str(demo.run), data=own, notes="same"))
    state.load("named")  # the run's own data, named: the same data set as None
    assert state.session.notes == "same"


def test_a_session_file_deleted_while_open_is_saved_anew(
    demo: DemoRun, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Every change was refused as "changed by another workbench (Load it again)", and
    loading it failed: file not found."""
    state, _, _ = make_bench(demo.run, tmp_path, "gone")
    state.set_size_class("millet", "large")
    (tmp_path / "gone.json").unlink()
    with caplog.at_level("WARNING"):
        state.set_notes("kept")
    assert "was deleted since it was read; saved anew" in caplog.text
    saved = S.load_session(tmp_path, "gone")
    assert saved.notes == "kept" and saved.size_class == {"millet": "large"}


def test_two_workbenches_editing_at_the_same_instant_refuse_the_second(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Both passed the check before either wrote (3 of 12 tries lost a mark, each panel still
    showing its own): the check and the write are one step under a lock on the file, so the
    second is refused as changed by another workbench."""
    import threading
    import time

    a, _, _ = make_bench(demo.run, tmp_path, "race")
    b, _, _ = make_bench(demo.run, tmp_path, "race")
    real_write = S.WorkbenchState._write
    in_write = threading.Event()

    def slow_write(self: S.WorkbenchState, name: str, session: S.Session):  # type: ignore[no-untyped-def]
        if self is a:  # a is between its check and its write when b edits
            in_write.set()
            time.sleep(0.5)
        return real_write(self, name, session)

    monkeypatch.setattr(S.WorkbenchState, "_write", slow_write)
    first = threading.Thread(target=a.set_size_class, args=("millet", "large"))
    first.start()
    assert in_write.wait(5)
    with pytest.raises(GmvhError, match="changed by another workbench"):
        b.set_density_class("coffee_bean", "heavy")
    first.join()
    saved = S.load_session(tmp_path, "race")
    assert saved.size_class == {"millet": "large"} and saved.density_class == {}


def test_an_edit_waits_a_bounded_time_for_another_workbenchs_lock(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A workbench stopped while it held the session's lock must not freeze this one: the
    edit waits SESSION_LOCK_WAIT_S, then is refused with one line, the session as it was."""
    import fcntl

    a, _, _ = make_bench(demo.run, tmp_path, "held")
    a.set_notes("before")  # (the session saved once)
    monkeypatch.setattr(S, "SESSION_LOCK_WAIT_S", 0.3)
    with open(tmp_path / ".held.json.lock", "a") as other:  # (another process's hold)
        fcntl.flock(other, fcntl.LOCK_EX)
        with pytest.raises(GmvhError, match="another workbench has held it for 0.3 s"):
            a.set_size_class("millet", "large")
    assert S.load_session(tmp_path, "held").size_class == {}
    a.set_size_class("millet", "large")  # (released: saved)
    assert S.load_session(tmp_path, "held").size_class == {"millet": "large"}
