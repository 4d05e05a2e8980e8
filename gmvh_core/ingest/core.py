"""Ingest one real recording (video + optional force CSV) into a data set clip folder."""

from __future__ import annotations

import contextlib
import logging
import math
import re
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.args import ascii_letters
from gmvh_core.catalog import Catalog, load_catalog
from gmvh_core.errors import GmvhError, os_error_line
from gmvh_core.fields import paths_as_given
from gmvh_core.ingest.forcecsv import (
    FORCE_UNITS,
    ColumnMapping,
    WideDrag,
    read_columns_csv,
    read_wide_csv,
)
from gmvh_core.ingest.phase import PhaseRule, detect_phase, resample_force, uniform_grid
from gmvh_core.ingest.videoin import (
    SourceVideo,
    convert_video,
    inspect_video,
    scale_roi,
    span_frames,
    target_size,
)
from gmvh_core.io import check_out_folder, removed_if_unfinished, scratch_dir, writing
from gmvh_core.provenance import code_provenance, provenance
from gmvh_core.recording import (
    CATALOG_NAME,
    DATASET_NAME,
    EDGES,
    TIME_SLACK_S,
    Clip,
    ClipMeta,
    Force,
    check_dataset_version,
    clip_exists,
    clip_meta_paths,
    first_clip_whose_source,
    init_dataset,
    record_run,
    write_clip,
)

log = logging.getLogger(__name__)
LAYOUTS = ("columns", "gm10ts", "gm10ts-avd")
MIN_STORED_SIDE = 8  # pixels across a stored frame, at least (a grid of points needs some)
_SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass
class IngestConfig:
    """One `gmvh ingest` run."""

    video: Path  # the input video (any container and codec PyAV reads)
    material: str  # catalog name of the material
    out: Path  # data set folder DATA (created if missing)
    force: Path | None = None  # force CSV; None: a video-only clip (estimation only)
    clip_id: str | None = None  # clip folder name; None: the video file name without suffix
    catalog: Path | None = None  # catalog TOML when DATA has none; None: the shipped catalog
    layout: str = "columns"  # force CSV layout: "columns", "gm10ts" or "gm10ts-avd"
    row: int = 0  # drag (row, 0-based) of a wide GM10-ts file
    mapping: ColumnMapping = field(default_factory=ColumnMapping)  # columns and time unit
    force_offset_s: float = 0.0  # force time (s) of video frame 0
    first_frame: int = 0  # first video frame to keep (cut a segment, as the paper's 300 frames)
    frames: int | None = None  # number of frames to keep from first_frame; None: to the end
    phase_margin_s: float | None = None  # keep only the phase (both phase flags given, or the
    # ends not given detected from the force) and this much video on each side (estimate's
    # query clip; first_frame and frames are not read then); None: first_frame and frames say
    tare_s: float = 0.0  # subtract the mean fx, fy of the first tare_s seconds (0: no tare)
    phase_start_s: float | None = None  # phase start (force time axis); None: detect
    phase_end_s: float | None = None  # phase end (force time axis); None: detect
    entry_edge: str = "bottom"  # image edge where new grains enter (the arm camera: bottom)
    roi: list[int] | None = None  # tracking ROI x, y, w, h in source-video pixels
    depth_m: float | None = None  # probe depth (m)
    speed_mps: float | None = None  # drag speed (m/s)
    bed: str | None = None  # the bed preparation the drag went through (train --split-by bed)
    max_side: int = 1280  # longest side of the stored video; larger videos are scaled down
    force_rate_hz: float = 100.0  # rate of the stored, resampled force
    overwrite: bool = False  # replace an existing clip of the same id

    def __post_init__(self) -> None:
        paths_as_given(self)


def _check_out(out: Path) -> None:
    """DATA must be absent, a folder without another kind's marker, or a data set of this
    format version."""
    check_out_folder(out, DATASET_NAME, own=[CATALOG_NAME])  # (put there for the first ingest)
    marker = out / DATASET_NAME
    if marker.exists():
        check_dataset_version(marker)


def resolve_catalog(out: Path, catalog: Path | None) -> Catalog:
    """The catalog that governs DATA: DATA/catalog.toml, else `catalog`, else the shipped one."""
    own = out / CATALOG_NAME
    if own.is_file():
        if catalog is not None and catalog.resolve() != own.resolve():
            log.warning("%s has its own catalog: --catalog %s is not used", out, catalog)
        return load_catalog(own)
    return load_catalog(catalog)


def load_force(cfg: IngestConfig) -> tuple[Force | None, dict[str, Any]]:
    """The force record in seconds on its own time axis, and what to note in meta.extra."""
    if cfg.force is None:
        return None, {}
    if cfg.layout not in LAYOUTS:
        raise GmvhError(cfg.force, f"layout must be one of {', '.join(LAYOUTS)}")
    note: dict[str, Any] = {"force_file": cfg.force.name, "layout": cfg.layout}
    note["time_unit"], note["force_unit"] = cfg.mapping.time_unit, cfg.mapping.force_unit
    if cfg.layout == "columns":
        force = read_columns_csv(cfg.force, cfg.mapping)
        note["columns"] = asdict(cfg.mapping)
        note["resultant_only"] = cfg.mapping.force_col is not None
        return tare(force, cfg, note), note
    m = cfg.mapping
    drags = read_wide_csv(
        cfg.force, cfg.layout == "gm10ts-avd", m.time_unit, m.force_unit, m.skip_rows
    )
    if not 0 <= cfg.row < len(drags):
        raise GmvhError(cfg.force, f"--row {cfg.row} is out of range (the file has {len(drags)})")
    drag: WideDrag = drags[cfg.row]
    note.update(row=cfg.row, material_id=drag.material_id, resultant_only=True)
    if drag.params is not None:
        note["params"] = drag.params
    return tare(drag.to_force(), cfg, note), note


