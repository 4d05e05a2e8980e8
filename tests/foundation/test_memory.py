"""gmvh_core.memory: glibc keeps the pages of a freed large tensor for the next one."""

from __future__ import annotations

import subprocess
import sys

# A fresh interpreter for each case: the thresholds are process-wide, and this test process
# has trained models already.
FREE_100MB = """
import os, sys
import numpy as np
from gmvh_core import memory
if sys.argv[1] == "raised":
    assert memory.keep_freed_memory() and memory.keep_freed_memory()  # (twice: once done)
else:
    memory.leave_default()
    assert not memory.keep_freed_memory()
page = os.sysconf("SC_PAGE_SIZE")
rss = lambda: int(open("/proc/self/statm").read().split()[1]) * page
a = np.ones(100_000_000 // 8)
held = rss()
del a
print(held - rss())
"""


def _returned_bytes(mode: str) -> int:
    done = subprocess.run(
        [sys.executable, "-c", FREE_100MB, mode], capture_output=True, text=True, check=True
    )
    return int(done.stdout.strip())


def test_raised_thresholds_keep_a_freed_100mb_array_in_the_process() -> None:
    assert _returned_bytes("default") > 90_000_000  # glibc unmaps it at once
    assert _returned_bytes("raised") < 10_000_000  # kept for the next step's tensors


def test_leave_default_comes_too_late_after_the_thresholds_are_raised() -> None:
    code = (
        "from gmvh_core import memory\n"
        "assert memory.keep_freed_memory()\n"
        "try:\n    memory.leave_default()\nexcept RuntimeError as e:\n    print(e)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "already raised" in done.stdout
