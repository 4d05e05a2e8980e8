"""The clip and data-set format (docs/FORMAT.md): read, validate, write atomically."""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import shutil
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.fields import finite_number
from gmvh_core.io import (
    NPZ_ERRORS,
    atomic_dir,
    atomic_save_npz,
    atomic_write_json,
    atomic_write_text,
    check_regular,
    decimal,
    json_loads,
    npz_problem,
    read_json,
    short,
)

log = logging.getLogger(__name__)
FORMAT_VERSION = 1
VIDEO_NAME, FORCE_NAME, META_NAME, TRUTH_NAME = "video.mp4", "force.csv", "meta.json", "truth.npz"
DATASET_NAME, CATALOG_NAME = "dataset.json", "catalog.toml"
UNFINISHED_NAME = ".unfinished.json"  # in DATA while a `gmvh simulate` into it has clips to go
FORCE_COLUMNS = ("t_s", "fx_n", "fy_n")
# a force beyond this (newtons) is no drag any sensor records: read as a corrupt value (1e308
# passed as finite, then overflowed the phase fit and the force scale into NaN)
MAX_FORCE_N = 1e6
# a probe depth (m) and drag speed (m/s) given as a flag lie within these (the density from a
# force divides by depth squared: 1e308 or 1e-300 gave an infinite density with numpy's
# overflow warning); `gmvh ingest` warns of a depth over 0.5 m or a speed over 2 m/s
MIN_DEPTH_M, MAX_DEPTH_M = 1e-4, 10.0
MAX_SPEED_MPS = 100.0
# meta.json's: wider, so that a clip an older gmvh or the Python API wrote with a warning
# still reads; past these no arithmetic on them is sound (1e300 passed `gmvh track`)
META_RANGES = {"depth_m": (1e-9, 1e6), "speed_mps": (1e-9, 1e6), "sim_speed_mps": (1e-9, 1e6)}
EDGES = ("right", "left", "top", "bottom")
# clips "in the same view": frame rates within 2% (29.97 against 30) and longest sides within
# 10% (estimate's view checks, track's mixed-clips warning); ROI corners within 10% of the
# frame and ROI sides within 10% of their own (estimate's)
FPS_TOLERANCE = 0.02
VIEW_TOLERANCE = 0.1
TRUTH_KEYS = (
    "frame_t_s",
    "grain_xy",
    "grain_angle",
    "grain_visible",
    "grain_vertices",
    "grain_radius_px",
    "probe_box_px",
)


def phase_frame_span(start_s: float, end_s: float, fps: float, n_frames: int) -> tuple[int, int]:
    """First and one-past-last frame of a phase from `start_s` to `end_s` after frame 0 (the
    frames on or inside it, within a microsecond), in a video of `n_frames` at `fps`."""
    first = math.ceil(start_s * fps - 1e-6)
    last = math.floor(end_s * fps + 1e-6)
    return max(first, 0), min(last + 1, n_frames)


