"""Constant-velocity phase detection and force resampling on synthetic curves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ingest_helpers import drag_force

from gmvh_core.errors import GmvhError
from gmvh_core.ingest import PhaseRule, detect_phase, read_columns_csv, resample_force
from gmvh_core.recording import Force

DATA = Path(__file__).parent / "data"  # force.csv of simulated clips and their true phase


def make(t: np.ndarray, f: np.ndarray) -> Force:
    return Force(t_s=t, fx_n=f, fy_n=np.zeros_like(f))


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.2, 1.0),  # pre-contact idle (s)
    st.floats(0.2, 0.8),  # ramp duration (s)
    st.floats(2.0, 8.0),  # plateau duration (s)
    st.floats(0.5, 20.0),  # plateau level (N)
    st.floats(0.0, 0.1),  # noise relative to level
    st.integers(0, 2**31 - 1),
)
def test_detects_known_phase(
    idle: float, ramp: float, plateau: float, level: float, noise: float, seed: int
) -> None:
    t = np.arange(0, idle + ramp + plateau + 1.0, 0.002)
    f = np.clip((t - idle) / ramp, 0, 1) * level
    stop = idle + ramp + plateau
    f = f * np.clip((stop + 0.1 - t) / 0.1, 0, 1) + 0.3  # sensor offset
    f = f + noise * level * np.random.default_rng(seed).standard_normal(len(t))
    start, end = detect_phase(make(t, f), "f.csv")
    # the phase begins at the end of the ramp and ends at the stop (within the smoothing window)
    assert idle + ramp - 0.2 <= start <= idle + ramp + 0.2
    assert stop - 0.2 <= end <= stop + 0.1
    assert end - start > 0.8 * plateau


def test_detects_phase_with_fluctuating_plateau() -> None:
    """Stick-slip fluctuations of +-30% do not cut the phase short."""
    t = np.arange(0, 6, 0.01)
    f = drag_force(t, 0.5, 5.0, level=3.0) * (1 + 0.3 * np.sin(2 * np.pi * 1.3 * t))
    start, end = detect_phase(make(t, f), "f.csv")
    assert 0.3 <= start <= 0.9
    assert 4.6 <= end <= 5.1


@pytest.mark.parametrize(
    "f",
    [
        np.full(600, 2.0),  # constant: no drag
        np.random.default_rng(0).standard_normal(600) * 0.1 + 1.0,  # noise only
    ],
)
def test_no_drag_is_an_error(f: np.ndarray) -> None:
    t = np.arange(len(f)) * 0.01
    with pytest.raises(GmvhError, match="give --phase-start-s and --phase-end-s"):
        detect_phase(make(t, f), "f.csv")


def test_a_rise_longer_than_the_phase_after_it_is_refused(tmp_path: Path) -> None:
    """A simulated tiny-preset millet clip's force (1.33 s, true phase 0.20..1.30 s, a force
    that fluctuates by half its level): whole, its phase is found (0.204 s on); cut at 1.30 s
    (its video's last frame), the fit put a rise over 0.00..1.18 s and a phase of 0.11 s after
    it, which ingest took. Now refused, asking for the phase. (tiny_millet_force.csv: millet
    c002 of `gmvh simulate --preset tiny --clips 6 --material millet glass_beads coffee_bean`.)"""
    force = read_columns_csv(DATA / "tiny_millet_force.csv")
    start, end = detect_phase(force, "f.csv")
    assert start == pytest.approx(0.204, abs=0.01) and end == pytest.approx(1.324, abs=0.01)
    keep = force.t_s <= 1.3
    cut = Force(t_s=force.t_s[keep], fx_n=force.fx_n[keep], fy_n=force.fy_n[keep])
    with pytest.raises(
        GmvhError,
        match=r"fcut.csv: cannot detect the constant-velocity phase "
        r"\(the rise the fit found, 0.00\d..1.18\d s, is longer than the phase "
        r"after it, 1.18\d..1.29\d s: .*give --phase-start-s and --phase-end-s",
    ):
        detect_phase(cut, "fcut.csv")  # fmt: skip


def test_too_short_is_an_error() -> None:
    with pytest.raises(GmvhError, match="too short"):
        detect_phase(make(np.array([0.0, 0.05]), np.array([0.0, 1.0])), "f.csv")


def test_rule_is_configurable() -> None:
    """A ramp longer than `max_ramp_s` (1 s) is cut short; a larger one finds its knee."""
    t = np.arange(0, 8, 0.01)
    f = drag_force(t, 3.0, 7.0)
    short, _ = detect_phase(make(t, f), "f.csv")
    start, _ = detect_phase(make(t, f), "f.csv", PhaseRule(max_ramp_s=3.0))
    assert short < 1.5
    assert abs(start - 3.0) < 0.05


def heap(t: np.ndarray, t_on: float, ramp: float, level: float, growth: float) -> np.ndarray:
    """The 2-D simulator's shape: a ramp from `t_on`, then a force that keeps rising."""
    r = np.clip((t - t_on) / ramp, 0.0, 1.0) * level
    return r + growth * np.maximum(t - t_on - ramp, 0.0)


@pytest.mark.parametrize("t_on", [0.0, 1.0])  # the record starts at the drag, or before it
@pytest.mark.parametrize("noise", [0.0, 0.05, 0.2])
def test_rising_force_runs_to_the_end(t_on: float, noise: float) -> None:
    """A force still rising at the end of the record: the phase runs to its end."""
    rng = np.random.default_rng(7)
    t = np.arange(0, t_on + 5, 1 / 120)
    f = heap(t, t_on, 0.5, 2.0, 0.6)  # 2 N at the knee, 4.7 N at the end
    fx = f + 0.3 + noise * 2.0 * rng.standard_normal(len(t))  # untared sensor offset
    fy = -0.2 + noise * 2.0 * rng.standard_normal(len(t))
    start, end = detect_phase(Force(t_s=t, fx_n=fx, fy_n=fy), "f.csv")
    assert abs(start - (t_on + 0.5)) < 0.15
    assert end == pytest.approx(t[-1], abs=0.01)


def test_rising_force_then_stop() -> None:
    """A heap that grows until the probe stops: the phase ends at the stop."""
    t = np.arange(0, 8, 0.01)
    f = heap(t, 1.0, 0.5, 2.0, 0.6) * np.clip((6.1 - t) / 0.1, 0, 1) + 0.1
    start, end = detect_phase(make(t, f), "f.csv")
    assert abs(start - 1.5) < 0.05 and abs(end - 6.0) < 0.05


def test_stick_slip_peak_near_the_end_is_not_a_stop() -> None:
    """A tail at the drag's typical level after a high peak is no stop."""
    t = np.arange(0, 6, 0.01)
    f = drag_force(t, 0.5, 10.0) + 4.0 * np.exp(-(((t - 5.0) / 0.1) ** 2))
    _, end = detect_phase(make(t, f), "f.csv")
    assert end == pytest.approx(t[-1])


def sim_records() -> list[tuple[str, dict]]:
    truth = json.loads((DATA / "sim_truth.json").read_text())
    return sorted(truth.items())


@pytest.mark.parametrize("name, truth", sim_records(), ids=[n for n, _ in sim_records()])
@pytest.mark.parametrize("noise", [0.0, 0.2])
def test_simulated_clips(name: str, truth: dict, noise: float) -> None:
    """Force of simulated clips (2-D, the heap keeps growing): compare with their meta.json.

    The simulator's drag starts at t = 0 with a 0.5 s speed ramp and runs past the last frame.
    """
    force = read_columns_csv(DATA / name)
    rng = np.random.default_rng(1)
    scale = noise * float(np.median(force.resultant))
    fx = force.fx_n + scale * rng.standard_normal(len(force.t_s))
    start, end = detect_phase(Force(t_s=force.t_s, fx_n=fx, fy_n=force.fy_n), name)
    assert abs(start - truth["phase_start_s"]) < 0.3
    assert 0 <= end - truth["phase_end_s"] < 1.5 / 30  # the record runs one frame longer


def test_resample_averages_dense_force() -> None:
    """1 kHz noise averaged over each 10 ms output step: the noise drops about sqrt(10)x."""
    rng = np.random.default_rng(3)
    t = np.arange(0, 5, 0.001)
    f = 2.0 + rng.standard_normal(len(t))
    grid = np.arange(0.5, 4.5, 0.01)
    out = resample_force(Force(t_s=t, fx_n=f, fy_n=0.5 * f), grid)
    np.testing.assert_array_equal(out.t_s, grid)
    assert abs(out.fx_n.mean() - 2.0) < 0.05
    assert 0.2 < out.fx_n.std() < 0.45
    np.testing.assert_allclose(out.fy_n, 0.5 * out.fx_n)


def test_resample_interpolates_sparse_force() -> None:
    t = np.array([0.0, 1.0, 2.0])
    out = resample_force(make(t, np.array([0.0, 10.0, 0.0])), np.array([0.25, 1.5]))
    np.testing.assert_allclose(out.fx_n, [2.5, 5.0])


@pytest.mark.parametrize(("length", "rest"), [(60.0, 0.5), (120.0, 1.0), (90.0, 0.3)])
def test_a_short_rest_in_a_long_record(length: float, rest: float) -> None:
    """A 0.5 s rest at each end of a 60 s record lay inside the first and last 5% that gave
    the baseline, which then read as the drag ("no clear rise")."""
    t = np.arange(0, length, 0.01)
    ramp, stop = rest + 0.4, length - rest
    f = np.clip((t - rest) / 0.4, 0, 1) * np.clip((stop - t) / 0.1, 0, 1) * 4.0 + 0.2
    f = f + 0.05 * np.random.default_rng(1).standard_normal(len(t))
    start, end = detect_phase(make(t, f), "f.csv")
    assert ramp - 0.2 <= start <= ramp + 0.2
    assert stop - 0.3 <= end <= stop + 0.05


def test_the_grid_of_a_clock_of_unix_seconds_keeps_its_last_sample() -> None:
    """Times near 1.7e9 s carry a float error of 2e-7 s, more than the grid's micro-second
    allowance: a record on a Unix clock lost its last sample (in 321 of these 3573 spans)."""
    from gmvh_core.ingest.phase import uniform_grid

    for n in range(2, 400):
        for fps in (30.0, 29.97, 60.0):
            for epoch in (1766494800.0, 1766494800.2, 1.7e9 + 0.123):
                span = (n - 1) / fps
                want = len(uniform_grid(0.0, span, 100.0))
                assert len(uniform_grid(epoch, epoch + span, 100.0)) == want, (n, fps, epoch)
