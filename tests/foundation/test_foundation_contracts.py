"""Contracts of the foundation modules (io, recording, fields, provenance) that the other
tests left unchecked: each test pins one behaviour a user or a command relies on."""

from __future__ import annotations

import json
import math
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from test_recording import _force, _frames, _meta

from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    check_out_folder,
    check_replaces_own,
    removed_if_unfinished,
)
from gmvh_core.recording import (
    Force,
    init_dataset,
    load_clip,
    parse_force_csv,
    write_clip,
)


def test_a_failed_run_keeps_an_output_folder_that_was_there_before(tmp_path: Path) -> None:
    """removed_if_unfinished removes only the folder the failed block created; one that was
    there empty is left empty again (a failed first `gmvh track` into `mkdir out` left its
    tracking.json, which then refused other settings as "tracks made with other settings"),
    and one that held anything keeps all of it."""
    out = tmp_path / "run"
    out.mkdir()
    with pytest.raises(KeyboardInterrupt), removed_if_unfinished(out, lambda d: False):
        (out / "config.json").write_text("{}")
        (out / "millet").mkdir()
        (out / "millet" / "part").write_text("x")
        raise KeyboardInterrupt
    assert out.is_dir() and not any(out.iterdir())
    (out / "notes.txt").write_text("mine")
    with pytest.raises(KeyboardInterrupt), removed_if_unfinished(out, lambda d: False):
        (out / "config.json").write_text("{}")
        raise KeyboardInterrupt
    assert (out / "notes.txt").read_text() == "mine" and (out / "config.json").read_text() == "{}"


def test_a_failed_run_keeps_a_new_folder_that_holds_finished_work(tmp_path: Path) -> None:
    """removed_if_unfinished keeps a folder it made when `finished` says it holds work."""
    out = tmp_path / "new" / "run"
    with pytest.raises(RuntimeError), removed_if_unfinished(out, lambda d: True):
        out.mkdir(parents=True)
        (out / "split.json").write_text("{}")
        raise RuntimeError("killed after the first epoch")
    assert (out / "split.json").read_text() == "{}"


def test_a_folder_of_other_files_is_named_by_its_first_three_and_a_count(tmp_path: Path) -> None:
    """The refusal of a folder of the user's files names three of them and counts the rest."""
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in ("d.txt", "a.txt", "c.txt", "b.txt"):
        (mine / name).write_text("keep")
    with pytest.raises(GmvhError) as err:
        check_out_folder(mine, "split.json")
    assert str(err.value) == (
        f"{mine}: holds other files (a.txt, b.txt, c.txt and 1 more) and no split.json: "
        "choose a new or empty folder for --out"
    )
    (mine / "d.txt").unlink()
    with pytest.raises(GmvhError, match=r"\(a.txt, b.txt, c.txt\) and no split.json"):
        check_out_folder(mine, "split.json")


def test_an_out_folder_where_no_file_can_be_made_is_refused_before_work() -> None:
    """check_out_folder probes the nearest existing folder (/proc takes no file, even for root)."""
    with pytest.raises(GmvhError) as err:
        check_out_folder("/proc/gmvh-run", "split.json", flag="--out")
    assert str(err.value).startswith("/proc/gmvh-run: --out: cannot write in /proc (")


def test_a_users_file_under_the_output_name_is_never_replaced(tmp_path: Path) -> None:
    """check_replaces_own refuses an existing file that is not the command's own kind."""
    mine = tmp_path / "report.json"
    check_replaces_own(mine, lambda p: False, "a physics report gmvh wrote", "--out")  # not there
    mine.write_text("my notes")
    with pytest.raises(GmvhError) as err:
        check_replaces_own(mine, lambda p: False, "a physics report gmvh wrote", "--out")
    assert str(err.value) == (
        f"{mine}: exists and is not a physics report gmvh wrote: give a new file for --out"
    )
    check_replaces_own(mine, lambda p: True, "a physics report gmvh wrote", "--out")  # ours