@dataclass
class ClipMeta:
    """Everything `meta.json` holds (one field per key; see docs/FORMAT.md)."""

    clip_id: str
    material: str
    source: str  # "synthetic" or "real"
    fps: float
    width: int
    height: int
    n_frames: int
    phase_start_s: float
    phase_end_s: float
    video_start_s: float = 0.0
    depth_m: float | None = None
    speed_mps: float | None = None
    sim_speed_mps: float | None = None
    seed: int | None = None
    entry_edge: str = "right"
    roi_px: list[int] | None = None
    px_per_m: float | None = None
    has_force: bool = True
    material_params: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    def frame_time(self, i: int | np.ndarray) -> Any:
        """Time of frame `i` on the force's time axis."""
        return self.video_start_s + np.asarray(i) / self.fps

    def phase_frames(self) -> tuple[int, int]:
        """First and one-past-last frame index inside the constant-velocity phase."""
        start, end = self.phase_start_s - self.video_start_s, self.phase_end_s - self.video_start_s
        return phase_frame_span(start, end, self.fps, self.n_frames)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        return {"format_version": d.pop("format_version"), **d}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: Path) -> ClipMeta:
        if not isinstance(d, dict):
            raise GmvhError(where, "meta.json must hold a JSON object")
        version = d.get("format_version")
        if version != FORMAT_VERSION:
            raise GmvhError(
                where,
                f"format version {version!r} is not supported "
                f"(this gmvh reads version {FORMAT_VERSION})",
            )
        known = {f for f in cls.__dataclass_fields__}
        required = {
            "clip_id",
            "material",
            "source",
            "fps",
            "width",
            "height",
            "n_frames",
            "phase_start_s",
            "phase_end_s",
        }
        missing = sorted(required - d.keys())
        if missing:
            raise GmvhError(where, f"missing keys: {', '.join(missing)}")
        unknown = sorted(d.keys() - known)
        if unknown:
            raise GmvhError(where, f"unknown keys: {', '.join(unknown)}")
        for key, value in d.items():
            _check_type(key, value, where)
        meta = cls(**d)
        meta.validate(where)
        return meta

    def validate(self, where: Path | str) -> None:
        if self.source not in ("synthetic", "real"):
            raise GmvhError(where, f"source must be 'synthetic' or 'real', not {self.source!r}")
        if not (self.fps > 0 and self.width > 0 and self.height > 0 and self.n_frames > 0):
            raise GmvhError(where, "fps, width, height and n_frames must be positive")
        if not self.phase_end_s > self.phase_start_s:
            raise GmvhError(
                where,
                f"phase_end_s ({self.phase_end_s}) must exceed "
                f"phase_start_s ({self.phase_start_s})",
            )
        for key, (low, high) in META_RANGES.items():  # (written and read: no clip gmvh
            value = getattr(self, key)  # writes is refused when read)
            if finite_number(value) and value > 0 and not low <= value <= high:
                raise GmvhError(where, f"{key} must be {low:g}..{high:g}, or null where it is "
                                f"not known, not {value:g}")  # fmt: skip
        if self.entry_edge not in EDGES:
            raise GmvhError(where, f"entry_edge must be one of {EDGES}, not {self.entry_edge!r}")
        if self.roi_px is not None:
            check_roi(self.roi_px, self.width, self.height, where)


_NUMBER = ("fps", "phase_start_s", "phase_end_s", "video_start_s")
_OPT_NUMBER = ("depth_m", "speed_mps", "sim_speed_mps", "px_per_m")
_INT = ("width", "height", "n_frames", "format_version")
_STR = ("clip_id", "material", "source", "entry_edge")


def _check_type(key: str, value: Any, where: Path | str) -> None:
    """One meta.json value against its field's type (numbers finite; bool is not a number)."""
    ok = True
    # (a depth of -0.02 read as a size form needing a size estimate; 0 went into
    # calibration.json as NaN)
    if key in _OPT_NUMBER and finite_number(value) and value <= 0:
        raise GmvhError(where, f"{key} must be > 0, or null where it is not known, not "
                        f"{short(json.dumps(value))}")  # fmt: skip
    if key in _NUMBER or key in _OPT_NUMBER:
        ok = finite_number(value) or (key in _OPT_NUMBER and value is None)
        want = "a finite number"
    elif key in _INT or key == "seed":
        ok = (isinstance(value, int) and not isinstance(value, bool)) or (
            key == "seed" and value is None
        )
        want = "an integer"
    elif key in _STR:
        ok, want = isinstance(value, str), "a string"
    elif key == "has_force":
        ok, want = isinstance(value, bool), "true or false"
    elif key == "roi_px":
        ok = value is None or (
            isinstance(value, list) and len(value) == 4 and all(finite_number(v) for v in value)
        )
        want = "[x, y, w, h] (4 numbers) or null"
    elif key in ("material_params", "extra"):
        ok = isinstance(value, dict) or (key == "material_params" and value is None)
        want = "a JSON object"
    if not ok:
        raise GmvhError(where, f"{key} must be {want}, not {short(json.dumps(value))}")