def tare(force: Force, cfg: IngestConfig, note: dict[str, Any]) -> Force:
    """Subtract the sensor offset: the mean of the first `cfg.tare_s` seconds (before contact)."""
    return tare_force(force, cfg.tare_s, cfg.force, note)


def tare_force(force: Force, tare_s: float, where: Path | None, note: dict[str, Any]) -> Force:
    """`force` less the mean of its first `tare_s` seconds (0: as it is), noted as `tare_n`."""
    if tare_s <= 0:
        return force
    span = float(force.t_s[-1] - force.t_s[0])
    if tare_s >= span / 2:
        raise GmvhError(
            where,
            f"--tare-s {tare_s:g} is not short of the force record ({span:.3f} s; at most "
            "half of it is taken): it should cover only the time before the probe touches the "
            "grains",
        )
    head = force.t_s < force.t_s[0] + tare_s
    if head.sum() < 2:
        raise GmvhError(where, f"--tare-s {tare_s:g} covers fewer than 2 force samples")
    fx0, fy0 = float(force.fx_n[head].mean()), float(force.fy_n[head].mean())
    note["tare_n"] = [fx0, fy0]
    return Force(t_s=force.t_s, fx_n=force.fx_n - fx0, fy_n=force.fy_n - fy0)


def check_phase_flags(
    cfg: IngestConfig, with_force: bool, t0: float, t1: float, frame_s: float, slack: float = 0.0
) -> None:
    """--phase-start-s/--phase-end-s inside the video span [t0, t1] (the end up to a frame
    past the last one); `slack` widens it (the span estimated from the container's count)."""
    for flag, value, most in (("--phase-start-s", cfg.phase_start_s, t1),
                              ("--phase-end-s", cfg.phase_end_s, t1 + frame_s)):  # fmt: skip
        if value is not None and not t0 - 1e-6 - slack <= value <= most + 1e-6 + slack:
            axis = "on the force's time axis" if with_force else "of video time"
            raise GmvhError(
                cfg.video, f"{flag} {value:g} is outside the video ({t0:.4f}..{most:.4f} s "
                f"{axis})",
            )  # fmt: skip


def plan_phase(
    force: Force | None, cfg: IngestConfig, t0: float, t1: float, frame_s: float = 0.0
) -> tuple[float, float, bool]:
    """Phase start and end on the force's axis inside the video span [t0, t1] (first and last
    frame); detected? A given end up to one frame (`frame_s`) past the last frame, the video's
    duration, is taken as the last frame."""
    start, end, detected = cfg.phase_start_s, cfg.phase_end_s, False
    check_phase_flags(cfg, force is not None, t0, t1, frame_s)
    if force is not None and (start is None or end is None):
        where = cfg.force if cfg.force is not None else cfg.video
        found = detect_phase(force, where, PhaseRule(rate_hz=cfg.force_rate_hz))
        start = found[0] if start is None else start
        end = found[1] if end is None else end
        detected = True
    asked = (t0 if start is None else start, t1 if end is None else end)
    if not asked[1] > asked[0]:
        raise GmvhError(
            cfg.force or cfg.video, f"phase end {asked[1]:.3f} s is not after its start "
            f"{asked[0]:.3f} s",
        )  # fmt: skip
    # (to the nanosecond: a detected time's float noise, 0.7400000000000003, is not kept)
    start, end = round(max(asked[0], t0), 9), round(min(asked[1], t1), 9)
    if not end > start:
        raise GmvhError(
            cfg.force or cfg.video,
            f"phase {asked[0]:.3f}..{asked[1]:.3f} s does not overlap the video "
            f"({t0:.3f}..{t1:.3f} s)"
            + (" (detected: check --force-offset-s and --time-unit, or give the phase with "
               "--phase-start-s and --phase-end-s)" if detected else ""),
        )  # fmt: skip
    if force is not None and cfg.phase_start_s is None:  # (a given start: checked by _ingest
        check_tare(force, cfg.tare_s, start, cfg.force or cfg.video)  # before the transcode)
    if force is not None and cfg.tare_s <= 0:
        warn_untared(force, start, end, cfg.force or cfg.video)
    return start, end, detected


UNTARED_SHARE = 0.3  # a force at rest over this share of the drag's median: an offset?
REST_SAMPLES = 10  # samples before the drag a resting force is read from


