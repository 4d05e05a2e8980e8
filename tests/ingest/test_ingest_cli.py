"""`gmvh ingest` end to end: real videos and force files round trip through load_clip."""

from __future__ import annotations

import filecmp
import json
import re
import shutil
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
from ingest_helpers import drag_force, frames, tag_matrix, tag_rotate_clockwise, write_columns

from gmvh_core.catalog import shipped_catalog_path
from gmvh_core.errors import GmvhError
from gmvh_core.ingest.videoin import inspect_video
from gmvh_core.recording import load_clip, load_dataset
from gmvh_core.video import probe_video, read_frames, write_video
from workbench.cli import main


def run(tmp_path: Path, *args: str | Path) -> tuple[int, Path]:
    out = tmp_path / "DATA"
    argv = ["ingest", "--material", "sand", "--out", str(out), *(str(a) for a in args)]
    return main(argv), out


def test_h264_mp4_is_copied_and_round_trips(tmp_path, mp4, force_csv, catalog, capsys) -> None:
    rc, out = run(tmp_path, "--video", mp4, "--force", force_csv, "--catalog", catalog)
    assert rc == 0
    assert "ingested" in capsys.readouterr().out
    clip = load_clip(out / "sand" / "drag", check_video=True)
    m = clip.meta
    assert (m.source, m.fps, m.width, m.height, m.n_frames) == ("real", 30.0, 64, 48, 60)
    assert m.entry_edge == "bottom" and m.has_force and m.video_start_s == 0.0
    assert filecmp.cmp(clip.video_path, mp4, shallow=False)
    assert m.extra["ingest"]["video"]["transcoded"] is False
    force = clip.load_force()
    np.testing.assert_allclose(np.diff(force.t_s), 0.01, atol=1e-6)
    assert force.t_s[0] == 0.0 and abs(force.t_s[-1] - 59 / 30) < 0.01
    # the force file ramps to 0.3 s and stops at 1.5 s: the phase lies between
    assert 0.25 <= m.phase_start_s <= 0.45 and 1.35 <= m.phase_end_s <= 1.55
    assert m.extra["ingest"]["phase_detected"] is True
    assert m.extra["provenance"]["git_commit"] and "av" in m.extra["provenance"]["packages"]
    pf = clip.phase_force(405)
    assert pf.shape == (405,)
    assert abs(float(np.median(pf)) - 4.0 * np.hypot(1, 0.25)) < 0.2
    assert load_dataset(out).catalog_path.read_text() == catalog.read_text()
    runs = json.loads((out / "dataset.json").read_text())["runs"]  # which commands made it
    assert [r["made"] for r in runs] == ["ingest"] and runs[0]["clip"] == "sand/drag"
    assert runs[0]["git_commit"] and runs[0]["command"]


def test_avi_is_transcoded(tmp_path, avi, force_csv, catalog) -> None:
    args = ["--video", avi, "--force", force_csv, "--catalog", catalog, "--roi", "10,5,60,40"]
    rc, out = run(tmp_path, *args, "--clip-id", "c1", "--depth-m", "0.06", "--speed-mps", "0.015")
    assert rc == 0
    clip = load_clip(out / "sand" / "c1", check_video=True)
    m = clip.meta
    assert (m.fps, m.width, m.height, m.n_frames) == (25.0, 82, 60, 50)
    assert m.roi_px == [10, 5, 60, 40] and (m.depth_m, m.speed_mps) == (0.06, 0.015)
    with av.open(str(clip.video_path)) as c:
        s = c.streams.video[0]
        assert (s.codec_context.name, s.codec_context.pix_fmt) == ("h264", "yuv420p")
    assert m.extra["ingest"]["video"]["transcoded"] is True
    assert m.extra["ingest"]["video"]["size"] == [83, 61]


def test_large_frames_are_scaled(tmp_path, force_csv, catalog) -> None:
    big = tmp_path / "big.mp4"
    write_video(big, frames(12, 200, 400), 60.0)
    args = ["--video", big, "--force", force_csv, "--catalog", catalog, "--max-side", "128"]
    rc, out = run(tmp_path, *args, "--roi", "100,50,200,100", "--phase-start-s", "0.05")
    assert rc == 0
    m = load_clip(out / "sand" / "big", check_video=True).meta
    assert (m.width, m.height, m.n_frames, m.fps) == (128, 64, 12, 60.0)
    assert m.extra["ingest"]["video"]["scale"] == pytest.approx(0.32)
    assert m.roi_px == [32, 16, 64, 32]
    assert m.phase_start_s == 0.05 and m.phase_end_s == pytest.approx(11 / 60)  # its last frame
    # (the stored force covers it: one 100 Hz sample past, at 0.19 s, so the clip ingests again)
    assert load_clip(out / "sand" / "big").load_force().t_s[-1] == pytest.approx(0.19)
    # --max-side 0 keeps the full size, where the default (1280) or a smaller side would scale
    rc, full = run(tmp_path / "full", *args[:-1], "0", "--roi", "100,50,200,100",
                   "--phase-start-s", "0.05")  # fmt: skip
    assert rc == 0
    m = load_clip(full / "sand" / "big", check_video=True).meta
    assert (m.width, m.height) == (400, 200) and m.roi_px == [100, 50, 200, 100]
    assert m.extra["ingest"]["video"]["scale"] == 1.0


def test_a_scaled_clips_roi_too_small_for_the_grid_is_said_in_the_source_pixels_too(
    tmp_path, force_csv, catalog, capsys
) -> None:
    """Found by a QA sweep: an ROI given in a 4K video's pixels was refused in the stored
    clip's ("ROI 7x7 ... needs 44 px deep"), so a retry at 48 px of the source was refused
    again; the refusal now says the ROI given and the size needed in the source's pixels."""
    from gmvh_core.tracking.config import TrackConfig
    from gmvh_core.tracking.grid import check_grid_fits, resolve_roi

    big = tmp_path / "big.mp4"
    write_video(big, frames(12, 200, 400), 60.0)
    args = ["--video", big, "--force", force_csv, "--catalog", catalog, "--max-side", "128"]
    rc, out = run(tmp_path, *args, "--roi", "100,50,120,100", "--phase-start-s", "0.05")
    assert rc == 0
    clip = load_clip(out / "sand" / "big")
    config = TrackConfig(grid_rows=11, grid_cols=12, min_cell_px=4.0)
    box = resolve_roi(clip, config, None)
    assert box == (32, 16, 38, 32)
    with pytest.raises(GmvhError) as err:
        check_grid_fits(box, "right", config, clip.video_path, clip)
    assert str(err.value).endswith(
        "ROI 38x32 is too small for a 11 x 12 grid (needs at least 4 px per cell: 44 px deep, 48 "
        "px across the right edge); in the source video's pixels, which ingest scaled by 0.32: "
        "the ROI given is 120x100, and the grid needs about 138 px deep, 150 px across"
    )
    with pytest.raises(GmvhError) as other:  # (another ROI than the one ingest scaled)
        check_grid_fits((0, 0, 10, 10), "right", config, clip.video_path, clip)
    assert "source video" not in str(other.value)