def check_roi(roi: Iterable[float], width: int, height: int, where: Path | str) -> None:
    x, y, w, h = (float(v) for v in roi)
    if w <= 0 or h <= 0:
        raise GmvhError(where, f"ROI {x:g},{y:g},{w:g},{h:g} has no area (its width and height "
                        "are the last two numbers: x,y,w,h)")  # fmt: skip
    if x < 0 or y < 0 or x + w > width or y + h > height:
        raise GmvhError(
            where, f"ROI {x:g},{y:g},{w:g},{h:g} is not inside the {width}x{height} frame"
        )


TIME_SLACK_S = 1e-6  # force.csv's times are written to the microsecond (format_force_csv)


@dataclass
class Force:
    """A force recording: times (s) and components (N); `resultant` = |(fx, fy)|."""

    t_s: np.ndarray  # [K] float64, strictly increasing
    fx_n: np.ndarray  # [K]
    fy_n: np.ndarray  # [K]

    @property
    def resultant(self) -> np.ndarray:
        return np.hypot(self.fx_n, self.fy_n)

    def resample(self, t0: float, t1: float, n: int) -> np.ndarray:
        """Resultant force linearly resampled on `n` points spanning [t0, t1]: [n] float32.
        A phase may pass the recording's ends by TIME_SLACK_S (force.csv keeps microseconds,
        meta.json the exact frame times); np.interp holds the end values there."""
        if t0 < self.t_s[0] - TIME_SLACK_S or t1 > self.t_s[-1] + TIME_SLACK_S:
            raise GmvhError(
                None,
                f"force covers {self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s, "
                f"not the span {t0:.3f}..{t1:.3f} s it is read over",
            )
        return np.interp(np.linspace(t0, t1, n), self.t_s, self.resultant).astype(np.float32)


def _first_over(values: np.ndarray, limit: float, rows: int) -> tuple[int, float] | None:
    """The first of `rows` rows of `values` holding one over `limit` in size, and that size."""
    size = np.abs(np.asarray(values, dtype=np.float64)).reshape(rows, -1).max(axis=1)
    big = np.flatnonzero(size > limit)
    return (int(big[0]), float(size[big[0]])) if len(big) else None


def check_force_range(newtons: np.ndarray, where: Path | str, lines: Sequence[int],
                      what: str = "line") -> None:  # fmt: skip
    """GmvhError naming the first of `lines` (one per row of `newtons`) whose force is over
    MAX_FORCE_N in size."""
    if (over := _first_over(newtons, MAX_FORCE_N, len(lines))) is not None:
        row, size = over
        raise GmvhError(where, f"{what} {lines[row]}: a force of {size:g} N in size, over "
                        f"{MAX_FORCE_N:g} N: no drag reaches that (a corrupt value?)")  # fmt: skip


# a time beyond this (seconds, either sign) is no clock's: a Unix time is 1.8e9 s (1e308 passed
# as finite, and its differences overflowed with numpy's warning: "one every inf s")
MAX_TIME_S = 1e12


def check_time_range(t_s: np.ndarray, where: Path | str, lines: Sequence[int],
                     what: str = "line") -> None:  # fmt: skip
    """GmvhError naming the first of `lines` whose time is over MAX_TIME_S in size."""
    if (over := _first_over(t_s, MAX_TIME_S, len(lines))) is not None:
        row = over[0]
        raise GmvhError(where, f"{what} {lines[row]}: a time of {float(t_s[row]):g} s, over "
                        f"{MAX_TIME_S:g} s in size: not a time in seconds (corrupt?)")  # fmt: skip


