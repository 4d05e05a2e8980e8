"""Keep freed memory in the process, so that torch's large per-step tensors are not mapped
fresh from the kernel at every training step.

glibc hands every allocation above its mmap threshold (at most 32 MiB by default) to the
kernel and returns it on free; torch's CPU allocator does not cache. A training step of the
points model allocates a dozen activations of 20-40 MB (batch 32), so each step maps them anew
and the kernel zero-fills every page. Raising the mmap and trim thresholds keeps those pages in
the heap for the next step; the peak memory stays the same (the pages are reused, not added
to). `gmvh bench train` against `gmvh bench train --default-malloc` measures the gain (about a
third of the epoch time on the 2-core machine: docs/RESULTS.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import platform
import sys

log = logging.getLogger(__name__)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>
THRESHOLD = 1 << 30  # 1 GiB: above any one tensor of a gmvh model's step
FALLBACK = 32 << 20  # the most older glibc takes: tensors above it are still mapped anew
_DONE: list[bool] = []


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds once per process; True if they are raised (False
    on other C libraries and systems, where nothing is changed)."""
    if _DONE:
        return _DONE[0]
    ok = False
    if sys.platform == "linux" and platform.libc_ver()[0] == "glibc":
        name = ctypes.util.find_library("c") or "libc.so.6"
        try:
            libc = ctypes.CDLL(name)
            # glibc before 2.35 takes an mmap threshold of at most 32 MiB (HEAP_MAX_SIZE / 2)
            mmap = any(libc.mallopt(M_MMAP_THRESHOLD, v) for v in (THRESHOLD, FALLBACK))
            ok = mmap and bool(libc.mallopt(M_TRIM_THRESHOLD, THRESHOLD))
        except (OSError, AttributeError) as exc:  # no such library or symbol
            log.debug("mallopt unavailable (%s): memory is handled as glibc's default", exc)
    _DONE.append(ok)
    return ok


def leave_default() -> None:
    """Make `keep_freed_memory` a no-op in this process (a benchmark's baseline); it must come
    before the first call."""
    if _DONE and _DONE[0]:
        raise RuntimeError("glibc's thresholds were already raised in this process")
    _DONE[:] = [False]
