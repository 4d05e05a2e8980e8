"""The `lk` backend: OpenCV pyramidal Lucas-Kanade over all live points at once.

Each step tracks every live point forward (t-1 -> t) and back (t -> t-1) in two vectorized
calls (OpenCV 5's Python binding takes no prebuilt pyramids, so each call builds its own).
A point is lost when LK reports failure or its forward-backward error exceeds
`fb_threshold_px`; it left the view when it comes within `border_px` of the image border.
A lost point stays lost (NaN) for the rest of the clip.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from gmvh_core.tracking.backend import BackendOutput, Progress, inside_image
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.grid import QueryPlan


def _flow(a, b, p0: np.ndarray, config: TrackConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.lk_iters, 0.01)
    p1, st, err = cv2.calcOpticalFlowPyrLK(
        a,
        b,
        p0.reshape(-1, 1, 2),
        None,
        winSize=(config.win_size, config.win_size),
        maxLevel=config.levels,
        criteria=crit,
    )
    return p1.reshape(-1, 2), st.reshape(-1).astype(bool), err.reshape(-1)


def track_lk(
    frames: Iterable[np.ndarray],
    plan: QueryPlan,
    config: TrackConfig,
    progress: Progress | None = None,
) -> BackendOutput:
    """Track the plan's points through gray frames (H x W uint8, one per step, read once)."""
    t_n = plan.n_steps
    r_n, n_n = plan.query_xy.shape[:2]
    out = BackendOutput.empty(t_n, r_n, n_n)
    xy = np.full((r_n, n_n, 2), np.nan, dtype=np.float32)  # current positions
    alive = np.zeros((r_n, n_n), dtype=bool)
    prev = np.zeros((1, 1), dtype=np.uint8)
    for t, frame in enumerate(frames):
        h, w = frame.shape[:2]
        if t == 0:
            prev = frame
        else:
            cur = frame
            if alive.any():
                p0 = xy[alive]
                p1, st, err = _flow(prev, cur, p0, config)
                pb, stb, _ = _flow(cur, prev, p1, config)
                fb = np.linalg.norm(pb - p0, axis=1)
                ok = st & stb & (fb <= config.fb_threshold_px)
                ok &= inside_image(p1, w, h, config.border_px)
                idx = np.argwhere(alive)
                live = idx[ok]
                out.fb_error[t, live[:, 0], live[:, 1]] = fb[ok]
                out.app_error[t, live[:, 0], live[:, 1]] = np.clip(err[ok] / 255.0, 0, 1)
                xy[idx[:, 0], idx[:, 1]] = np.where(ok[:, None], p1, np.nan)
                alive[idx[:, 0], idx[:, 1]] = ok
            prev = cur
        new = plan.row_start_step == t
        if new.any():
            xy[new] = plan.query_xy[new]
            alive[new] = True
            out.fb_error[t, new] = 0.0
            out.app_error[t, new] = 0.0
        out.points[:, t] = np.moveaxis(np.where(alive[..., None], xy, np.nan), -1, 0)
        out.visible[t] = alive
        if progress is not None:
            progress((t + 1) / t_n)
    return out