def parse_force_csv(text: str, where: Path | str) -> Force:
    """Parse and validate a `t_s,fx_n,fy_n` CSV (as format_force_csv writes it: every row
    ends with a line end, so a last data row without one was cut short)."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise GmvhError(where, "empty force CSV")
    if len(rows) > 1 and not text.endswith(("\n", "\r")):
        raise GmvhError(where, f"looks truncated: last line ({len(text.splitlines())}) has no "
                        "line end (if the file is complete, end it with a newline)")  # fmt: skip
    header = tuple(c.strip() for c in rows[0])
    if header != FORCE_COLUMNS:
        raise GmvhError(where, f"header must be {','.join(FORCE_COLUMNS)}, got {','.join(header)}")
    numbered = [(k + 1, r) for k, r in enumerate(rows) if k > 0 and r]  # (line, cells)
    body = [r for _, r in numbered]
    line = [k for k, _ in numbered]  # a row's line in the file (blank lines skipped)
    if len(body) < 2:
        raise GmvhError(where, "force CSV has fewer than 2 samples")
    for i, r in enumerate(body):
        if len(r) != 3:
            why = " (decimal commas? write decimal points)" if len(r) > 3 else " (truncated file?)"
            raise GmvhError(where, f"row {line[i]} has {len(r)} columns, expected 3{why}")
    try:
        arr = np.array([[decimal(v) for v in r] for r in body], dtype=np.float64)
    except ValueError:
        for i, r in enumerate(body):  # name the first bad row
            for v in r:
                try:
                    decimal(v)
                except ValueError:
                    cut = " (truncated file?)" if i == len(body) - 1 else ""
                    raise GmvhError(where, f"row {line[i]}: non-numeric value {v!r}{cut}") from None
        raise

    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise GmvhError(where, f"row {line[bad]} has a NaN or infinite value")
    check_force_range(arr[:, 1:], where, line, "row")
    check_time_range(arr[:, 0], where, line, "row")
    dt = np.diff(arr[:, 0])
    if (dt <= 0).any():
        bad = int(np.flatnonzero(dt <= 0)[0])
        raise GmvhError(where, f"time is not strictly increasing at row {line[bad + 1]}")
    return Force(t_s=arr[:, 0], fx_n=arr[:, 1], fy_n=arr[:, 2])


def format_force_csv(force: Force) -> str:
    out = io.StringIO()
    out.write(",".join(FORCE_COLUMNS) + "\n")
    for t, fx, fy in zip(force.t_s, force.fx_n, force.fy_n, strict=True):
        out.write(f"{t:.6f},{fx:.6g},{fy:.6g}\n")
    return out.getvalue()


@dataclass
class Clip:
    """One recording on disk; arrays are loaded on demand."""

    path: Path
    meta: ClipMeta

    @property
    def video_path(self) -> Path:
        return self.path / VIDEO_NAME

    @property
    def force_path(self) -> Path:
        return self.path / FORCE_NAME

    @property
    def truth_path(self) -> Path:
        return self.path / TRUTH_NAME

    @property
    def material(self) -> str:
        return self.meta.material

    @property
    def clip_id(self) -> str:
        return self.meta.clip_id

    @property
    def key(self) -> str:
        """`material/clip`: the clip's place in a data set (and in a tracks folder)."""
        return f"{self.meta.material}/{self.meta.clip_id}"

    def load_force(self) -> Force:
        if not self.meta.has_force:
            raise GmvhError(self.path, "clip has no force recording (video only)")
        check_regular(self.force_path, "force file")
        try:
            text = self.force_path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise GmvhError(self.force_path, "file not found") from None
        except UnicodeDecodeError:
            raise GmvhError(self.force_path, "not a text CSV (not UTF-8)") from None
        return parse_force_csv(text, self.force_path)

    def phase_force(self, n: int = 405) -> np.ndarray:
        """Resultant force over the constant-velocity phase, resampled to `n` samples."""
        try:
            return self.load_force().resample(self.meta.phase_start_s, self.meta.phase_end_s, n)
        except GmvhError as exc:
            raise GmvhError(self.force_path, exc.problem) from None

    def load_truth(self) -> dict[str, np.ndarray]:
        if not self.truth_path.is_file():
            raise GmvhError(self.truth_path, "no ground truth (only synthetic clips have it)")
        try:
            with np.load(self.truth_path, allow_pickle=False) as z:
                truth = {k: z[k] for k in z.files}
        except NPZ_ERRORS as exc:
            raise GmvhError(self.truth_path, f"unreadable ({npz_problem(exc)})") from None
        validate_truth(truth, self.meta, self.truth_path)
        return truth


