"""Results -> Rerun: one small `log_*` function per kind of data, and the blueprint.

Every function takes the recording stream explicitly (a viewer connection, a `.rrd` file or a
memory sink) and logs on two timelines: `frame` (video frame index) and `time` (seconds of video
time, frame `i` at `i / fps`). Long series go in columns (`send_columns`), never a call per sample.
"""

from __future__ import annotations

import functools
import logging
import math
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gmvh_core.errors import GmvhError, os_error_line
from gmvh_core.recording import Clip
from gmvh_core.tracking.result import TrackResult

FRAME, TIME, EPOCH = "frame", "time", "epoch"
VIDEO = "clip/video"
ROI = "clip/roi"
ROI_TRACKED = "clip/roi_tracked"  # the tracks' own ROI, where the ROI was changed since
POINTS = "clip/tracks/points"
TRAILS = "clip/tracks/trails"
FORCE_N = "force/newtons/resultant"
FIT_TRUE, FIT_PRED = "force/fit/true", "force/fit/predicted"
ALIVE = "quality/alive_fraction"
FB_MEDIAN, FB_P90 = "quality/fb_error_px/median", "quality/fb_error_px/p90"
LATENT_CLIPS = "latent/map/clips"
LATENT_UNSEEN = "latent/map/unseen"
LATENT_CURRENT = "latent/map/current"
LATENT_AXES = "latent/map/axes"
LATENT_AXIS_LABELS = "latent/map/axis_labels"  # at the axes' ends (a strip's label sits mid-way)
LATENT_LEGEND = "latent/map/legend"  # colour = size class, radius = density class, beside the map
LATENT_MOVED = "latent/map/retracked"  # a re-tracked clip's latent, from its new tracks
LATENT_MOVES = "latent/map/retracked_moves"  # an arrow from its place on the map to it
LATENT_CURRENT_LABEL = "latent/map/current_label"  # above the current clip's ring, not on it
LABEL_LIFT = 0.35  # how far (normalized latent units) a label stands above its marker
LATENT_PARALLEL = "latent/parallel"  # + /clips (a line per clip through z0..z{l-1}), /axes
LATENT_3D = "latent/space3d"
LATENT_DIM = "latent_dim"  # the x-axis of the parallel-coordinate series
LOSS = "training/loss"  # + /<name>

GOOD, BAD_FB, LOST = (60, 200, 90, 255), (255, 60, 40, 255), (255, 200, 0, 255)
SIZE_COLORS = {
    "small": (66, 133, 244, 255),
    "medium": (52, 168, 83, 255),
    "large": (234, 67, 53, 255),
}
UNMARKED_COLOR = (150, 150, 150, 255)
RETRACKED_COLOR = (255, 170, 0, 230)  # a re-tracked clip's new place on the map (amber)
DENSITY_RADII = {"light": 0.05, "medium": 0.09, "heavy": 0.14}
UNMARKED_RADIUS = 0.07
HIDDEN, CLASS_GOOD, CLASS_BAD_FB, CLASS_LOST = 0, 1, 2, 3  # class ids of tracked points
TRAIL_STEPS = 3  # positions in a trail (the current one and the last 2)
POINT_RADIUS_PX, TRAIL_RADIUS_PX = 2.5, 1.0  # sizes in image pixels
FB_BAD_PX = 1.0  # forward-backward error that marks a point as doubtful


def video_seconds(clip: Clip, frames: np.ndarray) -> np.ndarray:
    return np.asarray(frames, dtype=np.float64) / clip.meta.fps


BIG_VIDEO_BYTES = 200 * 2**20  # a video larger than this goes into the recording cut
SHOWN_MARGIN_S = 0.5  # video kept on each side of a big clip's phase in the recording


