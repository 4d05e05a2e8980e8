"""Detect the constant-velocity phase of a drag from its force and resample force on a grid.

The rule (documented in docs/INGEST.md) works for a force that plateaus along the drag (real
3-D drags) and for one that keeps rising (the 2-D simulator's heap in front of the probe):
1. Resample the resultant force on a uniform grid and smooth it with a centred moving average
   of `smooth_s` seconds; its noise is 1.4826 x the median absolute raw-minus-smoothed
   residual, over sqrt(window).
2. Rough span: `lo` the lowest of the medians of the first and last `edge_frac` of the
   record and of its first and last `edge_s` seconds (a short rest in a long record), `L` the
   median of the smoothed force above the midpoint between `lo` and its maximum; the
   span runs from the first to the last sample at half way from `lo` to `L`. `L - lo` must
   exceed `min_contrast` noise units, else a GmvhError asks for the phase.
3. Start: a continuous three-piece line (flat baseline, ramp, drag of any slope) is fitted by
   least squares around the first half-way crossing (breakpoints on a `step_s` grid, the ramp
   at most `max_ramp_s` on either side of the crossing). The phase starts at the knee where the
   ramp meets the drag: the force has left the baseline and its rise rate has settled.
4. End: the same fit on the time-reversed record around the last crossing (flat tail, fall,
   drag). The fall is the stop only when the tail stays at most `drop_frac` of the way from the
   baseline to the drag level (the median force between the two knees), more than
   `min_contrast` noise units below the force at the fall's knee, and the record goes on
   for at least `min_tail_s` after the fall begins; the phase then ends where the force was
   last `end_frac` (80%) of the way up from the tail to the drag level. Otherwise the drag
   runs to the end of the record, and so does the phase.
5. A rise (baseline to knee) longer than the phase after it is no drag's start: a record of
   fluctuations with no clear rise is refused, asking for the phase.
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

    smooth_s: float = 0.1  # width of the moving-average smoothing window (s)
    edge_frac: float = 0.05  # share of the record at each end that gives the rough baseline
    edge_s: float = 0.25  # and the time at each end (a 0.5 s rest in a 60 s record)
    min_contrast: float = 8.0  # least rise of the drag level over the baseline, in noise units
    rise_frac: float = 0.1  # share of the rise from baseline to drag level that anchors the ramp
    step_s: float = 0.02  # grid of the breakpoints of the piecewise-linear fit (s)
    max_ramp_s: float = 1.0  # longest ramp (or fall) on either side of its half-way crossing
    fit_s: float = 2.0  # drag searched and fitted beyond the longest ramp (s)
    drop_frac: float = 0.5  # a tail below this share of the drag level over baseline: a stop
    end_frac: float = 0.8  # a stop's phase ends where the force last is this far up to the drag
    min_tail_s: float = 0.2  # least time from the drag's end to the end of record for a stop
    rate_hz: float = 100.0  # rate of the uniform grid the rule runs on


@dataclass(frozen=True)
class _Knee:
    """A fitted flat - ramp - drag line: level `base` until `t_on`, knee at `t_knee`."""

    t_on: float  # end of the flat part (s)
    t_knee: float  # where the ramp meets the drag (s)
    base: float  # level of the flat part (N)
    at_knee: float  # fitted level at the knee (N)


def uniform_grid(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    """Times `t0, t0 + 1/rate, ...` up to `t1` (inclusive within a micro-second, and within
    the float error of times as large as t0 and t1: a clock of Unix seconds, 1.7e9, lost its
    last sample): [n]."""
    slack = 1e-6 + 8 * np.finfo(np.float64).eps * max(abs(t0), abs(t1)) * rate_hz
    n = int(np.floor((t1 - t0) * rate_hz + slack)) + 1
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


def fit_knee(t: np.ndarray, y: np.ndarray, on: np.ndarray, knee: np.ndarray) -> _Knee:
    """Least-squares line `c0 + c1 (t - t_on)+ + c2 (t - t_knee)+` over candidate breakpoints.

    t, y: [n] samples; on: [A] and knee: [K] candidate times; pairs with knee <= on are skipped.
    """
    t0 = float(t[0])
    x, a, k = t - t0, on - t0, knee - t0
    h1 = np.maximum(x[None, :] - a[:, None], 0.0)  # A n
    h2 = np.maximum(x[None, :] - k[:, None], 0.0)  # K n
    shape = (len(a), len(k))
    g = np.zeros((*shape, 3, 3))  # A K 3 3: normal equations
    g[..., 0, 0] = len(x)
    g[..., 0, 1] = g[..., 1, 0] = h1.sum(1)[:, None]
    g[..., 0, 2] = g[..., 2, 0] = h2.sum(1)[None, :]
    g[..., 1, 1] = (h1 * h1).sum(1)[:, None]
    g[..., 2, 2] = (h2 * h2).sum(1)[None, :]
    g[..., 1, 2] = g[..., 2, 1] = h1 @ h2.T
    rhs = np.stack(np.broadcast_arrays(y.sum(), (h1 @ y)[:, None], (h2 @ y)[None, :]), -1)
    ridge = 1e-9 * np.trace(g, axis1=-2, axis2=-1)[..., None, None] * np.eye(3)
    beta = np.linalg.solve(g + ridge, rhs[..., None])[..., 0]  # A K 3
    sse = float(y @ y) - (beta * rhs).sum(-1)
    sse[k[None, :] <= a[:, None]] = np.inf
    i, j = np.unravel_index(int(np.argmin(sse)), shape)
    c0, c1, _ = beta[i, j]
    return _Knee(
        t_on=float(on[i]),
        t_knee=float(knee[j]),
        base=float(c0),
        at_knee=float(c0 + c1 * (k[j] - a[i])),
    )


def _candidates(t: np.ndarray, lo: float, hi: float, step: float) -> np.ndarray:
    """Grid times in [lo, hi] (clipped to the record) every `step` s, at least one: [C]."""
    lo, hi = max(lo, float(t[0])), min(hi, float(t[-1]))
    return np.arange(lo, hi + 1e-9, step) if hi > lo else np.array([lo])


def _start_knee(t: np.ndarray, s: np.ndarray, i_up: int, i_down: int, rule: PhaseRule) -> _Knee:
    """Flat - ramp - drag fit around the first half-way crossing `t[i_up]`."""
    tu, td = float(t[i_up]), float(t[i_down])
    on = _candidates(t, tu - rule.max_ramp_s, tu, rule.step_s)
    knee = _candidates(t, tu, min(tu + rule.max_ramp_s, td), rule.step_s)
    use = (t >= on[0] - rule.max_ramp_s) & (t <= min(knee[-1] + rule.fit_s, td))
    return fit_knee(t[use], s[use], on, knee)


def _end_knee(t: np.ndarray, s: np.ndarray, i_up: int, i_down: int, rule: PhaseRule) -> _Knee:
    """The same fit on the time-reversed record around the last half-way crossing."""
    tr = float(t[-1]) - t[::-1]  # time before the end of the record, increasing
    n = len(t) - 1
    fit = _start_knee(tr, s[::-1], n - i_down, n - i_up, rule)
    end = float(t[-1])
    return _Knee(end - fit.t_on, end - fit.t_knee, fit.base, fit.at_knee)


def _no_phase(where: Path | str, why: str) -> GmvhError:
    return GmvhError(
        where,
        f"cannot detect the constant-velocity phase ({why}); "
        "give --phase-start-s and --phase-end-s",
    )


def detect_phase(
    force: Force, where: Path | str, rule: PhaseRule | None = None
) -> tuple[float, float]:
    """Start and end time (s) of the constant-velocity phase of a drag (rule in module doc)."""
    rule = rule or PhaseRule()
    t = uniform_grid(float(force.t_s[0]), float(force.t_s[-1]), rule.rate_hz)
    if len(t) < 20:
        raise GmvhError(where, f"force record of {t[-1] - t[0]:.3f} s is too short to find a phase")
    f = resample_force(force, t).resultant
    window = max(1, int(round(rule.smooth_s * rule.rate_hz)))
    s = _moving_average(f, window)
    noise = 1.4826 * float(np.median(np.abs(f - s))) / np.sqrt(window)  # of the smoothed force
    lo = min(
        min(float(np.median(s[:m])), float(np.median(s[-m:])))
        for m in (max(2, round(rule.edge_frac * len(s))), max(2, round(rule.edge_s * rule.rate_hz)))
    )
    level = float(np.median(s[s >= 0.5 * (lo + float(s.max()))]))
    if not level - lo > rule.min_contrast * noise:
        share = f"{rule.edge_frac:.0%}"
        raise _no_phase(where, f"no clear rise of the force above its baseline (read from the "
                        f"first and last {share} and {rule.edge_s:g} s of the record: a record "
                        "with no rest at either end reads as all drag)")  # fmt: skip
    half = np.flatnonzero(s >= 0.5 * (lo + level))
    i_up, i_down = int(half[0]), int(half[-1])
    rise = max(rule.rise_frac * (level - lo), 4.0 * noise)  # above the baseline's noise
    i_rise = int(np.flatnonzero(s >= lo + rise)[0])
    first = _start_knee(t, s, i_rise, i_down, rule)
    last = _end_knee(t, s, i_up, i_down, rule)
    body = s[(t >= first.t_knee) & (t <= last.t_knee)]
    drag = float(np.median(body)) if len(body) else level  # the typical drag level
    stop = (
        last.base <= first.base + rule.drop_frac * (drag - first.base)
        and last.at_knee - last.base > rule.min_contrast * noise
        and float(t[-1]) - last.t_knee >= rule.min_tail_s
    )
    start, end = first.t_knee, float(t[-1])
    if stop:  # the last sample still near the drag level, before the fall
        end = float(t[np.flatnonzero(s >= last.base + rule.end_frac * (drag - last.base))[-1]])
    if not end > start:
        raise _no_phase(where, f"detected phase {start:.3f}..{end:.3f} s is empty")
    if first.t_knee - first.t_on > end - start:  # (a record of fluctuations with no clear
        # rise: a 1.3 s simulated clip cut at its last frame was given a 0.11 s phase)
        raise _no_phase(where, f"the rise the fit found, {first.t_on:.3f}..{first.t_knee:.3f} "
                        f"s, is longer than the phase after it, {start:.3f}..{end:.3f} s: "
                        "no clear rise from a resting baseline to the drag")  # fmt: skip
    return start, end