def validate_truth(truth: dict[str, np.ndarray], meta: ClipMeta, where: Path | str) -> None:
    missing = [k for k in TRUTH_KEYS if k not in truth]
    if missing:
        raise GmvhError(where, f"missing arrays: {', '.join(missing)}")
    f, g = truth["grain_xy"].shape[:2]
    expect = {
        "frame_t_s": (f,),
        "grain_xy": (f, g, 2),
        "grain_angle": (f, g),
        "grain_visible": (f, g),
        "grain_radius_px": (g,),
        "probe_box_px": (f, 4),
    }
    for k, shape in expect.items():
        if truth[k].shape != shape:
            raise GmvhError(where, f"{k} has shape {truth[k].shape}, expected {shape}")
    gv = truth["grain_vertices"]
    if gv.ndim != 3 or gv.shape[0] != g or gv.shape[2] != 2:
        raise GmvhError(where, f"grain_vertices has shape {gv.shape}, expected ({g}, V, 2)")
    if f != meta.n_frames:
        raise GmvhError(
            where, f"{f} frames of truth, but meta.json says the video has {meta.n_frames}"
        )


def load_clip(path: str | Path, check_video: bool = True) -> Clip:
    """Load and validate one clip folder (meta, presence of files, video header)."""
    path = Path(path)
    if not path.is_dir():
        raise GmvhError(path, "clip folder not found")
    meta = ClipMeta.from_json(read_json(path / META_NAME), path / META_NAME)
    clip = Clip(path=path, meta=meta)
    if meta.has_force and not clip.force_path.is_file():
        check_regular(clip.force_path, "force file")
        raise GmvhError(clip.force_path, "file not found (meta.json says has_force)")
    if check_video:
        check_video_of(clip)
    return clip


def check_video_of(clip: Clip) -> None:
    """The clip's video is as its meta.json says (frame size, at least its frames, its frame
    rate), from the video's header: else a GmvhError naming the file."""
    from gmvh_core.video import probe_video

    meta = clip.meta
    info = probe_video(clip.video_path)
    if (info.width, info.height) != (meta.width, meta.height):
        raise GmvhError(
            clip.video_path,
            f"video is {info.width}x{info.height}, meta.json says {meta.width}x{meta.height}",
        )
    if info.n_frames < meta.n_frames:
        raise GmvhError(
            clip.video_path,
            f"video has {info.n_frames} frames, meta.json says {meta.n_frames} (truncated?)",
        )
    if info.fps > 0 and abs(info.fps / meta.fps - 1) > 0.01:  # (the phase is read in s)
        raise GmvhError(
            clip.path / META_NAME,
            f"says {meta.fps:g} fps, the video is {info.fps:g} fps: its phase would be read "
            "at the wrong frames",
        )


def write_clip(
    data_root: str | Path,
    meta: ClipMeta,
    frames: Iterable[np.ndarray] | Path,
    force: Force | None,
    truth: dict[str, np.ndarray] | None = None,
    crf: int = 23,
) -> Clip:
    """Write a clip folder atomically: `frames` are RGB arrays, or the path of an MP4 to copy."""
    from gmvh_core.video import write_video

    meta.has_force = force is not None
    dest = Path(data_root) / meta.material / meta.clip_id
    meta.validate(dest / META_NAME)
    with atomic_dir(dest) as tmp:
        if isinstance(frames, Path):
            shutil.copyfile(frames, tmp / VIDEO_NAME)
        else:
            n = write_video(tmp / VIDEO_NAME, frames, meta.fps, crf=crf)
            if n != meta.n_frames:
                raise GmvhError(dest, f"wrote {n} frames, meta says {meta.n_frames}")
        if force is not None:
            atomic_write_text(tmp / FORCE_NAME, format_force_csv(force))
        if truth is not None:
            validate_truth(truth, meta, tmp / TRUTH_NAME)
            atomic_save_npz(tmp / TRUTH_NAME, **truth)
        atomic_write_json(tmp / META_NAME, meta.to_json())
    return Clip(path=dest, meta=meta)