def _video_asset(clip: Clip) -> tuple[rr.AssetVideo, int]:
    """The clip's MP4 as a Rerun asset and the clip frame its first frame is: the file, or
    for one over BIG_VIDEO_BYTES its phase and SHOWN_MARGIN_S on each side, transcoded (the
    whole 816 MB clip went into the recording: an 820 MB .rrd and a 3.85 GB peak, for the
    5 s tracked)."""
    size = clip.video_path.stat().st_size if clip.video_path.is_file() else 0
    if size <= BIG_VIDEO_BYTES:
        return rr.AssetVideo(path=clip.video_path), 0
    m = clip.meta
    margin = math.ceil(SHOWN_MARGIN_S * m.fps)
    first, stop = m.phase_frames()
    first, stop = max(first - margin, 0), min(stop + margin, m.n_frames)
    if not first < stop:  # (a phase outside the video: shown whole, as a small one is)
        return rr.AssetVideo(path=clip.video_path), 0
    logging.getLogger(__name__).warning(
        "%s: %.0f MB of video; its phase and %g s on each side (frames %d..%d) go into the "
        "Rerun recording, not the whole video", clip.video_path, size / 2**20,
        SHOWN_MARGIN_S, first, stop - 1)  # fmt: skip
    st = clip.video_path.stat()
    data = _video_part(str(clip.video_path), st.st_size, st.st_mtime_ns, first, stop, m.fps)
    return rr.AssetVideo(contents=data, media_type="video/mp4"), first


@functools.lru_cache(maxsize=4)
def _video_part(path: str, size: int, mtime_ns: int, first: int, stop: int, fps: float) -> bytes:
    """Frames first..stop-1 of the video at `path` as an MP4's bytes, kept for the clip's next
    showing (a 1080p clip's 91 frames of noise took a minute to encode; `size` and `mtime_ns`
    tell a changed file)."""
    from gmvh_core.video import iter_frames, write_video

    with tempfile.TemporaryDirectory(prefix="gmvh-view-") as tmp:
        part = Path(tmp) / "part.mp4"
        write_video(part, iter_frames(path, first, stop), fps)
        return part.read_bytes()


def log_clip(rec: rr.RecordingStream, clip: Clip) -> int:
    """The clip's MP4 as one static video asset plus a frame reference per frame (a big one:
    its phase's, `_video_asset`); the number of frames logged."""
    try:
        asset, first = _video_asset(clip)
        ts_ns = asset.read_frame_timestamps_nanos()
    except GmvhError:
        raise
    except OSError as exc:  # (a full disk while a big clip's part is written: not the video's)
        raise GmvhError(None, os_error_line(exc)) from None
    except Exception as exc:  # rerun raises its own error types for unreadable video
        raise GmvhError(clip.video_path, f"video not readable by Rerun ({exc})") from None
    rec.log(VIDEO, asset, static=True)
    frames = first + np.arange(len(ts_ns))
    rec.send_columns(
        VIDEO,
        indexes=[
            rr.TimeColumn(FRAME, sequence=frames),
            rr.TimeColumn(TIME, duration=video_seconds(clip, frames)),
        ],
        columns=rr.VideoFrameReference.columns_nanos(ts_ns),
    )
    if clip.meta.roi_px is not None:
        log_roi(rec, clip.meta.roi_px)
    return len(ts_ns)


ROI_COLOR, ROI_PENDING_COLOR = (255, 255, 255, 200), (255, 170, 0, 230)


def log_roi(
    rec: rr.RecordingStream, roi: Sequence[float], tracked: Sequence[float] | None = None
) -> None:
    """The clip's ROI (white); one changed since its tracks were made (`tracked`, their own
    ROI, drawn grey beside it) amber and labelled, so that the points shown are not read as
    tracked in it."""
    x, y, w, h = (float(v) for v in roi)
    pending = tracked is not None and [int(v) for v in tracked] != [int(v) for v in roi]
    rec.log(
        ROI,
        rr.Boxes2D(
            mins=[x, y], sizes=[w, h], colors=[ROI_PENDING_COLOR if pending else ROI_COLOR],
            labels=["ROI not tracked yet (re-track)" if pending else "ROI"], show_labels=pending,
        ),
        static=True,
    )  # fmt: skip
    if pending:
        assert tracked is not None
        tx, ty, tw, th = (float(v) for v in tracked)
        rec.log(
            ROI_TRACKED,
            rr.Boxes2D(mins=[tx, ty], sizes=[tw, th], colors=[(170, 170, 170, 160)],
                       labels=["ROI of the tracks shown"], show_labels=False),
            static=True,
        )  # fmt: skip
    else:
        rec.log(ROI_TRACKED, rr.Clear(recursive=False), static=True)


