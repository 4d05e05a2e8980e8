"""Contracts of the flag parsers (gmvh_core/args.py), the `gmvh` entry point (workbench/cli.py)
and a study's report, command line and publication (gmvh_core/report.py), checked on small
hand-made inputs: a study folder is written here in a few files, not simulated."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest

from gmvh_core.args import (
    finite_float,
    int_at_least,
    latent_sizes,
    parse_ints,
    port,
    seed,
)
from gmvh_core.errors import GmvhError
from gmvh_core.presets import get_preset
from gmvh_core.report import STUDY_STAGES, publish_study, study_command, write_report
from workbench import cli

# ---------------------------------------------------------------------------- flag parsers


def test_integer_lists_refuse_extra_values_and_infinities_naming_the_text() -> None:
    """parse_ints: exactly n integers; inf is refused like any non-integer, and the error
    quotes what was given."""
    with pytest.raises(GmvhError, match=r"--grid R,N must be 2 integers .*'11,12,13'"):
        parse_ints("11,12,13", 2, "--grid R,N")
    for text in ("inf,2", "2,-inf", "nan,1"):
        with pytest.raises(GmvhError, match="--grid R,N must be 2 integers"):
            parse_ints(text, 2, "--grid R,N")


def test_bounds_are_inclusive() -> None:
    """A flag's lowest allowed value, a seed's and a port's highest, are accepted."""
    assert int_at_least(3)("3") == 3
    assert finite_float(low=0.0)("0") == 0.0
    assert seed("0") == 0 and seed(str(2**31 - 1)) == 2147483647
    assert port("0") == 0 and port("65535") == 65535
    for parse, text in ((int_at_least(3), "2"), (seed, str(2**31)), (port, "65536"),
                        (finite_float(positive=True), "0")):  # fmt: skip
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)


def test_a_number_flag_refuses_infinity_and_says_why() -> None:
    """finite_float without a bound still refuses inf and nan; a word is 'not a number'."""
    for text in ("inf", "-inf", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match="must be a finite number"):
            finite_float()(text)
    with pytest.raises(argparse.ArgumentTypeError, match="'x' is not a number"):
        finite_float()("x")
    for text in ("1_000", "\uff11"):  # (Python's float takes digit groups and other digits)
        with pytest.raises(argparse.ArgumentTypeError, match="is not a number"):
            finite_float()(text)
    assert finite_float()(" -2.5e-3 ") == -0.0025


def test_latent_sizes_and_integer_flags_have_an_upper_bound() -> None:
    """--sweep 1000000 was killed for memory (3.2 GB of one latent's weights)."""
    from gmvh_core.args import MAX_WIDTH, latent_sizes

    assert latent_sizes(f"2,{MAX_WIDTH}") == [2, MAX_WIDTH]
    with pytest.raises(argparse.ArgumentTypeError, match="at most 1024, not '4,1000000'"):
        latent_sizes("4,1000000")
    assert int_at_least(1, 10)("10") == 10
    with pytest.raises(argparse.ArgumentTypeError, match="must be <= 10, not 11"):
        int_at_least(1, 10)("11")


def test_decimal_reads_plain_ascii_numbers_only() -> None:
    """io.decimal, the reader of every number in a user's CSV: what a spreadsheet or logger
    writes, nan and inf for the finiteness checks to name, and nothing else float takes."""
    from gmvh_core.io import decimal

    for text, value in (("1", 1.0), ("-0.5", -0.5), (".5", 0.5), ("5.", 5.0), ("+2E3", 2000.0),
                        (" 3 ", 3.0)):  # fmt: skip
        assert decimal(text) == value
    assert math.isnan(decimal("NaN")) and decimal("-Infinity") == -math.inf
    for text in ("0_05", "\uff11.\uff15", "0x10", "1e", "--1", "", "e5", "1.2.3", "1,5"):
        with pytest.raises(ValueError):
            decimal(text)


def test_a_number_flag_may_have_an_open_upper_bound() -> None:
    """`below`: under it, not at it (--friction-jitter: a friction factor 1 - J above 0)."""
    assert finite_float(low=0, below=1)("0.99") == 0.99
    with pytest.raises(argparse.ArgumentTypeError, match="must be under 1, not 1"):
        finite_float(low=0, below=1)("1")