def clip_exists(data_root: str | Path, material: str, clip_id: str) -> bool:
    """True when a complete clip folder is there (meta.json is written last)."""
    return (Path(data_root) / material / clip_id / META_NAME).is_file()


@dataclass
class Dataset:
    """A data set folder: its clips (sorted by material, clip) and its catalog file."""

    root: Path
    clips: list[Clip]

    @property
    def catalog_path(self) -> Path:
        return self.root / CATALOG_NAME

    @property
    def materials(self) -> list[str]:
        return sorted({c.material for c in self.clips})

    def by_material(self) -> dict[str, list[Clip]]:
        out: dict[str, list[Clip]] = {}
        for c in self.clips:
            out.setdefault(c.material, []).append(c)
        return out

    def clip(self, key: str) -> Clip:
        for c in self.clips:
            if c.key == key:
                return c
        raise GmvhError(self.root, f"no clip {key!r} in this data set")


def init_dataset(root: str | Path, catalog_text: str | None = None) -> Path:
    """Create (or check) a data set folder; write its catalog if given and not yet there."""
    root = Path(root)
    marker = root / DATASET_NAME
    if marker.is_file():
        check_dataset_version(marker)
    else:
        from gmvh_core import __version__

        atomic_write_json(
            marker, {"format_version": FORMAT_VERSION, "created_by": f"gmvh {__version__}"}
        )
    if catalog_text is not None and not (root / CATALOG_NAME).is_file():
        atomic_write_text(root / CATALOG_NAME, catalog_text)
    return root


RUNS_KEPT = 200  # the newest entries of dataset.json's `runs`


def record_run(root: str | Path, entry: dict[str, Any]) -> None:
    """Add what a finished `gmvh simulate` / `gmvh ingest` did (its settings and
    `provenance.provenance()`) to dataset.json's `runs`: which commands made the data set
    (each clip's meta.json holds the code and settings of its own making)."""
    marker = Path(root) / DATASET_NAME
    info = read_json(marker)
    if not isinstance(info, dict):
        raise GmvhError(marker, "not a data set's dataset.json (not a JSON object)")
    runs = info.get("runs")
    kept: list[Any] = list(runs) if isinstance(runs, list) else []
    atomic_write_json(marker, {**info, "runs": [*kept, entry][-RUNS_KEPT:]})


def check_dataset_version(marker: Path) -> None:
    info = read_json(marker)
    version = info.get("format_version") if isinstance(info, dict) else None
    if version != FORMAT_VERSION:
        raise GmvhError(
            marker,
            f"data set format version {version!r} is not supported "
            f"(this gmvh reads version {FORMAT_VERSION})",
        )


def clip_meta_paths(root: Path) -> list[Path]:
    """Every `DATA/<material>/<clip>/meta.json`, sorted, less the hidden leftovers of an
    interrupted write (io.atomic_dir's `.c000.*.partial`, `.c000.old-PID`)."""
    paths = sorted(root.glob(f"*/*/{META_NAME}"))
    return [p for p in paths if not (p.parent.name[:1] == "." or p.parent.parent.name[:1] == ".")]


def first_clip_whose_source(root: Path, test: Callable[[Any], bool]) -> Path | None:
    """The meta.json of the first clip of `root` whose `source` passes `test`: what keeps
    `gmvh simulate` and `gmvh ingest` from mixing recordings and simulated clips. An
    unreadable meta.json is passed over (it is reported where the clip is read)."""
    from gmvh_core.io import read_json

    for path in clip_meta_paths(root):
        try:
            meta = read_json(path)
        except GmvhError:
            continue
        if isinstance(meta, dict) and test(meta.get("source")):
            return path
    return None


