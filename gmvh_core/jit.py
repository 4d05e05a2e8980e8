"""Numba's `njit(cache=True)`, with a cache folder of the user's own where Numba finds none.

Numba caches a compiled function beside its module (`__pycache__`), else in the user's cache
folder (`~/.cache/numba`). Where neither can be written (gmvh installed by another user, and no
writable home: a batch job, a container run as an arbitrary user, `nobody`), decorating raised
"cannot cache function '_bilinear': no locator available" when gmvh's tracker or renderer was
imported. Then a folder of this user's own in the temporary directory is used (as
`NUMBA_CACHE_DIR` would say), or, where that cannot be had, no cache: each process compiles.
"""

from __future__ import annotations

import logging
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba

log = logging.getLogger(__name__)
NO_LOCATOR = "no locator available"  # (numba.core.caching's message)


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """`numba.njit(cache=True, **options)`, as the module docstring says."""

    def decorate(fn: Callable[..., Any]) -> Any:
        try:
            return _compile(fn, True, options)
        except RuntimeError as exc:
            if NO_LOCATOR not in str(exc):
                raise
        folder = own_temp_cache()
        if folder is None:
            log.debug("%s: compiled without a cache (no folder of this user's own)", fn.__name__)
            return _compile(fn, False, options)
        numba.config.CACHE_DIR = str(folder)  # type: ignore[attr-defined]  # (read when located)
        return _compile(fn, True, options)

    return decorate


def _compile(fn: Callable[..., Any], cache: bool, options: dict[str, Any]) -> Any:
    return numba.njit(cache=cache, **options)(fn)


def own_temp_cache() -> Path | None:
    """TMP/gmvh-numba-UID, made owner-only, or None where it cannot be made or is not a
    folder of this user's own (another user's or a link: its cache is not loaded)."""
    folder = Path(tempfile.gettempdir()) / f"gmvh-numba-{os.getuid()}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.lstat()
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
        return None
    return folder
