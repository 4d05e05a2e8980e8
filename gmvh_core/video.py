"""Reading and writing H.264 MP4 video with PyAV (RGB uint8 frames, H x W x 3)."""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import queue
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.io import check_regular, special_file

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VideoInfo:
    width: int
    height: int
    fps: float
    n_frames: int


def ffmpeg_name(path: str | Path) -> str:
    """The name to give FFmpeg for a file: absolute, so that a relative name with a colon in
    its first part (`take1:30.mp4`, a folder `d:1`) is not read as a protocol ("Protocol not
    found")."""
    return os.path.abspath(path)


def write_video(path: str | Path, frames: Iterable[np.ndarray], fps: float, crf: int = 23) -> int:
    """Encode RGB frames (H x W x 3 uint8) as browser-playable H.264; returns the frame count.

    Writes `path` directly: callers write into a temporary clip folder that is renamed whole.
    """
    path = Path(path)
    n = 0
    with av.open(ffmpeg_name(path), mode="w") as container:
        stream = None
        for frame in frames:
            if stream is None:
                h, w = frame.shape[:2]
                rate = Fraction(fps).limit_denominator(1001)
                stream = container.add_stream("libx264", rate=rate)
                stream.width, stream.height = w - w % 2, h - h % 2
                stream.pix_fmt = "yuv420p"
                # superfast: 40% less CPU than veryfast at crf 23 for 0.2 dB PSNR (measured on a
                # millet clip: 29.3 vs 29.5 dB, 2.3 MB per 300 frames either way)
                stream.options = {"preset": "superfast", "bf": "0", "crf": str(crf)}
            img = np.ascontiguousarray(frame[: stream.height, : stream.width, :3])
            # OpenCV's RGB -> I420 (BT.601, limited range, as FFmpeg's): 0.3 ms a frame against
            # 1.4-2.2 ms for FFmpeg's swscale here; a millet clip read 29.1 dB against its 29.0
            yuv = np.asarray(cv2.cvtColor(img, cv2.COLOR_RGB2YUV_I420), dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(yuv, format="yuv420p")):
                container.mux(packet)
            n += 1
        if stream is None:
            raise GmvhError(path, "no frames to write")
        for packet in stream.encode():
            container.mux(packet)
    return n


def probe_video(path: str | Path) -> VideoInfo:
    """Resolution, frame rate and frame count of a video, or a GmvhError naming the file."""
    path = Path(path)
    if path.is_dir():
        raise GmvhError(path, "is a folder, not a video file")
    check_regular(path, "video file")
    if not path.is_file():
        raise GmvhError(path, "video file not found")
    if path.stat().st_size == 0:
        raise GmvhError(path, "empty file (0 bytes), not a video")
    try:
        with av.open(ffmpeg_name(path)) as container:
            if not container.streams.video:
                raise GmvhError(path, "no video stream in file")
            fmt = container.format.name
            if fmt.endswith("_pipe") or fmt.startswith("image2"):  # png_pipe, jpeg_pipe, ...
                kind = path.suffix.lstrip(".") or fmt if fmt.startswith("image2") else fmt
                raise GmvhError(path, f"a still image ({kind.removesuffix('_pipe')}), not a video")
            s = container.streams.video[0]
            fps = float(s.average_rate or s.guessed_rate or 0)
            n = s.frames
            if n == 0:  # container does not say: count by demuxing (cheap, no decode)
                n, end_s, cut = 0, 0.0, False
                times: list[int] = []  # the video frames' times (time base units)
                for p in container.demux():  # every stream: an audio track may run longer
                    if p.size > 0 and p.stream.index == s.index:
                        n += 1
                        cut = p.is_corrupt  # (a fragmented MP4 cut inside its last frame)
                        if p.pts is not None:
                            times.append(int(p.pts))
                    if p.pts is not None and p.time_base is not None:
                        end_s = max(end_s, float((p.pts + (p.duration or 0)) * p.time_base))
                if cut:
                    raise GmvhError(path, f"its last frame's data (frame {n}) is cut short: the "
                                    "file is truncated")  # fmt: skip
                span = [min(times), max(times), _median_gap(times)] if times else []
                fps = _rate_of_times(fps, n, span, s.time_base)
                _check_not_cut(path, fmt, container.duration, end_s, fps)
            else:
                fps = _rate_of_times(fps, n, _first_last_times(container, s), s.time_base)
            return VideoInfo(
                width=s.codec_context.width, height=s.codec_context.height, fps=fps, n_frames=int(n)
            )
    except av.error.FFmpegError as exc:
        if _mp4_index_missing(path):
            raise GmvhError(path, "an MP4 whose index (its moov box, written when recording "
                            "stops) is not there: the file is truncated, or was copied while "
                            "still being recorded") from None  # fmt: skip
        raise GmvhError(path, f"unreadable or corrupt video ({ffmpeg_problem(exc)})") from None