def warn_untared(force: Force, start: float, end: float, where: Path | None) -> None:
    """A warning when the force at rest (the first half of the record before the drag's
    phase, before any contact ramp) reads over UNTARED_SHARE of the drag's median resultant:
    a sensor offset that `--tare-s` would take off. It was kept without a word, and the stored
    resultant of (fx + 5 N, fy - 3 N) is not the drag force. (The simulator's clips read
    3-10% there: their probe starts moving at once.)"""
    t = force.t_s
    rest = t < t[0] + 0.5 * (start - t[0])
    drag = (t >= start) & (t <= end)
    if rest.sum() < REST_SAMPLES or not drag.any():
        return
    fx, fy = float(force.fx_n[rest].mean()), float(force.fy_n[rest].mean())
    level = float(np.median(np.hypot(force.fx_n[drag], force.fy_n[drag])))
    if level > 0 and math.hypot(fx, fy) > UNTARED_SHARE * level:
        log.warning("%s: at rest, before the drag (to %.3f s), the force reads fx %.3g N, fy "
                    "%.3g N, %.0f%% of the drag's median %.3g N: an untared sensor? --tare-s T "
                    "subtracts the mean of the record's first T s (the stored resultant of an "
                    "offset force is not the drag's)", where, t[0] + 0.5 * (start - t[0]), fx,
                    fy, 100 * math.hypot(fx, fy) / level, level)  # fmt: skip


def check_tare(force: Force, tare_s: float, start: float, where: Path | None) -> None:
    """The tare window (the force's first `tare_s` s) must end by the phase start `start`
    (on the force's clock): one reaching into the drag lowers the stored force in silence."""
    if tare_s > 0 and float(force.t_s[0]) + tare_s > start:
        raise GmvhError(
            where,
            f"--tare-s {tare_s:g} averages the force up to {force.t_s[0] + tare_s:.3f} s, past "
            f"the drag's phase start {start:.3f} s: the tare must end before the probe touches "
            "the grains (a shorter --tare-s)",
        )  # fmt: skip


def check_coverage(
    force: Force, where: Path, t0: float, t1: float, frame_s: float = 0.0,
    what: str = "the video",
) -> None:  # fmt: skip
    """The force must cover the video t0..t1 (`what`), to within half of its sampling step at
    each end (a sensor that reports each bin at its centre, as the simulator's does, starts
    half a step after frame 0; the end values are held over that gap) or a quarter of a frame
    (`frame_s`: a 1 kHz log starting 4 ms after frame 0 was refused where a 120 Hz one was
    taken), and 2% of a step for the rounding of its times (a 120 Hz log written in ms to 2
    decimals starts at 4.17, not 4.1667 ms), and never more than 50 ms."""
    step = float(np.median(np.diff(force.t_s))) if len(force.t_s) > 1 else 0.0
    slack = min(max(0.52 * step, 0.25 * frame_s), 0.05) + TIME_SLACK_S
    if force.t_s[0] > t0 + slack or force.t_s[-1] < t1 - slack:
        raise GmvhError(
            where,
            f"force covers {force.t_s[0]:.4f}..{force.t_s[-1]:.4f} s, not {what} "
            f"{t0:.4f}..{t1:.4f} s to within {slack * 1e3:.2f} ms at each end (check "
            "--force-offset-s and --time-unit)",
        )


MIN_FORCE_SAMPLES = 20  # force samples over the video below which the curve is not a drag's
COARSE_FRAMES = 3  # force samples further apart than this many frames are warned of


FIX_DROPOUT = "use the frames before or after it (`gmvh ingest --first-frame`, `--frames`)"


LONG_RECORD = 100  # a record this many times the span, sampled coarser than its frames and
# still covering it in a 1000 times finer unit: a clock read in too large a unit?
_FINER = {"s": "ms", "ms": "us", "us": "ns"}  # the time unit a 1000 times finer clock writes


def check_sampling(
    force: Force, where: Path, t0: float, t1: float, frame_s: float, note: dict[str, Any],
    time_unit: str = "s", span: str = "the video", fix: str = FIX_DROPOUT,
    min_samples: int = MIN_FORCE_SAMPLES,
) -> None:  # fmt: skip
    """The force's samples over the video t0..t1: enough of them (a time column in ms read as
    seconds leaves a few), no hole in them longer than a frame and 5 of its steps inside the
    span (a logger's dropout, which the stored curve would bridge with a straight line), and a
    warning when they are further apart than COARSE_FRAMES frames. Notes the sampling step."""
    t = force.t_s
    i0 = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(t, t1, side="left")) + 1, len(t))
    inside = t[i0:i1]  # (with the samples just outside each end)
    # (each hole's part inside the span: one that starts or ends outside counts up to its end)
    holes = np.minimum(inside[1:], t1) - np.maximum(inside[:-1], t0)
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    note["sample_step_s"] = step
    unit = ("; is its time column in milliseconds (--time-unit ms)?"
            if step >= 0.25 and time_unit == "s" else "")  # fmt: skip
    record = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if (next_unit := _FINER.get(time_unit)) and step > frame_s > 0 and \
            record > LONG_RECORD * (t1 - t0) > 0 and record / 1000 >= t1 - t0:  # fmt: skip
        # (read in the finer unit it still covers the video: a 100 Hz log of a 10 min session
        # for a 5 s drag at 240 fps does not, and is taken as seconds)
        # (a 10 kHz log in ms read as seconds: 0.1 s apart over 10,000 s, and a phase given
        # took its first 10 ms stretched over the drag, exit 0)
        raise GmvhError(where, f"the force record spans {record:.4g} s, {record / (t1 - t0):.0f} "
                        f"times {span}'s {t1 - t0:.3g} s, with samples {step:.3g} s apart, "
                        f"coarser than the video's frames: is its time column in {next_unit} "
                        f"(--time-unit {next_unit})? If it is in {time_unit}, cut the record "
                        "to the drag")  # fmt: skip
    n_in = int(((t >= t0) & (t <= t1)).sum())
    if n_in < min_samples:
        raise GmvhError(where, f"only {n_in} force samples over {span}'s {t1 - t0:.3f} s "
                        f"(one every {step:.3g} s): too few for a drag's curve{unit}")  # fmt: skip
    if holes.size and holes.max() > max(5 * step, frame_s):
        k = int(np.argmax(holes))
        raise GmvhError(where, f"the force has no samples from {inside[k]:.3f} to "
                        f"{inside[k + 1]:.3f} s, inside {span} ({t0:.3f}..{t1:.3f} s), "
                        f"where they are {step:.3g} s apart: a dropout, which would be stored "
                        f"as a straight line; {fix}")  # fmt: skip
    if step > COARSE_FRAMES * frame_s > 0:
        log.warning("%s: force samples are %.3g s apart, %.0f video frames: the stored "
                    "curve is interpolated between them%s", where, step, step / frame_s,
                    unit)  # fmt: skip