def test_b_frame_h264_is_transcoded(tmp_path, force_csv, catalog) -> None:
    src = tmp_path / "bframes.mp4"
    with av.open(str(src), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.options = {"bf": "2"}
        for img in frames(30, 48, 64):
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    rc, out = run(tmp_path, "--video", src, "--catalog", catalog)
    assert rc == 0
    m = load_clip(out / "sand" / "bframes", check_video=True).meta
    assert m.extra["ingest"]["video"]["transcoded"] is True and m.n_frames == 30


def test_offset_ms_and_resultant_column(tmp_path, mp4, catalog) -> None:
    t = np.arange(0, 4000, 2.0)  # ms
    f = drag_force(t / 1000, 0.4, 3.0)
    csv = tmp_path / "log.csv"
    write_columns(csv, t, f, np.zeros_like(t), "stamp,F,unused")
    args = ["--video", mp4, "--force", csv, "--catalog", catalog, "--time-col", "stamp"]
    args += ["--force-col", "F", "--time-unit", "ms", "--force-offset-s", "0.2"]
    rc, out = run(tmp_path, *args)
    assert rc == 0
    clip = load_clip(out / "sand" / "drag")
    m = clip.meta
    assert m.video_start_s == 0.2
    force = clip.load_force()
    assert force.t_s[0] == pytest.approx(0.2) and force.t_s[-1] == pytest.approx(
        0.2 + 59 / 30, abs=0.01
    )
    assert np.all(force.fy_n == 0)
    assert m.extra["ingest"]["force"]["resultant_only"] is True
    assert 0.3 <= m.phase_start_s <= 0.5 and m.phase_end_s == pytest.approx(0.2 + 59 / 30)
    assert force.t_s[-1] >= m.phase_end_s  # (the last frame's force: stored, not 6.7 ms short)
    # so a stored clip goes through ingest again (its force ended one frame short and was
    # refused: "force covers 0.2000..2.1600 s, not the video 0.2000..2.1667 s")
    again = ["--video", clip.video_path, "--force", clip.path / "force.csv", "--catalog", catalog,
             "--force-offset-s", "0.2", "--clip-id", "again"]  # fmt: skip
    assert run(tmp_path, *again)[0] == 0
    twice = load_clip(out / "sand" / "again").meta
    first = (m.phase_start_s, m.phase_end_s)
    assert (twice.phase_start_s, twice.phase_end_s) == pytest.approx(first, abs=0.02)
    # the same log in millinewtons, said so: stored in newtons, the same phase
    write_columns(csv, t, 1000 * f, np.zeros_like(t), "stamp,F,unused")
    rc, _ = run(tmp_path, *args, "--force-unit", "mN", "--clip-id", "milli")
    assert rc == 0
    milli = load_clip(out / "sand" / "milli")
    assert np.allclose(milli.load_force().fx_n, force.fx_n, rtol=1e-6)
    assert milli.meta.extra["ingest"]["force"]["force_unit"] == "mN"
    assert milli.meta.phase_start_s == pytest.approx(m.phase_start_s)
    # the same log under a logger's preamble: --skip-rows takes it as written, and says so
    text = csv.read_text()
    csv.write_text("Instrument: ATI Nano17, s/n 1\nRate: 500 Hz\n\n" + text)
    rc, _ = run(tmp_path, *args, "--force-unit", "mN", "--clip-id", "logger", "--skip-rows", "3")
    assert rc == 0
    logger = load_clip(out / "sand" / "logger")
    assert np.array_equal(logger.load_force().fx_n, milli.load_force().fx_n)
    assert logger.meta.extra["ingest"]["force"]["columns"]["skip_rows"] == 3


def test_a_load_cells_units_and_an_epoch_clock(tmp_path, mp4, catalog, caplog) -> None:
    """Gram-force, kilogram-force, pound-force and microseconds were not taken (a gauge's
    kgf was stored as newtons); a clock of Unix seconds lost the record's last sample."""
    t = np.arange(0, 4.0, 0.005)
    f = drag_force(t, 0.4, 3.0)
    base = ["--video", mp4, "--catalog", catalog, "--force-offset-s", "0.2"]
    csv = write_columns(tmp_path / "n.csv", t, f, np.zeros_like(t), "t_s,fx_n,fy_n")
    rc, out = run(tmp_path, *base, "--force", csv, "--clip-id", "newtons")
    assert rc == 0
    want = load_clip(out / "sand" / "newtons").load_force()
    for unit, per_newton in (
        ("gf", 1 / 9.80665e-3),
        ("kgf", 1 / 9.80665),
        ("lbf", 1 / 4.4482216152605),
    ):
        csv = write_columns(tmp_path / f"{unit}.csv", t, f * per_newton, np.zeros_like(t),
                            "t_s,fx_n,fy_n")  # fmt: skip
        rc, _ = run(tmp_path, *base, "--force", csv, "--force-unit", unit, "--clip-id", unit)
        assert rc == 0
        got = load_clip(out / "sand" / unit).load_force()
        np.testing.assert_allclose(got.fx_n, want.fx_n, rtol=1e-5, atol=1e-6)
    csv = write_columns(tmp_path / "us.csv", t * 1e6, f, np.zeros_like(t), "t_s,fx_n,fy_n")
    rc, _ = run(tmp_path, *base, "--force", csv, "--time-unit", "us", "--clip-id", "micro")
    assert rc == 0
    np.testing.assert_allclose(load_clip(out / "sand" / "micro").load_force().fx_n, want.fx_n,
                               atol=1e-5)  # fmt: skip
    epoch = 1766494800.0  # (23 Dec 2026, 13:00 UTC)
    csv = write_columns(tmp_path / "epoch.csv", t + epoch, f, np.zeros_like(t), "t_s,fx_n,fy_n")
    args = ["--video", mp4, "--catalog", catalog, "--force-offset-s", str(epoch + 0.2)]
    rc, _ = run(tmp_path, *args, "--force", csv, "--clip-id", "epoch")
    assert rc == 0
    got = load_clip(out / "sand" / "epoch").load_force()
    assert len(got.t_s) == len(want.t_s)
    np.testing.assert_allclose(got.fx_n, want.fx_n, atol=1e-5)
    assert "outside the" not in caplog.text and "saturated" not in caplog.text


def test_a_video_of_non_square_pixels_is_said(tmp_path, catalog, caplog) -> None:
    """Found by a QA sweep: a 48x48 file of 4:3 pixels (a player shows 64x48) was tracked
    as stored without a word, and an ROI measured in a player landed elsewhere."""
    from fractions import Fraction as F

    path = tmp_path / "sar.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 48, 48, "yuv420p"
        s.codec_context.sample_aspect_ratio = F(4, 3)
        for img in frames(30, 48, 48):
            for pk in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pk)
        for pk in s.encode():
            c.mux(pk)
    assert inspect_video(path).pixel_aspect == pytest.approx(4 / 3)
    with caplog.at_level("WARNING"):
        rc, out = run(tmp_path, "--video", path, "--catalog", catalog, "--clip-id", "sar")
    assert rc == 0
    assert f"{path}: its pixels are not square (sample aspect ratio 1.333)" in caplog.text
    m = load_clip(out / "sand" / "sar").meta
    assert (m.width, m.height) == (48, 48)
    assert m.extra["ingest"]["video"]["pixel_aspect"] == pytest.approx(4 / 3)
    caplog.clear()
    square = tmp_path / "square.mp4"
    write_video(square, frames(30, 48, 64), 30.0)
    assert inspect_video(square).pixel_aspect is None


