"""What produced a result: package versions, git commit, command line."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gmvh_core.errors import GmvhError
from gmvh_core.io import feed_file

_PACKAGES = (
    "gmvh",
    "numpy",
    "scipy",
    "torch",
    "pymunk",
    "numba",
    "av",
    "opencv-python-headless",
    "rerun-sdk",
    "viser",
    "matplotlib",
    "ray",  # (`--executor ray`: a QA sweep found runs made with it that did not name it)
)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


CODE_DIRS = ("gmvh_core", "workbench")  # an untracked file there is code a run may have used


def git_commit(repo: Path | None = None) -> str:
    """The commit of the gmvh source tree, with `+dirty` when it has uncommitted changes (or
    untracked files in the code folders); "unknown" when that tree is no git checkout of its
    own (an installed copy inside some other repository, even at that repository's root as a
    `pip install --target .` puts it, records nothing of that one: its code is not tracked
    there)."""
    where = _tree(repo)

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=where, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != where:
            return "unknown"
        if not git("ls-files", "--", CODE_DIRS[0]):
            return "unknown"
        sha = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
        dirty += git("status", "--porcelain", "--untracked-files=normal", "--", *CODE_DIRS)
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _tree(repo: Path | None) -> Path:
    """The gmvh source tree: `repo`, or the one this module lies in."""
    return (repo or Path(__file__).resolve().parent.parent).resolve()


def git_state(repo: Path | None = None) -> tuple[str, str | None]:
    """(`git_commit`, `git_diff_digest`) of the tree, its commit asked once."""
    where = _tree(repo)
    commit = git_commit(where)  # (its `git status` refreshed the index the digest reads)
    return commit, _diff_digest(where) if commit.endswith("+dirty") else None


def git_diff_digest(repo: Path | None = None) -> str | None:
    """What `+dirty` leaves out: a digest of the uncommitted changes (the tracked files' diff
    against HEAD, and the untracked files in the code folders: names and bytes, a link's
    target as git records it), so that two runs made from differently changed trees of one
    commit can be told apart. None where the tree is clean or `git_commit` does not know it.
    Plumbing commands, so that a user's diff settings (diff.noprefix, textconv drivers) do
    not change it."""
    return git_state(repo)[1]


def _diff_digest(where: Path) -> str | None:
    """`git_diff_digest` of a tree `git_commit` calls +dirty (None where git fails)."""

    def git(*args: str) -> bytes:
        return subprocess.run(
            ["git", *args], cwd=where, capture_output=True, timeout=30, check=True
        ).stdout

    try:
        digest = hashlib.sha256(git("diff-index", "-p", "--binary", "--full-index",
                                    "--no-textconv", "--no-ext-diff", "HEAD", "--"))  # fmt: skip
        names = git("ls-files", "-z", "--others", "--exclude-standard", "--", *CODE_DIRS)
        for name in sorted(n for n in names.split(b"\0") if n):
            digest.update(b"\0" + name + b"\0")
            path = where / os.fsdecode(name)
            with contextlib.suppress(OSError):  # (removed meanwhile: its name alone)
                if path.is_symlink():  # (not followed: a link to a FIFO would hang)
                    digest.update(b"link " + os.fsencode(os.readlink(path)))
                elif path.is_file():
                    feed_file(digest, path)
        return "sha256:" + digest.hexdigest()[:16]
    except (OSError, subprocess.SubprocessError, GmvhError):
        return None


def code_label(commit: str, version: str, diff: str | None = None) -> str:
    """How a report that people read names the code that made it: the package version and
    its commit (with the digest of its uncommitted changes, `git_diff_digest`, where given),
    or the version alone where the commit is not known (a wheel install, no git, a checkout
    git refuses to read), since commit "unknown" alone would make two versions' runs look the
    same."""
    if commit == "unknown":
        return f"gmvh {version} (commit unknown)"
    return f"gmvh {version} at commit `{commit}`" + (f" (changes `{diff}`)" if diff else "")


def this_code() -> str:
    """`code_label` of the code running now."""
    commit, diff = git_state()
    return code_label(commit, package_versions()["gmvh"], diff)


_CALLED = threading.local()  # the gmvh command a caller (`gmvh demo`'s stages) runs in-process


@contextlib.contextmanager
def command_line(argv: list[str]) -> Iterator[None]:
    """Record `argv` (a gmvh command run in-process, such as a stage of `gmvh demo`) as the
    command of what this thread writes meanwhile; the process's own is kept as `called_by`."""
    before = getattr(_CALLED, "argv", None)
    _CALLED.argv = list(argv)
    try:
        yield
    finally:
        _CALLED.argv = before


# a stage of `gmvh demo` run in a child process (`python -m workbench.cli ...`): JSON of its
# command as a user would run it again and the study's own argv (the child's argv named
# workbench/cli.py, with no `called_by`)
CALLED_ENV = "GMVH_STAGE_OF"


def stage_env(argv: list[str], threads: int) -> dict[str, str]:
    """The environment of a child process that runs `argv` with `threads` torch threads as a
    stage of this process's command: its thread variables, and what makes its files record
    it so, with the line that gives back its numbers (the thread count moves their last
    bits)."""
    threads_env = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    line = ["env", *(f"{k}={v}" for k, v in threads_env.items()), *argv]
    return {**threads_env, CALLED_ENV: json.dumps([line, sys.argv])}


def _stage_of() -> tuple[Any, Any] | None:
    raw = os.environ.get(CALLED_ENV)
    try:
        rec: Any = json.loads(raw) if raw else None
    except ValueError:
        return None
    if isinstance(rec, list) and len(rec) == 2 and all(isinstance(r, list) for r in rec):
        return rec[0], rec[1]
    return None


def provenance() -> dict[str, Any]:
    """What a run folder records: the code (commit, packages), the command and the platform."""
    called = getattr(_CALLED, "argv", None)
    stage = _stage_of()
    command: dict[str, Any] = {"command": sys.argv}
    if called:
        command = {"command": called, "called_by": sys.argv}
    elif stage is not None:
        command = {"command": stage[0], "called_by": stage[1]}
    return {**code_provenance(), **command, "platform": platform.platform()}


@functools.cache
def code_provenance() -> dict[str, Any]:
    """The gmvh commit and package versions (asked once per process): stored with each clip and
    each clip's tracks, so a data set or tracks folder made over several runs shows which code
    made each part. `git_diff` tells apart the changes of two `+dirty` trees (None: clean)."""
    commit, diff = git_state()
    return {"git_commit": commit, "git_diff": diff, "packages": package_versions()}