def test_leftover_removal_keeps_hidden_user_files_and_what_links_point_to(tmp_path: Path) -> None:
    """remove_leftovers takes only `.NAME.XXXX.tmp/.partial`, and follows no symlink."""
    from gmvh_core.io import remove_leftovers

    root, elsewhere = tmp_path / "data", tmp_path / "elsewhere"
    (root / "millet").mkdir(parents=True)
    elsewhere.mkdir()
    (root / ".notes.tmp").write_text("mine")  # hidden, but not NAME.XXXX: the user's
    (elsewhere / ".x.json.k7mb.tmp").write_text("another folder's")
    (elsewhere / ".c000.ab12.partial").mkdir()
    (root / "millet" / "linked").symlink_to(elsewhere, target_is_directory=True)
    (root / ".y.json.k7mb.tmp").symlink_to(elsewhere / ".x.json.k7mb.tmp")
    (root / "millet" / ".z.json.q1w2.tmp").write_text("cut")  # a real leftover
    assert remove_leftovers(root, depth=3) == 1
    assert (root / ".notes.tmp").read_text() == "mine"
    assert (elsewhere / ".x.json.k7mb.tmp").is_file() and (
        elsewhere / ".c000.ab12.partial"
    ).is_dir()
    assert (root / ".y.json.k7mb.tmp").is_symlink()
    assert not (root / "millet" / ".z.json.q1w2.tmp").exists()


def test_read_json_object_is_none_for_what_holds_no_object(tmp_path: Path) -> None:
    """read_json_object: a dict for an object's file, None for a list, bad JSON, or no file."""
    from gmvh_core.io import read_json_object

    path = tmp_path / "history.json"
    assert read_json_object(path) is None
    path.write_text("[1, 2]")
    assert read_json_object(path) is None
    path.write_text('"text"')
    assert read_json_object(path) is None
    path.write_text("{")
    assert read_json_object(path) is None
    path.write_text('{"epochs": 3}')
    assert read_json_object(path) == {"epochs": 3}


def test_short_cuts_a_long_text_to_its_limit_and_says_its_length() -> None:
    """short keeps a text of `limit` characters and cuts a longer one, giving its length."""
    from gmvh_core.io import short

    assert short("x" * 200) == "x" * 200
    assert short("ab" * 150) == "ab" * 100 + "... (300 characters)"
    assert short("abcdef", limit=3) == "abc... (6 characters)"


def test_a_lock_file_a_killed_writer_left_names_only_the_new_writer(tmp_path: Path) -> None:
    """writing() replaces the holder text a `kill -9` left, not appends to it."""
    from gmvh_core.io import _lock_file, held_by, writing

    data = tmp_path / "data"
    _lock_file(data).parent.mkdir(mode=0o700, exist_ok=True)
    _lock_file(data).write_text("`gmvh simulate --out a-long-folder-name` (process 1)")
    with writing(data, "gmvh ingest"):
        assert held_by(data) == f"`gmvh ingest` (process {os.getpid()})"


def test_an_npz_of_pickled_objects_or_another_kind_of_file_is_said_so(tmp_path: Path) -> None:
    """npz_problem words numpy's refusals as gmvh's (never "load it with allow_pickle")."""
    from gmvh_core.io import NPZ_ERRORS, npz_problem

    pickled = tmp_path / "objects.npz"
    np.savez(pickled, a=np.array([{"x": 1}], dtype=object))
    text = tmp_path / "text.npz"
    text.write_text("not an archive at all, just some text\n" * 4)
    said = []
    for path in (pickled, text):
        with pytest.raises(NPZ_ERRORS) as caught:
            with np.load(path, allow_pickle=False) as z:
                _ = {k: z[k] for k in z.files}
        said.append(npz_problem(caught.value))
    assert said == [
        "it holds pickled Python objects, which gmvh never loads: not a file gmvh wrote",
        "not an .npz file (corrupt, or another kind of file)",
    ]


@pytest.fixture
def clip_dir(tmp_path: Path) -> Path:
    """A data set `data` with one synthetic clip sand/c000 (8 frames at 10 fps, force 0-0.8 s)."""
    root = init_dataset(tmp_path / "data", "[materials]\n")
    return write_clip(root, _meta(), _frames(), _force()).path


def _edit_meta(clip: Path, **changes: object) -> Path:
    path = clip / "meta.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))
    return path


