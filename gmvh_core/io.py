"""Atomic writes: every file and folder appears complete or not at all."""

from __future__ import annotations

import contextlib
import contextvars
import errno
import io
import json
import math
import os
import re
import shutil
import stat
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")
# the renames an `atomic_group` holds back: (temporary file, final path), in write order
_GROUP: contextvars.ContextVar[list[tuple[Path, Path]] | None] = contextvars.ContextVar(
    "gmvh_atomic_group", default=None
)
# what np.load raises on a missing, truncated or foreign .npz (a cut zip is BadZipFile or EOFError)
NPZ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def npz_problem(exc: BaseException) -> str:
    """What was wrong with an .npz that np.load(allow_pickle=False) refused, in gmvh's words
    (numpy's own advice for pickled data is to load it unsafely, which gmvh never does)."""
    text = str(exc)
    if "Object arrays cannot be loaded" in text:  # (an .npz of Python objects)
        return "it holds pickled Python objects, which gmvh never loads: not a file gmvh wrote"
    if "pickled" in text:  # (numpy's answer to any file that is neither .npz nor .npy)
        return "not an .npz file (corrupt, or another kind of file)"
    return text


# the file that marks each kind of gmvh output folder (recording.DATASET_NAME,
# tracking.dataset.CONFIG_NAME, learn.train.SPLIT_NAME: those modules import this one)
DATASET_MARKER = "dataset.json"
TRACKS_MARKER = "tracking.json"  # (tracking/dataset.CONFIG_NAME)
FOLDER_MARKERS = {
    DATASET_MARKER: "a data set",
    TRACKS_MARKER: "a tracks folder",
    "split.json": "a training run",
}


def nested(a: str | Path, b: str | Path) -> bool:
    """Whether two paths are the same folder or one lies inside the other (resolved)."""
    ra, rb = Path(a).resolve(), Path(b).resolve()
    return ra == rb or ra in rb.parents or rb in ra.parents


@contextlib.contextmanager
def removed_if_unfinished(folder: str | Path, finished: Callable[[Path], bool]) -> Iterator[None]:
    """Run the block; should it fail, remove `folder` if the block's run created it and
    `finished(folder)` says nothing in it is complete (a first run leaves no skeleton), and
    the parent folders it made for it, as long as they are empty (`--out new/a/b`). A folder
    that was there but empty (`mkdir out` first) is emptied again instead: a failed first
    track left its tracking.json there, which then refused other settings as "tracks made"."""
    folder = Path(folder)
    created = not folder.exists()
    was_empty = not created and folder.is_dir() and not any(folder.iterdir())
    made = [p for p in Path(os.path.abspath(folder)).parents if not p.exists()]  # innermost first
    try:
        yield
    except BaseException:
        if (created or was_empty) and folder.is_dir() and not finished(folder):
            if was_empty:
                for entry in folder.iterdir():
                    if entry.is_dir() and not entry.is_symlink():
                        shutil.rmtree(entry, ignore_errors=True)
                    else:
                        entry.unlink(missing_ok=True)
            else:
                shutil.rmtree(folder, ignore_errors=True)
            for parent in made:
                try:
                    parent.rmdir()  # (only if empty: something else may have been put there)
                except OSError:
                    break
        raise