def _quality_classes(tracks: TrackResult) -> tuple[np.ndarray, ...]:
    """Per step and track: shown position, class id and last-alive step. T steps, K = R*N.

    Returns the last known positions [T, K, 2], the positions shown [T, K, 2] (NaN where
    hidden), class ids [T, K] and the step each track was last alive at or before each step
    [T, K] (-1 before it is born).
    """
    _, t, r, n = tracks.shape
    pts = tracks.points.transpose(1, 2, 3, 0).reshape(t, r * n, 2)  # T K 2
    alive = np.isfinite(pts).all(axis=2)  # T K
    last = np.where(alive, np.arange(t)[:, None], -1)
    last = np.maximum.accumulate(last, axis=0)  # T K
    held = pts[np.maximum(last, 0), np.arange(r * n)[None, :]]  # T K 2: last known position
    lost = ~alive & (last >= 0) & (np.arange(t)[:, None] - last <= TRAIL_STEPS)
    fb = tracks.fb_error.reshape(t, r * n)
    cls = np.full((t, r * n), HIDDEN, dtype=np.uint16)
    cls[alive] = CLASS_GOOD
    cls[alive & (np.nan_to_num(fb, nan=0.0) > FB_BAD_PX)] = CLASS_BAD_FB
    cls[lost] = CLASS_LOST
    shown = np.where((alive | lost)[..., None], held, np.nan).astype(np.float32)
    return held.astype(np.float32), shown, cls, last


def log_track_legend(rec: rr.RecordingStream) -> None:
    """Class ids of the tracked points -> colour and label (logged once, static)."""
    rec.log(
        "clip/tracks",
        rr.AnnotationContext(
            [
                (HIDDEN, "hidden", (0, 0, 0, 0)),
                (CLASS_GOOD, "tracked", GOOD),
                (CLASS_BAD_FB, f"fb error > {FB_BAD_PX:g} px", BAD_FB),
                (CLASS_LOST, "lost", LOST),
            ]
        ),
        static=True,
    )


PIXEL_CENTER = 0.5  # gmvh's pixel centres are at whole coordinates (OpenCV's, the tracks'),
# Rerun draws a pixel's centre at +0.5 (rerun-io/rerun#3896): added to every point on an image


def log_tracks(rec: rr.RecordingStream, clip: Clip, tracks: TrackResult) -> int:
    """Tracked grid per step (stable keypoint id per track) with short trails; points logged.
    The frame after the last step shows none: Rerun kept drawing the last step's points over
    the frames that play on (16 px off their grains 10 frames later). Between the steps of a
    frame stride over 1, the last step's points stay."""
    held, shown, cls, last = _quality_classes(tracks)
    held, shown = held + PIXEL_CENTER, shown + PIXEL_CENTER
    t, k = cls.shape
    frames = tracks.frame_index.astype(np.int64)
    after = frames[-1] + (int(frames[-1] - frames[-2]) if t > 1 else 1)  # (none shown from it)
    ends = np.append(frames, after)
    indexes = [
        rr.TimeColumn(FRAME, sequence=ends),
        rr.TimeColumn(TIME, duration=video_seconds(clip, ends)),
    ]
    log_track_legend(rec)
    # (no class label beside every point: a small ROI's grid was hidden under "tracked" texts;
    # the class shows on hover, and the colours are in the README's table)
    rec.log(
        POINTS, rr.Points2D.from_fields(radii=[POINT_RADIUS_PX], show_labels=False), static=True
    )
    shown_mask = cls != HIDDEN  # T K: only points that are tracked or just lost are sent
    ids = np.broadcast_to(np.arange(k, dtype=np.uint16), (t, k))
    rec.send_columns(
        POINTS,
        indexes=indexes,
        columns=rr.Points2D.columns(
            positions=shown[shown_mask],
            class_ids=cls[shown_mask],
            keypoint_ids=ids[shown_mask],  # the stable id of each track (its grid index)
        ).partition(np.append(shown_mask.sum(axis=1), 0)),
    )
    # trails: the last TRAIL_STEPS positions of every track alive now (held where unseen)
    alive = (cls == CLASS_GOOD) | (cls == CLASS_BAD_FB)  # T K
    past = np.maximum(np.arange(t)[:, None] - np.arange(TRAIL_STEPS)[None, ::-1], 0)  # T S
    hist = held[past]  # T S K 2
    born = last[past] >= 0  # T S K
    hist = np.where(born[..., None], hist, held[:, None]).transpose(0, 2, 1, 3)  # T K S 2
    strips = hist[alive].astype(np.float32)  # A S 2
    rec.log(
        TRAILS,
        rr.LineStrips2D.from_fields(radii=[TRAIL_RADIUS_PX], colors=[GOOD[:3] + (140,)]),
        static=True,
    )
    rec.send_columns(
        TRAILS,
        indexes=indexes,
        columns=rr.LineStrips2D.columns(strips=strips).partition(np.append(alive.sum(axis=1), 0)),
    )
    return int(shown_mask.sum())


