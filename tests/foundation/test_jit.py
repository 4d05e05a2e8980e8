"""gmvh_core.jit: Numba's cache where Numba itself finds no folder to write."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numba
import numpy as np
import pytest

from gmvh_core import jit


def test_no_cache_folder_falls_back_to_one_of_the_users_own(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Installed by another user and run with no writable home, importing the tracker raised
    "cannot cache function '_bilinear': no locator available". Numba's refusal is stood in
    for the first decoration. The fallback compiles with the caller's options."""
    monkeypatch.setattr(jit.tempfile, "gettempdir", lambda: str(tmp_path))
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    real, calls = jit._compile, []

    def refusing(fn: Any, cache: bool, options: dict[str, Any]) -> Any:
        calls.append(cache)
        if len(calls) == 1:
            raise RuntimeError("cannot cache function 'twice': no locator available for file 'x'")
        return real(fn, cache, options)

    monkeypatch.setattr(jit, "_compile", refusing)

    @jit.njit(nogil=True, fastmath=True)
    def twice(x: np.ndarray) -> np.ndarray:
        return 2 * x

    assert calls == [True, True]
    assert twice.targetoptions["nogil"] is True and twice.targetoptions["fastmath"]
    own = tmp_path / f"gmvh-numba-{os.getuid()}"
    assert numba.config.CACHE_DIR == str(own)
    assert (own.stat().st_mode & 0o777) == 0o700
    assert twice(np.arange(3.0)).tolist() == [0.0, 2.0, 4.0]


def test_a_cache_folder_not_of_the_users_own_is_not_taken(tmp_path: Path, monkeypatch) -> None:
    """A link or a group-writable folder at the temporary name (another user's doing): its
    compiled code is not loaded; the function is compiled without a cache."""
    monkeypatch.setattr(jit.tempfile, "gettempdir", lambda: str(tmp_path))
    own = tmp_path / f"gmvh-numba-{os.getuid()}"
    (tmp_path / "elsewhere").mkdir()
    own.symlink_to(tmp_path / "elsewhere")
    assert jit.own_temp_cache() is None
    own.unlink()
    own.mkdir(mode=0o777)
    own.chmod(0o777)
    assert jit.own_temp_cache() is None
    own.chmod(0o700)
    assert jit.own_temp_cache() == own
    monkeypatch.setattr(jit, "own_temp_cache", lambda: None)
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    real, calls = jit._compile, []

    def refusing(fn: Any, cache: bool, options: dict[str, Any]) -> Any:
        calls.append(cache)
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x'")
        return real(fn, cache, options)

    monkeypatch.setattr(jit, "_compile", refusing)

    @jit.njit()
    def plus_one(x: float) -> float:
        return x + 1

    assert calls == [True, False] and plus_one(1.0) == 2.0
    assert numba.config.CACHE_DIR == ""


def test_other_numba_errors_are_not_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(fn: Any, cache: bool, options: dict[str, Any]) -> Any:
        raise RuntimeError("something else")

    monkeypatch.setattr(jit, "_compile", broken)
    with pytest.raises(RuntimeError, match="something else"):
        jit.njit()(lambda: None)


def test_numba_s_own_refusal_is_met_by_a_cache_of_the_users_own(tmp_path: Path) -> None:
    """The real refusal, in a fresh process: Numba's locators limited to the one that needs
    NUMBA_CACHE_DIR (unset), as where neither the package's folder nor a home can be written.
    The tracker and the renderer import, run, and cache their compiled code in
    TMP/gmvh-numba-UID, which a second process loads."""
    import subprocess
    import sys

    script = (
        "import numba.core.caching as c\n"
        "c.CacheImpl._locator_classes = [c.UserProvidedCacheLocator]\n"
        "import numpy as np\n"
        "from gmvh_core.tracking import refine\n"
        "from gmvh_core.sim import raster\n"
        "img = np.zeros((8, 8), np.float32); x = np.full(3, 2.5, np.float32)\n"
        "out = np.zeros(3, np.float32)\n"
        "refine._sample_flat(img + 1, x, x, out)\n"
        "print(out.tolist(), refine._sample_flat.stats.cache_hits)\n"
    )
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    env.pop("NUMBA_CACHE_DIR", None)
    runs = [
        subprocess.run(
            [sys.executable, "-c", script],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )  # fmt: skip
        for _ in range(2)
    ]
    assert [r.returncode for r in runs] == [0, 0], runs[0].stderr[-2000:]
    first, second = (r.stdout.split("] ") for r in runs)
    assert first[0] == second[0] == "[1.0, 1.0, 1.0"
    own = tmp_path / f"gmvh-numba-{os.getuid()}"
    assert any(own.rglob("*.nbi")) and any(own.rglob("*.nbc"))
    assert second[1].strip() != "Counter()"  # the second process loaded the first's code
