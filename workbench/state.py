"""What the user has chosen in the workbench, and its file `sessions/NAME.json`.

Every change goes through a `WorkbenchState.set_*` method, which validates it, saves the session
atomically (so a crash never loses a mark) and then tells the listeners what changed. Logging to
Rerun is a listener: it is a function of the state, never of the GUI.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import re
import threading
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar, cast

from gmvh_core.analysis.known import SESSION_READS_VERSIONS, check_session_version
from gmvh_core.catalog import NAME_RE as MATERIAL_NAME_RE
from gmvh_core.errors import GmvhError
from gmvh_core.io import atomic_write_json, read_json, short, temp_prefix
from gmvh_core.recording import check_roi
from workbench.sources import (
    DENSITY_CLASSES,
    SEEN_SPLITS,
    SIZE_CLASSES,
    UNMARKED,
    is_axis_pair,
)

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2  # 2: `retracked` (written as 1 while it has none; 1 is read too)
READS_VERSIONS = SESSION_READS_VERSIONS
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

RETRACKED_DIR = "tracks"  # re-trackings, beside the session files: tracks/<sha256[:16]>.npz
RETRACKED_RE = re.compile(rf"^{RETRACKED_DIR}/[0-9a-f]{{16}}\.npz$")


def retracked_name(tracks: Any) -> str:
    """The file name a re-tracking is kept under (RETRACKED_RE): its digest's first 16."""
    return f"{RETRACKED_DIR}/{tracks.digest()[:16]}.npz"


# what changed, as told to listeners
CLIP, ROI, AXES, CLASSES, NOTES, FILTER, LOADED, RETRACKED = (
    "clip",
    "roi",
    "axes",
    "classes",
    "notes",
    "filter",
    "loaded",
    "retracked",
)


@dataclass
class Session:
    """One saved workbench session (`sessions/NAME.json`, schema version 2)."""

    run: str  # the RUN folder
    data: str | None = None  # DATA override (None: the run's own)
    tracks: str | None = None  # TRACKS override (None: the run's own)
    clip: str | None = None  # the clip shown, "material/clip"
    material_filter: str | None = None  # only clips of this material in the picker
    rois: dict[str, list[int]] = field(default_factory=dict)  # clip key -> x, y, w, h (pixels)
    axis_pair: list[int] = field(default_factory=lambda: [0, 1])  # latent dims (i, j)
    size_class: dict[str, str] = field(default_factory=dict)  # material -> small/medium/large
    density_class: dict[str, str] = field(default_factory=dict)  # material -> light/medium/heavy
    notes: str = ""  # free text
    # clip key -> its re-tracking in the workbench, a file beside the session file
    retracked: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """As saved: schema version 1 while it holds no re-tracking (an earlier gmvh reads
        it, a collaborator's too), 2 with one."""
        d = asdict(self)
        if not d["retracked"]:
            return {"schema_version": 1, **{k: v for k, v in d.items() if k != "retracked"}}
        return {"schema_version": SCHEMA_VERSION, **d}

    @classmethod
    def from_json(cls, d: Any, where: Path) -> Session:
        if not isinstance(d, dict):
            raise GmvhError(where, "a session must be a JSON object")
        version = check_session_version(d, where)
        if version < 2 and "retracked" in d:
            raise GmvhError(where, "'retracked' is a key of schema version 2, not 1")
        # (an export's provenance: what wrote it; the version: to_json says it again)
        d = {k: v for k, v in d.items() if k not in ("provenance", "schema_version")}
        unknown = sorted(set(d) - set(cls.__dataclass_fields__))
        if unknown:
            raise GmvhError(where, f"unknown keys: {', '.join(unknown)}")
        if not isinstance(d.get("run"), str):
            raise GmvhError(where, "'run' must be the path of a run folder (a string)")
        session = cls(**d)
        session.validate(where)
        return session

    def validate(self, where: Path | str) -> None:
        """Check types and values; the message names the key and says what is wrong."""
        for key in ("data", "tracks", "clip", "material_filter"):
            if getattr(self, key) is not None and not isinstance(getattr(self, key), str):
                raise GmvhError(where, f"'{key}' must be a string or null")
        if not isinstance(self.notes, str):
            raise GmvhError(where, "'notes' must be a string")
        if not is_axis_pair(self.axis_pair):
            raise GmvhError(
                where, f"'axis_pair' must be two different dims [i, j], not {self.axis_pair!r}"
            )
        _check_marks(self.size_class, SIZE_CLASSES, "size_class", where)
        _check_marks(self.density_class, DENSITY_CLASSES, "density_class", where)
        if not isinstance(self.rois, dict):
            raise GmvhError(where, "'rois' must map clip keys to [x, y, w, h]")
        for key, roi in self.rois.items():
            if not (isinstance(roi, list) and len(roi) == 4 and all(type(v) is int for v in roi)):
                raise GmvhError(where, f"rois[{key!r}] must be four integers x, y, w, h")
            if roi[2] <= 0 or roi[3] <= 0 or roi[0] < 0 or roi[1] < 0:
                raise GmvhError(where, f"rois[{key!r}] = {roi}: needs x, y >= 0 and w, h > 0")
        if not isinstance(self.retracked, dict):
            raise GmvhError(where, "'retracked' must map clip keys to tracks files")
        for key, name in self.retracked.items():
            if not (isinstance(name, str) and RETRACKED_RE.fullmatch(name)):
                raise GmvhError(
                    where, f"retracked[{key!r}] = {name!r}: not a file name the workbench "
                    f"writes ({RETRACKED_DIR}/<16 hex digits>.npz)",
                )  # fmt: skip