def _series(
    rec: rr.RecordingStream,
    entity: str,
    frames: np.ndarray,
    seconds: np.ndarray,
    y: np.ndarray,
    n_frames: int | None = None,
) -> None:
    """A scalar series on both timelines; samples outside the video's `n_frames` frames on the
    time timeline only (they were put on frame 0 and on the frame after the last)."""
    y = np.asarray(y, dtype=np.float64)
    frames, seconds = np.asarray(frames), np.asarray(seconds)
    inside = np.ones(len(y), dtype=bool)
    if n_frames is not None:
        inside = (frames >= 0) & (frames < n_frames)
    rec.send_columns(
        entity,
        indexes=[
            rr.TimeColumn(FRAME, sequence=frames[inside].astype(np.int64)),
            rr.TimeColumn(TIME, duration=seconds[inside]),
        ],
        columns=rr.Scalars.columns(scalars=y[inside]),
    )
    if not inside.all():
        rec.send_columns(
            entity,
            indexes=[rr.TimeColumn(TIME, duration=seconds[~inside])],
            columns=rr.Scalars.columns(scalars=y[~inside]),
        )


def _style(rec: rr.RecordingStream, entity: str, name: str, color: tuple[int, ...]) -> None:
    rec.log(entity, rr.SeriesLines(names=[name], colors=[color]), static=True)


def log_force(
    rec: rr.RecordingStream,
    clip: Clip,
    fit: tuple[np.ndarray, np.ndarray] | None = None,
    span: tuple[float, float] | None = None,
) -> int:
    """Measured resultant force (N) over the whole drag and, if given, the force fit (true and
    predicted, normalized units, over `span`: the model's force window); returns the number of
    samples logged."""
    if not clip.meta.has_force:
        return 0
    force = clip.load_force()
    video_t = force.t_s - clip.meta.video_start_s
    frames = np.round(video_t * clip.meta.fps)
    _style(rec, FORCE_N, "resultant force (N)", (30, 30, 30, 255))
    _series(rec, FORCE_N, frames, video_t, force.resultant, clip.meta.n_frames)
    n = len(force.t_s)
    if fit is not None:
        n += log_force_fit(rec, clip, *fit, span=span)
    return n


def log_force_fit(
    rec: rr.RecordingStream, clip: Clip, true: np.ndarray, predicted: np.ndarray,
    span: tuple[float, float] | None = None,
) -> int:  # fmt: skip
    """True and predicted force (normalized), T_f samples each spanning `span` (the model's
    force window, on the force's clock; None: the phase)."""
    t0, t1 = span or (clip.meta.phase_start_s, clip.meta.phase_end_s)
    t = np.linspace(t0, t1, len(true))
    video_t = t - clip.meta.video_start_s
    frames = np.round(video_t * clip.meta.fps)
    _style(rec, FIT_TRUE, "true (normalized)", (30, 30, 30, 255))
    _style(rec, FIT_PRED, "predicted (normalized)", (234, 67, 53, 255))
    _series(rec, FIT_TRUE, frames, video_t, true, clip.meta.n_frames)
    _series(rec, FIT_PRED, frames, video_t, predicted, clip.meta.n_frames)
    return len(true) + len(predicted)


