"""`gmvh bench workbench --source demo`: what it times is logged, and its numbers add up."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from wb_helpers import read_rrd

from workbench import bench
from workbench import log as L


def test_bench_workbench_logs_the_clip_it_times(tmp_path: Path) -> None:
    args = argparse.Namespace(source="demo", repeats=2, changes=4, workdir=tmp_path)
    numbers, goals = bench.run(args)
    rrd = tmp_path / "clip.rrd"
    assert numbers["rrd_bytes"] == rrd.stat().st_size
    mp4 = numbers["mp4_bytes"]
    assert numbers["rrd_minus_mp4_mb"] == pytest.approx((rrd.stat().st_size - mp4) / 1e6)
    assert numbers["clip"].startswith("demo: ") and "300 frames 640x480" in numbers["clip"]
    # the .rrd holds the clip (its video, as many frames as the clip) and its tracks
    ents = read_rrd(rrd)
    assert ents[L.VIDEO].instances["VideoFrameReference:timestamp"] == 300
    assert ents[L.POINTS].rows > 1 and ents[L.FORCE_N].rows > 0
    # one latency per GUI change, each a measured time, summarized by its own values
    ms = numbers["gui_to_rerun_ms_all"]
    assert len(ms) == 4 and all(v > 0 for v in ms)
    assert numbers["gui_to_rerun_ms_max"] == pytest.approx(max(ms), abs=0.05)
    assert min(ms) - 0.05 <= numbers["gui_to_rerun_ms_median"] <= max(ms) + 0.05
    assert numbers["log_clip_s"] > 0
    assert set(goals) <= set(numbers)
