"""H.264 writing: colours survive the encode (OpenCV's RGB -> I420 matches FFmpeg's range);
a still image under a video's name is refused as such."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
import pytest

from gmvh_core.errors import GmvhError
from gmvh_core.video import iter_frames, prefetch, probe_video, read_frames, write_video


def _frames(n: int, h: int, w: int) -> list[np.ndarray]:
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for k in range(n):
        r = 40 + 180 * xx / w
        g = 200 - 150 * yy / h
        b = 128 + 100 * np.sin((xx + 3 * k) / 9.0)
        out.append(np.clip(np.stack([r, g, b], -1), 0, 255).astype(np.uint8))
    return out


def test_colours_round_trip_and_the_swscale_path_agrees(tmp_path: Path) -> None:
    frames = _frames(6, 96, 130)
    path = tmp_path / "v.mp4"
    assert write_video(path, frames, 30.0, crf=18) == 6
    back = read_frames(path).astype(np.float64)
    ref = np.stack(frames).astype(np.float64)
    assert back.shape == ref.shape
    err = back - ref
    assert np.abs(err.mean(axis=(0, 1, 2))).max() < 2.0  # no colour shift in any channel
    assert np.abs(err).mean() < 3.0
    # FFmpeg's own conversion of the same frames lands as close (the two agree)
    sw = np.stack(
        [
            av.VideoFrame.from_ndarray(f, format="rgb24")
            .reformat(format="yuv420p")
            .to_ndarray(format="rgb24")
            for f in frames
        ]
    ).astype(np.float64)
    assert np.abs(back - sw).mean() < 3.0
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert (s.codec_context.name, s.codec_context.pix_fmt) == ("h264", "yuv420p")
        assert (s.codec_context.width, s.codec_context.height) == (130, 96)


def test_odd_sizes_are_cropped_to_even(tmp_path: Path) -> None:
    path = tmp_path / "odd.mp4"
    write_video(path, _frames(2, 51, 77), 30.0)
    assert read_frames(path).shape == (2, 50, 76, 3)


@pytest.mark.parametrize(("ext", "name"), [(".png", "png"), (".jpg", "jpeg")])
def test_a_still_image_is_not_a_video(tmp_path: Path, ext: str, name: str) -> None:
    image = tmp_path / f"still{ext}"
    assert cv2.imwrite(str(image), _frames(1, 48, 64)[0])
    renamed = tmp_path / "drag.mp4"
    renamed.write_bytes(image.read_bytes())
    with pytest.raises(GmvhError, match=rf"drag.mp4: a still image \({name}\), not a video"):
        probe_video(renamed)


def test_iter_frames_with_a_step_yields_every_step_th_frame(tmp_path: Path) -> None:
    # frame i is filled with grey level 10 * i, so each decoded frame names its index
    frames = [np.full((32, 48, 3), 10 * i, np.uint8) for i in range(20)]
    path = tmp_path / "v.mp4"
    write_video(path, frames, fps=30.0)
    got = [int(round(float(f.mean()) / 10)) for f in iter_frames(path, 3, 17, step=5)]
    assert got == [3, 8, 13]
    assert len(list(iter_frames(path, 3, 17))) == 14
    # (a negative start decoded from frame 0, read as if it were frame -2)
    for start, step in ((-2, 1), (0, 0)):
        with pytest.raises(GmvhError, match=rf"v\.mp4: no such frame range: from {start} in "):
            list(iter_frames(path, start, 5, step=step))


def test_prefetch_yields_the_same_frames_in_order(tmp_path: Path) -> None:
    frames = [np.full((32, 48, 3), 10 * i, np.uint8) for i in range(20)]
    path = tmp_path / "v.mp4"
    write_video(path, frames, fps=30.0)
    plain = list(iter_frames(path, 2, 18, gray=True))
    ahead = list(prefetch(iter_frames(path, 2, 18, gray=True), depth=3))
    assert len(ahead) == len(plain) == 16
    assert all(np.array_equal(a, b) for a, b in zip(ahead, plain, strict=True))


def test_prefetch_raises_the_decoders_error_after_the_good_frames() -> None:
    def broken() -> Iterator[np.ndarray]:
        yield np.zeros((2, 2), np.uint8)
        yield np.ones((2, 2), np.uint8)
        raise GmvhError("v.mp4", "unreadable or corrupt video (test)")

    got = []
    with pytest.raises(GmvhError, match="corrupt video"):
        for frame in prefetch(broken()):
            got.append(int(frame[0, 0]))
    assert got == [0, 1]


def test_closing_prefetch_stops_its_thread_and_closes_the_source() -> None:
    closed = threading.Event()

    def endless() -> Iterator[np.ndarray]:
        try:
            while True:
                yield np.zeros((2, 2), np.uint8)
        finally:
            closed.set()

    before = threading.active_count()
    it = prefetch(endless(), depth=2)
    next(it)
    assert threading.active_count() == before + 1
    it.close()
    assert closed.is_set()  # the decoder (its container) is closed, not left to the GC
    assert threading.active_count() == before


def _noise_video(
    path: Path,
    codec: str,
    n: int,
    options: dict[str, str] | None = None,
    container_options: dict[str, str] | None = None,
) -> Path:
    """n frames of seeded 64 x 48 noise at 30 fps (large packets: a cut lands inside one)."""
    rng = np.random.default_rng(0)
    with av.open(str(path), "w", options=container_options or {}) as c:
        s = c.add_stream(codec, rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        if options:
            s.options = options
        for _ in range(n):
            img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            for packet in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(packet)
        for packet in s.encode():
            c.mux(packet)
    return path


def test_a_fragmented_mp4_cut_inside_its_last_frame_and_an_empty_file_are_named(
    tmp_path: Path,
) -> None:
    """A fragmented MP4 (a camera that writes as it films) has no frame count either: cut, its
    last packet is flagged corrupt, and one frame fewer decodes without an error."""
    full = _noise_video(tmp_path / "frag.mp4", "libx264", 30, {"g": "10", "bf": "0"},
                        {"movflags": "frag_keyframe+empty_moov"})  # fmt: skip
    assert probe_video(full).n_frames == 30
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(full.read_bytes()[:-1000])  # (inside the last frame: 300 is in a trailing box)
    with pytest.raises(
        GmvhError, match=r"cut.mp4: its last frame's data \(frame \d+\) is cut short"
    ):
        probe_video(cut)
    empty = tmp_path / "empty.mp4"
    empty.touch()
    with pytest.raises(GmvhError, match=r"empty.mp4: empty file \(0 bytes\), not a video"):
        probe_video(empty)


def test_a_matroska_file_cut_short_is_named_truncated(tmp_path: Path) -> None:
    """MKV/WebM hold no frame count: a file cut in half demuxes half its frames without an
    error, and only its header's duration shows that frames are missing."""
    full = _noise_video(tmp_path / "full.mkv", "mpeg4", 90)
    assert probe_video(full).n_frames == 90
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(GmvhError, match=r"header's duration says 3\.00 s: the file is truncated"):
        probe_video(cut)