def test_frame_times_and_phase_frames_count_from_the_videos_start() -> None:
    """Frame i is at video_start_s + i / fps; a phase before the video starts at frame 0."""
    meta = _meta(video_start_s=0.25, phase_start_s=0.05, phase_end_s=0.6)
    assert float(meta.frame_time(3)) == pytest.approx(0.55)
    np.testing.assert_allclose(meta.frame_time(np.array([0, 1])), [0.25, 0.35])
    # phase 0.05..0.6 s: frames at 0.25..0.55 s are inside, i.e. 0..3 (0.65 s is past its end)
    assert meta.phase_frames() == (0, 4)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"roi_px": ["10", 10, 20, 20]}, r"roi_px must be \[x, y, w, h\] \(4 numbers\) or null"),
        ({"roi_px": [10, -1, 20, 20]}, "ROI 10,-1,20,20 is not inside the 64x48 frame"),
        ({"roi_px": [10, 10, 0, 20]}, "ROI 10,10,0,20 has no area"),
        ({"material_params": []}, "material_params must be a JSON object, not"),
        ({"seed": 1.5}, "seed must be an integer, not 1.5"),
        # (an int past a float's range was an OverflowError traceback from math.isfinite)
        ({"depth_m": 10**400}, "depth_m must be a finite number"),
        ({"fps": -(10**400)}, "fps must be a finite number"),
    ],
)
def test_a_hand_edited_meta_json_is_refused_naming_the_field(
    clip_dir: Path, changes: dict[str, object], message: str
) -> None:
    """load_clip names the bad meta.json field and the file."""
    path = _edit_meta(clip_dir, **changes)
    with pytest.raises(GmvhError, match=message) as err:
        load_clip(clip_dir)
    assert err.value.where == str(path)


def test_a_real_clips_meta_with_nulls_and_a_full_frame_roi_loads(clip_dir: Path) -> None:
    """seed and material_params may be null, and an ROI may span the whole frame."""
    _edit_meta(clip_dir, seed=None, material_params=None, roi_px=[0, 0, 64, 48], source="real")
    meta = load_clip(clip_dir).meta
    assert (meta.seed, meta.material_params, meta.roi_px) == (None, None, [0, 0, 64, 48])


def test_a_meta_json_unlike_its_video_is_named(clip_dir: Path) -> None:
    """More frames, or another frame rate, than the video's header says is refused."""
    _edit_meta(clip_dir, n_frames=9)
    with pytest.raises(GmvhError, match=r"video has 8 frames, meta.json says 9 \(truncated\?\)"):
        load_clip(clip_dir)
    path = _edit_meta(clip_dir, n_frames=8, fps=10.5)  # 5% off: the phase at the wrong frames
    with pytest.raises(GmvhError, match="says 10.5 fps, the video is 10 fps") as err:
        load_clip(clip_dir)
    assert err.value.where == str(path)


def test_a_clip_whose_force_csv_is_gone_is_named(clip_dir: Path) -> None:
    """meta.json says has_force: a missing force.csv is named when the clip is loaded."""
    (clip_dir / "force.csv").unlink()
    with pytest.raises(GmvhError, match=r"file not found \(meta.json says has_force\)") as err:
        load_clip(clip_dir, check_video=False)
    assert err.value.where == str(clip_dir / "force.csv")


def test_a_phase_outside_the_force_recording_is_refused() -> None:
    """resample refuses a span past the recording's ends by more than a microsecond."""
    force = _force()  # 0.0 .. 0.8 s
    assert force.resample(0.0, 0.8 + 5e-7, 3).shape == (3,)  # (within the microsecond)
    with pytest.raises(GmvhError, match=r"force covers 0.000..0.800 s, not the span 0.000..0.900"):
        force.resample(0.0, 0.9, 10)
    with pytest.raises(GmvhError, match="not the span -0.010..0.500"):
        force.resample(-0.01, 0.5, 10)


def test_force_csv_times_must_strictly_increase_a_repeated_time_too() -> None:
    """Two samples at one time are refused, naming the second's line."""
    with pytest.raises(GmvhError, match="not strictly increasing at row 3"):
        parse_force_csv("t_s,fx_n,fy_n\n0.1,1,2\n0.1,1,3\n0.2,1,2\n", "force.csv")


def test_a_force_csv_header_with_spaces_after_commas_is_read() -> None:
    """The header's cells are read stripped (a spreadsheet's `t_s, fx_n, fy_n`)."""
    got = parse_force_csv("t_s, fx_n, fy_n\n0,1,2\n0.5,3,4\n", "force.csv")
    np.testing.assert_array_equal(got.t_s, [0.0, 0.5])
    np.testing.assert_array_equal(got.resultant, [np.hypot(1, 2), 5.0])