MAX_CLIP_ID = 200  # characters (ASCII): a clip folder's temporary name adds 18


def clip_id_for(cfg: IngestConfig) -> str:
    raw = cfg.clip_id if cfg.clip_id is not None else cfg.video.stem
    # (a file name's accented letters kept as plain ones: Körner_ü and Körner_ä were both
    # K_rner, the second refused as an existing clip)
    cid = _SAFE_ID.sub("_", raw if cfg.clip_id is not None else ascii_letters(raw)).strip("._")
    if cfg.clip_id is not None and cid != cfg.clip_id:
        plain = _SAFE_ID.sub("_", ascii_letters(raw)).strip("._")
        hint = f": e.g. --clip-id {plain}" if plain and plain != raw else ""
        raise GmvhError(
            None, f"--clip-id {cfg.clip_id!r} may use only ASCII letters, digits, . _ - (and "
            f"must not start or end with . or _){hint}",
        )  # fmt: skip
    if not cid:
        raise GmvhError(cfg.video, f"cannot make a clip id from {raw!r}; give --clip-id")
    if len(cid) > MAX_CLIP_ID:  # (the video was read, then "File name too long" at the write)
        where, what = (None, "--clip-id") if cfg.clip_id is not None else (cfg.video, "its name")
        raise GmvhError(where, f"the clip id from {what} is {len(cid)} characters, over "
                        f"{MAX_CLIP_ID} (the clip's folder is named by it, and a folder's name "
                        "is at most 255 bytes with its temporary name's): give a shorter "
                        "--clip-id")  # fmt: skip
    before = _SAFE_ID.sub("_", raw).strip("._")  # (the id gmvh before session 24 made)
    here = Path(cfg.out) / cfg.material
    if (
        cfg.clip_id is None
        and before
        and before != cid
        and clip_exists(here.parent, cfg.material, before)
        and not (here / cid).exists()
    ):  # a re-ingest keeps the earlier id: a second copy of the recording could go to test
        log.warning("%s: ingested before as clip %s (its accented letters dropped then); kept "
                    "as that clip (--clip-id names it otherwise)", cfg.video, before)  # fmt: skip
        return before
    return cid


def segment(
    cfg: IngestConfig, src: SourceVideo, force: Force | None = None
) -> tuple[int, int | None]:
    """The source frames to keep, `first <= i < stop` (None: to the end)."""
    if cfg.phase_margin_s is not None and None not in (cfg.phase_start_s, cfg.phase_end_s):
        window = phase_window(cfg, src, cfg.phase_margin_s, force=force)
        if window is not None:
            return window
    if cfg.first_frame < 0 or cfg.first_frame >= src.n_frames:
        raise GmvhError(
            src.path, f"--first-frame {cfg.first_frame} is outside its {src.n_frames} frames"
        )
    if cfg.frames is not None and cfg.frames < 1:
        raise GmvhError(None, "--frames must be at least 1")
    if cfg.frames is not None and cfg.first_frame + cfg.frames > src.n_frames:
        log.warning(
            "%s: --frames %d from frame %d asks for more than its %d frames; keeping those there",
            src.path, cfg.frames, cfg.first_frame, src.n_frames,
        )  # fmt: skip
    return cfg.first_frame, None if cfg.frames is None else cfg.first_frame + cfg.frames


