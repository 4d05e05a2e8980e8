"""Diagnostics of a tracking result, and its error against the truth backend.

`failed` is True when more than FAIL_LOST_FRACTION of the tracks are lost (ended inside the
view, not by drifting out of it) or the alive points cover less than FAIL_COVERAGE of the ROI
grid cells on average: then the tracks no longer describe the grain motion in the ROI.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gmvh_core.tracking.result import TrackResult

FAIL_LOST_FRACTION = 0.35  # share of tracks lost inside the view above which tracking failed
FAIL_COVERAGE = 0.5  # mean share of ROI grid cells holding a live point below which it failed
THRESHOLDS_PX = (1, 2, 4, 8)  # TAP-Vid position thresholds


def _after_start(result: TrackResult) -> np.ndarray:
    """[T, R, 1] True where a step comes after its row's start step."""
    t = np.arange(result.points.shape[1])[:, None]
    return (t > result.row_start_step[None, :])[..., None]


def alive_fraction(result: TrackResult) -> np.ndarray:
    """[T] share of seeded points alive at each step."""
    t = np.arange(result.points.shape[1])[:, None]
    seeded = (t >= result.row_start_step[None, :]).sum(axis=1) * result.points.shape[3]
    return result.visible.sum(axis=(1, 2)) / np.maximum(seeded, 1)


def lost_fraction(result: TrackResult, width: int, height: int) -> float:
    """Share of tracks that ended before the last step while inside the view."""
    vis = result.visible  # T R N
    t_n = vis.shape[0]
    last = t_n - 1 - np.argmax(vis[::-1], axis=0)  # [R, N] last alive step
    ended = vis.any(axis=0) & (last < t_n - 1)
    if not vis.any():
        return 1.0
    r_i, n_i = np.nonzero(ended)
    xy = result.points[:, last[r_i, n_i], r_i, n_i].T  # [K, 2] last positions
    moves = np.abs(np.diff(result.points, axis=1)).max(axis=0)  # T-1 R N per-step motion
    moves = moves[np.isfinite(moves)]
    step = float(np.median(moves)) if moves.size else 0.0
    margin = float(result.config.get("border_px", 2.0)) + 2 * step + 1
    near = (
        (xy[:, 0] < margin)
        | (xy[:, 1] < margin)
        | (xy[:, 0] > width - 1 - margin)
        | (xy[:, 1] > height - 1 - margin)
    )
    return float((~near).sum() / vis.any(axis=0).sum())


def _depth_across(result: TrackResult, t: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Live points at step t as (depth from the entry edge, position along it), and the ROI's
    depth and width along the edge."""
    x, y, w, h = (float(v) for v in result.roi)
    v = result.visible[t]
    px, py = result.points[0, t][v], result.points[1, t][v]
    edge = result.config.get("entry_edge", "right")
    if edge == "right":
        return x + w - px, py - y, w, h
    if edge == "left":
        return px - x, py - y, w, h
    if edge == "top":
        return py - y, px - x, h, w
    return y + h - py, px - x, h, w


def coverage(result: TrackResult) -> np.ndarray:
    """[T] share of the ROI grid cells (depth / m x width / n) that the seeded rows should
    reach (rows seeded so far x row spacing from the entry edge) holding a live point."""
    m = int(result.config.get("grid_rows", 11))
    n = result.points.shape[3]
    spacing = float(result.config.get("spacing_px", 0.0))
    steps = np.arange(result.points.shape[1])
    seeded = (steps[:, None] >= result.row_start_step[None, :]).sum(axis=1)
    out = np.zeros(steps.shape[0])
    for t in steps:
        depth, across, roi_depth, roi_across = _depth_across(result, int(t))
        cell = roi_depth / m
        band = min(roi_depth, seeded[t] * spacing) if spacing > 0 else roi_depth
        nb = max(1, int(np.ceil(band / cell - 1e-6)))
        hist, _, _ = np.histogram2d(
            depth, across, bins=(nb, n), range=[[0, nb * cell], [0, roi_across]]
        )
        out[t] = (hist > 0).mean()
    return out


def truth_errors(result: TrackResult, truth: TrackResult) -> dict[str, Any]:
    """TAP-Vid style position accuracy over points visible in the truth (after their query)."""
    ref = truth.visible & _after_start(truth)
    both = ref & result.visible
    err = np.linalg.norm(result.points - truth.points, axis=0)  # T R N
    n_ref = int(ref.sum())
    out: dict[str, Any] = {"truth_points": n_ref}
    out["tracked_share"] = float(both.sum() / max(n_ref, 1))
    out["median_error_px"] = float(np.median(err[both])) if both.any() else None
    for thr in THRESHOLDS_PX:
        out[f"within_{thr}px"] = float((both & (err < thr)).sum() / max(n_ref, 1))
    return out


def _past(value: float, limit: float) -> str:
    """`value` with the fewest decimals (2 at least) that tell it from `limit`: 0.497, not
    0.50, beside "< 0.5"."""
    for digits in range(2, 7):
        text = f"{value:.{digits}f}"
        if float(text) != limit:
            return text
    return f"{value:.6g}"


def diagnose(result: TrackResult, truth: TrackResult | None = None) -> dict[str, Any]:
    """Quality of one result; with `truth` (same query points) also the error against it."""
    width, height = result.config.get("image_size", [0, 0])
    if not width:
        width = int(np.nanmax(result.points[0], initial=0)) + 1
        height = int(np.nanmax(result.points[1], initial=0)) + 1
    alive = alive_fraction(result)
    cover = coverage(result)
    fb = result.fb_error[result.visible & _after_start(result)]
    lost = lost_fraction(result, int(width), int(height))
    reasons = []
    if lost > FAIL_LOST_FRACTION:
        reasons.append(f"lost_fraction {_past(lost, FAIL_LOST_FRACTION)} > {FAIL_LOST_FRACTION}")
    if cover.mean() < FAIL_COVERAGE:
        reasons.append(f"mean coverage {_past(cover.mean(), FAIL_COVERAGE)} < {FAIL_COVERAGE}")
    out: dict[str, Any] = {
        "alive_fraction": [round(float(a), 4) for a in alive],
        "mean_alive": float(alive.mean()),
        "median_fb_error_px": float(np.median(fb)) if fb.size else None,
        "lost_fraction": lost,
        "coverage": float(cover.mean()),
        "failed": bool(reasons),
        "fail_reasons": reasons,
        "thresholds": {"lost_fraction": FAIL_LOST_FRACTION, "coverage": FAIL_COVERAGE},
    }
    if truth is not None:
        out["truth"] = truth_errors(result, truth)
    return out
