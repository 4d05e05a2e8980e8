"""Shared inputs for the ingest tests: a catalog, small real videos, force CSVs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ingest_helpers import drag_force, frames, write_avi, write_columns

from gmvh_core.video import write_video

CATALOG = """\
[materials.sand]
label = "Sand"
size_mm = 0.3
sim_radius_mm = 1.5
size_rel_std = 0.15
shape = "polygon"
n_vertices = 6
aspect = 1.2
density_kg_m3 = 1600
friction = 0.6
restitution = 0.1
cohesion = 0.0
colour = [200, 180, 140]
colour_var = 0.1
texture = 0.3
size_class = "small"
density_class = "heavy"
"""


@pytest.fixture
def catalog(tmp_path: Path) -> Path:
    p = tmp_path / "catalog.toml"
    p.write_text(CATALOG, encoding="utf-8")
    return p


@pytest.fixture
def mp4(tmp_path: Path) -> Path:
    """H.264 yuv420p MP4, 64x48, 30 fps, 60 frames (2 s)."""
    p = tmp_path / "drag.mp4"
    write_video(p, frames(60, 48, 64), 30.0)
    return p


@pytest.fixture
def avi(tmp_path: Path) -> Path:
    """MPEG-4 AVI at an odd size, 25 fps, 50 frames (2 s)."""
    return write_avi(tmp_path / "phone.avi", 50, 61, 83)


@pytest.fixture
def force_csv(tmp_path: Path) -> Path:
    """1 kHz force over 0..3 s: ramp to 0.3 s, plateau, stop at 1.5 s."""
    t = np.arange(0, 3.0, 0.001)
    f = drag_force(t, 0.3, 1.5) + 0.02 * np.random.default_rng(1).standard_normal(len(t))
    return write_columns(tmp_path / "force.csv", t, f, 0.25 * f, "t_s,fx_n,fy_n")
