"""Constant-velocity phase detection and force resampling on synthetic curves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ingest_helpers import drag_force

from gmvh_core.errors import GmvhError
from gmvh_core.ingest import PhaseRule, detect_phase, resample_force
from gmvh_core.recording import Force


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


def test_too_short_is_an_error() -> None:
    with pytest.raises(GmvhError, match="too short"):
        detect_phase(make(np.array([0.0, 0.05]), np.array([0.0, 1.0])), "f.csv")


def test_rule_is_configurable() -> None:
    t = np.arange(0, 4, 0.01)
    f = drag_force(t, 1.0, 3.0)
    early, _ = detect_phase(make(t, f), "f.csv", PhaseRule(level_frac=0.5))
    late, _ = detect_phase(make(t, f), "f.csv", PhaseRule(level_frac=0.95))
    assert early < late
    assert abs(early - 0.5) < 0.1 and abs(late - 0.95) < 0.1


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
