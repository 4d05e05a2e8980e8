"""Force CSV readers: a column layout with a header, and the wide GM10-ts layouts.

Layouts:
- columns: a header row, then one sample per row; which columns hold time and force is set by
  a `ColumnMapping` (defaults `t_s`, `fx_n`, `fy_n`; or one resultant column). Comma,
  semicolon or tab separated (those two may write decimal commas: 0,25); lines starting with
  `#` are comments, and so are the mapping's `skip_rows` first lines (an instrument's
  preamble).
- wide (GM10-ts): no header, one drag per row: material id, then K time samples, then K force
  samples (the resultant). The variant with parameters has three drag parameters
  (a, v, d) between the id and the time samples.

Both layouts: a last data line without a line end, or with fewer values than the header (or
the line before), is reported as a truncated file.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gmvh_core.errors import GmvhError
from gmvh_core.io import decimal, short
from gmvh_core.progress import hidden
from gmvh_core.recording import Force, check_force_range, check_time_range

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}  # (ns: ROS `rostopic echo -p`)
# to newtons: gram-force and kilogram-force (standard gravity) and pound-force, as load cells
# and force gauges report them
FORCE_UNITS = {"N": 1.0, "mN": 1e-3, "kN": 1e3, "gf": 9.80665e-3, "kgf": 9.80665,
               "lbf": 4.4482216152605}  # fmt: skip
WIDE_PARAM_NAMES = ("a", "v", "d")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ColumnMapping:
    """Which columns of a header-row CSV hold the time and the force."""

    time_col: str = "t_s"  # header name of the time column
    fx_col: str = "fx_n"  # header name of the horizontal force (N); unused if force_col is set
    fy_col: str = "fy_n"  # header name of the vertical force (N); unused if force_col is set
    force_col: str | None = None  # header name of a resultant-only column: stored as fx=F, fy=0
    time_unit: str = "s"  # unit of the time column: "s", "ms", "us" or "ns"
    force_unit: str = "N"  # unit of the force columns: one of FORCE_UNITS (N, mN, ... lbf)
    skip_rows: int = 0  # lines above the header (an instrument's preamble), taken as comments

    def columns(self) -> tuple[str, ...]:
        if self.force_col is not None:
            return (self.time_col, self.force_col)
        return (self.time_col, self.fx_col, self.fy_col)


@dataclass
class WideDrag:
    """One drag (row) of a wide GM10-ts force file."""

    material_id: str  # first cell of the row, as written
    params: dict[str, float] | None  # {"a", "v", "d"} for the parameter variant, else None
    t_s: np.ndarray  # [K] float64, strictly increasing, seconds
    force: np.ndarray  # [K] float64, resultant force (N)

    def to_force(self) -> Force:
        """As a `Force` (the resultant stored as fx, fy = 0)."""
        return Force(t_s=self.t_s.copy(), fx_n=self.force.copy(), fy_n=np.zeros_like(self.force))


def read_text(path: str | Path) -> str:
    path = Path(path)
    try:  # (the user's own file: it may come through a pipe, `--force <(...)`)
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise GmvhError(path, "force file not found") from None
    except IsADirectoryError:
        raise GmvhError(path, "is a folder, not a force file") from None
    except UnicodeDecodeError as exc:
        line = bytes(exc.object[: exc.start]).count(b"\n") + 1
        raise GmvhError(
            path, f"not UTF-8 text: byte 0x{exc.object[exc.start]:02x} on line {line} (save the "
            "file as UTF-8; a binary file is not a force CSV)",
        ) from None  # fmt: skip
    except OSError as exc:
        raise GmvhError(path, f"unreadable ({exc.strerror})") from None


def _is_data(line: str) -> bool:
    """Not blank, not a comment, and not only separators (`;;`: the empty rows a spreadsheet
    or LabVIEW writes below the data were refused as a truncated file)."""
    text = line.strip()
    return bool(text.strip(",;\t ")) and not text.startswith("#")


def _check_complete(text: str, lines: list[str], where: Path | str) -> None:
    """A CSV writer ends every row with a line end: a data line without one was cut short
    (`lines`: the text's)."""
    if lines and not text.endswith(("\n", "\r")) and _is_data(lines[-1]):
        raise GmvhError(
            where,
            f"looks truncated: last line ({len(lines)}) has no line end "
            "(if the file is complete, end it with a newline)",
        )


DECIMAL_COMMA = re.compile(r"[+-]?\d+,\d*(?:[eE][+-]?\d+)?")  # one comma, no thousands mark


DIGITS = re.compile(r"[+-]?\d*(?:[eE][+-]?\d+)?")  # what a comma leaves of a number's parts
QUOTED_DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+(?:[eE][+-]?\d+)?")
DECIMAL_COMMA_HINT = (
    ": decimal commas (0,25) cannot be told from the separator in a comma-separated file; "
    "write decimal points, or separate the values with ; or tabs"
)


GARBLED_HINT = (
    " (a garbled line, or two samples run together, as a serial log can write them: mend or "
    "remove it, or start it with #)"
)
DATE_TIME = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{1,2}:\d{2}")  # an ISO 8601 date and time


WHITESPACE = " "  # (the separator of a file whose columns are spaces apart, any number)


def _delimiter(lines: list[str], skip: int = 0) -> str:
    """The first data line's separator (below the `skip` first lines): a comma if it holds
    one, else ; or a tab, else runs of spaces (a column-aligned export) where that line has
    two or more words."""
    first = next((ln for ln in lines[skip:] if _is_data(ln)), "")
    return _separator_of(first)


def _separator_of(first: str) -> str:
    if "," not in first:
        if ";" in first or "\t" in first:
            return ";" if ";" in first else "\t"
        return WHITESPACE if len(first.split()) >= 2 else ","
    return ","


def _iter_rows(
    text: str, where: Path | str, skip: int = 0
) -> tuple[str, Iterator[tuple[int, list[str]]]]:
    """The separator, and the non-empty, non-comment rows below the `skip` first lines, with
    their 1-based line numbers, cells stripped, one at a time (a long 10 kHz log held as lists
    of cells took 30 times its size). The text is split into lines once, and the file's
    checks are made at once, before the first row."""
    lines = text.splitlines()
    _check_complete(text, lines, where)
    if skip and skip >= len(lines):
        raise GmvhError(where, f"--skip-rows {skip} skips the whole file ({len(lines)} lines)")
    delim = _delimiter(lines, skip)
    rows = (
        (no, _cells(line, delim))
        for no, line in enumerate(lines, start=1)
        if no > skip and _is_data(line)
    )
    return delim, rows


def _rows(text: str, where: Path | str, skip: int = 0) -> list[tuple[int, list[str]]]:
    """_iter_rows' rows as one list."""
    return list(_iter_rows(text, where, skip)[1])


def _cells(line: str, delim: str) -> list[str]:
    if delim == WHITESPACE:
        cells = line.split()
    elif '"' not in line:  # (no quoted cell: the same cells as csv's, faster)
        cells = [c.strip() for c in line.split(delim)]
    else:
        cells = [c.strip() for c in next(csv.reader([line], delimiter=delim))]
    if delim != ",":  # a ;- or tab-separated file may write decimal commas (0,25)
        cells = [c.replace(",", ".") if DECIMAL_COMMA.fullmatch(c) else c for c in cells]
    return cells


AMBIGUOUS_COMMA = re.compile(r"[+-]?[1-9]\d{0,2},\d{3}")  # 85,747: a thousands mark or 3 decimals
THOUSANDS_DOT = re.compile(r"[+-]?[1-9]\d{0,2}(?:\.\d{3})+")  # 85.747, 1.234.567 (not 0.125)
SCANNED_LINES = 2000  # data lines the number style is judged on


def number_style(text: str, delim: str, skip: int, where: Path | str) -> str | None:
    """In a ;-, tab- or space-separated file that writes decimal commas: GmvhError for a cell whose
    dot can only be a thousands mark (85.747 beside 0,0120 elsewhere: read as 85.747 before);
    a warning line when every decimal comma could be a thousands mark instead (85,747, never
    0,25 or 1,5), as a load cell's raw counts are written, else None."""
    if delim not in (";", "\t", WHITESPACE):  # (every separator _cells reads decimal commas in)
        return None
    ambiguous = clear = 0
    first_comma: tuple[int, str] | None = None
    dotted: tuple[int, str] | None = None
    stream = io.StringIO(text)
    for no, line in enumerate(stream, start=1):
        if no > skip + SCANNED_LINES:
            break
        if no <= skip or not _is_data(line):
            continue
        for cell in (c.strip() for c in (line.split() if delim == WHITESPACE else
                                         line.split(delim))):  # fmt: skip
            if DECIMAL_COMMA.fullmatch(cell):
                first_comma = first_comma or (no, cell)
                if AMBIGUOUS_COMMA.fullmatch(cell):
                    ambiguous += 1
                else:
                    clear += 1
            elif dotted is None and THOUSANDS_DOT.fullmatch(cell):
                dotted = (no, cell)
    if first_comma is not None and dotted is not None:
        raise GmvhError(where, f"line {dotted[0]}: {dotted[1]!r} has a dot where the file writes "
                        f"decimal commas (line {first_comma[0]}: {first_comma[1]!r}): a thousands "
                        "mark? Remove the marks (or write every decimal one way)")  # fmt: skip
    if ambiguous and not clear:
        return (f"every decimal comma in it reads like {first_comma[1] if first_comma else ''!r}: "
                "three digits after a comma, which may be a thousands mark instead (raw counts "
                "written as 85,747); they are read as decimals (85.747): if they are thousands, "
                "remove the marks")  # fmt: skip
    return None


def _header_further_down(text: str, columns: tuple[str, ...], skip: int) -> int | None:
    """The line number of a later line that holds every one of `columns` (a header under an
    instrument's preamble), or None."""
    for no, line in enumerate(text.splitlines()[:PREAMBLE_LINES], start=1):
        if (
            no > skip + 1
            and _is_data(line)
            and set(columns) <= set(_cells(line, _separator_of(line)))
        ):
            return no
    return None


PREAMBLE_LINES = 200  # how far down a header under a preamble is looked for


def _number(cell: str, where: Path | str, line: int, col: str) -> float:
    if cell == "":
        raise GmvhError(where, f"line {line}: empty value in column {col} (truncated file?)")
    try:
        value = decimal(cell)
    except ValueError:
        clock = (" (a date and time: give a time column of seconds from any start, e.g. made "
                 "from the sample number and rate; wall-clock times are not read)"
                 if DATE_TIME.match(cell) else "")  # fmt: skip
        if QUOTED_DECIMAL_COMMA.fullmatch(cell.strip()):  # (quoted in a comma-separated file;
            # a units row was the hint)
            clock = (" (a decimal comma: a comma-separated file is read with decimal points "
                     "only; write 0.25, or separate the values with ; or tabs)")  # fmt: skip
        raise GmvhError(
            where, f"line {line}: {short(repr(cell))} in column {col} is not a number{clock}"
        ) from None
    if not math.isfinite(value):
        raise GmvhError(
            where, f"line {line}: column {col} is {short(repr(cell))} (NaN or infinite)"
        )
    return value


def _check_time(t: np.ndarray, lines: Sequence[int], where: Path | str, what: str) -> None:
    if len(t) < 2:
        raise GmvhError(where, f"{what} has fewer than 2 samples")
    check_time_range(t, where, lines)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if len(bad):
        i = int(bad[0])
        if t[i + 1] == t[i]:
            why = (" (a clock coarser than the sampling repeats its times: give a time column "
                   "made from the sample number and rate)")  # fmt: skip
        else:
            why = (" (the clock went back: a logger restarted, or its counter wrapped around, as "
                   "a 32-bit millisecond one does after 49.7 days: cut the file there, or give "
                   "a time column made from the sample number and rate)")  # fmt: skip
        raise GmvhError(
            where,
            f"{what}: time is not strictly increasing at line {lines[i + 1]} "
            f"({t[i]:g} s then {t[i + 1]:g} s, in seconds){why}",
        )


BAR_LINES = 200_000  # a force CSV of this many lines or more shows a progress bar (a second
# or more: a 5-million-line log read for 26 s without a word)


def parse_columns_csv(text: str, where: Path | str, mapping: ColumnMapping) -> Force:
    """Parse a header-row force CSV through `mapping`; times converted to seconds."""
    _check_units(mapping.time_unit, mapping.force_unit, where)
    delim, rows = _iter_rows(text, where, mapping.skip_rows)
    if style := number_style(text, delim, mapping.skip_rows, where):
        log.warning("%s: %s", where, style)
    first = next(rows, None)
    if first is None:
        raise GmvhError(where, "empty force CSV")
    cells_in_header = len(first[1])  # (a row may have as many values: extra ones ignored)
    header = list(first[1])
    while len(header) > 1 and header[-1] == "":  # a separator ending the header (Excel's)
        header.pop()
    missing = [c for c in mapping.columns() if c not in header]
    if missing:
        below = _header_further_down(text, mapping.columns(), mapping.skip_rows)
        hint = "" if below is None else (
            f" (line {first[0]}); line {below} holds the columns: give --skip-rows {below - 1}"
            " (the lines above it are a preamble)"
        )  # fmt: skip
        raise GmvhError(
            where,
            f"missing column(s) {short(', '.join(missing))}; the header has "
            f"{short(','.join(header))}{hint}",  # (a 1e6-column header was echoed: 7.9 MB)
        )
    check_header_units(mapping, where)
    twice = sorted({c for c in mapping.columns() if header.count(c) > 1})
    if twice:
        raise GmvhError(where, f"column(s) {', '.join(twice)} appear more than once in the header")
    idx = [header.index(c) for c in mapping.columns()]
    values = array("d")  # (row after row, flat: a list of lists took 30 times the file's size)
    lines = array("q")
    n_lines = text.count("\n")
    with tqdm(rows, total=max(n_lines - first[0], 0), desc=f"read {Path(str(where)).name}",
              unit="line", unit_scale=True, leave=False,
              disable=hidden(n_lines < BAR_LINES)) as bar:  # fmt: skip
        for no, cells in bar:
            if len(cells) < len(header):
                raise GmvhError(
                    where,
                    f"line {no} has {len(cells)} values, the header {len(header)} (truncated?)",
                )
            while len(cells) > cells_in_header and cells[-1] == "":  # a separator ending the row
                cells = cells[:-1]
            if len(cells) > cells_in_header:  # (its extra values were dropped silently before)
                # (decimal commas split every row from the first; one row further down is a
                # garbled line, or two of a serial log's samples run together)
                # (a comma split a number into digit groups; "0.1,1.0,0.5,αβγ" is an extra
                # field, not decimal commas)
                digits = all(DIGITS.fullmatch(c.strip()) for c in cells)
                commas = delim == "," and not lines and digits
                hint = DECIMAL_COMMA_HINT if commas else GARBLED_HINT
                raise GmvhError(
                    where, f"line {no} has {len(cells)} values, the header {cells_in_header}{hint}"
                )
            try:
                values.extend([_number(cells[i], where, no, header[i]) for i in idx])
            except GmvhError as exc:
                problem = exc.problem
                if (lines or "is not a number" not in problem or "a date and time" in problem
                        or "a decimal comma" in problem):  # fmt: skip
                    raise
                raise GmvhError(where, f"{problem} (a units row under the header? remove it, "
                                "or start it with #)") from None  # fmt: skip
            lines.append(no)
    arr = np.frombuffer(values, dtype=np.float64).reshape(-1, len(idx))
    t = arr[:, 0] * TIME_UNITS[mapping.time_unit]
    _check_time(t, lines, where, "force CSV")
    newtons = arr[:, 1:] * FORCE_UNITS[mapping.force_unit]
    check_force_range(newtons, where, lines)
    if mapping.force_col is not None:
        return Force(t_s=t, fx_n=newtons[:, 0].copy(), fy_n=np.zeros(len(t)))
    return Force(t_s=t, fx_n=newtons[:, 0].copy(), fy_n=newtons[:, 1].copy())


# a unit as an instrument's export writes it after a column's name: "Fx (lbf)", "Fx [N]"
BRACKETED_UNIT = re.compile(r"[(\[]\s*([A-Za-zµμ]+)\s*[)\]]\s*$")
UNITS = (*FORCE_UNITS, *TIME_UNITS)  # a bracketed word in its own case (mN, kN: not MN)
UNIT_WORDS = {  # (lower case) -> the unit's name here: the units whose case does not matter
    **{u: u for u in UNITS if u == u.lower()},
    "n": "N", "newton": "N", "newtons": "N", "g": "gf", "kg": "kgf", "lb": "lbf", "lbs": "lbf",
    "sec": "s", "secs": "s", "seconds": "s", "msec": "ms", "µs": "us", "μs": "us",
    "usec": "us", "nsec": "ns",
}  # fmt: skip


def header_unit(name: str) -> str | None:
    """The unit a column's name states in brackets at its end ("Fx (lbf)" -> lbf, "t [ms]"
    -> ms), or None. (A suffix such as gmvh's own fx_n is a name, not read as a unit: files
    of gmvh's column names are read in the unit given.)"""
    if found := BRACKETED_UNIT.search(name):
        word = found.group(1)
        return word if word in UNITS else UNIT_WORDS.get(word.lower())
    return None


def check_header_units(mapping: ColumnMapping, where: Path | str) -> None:
    """GmvhError when a mapped column's name states another unit than the one it is read in
    (`Fx (lbf)` read as newtons, the default: 4.45 times too small, exit 0, no word)."""
    force_cols = (
        [mapping.force_col] if mapping.force_col is not None else [mapping.fx_col, mapping.fy_col]
    )
    checks = [(mapping.time_col, mapping.time_unit, "--time-unit", TIME_UNITS)]
    checks += [(c, mapping.force_unit, "--force-unit", FORCE_UNITS) for c in force_cols]
    for col, unit, flag, units in checks:
        said = header_unit(col)
        if said is not None and said in units and said != unit:
            raise GmvhError(where, f"column {col!r} says its unit is {said}, and it would be "
                            f"read in {unit} ({flag} {unit}): give {flag} {said}")  # fmt: skip


def _check_units(time_unit: str, force_unit: str, where: Path | str) -> None:
    if time_unit not in TIME_UNITS:
        raise GmvhError(where, f"time unit must be one of {sorted(TIME_UNITS)}")
    if force_unit not in FORCE_UNITS:
        raise GmvhError(where, f"force unit must be one of {', '.join(FORCE_UNITS)}")


def read_columns_csv(path: str | Path, mapping: ColumnMapping | None = None) -> Force:
    """Read a header-row force CSV file (see `ColumnMapping`)."""
    return parse_columns_csv(read_text(path), Path(path), mapping or ColumnMapping())


def parse_wide_csv(
    text: str,
    where: Path | str,
    with_params: bool,
    time_unit: str = "s",
    force_unit: str = "N",
    skip_rows: int = 0,
) -> list[WideDrag]:
    """Parse a wide GM10-ts file: one drag per row (id, [a, v, d,] K times, K forces), below
    its `skip_rows` first lines; times in seconds, forces in newtons."""
    _check_units(time_unit, force_unit, where)
    rows = _rows(text, where, skip_rows)
    if not rows:
        raise GmvhError(where, "empty force file")
    head = 1 + (len(WIDE_PARAM_NAMES) if with_params else 0)
    layout = "id, a, v, d, K times, K forces" if with_params else "id, K times, K forces"
    drags = []
    for r, (no, cells) in enumerate(rows):
        n = len(cells) - head
        if r and len(cells) != len(rows[r - 1][1]):
            raise GmvhError(
                where,
                f"line {no} has {len(cells)} values, the line before {len(rows[r - 1][1])} "
                "(truncated file?)",
            )
        if n < 4 or n % 2:
            raise GmvhError(where, f"line {no} has {len(cells)} values; expected {layout}")
        nums = np.array(
            [_number(c, where, no, f"#{head + i + 1}") for i, c in enumerate(cells[head:])]
        )
        k = n // 2
        t = nums[:k] * TIME_UNITS[time_unit]
        _check_time(t, [no] * k, where, f"drag on line {no}")
        params = None
        if with_params:
            vals = [
                _number(c, where, no, name)
                for c, name in zip(cells[1:head], WIDE_PARAM_NAMES, strict=True)
            ]
            params = dict(zip(WIDE_PARAM_NAMES, vals, strict=True))
        force = nums[k:] * FORCE_UNITS[force_unit]
        check_force_range(force, where, [no])  # (the line's K forces as one row)
        drags.append(WideDrag(material_id=cells[0], params=params, t_s=t, force=force))
    return drags


def read_wide_csv(
    path: str | Path,
    with_params: bool,
    time_unit: str = "s",
    force_unit: str = "N",
    skip_rows: int = 0,
) -> list[WideDrag]:
    """Read a wide GM10-ts force file (`with_params`: the variant with a, v, d)."""
    return parse_wide_csv(
        read_text(path), Path(path), with_params, time_unit, force_unit, skip_rows
    )