def phase_window(
    cfg: IngestConfig, src: SourceVideo, margin_s: float, what: str = "given",
    force: Force | None = None,
) -> tuple[int, int] | None:  # fmt: skip
    """The frames (first, stop) of the phase (`what`: given, or detected) and `margin_s` on
    each side, not the whole recording (a 2-minute video converted whole to use its 7
    seconds); None when that is the whole video, or the phase is not inside it (for the
    checks after to say so). With a `force`, the margins end where its record does (the
    phase itself is never cut: the checks after say a force short of it)."""
    assert cfg.phase_start_s is not None and cfg.phase_end_s is not None
    start_v, end_v = cfg.phase_start_s - cfg.force_offset_s, cfg.phase_end_s - cfg.force_offset_s
    if start_v < -1e-6 or end_v > src.n_frames / src.fps + 1e-6:  # (said on the whole video)
        return None
    margin = max(2, math.ceil(margin_s * src.fps))
    first = math.floor(start_v * src.fps) - margin
    stop = math.ceil(end_v * src.fps) + margin + 1
    if force is not None and len(force.t_s):  # (a log that starts 0.1 s before the phase:
        # its 0.25 s margin asked for force before the log, and was refused)
        f0 = math.ceil((float(force.t_s[0]) - cfg.force_offset_s) * src.fps - 1e-6)
        f1 = math.floor((float(force.t_s[-1]) - cfg.force_offset_s) * src.fps + 1e-6) + 1
        first = max(first, min(f0, math.floor(start_v * src.fps)))
        stop = min(stop, max(f1, math.ceil(end_v * src.fps) + 1))
    first, stop = max(first, 0), min(stop, src.n_frames)
    if not first < stop or (first == 0 and stop == src.n_frames):
        return None
    log.info("%s: converting frames %d..%d, the %s phase and %g s on each side", cfg.video,
             first, stop - 1, what, margin_s)  # fmt: skip
    return first, stop


PLAUSIBLE = {"depth_m": 1.0, "speed_mps": 2.0}  # above these a value is likely not in m, m/s


def _check_args(cfg: IngestConfig) -> None:
    if cfg.entry_edge not in EDGES:
        raise GmvhError(None, f"--entry-edge must be one of {', '.join(EDGES)}")
    for key, most in PLAUSIBLE.items():
        value = getattr(cfg, key)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise GmvhError(None, f"--{key.replace('_', '-')} must be a number > 0")
        if value is not None and value > most:
            log.warning("--%s %g is more than %g: is it in %s?", key.replace("_", "-"), value,
                        most, "metres" if key == "depth_m" else "m/s")  # fmt: skip
    if not (np.isfinite(cfg.tare_s) and cfg.tare_s >= 0):
        raise GmvhError(None, "--tare-s must be a number >= 0")
    if cfg.roi is not None and len(cfg.roi) != 4:
        raise GmvhError(None, "--roi must be X,Y,W,H")
    m = cfg.mapping
    default = ColumnMapping()
    if m.force_col is not None and (m.fx_col, m.fy_col) != (default.fx_col, default.fy_col):
        raise GmvhError(None, "--force-col replaces --fx-col and --fy-col: give one or the other")
    cols = m.columns()
    if len(set(cols)) != len(cols):
        raise GmvhError(None, f"one CSV column named for two roles ({', '.join(cols)})")


def build_meta(
    cfg: IngestConfig,
    cid: str,
    src: SourceVideo,
    size: tuple[int, int, float],
    n: int,
    first: int,
) -> ClipMeta:
    """The clip's meta.json without the phase (set by the caller): `n` frames from source
    frame `first`."""
    width, height, scale = size
    roi = scale_roi(cfg.roi, src, width, height) if cfg.roi is not None else None
    video_note = {
        "file": src.path.name,
        "codec": src.codec,
        "pix_fmt": src.pix_fmt,
        "size": [src.width, src.height],
        "fps": src.fps,
        "frames": src.n_frames,  # (the whole source's, as its container counts them)
        "rotation_deg": src.rotation,
        "mirrored": src.flip,
        "scale": scale,
        **({"capture_fps": src.capture_fps} if src.capture_fps is not None else {}),
        **({"pixel_aspect": src.pixel_aspect} if src.pixel_aspect is not None else {}),
    }
    return ClipMeta(
        clip_id=cid,
        material=cfg.material,
        source="real",
        fps=src.fps,
        width=width,
        height=height,
        n_frames=n,
        phase_start_s=0.0,
        phase_end_s=0.0,
        video_start_s=cfg.force_offset_s + first / src.fps,
        depth_m=cfg.depth_m,
        speed_mps=cfg.speed_mps,
        entry_edge=cfg.entry_edge,
        roi_px=roi,
        extra={
            "ingest": {
                "video": video_note,
                "roi_source_px": cfg.roi,
                "source_frames": [first, first + n],
            },
            "provenance": code_provenance(),
            **({"bed": cfg.bed} if cfg.bed is not None else {}),
        },
    )


def ingest(cfg: IngestConfig) -> Clip:
    """Check every input, then write DATA/<material>/<clip>/ atomically; returns the clip.
    One command at a time writes a data set (io.writing), as `gmvh simulate` does."""
    _check_args(cfg)
    _check_out(cfg.out)
    with writing(cfg.out, "gmvh ingest"):
        _check_no_simulated(cfg.out)
        # a first ingest that fails (a full disk) leaves no skeleton data set behind
        with removed_if_unfinished(cfg.out, lambda d: bool(clip_meta_paths(d))):
            return _ingest(cfg)


def _check_no_simulated(out: Path) -> None:
    """Recordings never go into a data set of simulated clips (`gmvh simulate` refuses the
    mix the other way round)."""
    path = first_clip_whose_source(out, lambda source: source not in (None, "real"))
    if path is not None:
        raise GmvhError(out, f"holds simulated clips ({path.parent}): ingest recordings into "
                        "another --out, not into a simulated data set (a mix of simulated "
                        "and real clips)")  # fmt: skip


