"""Parsers for comma-separated command-line values (ROI, grid, pairs)."""

from __future__ import annotations

from gmvh_core.errors import GmvhError


def parse_ints(text: str, n: int, what: str) -> tuple[int, ...]:
    """`"1,2,3"` -> (1, 2, 3); exactly `n` integers or a GmvhError naming the flag."""
    try:
        vals = tuple(int(round(float(v))) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise GmvhError(None, f"{what} must be {n} integers separated by commas, not {text!r}")
    return vals


def parse_roi(text: str) -> list[int]:
    """`"X,Y,W,H"` in pixels."""
    return list(parse_ints(text, 4, "--roi X,Y,W,H"))