def same_recordings(a: str | Path, b: str | Path) -> bool:
    """Whether data set folders `a` and `b` hold the same recordings under the clip names they
    share (one copied from the other, e.g. with its study): at least one clip name in common,
    and every common clip's meta.json and force.csv the same bytes and its other files the
    same sizes. Tracks and runs key clips by name, so this is what makes them valid for both."""
    clips_a = {p.parent.relative_to(a) for p in clip_meta_paths(Path(a))}
    common = clips_a & {p.parent.relative_to(b) for p in clip_meta_paths(Path(b))}
    return bool(common) and all(_same_clip(Path(a) / c, Path(b) / c) for c in common)


WALL_CLOCK_KEYS = ("timings_s",)  # meta.json's `extra` keys that differ run to run
MAKING_KEYS = (*WALL_CLOCK_KEYS, "provenance")  # and the code that made the clip


def meta_of_recording(meta: Any, skip: tuple[str, ...] = MAKING_KEYS) -> Any:
    """A clip's meta.json as read, less its `extra` keys `skip` (by default what tells how it
    was made, not what was recorded: a clip made again the same by a newer gmvh reads the
    same)."""
    if isinstance(meta, dict) and isinstance(meta.get("extra"), dict):
        return {**meta, "extra": {k: v for k, v in meta["extra"].items() if k not in skip}}
    return meta


def clip_identity(clip_dir: Path) -> str:
    """What tells one recording from another under the same clip name, at the cost of reading
    two small files: a digest of its meta.json (`meta_of_recording`), its force.csv's bytes
    and its video's size."""
    import hashlib

    h = hashlib.sha256()
    try:
        check_regular(clip_dir / META_NAME)  # (a FIFO's read waits forever)
        meta = json_loads((clip_dir / META_NAME).read_text(encoding="utf-8-sig"))
    except (OSError, ValueError, GmvhError):  # (a BOM, as an editor saves it, is none)
        meta = None
    h.update(json.dumps(meta_of_recording(meta), sort_keys=True).encode())
    for name in (FORCE_NAME, VIDEO_NAME):
        path = clip_dir / name
        h.update(b"|")
        if path.is_file():
            h.update(path.read_bytes() if name == FORCE_NAME else str(path.stat().st_size).encode())
    return h.hexdigest()[:16]


def _same_clip(a: Path, b: Path) -> bool:
    files_a = {p.name: p for p in a.iterdir() if p.is_file()}
    files_b = {p.name: p for p in b.iterdir() if p.is_file()}
    if files_a.keys() != files_b.keys():
        return False
    for name, pa in files_a.items():
        pb = files_b[name]
        if name in (META_NAME, FORCE_NAME):
            if pa.read_bytes() != pb.read_bytes():
                return False
        elif pa.stat().st_size != pb.stat().st_size:
            return False
    return True


