"""The `truth` backend: true tracks of the plan's query points from a synthetic clip's truth.

Each query point is attached to the grain whose outline contains it at the query frame; its
grain-local offset (u, v) is stored and the material point is followed as the grain moves and
rotates: `grain_xy[f, g] + R(grain_angle[f, g]) @ (u, v)` (docs/FORMAT.md). Not the grain
centre: snapping to centres would leak grain size into the first frame. A point on no grain, or
on the probe, is not visible for its whole track; a point is visible while its grain is visible,
it is inside the image and not covered by the probe.
"""

from __future__ import annotations

import numpy as np

from gmvh_core.tracking.backend import BackendOutput, Progress, inside_image
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.grid import QueryPlan


def _rot(angle: np.ndarray) -> np.ndarray:
    """[..., 2, 2] rotation matrices R(a) = [[cos, -sin], [sin, cos]]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _in_polygons(local: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd test of points local [K, 2] against their own polygons poly [K, V, 2]: [K]."""
    a, b = poly, np.roll(poly, -1, axis=1)  # [K, V, 2] edges a -> b
    px, py = local[:, None, 0], local[:, None, 1]
    crosses = (a[..., 1] > py) != (b[..., 1] > py)
    dy = np.where(b[..., 1] == a[..., 1], 1e-12, b[..., 1] - a[..., 1])
    x_at = a[..., 0] + (py - a[..., 1]) * (b[..., 0] - a[..., 0]) / dy
    return (crosses & (px < x_at)).sum(axis=1) % 2 == 1


def _in_probe(xy: np.ndarray, box: np.ndarray) -> np.ndarray:
    """xy [..., 2] inside probe box [..., 4] (x0, y0, x1, y1)."""
    return (
        (xy[..., 0] >= box[..., 0])
        & (xy[..., 0] <= box[..., 2])
        & (xy[..., 1] >= box[..., 1])
        & (xy[..., 1] <= box[..., 3])
    )


def attach(
    truth: dict[str, np.ndarray], frame: int, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Grain under each point xy [K, 2] at `frame` and its grain-local offset: g [K] (-1: none),
    uv [K, 2]."""
    c = truth["grain_xy"][frame].astype(np.float64)  # [G, 2]
    ang = truth["grain_angle"][frame].astype(np.float64)  # [G]
    rad = truth["grain_radius_px"].astype(np.float64)  # [G]
    vis = truth["grain_visible"][frame]
    d = np.linalg.norm(xy[:, None, :] - c[None], axis=-1)  # [K, G]
    d = np.where((d <= rad[None] + 0.5) & vis[None], d, np.inf)
    g = np.full(xy.shape[0], -1, dtype=np.int64)
    uv = np.zeros((xy.shape[0], 2))
    order = np.argsort(d, axis=1)[:, :4]  # at most a few grains can contain a point
    for j in range(order.shape[1]):
        cand = order[:, j]
        todo = (g < 0) & np.isfinite(d[np.arange(len(cand)), cand])
        if not todo.any():
            continue
        rel = xy[todo] - c[cand[todo]]
        local = np.einsum("kji,kj->ki", _rot(ang[cand[todo]]), rel)  # R(a)^T @ rel
        hit = _in_polygons(local, truth["grain_vertices"][cand[todo]].astype(np.float64))
        idx = np.flatnonzero(todo)[hit]
        g[idx], uv[idx] = cand[todo][hit], local[hit]
    on_probe = _in_probe(xy, truth["probe_box_px"][frame])
    g[on_probe] = -1
    return g, uv


def track_truth(
    truth: dict[str, np.ndarray],
    plan: QueryPlan,
    config: TrackConfig,
    size: tuple[int, int],
    progress: Progress | None = None,
) -> BackendOutput:
    """True tracks of the plan's points; size = (width, height) of the video."""
    t_n, (r_n, n_n) = plan.n_steps, plan.query_xy.shape[:2]
    out = BackendOutput.empty(t_n, r_n, n_n)
    frames = plan.frame_index
    for r in range(r_n):
        s = int(plan.row_start_step[r])
        g, uv = attach(truth, int(frames[s]), plan.query_xy[r].astype(np.float64))
        ok = g >= 0
        if not ok.any():
            continue
        f = frames[s:]  # [T']
        c = truth["grain_xy"][f][:, g[ok]].astype(np.float64)  # [T', K, 2]
        rot = _rot(truth["grain_angle"][f][:, g[ok]].astype(np.float64))  # [T', K, 2, 2]
        xy = c + np.einsum("tkij,kj->tki", rot, uv[ok])
        vis = truth["grain_visible"][f][:, g[ok]] & inside_image(xy, *size, config.border_px)
        vis &= ~_in_probe(xy, truth["probe_box_px"][f][:, None, :])
        vis = np.logical_and.accumulate(vis, axis=0)  # a track ends once its point is hidden
        cols = np.flatnonzero(ok)
        xy = np.where(vis[..., None], xy, np.nan)
        out.points[:, s:, r, cols] = np.moveaxis(xy, -1, 0)
        out.visible[s:, r, cols] = vis
        out.fb_error[s:, r, cols] = np.where(vis, 0.0, np.nan)
        out.app_error[s:, r, cols] = np.where(vis, 0.0, np.nan)
        if progress is not None:
            progress((r + 1) / r_n)
    return out