def test_a_phones_slow_motion_video_is_said(tmp_path, catalog, caplog) -> None:
    """An Android slow-motion file (filmed at 240 fps, played at 30) was read as real time
    without a word: its motion read 8 times too slow (a size estimate 4 times too large)."""

    def write(path: Path, capture: str | None) -> Path:
        with av.open(str(path), "w", options={"movflags": "use_metadata_tags"}) as c:
            if capture is not None:
                c.metadata["com.android.capture.fps"] = capture
            s = c.add_stream("libx264", rate=30)
            s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
            for img in frames(30, 48, 64):
                for pk in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                    c.mux(pk)
            for pk in s.encode():
                c.mux(pk)
        return path

    slow = write(tmp_path / "slow.mp4", "240.000000")
    with caplog.at_level("WARNING"):
        rc, out = run(tmp_path, "--video", slow, "--catalog", catalog, "--clip-id", "slow")
    assert rc == 0
    assert f"{slow}: its com.android.capture.fps tag says it was filmed at 240 fps, and it " \
        "plays at 30: a slow-motion video" in caplog.text  # fmt: skip
    assert "motion 8 times too slow" in caplog.text and "-itsscale 0.125" in caplog.text
    m = load_clip(out / "sand" / "slow").meta
    assert m.extra["ingest"]["video"]["capture_fps"] == 240.0 and m.fps == 30.0
    # the same remuxed to Matroska: FFmpeg reads its tag names back in upper case (it was
    # read as real time)
    mkv = tmp_path / "slow.mkv"
    with av.open(str(slow)) as src, av.open(str(mkv), "w") as dst:
        dst.metadata.update(src.metadata)
        out_s = dst.add_stream_from_template(src.streams.video[0])
        for pk in src.demux(src.streams.video[0]):
            if pk.dts is not None:
                pk.stream = out_s
                dst.mux(pk)
    with av.open(str(mkv)) as c:
        assert "COM.ANDROID.CAPTURE.FPS" in {**c.metadata, **c.streams.video[0].metadata}
    assert inspect_video(mkv).capture_fps == 240.0
    caplog.clear()
    for name, tag in (("normal", "30.000000"), ("untagged", None)):  # (a phone's normal video)
        with caplog.at_level("WARNING"):
            video = write(tmp_path / f"{name}.mp4", tag)
            assert run(tmp_path, "--video", video, "--catalog", catalog, "--clip-id", name)[0] == 0
        assert "slow-motion" not in caplog.text


def test_a_slow_motion_video_retimed_as_the_advice_says_reads_its_capture_rate(
    tmp_path, catalog, caplog
) -> None:
    """Found by a QA sweep: `ffmpeg -itsscale 0.125 -c copy` (the slow-motion advice) keeps the
    last frame's 30 fps duration, and the frame rate was read from the container's average
    rate, which counts it: 240 fps read as 234.5, said to be a variable rate, and every frame
    tracked. The rate is now (frames - 1) over the first to last frame's time."""
    src = tmp_path / "src.mp4"
    write_video(src, frames(30, 48, 64), 30.0)
    fast = tmp_path / "retimed.mp4"
    with av.open(str(src)) as a, av.open(str(fast), "w") as b:
        ins = a.streams.video[0]
        outs = b.add_stream_from_template(ins)
        packets = [pk for pk in a.demux(ins) if pk.dts is not None]
        for k, pk in enumerate(packets):
            assert pk.pts % 8 == 0 and pk.dts % 8 == 0
            pk.pts, pk.dts = pk.pts // 8, pk.dts // 8
            if k < len(packets) - 1:  # (the last keeps its old duration, as -itsscale leaves it)
                pk.duration = pk.duration // 8
            pk.stream = outs
            b.mux(pk)
    with av.open(str(fast)) as c:
        assert abs(float(c.streams.video[0].average_rate) - 240) > 1  # (what was read)
    assert probe_video(fast).fps == pytest.approx(240.0)
    assert probe_video(src).fps == 30.0  # (a constant-rate file: the container's own rate)
    with caplog.at_level("WARNING"):
        rc, out = run(tmp_path, "--video", fast, "--catalog", catalog, "--clip-id", "fast")
    assert rc == 0
    assert load_clip(out / "sand" / "fast").meta.fps == pytest.approx(240.0)
    assert "variable frame rate" not in caplog.text


