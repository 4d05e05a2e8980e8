"""Probe-drag simulator: a 2-D DEM (pymunk) of a probe dragged through grains, rendered."""

from gmvh_core.sim.clip import derive_seed, simulate_clip, simulate_dataset
from gmvh_core.sim.config import PRESETS, SimConfig, get_preset

__all__ = ["PRESETS", "SimConfig", "derive_seed", "get_preset", "simulate_clip", "simulate_dataset"]