def test_force_csv_keeps_times_to_the_microsecond(clip_dir: Path) -> None:
    """format_force_csv writes t_s with 6 decimals (TIME_SLACK_S is 1e-6)."""
    from gmvh_core.recording import format_force_csv

    t = np.array([0.0, 0.123456, 0.654321])
    text = format_force_csv(Force(t, np.ones(3), np.zeros(3)))
    assert text.splitlines()[1:] == ["0.000000,1,0", "0.123456,1,0", "0.654321,1,0"]


def _truth(f: int = 8, g: int = 3) -> dict[str, np.ndarray]:
    return {
        "frame_t_s": np.arange(f) / 10.0,
        "grain_xy": np.zeros((f, g, 2)),
        "grain_angle": np.zeros((f, g)),
        "grain_visible": np.ones((f, g), bool),
        "grain_vertices": np.zeros((g, 5, 2)),
        "grain_radius_px": np.ones(g),
        "probe_box_px": np.zeros((f, 4)),
    }


@pytest.mark.parametrize(
    ("truth", "message"),
    [
        (_truth(f=7), "7 frames of truth, but meta.json says the video has 8"),
        (
            {**_truth(), "grain_vertices": np.zeros((4, 5, 2))},
            r"grain_vertices has shape \(4, 5, 2\)",
        ),
        ({**_truth(), "grain_vertices": np.zeros((3, 5, 3))}, r"expected \(3, V, 2\)"),
    ],
)
def test_ground_truth_unlike_its_clip_is_refused_and_nothing_written(
    tmp_path: Path, truth: dict[str, np.ndarray], message: str
) -> None:
    """write_clip checks truth.npz's frames and vertex shape against meta.json before writing."""
    root = init_dataset(tmp_path / "data")
    with pytest.raises(GmvhError, match=message):
        write_clip(root, _meta(), _frames(), _force(), truth=truth)
    assert not (root / "sand" / "c000").exists()


