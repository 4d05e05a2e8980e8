"""Bring a source video into the clip format: probe it, then copy or transcode to H.264 MP4."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np
from tqdm import tqdm

from gmvh_core.errors import GmvhError
from gmvh_core.progress import hidden
from gmvh_core.recording import check_roi
from gmvh_core.video import (
    decode,
    decoder_errors,
    ffmpeg_name,
    ffmpeg_problem,
    probe_video,
    write_video,
)

log = logging.getLogger(__name__)


@dataclass
class SourceVideo:
    """What ingest needs to know about an input video before converting it."""

    path: Path  # the input file
    width: int  # displayed width (after the rotation tag), pixels
    height: int  # displayed height, pixels
    fps: float  # average frame rate
    n_frames: int  # frame count as the container reports it (or counted by demuxing)
    codec: str  # decoder name, e.g. "h264"
    pix_fmt: str | None  # pixel format of the stream, e.g. "yuv420p"
    container: str  # demuxer name, e.g. "mov,mp4,m4a,3gp,3g2,mj2"
    b_frames: bool  # whether the decoder reports B-frame reordering
    rotation: int  # display rotation (degrees counterclockwise) from the first frame
    flip: bool = False  # mirrored left-right after the rotation (the display matrix's flip)
    capture_fps: float | None = None  # the rate a phone says it filmed at (slow motion), if any
    pixel_aspect: float | None = None  # the stored pixels' width over height where not 1 (SAR)

    def pixel_aspect_note(self) -> str | None:
        """What a file of non-square pixels (a sample aspect ratio other than 1:1) means here,
        or None: gmvh tracks the stored pixels, so the frame is read narrower or wider than a
        player shows it, and an ROI is given in stored pixels (one measured in a player lands
        elsewhere)."""
        if self.pixel_aspect is None:
            return None
        return (f"its pixels are not square (sample aspect ratio {self.pixel_aspect:.4g}): a "
                "player stretches its frames by that along the stored rows; gmvh reads the "
                "stored pixels as they are, and --roi is in them. Scale it to square pixels first "
                "(`ffmpeg -i IN -vf scale=iw*sar:ih,setsar=1 OUT.mp4`) where the grains' shape "
                "matters")  # fmt: skip

    def slow_motion_note(self) -> str | None:
        """Why the frame times are not real time: the file says it was captured at another
        rate than it plays at (an Android slow-motion video: 240 fps played at 30), or None."""
        return slow_motion_note(self.capture_fps, self.fps)


def slow_motion_note(capture_fps: float | None, fps: float) -> str | None:
    """`VideoSource.slow_motion_note` of a video that plays at `fps` and says it was captured
    at `capture_fps` (also of an ingested clip, whose meta.json keeps both)."""
    if capture_fps is None or not fps > 0 or abs(capture_fps / fps - 1) <= FPS_MATCH:
        return None
    factor = capture_fps / fps
    kind, pace = (("a slow-motion video", f"{factor:.3g} times too slow") if factor > 1
                  else ("a time-lapse video", f"{1 / factor:.3g} times too fast"))  # fmt: skip
    return (f"its com.android.capture.fps tag says it was filmed at {capture_fps:g} fps, "
            f"and it plays at {fps:g}: {kind}, whose frames are "
            f"{1 / capture_fps:.4g} s apart in real time, not {1 / fps:.4g}; it is "
            f"read as played, its motion {pace} for the model and its times off a force "
            "log's clock: re-time it to its capture rate first (`ffmpeg -itsscale "
            f"{1 / factor:.6g} -i IN -c copy OUT.mp4`)")  # fmt: skip


MIN_FPS = 1.0  # below this a video's frame rate is taken as broken timestamps
FPS_MATCH = 0.02  # a capture rate within 2% of the playback rate is the same rate
CAPTURE_FPS_TAG = "com.android.capture.fps"  # what Android's camera writes for slow motion


def inspect_video(path: Path) -> SourceVideo:
    """Probe a video and decode its first frame; GmvhError naming the file on any problem."""
    info = probe_video(path)
    if info.n_frames <= 0:
        raise GmvhError(path, "video has no frames")
    if info.n_frames < 2:
        raise GmvhError(path, "video has 1 frame: a drag needs at least 2")
    if not info.fps > 0:
        raise GmvhError(path, "video has no frame rate")
    if info.fps < MIN_FPS:  # (a drag of seconds at under a frame a second: broken timestamps)
        raise GmvhError(path, f"its frame rate reads {info.fps:.3g} fps ({info.n_frames} frames "
                        f"over {info.n_frames / info.fps:.0f} s): its timestamps are likely "
                        "broken; re-encode it at its camera's constant rate (e.g. `ffmpeg -i "
                        "IN -r 30 OUT.mp4`)")  # fmt: skip
    try:
        with av.open(ffmpeg_name(path)) as container:
            stream = container.streams.video[0]
            first = next(iter(container.decode(stream)), None)
            cc = stream.codec_context
            if first is None:
                raise GmvhError(path, "video has no decodable frames")
            rotation, flip = _orientation(first)
            capture = _capture_fps({**container.metadata, **stream.metadata})
            sar = stream.sample_aspect_ratio or cc.sample_aspect_ratio
            aspect = float(sar) if sar is not None and sar > 0 and sar != 1 else None
            w, h = first.width, first.height
            if rotation in (90, 270):
                w, h = h, w
            if min(w, h) < 2:
                raise GmvhError(path, f"frames are {w}x{h} pixels: too small for a clip")
            return SourceVideo(
                path=path,
                width=w,
                height=h,
                fps=info.fps,
                n_frames=info.n_frames,
                codec=cc.name,
                pix_fmt=cc.pix_fmt,
                container=container.format.name,
                b_frames=bool(cc.has_b_frames),
                rotation=rotation,
                flip=flip,
                capture_fps=capture,
                pixel_aspect=aspect,
            )
    except av.error.FFmpegError as exc:
        raise GmvhError(path, f"unreadable or corrupt video ({ffmpeg_problem(exc)})") from None


def _capture_fps(tags: dict[str, str]) -> float | None:
    """The capture rate a phone's tag gives (None: no tag, or not a positive number). Its
    name in any case: FFmpeg reads a Matroska file's tags back in upper case (an Android
    video remuxed with `ffmpeg -c copy x.mkv` read as real time)."""
    found = [v for k, v in tags.items() if k.lower() == CAPTURE_FPS_TAG]
    try:
        value = float(found[0] if found else "")
    except ValueError:
        return None
    return value if math.isfinite(value) and value > 0 else None


def _orientation(frame: av.VideoFrame) -> tuple[int, bool]:
    """The turn (degrees counterclockwise, a multiple of 90) and the left-right mirror after it
    that show the frame as its display matrix says, applied as FFmpeg's own tools do.

    The matrix (9 int32, its 2 x 2 part a, b, c, d in 16.16 fixed point) maps a stored pixel
    (x, y), y down, to the shown (a x + c y, b x + d y). A flip has a negative determinant,
    which PyAV's `rotation` reads as a turn of 180 degrees, so the matrix is read here: a front
    camera's or an editor's flip is undone, not shown upside down. Angles between quarter turns
    are rounded to the nearest one.
    """
    from av.sidedata.sidedata import Type

    for side in frame.side_data.values():
        if side.type == Type.DISPLAYMATRIX and side.buffer_size >= 36:
            a, b, _, c, d = np.frombuffer(bytes(side), "<i4", count=5).astype(np.float64)
            theta = int(round(math.degrees(math.atan2(b, a)) / 90.0)) * 90 % 360
            if theta == 90:  # FFmpeg: transpose (c > 0) or turn clockwise
                return 270, bool(c > 0)
            if theta == 270:  # anti-transpose (c < 0) or turn counterclockwise
                return 90, bool(c < 0)
            mirror, upside_down = bool(a < 0), bool(d < 0)
            if theta == 180 and mirror and upside_down:  # hflip and vflip: a half turn
                return 180, False
            if theta == 180 and mirror:  # hflip
                return 0, True
            return (180, True) if upside_down else (0, False)  # vflip (a turn and a mirror)
    return 0, False


def orient(img: np.ndarray, rotation: int, flip: bool) -> np.ndarray:
    """An image (H x W [x C]) turned `rotation` degrees counterclockwise, then mirrored left-right
    when `flip`."""
    out = np.rot90(img, rotation // 90) if rotation else img
    return np.ascontiguousarray(out[:, ::-1] if flip else out)


def span_frames(src: SourceVideo, span: tuple[int, int | None]) -> int:
    """Frames of the source's `span` (first, stop) by the container's count."""
    return min(src.n_frames, span[1] or src.n_frames) - span[0]


def target_size(src: SourceVideo, max_side: int) -> tuple[int, int, float]:
    """Stored width, height (even) and the scale from source to stored pixels.

    A frame within `max_side` keeps its pixels (an odd last row or column is cropped); a
    larger one is scaled down so that its longest side is about `max_side`.
    """
    longest = max(src.width, src.height)
    if max_side <= 0 or longest <= max_side:
        return max(2, src.width - src.width % 2), max(2, src.height - src.height % 2), 1.0
    scale = max_side / longest
    w = max(2, int(round(src.width * scale / 2)) * 2)
    h = max(2, int(round(src.height * scale / 2)) * 2)
    return w, h, scale


def can_copy(src: SourceVideo, width: int, height: int) -> bool:
    """True when the file already is what `video.mp4` must be (docs/FORMAT.md)."""
    return (
        src.codec == "h264"
        and src.pix_fmt == "yuv420p"
        and "mp4" in src.container.split(",")
        and not src.b_frames
        and src.rotation == 0
        and not src.flip
        and (width, height) == (src.width, src.height)
    )


def scale_roi(roi: list[int], src: SourceVideo, width: int, height: int) -> list[int]:
    """An ROI in source pixels, checked against the source frame, in stored pixels."""
    check_roi(roi, src.width, src.height, src.path)
    sx = sy = 1.0
    if (width, height) != (src.width - src.width % 2, src.height - src.height % 2):
        sx, sy = width / src.width, height / src.height
    x, y = min(int(round(roi[0] * sx)), width - 1), min(int(round(roi[1] * sy)), height - 1)
    w = max(1, min(int(round(roi[2] * sx)), width - x))
    h = max(1, min(int(round(roi[3] * sy)), height - y))
    return [x, y, w, h]


def _note_frame(frame: av.VideoFrame, times: list[float], corrupt: list[int]) -> None:
    """Append a decoded frame's presentation time (s) to `times`, and its index to `corrupt`
    when the decoder marks it corrupt (FFmpeg's own mark; its log may say nothing of it)."""
    times.append(float(frame.time) if frame.time is not None else float("nan"))
    if frame.is_corrupt:
        corrupt.append(len(times) - 1)


def _frames(
    src: SourceVideo,
    width: int,
    height: int,
    span: tuple[int, int | None],
    times: list[float],
    corrupt: list[int],
) -> Iterator[np.ndarray]:
    """Decoded RGB frames of `span`, turned upright and scaled to (about) width x height.

    H x W x 3 uint8 each; appends each frame's presentation time (s) to `times`, and the
    index of each frame the decoder marks corrupt (damage it concealed) to `corrupt`.
    """
    if abs(width - src.width) <= 1 and abs(height - src.height) <= 1:
        width, height = src.width, src.height  # no scaling: write_video crops an odd side
    dec_w, dec_h = (height, width) if src.rotation in (90, 270) else (width, height)
    if span[0] > 0:  # (found by the packets' times, reached from the key frame before it)
        log.info("%s: seeking to frame %d", src.path, span[0])
    for frame in decode(src.path, *span, seek=True):
        _note_frame(frame, times, corrupt)
        img = frame.to_ndarray(format="rgb24", width=dec_w, height=dec_h)
        yield orient(img, src.rotation, src.flip)


def timing_deviation(times: list[float], fps: float) -> float:
    """Largest gap (s) between the frames' own times and the constant-rate times i / fps."""
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2 or not np.isfinite(t).all():
        return 0.0
    return float(np.max(np.abs((t - t[0]) - np.arange(len(t)) / fps)))


def convert_video(
    src: SourceVideo, dest: Path, width: int, height: int, span: tuple[int, int | None] = (0, None)
) -> tuple[Path, int, float, list[str]]:
    """The H.264 MP4 to store (the source, or a transcode at `dest`), its frame count, the
    largest deviation (s) of its frame times from the constant rate the clip assumes, and the
    errors FFmpeg's decoder reported and concealed (damaged bytes it decoded on past)."""
    times: list[float] = []
    corrupt: list[int] = []  # frames the decoder marks corrupt (its log may be silent)
    with decoder_errors() as damage:
        try:
            if can_copy(src, width, height) and span == (0, None):
                # (.mov, .3gp: the same demuxer)
                kind = src.path.suffix.lstrip(".").upper() or "MP4"
                log.info("%s is H.264 yuv420p %s without B-frames: copied as is", src.path, kind)
                total = span_frames(src, span)  # (read through: its times and damage)
                with tqdm(decode(src.path, *span), total=total, desc="check", unit="frame",
                          disable=hidden(total < 1000)) as bar:  # fmt: skip
                    for frame in bar:
                        _note_frame(frame, times, corrupt)
                path = src.path
            else:
                log.info(
                    "transcoding %s (%s %s, %dx%d) to H.264 %dx%d",
                    src.path, src.codec, src.pix_fmt, src.width, src.height, width, height,
                )  # fmt: skip
                frames = _frames(src, width, height, span, times, corrupt)
                total = span_frames(src, span)
                with tqdm(frames, total=total, desc="transcode", unit="frame") as bar:
                    write_video(dest, bar, src.fps)
                path = dest
        except av.error.FFmpegError as exc:
            raise GmvhError(
                src.path, f"unreadable or corrupt video ({ffmpeg_problem(exc)})"
            ) from None
        except GmvhError:
            raise GmvhError(src.path, "video has no decodable frames") from None
    if corrupt:
        damage.append(f"{len(corrupt)} frame(s) decoded damaged, the first frame {corrupt[0]}")
    dev = timing_deviation(times, src.fps)
    if dev > 0.5 / src.fps:
        log.warning(
            "%s: variable frame rate; frame times deviate up to %.3f s from %.3f fps, "
            "which the clip assumes", src.path, dev, src.fps,
        )  # fmt: skip
    return path, len(times), dev, damage
