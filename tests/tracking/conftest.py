"""Fixtures: tiny synthetic clips with known motion (textured, rotating disks)."""

from __future__ import annotations

from pathlib import Path

import pytest
from tracking_helpers import SYNTH

from gmvh_core.recording import Clip, load_clip
from gmvh_core.tracking.synthetic import write_synthetic_clip


@pytest.fixture(scope="session")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data set of two textured clips of one material."""
    root = tmp_path_factory.mktemp("data")
    for i in range(2):
        write_synthetic_clip(root, f"c{i}", seed=10 + i, cfg=SYNTH)
    return root


@pytest.fixture(scope="session")
def clip(data_root: Path) -> Clip:
    return load_clip(data_root / "disks" / "c0")