def test_a_cut_truth_npz_is_named_in_one_line(tmp_path: Path) -> None:
    """load_truth names a truncated truth.npz (a cut zip) instead of a zipfile traceback."""
    root = init_dataset(tmp_path / "data")
    clip = write_clip(root, _meta(), _frames(), _force(), truth=_truth())
    assert sorted(clip.load_truth()) == sorted(_truth())
    data = clip.truth_path.read_bytes()
    clip.truth_path.write_bytes(data[: len(data) // 2])
    with pytest.raises(GmvhError, match="unreadable") as err:
        clip.load_truth()
    assert err.value.where == str(clip.truth_path)


def test_dataset_json_keeps_the_newest_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """record_run keeps the newest RUNS_KEPT entries of `runs`, dropping the oldest."""
    from gmvh_core import recording

    monkeypatch.setattr(recording, "RUNS_KEPT", 3)
    root = init_dataset(tmp_path / "data")
    for k in range(5):
        recording.record_run(root, {"made": k})
    info = json.loads((root / "dataset.json").read_text())
    assert [r["made"] for r in info["runs"]] == [2, 3, 4]
    assert info["format_version"] == 1


def test_init_dataset_never_replaces_a_catalog_that_is_there(tmp_path: Path) -> None:
    """A second simulate into a data set keeps the catalog its clips refer to."""
    root = init_dataset(tmp_path / "data", "[materials.sand]\n")
    init_dataset(root, "[materials.other]\n")
    assert (root / "catalog.toml").read_text() == "[materials.sand]\n"


def test_a_clips_identity_ignores_how_it_was_made_not_what_was_recorded(clip_dir: Path) -> None:
    """clip_identity is the same after only extra.timings_s/provenance change, not after fps."""
    from gmvh_core.recording import clip_identity

    before = clip_identity(clip_dir)
    meta = json.loads((clip_dir / "meta.json").read_text())
    extra = {**meta["extra"], "timings_s": {"sim": 12.5}, "provenance": {"git_commit": "abc"}}
    _edit_meta(clip_dir, extra=extra)
    assert clip_identity(clip_dir) == before
    _edit_meta(clip_dir, fps=12.0)
    assert clip_identity(clip_dir) != before


def test_an_unfinished_simulate_names_the_clips_still_to_go(clip_dir: Path) -> None:
    """unfinished_note: a mark whose clips are not all there says which; all there: None."""
    from gmvh_core.recording import unfinished_note

    root = clip_dir.parent.parent
    mark = root / ".unfinished.json"
    mark.write_text(json.dumps({"planned": 2, "to_simulate": 1, "clips": ["sand/c001"],
                                "planned_clips": ["sand/c000", "sand/c001"]}))  # fmt: skip
    note = unfinished_note(root)
    assert note is not None and "(1 of 2 planned clips to go, sand/c001)" in note
    mark.write_text(json.dumps({"planned": 1, "to_simulate": 1, "clips": ["sand/c000"],
                                "planned_clips": ["sand/c000"]}))  # fmt: skip
    assert unfinished_note(root) is None  # (c000 is there now)


def test_the_first_clip_of_a_source_is_found_or_none(clip_dir: Path) -> None:
    """first_clip_whose_source returns the meta.json whose source passes, else None."""
    from gmvh_core.recording import first_clip_whose_source

    root = clip_dir.parent.parent
    assert first_clip_whose_source(root, lambda s: s == "synthetic") == clip_dir / "meta.json"
    assert first_clip_whose_source(root, lambda s: s == "real") is None


@dataclass
class _Record:
    """A record as a run's JSON files hold them (its annotations are read as text)."""

    name: str
    rate: float
    tags: list[str] = field(default_factory=list)
    note: str | None = None


def test_check_fields_names_a_missing_unknown_or_mistyped_field(tmp_path: Path) -> None:
    """check_fields: required fields, defaults (a default_factory too), unknown keys, kinds."""
    from gmvh_core.fields import check_fields

    path = tmp_path / "rec.json"

    def check(d: dict[str, object], unknown_ok: bool = False) -> None:
        check_fields(_Record, d, path, "a record", "make it again", unknown_ok=unknown_ok)

    check({"name": "a", "rate": 1.0})  # tags and note have defaults
    check({"name": "a", "rate": 1.0, "extra": 1}, unknown_ok=True)
    bad: list[tuple[dict[str, object], str]] = [
        ({"rate": 1.0}, r"not a record \(no name\)"),
        ({"name": "a", "rate": 1.0, "extra": 1}, r"not a record \(unknown key extra\)"),
        ({"name": "a", "rate": True}, r"rate is not a float \(a hand edit\?\): make it again"),
        ({"name": "a", "rate": 1.0, "tags": ["x", 2]}, "tags is not a list"),
        ({"name": "a", "rate": 1.0, "note": 3}, "note is not a str | None"),
    ]
    for d, message in bad:
        with pytest.raises(GmvhError, match=message) as err:
            check(d)
        assert err.value.where == str(path)


@pytest.mark.parametrize(
    ("value", "kind", "ok"),
    [
        (None, "float | None", True),
        (None, "float", False),
        (True, "float", False),
        (False, "int", False),
        (float("nan"), "float", False),
        ({"a": [1.0, 2]}, "dict[str, list[float]]", True),
        ({"a": ["x"]}, "dict[str, list[float]]", False),
        ({"a": 1.0}, "dict[str, float]", True),
        ({"a": "1.0"}, "dict[str, float]", False),
        ([1, "2"], "list[int]", False),
        ([1, 2], "list[int]", True),
    ],
)
def test_of_kind_reads_annotations_as_json_kinds(value: object, kind: str, ok: bool) -> None:
    """of_kind: bool is no number, NaN no finite float, containers checked item by item."""
    from gmvh_core.fields import of_kind

    assert of_kind(value, kind) is ok


def test_null_is_read_as_nan_where_a_float_is_asked() -> None:
    """nan_for_null: null -> NaN for float (nested too), stays None for `float | None`."""
    from gmvh_core.fields import nan_for_null, nan_for_null_fields

    assert math.isnan(nan_for_null(None, "float"))
    assert nan_for_null(None, "float | None") is None
    got = nan_for_null({"a": [1.0, None]}, "dict[str, list[float]]")
    assert got["a"][0] == 1.0 and math.isnan(got["a"][1])
    rec = nan_for_null_fields(_Record, {"name": "a", "rate": None, "note": None, "x": None})
    assert math.isnan(rec["rate"]) and rec["note"] is None and rec["x"] is None


def test_a_scripts_str_paths_become_paths() -> None:
    """paths_as_given makes str values of Path fields Paths (an EstimateConfig from a script)."""
    from gmvh_core.analysis.estimate import EstimateConfig

    cfg = EstimateConfig(video="clip/video.mp4", force="force.csv")  # type: ignore[arg-type]
    assert (cfg.video, cfg.force) == (Path("clip/video.mp4"), Path("force.csv"))
    assert isinstance(cfg.video, Path) and isinstance(cfg.force, Path)
    assert cfg.cotracker_checkpoint is None  # (None stays None)


def _git(cwd: Path, *args: str) -> str:
    cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args]
    return subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True).stdout