def test_a_word_for_an_integer_flag_is_named_as_not_an_integer(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`--seed x`: argparse's line says the value is not an integer."""
    with pytest.raises(SystemExit):
        cli.main(["physics", "--seed", "x"])
    assert "argument --seed: 'x' is not an integer" in capsys.readouterr().err


def test_an_empty_sweep_is_no_sweep() -> None:
    """latent_sizes: '' (and empty items) give none, as the --sweep help says."""
    assert latent_sizes("") == []
    assert latent_sizes("2,,8,") == [2, 8]
    args = cli.build_parser().parse_args(["evaluate", "r", "--sweep", ""])
    assert args.sweep == []


# ---------------------------------------------------------------------------- entry point


def _stand_in(monkeypatch: pytest.MonkeyPatch, func: Any) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--verbose", action="store_true")
    parser.set_defaults(func=func, command="stand-in")
    monkeypatch.setattr(cli, "build_parser", lambda: parser)


def test_a_refused_path_is_one_line_and_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """An OSError becomes `gmvh: error: FILE: reason` (no errno, no traceback), exit 2."""

    def refused(args: argparse.Namespace) -> int:
        raise PermissionError(13, "Permission denied", "/srv/out/run")

    _stand_in(monkeypatch, refused)
    assert cli.main([]) == 2
    assert capsys.readouterr().err == "gmvh: error: /srv/out/run: Permission denied\n"


def test_ffmpeg_errors_are_one_line_and_other_errors_are_not_hidden(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """PyAV's own errors: one line with (FFmpeg), exit 2; a bug's error is raised as it is."""
    import av

    def bad_video(args: argparse.Namespace) -> int:
        raise av.error.InvalidDataError(1094995529, "Invalid data found", "clip.mp4")

    _stand_in(monkeypatch, bad_video)
    assert cli.main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gmvh: error: clip.mp4: ") and err.endswith("(FFmpeg)\n")

    def bug(args: argparse.Namespace) -> int:
        raise ZeroDivisionError("a bug")

    _stand_in(monkeypatch, bug)
    with pytest.raises(ZeroDivisionError):
        cli.main([])


def test_the_ingest_hint_is_for_unknown_flags_only(capsys: pytest.CaptureFixture[str]) -> None:
    """`--row=2` alone gets the way to `gmvh ingest`; ingest's own bad --row does not."""
    with pytest.raises(SystemExit):
        cli.main(["estimate", "r", "--video", "v.mp4", "--row=2"])
    assert "is read by `gmvh ingest`" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["ingest", "--video", "v", "--material", "m", "--out", "d", "--row", "-1"])
    err = capsys.readouterr().err
    assert "argument --row: must be >= 0, not -1" in err and "gmvh ingest`" not in err


def test_gmvh_info_lines_show_without_verbose(monkeypatch: pytest.MonkeyPatch) -> None:
    """gmvh's own lines from INFO on: a command without -v sets its loggers to INFO."""
    ours = [logging.getLogger(n) for n in ("gmvh_core", "workbench")]
    before = [lg.level for lg in ours]
    _stand_in(monkeypatch, lambda args: 0)
    try:
        for lg in ours:
            lg.setLevel(logging.NOTSET)
        assert cli.main([]) == 0
        assert [lg.level for lg in ours] == [logging.INFO, logging.INFO]
    finally:
        for lg, level in zip(ours, before, strict=True):
            lg.setLevel(level)


# ---------------------------------------------------------------------------- study command


def test_command_spells_out_how_the_study_ran() -> None:
    """--workers and --executor that differ from the preset's are in the command line."""
    cfg = {**asdict(get_preset("tiny")), "workers": 5, "executor": "ray"}
    text = study_command({"preset": "tiny", "config": cfg}, Path("s"))
    assert text == "gmvh reproduce --preset tiny --workers 5 --executor ray --out s"


def test_command_of_a_preset_no_longer_known_spells_every_setting() -> None:
    """A study of a preset this gmvh lacks: every recorded setting is given, no traceback."""
    cfg = {"clips": 7, "seed": 0, "workers": 2, "executor": "process", "sim_frames": 30,
           "baselines": False}  # fmt: skip
    text = study_command({"preset": "gone", "config": cfg}, Path("s"))
    assert text == ("gmvh reproduce --preset gone --clips 7 --seed 0 --workers 2 --executor "
                    "process --frames 30 --skip-baselines --out s")  # fmt: skip


def test_command_of_a_study_that_recorded_no_baselines_setting_does_not_skip_them() -> None:
    """Only `baselines: false` is --skip-baselines (an older pipeline.json has no key)."""
    cfg = asdict(get_preset("tiny"))
    del cfg["baselines"]
    assert "--skip-baselines" not in study_command({"preset": "tiny", "config": cfg}, Path("s"))


# ---------------------------------------------------------------------------- publish

EXPORT_REPORT = (
    "# export\n\n- `workbench.rrd`: the recording: open it with `rerun workbench.rrd` (a viewer "
    "of the same version)\n"
)


def _state() -> dict[str, Any]:
    stage = {"seconds_total": 12.5, "seconds_last": 2.0, "runs": 3, "interrupted_runs": 1,
             "commit": "abc1234", "last_run": "finished",
             "history": [{"commit": "abc1234", "gmvh": "0.1.0", "seconds": 12.5,
                          "run": "finished"}]}  # fmt: skip
    return {"preset": "tiny", "config": json.loads(json.dumps(asdict(get_preset("tiny")))),
            "stages": {name: dict(stage) for name in STUDY_STAGES}}  # fmt: skip


def _study(root: Path, state: dict[str, Any] | None = None) -> Path:
    """A finished study's files, as few as publish reads, and its REPORT.md."""
    out = root / "study"
    for folder in ("run/figures", "run/checkpoints", "export"):
        (out / folder).mkdir(parents=True)
    (out / "run" / "metrics.json").write_text('{"main": {"test_mse": 0.25, "unseen_mse": 0.5}}')
    config = {"data": str(out / "data"), "tracks": str(out / "tracks"),
              "cache_dir": str(out / "cache"), "lr": 0.001}  # fmt: skip
    (out / "run" / "config.json").write_text(json.dumps(config))
    (out / "run" / "figures" / "latent.png").write_bytes(b"\x89PNG one")
    (out / "run" / "checkpoints" / "best.pt").write_bytes(b"weights")
    (out / "export" / "report.md").write_text(EXPORT_REPORT)
    state = state or _state()
    write_report(out, state)
    (out / "pipeline.json").write_text(json.dumps(state))
    return out


def test_published_readme_lists_copies_missing_files_and_stage_columns(tmp_path: Path) -> None:
    """README.md: each stage's commits, seconds, runs and interrupted runs in their columns,
    each copy as study path -> published path, and the files the run did not write."""
    dest = publish_study(_study(tmp_path), tmp_path / "pub")
    readme = (dest / "README.md").read_text()
    for name in STUDY_STAGES:
        assert f"| {name} | `abc1234` 12.5 s | 12.5 | 3 | 1 |" in readme
    assert "- `run/metrics.json` -> `metrics.json`" in readme
    assert "- `run/figures/latent.png` -> `figures/latent.png`" in readme
    missing = readme.split("Not written by this run: ", 1)[1]
    assert "`estimates.json`" in missing and "`run/properties.json`" in missing
    assert "`run/metrics.json`" not in missing
    assert (dest / "figures" / "latent.png").read_bytes() == b"\x89PNG one"


def test_a_file_written_after_the_report_is_named(tmp_path: Path) -> None:
    """A figure or estimates.json that appeared after REPORT.md (not in its record) makes
    the report stale, as a changed one does; past three, the rest are counted."""
    out = _study(tmp_path)
    (out / "run" / "figures" / "new.png").write_bytes(b"\x89PNG two")
    with pytest.raises(GmvhError, match="older than run/figures/new.png "):
        publish_study(out, tmp_path / "pub")
    for name in ("estimates.json", "run/split.json", "run/axis_pairs.json"):
        (out / name).write_text("{}")
    with pytest.raises(GmvhError) as err:
        publish_study(out, tmp_path / "pub")
    assert err.value.where == str(out / "REPORT.md")
    assert (
        "older than estimates.json, run/axis_pairs.json, run/split.json (+1 more) (written "
        "or changed after it: a command ran on the study, or the file was edited)" in str(err.value)
    )
    assert not (tmp_path / "pub").exists()


def test_a_moved_studys_cache_folder_does_not_make_its_report_stale(tmp_path: Path) -> None:
    """run/config.json's cache_dir, repointed with data and tracks when the study moves, is
    not a change of what the report describes; its settings are."""
    out = _study(tmp_path)
    config = out / "run" / "config.json"
    cfg = json.loads(config.read_text())
    config.write_text(json.dumps({**cfg, "cache_dir": "/elsewhere/cache"}))
    publish_study(out, tmp_path / "pub")
    config.write_text(json.dumps({**cfg, "lr": 0.01}))
    with pytest.raises(GmvhError, match="older than run/config.json"):
        publish_study(out, tmp_path / "pub2")


def test_an_old_report_is_stale_only_where_a_file_is_newer(tmp_path: Path) -> None:
    """A REPORT.md without its sources line: the times decide, files older than it pass."""
    out = _study(tmp_path)
    report = out / "REPORT.md"
    report.write_text("\n".join(report.read_text().splitlines()[:-1]) + "\n")
    now = report.stat().st_mtime
    for f in out.rglob("*"):
        if f.is_file() and f != report:
            os.utime(f, (now - 60, now - 60))
    publish_study(out, tmp_path / "pub")
    os.utime(out / "run" / "metrics.json", (now + 60, now + 60))
    with pytest.raises(GmvhError, match="older than run/metrics.json "):
        publish_study(out, tmp_path / "pub2")


def test_a_stage_only_interrupted_is_unfinished(tmp_path: Path) -> None:
    """A stage with runs 0 (interrupted before it ever finished) is named as unfinished."""
    state = _state()
    state["stages"]["estimate"] = {"seconds_total": 4.0, "runs": 0, "interrupted_runs": 1}
    out = _study(tmp_path, state)
    with pytest.raises(GmvhError, match=r"stages not finished \(or failed last\): estimate;"):
        publish_study(out, tmp_path / "pub")
    assert not (tmp_path / "pub").exists()


def test_a_stage_record_that_is_not_an_object_is_named(tmp_path: Path) -> None:
    """pipeline.json whose stage is a number: 'not a gmvh pipeline record', no traceback."""
    out = _study(tmp_path)
    state = _state()
    state["stages"]["train"] = 1
    (out / "pipeline.json").write_text(json.dumps(state))
    with pytest.raises(GmvhError, match="not a gmvh pipeline record") as err:
        publish_study(out, tmp_path / "pub")
    assert err.value.where == str(out / "pipeline.json")


def test_publish_into_a_dangling_symlink_is_refused_and_left(tmp_path: Path) -> None:
    """A dest that is a symlink to nothing is named as such, and stays a symlink."""
    out = _study(tmp_path)
    dest = tmp_path / "link"
    dest.symlink_to(tmp_path / "nowhere")
    with pytest.raises(GmvhError, match="a symlink to a place that is not there"):
        publish_study(out, dest)
    assert dest.is_symlink() and not (tmp_path / "nowhere").exists()


def test_publish_into_another_study_is_refused(tmp_path: Path) -> None:
    """A dest under another study (or a published one: both hold pipeline.json)."""
    out = _study(tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    (other / "pipeline.json").write_text("{}")
    with pytest.raises(GmvhError, match=f"lies inside {other}, a study or a published one"):
        publish_study(out, other / "pub")
    assert sorted(p.name for p in other.iterdir()) == ["pipeline.json"]


def test_publish_into_a_run_data_set_or_tracks_folder_is_refused(tmp_path: Path) -> None:
    """It published into a run, a data set (one of its clips) or a tracks folder, whose next
    command skipped or mixed the folder (found by a QA sweep); a damaged pipeline record, or
    a study another command is writing, is refused too."""
    import json

    from gmvh_core.io import writing

    out = _study(tmp_path)
    for name, marker, kind in (("run", "split.json", "a training run"),
                               ("data", "dataset.json", "a data set"),
                               ("tracks", "tracking.json", "a tracks folder")):  # fmt: skip
        folder = tmp_path / f"theirs_{name}"
        (folder / "m" / "c000").mkdir(parents=True)
        (folder / marker).write_text("{}")
        for dest in (folder / "pub", folder / "m" / "c000" / "pub"):
            with pytest.raises(GmvhError, match=f"lies inside {folder}, {kind} \\({marker}\\)"):
                publish_study(out, dest)
            assert not dest.exists()
    with writing(out, "gmvh reproduce"):
        with pytest.raises(
            GmvhError, match=r"`gmvh reproduce` \(process \d+\) is writing this study now"
        ):
            publish_study(out, tmp_path / "pub")
    state = json.loads((out / "pipeline.json").read_text())
    stage = next(iter(state["stages"]))
    for key, bad in (("runs", "x"), ("history", 5), ("seconds_total", True)):
        edited = json.loads(json.dumps(state))
        edited["stages"][stage][key] = bad
        (out / "pipeline.json").write_text(json.dumps(edited))
        with pytest.raises(GmvhError, match=f"stages.{stage}.{key} is "):
            publish_study(out, tmp_path / "pub")
    assert not (tmp_path / "pub").exists()


def test_a_failed_publish_leaves_no_folder_it_made(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A publish into x/y/pub that failed (a full disk) left x/y (found by a QA sweep)."""
    import gmvh_core.report as R

    out = _study(tmp_path)

    def full(*_: object, **__: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(R.shutil, "copy2", full)
    with pytest.raises(OSError, match="No space left"):
        publish_study(out, tmp_path / "x" / "y" / "pub")
    assert not (tmp_path / "x").exists()


def test_publish_names_a_run_folder_as_a_training_run(tmp_path: Path) -> None:
    """`gmvh publish RUN`: a run folder (config.json, no pipeline.json) is called that."""
    out = _study(tmp_path)
    with pytest.raises(GmvhError, match="a training run, not a study"):
        publish_study(out / "run", tmp_path / "pub")
    with pytest.raises(GmvhError, match="a folder, not a study"):
        publish_study(out / "export", tmp_path / "pub")


def test_a_copied_study_with_new_file_times_still_publishes(tmp_path: Path) -> None:
    """REPORT.md records its sources by content: files given later times (`cp -r`) pass."""
    out = _study(tmp_path)
    last = (out / "REPORT.md").read_text().splitlines()[-1]
    assert last.startswith("<!-- gmvh report sources: {") and '"run/metrics.json": "' in last
    later = (out / "REPORT.md").stat().st_mtime + 60
    for f in out.rglob("*"):
        if f.is_file() and f.name != "REPORT.md":
            os.utime(f, (later, later))
    assert (publish_study(out, tmp_path / "pub") / "metrics.json").is_file()


def test_a_file_the_report_describes_removed_since_makes_it_stale(tmp_path: Path) -> None:
    """A recorded source removed after REPORT.md was written (its numbers would go out without
    their file) is refused and named; a removed checkpoint (not published) is not."""
    out = _study(tmp_path)
    (out / "run" / "checkpoints" / "best.pt").unlink()
    publish_study(out, tmp_path / "pub")
    (out / "run" / "metrics.json").unlink()
    with pytest.raises(GmvhError) as err:
        publish_study(out, tmp_path / "pub2")
    assert err.value.where == str(out / "REPORT.md")
    assert "describes run/metrics.json, removed since it was written" in str(err.value)
    assert not (tmp_path / "pub2").exists()


def test_publish_of_the_current_folder_names_the_study_in_its_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gmvh publish . DEST` from inside the study: the README's reproduce command names the
    study's folder as --out, not an empty name."""
    out = _study(tmp_path)
    monkeypatch.chdir(out)
    dest = publish_study(Path("."), tmp_path / "pub")
    readme = (dest / "README.md").read_text()
    assert "gmvh reproduce --preset tiny --out study\n" in readme


def test_a_study_published_through_a_symlink_keeps_the_links_name(tmp_path: Path) -> None:
    """The README's reproduce command names the folder as the user gave it (a symlink's own
    name), not the place the link points to."""
    out = _study(tmp_path)
    (tmp_path / "mystudy").symlink_to(out)
    dest = publish_study(tmp_path / "mystudy", tmp_path / "pub")
    assert "gmvh reproduce --preset tiny --out mystudy\n" in (dest / "README.md").read_text()


def test_two_changed_trees_of_one_commit_are_two_codes_in_the_stage_table() -> None:
    """stage_commits: runs of one commit with other uncommitted changes (git_diff) are listed
    apart, each with its seconds; code_label names the changes beside the commit."""
    from gmvh_core.provenance import code_label
    from gmvh_core.report import stage_commits

    stage = {"history": [
        {"commit": "abc+dirty", "git_diff": "sha256:1111", "seconds": 10.0},
        {"commit": "abc+dirty", "git_diff": "sha256:2222", "seconds": 5.0},
        {"commit": "abc+dirty", "git_diff": "sha256:1111", "seconds": 2.5},
    ]}  # fmt: skip
    assert stage_commits(stage) == (
        "`abc+dirty` (changes `sha256:1111`) 12.5 s, `abc+dirty` (changes `sha256:2222`) 5.0 s"
    )
    assert code_label("abc+dirty", "0.1.0", "sha256:1111") == (
        "gmvh 0.1.0 at commit `abc+dirty` (changes `sha256:1111`)"
    )
    assert code_label("abc", "0.1.0") == "gmvh 0.1.0 at commit `abc`"