def test_raw_counts_and_a_saturated_sensor_are_said(tmp_path, mp4, catalog, caplog) -> None:
    """A load cell's raw counts were stored as 85,747 N, and a force clipped flat at the
    sensor's range as the drag's, each without a word."""
    t = np.arange(0, 4.0, 0.005)
    f = drag_force(t, 0.4, 3.0) * (1 + 0.1 * np.sin(40 * t))
    base = ["--video", mp4, "--catalog", catalog, "--force-offset-s", "0.2"]
    csv = write_columns(tmp_path / "counts.csv", t, 21437 * f, np.zeros_like(t), "t_s,fx_n,fy_n")
    with caplog.at_level("WARNING"):
        rc, _ = run(tmp_path, *base, "--force", csv, "--clip-id", "counts")
    assert rc == 0
    assert f"{csv}: its typical drag force reads 8" in caplog.text
    assert "outside the 0.001-1000 N of a probe drag: is --force-unit right" in caplog.text
    caplog.clear()
    clipped = np.minimum(f, 0.9 * f.max())
    csv = write_columns(tmp_path / "flat.csv", t, clipped, np.zeros_like(t), "t_s,fx_n,fy_n")
    with caplog.at_level("WARNING"):
        rc, _ = run(tmp_path, *base, "--force", csv, "--clip-id", "flat")
    assert rc == 0
    assert f"{csv}: fx stays at its largest value" in caplog.text and "saturated" in caplog.text
    assert "outside the" not in caplog.text
    caplog.clear()
    csv = write_columns(tmp_path / "free.csv", t, f, np.zeros_like(t), "t_s,fx_n,fy_n")
    with caplog.at_level("WARNING"):
        rc, _ = run(tmp_path, *base, "--force", csv, "--clip-id", "free")
    assert rc == 0 and "saturated" not in caplog.text and "outside the" not in caplog.text
    # a coarse gauge (0.1 N steps, updated every 10 ms, logged every 1 ms) repeats its levels,
    # its extremes too: not a saturated sensor (a review found it warned twice)
    fine = np.arange(0, 4.0, 0.001)
    gauge = np.round(drag_force(np.floor(fine * 100) / 100, 0.4, 3.0) / 0.1) * 0.1
    csv = write_columns(tmp_path / "gauge.csv", fine, gauge, np.zeros_like(fine), "t_s,fx_n,fy_n")
    caplog.clear()
    with caplog.at_level("WARNING"):
        rc, _ = run(tmp_path, *base, "--force", csv, "--clip-id", "gauge")
    assert rc == 0 and "saturated" not in caplog.text
    low = np.maximum(f, np.quantile(f[(t > 0.6) & (t < 2.8)], 0.3))  # (cut at its smallest)
    csv = write_columns(tmp_path / "low.csv", t, low, np.zeros_like(t), "t_s,fx_n,fy_n")
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert run(tmp_path, *base, "--force", csv, "--clip-id", "low")[0] == 0
    assert "fx stays at its smallest value" in caplog.text and "read higher than" in caplog.text


@pytest.mark.parametrize(
    "layout, head", [("gm10ts", ["12"]), ("gm10ts-avd", ["12", "1", "0.015", "0.06"])]
)
def test_wide_layouts(tmp_path, mp4, catalog, layout, head) -> None:
    t = np.arange(0, 3, 0.01)
    rows = []
    for level in (2.0, 5.0):
        f = drag_force(t, 0.3, 1.6, level=level)
        rows.append(",".join(head + [f"{v:.4f}" for v in t] + [f"{v:.4f}" for v in f]))
    wide = tmp_path / "gm10.csv"
    wide.write_text("\n".join(rows) + "\n", encoding="utf-8")
    args = ["--video", mp4, "--force", wide, "--layout", layout, "--row", "1"]
    rc, out = run(tmp_path, *args, "--catalog", catalog)
    assert rc == 0
    clip = load_clip(out / "sand" / "drag")
    note = clip.meta.extra["ingest"]["force"]
    assert note["row"] == 1 and note["material_id"] == "12"
    assert note.get("params") == ({"a": 1.0, "v": 0.015, "d": 0.06} if len(head) > 1 else None)
    assert abs(float(np.median(clip.phase_force(100))) - 5.0) < 0.1
    assert 1.45 <= clip.meta.phase_end_s <= 1.65


def test_video_only(tmp_path, avi, catalog) -> None:
    rc, out = run(tmp_path, "--video", avi, "--catalog", catalog, "--phase-end-s", "1.5")
    assert rc == 0
    clip = load_clip(out / "sand" / "phone", check_video=True)
    assert clip.meta.has_force is False and not clip.force_path.exists()
    assert (clip.meta.phase_start_s, clip.meta.phase_end_s) == (0.0, 1.5)
    assert clip.meta.phase_frames() == (0, 38)
    rc, out = run(tmp_path, "--video", avi, "--clip-id", "whole")
    assert rc == 0  # DATA's own catalog now governs: no --catalog needed
    m = load_clip(out / "sand" / "whole").meta
    assert (m.phase_start_s, m.phase_end_s) == (0.0, pytest.approx(49 / 25))


def test_a_phase_too_short_to_track_is_said_at_ingest(tmp_path, avi, catalog, caplog) -> None:
    with caplog.at_level("WARNING"):
        rc, out = run(tmp_path, "--video", avi, "--catalog", catalog, "--phase-end-s", "1.5")
    assert rc == 0  # kept (a video-only clip), but a user learns now that track will refuse it
    assert "its constant-velocity phase holds 38 frames" in caplog.text
    assert "default preset tracks 155 steps" in caplog.text
    # an ROI too small for the default grid, said too (a 16x16 video was kept without a word)
    assert "ROI 74x27 is too small for a 11 x 12 grid" in caplog.text
    assert "gmvh track cannot track this clip (a larger --roi" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        rc, _ = run(tmp_path, "--video", avi, "--clip-id", "fits", "--roi", "0,0,83,61")
    assert rc == 0 and "too small for a" not in caplog.text


def test_a_phase_end_at_the_videos_duration_is_its_last_frame(tmp_path, avi, catalog) -> None:
    """50 frames at 25 fps: 2.0 s long, its last frame at 1.96 s. An end of 2.0 (the duration,
    as a player shows it) is the last frame; more than one frame past it is refused."""
    rc, out = run(tmp_path, "--video", avi, "--catalog", catalog, "--phase-end-s", "2.0")
    assert rc == 0
    m = load_clip(out / "sand" / "phone").meta
    assert m.phase_end_s == pytest.approx(49 / 25) and m.phase_frames() == (0, 50)
    rc, _ = run(tmp_path, "--video", avi, "--clip-id", "late", "--phase-end-s", "2.05")
    assert rc == 2 and not (out / "sand" / "late").exists()


def test_existing_clip_needs_overwrite(tmp_path, mp4, catalog, capsys) -> None:
    assert run(tmp_path, "--video", mp4, "--catalog", catalog)[0] == 0
    assert run(tmp_path, "--video", mp4)[0] == 2
    assert "clip exists" in capsys.readouterr().err
    assert run(tmp_path, "--video", mp4, "--overwrite", "--entry-edge", "left")[0] == 0
    assert json.loads((tmp_path / "DATA/sand/drag/meta.json").read_text())["entry_edge"] == "left"