def test_a_changed_tracked_file_anywhere_in_the_tree_makes_the_commit_dirty(
    tmp_path: Path,
) -> None:
    """git_commit adds +dirty for an uncommitted change to any tracked file, not code alone."""
    from gmvh_core.provenance import git_commit

    tree = tmp_path / "gmvh"
    (tree / "gmvh_core").mkdir(parents=True)
    (tree / "gmvh_core" / "a.py").write_text("x = 1\n")
    (tree / "constraints.txt").write_text("numpy==2.0\n")
    _git(tree, "init", "-q")
    _git(tree, "add", ".")
    _git(tree, "commit", "-qm", "one")
    sha = _git(tree, "rev-parse", "HEAD").strip()
    assert git_commit(tree) == sha
    (tree / "constraints.txt").write_text("numpy==2.1\n")
    assert git_commit(tree) == sha + "+dirty"


def _one_commit_tree(tmp_path: Path) -> tuple[Path, Path]:
    """A git tree of one commit holding gmvh_core/a.py ("x = 1"): (tree, that file)."""
    tree = tmp_path / "gmvh"
    (tree / "gmvh_core").mkdir(parents=True)
    code = tree / "gmvh_core" / "a.py"
    code.write_text("x = 1\n")
    _git(tree, "init", "-q")
    _git(tree, "add", ".")
    _git(tree, "commit", "-qm", "one")
    return tree, code


def test_the_diff_digest_tells_two_changed_trees_of_one_commit_apart(tmp_path: Path) -> None:
    """git_diff_digest is None on a clean tree and differs between two changes of one commit
    (a tracked file's edit, an untracked code file), the same again for the same change."""
    from gmvh_core.provenance import git_diff_digest

    tree, code = _one_commit_tree(tmp_path)
    assert git_diff_digest(tree) is None
    code.write_text("x = 2\n")
    two = git_diff_digest(tree)
    code.write_text("x = 3\n")
    three = git_diff_digest(tree)
    assert two is not None and three is not None and two != three
    code.write_text("x = 2\n")
    assert git_diff_digest(tree) == two
    (tree / "gmvh_core" / "new.py").write_text("y = 2\n")  # untracked code a run may import
    with_new = git_diff_digest(tree)
    assert with_new not in (None, two)
    (tree / "gmvh_core" / "new.py").write_text("y = 3\n")
    assert git_diff_digest(tree) not in (None, two, with_new)
    code.write_text("x = 1\n")
    (tree / "gmvh_core" / "new.py").unlink()
    assert git_diff_digest(tree) is None


def test_the_diff_digest_is_the_changes_own_not_the_users_git_settings(tmp_path: Path) -> None:
    """git_diff_digest reads the same with diff.noprefix set; an untracked code file with a
    name that is not UTF-8, or a link to a FIFO (not followed), gives a digest, not a hang or
    a traceback."""
    from gmvh_core.provenance import git_diff_digest

    tree, code = _one_commit_tree(tmp_path)
    code.write_text("x = 2\n")
    plain = git_diff_digest(tree)
    _git(tree, "config", "diff.noprefix", "true")
    _git(tree, "config", "diff.mnemonicPrefix", "true")
    assert git_diff_digest(tree) == plain is not None
    os.utime(code, (1, 1))  # (a new file time alone changes nothing)
    assert git_diff_digest(tree) == plain
    (tree / "gmvh_core").joinpath(os.fsdecode(b"caf\xe9.py")).write_text("y = 1\n")
    odd = git_diff_digest(tree)
    assert odd not in (None, plain)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    (tree / "gmvh_core" / "link").symlink_to(fifo)
    linked = git_diff_digest(tree)  # (a read of the FIFO would block here)
    assert linked not in (None, plain, odd)