def log_quality(rec: rr.RecordingStream, clip: Clip, tracks: TrackResult) -> int:
    """Alive fraction of the grid and forward-backward error (median, 90th pct.) per step."""
    _, t, r, n = tracks.shape
    alive = np.isfinite(tracks.points[0]).reshape(t, r * n)
    born = tracks.row_start_step[None, :] <= np.arange(t)[:, None]  # T R
    seeded = np.repeat(born, n, axis=1).sum(axis=1)
    frac = alive.sum(axis=1) / np.maximum(seeded, 1)
    fb = tracks.fb_error.reshape(t, r * n)
    any_alive = alive.any(axis=1)
    fb_med, fb_p90 = np.zeros(t), np.zeros(t)  # (0 at a step with no point alive)
    live = np.where(alive[any_alive], fb[any_alive], np.nan)  # (no all-NaN row: no warning)
    fb_med[any_alive] = np.nanmedian(live, axis=1)
    fb_p90[any_alive] = np.nanpercentile(live, 90, axis=1)
    frames = tracks.frame_index.astype(np.int64)
    seconds = video_seconds(clip, frames)
    _style(rec, ALIVE, "alive fraction", (52, 168, 83, 255))
    _style(rec, FB_MEDIAN, "fb error median (px)", (66, 133, 244, 255))
    _style(rec, FB_P90, "fb error p90 (px)", (234, 67, 53, 255))
    _series(rec, ALIVE, frames, seconds, frac)
    _series(rec, FB_MEDIAN, frames, seconds, fb_med)
    _series(rec, FB_P90, frames, seconds, fb_p90)
    return 3 * t