def _catalog_and_clip_id(cfg: IngestConfig) -> tuple[Catalog, str]:
    """The catalog that holds the material, and the new clip's id (its folder must be free,
    or a clip to replace with --overwrite)."""
    catalog = resolve_catalog(cfg.out, cfg.catalog)
    try:
        catalog[cfg.material]
    except GmvhError as exc:
        if (cfg.out / CATALOG_NAME).is_file():  # DATA's own catalog governs, not --catalog
            own = cfg.out / CATALOG_NAME
            raise GmvhError(exc.where, f"{exc.problem}; to bring a new material into this data "
                            f"set, add its table to {own}") from None  # fmt: skip
        raise
    cid = clip_id_for(cfg)
    target, exists = cfg.out / cfg.material / cid, clip_exists(cfg.out, cfg.material, cid)
    if target.exists() and not exists:
        raise GmvhError(
            target, "is there and is not a clip (no meta.json): never replaced, not even with "
            "--overwrite; give another --clip-id",
        )  # fmt: skip
    if exists and not cfg.overwrite:
        raise GmvhError(target, "clip exists (use --clip-id or --overwrite)")
    return catalog, cid


def _check_decoded(
    src: SourceVideo, n: int, span: tuple[int, int | None], damage: list[str]
) -> None:
    """The frames the transcode (or the copy's decode) read: at least 2, all the container
    counts (give or take 2%), none the decoder had to patch over."""
    if n < 2:
        raise GmvhError(
            src.path, f"{n} frame(s) from --first-frame {span[0]}: a drag needs at least 2"
        )
    wanted = span_frames(src, span)
    if n < wanted - max(1, 0.02 * wanted):  # (a container count may be off by a frame)
        raise GmvhError(
            src.path, f"only {n} of its {wanted} frames decode: the file is truncated or "
            "corrupt",
        )  # fmt: skip
    if damage:  # (decoded on, the damage patched over: the clip would hold it)
        raise GmvhError(src.path, f"damaged video: FFmpeg's decoder reported {len(damage)} "
                        f"error(s) and concealed them (first: {damage[0]!r}); copy or "
                        "export the video again")  # fmt: skip