def _median_gap(times: list[int]) -> int:
    """The median gap between frames' times (0: fewer than two)."""
    ordered = sorted(times)
    gaps = [b - a for a, b in itertools.pairwise(ordered) if b > a]
    return int(np.median(gaps)) if gaps else 0


def _first_last_times(container: Any, s: Any) -> list[int]:
    """Stream `s`'s first frame's time, its last's and the median gap between the frames of
    its last key frame's group (its time base units), from a seek there and a demux of the
    packets after it (no decode); [] where not known."""
    if s.start_time is None or not s.duration:
        return []
    try:
        container.seek(s.start_time + s.duration, stream=s, backward=True)
        times = [int(p.pts) for p in container.demux(s) if p.size > 0 and p.pts is not None
                 and p.pts >= s.start_time]  # fmt: skip
    except av.error.FFmpegError:
        return []
    return [int(s.start_time), max(times), _median_gap(times)] if times else []


def _rate_of_times(fps: float, n: int, span: list[int], time_base: Any) -> float:
    """The frame rate of `n` frames from their first to their last frame's time, (n - 1)
    over that span, where it is known and the frames' own median gap agrees with it (within
    1%); else `fps`, the container's average rate. That average counts the last frame's own
    duration too: a file re-timed with `ffmpeg -itsscale` (as gmvh's slow-motion advice says)
    keeps that frame's old duration, and 240 fps read as 234.5, a variable rate, every frame
    tracked. (A file cut with `-ss T -c copy` keeps frames before the cut that its span does
    not: its (n - 1) / span reads too high, and its frames' gap keeps the container's rate.)
    The container's rate is kept where the two agree."""
    if n < 2 or len(span) != 3 or time_base is None or span[1] <= span[0] or span[2] <= 0:
        return fps
    rate = (n - 1) / float((span[1] - span[0]) * time_base)
    gap_rate = 1 / float(span[2] * time_base)
    if abs(rate / gap_rate - 1) > 0.01:  # (the span holds other frames than the count's)
        return fps
    return fps if fps > 0 and abs(rate / fps - 1) < 1e-4 else rate