def test_a_matroska_file_whose_audio_outlasts_its_video_is_whole(tmp_path: Path) -> None:
    """The header's duration covers every stream: a camera's audio track 1 s longer than the
    video is not a cut."""
    path = tmp_path / "va.mkv"
    with av.open(str(path), "w") as c:
        v = c.add_stream("mpeg4", rate=30)
        v.width, v.height, v.pix_fmt = 64, 48, "yuv420p"
        a = c.add_stream("mp2", rate=44100)
        a.layout = "mono"
        for _ in range(60):  # 2 s of video
            for packet in v.encode(av.VideoFrame(64, 48, "yuv420p")):
                c.mux(packet)
        for packet in v.encode():
            c.mux(packet)
        for k in range(3 * 44100 // 1152):  # 3 s of silence
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1152), np.int16), "s16", "mono")
            frame.sample_rate, frame.pts = 44100, k * 1152
            for packet in a.encode(frame):
                c.mux(packet)
        for packet in a.encode():
            c.mux(packet)
    assert probe_video(path).n_frames == 60


def test_a_workers_decoder_takes_its_share_of_the_cores_and_the_same_frames(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gmvh_core.parallel import SHARE_ENV
    from gmvh_core.video import decoder_threads

    path = tmp_path / "v.mp4"
    write_video(path, _frames(12, 48, 64), 30.0)
    monkeypatch.delenv(SHARE_ENV, raising=False)
    assert decoder_threads() is None  # a process of its own: FFmpeg's count
    alone = read_frames(path)
    monkeypatch.setenv(SHARE_ENV, "1")
    assert decoder_threads() == 1
    np.testing.assert_array_equal(read_frames(path), alone)


def test_an_mp4_cut_before_its_index_is_named_truncated(tmp_path: Path) -> None:
    """A recording copied before it stopped has no moov box yet: named so, not as FFmpeg's
    "Invalid data found when processing input"; a junk file keeps FFmpeg's word."""
    from gmvh_core.video import _mp4_index_missing

    full = tmp_path / "full.mp4"
    write_video(full, [np.full((16, 16, 3), i, np.uint8) for i in range(30)], 30.0)
    assert not _mp4_index_missing(full)
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(GmvhError, match=r"cut.mp4: an MP4 whose index .* the file is truncated"):
        probe_video(cut)
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    assert not _mp4_index_missing(junk)
    with pytest.raises(GmvhError, match="unreadable or corrupt video") as err:
        probe_video(junk)
    # FFmpeg's own words, once: not PyAV's "[Errno 1094995529]" and the path a second time
    assert str(err.value) == f"{junk}: unreadable or corrupt video (Invalid data found when " \
        "processing input)"  # fmt: skip


def test_a_relative_name_with_a_colon_is_a_file_not_a_protocol(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`take1:30.mp4` or a folder `d:1` read as FFmpeg's protocol `take1`/`d` ("Protocol not
    found": a traceback from simulate, "unreadable or corrupt" from ingest)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d:1").mkdir()
    frames = [np.full((16, 16, 3), 10 * i, np.uint8) for i in range(5)]
    for name in ("take1:30.mp4", "d:1/v.mp4"):
        assert write_video(name, frames, 30.0) == 5
        assert probe_video(name).n_frames == 5
        assert read_frames(name).shape == (5, 16, 16, 3)


def test_an_ffmpeg_error_of_its_own_kind_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """PyAV's errors that are no OSError (ProtocolNotFoundError) printed a traceback."""
    import argparse

    from workbench import cli

    def fails(args: argparse.Namespace) -> int:
        raise av.error.ProtocolNotFoundError(-1330794744, "Protocol not found", "x:1.mp4")

    parser = argparse.ArgumentParser()
    parser.add_argument("--verbose", action="store_true")
    parser.set_defaults(func=fails, command="stand-in")
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main([]) == 2
    assert capsys.readouterr().err == "gmvh: error: x:1.mp4: Protocol not found (FFmpeg)\n"


def _moving_video(path: Path, codec: str, options: dict[str, str], vfr: bool = False) -> Path:
    """60 frames of a pattern moving a pixel a frame (P and B frames compress it), key frames
    every 12; with `vfr` the frames' times have uneven gaps (a phone's variable rate)."""
    frames = _frames(60, 48, 64)
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=30)
        s.width, s.height = 64, 48
        s.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
        s.options = options
        if vfr:
            s.codec_context.time_base = Fraction(1, 1000)
        t = 0
        for k, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            if vfr:
                frame.pts, frame.time_base = t, Fraction(1, 1000)
                t += 25 + 20 * (k % 3)
            for packet in s.encode(frame):
                c.mux(packet)
        for packet in s.encode():
            c.mux(packet)
    return path


