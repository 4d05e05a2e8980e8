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


def test_bench_workbench_keeps_out_of_a_folder_of_other_files(tmp_path: Path) -> None:
    """`--workdir` of a user's finished study: its run was overwritten and the benchmark's
    clips mixed into its data set (found by a walkthrough). Now refused before any work."""
    from gmvh_core.errors import GmvhError

    study = tmp_path / "study"
    (study / "run").mkdir(parents=True)
    (study / "run" / "config.json").write_text("{}")
    args = argparse.Namespace(source="demo", repeats=1, changes=1, workdir=study)
    with pytest.raises(GmvhError, match="holds other files \\(run\\) and no bench_workbench.json"):
        bench.run(args)
    assert sorted(p.name for p in study.rglob("*")) == ["config.json", "run"]
    own = tmp_path / "own"
    bench.keep_workdir(own)  # a new folder: made and marked as the benchmark's own
    (own / "clip.rrd").write_bytes(b"x")  # (what a run leaves there)
    bench.keep_workdir(own)  # taken again
    assert sorted(p.name for p in own.iterdir()) == ["bench_workbench.json", "clip.rrd"]
