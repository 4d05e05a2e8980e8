"""The property-estimation report's cells."""

from __future__ import annotations

import math

from gmvh_core.analysis.report import _ms


def test_a_cell_of_one_value_shows_no_spread() -> None:
    """A method with no seed (PCA of the tracks) read "± 0.000", as if its seeds agreed."""
    assert _ms([0.9, 0.0, 1]) == "0.900 (n=1)"
    assert _ms([0.9, 0.05, 3]) == "0.900 ± 0.050 (n=3)"
    assert _ms([math.nan, math.nan, 0]) == "n/a"