def load_dataset(
    root: str | Path, check_video: bool = False, materials: Iterable[str] | None = None
) -> Dataset:
    """Load and validate a data set folder `DATA/<material>/<clip>/`."""
    root = Path(root)
    if not root.is_dir():
        raise GmvhError(root, "data set folder not found")
    marker = root / DATASET_NAME
    check_regular(marker)
    if not marker.is_file():
        raise GmvhError(root, f"not a gmvh data set (no {DATASET_NAME})")
    check_dataset_version(marker)
    wanted = set(materials) if materials is not None else None
    clips, held = [], set()
    for meta_path in clip_meta_paths(root):
        clip = load_clip(meta_path.parent, check_video=check_video)
        # tracks, caches and runs key a clip by <material>/<clip_id>: the folders must agree
        folder = (meta_path.parent.parent.name, meta_path.parent.name)
        if (clip.material, clip.clip_id) != folder:
            raise GmvhError(
                meta_path,
                f"material/clip_id {clip.material}/{clip.clip_id} do not match its folder "
                f"{folder[0]}/{folder[1]}",
            )
        held.add(clip.material)
        if wanted is None or clip.material in wanted:
            clips.append(clip)
    if wanted is not None and held and wanted - held:
        raise GmvhError(
            root, f"no clips of material(s) {', '.join(sorted(wanted - held))} (the data set "
            f"holds {', '.join(sorted(held))})",
        )  # fmt: skip
    bare = [
        d for d in sorted(root.glob("*/*")) if d.is_dir() and not d.name.startswith(".")
        and not d.parent.name.startswith(".") and not (d / META_NAME).is_file()
    ]  # fmt: skip
    if bare:
        log.warning(
            "%s: %d clip folder(s) without %s skipped (%s%s)", root, len(bare), META_NAME,
            bare[0].relative_to(root), ", ..." if len(bare) > 1 else "",
        )  # fmt: skip
    dangling = [p for p in dangling_links(root)
                if wanted is None or p.relative_to(root).parts[0] in wanted]  # fmt: skip
    if dangling:
        log.warning(
            "%s: %d link(s) to nothing skipped (%s -> %s%s): a drive not mounted, or a folder "
            "moved? Their clips are not read", root, len(dangling),
            dangling[0].relative_to(root), os.readlink(dangling[0]),
            ", ..." if len(dangling) > 1 else "",
        )  # fmt: skip
    if not clips:
        raise GmvhError(root, "data set holds no clips")
    return Dataset(root=root, clips=clips)


def dangling_links(root: Path) -> list[Path]:
    """The material and clip folders of `root` that are symbolic links to nothing, sorted: a
    data set's material linked to a drive not mounted read as one without it (track, train
    and estimate went on over the other materials, exit 0, without a word)."""
    out = []
    for p in sorted([*root.glob("*"), *root.glob("*/*")]):
        hidden = any(part.startswith(".") for part in p.relative_to(root).parts)
        if p.is_symlink() and not p.exists() and not hidden:
            out.append(p)
    return out


def unfinished_mark(root: str | Path) -> tuple[set[str], set[str]]:
    """The clips (MATERIAL/CLIP) of the data set's unfinished mark: those planned, and those
    planned that are not there yet. None of either where there is no mark, or where it is from
    before the marks listed their clips."""

    try:
        rec = json_loads((Path(root) / UNFINISHED_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set(), set()
    return _mark_clips(rec, root)


def _mark_clips(rec: Any, root: str | Path) -> tuple[set[str], set[str]]:
    """unfinished_mark's two sets, of the mark `rec` as read."""

    def names(value: object) -> set[str]:
        if not isinstance(value, list):
            return set()
        return {c for c in value if isinstance(c, str) and c.count("/") == 1}

    if not isinstance(rec, dict):
        return set(), set()
    planned, listed = names(rec.get("planned_clips")), names(rec.get("clips"))
    return planned | listed, {c for c in listed if not clip_exists(root, *c.split("/"))}


def unfinished_note(root: str | Path) -> str | None:
    """Why the data set `root` may hold fewer clips than planned: a `gmvh simulate` into it
    stopped before its last clip (killed, or failed), its clips are still not all there, and
    none writes it now; else None."""
    from gmvh_core.io import held_by

    path = Path(root) / UNFINISHED_NAME
    if not path.is_file() or held_by(root) is not None:
        return None
    try:
        rec = json_loads(path.read_text(encoding="utf-8"))
        every, to_go = _mark_clips(rec, root)  # (the mark as read here, not a second read)
        if every and not to_go:  # (every clip it lists is there now: nothing is missing)
            return None
        clips = sorted(to_go)
        n_go = len(clips) if clips else int(rec["to_simulate"])
        planned = f"{n_go} of {len(every) if every else int(rec['planned'])} planned clips to go"
        if clips:
            planned += f", {', '.join(clips[:2])}{', ...' if len(clips) > 2 else ''}"
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        planned = "its plan unreadable"
    return (f"{root}: a `gmvh simulate` into this data set did not finish ({planned}): its "
            "clips are only those finished; run that simulate again to finish it")  # fmt: skip
