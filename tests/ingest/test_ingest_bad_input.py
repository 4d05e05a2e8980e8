"""Every bad input: exit 2, one line naming the file and the problem, no clip folder."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import av
import numpy as np
import pytest
from ingest_helpers import write_columns

from workbench.cli import main


def _zero_frames(p: Path) -> Path:
    c = av.open(str(p), "w")
    s = c.add_stream("mpeg4", rate=25)
    s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
    c.start_encoding()
    c.close()
    return p


def _csv(body: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        p = tmp / "bad.csv"
        p.write_text(body, encoding="utf-8")
        return p

    return make


GOOD = "t_s,fx_n,fy_n\n" + "".join(f"{i / 100:.2f},1,0\n" for i in range(300))


def case_missing_video(tmp, a):
    a["video"] = tmp / "nope.mp4"
    return a["video"], "video file not found"


def case_video_is_a_folder(tmp, a):
    a["video"] = tmp / "clips"
    a["video"].mkdir()
    return a["video"], "is a folder, not a video file"


def case_corrupt_video(tmp, a):
    a["video"] = tmp / "junk.mp4"
    a["video"].write_bytes(np.random.default_rng(0).bytes(5000))
    return a["video"], "corrupt video"


def case_truncated_video(tmp, a):
    """Its index (moov) is written last: cut before it, FFmpeg says only "Invalid data"."""
    data = a["video"].read_bytes()
    a["video"] = tmp / "cut.mp4"
    a["video"].write_bytes(data[: len(data) // 2])
    return a["video"], "an MP4 whose index (its moov box, written when recording stops) is not "


def case_zero_frames(tmp, a):
    a["video"] = _zero_frames(tmp / "empty.avi")
    return a["video"], "no frames"


def case_time_in_ms_read_as_seconds(tmp, a):
    """A logger's clock in ms under a seconds header: it covers the video with a few samples
    (stored as a straight line between them, with the phase given)."""
    a["force"] = _csv("t_s,fx_n,fy_n\n" + "".join(f"{i},1,0\n" for i in range(3000)))(tmp)
    a["extra"] = ["--phase-start-s", "0.2", "--phase-end-s", "1.8"]
    return a["force"], (
        "the force record spans 2999 s, 1525 times the video's 1.97 s, with samples 1 s apart, "
        "coarser than the video's frames: is its time column in ms (--time-unit ms)? If it is "
        "in s, cut the record to the drag"
    )


def case_a_fast_loggers_ms_read_as_seconds(tmp, a):
    """Found by a QA sweep: a 10 kHz log in ms under a seconds header left enough samples
    over the video (0.1 s apart) to pass, and with the phase given its first 10 ms were
    stored stretched over the drag, exit 0: its record reads 3000 s long for a 2 s video."""
    rows = "".join(f"{i / 10:.1f},1,0\n" for i in range(30000))
    a["force"] = _csv("t_s,fx_n,fy_n\n" + rows)(tmp)
    a["extra"] = ["--phase-start-s", "0.2", "--phase-end-s", "1.8"]
    return a["force"], "with samples 0.1 s apart, coarser than the video's frames: is its time "\
        "column in ms (--time-unit ms)?"  # fmt: skip


def case_dropout_in_the_force(tmp, a):
    rows = GOOD.splitlines(keepends=True)
    a["force"] = _csv("".join(rows[:101] + rows[151:]))(tmp)  # 1.00 .. 1.49 s missing
    return a["force"], "no samples from 0.990 to 1.500 s, inside the video (0.000..1.967 s)"


def case_missing_force(tmp, a):
    a["force"] = tmp / "nope.csv"
    return a["force"], "force file not found"


def case_truncated_csv(tmp, a):
    a["force"] = _csv(GOOD + "3.00,1")(tmp)
    return a["force"], "truncated"


def _cut_in_last_number(text: str) -> str:
    """As a copy interrupted inside the last number: no line end, a few digits short."""
    return text.rstrip("\n")[:-2]


LONG = "t_s,fx_n,fy_n\n" + "".join(f"{i / 100:.2f},1.2345,0.5678\n" for i in range(300))
WIDE = ",".join(f"{i / 100:.2f}" for i in range(300)) + "," + ",".join(["1.2345"] * 300)


def case_truncated_csv_in_number(tmp, a):
    a["force"] = _csv(_cut_in_last_number(LONG))(tmp)
    return a["force"], "looks truncated: last line (301) has no line end"


def case_truncated_gm10ts_in_number(tmp, a):
    a["force"] = _csv(_cut_in_last_number(f"3,{WIDE}\n4,{WIDE}\n"))(tmp)
    a["extra"] = ["--layout", "gm10ts"]
    return a["force"], "looks truncated: last line (2) has no line end"


def case_truncated_gm10ts_avd_in_number(tmp, a):
    a["force"] = _csv(_cut_in_last_number(f"3,1,0.015,0.06,{WIDE}\n"))(tmp)
    a["extra"] = ["--layout", "gm10ts-avd"]
    return a["force"], "looks truncated: last line (1) has no line end"


def case_short_last_row_gm10ts(tmp, a):
    a["force"] = _csv(f"3,{WIDE}\n4,{WIDE.rsplit(',', 1)[0]}\n")(tmp)
    a["extra"] = ["--layout", "gm10ts", "--row", "0"]
    return a["force"], "line 2 has 600 values, the line before 601 (truncated file?)"


def case_nan(tmp, a):
    a["force"] = _csv(GOOD.replace("\n1.00,1,0\n", "\n1.00,nan,0\n"))(tmp)
    return a["force"], "NaN"


def case_non_monotonic_time(tmp, a):
    a["force"] = _csv(GOOD.replace("\n1.00,1,0\n", "\n0.50,1,0\n"))(tmp)
    return a["force"], "not strictly increasing"


def case_wrong_columns(tmp, a):
    a["force"] = _csv(GOOD)(tmp)
    a["extra"] = ["--fx-col", "Fx"]
    return a["force"], "missing column(s) Fx"


def case_unknown_material(tmp, a):
    a["material"] = "unobtainium"
    return a["catalog"], "unknown material 'unobtainium'"


def case_unreadable_catalog(tmp, a):
    a["catalog"].write_text("[materials.sand\nlabel = 1", encoding="utf-8")
    return a["catalog"], "not valid TOML"


def case_other_format_version(tmp, a):
    (tmp / "DATA").mkdir()
    (tmp / "DATA" / "dataset.json").write_text(json.dumps({"format_version": 99}))
    return tmp / "DATA" / "dataset.json", "format version 99 is not supported"


def case_roi_outside(tmp, a):
    a["extra"] = ["--roi", "40,20,30,30"]
    return a["video"], "is not inside the 64x48 frame"


def case_row_out_of_range(tmp, a):
    a["force"] = _csv("1,0,0.1,0.2,5,6,7\n")(tmp)
    a["extra"] = ["--layout", "gm10ts", "--row", "3"]
    return a["force"], "--row 3 is out of range"


def case_force_too_short(tmp, a):
    a["force"] = _csv("t_s,fx_n,fy_n\n0,1,0\n1,1,0\n")(tmp)
    return a["force"], "not the video 0.0000..1.9667 s"


def case_force_offset_too_late(tmp, a):
    a["force"] = _csv(GOOD)(tmp)
    a["extra"] = ["--force-offset-s", "2.0"]
    return a["force"], "not the video 2.0000..3.9667 s"


def case_no_phase_in_force(tmp, a):
    a["force"] = _csv(GOOD)(tmp)  # constant force: nothing to detect
    return a["force"], "cannot detect the constant-velocity phase"


def case_first_frame_out_of_range(tmp, a):
    a["extra"] = ["--first-frame", "60"]
    return a["video"], "--first-frame 60 is outside its 60 frames"


def case_one_frame_left_with_a_force(tmp, a):
    """The force was blamed ("only 0 force samples over the video's 0.000 s")."""
    a["force"] = _csv(GOOD)(tmp)
    a["extra"] = ["--first-frame", "59"]
    return a["video"], "1 frame(s) from --first-frame 59: a drag needs at least 2"


def case_phase_outside_video(tmp, a):
    a["extra"] = ["--phase-start-s", "5", "--phase-end-s", "6"]
    return a["video"], "--phase-start-s 5 is outside the video (0.0000..1.9667 s"


def case_phase_end_past_the_video(tmp, a):
    a["extra"] = ["--phase-start-s", "0.5", "--phase-end-s", "100"]
    return a["video"], "--phase-end-s 100 is outside the video"


def _faststart(path: Path, n: int, w: int = 64, h: int = 48) -> Path:
    """An H.264 MP4 with its index before the frames (as phones and web exports write it)."""
    c = av.open(str(path), "w", options={"movflags": "faststart"})
    s = c.add_stream("libx264", rate=30)
    s.width, s.height, s.pix_fmt = w, h, "yuv420p"
    s.options = {"bf": "0", "g": "10"}
    rng = np.random.default_rng(0)
    for _ in range(n):
        img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        for packet in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
            c.mux(packet)
    for packet in s.encode():
        c.mux(packet)
    c.close()
    return path


def case_truncated_video_that_still_decodes(tmp, a):
    """Its index is whole, so the first frames decode: the missing ones must be noticed."""
    data = _faststart(tmp / "fs.mp4", 60).read_bytes()
    a["video"] = tmp / "fs_cut.mp4"
    a["video"].write_bytes(data[: len(data) // 2])
    return a["video"], "of its 60 frames decode: the file is truncated or corrupt"


def case_damaged_video_that_decodes_on(tmp, a):
    """Bytes flipped inside its frames: FFmpeg conceals the damage and decodes every frame (it
    was ingested, artefacts and all)."""
    data = bytearray(_faststart(tmp / "whole.mp4", 30, 160, 120).read_bytes())
    for k in range(20):
        data[len(data) // 2 + 997 * k] ^= 0xFF
    a["video"] = tmp / "damaged.mp4"
    a["video"].write_bytes(bytes(data))
    return a["video"], "damaged video: FFmpeg's decoder reported"


def case_damaged_video_that_logs_nothing(tmp, a):
    """One byte flipped at 40% of it: FFmpeg conceals the damage and logs nothing, but marks
    the frame corrupt (it was ingested: the workbench's own check then refused the clip)."""
    data = bytearray(_faststart(tmp / "whole.mp4", 30, 160, 120).read_bytes())
    data[int(len(data) * 0.4)] ^= 0xFF
    a["video"] = tmp / "damaged_quiet.mp4"
    a["video"].write_bytes(bytes(data))
    return a["video"], "1 frame(s) decoded damaged, the first frame"


def case_one_frame_video(tmp, a):
    a["video"] = _faststart(tmp / "one.mp4", 1)
    return a["video"], "video has 1 frame: a drag needs at least 2"


def _png_mov(path: Path, w: int, h: int, rate: Any, n: int = 5) -> Path:
    """A MOV of `n` black PNG frames of w x h at `rate` frames a second."""
    c = av.open(str(path), "w")
    s = c.add_stream("png", rate=rate)
    s.width, s.height, s.pix_fmt = w, h, "rgb24"
    for _ in range(n):
        frame = av.VideoFrame.from_ndarray(np.zeros((h, w, 3), dtype=np.uint8), format="rgb24")
        for packet in s.encode(frame):
            c.mux(packet)
    for packet in s.encode():
        c.mux(packet)
    c.close()
    return path


def case_one_pixel_wide_video(tmp, a):
    a["video"] = _png_mov(tmp / "thin.mov", 1, 48, 25)
    return a["video"], "frames are 1x48 pixels: too small for a clip"


def case_a_frame_too_thin_once_scaled(tmp, a):
    """A 10000x10 video was stored as 1280x2, exit 0; `gmvh track` then failed on it."""
    a["video"] = _png_mov(tmp / "wide.mov", 4000, 8, 25)
    return a["video"], ("frames of 4000x8 would be stored as 1280x2 (--max-side 1280): fewer "
                        "than 8 pixels across")  # fmt: skip


def case_a_frame_rate_of_broken_timestamps(tmp, a):
    """Frames 100 s apart (a helper found 0.0097 fps ingested, with only a warning)."""
    from fractions import Fraction

    a["video"] = _png_mov(tmp / "slow.mov", 64, 48, Fraction(1, 100))
    return a["video"], "its frame rate reads 0.01 fps (5 frames over 500 s): its timestamps"


def case_infinite_roi(tmp, a):
    a["extra"] = ["--roi=inf,0,10,10"]
    return "--roi X,Y,W,H", "must be 4 integers separated by commas, not 'inf,0,10,10'"


def case_clip_id_of_dots(tmp, a):
    a["extra"] = ["--clip-id", ".."]  # (after the test's own --clip-id c: this one wins)
    return "--clip-id '..'", "may use only ASCII letters, digits"


def case_column_named_twice(tmp, a):
    body = GOOD.replace("t_s,fx_n,fy_n", "t_s,fx_n,fy_n,fx_n").replace(",0\n", ",0,5\n")
    a["force"] = _csv(body)(tmp)
    return a["force"], "column(s) fx_n appear more than once in the header"


def case_force_col_with_fx_col(tmp, a):
    a["force"] = _csv(GOOD)(tmp)
    a["extra"] = ["--force-col", "fx_n", "--fx-col", "A"]
    return "--force-col", "give one or the other"


def case_one_column_for_two_roles(tmp, a):
    a["force"] = _csv(GOOD)(tmp)
    a["extra"] = ["--fx-col", "t_s"]
    return "t_s, t_s, fy_n", "one CSV column named for two roles"


def case_tare_longer_than_the_record(tmp, a):
    a["force"] = _csv(GOOD)(tmp)  # 3 s
    a["extra"] = ["--tare-s", "2"]
    return a["force"], "--tare-s 2 is not short of the force record (2.990 s; at most half"


def case_reversed_phase(tmp, a):
    a["extra"] = ["--phase-start-s", "1.0", "--phase-end-s", "0.5"]
    return a["video"], "phase end 0.500 s is not after its start 1.000 s"


def case_a_phase_between_two_frames(tmp, a):
    a["extra"] = ["--phase-start-s", "1.25", "--phase-end-s", "1.26"]  # (frames at 1.233, 1.267)
    return a["video"], "the phase 1.250..1.260 s holds 0 frame(s) of the video (60 frames at 30"


def case_quoted_decimal_commas(tmp, a):  # (a units row under the header was the hint)
    body = "t_s,fx_n,fy_n\n" + "".join(f'"{i / 100:.2f}","1,5","0"\n'.replace(".", ",")
                                        for i in range(300))  # fmt: skip
    a["force"] = _csv(body)(tmp)
    return a["force"], "'0,00' in column t_s is not a number (a decimal comma: a comma-separated"


def case_force_flags_without_force(tmp, a):
    a["extra"] = ["--time-unit", "ms", "--force-unit", "mN", "--row", "3"]
    return "--row, --time-unit, --force-unit", "describe --force: give --force too"


def case_skip_rows_without_force(tmp, a):
    a["extra"] = ["--skip-rows", "3"]
    return "--skip-rows", "describes --force: give --force too"


def case_a_preamble_above_the_header(tmp, a):
    a["force"] = tmp / "logger.csv"
    a["force"].write_text("Instrument: ATI Nano17\nRate: 1 kHz\n" + GOOD)
    return a["force"], "line 3 holds the columns: give --skip-rows 2"


def case_a_clip_id_too_long_for_a_folder_name(tmp, a):
    """Found by a QA sweep: a 240-character name was taken, the video read, then "File name
    too long" at the write."""
    a["extra"] = ["--clip-id", "L" * 240]
    return "--clip-id", "the clip id from --clip-id is 240 characters, over 200"


CASES = [v for k, v in sorted(globals().items()) if k.startswith("case_")]


@pytest.mark.parametrize("case", CASES, ids=[c.__name__[5:] for c in CASES])
def test_bad_input(tmp_path: Path, mp4: Path, catalog: Path, case, capsys) -> None:
    a = {"video": mp4, "force": None, "material": "sand", "catalog": catalog, "extra": []}
    where, problem = case(tmp_path, a)
    out = tmp_path / "DATA"
    argv = ["ingest", "--video", str(a["video"]), "--material", a["material"]]
    argv += ["--out", str(out), "--catalog", str(a["catalog"]), "--clip-id", "c", *a["extra"]]
    if a["force"] is not None:
        argv += ["--force", str(a["force"])]
    before = _tree(out)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(where) in err and problem in err, err
    # nothing half-written: no clip, and no data set begun (dataset.json, catalog.toml)
    assert _tree(out) == before


def _tree(root: Path) -> dict[str, bytes] | None:
    """Every file under `root` with its bytes (None: no folder)."""
    if not root.exists():
        return None
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else b"<dir>"
            for p in sorted(root.rglob("*"))}  # fmt: skip