def _check_marks(marks: Any, allowed: tuple[str, ...], key: str, where: Path | str) -> None:
    if not isinstance(marks, dict):
        raise GmvhError(where, f"'{key}' must map material names to classes")
    for material, value in marks.items():
        if not MATERIAL_NAME_RE.fullmatch(material):  # (shown in the panel and the report)
            raise GmvhError(where, f"'{key}': {short(repr(material), 80)} is no material name "
                            "(snake_case ASCII, as the catalog's)")  # fmt: skip
        if value not in allowed + (UNMARKED,):
            raise GmvhError(
                where,
                f"{key}[{material!r}] = {value!r}: choose from {', '.join(allowed + (UNMARKED,))}",
            )


def typed_session_name(typed: str) -> str:
    """A session name as typed in the panel or given as `--session`: a file name typed whole,
    `walk.json`, is the session `walk`."""
    name = typed.strip()
    return name[: -len(".json")] if name.lower().endswith(".json") else name


def session_path(sessions_dir: str | Path, name: str) -> Path:
    if not NAME_RE.fullmatch(name):  # (match's `$` would let a trailing newline through)
        raise GmvhError(
            None,
            f"session name {name!r}: use letters, digits, '_', '-', '.', starting with a "
            "letter or digit (64 at most)",
        )
    if Path(sessions_dir).exists() and not Path(sessions_dir).is_dir():
        raise GmvhError(sessions_dir, "not a folder: sessions are saved in a folder (give "
                        "--sessions-dir a folder)")  # fmt: skip
    path = Path(sessions_dir) / f"{name}.json"
    if path.is_dir():  # (it was taken for no session yet, and the first save failed)
        raise GmvhError(path, "a folder, not a session file: give another session name")
    return path


def load_session(sessions_dir: str | Path, name: str) -> Session:
    path = session_path(sessions_dir, name)
    return Session.from_json(read_json(path), path)


def save_session(sessions_dir: str | Path, name: str, session: Session) -> Path:
    """Write the session as NAME: through a symlink to the file it names, with the file's own
    permissions (the rename replaced a link with a file, the shared session kept its old
    marks, and a private session's file became readable by everyone)."""
    path = session_path(sessions_dir, name)
    session.validate(path)
    target = path.resolve() if path.is_symlink() else path
    mode = target.stat().st_mode & 0o7777 if target.is_file() else None
    atomic_write_json(target, session.to_json(), mode)
    return path


def _resolved(path: str | None) -> Path | None:
    return Path(path).resolve() if path else None


def adopt_run(session: Session, run: Path, path: Path) -> str | None:
    """A session belongs to one run: one saved for another run that is still there is refused
    (its file would take this run's changes); one whose run is gone is adopted by `run`."""
    here = run.resolve()
    if Path(session.run).resolve() == here:
        return None
    if Path(session.run).is_dir():
        raise GmvhError(
            path, f"saved for the run {session.run}, not {here}: open it with that run, or give "
            "another --session",
        )  # fmt: skip
    message = f"{path}: saved for the run {session.run}, which is gone; now this run's"
    log.warning("%s", message)
    session.run = str(here)
    return message


Listener = Callable[[str], None]
F = TypeVar("F", bound=Callable[..., Any])


