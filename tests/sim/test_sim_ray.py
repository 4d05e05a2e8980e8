"""The Ray executor runs the same per-clip function."""

from __future__ import annotations

from pathlib import Path

from gmvh_core.catalog import load_catalog
from gmvh_core.recording import load_dataset
from gmvh_core.sim import PRESETS, simulate_dataset


def test_ray_executor_two_tiny_clips(tmp_path: Path) -> None:
    cfg = PRESETS["tiny"].with_(frames=8)
    paths = simulate_dataset(tmp_path, load_catalog(), ["glass_beads"], 2, 0, cfg, 2, "ray")
    ds = load_dataset(tmp_path)
    assert [c.path for c in ds.clips] == paths
    local = simulate_dataset(tmp_path / "local", load_catalog(), ["glass_beads"], 2, 0, cfg)
    for a, b in zip(paths, local, strict=True):
        assert (a / "force.csv").read_text() == (b / "force.csv").read_text()