def _ingest(cfg: IngestConfig) -> Clip:
    catalog, cid = _catalog_and_clip_id(cfg)
    if (cfg.phase_start_s, cfg.phase_end_s) != (None, None) and not (
        cfg.phase_start_s is None or cfg.phase_end_s is None or cfg.phase_end_s > cfg.phase_start_s
    ):  # (said again, with the video's span, after the transcode: this one fails at once)
        raise GmvhError(cfg.force or cfg.video, f"phase end {cfg.phase_end_s:.3f} s is not after "
                        f"its start {cfg.phase_start_s:.3f} s")  # fmt: skip
    src = inspect_video(cfg.video)
    if slow := src.slow_motion_note():
        log.warning("%s: %s", cfg.video, slow)
    if aspect := src.pixel_aspect_note():
        log.warning("%s: %s", cfg.video, aspect)
    size = target_size(src, cfg.max_side)
    if min(size[:2]) < MIN_STORED_SIDE:  # (a 10000x10 video was stored as 1280x2, exit 0)
        raise GmvhError(cfg.video, f"frames of {src.width}x{src.height} would be stored as "
                        f"{size[0]}x{size[1]} (--max-side {cfg.max_side}): fewer than "
                        f"{MIN_STORED_SIDE} pixels across, too few for a tracking grid; crop the "
                        "video to the bed, or give a larger --max-side")  # fmt: skip
    if cfg.roi is not None:
        scale_roi(cfg.roi, src, size[0], size[1])  # fail before the long transcode
    force, force_note = load_force(cfg)
    span = segment(cfg, src, force)
    if (counted := span_frames(src, span)) < 2:  # (before the force's checks: a 1-frame cut
        # was "f.csv: only 0 force samples over the video's 0.000 s", the force blamed)
        raise GmvhError(src.path, f"{counted} frame(s) from --first-frame {span[0]}: a drag "
                        "needs at least 2")  # fmt: skip
    t0 = cfg.force_offset_s + span[0] / src.fps
    # (before the transcode, on the container's frame count, give or take a frame)
    t1_est, frame_s = t0 + (counted - 1) / src.fps, 1 / src.fps
    check_phase_flags(cfg, force is not None, t0, t1_est, frame_s, slack=frame_s)
    if force is not None and cfg.phase_start_s is not None:  # (before the long transcode)
        check_tare(force, cfg.tare_s, cfg.phase_start_s, cfg.force)
    detect = force is not None and (cfg.phase_start_s is None or cfg.phase_end_s is None)
    # (estimate's query clip stores only the phase and its margins: a force that covers the
    # phase, not the whole video, was refused before its phase was looked for)
    part = cfg.phase_margin_s is not None and detect
    if force is not None and cfg.force is not None and not part:
        _check_force_over(cfg, force, force_note, span, t0, t1_est, frame_s)
    if detect:
        assert force is not None
        start, end, _ = plan_phase(force, cfg, t0, t1_est, frame_s)  # (a phase it cannot find
        # is said before the long transcode: a 4K minute took 52 s to say so; found again
        # after it, on the video's exact span)
        if cfg.phase_margin_s is not None:  # (estimate's query clip: the detected phase's
            # part, as a given one's; a 1800-frame video was converted whole for 511)
            found = replace(cfg, phase_start_s=start, phase_end_s=end)
            given = cfg.phase_start_s is not None or cfg.phase_end_s is not None
            window = phase_window(found, src, cfg.phase_margin_s,
                                  "given and detected" if given else "detected", force)  # fmt: skip
            if window is not None:
                span = window
                t0 = cfg.force_offset_s + span[0] / src.fps
                t1_est = t0 + (span_frames(src, span) - 1) / src.fps
    if part and force is not None and cfg.force is not None:  # (on the part to be stored,
        # before the transcode)
        _check_force_over(cfg, force, force_note, span, t0, t1_est, frame_s)
    _hint_cut(cfg, src, span, t0, t1_est)
    with scratch_dir("ingest") as tmp:
        video, n, dev, damage = convert_video(src, Path(tmp) / "video.mp4", *size[:2], span)
        _check_decoded(src, n, span, damage)
        t1 = t0 + (n - 1) / src.fps
        meta = build_meta(cfg, cid, src, size, n, span[0])
        meta.extra["ingest"]["video"].update(transcoded=video != src.path, time_dev_s=dev)
        stored = None
        if force is not None and cfg.force is not None:
            what = "the video" if span == (0, None) else "the part of the video stored"
            check_coverage(force, cfg.force, t0, t1, 1.0 / src.fps, what)
            grid = uniform_grid(t0, t1, cfg.force_rate_hz)
            if grid[-1] < t1 - TIME_SLACK_S:  # one sample more, to cover the last frame: a
                grid = np.append(grid, grid[0] + len(grid) / cfg.force_rate_hz)  # stored clip
                # of 30 fps ended 6.7 ms short of it at 100 Hz, so it could not be ingested again
            stored = resample_force(force, grid)  # (past the record's end: its last value)
            t1 = min(t1, float(stored.t_s[-1]))
        start, end, detected = plan_phase(force, cfg, t0, t1, 1.0 / src.fps)
        if force is not None and cfg.force is not None:
            for line in force_warnings(force, start, end, cfg.mapping.force_unit):
                log.warning("%s: %s", cfg.force, line)
        meta.phase_start_s, meta.phase_end_s = start, end
        first, stop = meta.phase_frames()
        if stop - first < 2:  # (stored with a warning, it was a clip no command could use,
            # and `gmvh track` refused its whole data set for it)
            raise GmvhError(cfg.force if detected else cfg.video,
                            f"the phase {start:.3f}..{end:.3f} s holds {max(stop - first, 0)} "
                            f"frame(s) of the video ({n} frames at {src.fps:g} fps from "
                            f"{t0:.3f} s): motion needs at least 2; give a longer phase "
                            "(--phase-start-s, --phase-end-s); no clip written")  # fmt: skip
        meta.extra["ingest"].update(force=force_note or None, phase_detected=detected)
        meta.extra["ingest"]["force_rate_hz"] = cfg.force_rate_hz if stored is not None else None
        init_dataset(cfg.out, catalog.text)
        new = not clip_exists(cfg.out, meta.material, meta.clip_id)
        folder = cfg.out / meta.material
        new_folder = not folder.exists()
        try:
            clip = write_clip(cfg.out, meta, video, stored)
            try:
                record_run(cfg.out, {"made": "ingest", "clip": clip.key, **provenance()})
            except BaseException as exc:  # (a full disk) the clip goes with its record
                if new:
                    shutil.rmtree(clip.path, ignore_errors=True)
                elif isinstance(exc, OSError):  # (--overwrite: the earlier clip is gone)
                    raise GmvhError(None, f"{os_error_line(exc)}: clip {clip.key} is replaced, "
                                    "but the data set's record of it is not") from None  # fmt: skip
                raise
        except BaseException:
            if new_folder:  # (a material's folder made for this clip: not left empty)
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise
    log.info("wrote %s (%d frames, phase %.2f..%.2f s)", clip.path, n, start, end)
    return clip


def _check_force_over(
    cfg: IngestConfig, force: Force, note: dict[str, Any], span: tuple[int, int | None],
    t0: float, t1: float, frame_s: float,
) -> None:  # fmt: skip
    """check_coverage and check_sampling of `cfg.force` over the video's frames `span` to be
    stored (t0..t1 on the force's clock), before the transcode."""
    assert cfg.force is not None
    what = "the video" if span == (0, None) else "the part of the video to be stored"
    check_coverage(force, cfg.force, t0, t1, frame_s, what)
    check_sampling(force, cfg.force, t0, t1, frame_s, note, cfg.mapping.time_unit)


PLAUSIBLE_N = (1e-3, 1e3)  # a probe drag's typical force through grains, N: outside, a unit?
SATURATED_RUN, SATURATED_SHARE = 5, 0.02  # samples in a row, and share, at a component's extreme
SATURATED_LEVELS = 20  # a component of fewer distinct values is not judged (a coarse gauge)