def test_a_folder_that_is_not_a_clip_is_never_replaced(
    tmp_path: Path, mp4: Path, catalog: Path, capsys
) -> None:
    mine = tmp_path / "DATA" / "sand" / "mine"
    mine.mkdir(parents=True)
    (mine / "notes.txt").write_text("precious")
    argv = ["ingest", "--video", str(mp4), "--material", "sand", "--out", str(tmp_path / "DATA")]
    argv += ["--catalog", str(catalog)]
    # a folder of the user's files that is not a data set takes none
    assert main([*argv, "--clip-id", "first"]) == 2
    err = capsys.readouterr().err
    assert "DATA: holds other files (sand) and no dataset.json: choose a new or empty" in err
    assert sorted(p.name for p in (tmp_path / "DATA" / "sand").iterdir()) == ["mine"]
    (mine.parent.parent / "sand").rename(tmp_path / "kept")
    assert main([*argv, "--clip-id", "first"]) == 0  # a data set, then a folder inside it
    (tmp_path / "kept" / "mine").rename(mine)
    argv += ["--clip-id", "mine"]
    for extra in ([], ["--overwrite"]):
        assert main(argv + extra) == 2
        err = capsys.readouterr().err.strip()
        assert f"{mine}: is there and is not a clip (no meta.json)" in err
        assert (mine / "notes.txt").read_text() == "precious"


