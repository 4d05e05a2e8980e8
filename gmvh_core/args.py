"""Parsers for comma-separated command-line values (ROI, grid, pairs)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from gmvh_core.errors import GmvhError
from gmvh_core.io import decimal


def parse_ints(text: str, n: int, what: str) -> tuple[int, ...]:
    """`"1,2,3"` -> (1, 2, 3); exactly `n` integers or a GmvhError naming the flag."""
    try:
        floats = [decimal(v) for v in text.split(",")]
        vals = tuple(int(v) for v in floats if v == int(v))  # (2.5 is no integer: refused)
    except (ValueError, OverflowError):  # not a number, NaN, or infinite
        vals = ()
    if len(vals) != n:
        raise GmvhError(None, f"{what} must be {n} integers separated by commas, not {text!r}")
    return vals


def parse_roi(text: str) -> list[int]:
    """`"X,Y,W,H"` in pixels."""
    return list(parse_ints(text, 4, "--roi X,Y,W,H"))


def int_at_least(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse `type`: an integer >= `low` (and <= `high`; argparse prints the flag and
    exits 2)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, not {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high}, not {value}")
        return value

    return parse


# the widest latent, channel count or motion path a model is built with: the paper's latent
# sweep reaches 100 and its channels are 32; a latent of 1,000,000 asked for 3.2 GB of weights
# and was killed for memory with no message (a 42-line traceback under a memory limit)
MAX_WIDTH = 1024


SEED_MAX = 2**31 - 1  # below numpy's and torch's limit (2**32 - 1), with room for derived seeds


def seed(text: str) -> int:
    """An argparse `type`: a seed, 0 to SEED_MAX (so a bad one fails before any work)."""
    value = int_at_least(0)(text)
    if value > SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed is 0..{SEED_MAX}, not {value}")
    return value


def port(text: str) -> int:
    """An argparse `type`: a TCP port, 0 (any free one) to 65535."""
    value = int_at_least(0)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, not {value}")
    return value


def finite_float(
    low: float | None = None,
    positive: bool = False,
    high: float | None = None,
    below: float | None = None,
) -> Callable[[str], float]:
    """An argparse `type`: a finite number (>= `low`, or > 0 with `positive`; <= `high`, or
    < `below`)."""

    def parse(text: str) -> float:
        try:
            value = decimal(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, not {text}")
        if low is not None and value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low:g}, not {value:g}")
        if positive and value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, not {value:g}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high:g}, not {value:g}")
        if below is not None and value >= below:
            raise argparse.ArgumentTypeError(f"must be under {below:g}, not {value:g}")
        return value

    return parse


def int_list(text: str) -> list[int]:
    """An argparse `type`: comma-separated integers ('' for none)."""
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        msg = f"must be integers separated by commas, not {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def latent_sizes(text: str) -> list[int]:
    """An argparse `type`: comma-separated latent sizes of at least 2 ('' for none; a latent of
    1 has no axis pair, and a run of it is refused)."""
    values = int_list(text)
    if any(v < 2 for v in values):
        raise argparse.ArgumentTypeError(f"must be latent sizes of at least 2, not {text!r}")
    if any(v > MAX_WIDTH for v in values):
        raise argparse.ArgumentTypeError(f"must be latent sizes of at most {MAX_WIDTH}, not "
                                         f"{text!r}")  # fmt: skip
    return values


def max_side_arg(text: str) -> int:
    """0 (keep the full size) or a side of at least 16 px."""
    value = int_at_least(0)(text)
    if 0 < value < 16:
        raise argparse.ArgumentTypeError(f"must be 0 (full size) or >= 16, not {value}")
    return value


_NOT_DECOMPOSED = str.maketrans(  # (letters NFKD leaves whole)
    {"ß": "ss", "æ": "ae", "Æ": "AE", "ø": "o", "Ø": "O", "œ": "oe", "Œ": "OE", "ł": "l",
     "Ł": "L", "đ": "d", "Đ": "D"}
)  # fmt: skip


def ascii_letters(text: str) -> str:
    """`text` with its accented Latin letters as plain ones (Körner -> Korner, Straße ->
    Strasse), for names that become folder and catalog names (ASCII: entity paths, other
    systems); other scripts are left out (the caller names what is left)."""
    import unicodedata

    plain = unicodedata.normalize("NFKD", text.translate(_NOT_DECOMPOSED))
    return plain.encode("ascii", "ignore").decode("ascii")