def _mp4_index_missing(path: Path) -> bool:
    """Whether `path` starts as an MP4/MOV (an ftyp box) and its top-level boxes end, or run
    past the end of the file, before any moov box: a recording cut short before its index
    (FFmpeg says only "Invalid data found")."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            at, first = 0, True
            while at + 8 <= size:
                f.seek(at)
                head = f.read(16)
                box_size, kind = int.from_bytes(head[:4], "big"), head[4:8]
                if first and kind != b"ftyp":
                    return False
                first = False
                if kind == b"moov":
                    return False
                if box_size == 1 and len(head) == 16:  # a 64-bit size follows
                    box_size = int.from_bytes(head[8:16], "big")
                if box_size == 0 or at + box_size > size:  # to the end, or cut inside it
                    return True
                if box_size < 8:
                    return False  # (not boxes: let FFmpeg's message stand)
                at += box_size
            return not first
    except OSError:
        return False


def _check_not_cut(path: Path, fmt: str, duration_us: int | None, end_s: float, fps: float) -> None:
    """A Matroska/WebM file keeps its duration in the header and no frame count, so a file cut
    short demuxes (and decodes) fewer frames without an error: its last packet, of any stream,
    ends well before that duration. Other containers give a frame count (or only an estimated
    duration) and are checked where they decode."""
    if "matroska" not in fmt or not duration_us or fps <= 0:
        return
    duration_s = duration_us / 1e6
    if end_s < duration_s - max(1.5 / fps, 0.02 * duration_s):
        raise GmvhError(path, f"its streams end at {end_s:.2f} s where its header's duration "
                        f"says {duration_s:.2f} s: the file is truncated")  # fmt: skip


def decoder_threads() -> int | None:
    """FFmpeg's decoding threads in one of `map_tasks`' workers: its share of the cores
    (`parallel.cpu_share`), so that N workers on N cores do not each start a thread per core
    (`gmvh track --workers 2` on the demo's 72 clips: 32.9 and 31.8 s against 33.9 and 34.6 s,
    the same frames). None (FFmpeg's own count) in a process of its own."""
    from gmvh_core.parallel import SHARE_ENV, cpu_share

    return cpu_share() if os.environ.get(SHARE_ENV) else None


_DECODER_ERRORS = threading.Lock()


@contextlib.contextmanager
def decoder_errors() -> Iterator[list[str]]:
    """What FFmpeg logs at error level meanwhile, from any thread (its decoding threads report
    the damage they conceal, e.g. "h264: error while decoding MB 14 13", and decode on), as a
    list filled on exit; FFmpeg's log level is put back after."""
    import av.logging

    found: list[str] = []
    logs: list[tuple[int, str, str]] = []
    with _DECODER_ERRORS:  # (FFmpeg's log settings are the process's: one capture at a time)
        before, repeats = av.logging.get_level(), av.logging.get_skip_repeated()
        av.logging.set_level(av.logging.ERROR)
        av.logging.set_skip_repeated(False)  # (else a message like the last one before is lost)
        try:
            with av.logging.Capture(local=False) as logs:
                yield found
        finally:
            av.logging.set_level(before)
            av.logging.set_skip_repeated(repeats)
            found.extend(f"{name}: {msg.strip()}" for level, name, msg in logs
                         if level <= av.logging.ERROR)  # fmt: skip


def frame_time(path: str | Path, index: int) -> int | None:
    """The presentation timestamp (the stream's time base) of frame `index`, read from the
    packets alone (demuxed, nothing decoded: a thousand times faster); None when the packets
    cannot say: one without a timestamp, two with the same, or too few. Packets the container
    marks for discarding (an edit list's lead-in, which the decoder drops) do not count."""
    with av.open(ffmpeg_name(path)) as container:
        stream = container.streams.video[0]
        times = [p.pts for p in container.demux(stream) if p.size and not p.is_discard]
    if len(times) <= index or any(t is None for t in times) or len(set(times)) < len(times):
        return None
    return sorted(times)[index]  # type: ignore[type-var]  # (None is ruled out above)


def _open_decoder(container: Any) -> Any:
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"
    threads = decoder_threads()
    if threads is not None:
        stream.codec_context.thread_count = threads
    return stream


def decode(
    path: str | Path, start: int = 0, stop: int | None = None, seek: bool = False
) -> Iterator[av.VideoFrame]:
    """The decoded PyAV frames `start <= i < stop` (None: to the end); FFmpeg errors pass up.

    Frames are counted as decoded. With `seek`, a `start` past the first frame is reached by
    seeking to the key frame before it (frame `start` found by the packets' timestamps) and
    decoding from there, as `ffmpeg -ss` does, instead of decoding every frame before it; where
    the packets cannot say which frame is `start` (`frame_time`), or the seek lands past it,
    every frame is decoded as without it."""
    target = frame_time(path, start) if seek and start > 0 else None
    if target is not None:
        with av.open(ffmpeg_name(path)) as container:
            stream = _open_decoder(container)
            container.seek(target, stream=stream, backward=True, any_frame=False)
            frames = container.decode(stream)
            first = next(frames, None)
            if first is not None and first.pts is not None and first.pts <= target:
                n = start
                for frame in itertools.chain([first], frames):
                    if stop is not None and n >= stop:
                        break
                    if frame.pts is None or frame.pts >= target:  # (the key frame's lead-in)
                        n += 1
                        yield frame
                return
            log.info("%s: the seek to frame %d landed past it; decoding from the start", path,
                     start)  # fmt: skip
    with av.open(ffmpeg_name(path)) as container:
        stream = _open_decoder(container)
        for i, frame in enumerate(container.decode(stream)):
            if stop is not None and i >= stop:
                break
            if i >= start:
                yield frame


def ffmpeg_problem(exc: Exception) -> str:
    """What FFmpeg said of a file, for a message that already names it: its own words,
    without PyAV's `[Errno 1094995529]` and the path said a second time."""
    words = getattr(exc, "strerror", None)
    return words.strip() if isinstance(words, str) and words.strip() else str(exc)


def iter_frames(
    path: str | Path, start: int = 0, stop: int | None = None, gray: bool = False, step: int = 1
) -> Iterator[np.ndarray]:
    """Decode frames `start <= i < stop` as RGB (H x W x 3) or gray (H x W) uint8 arrays; with
    `step` > 1 only every step-th of them from `start` (the others are decoded, not converted)."""
    path = Path(path)
    check_regular(path, "video file")
    if not path.is_file():
        raise GmvhError(path, "video file not found")
    if start < 0 or step < 1:  # (a negative start
        # decoded from frame 0 and numbered the frames as if from `start`)
        raise GmvhError(path, f"no such frame range: from {start} in steps of {step} (frames "
                        "count from 0, steps from 1)")  # fmt: skip
    fmt = "gray" if gray else "rgb24"
    try:
        for i, frame in enumerate(decode(path, start, stop)):
            if i % step == 0:
                yield frame.to_ndarray(format=fmt)
    except av.error.FFmpegError as exc:
        raise GmvhError(path, f"unreadable or corrupt video ({ffmpeg_problem(exc)})") from None


def video_damage(path: str | Path) -> str | None:
    """Decode every frame (nothing converted) and say what is wrong: a video FFmpeg stops on,
    or one whose damaged bytes it concealed and decoded past (a header and index intact, the
    frames garbled: FFmpeg marks such frames corrupt); None when every frame decodes clean.
    (Each frame's own mark: FFmpeg's log is the process's, and another thread may decode.)"""
    path = Path(path)
    if (kind := special_file(path)) is not None:
        return f"{kind}, not a video file"
    if not path.is_file():
        return "video file not found"
    frames = corrupt = 0
    try:
        for frame in decode(path):
            frames += 1
            corrupt += bool(frame.is_corrupt)
    except av.error.FFmpegError as exc:
        return f"unreadable or corrupt video ({ffmpeg_problem(exc)})"
    if corrupt:
        return (f"corrupt video: {corrupt} of its {frames} frames decode damaged (FFmpeg "
                "concealed the damage and decoded on)")  # fmt: skip
    return None if frames else "video has no decodable frames"


_DONE = object()  # prefetch's end-of-frames marker


def prefetch(frames: Iterator[np.ndarray], depth: int = 8) -> Iterator[np.ndarray]:
    """The same frames, decoded up to `depth` ahead in a background thread, so that the caller's
    work on one frame overlaps the decoding of the next (FFmpeg and the array conversion
    release the GIL). An error of the decoder is raised here, in order; closing this generator
    stops the thread and closes `frames`."""
    q: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for frame in frames:
                if not put(frame):
                    return
            put(_DONE)
        except BaseException as exc:  # handed to the consumer, raised there
            put(exc)
        finally:
            close = getattr(frames, "close", None)
            if close is not None:
                close()

    thread = threading.Thread(target=produce, name="gmvh-decode", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()


def read_frames(
    path: str | Path, start: int = 0, stop: int | None = None, gray: bool = False
) -> np.ndarray:
    """All frames in `[start, stop)` as one array: F x H x W x 3 (or F x H x W if gray)."""
    frames = list(iter_frames(path, start, stop, gray))
    if not frames:
        raise GmvhError(path, f"no decodable frames in range [{start}, {stop})")
    return np.stack(frames)
