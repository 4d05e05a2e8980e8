"""Detect the constant-velocity phase of a drag from its force and resample force on a grid.

The rule (documented in docs/INGEST.md):
1. Resample the resultant force on a uniform grid and smooth it with a centred moving average
   of `smooth_s` seconds.
2. Baselines: `b0` the median of the first `edge_frac` of the record (before contact), `b1` the
   median of the last `edge_frac` (after the stop).
3. Active level `L`: the median of the smoothed force over the samples above the midpoint
   between `min(b0, b1)` and the smoothed maximum (the drag, whatever its length).
4. The phase starts at the first sample where the smoothed force reaches
   `b0 + level_frac * (L - b0)` (the start-up ramp is over) and ends at the last sample where
   it is still above `b1 + level_frac * (L - b1)` (before the drop at the stop).
5. The rise `L - max(b0, b1)` must exceed `min_contrast` times the noise of the smoothed force
   (1.4826 x the median absolute raw-minus-smoothed residual, over sqrt(window)), else there is
   no drag to see and a GmvhError asks for `--phase-start-s/--phase-end-s`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.recording import Force


@dataclass(frozen=True)
class PhaseRule:
    """Parameters of the constant-velocity phase detector."""

    smooth_s: float = 0.25  # width of the moving-average smoothing window (s)
    edge_frac: float = 0.05  # share of the record at each end that gives the baselines
    level_frac: float = 0.9  # share of the rise from baseline to level that ends the ramp
    min_contrast: float = 8.0  # least rise of the level over the baselines, in noise units
    rate_hz: float = 100.0  # rate of the uniform grid the rule runs on


def uniform_grid(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    """Times `t0, t0 + 1/rate, ...` up to `t1` (inclusive within a micro-second): [n]."""
    n = int(np.floor((t1 - t0) * rate_hz + 1e-6)) + 1
    return t0 + np.arange(n) / rate_hz


def resample_force(force: Force, t: np.ndarray) -> Force:
    """Force on the times `t` (inside its span): box-averaged over 1/rate when it is denser."""
    fx, fy = force.fx_n, force.fy_n
    if len(t) > 1:
        step = float(np.median(np.diff(t)))
        width = int(round(step / float(np.median(np.diff(force.t_s)))))
        if width >= 2:  # anti-alias: average the samples that fall in one output step
            fx, fy = _moving_average(fx, width), _moving_average(fy, width)
    return Force(
        t_s=t.astype(np.float64),
        fx_n=np.interp(t, force.t_s, fx),
        fy_n=np.interp(t, force.t_s, fy),
    )


def _moving_average(x: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average with the ends averaged over the samples that exist: [len(x)]."""
    kernel = np.ones(width)
    num = np.convolve(x, kernel, mode="same")
    den = np.convolve(np.ones_like(x), kernel, mode="same")
    return np.asarray(num / den)


def detect_phase(
    force: Force, where: Path | str, rule: PhaseRule | None = None
) -> tuple[float, float]:
    """Start and end time (s) of the constant-velocity phase of a drag (rule in module doc)."""
    rule = rule or PhaseRule()
    t = uniform_grid(float(force.t_s[0]), float(force.t_s[-1]), rule.rate_hz)
    if len(t) < 20:
        raise GmvhError(where, f"force record of {t[-1] - t[0]:.3f} s is too short to find a phase")
    f = resample_force(force, t).resultant
    s = _moving_average(f, max(1, int(round(rule.smooth_s * rule.rate_hz))))
    m = max(2, int(round(rule.edge_frac * len(s))))
    b0, b1 = float(np.median(s[:m])), float(np.median(s[-m:]))
    mid = 0.5 * (min(b0, b1) + float(s.max()))
    level = float(np.median(s[s >= mid]))
    window = max(1, int(round(rule.smooth_s * rule.rate_hz)))
    noise = 1.4826 * float(np.median(np.abs(f - s))) / np.sqrt(window)  # of the smoothed force
    rise = level - max(b0, b1)
    if not rise > rule.min_contrast * noise:
        raise GmvhError(
            where,
            "cannot detect the constant-velocity phase (no clear rise and drop of the force); "
            "give --phase-start-s and --phase-end-s",
        )
    above_start = np.flatnonzero(s >= b0 + rule.level_frac * (level - b0))
    above_end = np.flatnonzero(s >= b1 + rule.level_frac * (level - b1))
    start, end = float(t[above_start[0]]), float(t[above_end[-1]])
    if not end > start:
        raise GmvhError(where, "detected phase is empty; give --phase-start-s and --phase-end-s")
    return start, end