def test_force_time_not_covering_short_csv(
    tmp_path: Path, mp4: Path, catalog: Path, capsys
) -> None:
    """A force file that starts after the first frame is refused too, for that reason."""
    t = np.arange(0.5, 5, 0.01)
    csv = write_columns(
        tmp_path / "late.csv", t, np.ones_like(t), np.zeros_like(t), "t_s,fx_n,fy_n"
    )
    argv = ["ingest", "--video", str(mp4), "--force", str(csv), "--material", "sand"]
    argv += ["--out", str(tmp_path / "D"), "--catalog", str(catalog)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        f"gmvh: error: {csv}: force covers 0.5000..4.9900 s, not the video 0.0000"
    )
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "D" / "sand").exists()


def test_depth_and_speed_must_be_positive_and_look_like_metres(
    tmp_path: Path, mp4: Path, catalog: Path, capsys, caplog
) -> None:
    base = ["ingest", "--video", str(mp4), "--material", "sand", "--catalog", str(catalog)]
    for flag, bad in (("--depth-m", "-0.05"), ("--depth-m", "nan"), ("--speed-mps", "0")):
        with pytest.raises(SystemExit) as stop:  # argparse's own usage error
            main([*base, "--out", str(tmp_path / "D"), f"{flag}={bad}"])
        assert stop.value.code == 2 and "must be" in capsys.readouterr().err
    for sign in ("", "-"):  # (1e300 was taken, and its error printed 750 digits of it)
        with pytest.raises(SystemExit) as stop:
            main([*base, "--out", str(tmp_path / "D"), f"--force-offset-s={sign}1e300"])
        err = capsys.readouterr().err.strip().splitlines()[-1]
        bound = "<= 1e+12" if not sign else ">= -1e+12"
        assert stop.value.code == 2
        assert err.endswith(f"--force-offset-s: must be {bound}, not {sign}1e+300")
    assert not (tmp_path / "D").exists()
    with caplog.at_level("WARNING"):
        argv = [*base, "--out", str(tmp_path / "D"), "--depth-m", "6", "--speed-mps", "15"]
        assert main(argv) == 0
    assert "--depth-m 6 is more than 1: is it in metres?" in caplog.text
    assert "--speed-mps 15 is more than 2: is it in m/s?" in caplog.text


