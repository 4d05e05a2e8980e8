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
    root, i = arg
    with atomic_dir(Path(root) / "out" / f"c{i:03d}") as d:
        (d / "part").write_text("half")
        (Path(root) / "started" / str(i)).write_text(str(os.getpid()))
        time.sleep(60)
    return i
"""
COMMAND = """
import sys
from gmvh_core.parallel import map_tasks
import slow_task

if __name__ == "__main__":
    map_tasks(slow_task.task, [(sys.argv[1], i) for i in range(4)], workers=2)
"""


def _alive(pid: int) -> bool:
    try:  # (a zombie nobody reaps, as in a container without an init, is dead)
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


@pytest.mark.parametrize(
    "how", ["kill -9 the command", "kill -TERM its process group", "Ctrl-C (SIGINT to the group)"]
)
def test_workers_end_and_clean_up_when_their_command_is_killed(tmp_path: Path, how: str) -> None:
    """Found by a walkthrough: after `kill -9` of `gmvh simulate --workers 2` its workers wrote
    6 more clips into the data set, whose lock had died with it, and then idled for good; a
    SIGTERM to the group (as STUDY.md says to stop a run) left `.partial` folders (and then,
    with a parent that dies of it at once, the parent's death signal cut a worker's cleanup
    short)."""
    (tmp_path / "slow_task.py").write_text(TASK)
    (tmp_path / "command.py").write_text(COMMAND)
    (tmp_path / "started").mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, str(tmp_path / "command.py"), str(tmp_path)],
        env=env, start_new_session=True, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while len(list((tmp_path / "started").iterdir())) < 2:
            assert time.monotonic() < deadline and proc.poll() is None, "workers never started"
            time.sleep(0.05)
        workers = [int(p.read_text()) for p in (tmp_path / "started").iterdir()]
        if how.startswith("kill -9"):
            proc.kill()
        else:
            os.killpg(proc.pid, signal.SIGTERM if "TERM" in how else signal.SIGINT)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 20
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(pid) for pid in workers), "a worker lives on"
        assert len(list((tmp_path / "started").iterdir())) == 2  # no queued task was started
        assert list((tmp_path / "out").iterdir()) == []  # no finished clip, no .partial
    finally:  # (whatever the outcome, nothing of the test lives on)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
