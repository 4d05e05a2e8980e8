"""Atomic writes, the task runner and the benchmark recorder."""

from __future__ import annotations

import errno
import json
import math
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.bench import BEGIN, END, cpu_description, record
from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    atomic_dir,
    atomic_write_json,
    check_out_file,
    check_out_folder,
    number,
    read_json,
)
from gmvh_core.parallel import map_tasks


def _square(x: int) -> int:
    return x * x


def _fail_first(task: tuple[int, str]) -> int:
    """Task 0 fails at once; the others take a second and leave a marker file."""
    import time

    i, folder = task
    if i == 0:
        raise GmvhError(f"{folder}/clip{i}", "the simulation blew up")
    time.sleep(1.0)
    (Path(folder) / f"done{i}").touch()
    return i


def test_atomic_dir_failure_keeps_old(tmp_path: Path) -> None:
    final = tmp_path / "run"
    with atomic_dir(final) as d:
        (d / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(final) as d:
        (d / "a.txt").write_text("new")
        raise RuntimeError("crash")
    assert (final / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_a_place_that_takes_no_folder_is_named_as_the_users_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gmvh publish STUDY /proc/pub` said `/proc/.pub._npi7i7j.partial: No such file or
    directory` (found by a QA sweep): the error names the folder asked for."""
    import tempfile

    def refused(*_: object, dir: str = "", **__: object) -> str:
        raise FileNotFoundError(2, "No such file or directory", f"{dir}/.pub.x.partial")

    monkeypatch.setattr(tempfile, "mkdtemp", refused)
    with pytest.raises(FileNotFoundError) as err, atomic_dir(tmp_path / "pub"):
        pass
    assert err.value.filename == str(tmp_path / "pub")


def test_an_atomic_group_writes_all_its_files_or_none(tmp_path: Path) -> None:
    """Files written in one group appear when it ends, together; a failure part way (a full
    disk on the second file) or a Ctrl-C leaves the earlier files and no temporary one."""
    from gmvh_core.io import atomic_group, atomic_write_text

    a, b = tmp_path / "a.csv", tmp_path / "b.json"
    a.write_text("old a")
    with pytest.raises(KeyboardInterrupt), atomic_group():
        atomic_write_text(a, "new a")
        assert a.read_text() == "old a"  # (held back until the group ends)
        atomic_write_text(b, "new b")
        raise KeyboardInterrupt
    assert a.read_text() == "old a" and not b.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]
    with atomic_group():
        atomic_write_text(a, "first")
        with atomic_group():  # (the inner group is the outer one's)
            atomic_write_text(b, "new b")
        assert not b.exists()
        atomic_write_text(a, "new a")  # (the last write of a path wins)
    assert (a.read_text(), b.read_text()) == ("new a", "new b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.json"]
    atomic_write_text(a, "alone")  # (outside a group: at once)
    assert a.read_text() == "alone"


def test_read_json_errors(tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="not found"):
        read_json(tmp_path / "x.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(GmvhError, match="not valid JSON"):
        read_json(tmp_path / "bad.json")
    atomic_write_json(tmp_path / "ok.json", {"a": 1})
    assert read_json(tmp_path / "ok.json") == {"a": 1}


def test_out_folder_guard(tmp_path: Path) -> None:
    data, tracks = tmp_path / "data", tmp_path / "tracks"
    data.mkdir()
    (data / "dataset.json").write_text("{}")
    tracks.mkdir()
    (tracks / "tracking.json").write_text("{}")
    for out in (data, data / "sub", tmp_path):  # the input, inside it, around it
        with pytest.raises(GmvhError, match="apart from the input"):
            check_out_folder(out, "tracking.json", [data])
    with pytest.raises(GmvhError, match=r"holds a data set \(dataset.json\)"):
        check_out_folder(data, "split.json")
    with pytest.raises(GmvhError, match="holds a tracks folder"):
        check_out_folder(tracks, "dataset.json")
    check_out_folder(tracks, "tracking.json", [data])  # its own kind: a resumed run
    check_out_folder(tmp_path / "new", "split.json", [data, tracks])
    (tmp_path / "f").write_text("x")
    with pytest.raises(GmvhError, match="not a folder"):
        check_out_folder(tmp_path / "f", "split.json")
    with pytest.raises(GmvhError, match="lies inside the tracks folder"):  # (train --out)
        check_out_folder(tracks / "run", "split.json", [data])
    # a folder of the user's own files takes no output mixed in (hidden files do not count)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / ".hidden").write_text("x")
    check_out_folder(mine, "split.json")
    (mine / "a.txt").write_text("keep")
    with pytest.raises(GmvhError, match=r"holds other files \(a.txt\) and no split.json"):
        check_out_folder(mine, "split.json")
    check_out_folder(mine, "split.json", own=["a.txt"])  # (what a run stopped early left)
    (mine / "split.json").write_text("{}")
    check_out_folder(mine, "split.json")  # its own kind, with more in it


def test_folder_markers_are_the_files_the_commands_write() -> None:
    from gmvh_core.io import FOLDER_MARKERS
    from gmvh_core.learn.train import SPLIT_NAME
    from gmvh_core.recording import DATASET_NAME
    from gmvh_core.tracking.dataset import CONFIG_NAME

    assert set(FOLDER_MARKERS) == {DATASET_NAME, CONFIG_NAME, SPLIT_NAME}


def test_out_file_guard(tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="is a folder"):
        check_out_file(tmp_path)
    (tmp_path / "f").write_text("x")
    with pytest.raises(GmvhError, match="is a file, not a folder"):
        check_out_file(tmp_path / "f" / "g" / "out.json")
    with pytest.raises(GmvhError, match="is a folder"):  # before any temporary file is made
        atomic_write_json(tmp_path, {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]
    check_out_file(tmp_path / "new" / "out.json")


@pytest.mark.parametrize("workers", [1, 2])
def test_map_tasks_order(workers: int) -> None:
    seen: list[int] = []
    out = map_tasks(_square, list(range(7)), workers=workers, on_result=lambda t, r: seen.append(t))
    assert out == [i * i for i in range(7)]
    assert sorted(seen) == list(range(7))


def _share(_: int) -> int:
    from gmvh_core.parallel import cpu_share

    return cpu_share()


def test_each_worker_knows_its_share_of_the_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from gmvh_core.parallel import SHARE_ENV, cpu_share

    monkeypatch.delenv(SHARE_ENV, raising=False)
    cores = len(os.sched_getaffinity(0))
    assert cpu_share() == cores
    assert map_tasks(_share, [0, 1], workers=1) == [cores, cores]  # in this process: all
    assert map_tasks(_share, [0, 1, 2], workers=2) == [max(1, cores // 2)] * 3
    assert map_tasks(_share, [0, 1], workers=4 * cores) == [max(1, cores // 2)] * 2  # 2 used
    monkeypatch.setenv(SHARE_ENV, "not a number")
    assert cpu_share() == cores


def test_a_containers_cpu_quota_caps_the_share(tmp_path: Path) -> None:
    """docker --cpus=2 on a 16-core host: the affinity mask says 16, the quota 2."""
    from gmvh_core.parallel import _cgroup_cpus

    assert _cgroup_cpus(str(tmp_path)) is None  # (no cgroup files)
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert _cgroup_cpus(str(tmp_path)) is None
    (tmp_path / "cpu.max").write_text("250000 100000\n")
    assert _cgroup_cpus(str(tmp_path)) == 3  # 2.5 CPUs: rounded up
    (tmp_path / "cpu.max").unlink()
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("200000\n")
    (tmp_path / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert _cgroup_cpus(str(tmp_path)) == 2
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")
    assert _cgroup_cpus(str(tmp_path)) is None


def test_gmvh_error_survives_pickling() -> None:
    import pickle

    err = pickle.loads(pickle.dumps(GmvhError("/data/c1", "boom")))  # noqa: S301 (our own bytes)
    assert (err.where, err.problem, str(err)) == ("/data/c1", "boom", "/data/c1: boom")


def test_a_failed_task_in_a_worker_names_itself_and_stops_the_queue(tmp_path: Path) -> None:
    tasks = [(i, str(tmp_path)) for i in range(12)]
    with pytest.raises(GmvhError, match="clip0: the simulation blew up"):
        map_tasks(_fail_first, tasks, workers=2)
    # the queue was cancelled: at most the tasks already handed to the 2 workers ran (12 before)
    assert len(list(tmp_path.glob("done*"))) <= 6


def test_map_tasks_unknown_executor() -> None:
    with pytest.raises(GmvhError, match="unknown executor"):
        map_tasks(_square, [1], executor="mpi")


def test_record_updates_results_and_readme(tmp_path: Path) -> None:
    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    readme.write_text(f"# x\n\n{BEGIN}\nold\n{END}\nafter\n")
    record(
        "sim",
        "gmvh bench sim",
        {"s_per_clip": 1.23456},
        {"s_per_clip": "<= 5"},
        results=results,
        readme=readme,
    )
    record("track", "gmvh bench track", {"ratio": 2.0}, results=results, readme=readme)
    data = json.loads(results.read_text())
    assert data["sim"]["numbers"]["s_per_clip"] == 1.2346 and "track" in data
    machine = data["sim"]["machine"]  # where it ran, and with which versions
    assert machine["cpus"] >= 1 and machine["platform"] and "torch" in machine["packages"]
    text = readme.read_text()
    assert "| sim | s_per_clip | 1.2346 | <= 5 | `gmvh bench sim` |" in text
    assert "old" not in text and text.endswith("after\n")


def test_bench_records_where_asked_and_never_inside_an_installed_package(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import argparse
    import types

    from gmvh_core import bench
    from workbench import benchcmd

    assert bench.default_destination() == (bench.RESULTS, bench.README)  # (this checkout)
    site = tmp_path / "site-packages"  # gmvh installed from a wheel: no checkout around it
    (site / "gmvh_core").mkdir(parents=True)
    monkeypatch.setattr(bench, "REPO", site)
    monkeypatch.setattr(bench, "README", site / "README.md")
    assert bench.default_destination() == (Path("bench") / "results.json", None)
    # a project of the user's that holds the package at its root (`pip install --target .`)
    (site / "pyproject.toml").write_text('[project]\nname = "theirs"\n')
    (site / "README.md").write_text("their README")
    assert bench.default_destination() == (Path("bench") / "results.json", None)
    (site / "pyproject.toml").write_text('[project]\nname = "gmvh"\n')  # (a checkout's)
    assert bench.default_destination() == (bench.RESULTS, site / "README.md")
    (site / "pyproject.toml").unlink()  # (an installed package again, for what follows)

    fake = types.SimpleNamespace(run=lambda args: ({"x": 1.5}, {"x": "<= 2"}))
    monkeypatch.chdir(tmp_path)
    assert benchcmd._runner("fake", fake)(argparse.Namespace(results=None)) == 0
    assert json.loads((tmp_path / "bench" / "results.json").read_text())["fake"]["numbers"] == {
        "x": 1.5
    }
    assert "recorded in bench/results.json\n" in capsys.readouterr().out
    mine = tmp_path / "mine.json"
    assert benchcmd._runner("fake", fake)(argparse.Namespace(results=mine)) == 0
    assert set(json.loads(mine.read_text())) == {"fake"}
    ran: list[int] = []
    counted = types.SimpleNamespace(run=lambda args: ran.append(1) or ({"x": 1.0}, {}))
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    with pytest.raises(GmvhError, match="not a benchmark results file"):  # (before measuring)
        benchcmd._runner("fake", counted)(argparse.Namespace(results=listed))
    assert ran == [] and listed.read_text() == "[1, 2]"
    assert not list(site.rglob("*.json"))


def test_bench_results_never_merge_into_a_file_it_did_not_write(tmp_path: Path) -> None:
    """`--results` took any JSON object: a user's config got a "train" section, a clip's
    meta.json or a run's split.json one that broke the data set or run (found by a
    walkthrough). A lock file was left beside every results file too."""
    from gmvh_core.bench import check_results_file

    mine = tmp_path / "app.json"
    mine.write_text('{"name": "my-app", "version": "1.0"}')
    with pytest.raises(GmvhError, match="not a benchmark results file"):
        check_results_file(mine)
    with pytest.raises(GmvhError, match="not a benchmark results file"):
        record("train", "gmvh bench train", {"x": 1.0}, results=mine, readme=None)
    assert mine.read_text() == '{"name": "my-app", "version": "1.0"}'
    clip = tmp_path / "data" / "millet" / "c000"
    clip.mkdir(parents=True)
    (tmp_path / "data" / "dataset.json").write_text("{}")
    with pytest.raises(GmvhError, match="--results lies inside a data set"):
        check_results_file(clip / "meta.json")
    new = tmp_path / "new.json"
    check_results_file(new)
    record("train", "gmvh bench train", {"x": 1.0}, results=new, readme=None)
    check_results_file(new)  # (its own file: taken again, merged into)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["app.json", "data", "new.json"]


def test_the_machine_record_says_which_vector_instructions_the_cpu_has(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    cpu = "processor\t: {}\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 17\n"
    cpu += "model name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 fma avx512f avx512_bf16 erms\n"
    info.write_text(cpu.format(0) + "\n" + cpu.format(1).replace("avx512f ", ""))
    got = cpu_description(info)
    assert got == {"model_name": "AMD EPYC", "family": "25", "model": "17",
                   "vector": ["avx2", "fma", "avx512f", "avx512_bf16"]}  # fmt: skip
    assert cpu_description(tmp_path / "none") is None


def test_benchmarks_recording_at_once_keep_each_others_sections(tmp_path: Path) -> None:
    import threading

    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    readme.write_text(f"{BEGIN}\n{END}\n")
    names = [f"b{k}" for k in range(8)]
    threads = [threading.Thread(target=record, args=(n, f"gmvh bench {n}", {"v": 1.0}),
                                kwargs={"results": results, "readme": readme})
               for n in names]  # fmt: skip
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(json.loads(results.read_text())) == names
    assert all(f"| {n} | v | 1.0 |" in readme.read_text() for n in names)


def test_git_commit_is_the_trees_own(tmp_path: Path) -> None:
    import subprocess

    from gmvh_core.provenance import git_commit

    def git(cwd: Path, *args: str) -> str:
        cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args]
        return subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True).stdout

    outer = tmp_path / "project"
    (outer / "gmvh_core").mkdir(parents=True)
    (outer / "gmvh_core" / "a.py").write_text("x = 1\n")
    git(outer, "init", "-q")
    git(outer, "add", ".")
    git(outer, "commit", "-qm", "one")
    sha = git(outer, "rev-parse", "HEAD").strip()
    assert git_commit(outer) == sha
    (outer / "notes.txt").write_text("mine")  # untracked, not code
    assert git_commit(outer) == sha
    (outer / "gmvh_core" / "new.py").write_text("y = 2\n")  # untracked code a run may import
    assert git_commit(outer) == sha + "+dirty"
    # a copy installed inside another repository (a .venv in the user's project) is not it
    inner = outer / ".venv" / "site-packages"
    inner.mkdir(parents=True)
    assert git_commit(inner) == "unknown"
    # nor is one installed at another repository's root (`pip install --target .`), its
    # code untracked there: that repository's commit is not gmvh's
    vendor = tmp_path / "vendor"
    vendor.mkdir()
    git(vendor, "init", "-q")
    (vendor / "mine.txt").write_text("theirs")
    git(vendor, "add", ".")
    git(vendor, "commit", "-qm", "theirs")
    (vendor / "gmvh_core").mkdir()
    (vendor / "gmvh_core" / "a.py").write_text("x = 1\n")
    assert git_commit(vendor) == "unknown"


def test_written_files_and_folders_get_the_usual_modes(tmp_path: Path) -> None:
    """mkstemp and mkdtemp make owner-only files: a shared data set or report must be readable
    by collaborators like any file the user writes (the umask decides)."""
    import os

    from gmvh_core.io import atomic_write_text, umask

    mask = umask()
    f = atomic_write_text(tmp_path / "report.md", "x")
    assert f.stat().st_mode & 0o777 == 0o666 & ~mask
    with atomic_dir(tmp_path / "clip") as d:
        (d / "meta.json").write_text("{}")
    assert (tmp_path / "clip").stat().st_mode & 0o777 == 0o777 & ~mask
    old = os.umask(0o077)  # a private user's umask is kept
    try:
        assert umask() == 0o077
        assert atomic_write_text(tmp_path / "private.md", "x").stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(old)


def test_a_folder_made_in_a_shared_folder_keeps_its_set_group_id_bit(tmp_path: Path) -> None:
    """In a lab's shared folder (`chmod g+s`), a clip folder made by atomic_dir lost the bit
    (mkdtemp, then a chmod), so that what was made in it later took its maker's own group."""
    import stat

    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o2775)
    with atomic_dir(shared / "clip") as d:
        (d / "meta.json").write_text("{}")
    assert (shared / "clip").stat().st_mode & stat.S_ISGID
    with atomic_dir(tmp_path / "plain") as d:
        pass
    assert not (tmp_path / "plain").stat().st_mode & stat.S_ISGID


def test_an_out_file_in_a_folder_that_takes_no_file_is_refused_before_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from workbench.cli import main

    check_out_file(tmp_path / "ok.json", probe=True)
    assert not list(tmp_path.iterdir())  # the probe leaves nothing
    # /proc takes no new file, even for root: refused at once, before the drags
    assert main(["physics", "--out", "/proc/gmvh-report.json"]) == 2
    out = capsys.readouterr()
    assert "--out: cannot write in /proc" in out.err and "mean force" not in out.out


def test_one_command_at_a_time_writes_a_folder(tmp_path: Path) -> None:
    """A second command for a folder being written is refused, naming the first; the folder
    is free again when the first ends, and nothing is added to it."""
    from gmvh_core.io import writing

    run = tmp_path / "run"
    with writing(run, "gmvh train"):
        with pytest.raises(GmvhError, match=r"`gmvh train` \(process \d+\) is writing this"):
            with writing(tmp_path / "." / "run", "gmvh train"):  # (the same folder, resolved)
                pass
        with writing(tmp_path / "other", "gmvh track"):  # another folder: free
            pass
    with writing(run, "gmvh evaluate"):
        pass
    assert not run.exists()


def test_a_second_simulate_into_a_data_set_being_written_is_refused(tmp_path: Path) -> None:
    from gmvh_core.io import writing
    from workbench.cli import main

    out = tmp_path / "data"
    with writing(out, "gmvh simulate"):
        argv = ["simulate", "--preset", "tiny", "--clips", "1", "--material", "sand"]
        assert main([*argv, "--out", str(out)]) == 2
    assert not out.exists()


def test_evaluate_embed_and_analyze_wait_for_no_one_writing_their_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """They write into RUN (baselines, latents, calibration, folds): while `gmvh train
    --resume RUN` (or another of them) writes it, each is refused before reading it."""
    from gmvh_core.io import RUN_PARTS, writing
    from workbench.cli import main

    run = tmp_path / "run"
    with writing(run, "gmvh train", ["", *RUN_PARTS]):  # as train_run holds it
        for argv in (["evaluate", str(run)], ["embed", str(run)], ["analyze", str(run)]):
            assert main(argv) == 2
            assert "`gmvh train` (process" in capsys.readouterr().err
    assert main(["evaluate", str(run)]) == 2  # free again: now the missing run is the error
    assert "is writing" not in capsys.readouterr().err
    with writing(run, "gmvh evaluate", ["evaluate"]):  # a study runs these two side by side
        with writing(run, "gmvh embed", ["embed"]):
            pass
        assert main(["evaluate", str(run)]) == 2
        assert "`gmvh evaluate` (process" in capsys.readouterr().err
        with pytest.raises(GmvhError, match="`gmvh evaluate` .* is writing this folder"):
            with writing(run, "gmvh train", ["", *RUN_PARTS]):
                pass
        argv = ["train", "--data", str(tmp_path / "d"), "--tracks", str(tmp_path / "t")]
        assert main([*argv, "--out", str(run)]) == 2  # (train_run holds every part)
        assert "`gmvh evaluate` (process" in capsys.readouterr().err
    assert not run.exists()


def test_a_failed_first_run_leaves_no_folder_nor_the_parents_it_made(tmp_path: Path) -> None:
    from gmvh_core.io import removed_if_unfinished

    out = tmp_path / "new" / "a" / "b"
    with pytest.raises(KeyboardInterrupt), removed_if_unfinished(out, lambda d: False):
        out.mkdir(parents=True)
        (out / "config.json").write_text("{}")
        raise KeyboardInterrupt
    assert sorted(tmp_path.iterdir()) == []
    (tmp_path / "new").mkdir()  # a parent that was there stays, and one holding a file too
    out = tmp_path / "new" / "a" / "b"
    with pytest.raises(KeyboardInterrupt), removed_if_unfinished(out, lambda d: False):
        out.mkdir(parents=True)
        (tmp_path / "new" / "a" / "notes.txt").write_text("mine")
        raise KeyboardInterrupt
    assert sorted(p.name for p in (tmp_path / "new").rglob("*")) == ["a", "notes.txt"]


def test_the_lock_folder_does_not_follow_tmpdir(tmp_path: Path, monkeypatch) -> None:
    """Found by a walkthrough: two `gmvh train --out R` with other TMPDIRs (as a batch
    scheduler gives each job) both ran."""
    import tempfile

    from gmvh_core.io import writing

    run = tmp_path / "run"
    with writing(run, "gmvh train"):
        monkeypatch.setenv("TMPDIR", str(tmp_path / "other"))
        (tmp_path / "other").mkdir()
        monkeypatch.setattr(tempfile, "tempdir", None)  # (gettempdir reads TMPDIR again)
        assert tempfile.gettempdir() == str(tmp_path / "other")
        with pytest.raises(GmvhError, match=r"`gmvh train` \(process \d+\) is writing this"):
            with writing(run, "gmvh train"):
                pass


def test_held_by_names_the_writer_and_takes_nothing(tmp_path: Path) -> None:
    from gmvh_core.io import held_by, writing

    data = tmp_path / "data"
    assert held_by(data) is None  # never held
    with writing(data, "gmvh simulate"):
        assert held_by(data).startswith("`gmvh simulate` (process ")  # type: ignore[union-attr]
        assert held_by(data, "embed") is None  # another part
        assert held_by(data).startswith("`gmvh simulate`")  # (looking took nothing)  # type: ignore[union-attr]
    assert held_by(data) is None
    with writing(data, "gmvh ingest"):  # and free for the next
        pass


def test_a_look_at_the_lock_does_not_refuse_a_writer(tmp_path: Path) -> None:
    """held_by holds the lock for an instant: a command starting then was refused, naming the
    last writer, long gone (found by a review)."""
    import fcntl
    import threading

    from gmvh_core.io import _lock_file, writing

    data = tmp_path / "data"
    lock = _lock_file(data)
    lock.parent.mkdir(mode=0o700, exist_ok=True)
    lock.write_text("`gmvh simulate` (process 1)")  # (as a killed writer leaves it)
    with open(lock, encoding="utf-8") as look:
        fcntl.flock(look, fcntl.LOCK_SH | fcntl.LOCK_NB)  # a look, as held_by's, that lasts
        threading.Timer(0.15, fcntl.flock, (look, fcntl.LOCK_UN)).start()
        with writing(data, "gmvh ingest"):  # taken once the look is over
            pass


def test_lock_files_are_removed_when_the_command_ends(tmp_path: Path) -> None:
    """They piled up in /tmp/gmvh-locks-<uid>, one per folder ever written (thousands after
    a test run); one a killed writer left is taken and removed by the next."""
    from gmvh_core.io import _lock_file, writing

    data = tmp_path / "data"
    with writing(data, "gmvh train", parts=("", "embed")):
        assert _lock_file(data).is_file() and _lock_file(data, "embed").is_file()
    assert not _lock_file(data).exists() and not _lock_file(data, "embed").exists()
    with pytest.raises(KeyboardInterrupt):
        with writing(data, "gmvh simulate"):
            raise KeyboardInterrupt
    assert not _lock_file(data).exists()
    _lock_file(data).write_text("`gmvh simulate` (process 1)")  # (a kill -9's)
    with writing(data, "gmvh ingest"):
        assert "gmvh ingest" in _lock_file(data).read_text()
    assert not _lock_file(data).exists()


def test_a_waiter_takes_the_new_lock_file_after_its_holder_removed_the_old(
    tmp_path: Path,
) -> None:
    """A command that waited on a lock file its holder then removed holds a removed file: it
    must take the path's file, or a third command would make a new one and write beside it."""
    import threading

    from gmvh_core.io import _lock_file, held_by, writing

    data = tmp_path / "data"
    inside = threading.Event()
    release = threading.Event()
    seen: list[str | None] = []

    def second() -> None:
        inside.wait(5)
        with writing(data, "gmvh embed", wait_s=5):  # waits on the first's file
            seen.append(held_by(data))
            release.wait(5)

    waiter = threading.Thread(target=second)
    waiter.start()
    with writing(data, "gmvh train"):
        inside.set()
        threading.Event().wait(0.3)  # (the waiter has opened the first's file)
    threading.Event().wait(0.5)  # (the waiter holds the lock now)
    with pytest.raises(GmvhError, match=r"`gmvh embed` \(process \d+\) is writing"):
        with writing(data, "gmvh evaluate"):
            pass
    release.set()
    waiter.join(10)
    assert seen and seen[0] is not None and seen[0].startswith("`gmvh embed`")
    assert not _lock_file(data).exists()


@pytest.mark.parametrize(
    ("refusal", "said", "match"),
    [  # a read-only output folder gave `.x.json.k7mbjdup.tmp: Permission denied`, a name the
        # user never gave; a run on a read-only share: `gmvh embed RUN --out elsewhere.csv`
        # said `RUN/.axis_pairs.json.9as6_nri.tmp: Read-only file system` (EROFS is no
        # PermissionError)
        (PermissionError(13, "Permission denied"),
         "folder not writable (permission denied): write elsewhere, or make it writable",
         "folder not writable"),
        (OSError(errno.EROFS, "Read-only file system"),
         "folder not writable (a read-only file system): write elsewhere",
         r"not writable \(a read-only"),
    ],
)  # fmt: skip
def test_a_folder_not_writable_is_named_not_its_temporary_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, refusal: OSError, said: str, match: str
) -> None:
    """The folder is named, not the temporary file. Root ignores the mode bits, so the refusal
    is the system's, stood in."""
    import tempfile

    from gmvh_core.io import atomic_dir, atomic_write_json

    def refused(*args: object, **kwargs: object) -> None:
        raise type(refusal)(refusal.errno, refusal.strerror, str(tmp_path / ".x.json.k7mb.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", refused)
    monkeypatch.setattr(tempfile, "mkdtemp", refused)
    with pytest.raises(GmvhError) as err:
        atomic_write_json(tmp_path / "x.json", {})
    assert str(err.value) == f"{tmp_path}: {said}"
    with pytest.raises(GmvhError, match=match) as err:
        with atomic_dir(tmp_path / "clip"):
            pass
    assert err.value.where == str(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_an_out_folder_through_a_dangling_link_or_under_a_file_is_named(tmp_path: Path) -> None:
    """Both said only "File exists" when the folder was made (found by a walkthrough)."""
    from gmvh_core.io import check_out_folder

    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "gone")
    with pytest.raises(GmvhError) as err:
        check_out_folder(link, "config.json")
    assert str(err.value) == (f"{link}: --out is a symlink to {tmp_path / 'gone'}, which is not "
                              "there: make that folder, or give another")  # fmt: skip
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(GmvhError) as err:
        check_out_folder(afile / "sub" / "run", "config.json")
    assert str(err.value) == (f"{afile / 'sub' / 'run'}: {afile} is a file, not a folder: "
                              "--out cannot go there")  # fmt: skip
    check_out_folder(tmp_path / "new" / "run", "config.json")  # (parents made later: fine)


def test_a_killed_commands_temporary_files_are_removed_by_the_next(tmp_path: Path) -> None:
    """A Ray worker stopped inside `atomic_dir` left `DATA/millet/.c001.x.partial`, which no
    later run removed; gmvh's own temporary names go, the user's files stay."""
    from gmvh_core.io import remove_leftovers

    (tmp_path / "millet" / ".c001.l_mf.partial" / "x").mkdir(parents=True)
    (tmp_path / "millet" / "c000").mkdir()
    (tmp_path / "millet" / "c000" / ".tracks.npz.k7mb.tmp").write_bytes(b"cut")
    (tmp_path / "millet" / "c000" / "meta.json").write_text("{}")
    (tmp_path / ".notes.tmp").mkdir()  # a folder of that name is the user's: kept
    (tmp_path / "mine.partial").mkdir()  # not hidden: kept
    assert remove_leftovers(tmp_path, depth=3) == 2
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    assert left == [".notes.tmp", "millet", "millet/c000", "millet/c000/meta.json",
                    "mine.partial"]  # fmt: skip


FULL_DISK_SCRIPT = """
import resource, signal, sys
from pathlib import Path
from gmvh_core.errors import os_error_line
from gmvh_core.io import atomic_dir, atomic_write_bytes
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # (a write past the limit fails with EFBIG)
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
out = Path(sys.argv[1])
def clip(named):
    with atomic_dir(out / "clip") as tmp:
        if named:
            atomic_write_bytes(tmp / "video.mp4", b"v" * 10_000)
        else:
            (tmp / "video.mp4").write_bytes(b"v" * 10_000)
for make in (lambda: atomic_write_bytes(out / "x.json", b"x" * 10_000),
             lambda: clip(False), lambda: clip(True)):
    try:
        make()
    except OSError as exc:
        print(os_error_line(exc))
"""


def test_a_file_size_limit_or_full_disk_names_the_file_being_written(tmp_path: Path) -> None:
    """The system's error of a write on a full disk names no file, and one inside an
    `atomic_dir` named its temporary folder: each names the file being made (a real limit)."""
    import subprocess
    import sys

    out = tmp_path / "out"
    out.mkdir()
    done = subprocess.run(
        [sys.executable, "-c", FULL_DISK_SCRIPT, str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = done.stdout.splitlines()
    assert lines[0] == f"{out / 'x.json'}: File too large"
    assert lines[1] == f"{out / 'clip'}: File too large"  # (a plain write names no file)
    assert lines[2] == f"{out / 'clip' / 'video.mp4'}: File too large"
    assert list(out.iterdir()) == []  # no temporary file or folder left


def test_no_inode_left_names_the_file_not_its_temporary_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno
    import tempfile

    from gmvh_core.errors import os_error_line
    from gmvh_core.io import atomic_dir, atomic_write_bytes

    def full(prefix: str = "", suffix: str = "", dir: str | None = None) -> object:
        raise OSError(errno.ENOSPC, "No space left on device", f"{dir}/{prefix}xyz{suffix}")

    monkeypatch.setattr(tempfile, "mkstemp", full)
    monkeypatch.setattr(tempfile, "mkdtemp", full)
    with pytest.raises(OSError) as caught:
        atomic_write_bytes(tmp_path / "a.json", b"{}")
    assert os_error_line(caught.value) == f"{tmp_path / 'a.json'}: No space left on device"
    with pytest.raises(OSError) as caught, atomic_dir(tmp_path / "clip"):
        pass
    assert os_error_line(caught.value) == f"{tmp_path / 'clip'}: No space left on device"


@pytest.mark.parametrize("value", ["1", "True", " yes "])
def test_tqdm_disable_hides_gmvh_s_own_bars(
    value: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """gmvh's bars pass `disable=`, which tqdm prefers to its TQDM_DISABLE: a notebook could not
    hide them. Each passes `progress.hidden(rule)` now."""
    from gmvh_core.parallel import map_tasks
    from gmvh_core.progress import hidden

    map_tasks(abs, [-1, -2], desc="shown")
    assert "shown" in capsys.readouterr().err
    monkeypatch.setenv("TQDM_DISABLE", value)
    assert map_tasks(abs, [-1, -2], desc="hidden") == [1, 2]
    assert capsys.readouterr().err == ""
    assert hidden(False) and hidden(True)
    monkeypatch.setenv("TQDM_DISABLE", "0")
    assert not hidden(False) and hidden(True)


def test_read_json_names_every_problem_of_the_file_in_one_line(tmp_path: Path) -> None:
    """Arrays nested past the recursion limit were a RecursionError traceback in every
    reader (marks, sessions, meta.json), an integer of 5000 digits a ValueError one."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.io import read_json

    path = tmp_path / "marks.json"
    for text, problem in (
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ('{"millet": ' + "9" * 5000 + "}", "not valid JSON"),
    ):
        path.write_text(text)
        with pytest.raises(GmvhError, match=problem) as err:
            read_json(path)
        assert str(path) in str(err.value) and len(str(err.value)) < 500
    path.write_text('\ufeff{"millet": {"size": "small"}}')  # (a Windows editor's BOM)
    assert read_json(path) == {"millet": {"size": "small"}}


def test_json_files_are_standard_json_with_null_for_an_unknown_number(tmp_path: Path) -> None:
    """Python's json writes NaN and Infinity tokens, which JSON has not (JavaScript's and R's
    parsers refuse the file): every non-finite float, numpy's too, is written as null, and a
    reader takes null as NaN where a number may be unknown."""
    obj = {"rho": math.nan, "inf": -math.inf, "f32": np.float32("nan"), "ok": np.float64(0.5),
           "rows": np.array([[1.0, np.nan]]), "n": np.int64(3), "flag": np.bool_(True),
           "nested": [(1.5, float("inf"))], "path": tmp_path}  # fmt: skip
    path = atomic_write_json(tmp_path / "x.json", obj)

    def refuse(token: str) -> None:
        raise AssertionError(f"{token} in the file")

    back = json.loads(path.read_text(), parse_constant=refuse)
    want = {"rho": None, "inf": None, "f32": None, "ok": 0.5, "rows": [[1.0, None]], "n": 3,
            "flag": True, "nested": [[1.5, None]], "path": str(tmp_path)}  # fmt: skip
    assert back == want
    assert math.isnan(number(back["rho"])) and number(back["ok"]) == 0.5
    with pytest.raises(TypeError):  # (what JSON cannot hold is still refused, not dropped)
        atomic_write_json(tmp_path / "y.json", {"x": object()})
    assert not (tmp_path / "y.json").exists()


def test_a_killed_commands_scratch_folder_is_removed_by_the_next(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`kill -9` of `gmvh ingest` mid-conversion left its half-written video in /tmp, and
    nothing removed it (found by a QA sweep): the next command's scratch folder of that kind
    removes those of processes that are gone, never a living one's."""
    import os
    import subprocess
    import sys
    import tempfile

    from gmvh_core.io import scratch_dir

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead = tmp_path / f"gmvh-ingest-{gone.stdout.strip()}-abc"
    (dead / "video.mp4").parent.mkdir()
    (dead / "video.mp4").write_bytes(b"half")
    living = tmp_path / f"gmvh-ingest-{os.getpid()}-def"  # (this process: another command's)
    living.mkdir()
    other = tmp_path / f"gmvh-estimate-{gone.stdout.strip()}-ghi"  # (another kind: its own)
    other.mkdir()
    with scratch_dir("ingest") as made:
        assert Path(made).is_dir() and Path(made).name.startswith(f"gmvh-ingest-{os.getpid()}-")
        assert not dead.exists() and living.is_dir() and other.is_dir()
    assert not Path(made).exists()


def test_names_of_255_bytes_and_names_that_are_not_utf8_are_written(tmp_path: Path) -> None:
    """A QA sweep: a 251-byte `--out x.csv` (valid: 255 bytes) was refused "File name too long"
    after the work, its temporary's name being 14 bytes longer; a folder named with a byte
    that is not UTF-8 gave a UnicodeEncodeError traceback from the lock's file name, and an
    estimates.csv naming a video under it another from the writer."""
    import os

    from gmvh_core.io import atomic_dir, atomic_write_text, writing

    long = tmp_path / ("y" * 251 + ".csv")
    atomic_write_text(long, "a\n")
    assert long.read_text() == "a\n"
    with atomic_dir(tmp_path / ("p" * 255)) as folder:
        (folder / "x").write_text("1")
    atomic_write_text(long, "b\n")  # (a second write replaces the first)
    with atomic_dir(tmp_path / ("p" * 255)) as folder:  # (the old folder is moved aside first)
        (folder / "x").write_text("2")
    assert long.read_text() == "b\n" and (tmp_path / ("p" * 255) / "x").read_text() == "2"
    odd = Path(os.fsdecode(os.fsencode(tmp_path) + b"/D\xfe"))
    with writing(odd, "gmvh estimate"):
        atomic_write_text(odd / "e.csv", f"{odd}/c000\n")
    raw = os.fsencode(odd) + b"/e.csv"
    with open(raw, "rb") as f:
        assert f.read() == os.fsencode(odd) + b"/c000\n"  # the path's own bytes
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