@pytest.mark.parametrize(
    ("name", "codec", "options", "vfr"),
    [
        ("b.mp4", "libx264", {"g": "12", "bf": "3"}, False),  # B-frames: decode order differs
        ("vfr.mp4", "libx264", {"g": "12", "bf": "2"}, True),
        ("b.avi", "mpeg4", {"g": "12", "bf": "2"}, False),  # AVI: packets may lack their times
        ("all_key.mkv", "mjpeg", {}, False),
    ],
)
def test_a_seek_to_a_later_frame_gives_the_frames_a_full_decode_gives(
    tmp_path: Path,
    name: str,
    codec: str,
    options: dict[str, str],
    vfr: bool,
    monkeypatch,
    caplog,
) -> None:
    """`decode(seek=True)` (ingest's cut of a long video) yields the very frames, counted as
    decoded, that decoding every frame from the first yields: at and between key frames, to a
    stop and to the end; in MP4 and MKV by a seek (AVI may fall back to decoding them all)."""
    import gmvh_core.video as V

    seeks: list[int] = []
    real_open = V.av.open

    class Counting:  # (counts the seeks the decoder's containers make)
        def __init__(self, container: Any) -> None:
            self.c = container

        def __getattr__(self, name: str) -> Any:
            return getattr(self.c, name)

        def __enter__(self) -> Counting:
            self.c.__enter__()
            return self

        def __exit__(self, *exc: Any) -> None:
            self.c.__exit__(*exc)

        def seek(self, *a: Any, **k: Any) -> None:
            seeks.append(1)
            self.c.seek(*a, **k)

    monkeypatch.setattr(V.av, "open", lambda *a, **k: Counting(real_open(*a, **k)))
    path = _moving_video(tmp_path / name, codec, options, vfr)
    caplog.set_level("INFO", logger="gmvh_core.video")
    for start, stop in [(1, 4), (11, 13), (12, 20), (25, None), (47, 52), (59, None)]:
        full = [f.to_ndarray(format="rgb24") for f in V.decode(path, start, stop)]
        sought = [f.to_ndarray(format="rgb24") for f in V.decode(path, start, stop, seek=True)]
        assert len(full) == len(sought) == min(stop or 60, 60) - start
        assert all(np.array_equal(a, b) for a, b in zip(full, sought, strict=True)), (start, stop)
    if not name.endswith(".avi"):  # (each start reached by a seek, none decoded from 0)
        assert len(seeks) == 6 and "landed past it" not in caplog.text


def test_the_frame_rate_from_frame_times_is_taken_only_where_their_gaps_agree() -> None:
    """(n - 1) over the first to last frame's time is the rate where the frames' own median
    gap says the same (a file re-timed by -itsscale: its container's average counts the last
    frame's old duration); a file cut with `-ss T -c copy` counts frames before the cut that
    its span does not hold, and keeps the container's rate (found by a review: 41.5 for 30)."""
    from gmvh_core.video import _rate_of_times

    tb = Fraction(1, 15360)
    assert _rate_of_times(234.53, 300, [0, 299 * 64, 64], tb) == pytest.approx(240.0)
    assert _rate_of_times(30.0, 120, [0, 85 * 512, 512], tb) == 30.0  # (35 frames not in it)
    assert _rate_of_times(30.0, 300, [0, 299 * 512, 512], tb) == 30.0  # (they agree: its own)
    assert _rate_of_times(30.0, 300, [], tb) == 30.0
