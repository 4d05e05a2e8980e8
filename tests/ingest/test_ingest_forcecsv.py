"""Force CSV readers: column layout with a mapping, wide GM10-ts layouts, bad input."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gmvh_core.errors import GmvhError
from gmvh_core.ingest import (
    ColumnMapping,
    parse_columns_csv,
    parse_wide_csv,
    read_columns_csv,
    read_wide_csv,
)

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32)


@st.composite
def series(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(2, 40))
    steps = draw(st.lists(st.floats(1e-3, 10.0), min_size=n, max_size=n))
    t = np.round(np.cumsum(steps), 6)
    t = np.unique(t)
    fx = np.array(draw(st.lists(finite, min_size=len(t), max_size=len(t))), dtype=np.float64)
    fy = np.array(draw(st.lists(finite, min_size=len(t), max_size=len(t))), dtype=np.float64)
    return t, fx, fy


@settings(max_examples=60, deadline=None)
@given(series(), st.sampled_from([",", ";", "\t"]), st.booleans())
def test_columns_round_trip(data: tuple, delim: str, extra: bool) -> None:
    t, fx, fy = data
    if len(t) < 2:
        return
    cols = ["extra", "Fy", "time", "Fx"] if extra else ["time", "Fx", "Fy"]
    lines = [delim.join(cols)]
    for a, b, c in zip(t, fx, fy, strict=True):
        row = {"time": repr(float(a)), "Fx": repr(float(b)), "Fy": repr(float(c)), "extra": "x"}
        lines.append(delim.join(row[k] for k in cols))
    mapping = ColumnMapping(time_col="time", fx_col="Fx", fy_col="Fy")
    force = parse_columns_csv("\n".join(lines) + "\n", "f.csv", mapping)
    np.testing.assert_array_equal(force.t_s, t)
    np.testing.assert_array_equal(force.fx_n, fx)
    np.testing.assert_array_equal(force.fy_n, fy)


@settings(max_examples=60, deadline=None)
@given(series(), st.booleans(), st.integers(1, 3))
def test_wide_round_trip(data: tuple, with_params: bool, n_rows: int) -> None:
    t, f, _ = data
    if len(t) < 2:
        return
    head = ["7", "0.5", "0.015", "0.06"] if with_params else ["7"]
    row = ",".join(head + [repr(float(v)) for v in t] + [repr(float(v)) for v in f])
    drags = parse_wide_csv("\n".join([row] * n_rows) + "\n", "w.csv", with_params)
    assert len(drags) == n_rows
    for d in drags:
        assert d.material_id == "7"
        np.testing.assert_array_equal(d.t_s, t)
        np.testing.assert_array_equal(d.force, f)
        assert d.params == ({"a": 0.5, "v": 0.015, "d": 0.06} if with_params else None)


@settings(max_examples=80, deadline=None)
@given(st.text(alphabet="0123456789.,-eE\nabn ;", max_size=120))
def test_parsers_raise_only_gmvh_error(text: str) -> None:
    """Any text gives a Force / drag list or a GmvhError naming the file, nothing else."""
    for parse in (
        lambda: parse_columns_csv("t_s,fx_n,fy_n\n" + text, "x.csv", ColumnMapping()),
        lambda: parse_wide_csv(text, "x.csv", False),
        lambda: parse_wide_csv(text, "x.csv", True),
    ):
        try:
            parse()
        except GmvhError as exc:
            assert exc.where == "x.csv"
            assert "\n" not in str(exc)


def test_ms_and_resultant_column(tmp_path: Path) -> None:
    p = tmp_path / "f.csv"
    p.write_text("# sensor log\nms;F;other\n0;1.5;x\n10;2.5;y\n20;3.5;z\n", encoding="utf-8")
    force = read_columns_csv(p, ColumnMapping(time_col="ms", force_col="F", time_unit="ms"))
    np.testing.assert_allclose(force.t_s, [0.0, 0.01, 0.02])
    np.testing.assert_array_equal(force.fx_n, [1.5, 2.5, 3.5])
    np.testing.assert_array_equal(force.fy_n, [0, 0, 0])
    np.testing.assert_array_equal(force.resultant, [1.5, 2.5, 3.5])


def test_decimal_commas_in_a_semicolon_or_tab_file() -> None:
    for sep in (";", "\t"):
        text = sep.join(["t_s", "fx_n", "fy_n"]) + "\n"
        text += "\n".join(sep.join(r) for r in [["0", "1,5", "-0,25"], ["0,01", "2,5e-1", "0"]])
        force = parse_columns_csv(text + "\n", "f.csv", ColumnMapping())
        np.testing.assert_allclose(force.t_s, [0.0, 0.01])
        np.testing.assert_allclose(force.fx_n, [1.5, 0.25])
        np.testing.assert_allclose(force.fy_n, [-0.25, 0.0])
    # a thousands mark is not read as a decimal comma, and the error names the value
    with pytest.raises(GmvhError, match="'1.234,5' in column fx_n is not a number"):
        parse_columns_csv("t_s;fx_n;fy_n\n0;1.234,5;0\n0,1;1;0\n", "f.csv", ColumnMapping())


def test_space_aligned_columns_and_a_header_ending_in_a_separator() -> None:
    """Shapes lab exports write (found by a walkthrough): columns spaces apart (read as missing
    columns before), and `t_s,fx_n,fy_n,` (every row was "truncated?")."""
    aligned = "   t_s    fx_n   fy_n\n 0.00   1.50  -0.25\n 0.01   2.00   0.00\n"
    trailing = "t_s,fx_n,fy_n,\n0.00,1.5,-0.25\n0.01,2,0\n"
    unnamed = "t_s,fx_n,fy_n,\n0.00,1.5,-0.25,7\n0.01,2,0,8\n"  # (a last column of no name)
    for text in (aligned, trailing, trailing.replace(",\n", ",,\n", 1), unnamed):
        force = parse_columns_csv(text, "f.csv", ColumnMapping())
        np.testing.assert_allclose(force.t_s, [0.0, 0.01])
        np.testing.assert_allclose(force.fx_n, [1.5, 2.0])
        np.testing.assert_allclose(force.fy_n, [-0.25, 0.0])


def test_a_units_row_under_the_header_is_named_as_such() -> None:
    with pytest.raises(
        GmvhError,
        match=r"line 2: '\[s\]' in column t_s is not a number \(a "
        r"units row under the header\? remove it, or start it with #\)",
    ):
        parse_columns_csv("t_s;fx_n;fy_n\n[s];[N];[N]\n0;1;0\n0,1;1;0\n", "f.csv",
                          ColumnMapping())  # fmt: skip
    text = "t_s;fx_n;fy_n\n#[s];[N];[N]\n0;1;0\n0,1;1;0\n"  # commented out, as it says
    assert parse_columns_csv(text, "f.csv", ColumnMapping()).t_s.tolist() == [0.0, 0.1]


PREAMBLE = "Instrument: ATI Nano17, s/n 1234\nDate: 2026-12-22\nRate: 1 kHz\n\n"


def test_an_instruments_preamble_is_skipped_with_skip_rows() -> None:
    """A logger that writes lines above its header (without #) had no way in: the first line
    was taken as the header. The error names the line that holds the columns and the flag,
    and the separator is the data's, not the preamble's (its comma)."""
    body = "t_s\tfx_n\tfy_n\n0.00\t1,5\t-0.25\n0.01\t2\t0\n"  # (tabs, decimal commas)
    with pytest.raises(
        GmvhError,
        match=r"missing column\(s\) t_s, fx_n, fy_n; the header has Instrument: ATI Nano17,"
        r"s/n 1234 \(line 1\); line 5 holds the columns: give --skip-rows 4 \(the lines above "
        r"it are a preamble\)",
    ):
        parse_columns_csv(PREAMBLE + body, "f.csv", ColumnMapping())
    force = parse_columns_csv(PREAMBLE + body, "f.csv", ColumnMapping(skip_rows=4))
    np.testing.assert_allclose(force.t_s, [0.0, 0.01])
    np.testing.assert_allclose(force.fx_n, [1.5, 2.0])
    with pytest.raises(GmvhError, match=r"has Rate:,1,kHz \(line 3\); line 5 holds the c.* 4 "):
        parse_columns_csv(PREAMBLE + body, "f.csv", ColumnMapping(skip_rows=2))  # too few
    with pytest.raises(GmvhError, match=r"^f.csv: --skip-rows 9 skips the whole file \(7 lines"):
        parse_columns_csv(PREAMBLE + body, "f.csv", ColumnMapping(skip_rows=9))
    wide = "m1,0,0.1,0.2,0.3,1,2,3,4\n"
    drags = parse_wide_csv(PREAMBLE + wide, "w.csv", with_params=False, skip_rows=4)
    assert [d.material_id for d in drags] == ["m1"]
    np.testing.assert_allclose(drags[0].force, [1, 2, 3, 4])


def test_decimal_commas_in_a_comma_separated_file_are_refused_not_split() -> None:
    """`0,0075` in a comma-separated file reads as two values: the row has more values than
    the header (they were dropped silently, fx and fy read from the wrong cells)."""
    from gmvh_core.recording import parse_force_csv

    text = "time_ms,Fx,Fy\n0,0,0075,-0,0637\n2,-0,0079,0,0990\n"
    mapping = ColumnMapping(time_col="time_ms", fx_col="Fx", fy_col="Fy", time_unit="ms")
    with pytest.raises(GmvhError, match="line 2 has 5 values, the header 3: decimal commas"):
        parse_columns_csv(text, "f.csv", mapping)
    with pytest.raises(GmvhError, match=r"row 2 has 5 columns, expected 3 \(decimal commas"):
        parse_force_csv("t_s,fx_n,fy_n\n0,0,1,0,2\n0,1,0,1,0,2\n", "f.csv")
    for sep in (",", ";"):  # a logger that ends every row with its separator: read as it is
        rows = ["0.0", "1.0", "2.0", ""], ["0.1", "1.5", "2.5", ""]
        text = "t_s,fx_n,fy_n\n".replace(",", sep) + "".join(sep.join(r) + "\n" for r in rows)
        force = parse_columns_csv(text, "f.csv", ColumnMapping())
        np.testing.assert_allclose(force.fx_n, [1.0, 1.5])


def test_wide_file_with_params(tmp_path: Path) -> None:
    p = tmp_path / "gm10.csv"
    p.write_text("3,1,0.02,0.05,0,0.1,0.2,5,6,7\n4,2,0.03,0.06,0,0.2,0.4,1,2,3\n", encoding="utf-8")
    drags = read_wide_csv(p, with_params=True)
    assert [d.material_id for d in drags] == ["3", "4"]
    assert drags[1].params == {"a": 2.0, "v": 0.03, "d": 0.06}
    np.testing.assert_allclose(drags[1].t_s, [0, 0.2, 0.4])
    np.testing.assert_allclose(drags[0].to_force().resultant, [5, 6, 7])
    with pytest.raises(GmvhError, match="expected id, K times, K forces"):
        read_wide_csv(p, with_params=False)  # 3 + 2K values after the id: never 2K


@pytest.mark.parametrize(
    "body, problem",
    [
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1.25,2.75", "last line (4) has no line end"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1", "looks truncated: last line (4)"),
        ("t_s,fx_n,fy_n\r\n0,1,2\r\n0.1,1,2\r\n0.2,1.2", "looks truncated: last line (4)"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1\n", "line 4 has 2 values"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1\n0.2,1,2\n", "line 3 has 2 values, the header 3"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1,\n", "empty value in column fy_n"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,nan,2\n", "NaN or infinite"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1e308,2\n", "line 3: a force of 1e+308 N in size, over 1e+06"),
        ("t_s,fx_n,fy_n\n-1e308,1,1\n1e308,1,1\n", "line 2: a time of -1e+308 s, over 1e+12 s"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.2,1,2\n0.1,1,2\n", "not strictly increasing at line 4"),
        (
            "t_s,fx_n,fy_n\n0,1,2\n0,1,2\n",
            "not strictly increasing at line 3 (0 s then 0 s, in seconds) (a "
            "clock coarser than the sampling repeats its times",
        ),
        (  # (a millis() counter that wrapped, read in ms: the clock went back, not "coarse")
            "t_s,fx_n,fy_n\n0,1,2\n4294967.2,1,2\n0.01,1,2\n",
            "at line 4 (4.29497e+06 s then 0.01 s, in seconds) (the clock went back: a logger "
            "restarted, or its counter wrapped around",
        ),
        (  # (wall-clock times: the units-row hint was wrong)
            "t_s,fx_n,fy_n\n2026-12-23T13:00:00.004,1,2\n",
            "in column t_s is not a number (a date and time: give a time column of seconds",
        ),
        (  # (decimal commas in a comma-separated file split every row from the first)
            "t_s,fx_n,fy_n\n0,1,25,2,5\n0,1,1,25,2,5\n",
            "line 2 has 5 values, the header 3: decimal commas (0,25) cannot be told from",
        ),
        (  # (an extra field of text on the first row: no decimal commas, it was told so)
            "t_s,fx_n,fy_n\n0.1,1.0,0.5,\u03b1\u03b2\u03b3\n0.2,1,1\n",
            "line 2 has 4 values, the header 3 (a garbled line, or two samples run together",
        ),
        (  # (two samples of a serial log run together: no decimal commas in the file)
            "t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1,20.3,1,2\n0.4,1,2\n",
            "line 4 has 5 values, the header 3 (a garbled line, or two samples run together",
        ),
        ("time,fx_n,fy_n\n0,1,2\n0.1,1,2\n", "missing column(s) t_s"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,a,2\n", "'a' in column fx_n is not a number"),
        # (Python's float read "0_05" as 5 N and the fullwidth "１.５" as 1.5)
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,0_05,2\n", "line 3: '0_05' in column fx_n is not a number"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,\uff11.\uff15\n", "'\uff11.\uff15' in column fy_n is not a"),
        (  # (a 100 KB cell was echoed whole in the one-line message)
            "t_s,fx_n,fy_n\n0,1,2\n0.1," + "a" * 100_000 + ",2\n",
            "... (100002 characters) in column fx_n is not a number",
        ),
        ("t_s,fx_n,fy_n\n0,1,2\n", "fewer than 2 samples"),
        ("", "empty force CSV"),
        (  # (a 1e6-column header was echoed whole: one error line of 7.9 MB)
            ",".join(f"c{i}" for i in range(100_000)) + "\n" + "0," * 99_999 + "0\n",
            "missing column(s) t_s, fx_n, fy_n; the header has c0,c1,c2,",
        ),
    ],
)
def test_columns_bad_input(tmp_path: Path, body: str, problem: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(body, encoding="utf-8")
    with pytest.raises(GmvhError) as err:
        read_columns_csv(p)
    assert problem in err.value.problem
    assert len(err.value.problem) < 1000
    assert err.value.where == str(p)


@pytest.mark.parametrize(
    "body, with_params, problem",
    [
        ("1,0,0.1,0.2,5,6,7\n2,0,0.1,0.2,5,6,7.5", False, "last line (2) has no line end"),
        ("1,0.5,0.01,0.06,0,0.1,5,6.25", True, "last line (1) has no line end"),
        ("1,0,0.1,0.2,5,6,7\n2,0,0.1,0.2,5,6\n", False, "line 2 has 6 values, the line before 7"),
        ("1,0,0.1,0.2,5,6,7\n2,0,0.1,0.2,5,6,\n", False, "empty value"),
        ("1,0,0.1,0.2,5,6\n", False, "expected id, K times, K forces"),
        ("1,0,0.2,0.1,5,6,7\n", False, "not strictly increasing"),
        ("1,0,0.1,0.2,5,nan,7\n", False, "NaN or infinite"),
        ("1,0,0.1,0.2,5,6,7\n2,0,0.1,0.2,5,-2e6,7\n", False, "line 2: a force of 2e+06 N"),
        ("1,1,2,0,0.1,5,6\n", True, "expected id, a, v, d"),
        ("1,x,2,3,0,0.1,5,6\n", True, "'x' in column a is not a number"),
    ],
)
def test_wide_bad_input(tmp_path: Path, body: str, with_params: bool, problem: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(body, encoding="utf-8")
    with pytest.raises(GmvhError) as err:
        read_wide_csv(p, with_params)
    assert problem in err.value.problem
    assert err.value.where == str(p)


def test_unterminated_comment_or_blank_last_line_is_fine() -> None:
    """Only a data line without a line end is a sign of truncation."""
    for tail in ("# end of log", "   "):
        force = parse_columns_csv(
            "t_s,fx_n,fy_n\r\n0,1,2\r\n0.1,1,2\r\n" + tail, "f.csv", ColumnMapping()
        )
        np.testing.assert_array_equal(force.t_s, [0.0, 0.1])
    (drag,) = parse_wide_csv("1,0,0.1,5,6\n# done", "w.csv", False)
    np.testing.assert_array_equal(drag.force, [5.0, 6.0])


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="force file not found"):
        read_columns_csv(tmp_path / "nope.csv")


def test_a_file_in_another_encoding_names_the_byte_and_its_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.csv"
    path.write_bytes("t_s,fx_n,fy_n\n# sensor at 21 \u00b0C\n0,1,2\n".encode("latin-1"))
    with pytest.raises(GmvhError, match=r"not UTF-8 text: byte 0xb0 on line 2 \(save the file as"):
        read_columns_csv(path)


def test_forces_in_millinewtons_or_kilonewtons_are_read_as_newtons(tmp_path: Path) -> None:
    text = "t_ms,Fx_mN,Fy_mN\n0,1500,-250\n10,2000,0\n"
    mapping = ColumnMapping(time_col="t_ms", fx_col="Fx_mN", fy_col="Fy_mN", time_unit="ms")
    plain = parse_columns_csv(text, "f.csv", mapping)
    milli = parse_columns_csv(text, "f.csv", replace(mapping, force_unit="mN"))
    assert np.allclose(milli.fx_n, [1.5, 2.0]) and np.allclose(milli.fy_n, [-0.25, 0.0])
    assert np.allclose(plain.fx_n, [1500, 2000]) and np.allclose(milli.t_s, [0, 0.01])
    wide = parse_wide_csv("A,0,1,2,3,4,5\n", "w.csv", False, force_unit="kN")
    assert np.allclose(wide[0].force, [3000, 4000, 5000])
    pounds = parse_columns_csv(text, "f.csv", replace(mapping, force_unit="lbf"))
    assert np.allclose(pounds.fx_n, [1500 * 4.4482216152605, 2000 * 4.4482216152605])
    with pytest.raises(GmvhError, match="force unit must be one of N, mN, kN, gf, kgf, lbf"):
        parse_columns_csv(text, "f.csv", replace(mapping, force_unit="ozf"))


def test_a_space_aligned_files_decimal_commas_get_the_same_checks(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Found by a QA sweep: columns aligned by spaces had their decimal commas read without
    the thousands-mark checks a ;- or tab-separated file gets: 1,928 mN read as 1.928 mN
    without a word, and 85.747 beside decimal commas as 85.747."""
    mapping = ColumnMapping(time_col="t", fx_col="F", fy_col="G")
    marks = "t   F   G\n0.004167   1,928   -3,019\n0.008333   1,930   -3,020\n"
    with caplog.at_level("WARNING"):
        parse_columns_csv(marks, "marks.txt", mapping)
    assert "marks.txt: every decimal comma in it reads like '1,928'" in caplog.text
    dotted = "t   F   G\n0,0120   85.747   1\n0,0240   86.001   1\n"
    with pytest.raises(GmvhError, match=r"line 2: '85.747' has a dot where the file writes"):
        parse_columns_csv(dotted, "dotted.txt", mapping)


def test_a_unit_named_in_a_columns_header_must_be_the_one_given() -> None:
    """Found by a QA sweep: `Fx (lbf)` read as newtons (the default), 4.45 times too small,
    exit 0; `t [ms]` as seconds. A bracketed unit at a mapped column's end that is not the one
    it is read in is refused, naming the flag; gmvh's own names (fx_n) are not read as units."""
    text = "Time (s),Fx (lbf),Fy (lbf)\n0,1,0\n0.01,2,0\n"
    mapping = ColumnMapping(time_col="Time (s)", fx_col="Fx (lbf)", fy_col="Fy (lbf)")
    with pytest.raises(
        GmvhError,
        match=r"f.csv: column 'Fx \(lbf\)' says its unit is lbf, "
        r"and it would be read in N \(--force-unit N\): give --force-unit lbf",
    ):
        parse_columns_csv(text, "f.csv", mapping)
    got = parse_columns_csv(text, "f.csv", replace(mapping, force_unit="lbf"))
    assert np.allclose(got.fx_n, [4.4482216152605, 2 * 4.4482216152605])
    ms = "t [ms];F [N];G [N]\n0;1;0\n10;2;0\n"
    timed = ColumnMapping(time_col="t [ms]", fx_col="F [N]", fy_col="G [N]")
    with pytest.raises(GmvhError, match=r"column 't \[ms\]' says its unit is ms.*--time-unit ms"):
        parse_columns_csv(ms, "m.csv", timed)
    assert np.allclose(parse_columns_csv(ms, "m.csv", replace(timed, time_unit="ms")).t_s,
                       [0, 0.01])  # fmt: skip
    own = "t_s,fx_n,fy_n\n0,1,0\n0.01,2,0\n"  # (gmvh's names, values in kgf as a user says)
    assert np.allclose(parse_columns_csv(own, "o.csv", ColumnMapping(force_unit="kgf")).fx_n,
                       [9.80665, 2 * 9.80665])  # fmt: skip


def test_rows_of_separators_alone_are_blank_and_nanoseconds_are_a_unit() -> None:
    """Found by a QA sweep: the `;;` rows a spreadsheet or LabVIEW leaves under the data were
    refused as a truncated file; ROS's `rostopic echo -p` writes nanoseconds, which no
    --time-unit took."""
    mapping = ColumnMapping(time_col="t", fx_col="F", fy_col="G")
    got = parse_columns_csv("t;F;G\r\n0;1;0\r\n1;2;0\r\n;;\r\n;;\r\n", "x.csv", mapping)
    assert np.allclose(got.fx_n, [1, 2])
    ros = "t,F,G\n1766494800000000000,1,0\n1766494800001000000,2,0\n"
    got = parse_columns_csv(ros, "ros.csv", replace(mapping, time_unit="ns"))
    assert got.t_s[1] - got.t_s[0] == pytest.approx(1e-3, rel=1e-4)  # (a float64 of 1.8e9 s)


def test_thousands_marks_in_a_decimal_comma_file(caplog: pytest.LogCaptureFixture) -> None:
    """A load cell's counts written 85,747 in a tab file were read as 85.747 N without a word,
    and a semicolon file's 85.747 beside decimal commas as 85.747 (a walkthrough of real
    instruments' files)."""
    mapping = ColumnMapping(time_col="t", fx_col="F", fy_col="G")
    counts = "t\tF\tG\n0\t85,747\t1,250\n1\t86,001\t1,300\n"
    with caplog.at_level("WARNING"):
        f = parse_columns_csv(counts, "counts.tsv", mapping)
    assert np.allclose(f.fx_n, [85.747, 86.001])  # (read as written: decimals)
    assert "counts.tsv: every decimal comma in it reads like '85,747'" in caplog.text
    assert "may be a thousands mark instead" in caplog.text
    caplog.clear()
    plain = "t;F;G\n0,0;85,747;0,25\n0,1;86,001;0,30\n"  # (0,25: decimals, clearly)
    with caplog.at_level("WARNING"):
        parse_columns_csv(plain, "plain.csv", mapping)
    assert "thousands" not in caplog.text
    dotted = "t;F;G\n0,0120;85.747;1\n0,0240;86.001;1\n"
    with pytest.raises(GmvhError, match=r"line 2: '85.747' has a dot where the file writes "
                       r"decimal commas \(line 2: '0,0120'\): a thousands mark\?"):  # fmt: skip
        parse_columns_csv(dotted, "dotted.csv", mapping)
    times = "t;F;G\n0.125;0,0130;1\n0.250;0,0140;1\n"  # (0.125 is no thousands mark: read)
    assert np.allclose(parse_columns_csv(times, "t.csv", mapping).fx_n, [0.013, 0.014])
    points = "t;F;G\n0.0;85.747;1\n0.1;86.001;1\n"  # (decimal points throughout: as written)
    assert np.allclose(parse_columns_csv(points, "p.csv", mapping).fx_n, [85.747, 86.001])


def test_a_long_coarse_record_that_a_finer_unit_would_not_fit_is_taken_as_seconds() -> None:
    """Found by a review: a 100 Hz log of a 10 min session for a 5 s drag filmed at 240 fps
    was refused as a clock in ms, which would make it 0.6 s long; a 10 kHz log in ms read as
    seconds still is."""
    from gmvh_core.ingest.core import check_sampling
    from gmvh_core.recording import Force

    t = np.arange(0, 600, 0.01)
    session = Force(t_s=t, fx_n=np.ones_like(t), fy_n=np.zeros_like(t))
    note: dict[str, float] = {}
    check_sampling(session, Path("f.csv"), 100.0, 105.0, 1 / 240, note)
    assert note["sample_step_s"] == pytest.approx(0.01)
    ms = Force(t_s=t * 10, fx_n=np.ones_like(t), fy_n=np.zeros_like(t))  # (10 kHz, in ms)
    with pytest.raises(GmvhError, match=r"is its time column in ms \(--time-unit ms\)"):
        check_sampling(ms, Path("f.csv"), 100.0, 105.0, 1 / 240, {})


def test_a_long_force_csv_shows_its_progress(tmp_path: Path, capsys, monkeypatch) -> None:
    """A QA sweep: a 5-million-line log was read for 26 s without a word. One of BAR_LINES
    lines or more shows a bar; a short one none."""
    from gmvh_core.ingest import forcecsv

    monkeypatch.setattr(forcecsv, "BAR_LINES", 1000)
    rows = "".join(f"{i / 1000:.3f},1,2\n" for i in range(1000))
    (tmp_path / "long.csv").write_text("t_s,fx_n,fy_n\n" + rows)
    (tmp_path / "short.csv").write_text("t_s,fx_n,fy_n\n" + rows[: rows.index("0.998")])
    assert len(read_columns_csv(tmp_path / "long.csv").t_s) == 1000
    assert "read long.csv" in capsys.readouterr().err
    assert len(read_columns_csv(tmp_path / "short.csv").t_s) == 998
    assert "read short.csv" not in capsys.readouterr().err
