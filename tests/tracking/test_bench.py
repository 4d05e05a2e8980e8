"""`gmvh bench track` on a given (tiny) data set: timings and the accuracy table."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from gmvh_core.tracking import bench


def test_bench_reports_timing_ratio_and_accuracy(data_root: Path) -> None:
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    args = p.parse_args(["--data", str(data_root), "--preset", "tiny"])
    numbers, goals = bench.run(args)
    assert numbers["clips"] == 2 and numbers["shape"] == "2x24x10x5"
    assert numbers["track_s_per_300_frames"] > 0 and numbers["ratio_to_decode"] > 0
    # decoding is timed over the frames tracking decodes: up to the last tracked one
    from gmvh_core.recording import load_dataset
    from gmvh_core.tracking.config import preset
    from gmvh_core.tracking.core import track_clip

    clips = load_dataset(data_root).clips
    last = [int(track_clip(c, preset("tiny")).frame_index[-1]) + 1 for c in clips]
    assert numbers["frames_decoded_per_clip"] == sum(last) / len(last)
    assert numbers["frames_decoded_per_clip"] < numbers["frames_per_clip"]
    acc = numbers["accuracy"]["disks"]
    assert acc["clips"] == 2 and acc["median_error_px"] < 1.0
    assert numbers["disks.median_error_px"] == acc["median_error_px"]
    assert "ratio_to_decode" in goals


def test_a_processs_first_tracking_is_reported_apart_not_as_a_clips(
    data_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One-time costs (compiled code loaded, OpenCV started) would raise the first clip's ratio:
    they are timed on an untimed-for-the-ratio first run and said as startup_s. The bench's
    clock is a fake one, so that the machine's load cannot move the numbers (a loaded
    machine's first tracking read 9.5 s against the real 0.5 s sleep this test gave)."""
    calls: list[float] = []
    real = bench.track_clip
    clock = [0.0]

    def tick() -> float:
        clock[0] += 1e-4  # (every reading moves on a little: no 0-second decode)
        return clock[0]

    def slow_first(*a: object, **k: object) -> object:
        clock[0] += 0.25 + (1.0 if not calls else 0.0)  # (each tracking 0.25 s; the first 1 s
        calls.append(0.0)  # more)
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(bench, "time", SimpleNamespace(perf_counter=tick,
                                                       process_time=time.process_time))  # fmt: skip
    monkeypatch.setattr(bench, "track_clip", slow_first)
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    numbers, _ = bench.run(p.parse_args(["--data", str(data_root), "--preset", "tiny"]))
    assert len(calls) == 3  # the first run, then each of the 2 clips
    assert numbers["startup_s"] == pytest.approx(1.0, abs=0.01)
    per_clip = numbers["track_s_per_300_frames"] * numbers["frames_decoded_per_clip"] / 300
    assert per_clip == pytest.approx(0.25, abs=0.01)