def test_a_command_run_in_process_is_recorded_with_its_caller(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """provenance() records command_line's argv and the process's as called_by, then not."""
    import sys

    from gmvh_core.provenance import command_line, provenance

    monkeypatch.setattr(sys, "argv", ["gmvh", "demo"])
    with command_line(["gmvh", "track", "--data", "d"]):
        rec = provenance()
        assert rec["command"] == ["gmvh", "track", "--data", "d"]
        assert rec["called_by"] == ["gmvh", "demo"]
    after = provenance()
    assert after["command"] == ["gmvh", "demo"] and "called_by" not in after
    assert {"git_commit", "packages", "platform"} <= set(after)


def test_a_stage_run_in_a_child_process_is_recorded_as_its_study_ran_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A QA sweep: `gmvh demo`'s side-by-side stages (evaluate, embed, analyze, each in a
    child `python -m workbench.cli`) recorded `[".../workbench/cli.py", "evaluate", ...]` and
    no `called_by`, and that command, at the machine's thread count, did not give back their
    numbers (one torch thread each moves the last bits). They record the line that does."""
    import sys

    from gmvh_core.provenance import CALLED_ENV, provenance, stage_env

    monkeypatch.setattr(sys, "argv", ["gmvh", "demo", "--out", "D"])
    env = stage_env(["gmvh", "evaluate", "D/run"], 1)
    monkeypatch.setattr(sys, "argv", ["/x/workbench/cli.py", "evaluate", "D/run"])  # the child
    monkeypatch.setenv(CALLED_ENV, env[CALLED_ENV])
    rec = provenance()
    assert rec["command"] == ["env", "OMP_NUM_THREADS=1", "MKL_NUM_THREADS=1", "gmvh",
                              "evaluate", "D/run"]  # fmt: skip
    assert rec["called_by"] == ["gmvh", "demo", "--out", "D"]
    for bad in ("not json", "[1, 2]", '{"a": 1}'):  # (a stray variable: the process's own)
        monkeypatch.setenv(CALLED_ENV, bad)
        rec = provenance()
        assert rec["command"] == ["/x/workbench/cli.py", "evaluate", "D/run"]
        assert "called_by" not in rec


def test_a_reports_code_label_says_the_version_and_its_commit() -> None:
    """code_label names the version always, and the commit where it is known."""
    from gmvh_core.provenance import code_label

    assert code_label("unknown", "0.1.0") == "gmvh 0.1.0 (commit unknown)"
    assert code_label("abc123+dirty", "0.1.0") == "gmvh 0.1.0 at commit `abc123+dirty`"


def test_package_versions_say_which_are_not_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    """package_versions lists python and every package, "not installed" for one missing."""
    import platform
    from importlib.metadata import version

    from gmvh_core import provenance

    # the executors' engine too (runs made with --executor ray did not name it)
    assert provenance.package_versions()["ray"] == version("ray")
    monkeypatch.setattr(provenance, "_PACKAGES", ("numpy", "gmvh-no-such-package"))
    got = provenance.package_versions()
    assert got == {"python": platform.python_version(), "numpy": np.__version__,
                   "gmvh-no-such-package": "not installed"}  # fmt: skip


def test_output_around_looks_at_the_folder_itself_only_when_asked(tmp_path: Path) -> None:
    """output_around(itself=True) counts the folder's own marker; by default only those above."""
    from gmvh_core.io import output_around

    run = tmp_path / "run"
    run.mkdir()
    (run / "split.json").write_text("{}")
    assert output_around(run) is None
    assert output_around(run, itself=True) == (run, "split.json", "a training run")
    assert output_around(run / "figures") == (run, "split.json", "a training run")


def test_an_integer_past_a_floats_range_is_no_finite_number() -> None:
    """of_kind (every check_fields reader: calibration.json, inputs.json, history.json) took
    10**400 to math.isfinite, which raised OverflowError; it is no float now, finite or not."""
    from gmvh_core.fields import finite_number, of_kind

    assert not finite_number(10**400) and not of_kind(10**400, "float")
    assert not of_kind(10**400, "float", finite=False) and not of_kind(
        [1.0, 10**400], "list[float]"
    )
    assert finite_number(10**300) and of_kind(3, "float") and not of_kind(True, "float")
    assert of_kind(math.inf, "float", finite=False) and not of_kind(math.inf, "float")


def test_a_huge_value_in_meta_json_is_named_in_one_short_line(clip_dir: Path) -> None:
    """The 401 digits of 10**400 were echoed whole in the error; the value is cut (io.short)."""
    _edit_meta(clip_dir, depth_m=10**400)
    with pytest.raises(GmvhError, match=r"depth_m must be a finite number, not 1000") as err:
        load_clip(clip_dir)
    assert "... (401 characters)" in str(err.value) and len(str(err.value)) < 400
