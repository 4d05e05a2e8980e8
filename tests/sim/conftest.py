"""Shared tiny simulated data for the simulator tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from gmvh_core.catalog import load_catalog
from gmvh_core.sim import PRESETS, simulate_dataset


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "data"
    simulate_dataset(out, load_catalog(), ["glass_beads", "beach_near"], 1, 3, PRESETS["tiny"])
    return out