def check_out_folder(
    out: str | Path,
    marker: str,
    inputs: Iterable[str | Path] = (),
    flag: str = "--out",
    own: Iterable[str] = (),
) -> None:
    """Refuse an output folder that would overwrite or mix with the user's other data: one of
    the command's inputs (or a folder inside or around one), a file, a folder that holds
    another kind of gmvh output, one inside a data set or tracks folder, or a folder of other
    files (visible ones) without `marker`, the file this command's output carries. `own`: the
    names its output may hold before `marker` is written (a run stopped early)."""
    from gmvh_core.errors import GmvhError

    out = Path(out)
    if out.is_symlink() and not out.exists():  # (it said "File exists" when made)
        raise GmvhError(out, f"{flag} is a symlink to {os.readlink(out)}, which is not there: "
                        "make that folder, or give another")  # fmt: skip
    target = out.resolve()
    for src in inputs:
        if nested(target, src):
            raise GmvhError(out, f"{flag} must be a folder apart from the input {src}")
    if target.exists() and not target.is_dir():
        raise GmvhError(out, f"{flag} exists and is not a folder")
    for parent in target.parents:  # (a file where a folder above it must go: "File exists")
        if parent.exists():
            if not parent.is_dir():
                raise GmvhError(out, f"{parent} is a file, not a folder: {flag} cannot go there")
            break
    # a data set's folders are its materials and clips (a run's may hold runs: ablations)
    around = output_around(target, (DATASET_MARKER, TRACKS_MARKER))
    if around is not None:
        parent, marker, _ = around
        what = "the data set" if marker == DATASET_MARKER else "the tracks folder"
        raise GmvhError(out, f"{flag} lies inside {what} {parent}; give a folder outside it")
    for name, kind in FOLDER_MARKERS.items():
        if name != marker and (target / name).is_file():
            raise GmvhError(out, f"holds {kind} ({name}); choose another {flag}")
    if target.is_dir() and not (target / marker).is_file():
        skip = {marker, *own}
        theirs = sorted(p.name for p in target.iterdir() if p.name[0] != "." and p.name not in skip)
        if theirs:
            named = ", ".join(theirs[:3]) + (
                f" and {len(theirs) - 3} more" if len(theirs) > 3 else ""
            )
            raise GmvhError(out, f"holds other files ({named}) and no {marker}: choose a new or "
                            f"empty folder for {flag}")  # fmt: skip
    # (before any work: a folder that takes no file failed only when the first was written)
    check_can_make(target, out, flag)


def check_can_make(target: Path, named: Path, flag: str) -> None:
    """GmvhError (naming `named`) when `target`, or the nearest folder above it that exists,
    takes no new file."""
    nearest = next((p for p in (target, *target.parents) if p.is_dir()), None)
    if nearest is not None:
        _probe_writable(nearest, named, flag)


def feed_file(h: Any, path: Path) -> None:
    """Feed a file's bytes to the hash `h`, 1 MiB at a time; GmvhError naming it if unreadable."""
    from gmvh_core.errors import GmvhError

    check_regular(path)  # (a FIFO video.mp4 hung a repeat `gmvh track` and `gmvh train` here)
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise GmvhError(path, f"unreadable ({exc.strerror})") from None


def check_writes_into(folder: str | Path, command: str, what: str) -> None:
    """GmvhError, before any work, when `command` is to write `what` into the existing
    `folder` (a run) and it takes no new file: a read-only share, another user's run. (It
    failed at the first file written, after minutes of work, naming a temporary file.)"""
    from gmvh_core.errors import GmvhError

    exc = _probe(folder)
    if exc is None or isinstance(exc, FileNotFoundError | NotADirectoryError):
        return  # (writable, or not there: the command says what is missing)
    raise GmvhError(folder, f"cannot write in it ({exc.strerror or exc}): `{command}` writes "
                    f"{what} into the run folder; copy the run to a folder you can write, "
                    "and give that")  # fmt: skip


def _probe(folder: str | Path) -> OSError | None:
    """Why `folder` takes no new file (tried with an empty temporary file, removed at once),
    or None: it does."""
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".gmvh-probe-"):
            return None
    except OSError as exc:
        return exc


def _probe_writable(folder: Path, named: Path, flag: str) -> None:
    """GmvhError (naming `named`, the output asked for) when `folder` takes no new file."""
    from gmvh_core.errors import GmvhError

    exc = _probe(folder)
    if exc is not None:
        raise GmvhError(named, f"{flag}: cannot write in {folder} ({exc.strerror or exc})")


def output_around(
    path: Path, markers: Iterable[str] = tuple(FOLDER_MARKERS), itself: bool = False
) -> tuple[Path, str, str] | None:
    """The nearest folder above `path` (or `path` itself, with `itself`) that holds one of
    `markers`: (that folder, its marker, its FOLDER_MARKERS kind); None when there is none."""
    target = path.resolve()
    for parent in (target, *target.parents) if itself else target.parents:
        for marker in markers:
            if (parent / marker).is_file():
                return parent, marker, FOLDER_MARKERS[marker]
    return None


