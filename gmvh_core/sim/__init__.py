"""Probe-drag simulator: a 2-D DEM (pymunk) of a probe dragged through grains, rendered.

`simulate_clip`, `simulate_dataset` and `derive_seed` are loaded on first use: importing the
package (as `gmvh --help` does) does not load the engine and the renderer.
"""

from typing import Any

from gmvh_core.sim.config import PRESETS, SimConfig, get_preset

__all__ = ["PRESETS", "SimConfig", "derive_seed", "get_preset", "simulate_clip", "simulate_dataset"]
_FROM_CLIP = ("derive_seed", "simulate_clip", "simulate_dataset")


def __getattr__(name: str) -> Any:
    if name in _FROM_CLIP:
        from gmvh_core.sim import clip

        return getattr(clip, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