def normalize_latents(z: np.ndarray) -> np.ndarray:
    """Each dimension to zero mean and unit spread over the clips given: [C, l]. For the raw
    latents of a training's live view only: the map of a trained run draws latents.csv's, which
    the run's calibration normalized (a second normalization over every clip shown moved the
    seen clips whenever other ones were added, and pulled unseen ones to the centre)."""
    sd = z.std(axis=0)
    return (z - z.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


def map_xy(zn: np.ndarray, pair: tuple[int, int]) -> np.ndarray:
    """Normalized latents [C, l] as the map's points [C, 2]: z_i right, z_j drawn upward."""
    i, j = pair
    return np.stack([zn[:, i], -zn[:, j]], axis=1)


def class_style(
    materials: Sequence[str], classes: Mapping[str, tuple[str, str]]
) -> tuple[np.ndarray, np.ndarray]:
    """Colours [C, 4] by size class and radii [C] by density class of each clip's material."""
    marks = [classes.get(m, ("", "")) for m in materials]
    colors = np.array([SIZE_COLORS.get(s, UNMARKED_COLOR) for s, _ in marks], dtype=np.uint8)
    radii = np.array([DENSITY_RADII.get(d, UNMARKED_RADIUS) for _, d in marks], dtype=np.float32)
    return colors.reshape(-1, 4), radii


def log_latents(
    rec: rr.RecordingStream,
    keys: Sequence[str],
    materials: Sequence[str],
    z: np.ndarray,
    pair: tuple[int, int],
    classes: Mapping[str, tuple[str, str]],
    unseen: set[str],
    current: str | None = None,
    moved: Mapping[str, np.ndarray] | None = None,
) -> int:
    """The latent map on axis pair (i, j) (z_j drawn upward) of the normalized latents `z`
    (latents.csv's, as they are), unseen materials boxed, the current clip ringed, and each
    re-tracked clip's latent from its new tracks (`moved`, normalized by the same calibration)
    with an arrow from its place; a 3-D view and parallel coordinates of all dims. Static: a
    change replaces it. Returns the number of clips drawn."""
    zn = np.asarray(z, dtype=np.float64)
    i, j = pair
    xy = map_xy(zn, pair)
    colors, radii = class_style(materials, classes)
    labels = [
        f"{k} ({'/'.join(classes.get(m, ('?', '?')))})"
        for k, m in zip(keys, materials, strict=True)
    ]
    rec.log(
        LATENT_CLIPS,
        rr.Points2D(xy, colors=colors, radii=radii, labels=labels, show_labels=False),
        static=True,
    )
    mask = np.array([m in unseen for m in materials], dtype=bool)
    rec.log(
        LATENT_UNSEEN,
        rr.Boxes2D(
            centers=xy[mask].reshape(-1, 2),
            half_sizes=np.full((int(mask.sum()), 2), 0.2),
            colors=[(255, 255, 255, 220)],
            labels=["unseen"],
            show_labels=False,
        ),
        static=True,
    )
    log_current(rec, keys, xy, current)
    # (1.0 without a clip, or with every clip at the origin: the axes and the legend were
    # drawn at zero length on top of the clip)
    span = float(np.abs(xy).max()) * 1.1 if len(xy) else 0.0
    span = span if span > 0 and math.isfinite(span) else 1.0
    rec.log(
        LATENT_AXES,
        rr.LineStrips2D(
            [[(-span, 0.0), (span, 0.0)], [(0.0, span), (0.0, -span)]],
            colors=[(160, 160, 160, 255)],
            radii=[0.005],
            labels=[f"z{i} →", f"z{j} ↑"],
            show_labels=False,  # (drawn mid-way, both at the origin: the ends say them)
        ),
        static=True,
    )
    rec.log(
        LATENT_AXIS_LABELS,
        rr.Points2D(
            [(span, 0.0), (0.0, -span)],
            radii=[0.001],
            colors=[(160, 160, 160, 255)],
            labels=[f"z{i} →", f"z{j} ↑"],
            show_labels=True,
        ),
        static=True,
    )
    log_legend(rec, span)
    log_moved(rec, keys, xy, pair, moved or {})
    _log_latent_3d(rec, zn, pair, colors, radii, labels)
    _log_parallel(rec, zn, colors)
    return len(keys)


def log_moved(
    rec: rr.RecordingStream,
    keys: Sequence[str],
    xy: np.ndarray,
    pair: tuple[int, int],
    moved: Mapping[str, np.ndarray],
) -> None:
    """Where each re-tracked clip's new tracks put it on the map (normalized by the run's
    calibration, as the map's clips are), with an arrow from where the tracks folder's put
    it (a re-tracking had left the clip's point where it was); cleared when there is none."""
    if not moved:
        for path in (LATENT_MOVED, LATENT_MOVES):
            rec.log(path, rr.Clear(recursive=False), static=True)
        return
    names = sorted(moved)
    new = np.array([np.asarray(moved[k], dtype=np.float64) for k in names])
    to = map_xy(new, pair)
    rec.log(
        LATENT_MOVED,
        rr.Points2D(to, radii=[0.08], colors=[RETRACKED_COLOR],
                    labels=[f"{k} re-tracked" for k in names], show_labels=True),
        static=True,
    )  # fmt: skip
    where = {k: n for n, k in enumerate(keys)}
    origins = [xy[where[k]] for k in names if k in where]
    ends = [to[n] for n, k in enumerate(names) if k in where]
    rec.log(
        LATENT_MOVES,
        rr.Arrows2D(origins=np.reshape(origins, (-1, 2)),
                    vectors=np.reshape(ends, (-1, 2)) - np.reshape(origins, (-1, 2)),
                    colors=[(255, 170, 0, 200)], radii=[0.01]),
        static=True,
    )  # fmt: skip


def legend_entries() -> list[tuple[str, tuple[int, int, int, int], float]]:
    """(label, colour, radius) of each class the latent map draws: sizes by colour, densities
    by radius, and the unmarked."""
    mid = DENSITY_RADII["medium"]
    return [
        *((f"size {name}", color, mid) for name, color in SIZE_COLORS.items()),
        *((f"density {name}", UNMARKED_COLOR, r) for name, r in DENSITY_RADII.items()),
        ("not marked", UNMARKED_COLOR, UNMARKED_RADIUS),
    ]


def log_legend(rec: rr.RecordingStream, span: float) -> None:
    """The map's key, a column right of its axes (the map had none: its colours were
    guessed, and read wrong)."""
    entries = legend_entries()
    step = 2 * span / max(len(entries) - 1, 1)
    rec.log(
        LATENT_LEGEND,
        rr.Points2D(
            [(1.7 * span, -span + n * step) for n in range(len(entries))],
            colors=[c for _, c, _ in entries], radii=[r for _, _, r in entries],
            labels=[name for name, _, _ in entries], show_labels=True,
        ),
        static=True,
    )  # fmt: skip


def log_current(
    rec: rr.RecordingStream, keys: Sequence[str], xy: np.ndarray, current: str | None
) -> None:
    where = [n for n, k in enumerate(keys) if k == current]
    ring = xy[where].reshape(-1, 2)
    rec.log(
        LATENT_CURRENT,
        rr.Points2D(
            ring, radii=[0.22], colors=[(255, 230, 0, 110)], labels=[current or ""],
            show_labels=False,
        ),
        static=True,
    )  # fmt: skip
    rec.log(  # (its label above the ring: on it, yellow on the clip's own marker, it was lost)
        LATENT_CURRENT_LABEL,
        rr.Points2D(
            ring[:1] - [0.0, LABEL_LIFT], radii=[0.001], colors=[(90, 90, 90, 255)],
            labels=[current or ""], show_labels=True,
        ),
        static=True,
    )  # fmt: skip


def _log_latent_3d(
    rec: rr.RecordingStream,
    zn: np.ndarray,
    pair: tuple[int, int],
    colors: np.ndarray,
    radii: np.ndarray,
    labels: list[str],
) -> None:
    """The clips in 3-D: x, y the axis pair (z_i, z_j), z the lowest other dimension."""
    dims = list(pair) + [d for d in range(zn.shape[1]) if d not in pair][:1]
    xyz = np.zeros((len(zn), 3))
    xyz[:, : len(dims)] = zn[:, dims]
    rec.log(
        LATENT_3D,
        rr.Points3D(xyz, colors=colors, radii=radii, labels=labels, show_labels=False),
        static=True,
    )


def _log_parallel(rec: rr.RecordingStream, zn: np.ndarray, colors: np.ndarray) -> None:
    """Parallel coordinates: one line per clip through (d, -z_d) for d = 0..l-1."""
    c, dim = zn.shape
    strips = np.stack([np.broadcast_to(np.arange(dim), (c, dim)), -zn], axis=2)  # C l 2
    ticks = [[(d, -3.0), (d, 3.0)] for d in range(dim)]
    rec.log(
        LATENT_PARALLEL + "/clips",
        rr.LineStrips2D(strips.astype(np.float32), colors=colors, radii=[0.01]),
        static=True,
    )
    rec.log(
        LATENT_PARALLEL + "/axes",
        rr.LineStrips2D(
            ticks,
            colors=[(200, 200, 200, 255)],
            radii=[0.005],
            labels=[f"z{d}" for d in range(dim)],
            show_labels=True,
        ),
        static=True,
    )


def blueprint(training: bool = False) -> rrb.Blueprint:
    """Video + tracks, force, quality on the left; latent map, 3-D and parallel on the right.

    The map's axes are labelled in the data, so the layout (which the user may rearrange) is
    never resent when the axis pair changes."""
    left = rrb.Vertical(
        rrb.Spatial2DView(origin="clip", name="video + tracked grid"),
        rrb.TimeSeriesView(origin="force/newtons", name="measured force (N)"),
        rrb.TimeSeriesView(origin="force/fit", name="force fit: true vs predicted (normalized)"),
        rrb.TimeSeriesView(origin="quality", name="track quality"),
        row_shares=[3, 1, 1, 1],
    )
    right_views: list[rrb.View | rrb.Container] = [
        rrb.Spatial2DView(origin="latent/map", name="latent map (chosen axis pair, labelled)"),
        rrb.Horizontal(
            rrb.Spatial3DView(origin=LATENT_3D, name="latent 3-D"),
            rrb.Spatial2DView(origin=LATENT_PARALLEL, name="latent: parallel coordinates"),
        ),
    ]
    if training:
        right_views.append(rrb.TimeSeriesView(origin=LOSS, name="training loss"))
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Vertical(*right_views, row_shares=[2, 1, 1][: len(right_views)])),
        collapse_panels=False,
    )