def check_not_inside_outputs(path: Path, flag: str) -> None:
    """Refuse a file path inside a data set, tracks folder or run (FOLDER_MARKERS): their
    folders are what gmvh reads, not where a user's own files go."""
    from gmvh_core.errors import GmvhError

    around = output_around(path)
    if around is not None:
        parent, marker, kind = around
        raise GmvhError(path, f"{flag} lies inside {kind} {parent} ({marker}): give a file "
                        "outside it")  # fmt: skip


def check_replaces_own(path: Path, ours: Callable[[Path], bool], what: str, flag: str) -> None:
    """Refuse, before any work, an output file that exists and is not `what` (`ours(path)` is
    false): a user's file that has the name is never replaced."""
    from gmvh_core.errors import GmvhError

    if path.exists() and not ours(path):
        raise GmvhError(path, f"exists and is not {what}: give a new file for {flag}")


def check_out_file(path: str | Path, flag: str = "--out", probe: bool = False) -> None:
    """Refuse, before any work, an output file path that is a folder or lies under a file;
    with `probe`, also one whose nearest existing folder takes no new file (tried with an
    empty temporary file, removed at once: a command's own check before its work)."""
    from gmvh_core.errors import GmvhError

    path = Path(path)
    if path.is_dir():
        raise GmvhError(path, f"{flag} is a folder; give a file path")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise GmvhError(path, f"{parent} is a file, not a folder")
            if probe:
                _probe_writable(parent, path, flag)
            break