def force_warnings(force: Force, start: float, end: float, unit: str) -> list[str]:
    """What the force's numbers say of how it was recorded, on the phase [start, end] (its
    clock): a typical level no probe drag has (raw sensor counts, a unit not given), and a
    component that stays at its largest or smallest value (a saturated sensor, whose drag force
    is cut flat there). Lines to warn with; the force is stored as it is."""
    on = (force.t_s >= start) & (force.t_s <= end)
    if on.sum() < 2:
        return []
    out = []
    level = float(np.median(force.resultant[on]))
    if not PLAUSIBLE_N[0] <= level <= PLAUSIBLE_N[1]:
        out.append(f"its typical drag force reads {level:.3g} N (read in {unit}), outside the "
                   f"{PLAUSIBLE_N[0]:g}-{PLAUSIBLE_N[1]:g} N of a probe drag: is --force-unit "
                   f"right ({', '.join(FORCE_UNITS)})? Raw sensor counts must be converted "
                   "to a force first")  # fmt: skip
    for name, comp in (("fx", force.fx_n), ("fy", force.fy_n)):
        v = comp[on]
        span = float(v.max() - v.min())
        # (a resultant-only record's fy = 0, a constant, or a gauge of a few levels: a coarse
        # display logged faster than it updates repeats each level, the extremes too)
        if span <= 0 or len(np.unique(v)) < SATURATED_LEVELS:
            continue
        typical = float(np.median(_runs(v)))  # (a 100 Hz gauge logged at 1 kHz: 10)
        for side, extreme, cut in (("largest", float(v.max()), "lower"),
                                   ("smallest", float(v.min()), "higher")):  # fmt: skip
            at = np.abs(v - extreme) <= 1e-9 * span
            run = _longest_run(at)
            if run >= max(SATURATED_RUN, 5 * typical) and at.mean() >= SATURATED_SHARE:
                out.append(f"{name} stays at its {side} value, {extreme:.4g} in N, for "
                           f"{int(at.sum())} of {len(v)} samples of the phase ({run} in a row, "
                           f"where a value elsewhere repeats {typical:g}): a saturated sensor? "
                           f"Its force is cut flat there, and the stored curve and its mean read "
                           f"{cut} than the drag's")  # fmt: skip
    return out


def _runs(v: np.ndarray) -> np.ndarray:
    """The lengths of the runs of equal consecutive values of `v` [n]."""
    change = np.flatnonzero(np.diff(v) != 0)
    edges = np.concatenate([[-1], change, [len(v) - 1]])
    return np.diff(edges)


def _longest_run(flags: np.ndarray) -> int:
    """The longest run of True in `flags` [n] (of `_runs`, those that start on a True)."""
    lengths = _runs(flags)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    on = lengths[flags[starts]]
    return int(on.max()) if len(on) else 0


def _hint_cut(
    cfg: IngestConfig, src: SourceVideo, span: tuple[int, int | None], t0: float, t1: float
) -> None:
    """A given phase of under half the kept video: the flags that would store the drag alone
    (the whole recording is kept, as asked; its conversion may take minutes)."""
    if cfg.phase_start_s is None or cfg.phase_end_s is None:
        return
    if span != (0, None):  # (cut already: by the flags, or to the phase's window)
        return
    if cfg.phase_end_s - cfg.phase_start_s >= 0.5 * (t1 - t0):
        return
    first = max(math.floor((cfg.phase_start_s - cfg.force_offset_s) * src.fps) - 1, span[0])
    count = math.ceil((cfg.phase_end_s - cfg.phase_start_s) * src.fps) + 3
    log.info("%s: the phase is %.1f s of the %.1f s kept; --first-frame %d --frames %d would "
             "store the drag alone", cfg.video, cfg.phase_end_s - cfg.phase_start_s, t1 - t0,
             first, count)  # fmt: skip


def warn_if_too_short(clip: Clip) -> None:
    """A phase of fewer frames than `gmvh track`'s default preset tracks cannot be tracked
    with it (nor estimated by a model trained on its tracks): said at once, not at `track`.
    (`gmvh ingest`'s; estimate tracks with its run's own config and says so itself.)"""
    from gmvh_core.tracking.config import preset

    steps, tiny = preset("default").steps, preset("tiny").steps
    first, stop = clip.meta.phase_frames()
    if stop - first < steps:
        fits = (
            f"; `gmvh track --preset tiny` ({tiny} steps) can, for data sets tracked so"
            if stop - first >= tiny
            else ""
        )  # (said to a user who tracks with tiny too)
        log.warning(
            "%s: its constant-velocity phase holds %d frames, and gmvh track's default preset "
            "tracks %d steps of at least one frame: it cannot track this clip (ingest a longer "
            "part of the recording: --first-frame, --frames, the phase flags)%s",
            clip.path, stop - first, steps, fits,
        )  # fmt: skip
    warn_if_grid_does_not_fit(clip)


def warn_if_grid_does_not_fit(clip: Clip) -> None:
    """An ROI too small for `gmvh track`'s default grid, said at ingest (a 16x16 video was
    ingested without a word, and only `gmvh track` refused it)."""
    from gmvh_core.tracking.config import preset
    from gmvh_core.tracking.grid import check_grid_fits, resolve_roi

    config = preset("default")
    try:
        box = resolve_roi(clip, config, None)
        check_grid_fits(box, clip.meta.entry_edge, config, clip.path, clip)
    except GmvhError as exc:
        log.warning("%s: gmvh track cannot track this clip (a larger --roi, or a video of more "
                    "pixels)", exc)  # fmt: skip