def _locked(method: F) -> F:
    """One change at a time: viser runs GUI callbacks on a thread pool, and a change reads the
    session it replaces, so two at once would lose one of them."""

    @functools.wraps(method)
    def wrapper(self: WorkbenchState, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return method(self, *args, **kwargs)

    return cast(F, wrapper)


SESSION_LOCK_WAIT_S = 5.0  # how long an edit waits for another workbench's save of the file


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock (`.NAME.json.lock` beside the session file) while a session is
    checked and written, so that two workbenches (processes) on one session cannot both pass
    the check and the second overwrite the first. Waits up to SESSION_LOCK_WAIT_S for the
    other's save (a workbench stopped mid-save must not freeze this one), then refuses. Where
    no lock can be had (a folder this user cannot write a lock file in, a file system without
    locks) none is held, and the check alone guards the file, as before."""
    from gmvh_core.io import flock_within

    lock = path.with_name(temp_prefix(path.name, "lock") + "lock")
    f = None
    for mode in ("a", "r"):  # (another user's lock file in a shared folder: read-only will do)
        try:
            f = open(lock, mode)  # noqa: SIM115 - held open for the lock's span
            break
        except OSError:
            continue
    if f is None:
        yield
        return
    with f:
        try:
            got = flock_within(f, path.parent, SESSION_LOCK_WAIT_S, say=False)
        except OSError as exc:  # (ENOLCK, EOPNOTSUPP: a network file system without locks)
            log.debug("%s: not locked (%s)", lock, exc)
            got = None
        if got is False:
            raise GmvhError(path, f"session not saved: another workbench has held it for "
                            f"{SESSION_LOCK_WAIT_S:g} s (Load it again, or Save as another "
                            "name)")  # fmt: skip
        yield  # (unlocked when the file closes)


def _as_saved(session: Session) -> Any:
    """The session as its file reads back (JSON turns tuples into lists)."""
    return json.loads(json.dumps(session.to_json()))


def _on_disk(path: Path) -> Any:
    """The session file's JSON as it is now (None: no file, or not readable as JSON)."""
    try:
        return read_json(path) if path.is_file() else None
    except GmvhError:
        return None


class WorkbenchState:
    """The session being edited, checked against the run it belongs to, saved on every change."""

    def __init__(
        self,
        session: Session,
        name: str,
        sessions_dir: str | Path,
        run_data: Any,
        autosave: bool = True,
    ) -> None:
        self.session = session
        self.name = name
        self.sessions_dir = Path(sessions_dir)
        self.run = run_data  # workbench.sources.RunData
        self.autosave = autosave
        self.listeners: list[Listener] = []
        self._lock = threading.RLock()
        # (the name is checked now, not at the first save)
        path = session_path(self.sessions_dir, name)
        # what the panel's status and an export's report say of this session (its marks of
        # materials not in the data set, a run it was adopted from): replaced on each load
        self.session_warnings: list[str] = self._check_against_run(session, path)
        self._disk = _on_disk(path)  # the file as this workbench last read or wrote it

    # ---- reading -------------------------------------------------------------------------
    def classes(self) -> dict[str, tuple[str, str]]:
        """Material -> (size class, density class): the user's marks over the catalog's."""
        out = dict(self.run.classes)
        for m in set(self.session.size_class) | set(self.session.density_class):
            size, density = out.get(m, (UNMARKED, UNMARKED))
            out[m] = (
                self.session.size_class.get(m, size),
                self.session.density_class.get(m, density),
            )
        return out

    def marks_differ(self) -> bool:
        """Whether any of the session's class marks of a material the ranking reads (a seen
        one of the data set) differs from the catalog's class (marks that only repeat the
        catalog, or mark held-out materials, change nothing: the run's own ranking stands)."""
        table = self.run.latents
        if table is None:
            return False  # (no latents: no ranking to change)
        seen = [m for m, part in zip(table.materials, table.splits, strict=True)
                if part in SEEN_SPLITS]  # fmt: skip
        ranked = set(seen or table.materials)  # (the rows sources.rank_axis_pairs reads)
        for m in (set(self.session.size_class) | set(self.session.density_class)) & ranked:
            size, density = self.run.classes.get(m, (UNMARKED, UNMARKED))
            if self.session.size_class.get(m, size) != size:
                return True
            if self.session.density_class.get(m, density) != density:
                return True
        return False

    def held_out(self) -> set[str]:
        """The materials the run held out of training (unseen): their marks rank nothing, as
        in `gmvh embed`."""
        return set(self.run.unseen)

    def clip_keys(self) -> list[str]:
        """The clips in the picker (filtered by material when a filter is set)."""
        return self._keys_of(self.session)

    def _keys_of(self, session: Session) -> list[str]:
        keys = [c.key for c in self.run.dataset.clips]
        f = session.material_filter
        return [k for k in keys if f is None or k.split("/")[0] == f]

    def roi_for(self, key: str) -> list[int] | None:
        if key in self.session.rois:
            return list(self.session.rois[key])
        roi = self.run.clip(key).meta.roi_px
        return [int(v) for v in roi] if roi is not None else None

    @property
    def axis_pair(self) -> tuple[int, int]:
        return self.session.axis_pair[0], self.session.axis_pair[1]

    # ---- changing ------------------------------------------------------------------------
    @_locked
    def set_clip(self, key: str) -> None:
        self.run.clip(key)  # GmvhError if unknown (tracks that cannot be shown are said there)
        self._change(CLIP, clip=key)

    @_locked
    def set_filter(self, material: str | None) -> None:
        if material is not None and material not in self.run.dataset.materials:
            raise GmvhError(None, f"no material {material!r} in the data set")
        self._change(FILTER, material_filter=material)

    @_locked
    def set_roi(self, key: str, roi: list[int]) -> None:
        clip = self.run.clip(key)
        check_roi(roi, clip.meta.width, clip.meta.height, clip.key)
        self._change(ROI, rois={**self.session.rois, key: [int(v) for v in roi]})

    @_locked
    def set_axis_pair(self, i: int, j: int) -> None:
        dim = self.run.latents.dim if self.run.latents is not None else 0
        if i == j or not (0 <= i < dim and 0 <= j < dim):
            raise GmvhError(None, f"axis pair ({i}, {j}) must be two different dims below {dim}")
        self._change(AXES, axis_pair=[int(i), int(j)])

    @_locked
    def set_size_class(self, material: str, value: str) -> None:
        self._check_material(material)
        _check_marks({material: value}, SIZE_CLASSES, "size_class", material)
        self._change(CLASSES, size_class={**self.session.size_class, material: value})

    @_locked
    def set_density_class(self, material: str, value: str) -> None:
        self._check_material(material)
        _check_marks({material: value}, DENSITY_CLASSES, "density_class", material)
        self._change(CLASSES, density_class={**self.session.density_class, material: value})

    @_locked
    def set_notes(self, text: str) -> None:
        self._change(NOTES, notes=str(text))

    @_locked
    def set_retracked(self, key: str, name: str) -> None:
        """Clip `key` is shown with its re-tracking `name` (a file under the sessions folder,
        written before)."""
        self.run.clip(key)
        self._change(RETRACKED, retracked={**self.session.retracked, key: name})

    @_locked
    def drop_retracked(self, key: str) -> None:
        kept = {k: v for k, v in self.session.retracked.items() if k != key}
        self._change(RETRACKED, retracked=kept)

    def retracked_path(self, name: str) -> Path:
        return self.sessions_dir / name

    @_locked
    def save_as(self, name: str) -> Path:
        """Save under a new name; later changes go to that file. Another session of that
        name is never replaced (load it, or pick another name)."""
        target = session_path(self.sessions_dir, name)
        with _file_lock(target):  # (another workbench's check and write wait for this one's)
            if name != self.name and target.is_file():
                raise GmvhError(
                    target, "a saved session of that name exists: load it, or pick another name"
                )
            if name == self.name and self.autosave:
                self._check_unchanged(target)
            path = self._write(name, self.session)
        self.name = name
        log.info("session saved to %s", path)
        return path

    @_locked
    def load(self, name: str) -> None:
        """Replace the session with `sessions/NAME.json` (validated against this run)."""
        path = session_path(self.sessions_dir, name)
        disk = read_json(path)  # the file as read (a hand-written one may leave keys out)
        session = Session.from_json(disk, path)
        adopted = adopt_run(session, Path(self.run.run), path)
        for what in ("data", "tracks"):  # its ROIs and marks were made on those
            saved, here = getattr(session, what), getattr(self.session, what)
            own = self.run.config.get(what)  # (None in a session: the run's own folder)
            if _resolved(saved or own) != _resolved(here or own):
                own = "the run's own"
                raise GmvhError(
                    path, f"saved with --{what} {saved or own}, but this workbench shows "
                    f"{here or own}: open it with that --{what}",
                )  # fmt: skip
        warnings = self._check_against_run(session, path)
        keys = self._keys_of(session)
        if keys and session.clip not in keys:  # (none picked yet: the picker's first, chosen
            session.clip = keys[0]  # here, not by a change the listeners save after the load)
        # (nothing of a refused load is kept: it raised above)
        self.session, self.name, self._disk = session, name, disk
        self.session_warnings = [*([adopted] if adopted else []), *warnings]
        self._notify(LOADED)

    # ---- internals -----------------------------------------------------------------------
    def _change(self, what: str, **values: Any) -> None:
        """Save the changed session first; only once it is saved does it replace the shown one
        (a session that cannot be written leaves the panel and the views as they were)."""
        changed = replace(self.session, **values)
        if self.autosave:
            path = session_path(self.sessions_dir, self.name)
            with _file_lock(path):  # (two workbenches' edits at once: the second is refused)
                self._check_unchanged(path)
                self._write(self.name, changed)
        self.session = changed
        self._notify(what)

    def _write(self, name: str, session: Session) -> Path:
        """Save `session` as NAME and remember it as the file now reads; a path the system
        refuses (a read-only folder, a folder of that name, a full disk) is one line."""
        path = session_path(self.sessions_dir, name)
        try:
            save_session(self.sessions_dir, name, session)
        except OSError as exc:
            raise GmvhError(path, f"session not saved ({exc.strerror or exc})") from None
        self._disk = _as_saved(session)
        return path

    def _check_unchanged(self, path: Path) -> None:
        """Refuse to write over a session file that another workbench (or a hand edit) changed
        since this one last read or wrote it: its marks would be lost."""
        if not path.exists() and not path.is_symlink():  # deleted since: nothing to lose
            if self._disk is not None:
                log.warning("%s: the session file was deleted since it was read; saved anew", path)
            return
        if _on_disk(path) != self._disk:
            raise GmvhError(
                path, "session not saved: the file was changed by another workbench since "
                "this one read it (Load it again, or Save as another name)",
            )  # fmt: skip

    def _notify(self, what: str) -> None:
        for listener in list(self.listeners):
            listener(what)

    def _check_material(self, material: str) -> None:
        if material not in self.run.dataset.materials:
            raise GmvhError(None, f"no material {material!r} in the data set")

    def _check_against_run(self, session: Session, where: Path | str) -> list[str]:
        """A session's values against this run: its clip and ROIs' clips in the data set, each
        ROI inside its clip's frame, its axis pair inside the latent. Returns what is to be
        said of it (kept, but ranking nothing here); a refused one changes nothing."""
        said: list[str] = []
        session.validate(where)
        clips = {c.key: c for c in self.run.dataset.clips}
        if session.clip is not None and session.clip not in clips:
            raise GmvhError(
                where, f"clip {session.clip!r} is not in the data set {self.run.dataset.root}"
            )
        f = session.material_filter
        if f is not None and f not in self.run.dataset.materials:
            raise GmvhError(
                where, f"material_filter {f!r} is not a material of the data set "
                f"{self.run.dataset.root}",
            )  # fmt: skip
        if f is not None and session.clip is not None and session.clip.split("/")[0] != f:
            # (saved between a filter change and the clip change it brings): kept loadable
            log.warning("%s: clip %s is not of material_filter %s; the filter is cleared",
                        where, session.clip, f)  # fmt: skip
            session.material_filter = None
        marked = set(session.size_class) | set(session.density_class)
        unknown = sorted(marked - set(self.run.dataset.materials))
        if unknown:  # kept (a data set may come back), but said: they rank nothing here
            names = ", ".join(unknown)
            message = f"{where}: class marks for materials not in the data set: {names}"
            log.warning("%s", message)
            said.append(message)
        stray = sorted(set(session.rois) - set(clips))
        if stray:
            raise GmvhError(where, f"ROIs for clips not in the data set: {', '.join(stray)}")
        stray = sorted(set(session.retracked) - set(clips))
        if stray:
            raise GmvhError(where, f"re-trackings of clips not in the data set: {', '.join(stray)}")
        for key, roi in session.rois.items():
            m = clips[key].meta
            check_roi(roi, m.width, m.height, f"{where}: rois[{key!r}]")
        if self.run.latents is not None and max(session.axis_pair) >= self.run.latents.dim:
            raise GmvhError(
                where, f"axis_pair {session.axis_pair} is outside the run's "
                f"{self.run.latents.dim}-D latent",
            )  # fmt: skip
        return said
