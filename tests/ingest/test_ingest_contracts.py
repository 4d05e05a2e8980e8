"""Contracts of docs/INGEST.md for a user's real recording, each pinned by a mutation test.

Every test here reads a recording the way a user's file would be written (a CSV with a BOM, a
logger's own clock, a millisecond time column in a wide file, a short dropout) and checks the
documented behaviour through the CLI or the public readers.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
from ingest_helpers import drag_force, frames, write_columns

from gmvh_core.errors import GmvhError
from gmvh_core.ingest import (
    ColumnMapping,
    IngestConfig,
    ingest,
    read_columns_csv,
    read_wide_csv,
)
from gmvh_core.recording import Force, load_clip, parse_force_csv
from gmvh_core.video import probe_video, read_frames
from workbench.cli import main


def _noise_video(path: Path, codec: str, n: int, options: dict[str, str] | None = None,
                 stream_options: dict[str, str] | None = None) -> Path:  # fmt: skip
    """`n` frames of seeded noise, 64 x 48 at 30 fps (noise: every frame differs)."""
    with av.open(str(path), "w", options=options or {}) as c:
        s = c.add_stream(codec, rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        if stream_options:
            s.options = stream_options
        rng = np.random.default_rng(0)
        for _ in range(n):
            img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            for packet in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(packet)
        for packet in s.encode():
            c.mux(packet)
    return path


def run(tmp_path: Path, *args: str | Path) -> tuple[int, Path]:
    out = tmp_path / "DATA"
    argv = ["ingest", "--material", "sand", "--out", str(out), *(str(a) for a in args)]
    return main(argv), out


def test_a_csv_saved_with_a_byte_order_mark_reads_its_first_column(tmp_path: Path) -> None:
    """A UTF-8 CSV with a byte order mark (Excel's "CSV UTF-8") is read as the same file
    without one: its first header name is `t_s`, not a missing column."""
    p = tmp_path / "excel.csv"
    p.write_text("t_s,fx_n,fy_n\n0.0,1.5,0.5\n0.1,2.5,0.25\n", encoding="utf-8-sig")
    assert p.read_bytes().startswith(b"\xef\xbb\xbf")
    force = read_columns_csv(p, ColumnMapping())
    np.testing.assert_allclose(force.t_s, [0.0, 0.1])
    np.testing.assert_allclose(force.fx_n, [1.5, 2.5])
    np.testing.assert_allclose(force.fy_n, [0.5, 0.25])


def test_a_wide_files_times_are_converted_by_the_time_unit(tmp_path: Path) -> None:
    """The time unit converts the times to seconds in the wide GM10-ts layouts too, as the
    force unit converts their forces to newtons (docs/INGEST.md: "Times are converted to
    seconds (`--time-unit s|ms|us`)")."""
    p = tmp_path / "gm10.csv"
    p.write_text("m7,0,10,20,30,100,200,300,400\n", encoding="utf-8")
    (drag,) = read_wide_csv(p, False, time_unit="ms", force_unit="gf")
    np.testing.assert_allclose(drag.t_s, [0.0, 0.01, 0.02, 0.03])
    np.testing.assert_allclose(drag.force, np.array([100, 200, 300, 400]) * 9.80665e-3)
    (us,) = read_wide_csv(p, False, time_unit="us")
    np.testing.assert_allclose(us.t_s, [0.0, 1e-5, 2e-5, 3e-5])


def test_a_tare_reaching_into_the_drag_is_refused_on_a_loggers_own_clock(
    tmp_path: Path, mp4: Path, catalog: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--tare-s T` averages the first T seconds *of the record* and must end before the
    probe touches the grains: a logger whose clock starts at 100 s (force-offset 100) with a
    tare reaching past the drag's start is refused, nothing written, as one at 0 s is."""
    t = 100.0 + np.arange(0, 3, 0.005)
    f = drag_force(t - 100.3, 0.3, 1.2)  # contact at 100.3 s
    csv = write_columns(tmp_path / "clock.csv", t, f - 1.5, np.full_like(t, 0.7), "t_s,fx_n,fy_n")
    base: list[str | Path] = ["--video", mp4, "--force", csv, "--catalog", catalog]
    base += ["--force-offset-s", "100"]
    rc, out = run(tmp_path, *base, "--tare-s", "0.9", "--clip-id", "late")
    assert rc == 2 and not (out / "sand" / "late").exists()
    assert "--tare-s 0.9 averages the force up to 100.900 s, past" in capsys.readouterr().err
    # given phase start (checked before the transcode): the same
    rc, out = run(tmp_path, *base, "--tare-s", "0.9", "--phase-start-s", "100.7", "--clip-id", "g")
    assert rc == 2 and not (out / "sand" / "g").exists()
    assert "past the drag's phase start 100.700 s" in capsys.readouterr().err
    # a tare before the contact is taken, on that clock
    rc, out = run(tmp_path, *base, "--tare-s", "0.2", "--clip-id", "ok")
    assert rc == 0
    clip = load_clip(out / "sand" / "ok")
    assert clip.meta.extra["ingest"]["force"]["tare_n"] == pytest.approx([-1.5, 0.7])
    assert 100.55 <= clip.meta.phase_start_s <= 100.7


def _dropped(tmp_path: Path, name: str, hole: tuple[float, float]) -> Path:
    t = np.arange(0, 3.0, 0.001)
    t = t[(t < hole[0]) | (t > hole[1])]
    f = drag_force(t, 0.3, 1.5) + 0.02 * np.random.default_rng(1).standard_normal(len(t))
    return write_columns(tmp_path / name, t, f, 0.25 * f, "t_s,fx_n,fy_n")


def test_a_dropout_longer_than_a_frame_is_refused_a_shorter_one_bridged(
    tmp_path: Path, mp4: Path, catalog: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Over the video's span the force may have no hole longer than one video frame and 5 of
    its sampling steps (docs/INGEST.md): at 30 fps and 1 kHz a 0.1 s dropout (3 frames) is
    refused, nothing written; a 20 ms one (under a frame) is taken."""
    csv = _dropped(tmp_path, "drop.csv", (0.8995, 0.9995))
    rc, out = run(tmp_path, "--video", mp4, "--force", csv, "--catalog", catalog, "--clip-id", "a")
    assert rc == 2 and not (out / "sand" / "a").exists()
    assert "the force has no samples from 0.899 to 1.000 s" in capsys.readouterr().err
    csv = _dropped(tmp_path, "blip.csv", (0.8995, 0.9185))
    rc, out = run(tmp_path, "--video", mp4, "--force", csv, "--catalog", catalog, "--clip-id", "b")
    assert rc == 0 and (out / "sand" / "b" / "force.csv").is_file()


def test_an_roi_to_the_edge_of_an_odd_sized_video_is_kept_inside_the_stored_frame(
    tmp_path: Path, avi: Path, catalog: Path
) -> None:
    """`--roi` is in pixels of the input video and must lie inside it; an odd width or height
    loses its last column or row (docs/INGEST.md), so an ROI reaching the input's right and
    bottom edges of an 83 x 61 video is taken and ends at the 82 x 60 stored frame's edges."""
    rc, out = run(tmp_path, "--video", avi, "--catalog", catalog, "--roi", "3,1,80,60")
    assert rc == 0
    m = load_clip(out / "sand" / "phone").meta
    assert (m.width, m.height) == (82, 60)
    assert m.roi_px == [3, 1, 79, 59]
    assert m.extra["ingest"]["roi_source_px"] == [3, 1, 80, 60]


def _bar_column(img: np.ndarray) -> int:
    """The column of ingest_helpers.frames' bright bar (at 3 i in frame i)."""
    return int(np.argmax(img.astype(float).mean(axis=(0, 2))))


def test_a_cut_of_a_copyable_mp4_stores_only_the_cut_frames(
    tmp_path: Path, mp4: Path, force_csv: Path, catalog: Path
) -> None:
    """`--first-frame S --frames N` keeps only source frames S..S+N-1, and a cut video is
    always transcoded (docs/INGEST.md), even an H.264 MP4 that would be copied whole: the
    stored video holds N frames and its frame 0 is source frame S."""
    args: list[str | Path] = ["--video", mp4, "--force", force_csv, "--catalog", catalog]
    rc, out = run(tmp_path, *args, "--first-frame", "15", "--frames", "30")
    assert rc == 0
    clip = load_clip(out / "sand" / "drag", check_video=True)
    assert clip.meta.extra["ingest"]["video"]["transcoded"] is True
    assert probe_video(clip.video_path).n_frames == 30
    stored = read_frames(clip.video_path, 0, 30)
    assert [_bar_column(stored[i]) for i in (0, 29)] == [45, (3 * 44) % 64]


def test_a_video_cut_short_inside_its_frames_is_refused(
    tmp_path: Path, catalog: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A truncated file is refused where it can be told (docs/INGEST.md): an MP4 whose index
    stands before its frames, cut at 90% of its bytes, decodes about a tenth fewer frames
    than its index counts (more than the 2% a container count may be off), and nothing is
    written."""
    video = _noise_video(tmp_path / "fs.mp4", "libx264", 60, {"movflags": "faststart"},
                         {"bf": "0", "g": "10"})  # fmt: skip
    data = video.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: int(len(data) * 0.9)])
    rc, out = run(tmp_path, "--video", cut, "--catalog", catalog)
    assert rc == 2 and not (out / "sand" / "cut").exists()
    assert "of its 60 frames decode: the file is truncated or corrupt" in capsys.readouterr().err


def test_a_matroska_video_cut_a_tenth_short_is_refused(
    tmp_path: Path, catalog: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A Matroska/WebM file whose streams end before its header's duration is refused as
    truncated (docs/INGEST.md), not only one cut in half: 90% of a 3 s MKV's bytes."""
    full = _noise_video(tmp_path / "full.mkv", "mpeg4", 90)
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.9)])
    rc, out = run(tmp_path, "--video", cut, "--catalog", catalog)
    assert rc == 2 and not (out / "sand" / "cut").exists()
    assert "header's duration says 3.00 s: the file is truncated" in capsys.readouterr().err


def test_a_stored_force_with_a_repeated_time_is_refused() -> None:
    """force.csv's `t_s` is strictly increasing (docs/FORMAT.md): a clip's file with a time
    written twice (an edited or merged file) is refused, naming the row."""
    text = "t_s,fx_n,fy_n\n0.00,1,0\n0.01,1,0\n0.01,2,0\n0.02,1,0\n"
    with pytest.raises(GmvhError, match="time is not strictly increasing at row 4"):
        parse_force_csv(text, "force.csv")


def test_a_phase_past_the_end_of_the_force_is_not_read_as_its_last_value() -> None:
    """A clip's phase force is read only over the force it has: a span that ends after the
    last sample (a phase_end_s edited past the recording) is refused, not padded with the
    end value."""
    t = np.arange(0, 2.001, 0.01)
    force = Force(t_s=t, fx_n=np.ones_like(t), fy_n=np.zeros_like(t))
    assert force.resample(0.5, 2.0, 10).shape == (10,)
    with pytest.raises(GmvhError, match=r"not the span 0\.500\.\.2\.500 s"):
        force.resample(0.5, 2.5, 10)
    with pytest.raises(GmvhError, match=r"not the span -0\.500\.\.1\.000 s"):
        force.resample(-0.5, 1.0, 10)


@pytest.mark.parametrize("roi", ["10,5,55,40", "10,5,40,44"])
def test_an_roi_a_pixel_past_the_frame_is_refused(
    tmp_path: Path, mp4: Path, catalog: Path, roi: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--roi X,Y,W,H` must lie inside the input frame (docs/INGEST.md): one a single pixel
    past the right or the bottom edge of a 64 x 48 video is refused, not clamped in silence."""
    rc, out = run(tmp_path, "--video", mp4, "--catalog", catalog, "--roi", roi)
    assert rc == 2 and not (out / "sand" / "drag").exists()
    assert f"ROI {roi} is not inside the 64x48 frame" in capsys.readouterr().err


def test_a_constant_rate_video_whose_first_frame_is_late_is_not_variable_rate(
    tmp_path: Path, catalog: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """`time_dev_s` is the largest gap between the frames' own times and `i / fps` from the
    first frame (docs/INGEST.md): a constant 30 fps stream whose first frame is stamped 0.5 s
    (a phone's or an editor's start offset) deviates by nothing and is not warned of."""
    video = tmp_path / "late.mp4"
    with av.open(str(video), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.time_base = Fraction(1, 30)
        for i, img in enumerate(frames(40, 48, 64)):
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts, frame.time_base = 15 + i, Fraction(1, 30)
            for packet in s.encode(frame):
                c.mux(packet)
        for packet in s.encode():
            c.mux(packet)
    rc, out = run(tmp_path, "--video", video, "--catalog", catalog)
    assert rc == 0
    m = load_clip(out / "sand" / "late").meta
    assert m.n_frames == 40 and m.extra["ingest"]["video"]["time_dev_s"] < 1e-3
    assert "variable frame rate" not in caplog.text


def test_estimates_query_clip_keeps_its_margin_on_each_side_of_the_phase(
    tmp_path: Path, mp4: Path, force_csv: Path, catalog: Path
) -> None:
    """With both phase flags and a margin (`gmvh estimate`'s query clip: "only the phase and
    0.25 s on each side", docs/INGEST.md), the stored frames span the phase widened by the
    margin at both ends, on the force's clock."""
    cfg = IngestConfig(
        video=mp4, material="sand", out=tmp_path / "DATA", force=force_csv, catalog=catalog,
        phase_start_s=0.5, phase_end_s=1.0, phase_margin_s=0.25,
    )  # fmt: skip
    clip = ingest(cfg)
    m = clip.meta
    first, stop = m.extra["ingest"]["source_frames"]
    assert 0 < first and stop < 60  # (a part of the video, not all of it)
    assert m.video_start_s <= 0.5 - 0.25 + 1e-9
    assert m.frame_time(m.n_frames - 1) >= 1.0 + 0.25 - 1e-9
    assert (m.phase_start_s, m.phase_end_s) == (0.5, 1.0)