def test_out_inside_a_data_set_is_refused(tmp_path, mp4, catalog, capsys) -> None:
    assert run(tmp_path, "--video", mp4, "--catalog", catalog)[0] == 0
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for inside in ("DATA/sand", "DATA/sand/drag", "DATA/new/place"):
        argv = [
            "ingest",
            "--material",
            "sand",
            "--video",
            str(mp4),
            "--out",
            str(tmp_path / inside),
        ]
        assert main(argv) == 2
        assert f"lies inside the data set {tmp_path / 'DATA'}" in capsys.readouterr().err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_portrait_phone_video_2997(tmp_path, catalog) -> None:
    """1080x1920 at 29.97 fps: scaled to 720x1280, frame times on the NTSC rate."""
    src = tmp_path / "portrait.mp4"
    write_video(src, frames(6, 1920, 1080), 30000 / 1001)
    rc, out = run(tmp_path, "--video", src, "--catalog", catalog, "--roi", "0,960,1080,960")
    assert rc == 0
    clip = load_clip(out / "sand" / "portrait", check_video=True)
    m = clip.meta
    assert (m.width, m.height, m.n_frames) == (720, 1280, 6)
    assert m.fps == pytest.approx(29.97, abs=1e-3)
    assert m.roi_px == [0, 640, 720, 640]
    assert m.phase_end_s == pytest.approx(5 * 1001 / 30000)
    assert probe_video(clip.video_path).fps == pytest.approx(m.fps, abs=1e-3)


def test_rotation_tag_is_applied(tmp_path, catalog) -> None:
    img = np.zeros((32, 64, 3), np.uint8)
    img[:8, :8] = (255, 0, 0)  # red block top-left of the stored (landscape) frame
    plain = tmp_path / "plain.mp4"
    write_video(plain, [img] * 4, 60.0)
    src = tag_rotate_clockwise(plain, tmp_path / "rot.mp4")
    rc, out = run(tmp_path, "--video", src, "--catalog", catalog)
    assert rc == 0
    clip = load_clip(out / "sand" / "rot", check_video=True)
    assert (clip.meta.width, clip.meta.height, clip.meta.fps) == (32, 64, 60.0)
    assert clip.meta.extra["ingest"]["video"]["rotation_deg"] == 270
    first = read_frames(clip.video_path, 0, 1)[0]
    assert first[2:6, 26:30, 0].mean() > 200 and first[2:6, 2:6, 0].mean() < 50  # now top-right


QUARTER = 65536  # 1.0 in the display matrix's 16.16 fixed point


@pytest.mark.parametrize(
    ("abcd", "rotation", "mirrored"),
    [
        ((1, 0, 0, 1), 0, False),
        ((0, 1, -1, 0), 270, False),  # shown turned clockwise (a portrait phone video)
        ((-1, 0, 0, -1), 180, False),
        ((0, -1, 1, 0), 90, False),
        ((-1, 0, 0, 1), 0, True),  # mirrored left-right (a front camera)
        ((1, 0, 0, -1), 180, True),  # upside down
        ((0, 1, 1, 0), 270, True),  # transposed
        ((0, -1, -1, 0), 90, True),  # transposed the other way
    ],
)
def test_every_display_matrix_of_quarter_turns_and_flips_is_applied(
    tmp_path, catalog, abcd, rotation, mirrored
) -> None:
    """The stored frames show what the matrix maps each pixel to, (a x + c y, b x + d y) with y
    down: a flip's matrix was refused (PyAV reads it as a half turn)."""
    h, w = 32, 64
    img = np.zeros((h, w, 3), np.uint8)
    blocks = {(4, 4): 0, (20, 4): 1}  # stored (x, y) centres of a red and a green 8 x 8 block
    for (x, y), ch in blocks.items():
        img[y - 4 : y + 4, x - 4 : x + 4, ch] = 255
    plain = tmp_path / "plain.mp4"
    write_video(plain, [img] * 4, 30.0)
    a, b, c, d = abcd
    src = tag_matrix(
        plain, tmp_path / "tagged.mp4", (a * QUARTER, b * QUARTER, c * QUARTER, d * QUARTER)
    )
    rc, out = run(tmp_path, "--video", src, "--catalog", catalog)
    assert rc == 0
    clip = load_clip(out / "sand" / "tagged", check_video=True)
    note = clip.meta.extra["ingest"]["video"]
    assert (note["rotation_deg"], note["mirrored"]) == (rotation, mirrored)
    shown_w, shown_h = (h, w) if b else (w, h)
    assert (clip.meta.width, clip.meta.height) == (shown_w, shown_h)
    first = read_frames(clip.video_path, 0, 1)[0]
    for (x, y), ch in blocks.items():
        # the block's centre (x - 0.5, y - 0.5) mapped about the frame's centre
        u, v = x - 0.5 - (w - 1) / 2, y - 0.5 - (h - 1) / 2
        sx = round(a * u + c * v + (shown_w - 1) / 2)
        sy = round(b * u + d * v + (shown_h - 1) / 2)
        assert first[sy - 2 : sy + 2, sx - 2 : sx + 2, ch].mean() > 200, (x, y, sx, sy)
        assert first[sy - 2 : sy + 2, sx - 2 : sx + 2, 2].mean() < 50


def test_a_force_sampled_coarser_than_the_frames_is_warned_of(tmp_path, catalog, caplog) -> None:
    """8 Hz against 30 fps: taken (enough samples), said, and its step noted."""
    src = tmp_path / "slow.mp4"
    write_video(src, frames(90, 48, 64), 30.0)
    t = np.arange(0, 4, 0.125)
    csv = write_columns(tmp_path / "slow.csv", t, np.ones_like(t), 0 * t, "t_s,fx_n,fy_n")
    rc, out = run(tmp_path, "--video", src, "--force", csv, "--catalog", catalog,
                  "--phase-start-s", "0.5", "--phase-end-s", "2.5")  # fmt: skip
    assert rc == 0
    assert "force samples are 0.125 s apart, 4 video frames" in caplog.text
    assert "--time-unit" not in caplog.text
    note = load_clip(out / "sand" / "slow").meta.extra["ingest"]["force"]
    assert note["sample_step_s"] == pytest.approx(0.125)


def test_phase_flags_outside_the_video_are_refused_before_the_transcode(
    tmp_path, catalog, caplog, capsys
) -> None:
    """A typo in --phase-start-s was said only after the whole video was transcoded."""
    from ingest_helpers import write_avi

    src = write_avi(tmp_path / "drag.avi", 20, 48, 64)
    caplog.set_level("INFO")
    rc, out = run(tmp_path, "--video", src, "--catalog", catalog, "--phase-start-s", "99")
    assert rc == 2 and not out.exists()
    assert "--phase-start-s 99 is outside the video (0.0000..0.7600 s of video time)" in (
        capsys.readouterr().err)  # fmt: skip
    assert "transcoding" not in caplog.text