def test_a_phase_outside_a_video_without_force_names_video_time() -> None:
    """Without a force there is no force time axis: the bounds are the video's own."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.ingest.core import IngestConfig, plan_phase

    cfg = IngestConfig(Path("v.mp4"), "sand", Path("out"), phase_end_s=50.0)
    bounds = r"outside the video \(0\.0000\.\.1\.3667 s of video time\)"
    with pytest.raises(GmvhError, match=bounds):
        plan_phase(None, cfg, 0.0, 4 / 3, 1 / 30)


def test_a_catalog_put_in_a_new_data_folder_is_taken(
    tmp_path: Path, mp4: Path, catalog: Path
) -> None:
    """DATA/catalog.toml governs the data set (INGEST.md): a folder holding only it is a data
    set to be, not a folder of the user's other files."""
    data = tmp_path / "DATA"
    data.mkdir()
    (data / "catalog.toml").write_text(catalog.read_text())
    argv = ["ingest", "--video", str(mp4), "--material", "sand", "--out", str(data)]
    assert main(argv) == 0
    assert (data / "dataset.json").is_file() and (data / "sand").is_dir()


def test_ingest_holds_its_data_set_and_keeps_out_of_simulated_ones(
    tmp_path: Path, mp4: Path, catalog: Path, capsys
) -> None:
    """Found by a walkthrough: ingest took no lock (it ran beside a `gmvh simulate` of the same
    data set) and put recordings into a simulated set, which the next simulate then refused."""
    from gmvh_core.io import writing

    out = tmp_path / "DATA"
    argv = ["ingest", "--video", str(mp4), "--material", "sand", "--out", str(out)]
    argv += ["--catalog", str(catalog)]
    with writing(out, "gmvh simulate"):
        assert main([*argv, "--clip-id", "a"]) == 2
    assert "`gmvh simulate` (process" in capsys.readouterr().err and not out.exists()
    assert main([*argv, "--clip-id", "a"]) == 0
    meta = out / "sand" / "a" / "meta.json"
    meta.write_text(meta.read_text().replace('"source": "real"', '"source": "synthetic"'))
    assert main([*argv, "--clip-id", "b"]) == 2
    err = capsys.readouterr().err
    assert f"{out}: holds simulated clips ({out / 'sand' / 'a'})" in err
    assert not (out / "sand" / "b").exists()


