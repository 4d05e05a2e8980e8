"""Every bad input: exit 2, one line naming the file and the problem, no clip folder."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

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


def case_corrupt_video(tmp, a):
    a["video"] = tmp / "junk.mp4"
    a["video"].write_bytes(np.random.default_rng(0).bytes(5000))
    return a["video"], "corrupt video"


def case_truncated_video(tmp, a):
    data = a["video"].read_bytes()
    a["video"] = tmp / "cut.mp4"
    a["video"].write_bytes(data[: len(data) // 2])
    return a["video"], "corrupt video"


def case_zero_frames(tmp, a):
    a["video"] = _zero_frames(tmp / "empty.avi")
    return a["video"], "no frames"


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
    return a["force"], "not the video 0.000..1.967 s"


def case_force_offset_too_late(tmp, a):
    a["force"] = _csv(GOOD)(tmp)
    a["extra"] = ["--force-offset-s", "2.0"]
    return a["force"], "not the video 2.000..3.967 s"


def case_no_phase_in_force(tmp, a):
    a["force"] = _csv(GOOD)(tmp)  # constant force: nothing to detect
    return a["force"], "cannot detect the constant-velocity phase"


def case_first_frame_out_of_range(tmp, a):
    a["extra"] = ["--first-frame", "60"]
    return a["video"], "--first-frame 60 is outside its 60 frames"


def case_phase_outside_video(tmp, a):
    a["extra"] = ["--phase-start-s", "5", "--phase-end-s", "6"]
    return a["video"], "does not overlap the video"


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
    return a["force"], "--tare-s 2 is not short of the force record (2.990 s)"


def case_reversed_phase(tmp, a):
    a["extra"] = ["--phase-start-s", "1.0", "--phase-end-s", "0.5"]
    return a["video"], "phase end 0.500 s is not after its start 1.000 s"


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
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(where) in err and problem in err, err
    assert not (out / a["material"] / "c").exists()
    leftovers = [p for p in out.rglob("*") if ".partial" in p.name] if out.exists() else []
    assert leftovers == []


def test_force_time_not_covering_short_csv(tmp_path: Path, mp4: Path, catalog: Path) -> None:
    """A force file that starts after the first frame is refused too."""
    t = np.arange(0.5, 5, 0.01)
    csv = write_columns(
        tmp_path / "late.csv", t, np.ones_like(t), np.zeros_like(t), "t_s,fx_n,fy_n"
    )
    argv = ["ingest", "--video", str(mp4), "--force", str(csv), "--material", "sand"]
    argv += ["--out", str(tmp_path / "D"), "--catalog", str(catalog)]
    assert main(argv) == 2
    assert not (tmp_path / "D" / "sand").exists()