def test_shipped_catalog_is_the_default(tmp_path, mp4) -> None:
    rc, out = run(tmp_path, "--video", mp4)
    assert rc == 0
    assert (out / "catalog.toml").read_text() == shipped_catalog_path("gm15").read_text()


def test_variable_frame_rate_is_measured(tmp_path, catalog, caplog) -> None:
    """A phone-style VFR video: a 0.2 s hole in the frame times is recorded and warned of."""
    src = tmp_path / "vfr.mp4"
    with av.open(str(src), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.codec_context.time_base = Fraction(1, 1000)
        s.options = {"bf": "0"}
        for i, img in enumerate(frames(20, 48, 64)):
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts, frame.time_base = (
                round(i * 1000 / 30) + (200 if i >= 10 else 0),
                s.codec_context.time_base,
            )
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    rc, out = run(tmp_path, "--video", src, "--catalog", catalog)
    assert rc == 0
    dev = load_clip(out / "sand" / "vfr").meta.extra["ingest"]["video"]["time_dev_s"]
    assert 0.05 < dev < 0.3  # relative to the average rate, which spreads the hole
    assert "variable frame rate" in caplog.text


def test_tare_removes_sensor_offset(tmp_path, mp4, catalog, capsys) -> None:
    t = np.arange(0, 3, 0.005)
    f = drag_force(t - 0.3, 0.3, 1.2)  # contact at 0.3 s
    csv = write_columns(tmp_path / "off.csv", t, f - 1.5, np.full_like(t, 0.7), "t_s,fx_n,fy_n")
    args = ["--video", mp4, "--force", csv, "--catalog", catalog, "--tare-s", "0.2"]
    rc, out = run(tmp_path, *args)
    assert rc == 0
    clip = load_clip(out / "sand" / "drag")
    assert clip.meta.extra["ingest"]["force"]["tare_n"] == pytest.approx([-1.5, 0.7])
    force = clip.load_force()
    assert abs(force.fy_n).max() < 1e-5 and abs(force.fx_n[:20]).max() < 1e-5
    assert 0.55 <= clip.meta.phase_start_s <= 0.7 and 1.4 <= clip.meta.phase_end_s <= 1.55
    # a tare that reaches into the drag is refused (it lowered the stored force in silence)
    args = ["--video", mp4, "--force", csv, "--catalog", catalog, "--tare-s", "0.9",
            "--clip-id", "late"]  # fmt: skip
    rc, out = run(tmp_path, *args)
    assert rc == 2 and not (out / "sand" / "late").exists()
    err = capsys.readouterr().err
    assert "--tare-s 0.9 averages the force up to 0.900 s, past the drag's phase start" in err


def test_an_untared_offset_is_warned_of(tmp_path, mp4, catalog, caplog) -> None:
    """Found by a QA sweep: a sensor offset of (-1.5, +0.7) N against a 1.2 N drag was kept
    without a word. The tared and the offset-free records are not warned of."""
    t = np.arange(0, 3, 0.005)
    f = drag_force(t - 0.3, 0.3, 1.2)
    off = write_columns(tmp_path / "off.csv", t, f - 1.5, np.full_like(t, 0.7), "t_s,fx_n,fy_n")
    base = ["--video", mp4, "--catalog", catalog]
    with caplog.at_level("WARNING"):
        assert run(tmp_path, *base, "--force", off, "--clip-id", "off")[0] == 0
    assert f"{off}: at rest, before the drag" in caplog.text
    assert "an untared sensor? --tare-s T subtracts" in caplog.text
    caplog.clear()
    clean = write_columns(tmp_path / "clean.csv", t, f, np.zeros_like(t), "t_s,fx_n,fy_n")
    with caplog.at_level("WARNING"):
        assert run(tmp_path, *base, "--force", off, "--tare-s", "0.2", "--clip-id", "tared")[0] == 0
        assert run(tmp_path, *base, "--force", clean, "--clip-id", "clean")[0] == 0
    assert "an untared sensor?" not in caplog.text


def test_data_catalog_governs(tmp_path, mp4, catalog, capsys) -> None:
    assert run(tmp_path, "--video", mp4, "--catalog", catalog)[0] == 0
    other = shipped_catalog_path("gm15")  # has millet; DATA's own catalog does not
    argv = ["ingest", "--video", str(mp4), "--material", "millet", "--catalog", str(other)]
    assert main([*argv, "--out", str(tmp_path / "DATA")]) == 2
    err = capsys.readouterr().err
    assert "DATA/catalog.toml" in err and "unknown material 'millet'" in err
    assert f"add its table to {tmp_path / 'DATA' / 'catalog.toml'}" in err


def test_segment_cut(tmp_path, mp4, force_csv, catalog) -> None:
    """--first-frame/--frames cut a segment: frame 0 of the clip is source frame 15 at 0.5 s."""
    args = ["--video", mp4, "--force", force_csv, "--catalog", catalog]
    rc, out = run(tmp_path, *args, "--first-frame", "15", "--frames", "30")
    assert rc == 0
    clip = load_clip(out / "sand" / "drag", check_video=True)
    m = clip.meta
    assert (m.n_frames, m.video_start_s) == (30, pytest.approx(0.5))
    assert m.extra["ingest"]["source_frames"] == [15, 45]
    force = clip.load_force()
    assert force.t_s[0] == pytest.approx(0.5) and force.t_s[-1] == pytest.approx(
        0.5 + 29 / 30, abs=0.01
    )
    assert m.phase_start_s == pytest.approx(0.5) and 1.35 <= m.phase_end_s <= 1.55
    got = read_frames(clip.video_path, 0, 1)[0].astype(float)
    want = read_frames(mp4, 15, 16)[0].astype(float)
    other = read_frames(mp4, 16, 17)[0].astype(float)
    assert np.abs(got - want).mean() < np.abs(got - other).mean()


def test_a_cut_at_a_frame_off_the_microsecond_grid_keeps_its_phase_force(
    tmp_path, mp4, catalog
) -> None:
    # at 30 fps frame 10 starts at 0.3333... s, but force.csv keeps microseconds (0.333333):
    # a drag that runs past the cut must still cover the phase it ends
    t = np.arange(0, 3.0, 0.001)
    f = drag_force(t, 0.3, 2.8)
    force = write_columns(tmp_path / "long.csv", t, f, 0.25 * f, "t_s,fx_n,fy_n")
    rc, out = run(tmp_path, "--video", mp4, "--force", force, "--catalog", catalog,
                  "--first-frame", "10", "--frames", "40")  # fmt: skip
    assert rc == 0
    clip = load_clip(out / "sand" / "drag")
    assert clip.meta.video_start_s == pytest.approx(1 / 3)
    assert clip.meta.phase_end_s == pytest.approx(clip.meta.video_start_s + 39 / 30)
    pf = clip.phase_force(405)
    assert pf.shape == (405,) and np.isfinite(pf).all()


def test_a_force_reported_at_bin_centres_covers_the_video(tmp_path, mp4, catalog, capsys) -> None:
    # a sensor (and the simulator) that reports each 10 ms bin at its centre starts 5 ms after
    # frame 0: within one step, so it covers the video; two steps late it does not
    t = np.arange(0.005, 2.5, 0.01)
    f = drag_force(t, 0.3, 1.5)
    half = write_columns(tmp_path / "half.csv", t, f, 0.25 * f, "t_s,fx_n,fy_n")
    rc, out = run(tmp_path, "--video", mp4, "--force", half, "--catalog", catalog)
    assert rc == 0
    assert np.isfinite(load_clip(out / "sand" / "drag").phase_force(405)).all()
    late = write_columns(tmp_path / "late.csv", t + 0.02, f, 0.25 * f, "t_s,fx_n,fy_n")
    rc, _ = run(tmp_path, "--video", mp4, "--force", late, "--catalog", catalog, "--overwrite")
    assert rc == 2
    assert (
        "force covers 0.0250..2.5150 s, not the video 0.0000..1.9667 s to within 8.33 ms at "
        "each end"
    ) in capsys.readouterr().err  # fmt: skip (a quarter of a 30 fps frame)
    # a 1 kHz log 4.2 ms after frame 0 was refused (half its step: 0.52 ms) where a 120 Hz
    # log as late was taken (found by a QA sweep): a quarter frame is the least asked
    t = np.arange(0.0042, 2.5, 0.001)
    fast = write_columns(tmp_path / "fast.csv", t, drag_force(t, 0.3, 1.5),
                         0.25 * drag_force(t, 0.3, 1.5), "t_s,fx_n,fy_n")  # fmt: skip
    rc, _ = run(tmp_path, "--video", mp4, "--force", fast, "--catalog", catalog, "--overwrite")
    assert rc == 0
    # a 120 Hz log written in ms to 2 decimals starts at 4.17 ms, 3 us past half a step
    t = np.round(np.arange(1 / 240, 2.5, 1 / 120) * 1000, 2) / 1000
    rounded = write_columns(tmp_path / "rounded.csv", t, drag_force(t, 0.3, 1.5),
                            0.25 * drag_force(t, 0.3, 1.5), "t_s,fx_n,fy_n")  # fmt: skip
    rc, _ = run(tmp_path, "--video", mp4, "--force", rounded, "--catalog", catalog, "--overwrite")
    assert rc == 0


def test_a_short_given_phase_names_the_cut_that_stores_it_alone(
    tmp_path, mp4, force_csv, catalog, caplog
) -> None:
    """The whole recording is kept as asked; the log names --first-frame/--frames for the
    drag alone, and those flags keep the same phase on the same clock."""
    base = ["--video", mp4, "--force", force_csv, "--catalog", catalog]
    phase = ["--phase-start-s", "0.5", "--phase-end-s", "0.8"]
    with caplog.at_level("INFO"):
        rc, out = run(tmp_path / "a", *base, *phase)
    assert rc == 0
    hint = re.search(r"the phase is 0\.3 s of the 2\.0 s kept; --first-frame (\d+) --frames "
                     r"(\d+) would store the drag alone", caplog.text)  # fmt: skip
    assert hint is not None, caplog.text
    whole = load_clip(out / "sand" / "drag").meta
    rc, out = run(tmp_path / "b", *base, *phase, "--first-frame", hint[1], "--frames", hint[2])
    assert rc == 0
    cut = load_clip(out / "sand" / "drag").meta
    assert cut.n_frames == int(hint[2]) < whole.n_frames
    assert (cut.phase_start_s, cut.phase_end_s) == (whole.phase_start_s, whole.phase_end_s)
    assert cut.phase_frames()[1] - cut.phase_frames()[0] == (
        whole.phase_frames()[1] - whole.phase_frames()[0])  # fmt: skip


def test_accented_file_names_keep_their_letters_plain(tmp_path, mp4, catalog, capsys) -> None:
    """Körner_ü.mp4 and Körner_ä.mp4 were both clip K_rner (the second refused as existing);
    a --clip-id with such letters is refused with the plain one to give."""
    for name in ("Körner_ü.mp4", "Körner_ä.mp4", "Straße 1.mp4"):
        shutil.copyfile(mp4, tmp_path / name)
        rc, out = run(tmp_path, "--video", tmp_path / name, "--catalog", catalog)
        assert rc == 0
    assert sorted(p.name for p in (out / "sand").iterdir()) == [
        "Korner_a", "Korner_u", "Strasse_1"]  # fmt: skip
    rc, _ = run(tmp_path, "--video", mp4, "--catalog", catalog, "--clip-id", "Körner_ö")
    assert rc == 2
    err = capsys.readouterr().err
    assert "--clip-id 'Körner_ö' may use only ASCII letters" in err
    assert err.rstrip().endswith(": e.g. --clip-id Korner_o")


def test_a_re_ingest_keeps_the_clip_id_an_earlier_gmvh_gave(
    tmp_path, mp4, catalog, capsys, caplog
) -> None:
    """Before session 24 Körner_ü.mp4 became clip K_rner: ingested again it is that clip
    (refused as existing), not a second copy Korner_u that a split could put in test."""
    shutil.copyfile(mp4, tmp_path / "Körner_ü.mp4")
    rc, out = run(tmp_path, "--video", mp4, "--catalog", catalog, "--clip-id", "K_rner")
    assert rc == 0  # (as the earlier gmvh named it)
    rc, _ = run(tmp_path, "--video", tmp_path / "Körner_ü.mp4", "--catalog", catalog)
    assert rc == 2 and "K_rner" in capsys.readouterr().err
    assert "ingested before as clip K_rner" in caplog.text
    assert sorted(p.name for p in (out / "sand").iterdir()) == ["K_rner"]


def test_a_material_of_unknown_size_and_density_is_left_unknown(
    tmp_path, mp4, force_csv, catalog, capsys
) -> None:
    """A recorded material whose size and density no one measured leaves them out of its
    catalog table (a value made up to fill them was scored and calibrated on as the truth):
    ingested, it is in no true value or class; the listing shows '-'; it cannot be simulated."""
    from gmvh_core.analysis.known import from_dataset
    from gmvh_core.catalog import load_catalog
    from gmvh_core.errors import GmvhError
    from gmvh_core.sim.clip import SimConfig, check_grain_counts

    text = catalog.read_text()
    sand = text[text.index("[materials.sand]") :].split("\n[", 1)[0]
    unknown = "\n".join(
        line.replace("[materials.sand]", "[materials.red_lentil]")
        for line in sand.splitlines()
        if not line.startswith(("size_mm", "density_kg_m3", "size_class", "density_class"))
    )
    own = tmp_path / "lab.toml"
    own.write_text(text + "\n" + unknown + "\n")
    argv = ["ingest", "--material", "red_lentil", "--out", str(tmp_path / "DATA"), "--video",
            str(mp4), "--force", str(force_csv), "--catalog", str(own)]  # fmt: skip
    assert main(argv) == 0
    known = from_dataset(load_dataset(tmp_path / "DATA"))
    assert "red_lentil" not in known.size_mm and "red_lentil" not in known.density_kg_m3
    assert "red_lentil" not in known.size_class and "red_lentil" not in known.density_class
    capsys.readouterr()
    assert main(["materials", "--catalog", str(own)]) == 0
    row = next(r for r in capsys.readouterr().out.splitlines() if r.startswith("red_lentil"))
    assert row.split()[1] == "-" and row.endswith("-/-")
    cat = load_catalog(own)
    with pytest.raises(GmvhError, match="materials.red_lentil has no size_mm or density_kg_m3"):
        check_grain_counts([cat.materials["red_lentil"]], SimConfig(), own)


def test_a_recording_names_its_bed(tmp_path, mp4, force_csv, catalog) -> None:
    """`--bed` names the bed preparation (it could be set only by editing meta.json), which
    `gmvh train --split-by bed` reads; without it the clip is its own bed."""
    from gmvh_core.learn.data import bed_of

    base = ["--video", mp4, "--force", force_csv, "--catalog", catalog]
    assert run(tmp_path, *base, "--clip-id", "d1", "--bed", "tray A")[0] == 0
    assert run(tmp_path, *base, "--clip-id", "d2")[0] == 0
    data = tmp_path / "DATA" / "sand"
    assert bed_of(load_clip(data / "d1")) == "tray A" and bed_of(load_clip(data / "d2")) is None
    with pytest.raises(SystemExit):
        run(tmp_path, *base, "--clip-id", "d3", "--bed", " ")


def test_ingest_config_takes_a_scripts_str_paths(tmp_path: Path) -> None:
    from gmvh_core.ingest.core import IngestConfig

    cfg = IngestConfig(video=str(tmp_path / "v.mp4"), material="sand", out=str(tmp_path / "d"),  # type: ignore[arg-type]
                       force=str(tmp_path / "f.csv"), catalog=None)  # fmt: skip
    assert (cfg.video, cfg.out, cfg.force) == (
        tmp_path / "v.mp4",
        tmp_path / "d",
        tmp_path / "f.csv",
    )
    assert cfg.catalog is None and cfg.material == "sand"  # (a str field stays a str)


def test_a_first_ingest_on_a_full_disk_leaves_nothing(
    tmp_path, mp4, force_csv, catalog, monkeypatch, capsys
) -> None:
    """The disk fills while the video is copied into the clip (as CPython's copyfile says it:
    the source as `filename`, the file being written as `filename2`): the line names the
    clip's file, not the user's video, and no skeleton data set is left."""
    import errno

    import gmvh_core.recording as recording

    def full(src, dst, **_):
        raise OSError(errno.ENOSPC, "No space left on device", str(src), None, str(dst))

    monkeypatch.setattr(recording.shutil, "copyfile", full)
    rc, out = run(tmp_path, "--video", mp4, "--force", force_csv, "--catalog", catalog)
    assert rc == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"gmvh: error: {out / 'sand' / 'drag' / 'video.mp4'}: No space left on device"
    ]
    assert not out.exists()
    monkeypatch.undo()
    assert run(tmp_path, "--video", mp4, "--force", force_csv, "--catalog", catalog)[0] == 0
    kept = out / "sand" / "drag"
    monkeypatch.setattr(recording.shutil, "copyfile", full)  # a second clip: the first stays
    rc, _ = run(tmp_path, "--video", mp4, "--force", force_csv, "--clip-id", "two")
    assert rc == 2 and load_clip(kept).meta.clip_id == "drag"
    assert sorted(p.name for p in (out / "sand").iterdir()) == ["drag"]