def umask() -> int:
    """This process's umask, read without changing it (os.umask would, for every thread)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def _made_in(final: Path, make: Callable[[], T]) -> T:
    """`make()`, which makes a temporary file or folder beside `final`, with its errors naming
    the user's folder or `final`, not the temporary name (`.x.json.k7mbjdup.tmp: Permission
    denied`): a folder not writable (its permissions, or a read-only file system), or a full
    disk with no inode left."""
    from gmvh_core.errors import GmvhError

    try:
        return make()
    except PermissionError:
        why = "permission denied): write elsewhere, or make it writable"
    except OSError as exc:
        if exc.errno == errno.EROFS:
            why = "a read-only file system): write elsewhere"
        elif exc.errno is not None:  # (a full disk, or a place that takes no new file:
            # `publish /proc/pub` named `.pub._npi7i7j.partial`)
            raise OSError(exc.errno, exc.strerror, str(final)) from None
        else:
            raise
    raise GmvhError(final.parent, f"folder not writable ({why}")


NAME_MAX = 255  # bytes of one file name (Linux's file systems, macOS's)
RANDOM_CHARS = 8  # tempfile's random part of a name


def temp_prefix(name: str, suffix: str) -> str:
    """tempfile's prefix for a temporary beside the file or folder `name`: `.NAME.`, NAME cut
    so that the temporary's whole name (`suffix` and the random part more) fits NAME_MAX
    bytes. (A 250-byte --out name was refused "File name too long" after all the work, its
    temporary's name being 14 bytes longer.)"""
    room = NAME_MAX - 2 - RANDOM_CHARS - len(os.fsencode(suffix))
    while len(os.fsencode(name)) > room:
        name = name[:-1]
    return f".{name}."


def _tmp_name(path: Path) -> Path:
    def make() -> tuple[int, str]:
        prefix = temp_prefix(path.name, ".tmp")
        return tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=path.parent)

    fd, name = _made_in(path, make)
    try:  # mkstemp makes the file owner-only: give it the mode any new file gets
        os.fchmod(fd, 0o666 & ~umask())
    finally:
        os.close(fd)
    return Path(name)


def atomic_write_bytes(path: str | Path, data: bytes, mode: int | None = None) -> Path:
    """Write `data` to `path` via a temporary file in the same folder and a rename (`mode`:
    its permission bits, set before the rename; else the umask's)."""
    path = Path(path)
    check_out_file(path, "output")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    try:
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            if mode is not None:
                os.chmod(tmp, mode)
        except OSError as exc:  # (a full disk's write names no file: name the one being made)
            if exc.filename is not None or exc.errno is None:
                raise
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        group = _GROUP.get()
        if group is not None:  # (written and synced: only the rename waits for the group)
            group.append((tmp, path))
            return path
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def atomic_group() -> Iterator[None]:
    """The files `atomic_write_*` writes inside the block appear together when it ends, or
    none of them when it raises (a full disk, Ctrl-C): each is written and synced to its
    temporary file at once, and only the renames wait. A group inside a group is the outer
    one's. Readers see the earlier files until the end: what the block writes it cannot read
    back."""
    if _GROUP.get() is not None:
        yield
        return
    pending: list[tuple[Path, Path]] = []
    token = _GROUP.set(pending)
    try:
        yield
    except BaseException:
        for tmp, _ in pending:
            tmp.unlink(missing_ok=True)
        raise
    finally:
        _GROUP.reset(token)
    for k, (tmp, final) in enumerate(pending):
        try:
            os.replace(tmp, final)
        except BaseException:  # (renames in one folder do not fail for want of space)
            for left, _ in pending[k:]:
                left.unlink(missing_ok=True)
            raise


def atomic_write_text(path: str | Path, text: str, mode: int | None = None) -> Path:
    """`text` as UTF-8. A path's bytes that are not UTF-8 (Python holds them as surrogates,
    as os.fsdecode made them) are written back as they were: an estimates.csv naming a video
    under such a folder failed with a traceback after all the work."""
    return atomic_write_bytes(path, text.encode("utf-8", "surrogateescape"), mode)


def atomic_write_json(path: str | Path, obj: Any, mode: int | None = None) -> Path:
    """`obj` as standard JSON: a number that is not finite (NaN, an infinity: "not known")
    is written as null, since JSON has no token for it (Python's NaN made files that other
    languages' parsers refuse). Readers take null where a number may be unknown as NaN.
    (`mode`: as atomic_write_bytes'.)"""
    return atomic_write_text(path, json_text(obj) + "\n", mode)


def json_text(obj: Any, indent: int | None = 2) -> str:
    """`obj` as standard JSON text (see atomic_write_json): for files and printed output."""
    return json.dumps(_finite(obj), indent=indent, allow_nan=False)


DECIMAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf(?:inity)?)",
                     re.IGNORECASE | re.ASCII)  # fmt: skip


def decimal(text: str) -> float:
    """A number written in plain ASCII decimal (1, -0.5, 2.5e-3; nan and inf for their
    checks to name): ValueError for what Python's float takes besides, digit-group
    underscores ("0_05" read as 5) and other scripts' digits (fullwidth "１.５")."""
    cell = text.strip()
    if not DECIMAL.fullmatch(cell):
        raise ValueError(f"could not convert string to float: {text!r}")
    return float(cell)


def number(value: Any) -> float:
    """A number read from JSON that may be unknown: null (or absent: None) is NaN."""
    return math.nan if value is None else float(value)


def _finite(obj: Any) -> Any:
    """`obj` with numpy values as Python's and every non-finite float as None."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_save_npz(path: str | Path, **arrays: Any) -> Path:
    """Save arrays as a compressed `.npz` atomically (no pickled objects inside)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def folder_mode(parent: Path) -> int:
    """The mode a folder made in `parent` by mkdir gets: 0o777 less the umask, and the
    set-group-ID bit of a shared folder's (`chmod g+s`), so that what is made in it later keeps
    the folder's group, as its other members need."""
    inherit = parent.stat().st_mode & stat.S_ISGID
    return (0o777 & ~umask()) | inherit


@contextlib.contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Build a folder under a temporary name; rename it to `final` only if the block succeeds.

    An existing `final` is replaced only after the new folder is complete.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(
        _made_in(
            final,
            lambda: tempfile.mkdtemp(
                prefix=temp_prefix(final.name, ".partial"), suffix=".partial", dir=final.parent
            ),
        )  # fmt: skip
    )
    try:
        with named_in_final(tmp, final):
            tmp.chmod(folder_mode(final.parent))  # (mkdtemp's is owner-only)
            yield tmp
            if final.exists():
                old_suffix = f"old-{os.getpid()}"
                old = final.with_name(temp_prefix(final.name, old_suffix) + old_suffix)
                os.replace(final, old)
                os.replace(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def named_in_final(tmp: str | Path, final: str | Path) -> Iterator[None]:
    """Run the block that fills the temporary folder `tmp` for `final`; an OSError naming one
    of its files (soon gone) is raised as naming that file in `final` (`as_in_final`)."""
    try:
        yield
    except OSError as exc:
        renamed = as_in_final(exc, tmp, final)
        if renamed is None:
            raise
        raise renamed from exc


def as_in_final(exc: OSError, tmp: str | Path, final: str | Path) -> OSError | None:
    """`exc` naming a file of the temporary folder `tmp` (soon gone) as naming the same file in
    `final`, the folder it was being made for (a full disk: "DATA/millet/c000/video.mp4: No
    space left on device", not ".c000.3rwl.partial/video.mp4"), or a full disk's error that
    names no file (a plain write's) as naming `final`; None if it names another file."""
    from gmvh_core.errors import FULL

    tmp, final = Path(tmp), Path(final)
    names = (exc.filename, exc.filename2)
    if exc.errno in FULL and names == (None, None):
        return OSError(exc.errno, exc.strerror, str(final))
    inside = [n is not None and _within(n, tmp) for n in names]
    if not any(inside) or exc.errno is None:
        return None
    a, b = (_final_of(n, tmp, final) if i else n for n, i in zip(names, inside, strict=True))
    return OSError(exc.errno, exc.strerror, a, None, b)  # (the 4th argument is winerror)


def _within(name: Any, folder: Path) -> bool:
    """Whether path `name` is `folder` or lies in it (as written, not resolved: it may be gone)."""
    try:
        a, f = os.path.abspath(os.fsdecode(name)), os.path.abspath(folder)
    except TypeError:  # (a file descriptor, not a path)
        return False
    return os.path.commonpath([a, f]) == f


def _final_of(name: Any, tmp: Path, final: Path) -> str:
    """A path inside `atomic_dir`'s temporary folder as the same path inside `final`."""
    return str(final / Path(os.path.abspath(os.fsdecode(name))).relative_to(os.path.abspath(tmp)))


@contextlib.contextmanager
def scratch_dir(kind: str) -> Iterator[str]:
    """A temporary folder (its path, as TemporaryDirectory gives it) in the system's temporary
    directory, named `gmvh-KIND-PID-*`, removed when the block ends. Those of a process that
    is gone (killed with SIGKILL: a half-converted phone video of hundreds of MB stayed in
    /tmp) are removed first."""
    prefix = f"gmvh-{kind}-"
    for old in Path(tempfile.gettempdir()).glob(f"{prefix}*-*"):
        pid = old.name[len(prefix) :].split("-", 1)[0]
        if pid.isdigit() and old.is_dir() and not old.is_symlink() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    with tempfile.TemporaryDirectory(prefix=f"{prefix}{os.getpid()}-") as name:
        yield name


def _alive(pid: int) -> bool:
    """Whether process `pid` runs (or is another user's: then it is not ours to judge)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_leftovers(root: str | Path, depth: int = 3) -> int:
    """Remove the temporary folders and files (`.NAME.*.partial`, `.NAME.*.tmp`) that
    `atomic_dir` and the atomic writers leave only when their process was killed (SIGKILL, a
    Ray worker stopped inside one), down to `depth` levels under `root`; the count removed.
    Call it only while holding `writing(root)`: no other command's are there then."""
    removed = 0
    level = [Path(root)]
    for _ in range(depth):
        below: list[Path] = []
        for folder in level:
            if not folder.is_dir():
                continue
            for p in folder.iterdir():
                ours = p.name.startswith(".") and p.name.count(".") >= 3  # .NAME.XXXX.suffix
                if p.is_symlink():
                    continue  # (not followed, not removed: not a folder of this command's)
                if ours and p.name.endswith(".partial") and p.is_dir():
                    shutil.rmtree(p)
                    removed += 1
                elif ours and p.name.endswith(".tmp") and p.is_file():
                    p.unlink()
                    removed += 1
                elif p.is_dir() and not p.name.startswith("."):
                    below.append(p)
        level = below
    return removed


def json_loads(text: str) -> Any:
    """json.loads, with every problem of the text a ValueError: arrays nested deeper than
    Python's recursion limit raised RecursionError, a traceback past every caller's check
    (an integer of more than 4300 digits is already a ValueError)."""
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def special_file(path: str | Path) -> str | None:
    """What `path` is where it is there but neither a regular file nor a folder: "a named
    pipe (FIFO)", "a socket" or "a device" (reading a FIFO waits for a writer forever: a FIFO
    as a clip's meta.json hung `gmvh track` until it was killed); else None."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return None


def check_regular(path: str | Path, what: str = "file") -> None:
    """A GmvhError naming `path` where it is a special file (`special_file`), before it is
    read: "a named pipe (FIFO), not a video file". For the files gmvh finds in a folder (a
    clip's, a run's): a file the user names may come through a pipe (`--force <(...)`)."""
    from gmvh_core.errors import GmvhError

    kind = special_file(path)
    if kind is not None:
        raise GmvhError(path, f"{kind}, not a {what}")


def read_json(path: str | Path, pipe_ok: bool = False) -> Any:
    """Read a JSON file (a byte-order mark first is skipped, as Windows editors save one),
    raising GmvhError naming the file on any problem. A special file (`special_file`) is
    refused unless `pipe_ok`: a file the user names may come through a pipe (`--marks
    <(...)`), one gmvh finds in a folder (a clip's meta.json) may not."""
    from gmvh_core.errors import GmvhError

    path = Path(path)
    if not pipe_ok:
        check_regular(path, "JSON file")
    try:
        return json_loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise GmvhError(path, "file not found") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise GmvhError(path, f"not valid JSON ({short(str(exc))})") from None


def read_json_object(path: str | Path) -> dict[str, Any] | None:
    """A JSON object's file, or None where there is no file, it cannot be read or holds
    no object (for records that count as absent then: a run's history or provenance)."""
    from gmvh_core.errors import GmvhError

    try:
        rec = read_json(path) if Path(path).is_file() else None
    except GmvhError:
        return None
    return rec if isinstance(rec, dict) else None


def short(text: str, limit: int = 200) -> str:
    """`text` cut to `limit` characters for a one-line message (a 1 MB CSV cell, a 100 KB name
    was echoed whole)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _lock_file(folder: str | Path, part: str = "") -> Path:
    import hashlib

    where = str(Path(folder).resolve()) + (f"::{part}" if part else "")
    return lock_folder() / f"{hashlib.sha1(os.fsencode(where)).hexdigest()[:16]}.lock"


def _holder(handle: Any) -> str:
    """Who holds a lock file, as its holder wrote it (`command` (process N))."""
    handle.seek(0)
    return handle.read().strip() or "another gmvh command"


def held_by(folder: str | Path, part: str = "") -> str | None:
    """The command `writing` holds `folder` (its `part`) for now, or None: a look, taking
    nothing (a command that reads a folder another is writing can say so)."""
    import fcntl

    try:
        with open(_lock_file(folder, part), encoding="utf-8") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return _holder(handle)
            fcntl.flock(handle, fcntl.LOCK_UN)
    except OSError:  # (never held: no lock file)
        return None
    return None


def lock_folder() -> Path:
    """Where `writing` keeps its lock files: /tmp's `gmvh-locks-<uid>`, whatever TMPDIR says
    (a batch scheduler gives each job a TMPDIR of its own, which would keep two jobs on one
    machine apart from nothing), else the temp directory's."""
    base = Path("/tmp")
    if not (base.is_dir() and os.access(base, os.W_OK | os.X_OK)):
        base = Path(tempfile.gettempdir())
    return base / f"gmvh-locks-{os.getuid()}"


LOCK_GRACE_S = 0.5  # a held lock is tried again this long before a refusal (held_by's look)


def flock_within(handle: Any, folder: str | Path, wait_s: float, say: bool = True) -> bool:
    """An exclusive flock on `handle`, waited for up to `wait_s` (polled; said in the log
    once when `say`): whether it was got."""
    import fcntl
    import logging
    import time

    end = time.monotonic() + wait_s
    said = False
    while True:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= end:
                return False
        if not said and say:
            other = _holder(handle)
            logging.getLogger(__name__).warning(  # (a script's wait said too: at INFO a
                "%s: %s is writing it now; waiting up to %g s", folder, other, wait_s
            )  # notebook showed none, and a call hung for the length of a training)
            said = True
        time.sleep(min(0.2, max(0.0, end - time.monotonic())))


RUN_PARTS = ("evaluate", "embed", "analyze")  # what each writes into a RUN, apart


@contextlib.contextmanager
def writing(
    folder: str | Path, command: str, parts: Iterable[str] = ("",), wait_s: float = 0.0
) -> Iterator[None]:
    """Hold `folder` for one gmvh command: a second command that would write the same folder
    at the same time (two `gmvh train --out RUN`) is refused with a GmvhError naming the
    first, instead of both finishing with one's files under the other's. The lock is an
    advisory flock on a file in `lock_folder()` keyed by the folder's resolved path (no file
    is added to the folder), released when the command ends, however it ends, and the file
    removed then (one a `kill -9` leaves is taken and removed by the next). So it keeps
    apart the commands of one user on one machine, not those of two users of a shared folder
    or of two machines on a network disk.

    `parts` are the folder's parts the command writes, each locked apart ("" the folder
    itself): `gmvh evaluate RUN` holds part "evaluate" only, so `gmvh embed RUN` may run
    beside it (a study's stages do), while `gmvh train` holds every part of RUN.

    With `wait_s` > 0 a held part is waited for up to that long (said once in the log), then
    refused as above."""

    locks = lock_folder()
    try:
        locks.mkdir(mode=0o700, exist_ok=True)
    except OSError:  # (no writable temp directory: run unguarded, as before)
        parts = ()
    with contextlib.ExitStack() as held:
        for part in parts:
            path = _lock_file(folder, part)
            handle = _take_lock(path, folder, wait_s)
            if handle is None:  # (no writable temp directory: run unguarded, as before)
                break
            held.enter_context(handle)
            held.callback(_remove_lock_file, handle, path)  # (before the handle is closed)
            handle.seek(0)
            handle.truncate()
            handle.write(f"`{command}` (process {os.getpid()})")
            handle.flush()
        yield


LOCK_TRIES = 20  # a lock file replaced under a waiter this often in a row is an error


def _take_lock(path: Path, folder: str | Path, wait_s: float) -> Any:
    """The open lock file at `path`, flocked (waited for as `writing` says), or None where it
    cannot be made; a GmvhError naming its holder when it stays held."""
    from gmvh_core.errors import GmvhError

    for _ in range(LOCK_TRIES):
        try:
            handle = open(path, "a+", encoding="utf-8")
        except OSError:
            return None
        # (a command's `held_by` look holds it for an instant: not a writer)
        if not flock_within(handle, folder, max(wait_s, LOCK_GRACE_S), say=wait_s > 0):
            other = _holder(handle)
            handle.close()
            raise GmvhError(folder, f"{other} is writing this folder now: wait for it to end, "
                            "or give another folder")  # fmt: skip
        if _is_file_at(handle, path):
            return handle
        handle.close()  # (its last holder removed it as we waited: take the new one)
    raise GmvhError(folder, f"could not take its lock file {path}: other commands kept "
                    "replacing it; try again")  # fmt: skip


def _is_file_at(handle: Any, path: Path) -> bool:
    """Whether `handle` is still the file at `path` (its last holder removes it on release)."""
    try:
        return os.path.samestat(os.fstat(handle.fileno()), os.stat(path))
    except OSError:
        return False


def _remove_lock_file(handle: Any, path: Path) -> None:
    """Remove a held lock file before its lock is let go, so that lock files do not pile up.
    A command waiting on it then holds a removed file, sees so (_is_file_at) and takes the
    path's new one."""
    if _is_file_at(handle, path):
        with contextlib.suppress(OSError):
            path.unlink()
