"""Latent analysis and property estimation: embed, axis pairs, calibration, estimate, controls.

`PairScore` and `rank_axis_pairs` are loaded on first use (they need scipy): importing the
package (as `gmvh --help` does) stays light.
"""

from typing import Any

__all__ = ["PairScore", "rank_axis_pairs"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from gmvh_core.analysis import pairs

        return getattr(pairs, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