def test_an_ingest_whose_record_cannot_be_written_keeps_no_clip(
    tmp_path, mp4, force_csv, catalog, monkeypatch, capsys
) -> None:
    """The disk fills at the last step, dataset.json's record of the ingest: the new clip goes
    too (it had stayed, and the same command then said "clip exists"); a new material's
    folder made for a clip that failed is not left empty."""
    import errno

    import gmvh_core.ingest.core as core
    import gmvh_core.recording as recording

    def full(root, entry):
        raise OSError(errno.ENOSPC, "No space left on device", str(root / "dataset.json"))

    monkeypatch.setattr(core, "record_run", full)
    rc, out = run(tmp_path, "--video", mp4, "--force", force_csv, "--catalog", catalog)
    assert rc == 2 and not out.exists()
    assert capsys.readouterr().err.strip().endswith("dataset.json: No space left on device")
    monkeypatch.undo()
    assert run(tmp_path, "--video", mp4, "--force", force_csv, "--catalog", catalog)[0] == 0
    monkeypatch.setattr(core, "record_run", full)  # --overwrite: the earlier clip is gone
    assert run(tmp_path, "--video", mp4, "--force", force_csv, "--overwrite")[0] == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            "dataset.json: No space left on device: clip sand/drag is replaced, but the data set's "
            "record of it is not"
        )
    )
    assert load_clip(out / "sand" / "drag").meta.clip_id == "drag"
    monkeypatch.undo()

    def copy_full(src, dst, **_):
        raise OSError(errno.ENOSPC, "No space left on device", str(src), None, str(dst))

    monkeypatch.setattr(recording.shutil, "copyfile", copy_full)
    argv = ["ingest", "--material", "millet", "--out", str(out), "--video", str(mp4),
            "--force", str(force_csv)]  # fmt: skip
    assert main(argv) == 2
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["sand"]  # no empty millet/


def test_a_phase_too_short_for_the_default_preset_names_the_one_that_fits(
    tmp_path, mp4, catalog, caplog
) -> None:
    """The warning that the default preset's 155 steps do not fit was given to a user who
    tracks with `tiny` too, without a word that tiny fits."""
    with caplog.at_level("WARNING"):
        rc, _ = run(tmp_path, "--video", mp4, "--catalog", catalog, "--phase-start-s", "0",
                    "--phase-end-s", "1.9")  # fmt: skip
    assert rc == 0
    assert "default preset tracks 155 steps" in caplog.text
    assert "`gmvh track --preset tiny` (24 steps) can, for data sets tracked so" in caplog.text