def test_a_hole_that_ends_at_the_video_start_is_no_dropout_inside_it() -> None:
    """The hole before a record that starts with the video lies outside it (found by a
    review: it was refused as 'inside the video'); the part of a hole inside it counts."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.ingest.core import check_sampling
    from gmvh_core.recording import Force

    t = np.concatenate([np.arange(-5, -3, 0.01), np.arange(0.005, 4.0, 0.01)])
    force = Force(t_s=t, fx_n=np.ones_like(t), fy_n=np.zeros_like(t))
    note: dict = {}
    check_sampling(force, Path("f.csv"), 0.0, 3.9, 1 / 30, note)
    assert note["sample_step_s"] == pytest.approx(0.01)
    with pytest.raises(GmvhError, match=r"no samples from -3\.010 to 0\.005 s, inside the "):
        check_sampling(force, Path("f.csv"), -3.2, 3.9, 1 / 30, {})  # (3 s of it inside)
    slow = Force(t_s=np.arange(0, 4, 0.5), fx_n=np.ones(8), fy_n=np.zeros(8))
    for unit, hint in (("s", True), ("ms", False)):  # (the unit asked about only when it is s)
        with pytest.raises(GmvhError, match="too few") as err:
            check_sampling(slow, Path("f.csv"), 0.0, 3.5, 1 / 30, {}, unit)
        assert ("--time-unit ms" in str(err.value)) is hint


def test_decoder_errors_sees_a_message_like_the_one_before_it() -> None:
    """FFmpeg drops a log line like the one before it (its skip_repeated): a second ingest of
    a damaged video whose only error was that line saw none (found by a review)."""
    import av.logging

    from gmvh_core.video import decoder_errors

    for _ in range(2):
        with decoder_errors() as found:
            av.logging.log(av.logging.ERROR, "h264", "error while decoding MB 1 2\n")
            av.logging.log(av.logging.WARNING, "h264", "not an error\n")
        assert found == ["h264: error while decoding MB 1 2"]


def test_a_force_without_a_phase_is_refused_before_the_transcode(
    tmp_path: Path, mp4: Path, catalog: Path, capsys, monkeypatch
) -> None:
    """A 4K minute was transcoded (52 s) before the force's phase was found missing."""
    import gmvh_core.ingest.core as ingest_core

    def transcode(*args: object, **kwargs: object) -> None:
        raise AssertionError("the video was converted before the phase was looked for")

    monkeypatch.setattr(ingest_core, "convert_video", transcode)
    force = _csv(GOOD)(tmp_path)  # constant force: nothing to detect
    argv = ["ingest", "--video", str(mp4), "--material", "sand", "--out", str(tmp_path / "D"),
            "--catalog", str(catalog), "--force", str(force)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "cannot detect the constant-velocity phase (no clear rise of the force above its " \
        "baseline (read from the first and last 5% and 0.25 s of the record" in err  # fmt: skip
