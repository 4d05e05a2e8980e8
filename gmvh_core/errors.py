"""User-facing errors: one line that names the file and the problem."""

from __future__ import annotations

import errno
import threading
from pathlib import Path


class GmvhError(Exception):
    """An error caused by the user's input; the CLI prints it as one line and exits non-zero."""

    def __init__(self, where: str | Path | None, problem: str) -> None:
        self.where = str(where) if where is not None else None
        self.problem = problem
        super().__init__(f"{self.where}: {problem}" if self.where else problem)

    def __reduce__(self) -> tuple[type[GmvhError], tuple[str | None, str]]:
        # rebuilt from both fields, so an error raised in a worker process reaches the CLI whole
        return (type(self), (self.where, self.problem))


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`), raised as an interrupt so that the same cleanup runs as for Ctrl-C.
    Unlike Ctrl-C it reaches only this process, not the commands it started."""


# set by the CLI's SIGTERM handler with the Terminated it raises: Python prints and ignores an
# exception raised in a __del__ or weakref callback (tqdm's), so the command went on and
# exited 0; a command, and a study between its stages, stop on it as well
TERMINATED = threading.Event()


REPEAT_S = 5.0  # a stop signal this soon after the first is let pass (see _stopping)
_FIRST_STOP: list[float] = []  # when this command got its first SIGINT or SIGTERM


def terminate(signum: int, frame: object) -> None:
    """The SIGTERM handler of a command (the CLI's, and each torchrun rank's): `kill` cleans
    up as Ctrl-C does, a Terminated (a KeyboardInterrupt) raised so that temporary files are
    removed on the way out, and TERMINATED set should that raise be swallowed."""
    TERMINATED.set()
    _stopping(Terminated)


def interrupt(signum: int, frame: object) -> None:
    """The SIGINT handler of a command: Ctrl-C raises KeyboardInterrupt, as Python's own."""
    _stopping(KeyboardInterrupt)


def _stopping(kind: type[KeyboardInterrupt]) -> None:
    """Raise `kind`, unless this command was stopped less than REPEAT_S ago: one signal is
    enough, and a second that comes with it (`timeout` signals the command and its process
    group; torchrun sends SIGTERM to ranks that had the group's Ctrl-C) raised inside the
    first one's cleanup, leaving a temporary file and a traceback. A later one raises again
    (the first's KeyboardInterrupt may have been swallowed, in a __del__ or a callback)."""
    import time

    now = time.monotonic()
    if _FIRST_STOP and now - _FIRST_STOP[0] < REPEAT_S:
        return
    _FIRST_STOP[:] = [now]
    raise kind


def new_command_signals() -> None:
    """A command starts: no stop signal yet (a study's stage commands keep the study's)."""
    TERMINATED.clear()
    _FIRST_STOP.clear()


INTERRUPTED = "gmvh: interrupted; finished results are kept, nothing half-written"


FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)  # a disk or quota full, a file-size limit


def os_error_line(exc: OSError) -> str:
    """A path the system refused (not writable, not there, a file for a folder) as one line:
    the file it names and the system's reason."""
    name = exc.filename
    if exc.errno in FULL and exc.filename2 is not None:  # (a copy's: the file being written)
        name = exc.filename2
    where = f"{name}: " if name is not None else ""
    return f"{where}{exc.strerror or exc}"


def torch_load_problem(exc: BaseException) -> str:
    """A `torch.load` failure as one line: its type and first line. torch's own text runs to
    many lines and suggests weights_only=False, which is not for a file of unknown origin: that
    advice is replaced by what it means."""
    first = (str(exc).strip().splitlines() or [""])[0]
    first = first.split(". ")[0].rstrip(".")[:160]  # its first sentence, not cut inside one
    if "weights only" in first.lower() or "weights_only" in first:
        first = "not a weights-only file"
    return f"{type(exc).__name__}: {first}"
