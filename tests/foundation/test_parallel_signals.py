"""Pool workers when their command is killed: none goes on writing, none leaves a half folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

TASK = """
import os, time
from pathlib import Path
from gmvh_core.io import atomic_dir


def task(arg):
    root, i, slow = arg
    with atomic_dir(Path(root) / "out" / f"c{i:03d}") as d:
        (d / "part").write_text("half")
        mark = Path(root) / "started" / str(i)
        (mark.parent / f".{i}").write_text(str(os.getpid()))
        os.replace(mark.parent / f".{i}", mark)  # (whole when seen)
        for _ in range(600 if i in slow else 0):  # (a signal that another thread of the
            time.sleep(0.1)  # worker takes is handled when the main one next runs Python)
    return i
"""
COMMAND = """
import faulthandler, signal, sys
from gmvh_core.errors import GmvhError, Terminated
from gmvh_core.parallel import map_tasks
import slow_task


def interrupt(signum, frame):  # (as gmvh's command line: `kill` cleans up as Ctrl-C does)
    raise Terminated


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, interrupt)
    faulthandler.register(signal.SIGUSR1)  # (a hang shows where: its stacks in stderr.txt)
    root, n, slow = sys.argv[1], int(sys.argv[2]), {int(v) for v in sys.argv[3].split(",")}
    try:
        map_tasks(slow_task.task, [(root, i, slow) for i in range(n)], workers=2, desc="test")
    except GmvhError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
"""


def _alive(pid: int) -> bool:
    try:  # (a zombie nobody reaps, as in a container without an init, is dead)
        return "State:\\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):  # (gone between the open and the read:
        return False  # ESRCH, seen once in a CI run)


def _start(tmp_path: Path, n: int, slow: str) -> subprocess.Popen[bytes]:
    (tmp_path / "slow_task.py").write_text(TASK)
    (tmp_path / "command.py").write_text(COMMAND)
    (tmp_path / "started").mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    with open(tmp_path / "stderr.txt", "wb") as err:
        return subprocess.Popen(
            [sys.executable, str(tmp_path / "command.py"), str(tmp_path), str(n), slow],
            env=env, start_new_session=True, stderr=err, stdout=subprocess.DEVNULL,
        )  # fmt: skip


def _wait_started(tmp_path: Path, proc: subprocess.Popen[bytes], n: int) -> list[int]:
    """The pids of the first n workers to mark a start (whole marks only: a worker's hidden
    `.i` is its mark being written, and was read empty once when counted)."""

    def marks() -> list[Path]:
        return [p for p in (tmp_path / "started").iterdir() if not p.name.startswith(".")]

    deadline = time.monotonic() + 120
    while len(marks()) < n:
        assert time.monotonic() < deadline and proc.poll() is None, "workers never started"
        time.sleep(0.05)
    return [int(p.read_text()) for p in marks()]


def _wait_dead(pids: list[int]) -> None:
    deadline = time.monotonic() + 20
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in pids), "a worker lives on"


def _end(proc: subprocess.Popen[bytes]) -> None:
    try:  # (whatever the outcome, nothing of the test lives on)
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.parametrize(
    "how",
    ["kill -9 the command", "kill -TERM its process group", "Ctrl-C (SIGINT to the group)",
     "kill -TERM the command alone"],
)  # fmt: skip
def test_workers_end_and_clean_up_when_their_command_is_killed(tmp_path: Path, how: str) -> None:
    """Found by a walkthrough: after `kill -9` of `gmvh simulate --workers 2` its workers wrote
    6 more clips into the data set, whose lock had died with it, and then idled for good; a
    SIGTERM to the group (as STUDY.md says to stop a run) left `.partial` folders (and then,
    with a parent that dies of it at once, the parent's death signal cut a worker's cleanup
    short); a `kill` of the command alone waited for its workers' tasks to end."""
    proc = _start(tmp_path, 4, "0,1,2,3")
    try:
        workers = _wait_started(tmp_path, proc, 2)
        if how.startswith("kill -9"):
            proc.kill()
        elif how.endswith("alone"):
            proc.terminate()
        else:
            os.killpg(proc.pid, signal.SIGTERM if "TERM" in how else signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:  # (the command waits for something: show what)
            os.kill(proc.pid, signal.SIGUSR1)
            time.sleep(1)
            raise AssertionError((tmp_path / "stderr.txt").read_text()) from None
        _wait_dead(workers)
        assert len(list((tmp_path / "started").iterdir())) == 2  # no queued task was started
        assert list((tmp_path / "out").iterdir()) == []  # no finished clip, no .partial
    finally:
        _end(proc)


def test_an_idle_worker_and_a_worker_killed_alone_end_without_a_traceback(tmp_path: Path) -> None:
    """A worker waiting for its next task printed multiprocessing's traceback of Terminated; a
    worker killed on its own gave the command's user a BrokenProcessPool traceback."""
    proc = _start(tmp_path, 3, "0")  # task 0 runs on; 1 and 2 end at once: one worker idles
    try:
        _wait_started(tmp_path, proc, 3)
        deadline = time.monotonic() + 60
        while len(list((tmp_path / "out").iterdir())) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)  # (c001 and c002 finished; c000 still half)
        busy = int((tmp_path / "started" / "0").read_text())
        os.kill(busy, signal.SIGKILL)  # killed on its own (as the kernel does out of memory)
        assert proc.wait(timeout=60) == 2
        err = (tmp_path / "stderr.txt").read_text()
        assert "error: a test worker process died (killed, or out of memory)" in err
        assert "Traceback" not in err, err
        names = sorted(p.name for p in (tmp_path / "out").iterdir())
        assert names[1:] == ["c001", "c002"]  # (what finished is kept)
        assert names[0].startswith(".c000.") and names[0].endswith(".partial")  # (SIGKILL's)
    finally:
        _end(proc)


MIDDLE = """
import os, subprocess, sys, time
env = {**os.environ, "GMVH_DIE_WITH": str(os.getpid())}  # (as a study gives its stage commands)
child = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=env)
print(child.pid, flush=True)
time.sleep(120)
"""
STAGE = """
import os, time
from gmvh_core.parallel import die_with_parent
die_with_parent(int(os.environ["GMVH_DIE_WITH"]))  # (what the CLI does with it)
time.sleep(120)
"""


def test_a_studys_stage_command_ends_when_the_study_is_killed(tmp_path: Path) -> None:
    """Found by a walkthrough: after `kill -9` of `gmvh demo --workers 2`, its evaluate and
    embed commands ran on with no parent and wrote the run, whose lock had died with the
    study; the next study then failed on that lock."""
    proc = subprocess.Popen([sys.executable, "-c", MIDDLE, STAGE], stdout=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    try:
        assert proc.stdout is not None
        child = int(proc.stdout.readline())
        time.sleep(2.0)  # (the child has made its request)
        assert _alive(child)
        proc.kill()
        _wait_dead([child])
    finally:
        _end(proc)


def test_a_stage_command_whose_study_is_gone_does_not_start() -> None:
    """`gmvh` run with GMVH_DIE_WITH naming a process that is not its parent (the study died
    before the command made its request) stops at once, as a SIGTERM'd command does."""
    env = {**os.environ, "GMVH_DIE_WITH": "1"}
    done = subprocess.run([sys.executable, "-m", "workbench.cli", "materials"], env=env,
                          capture_output=True, timeout=60)  # fmt: skip
    assert done.returncode == 143 and done.stdout == b""
