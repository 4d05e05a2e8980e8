"""The `lk` backend: OpenCV pyramidal Lucas-Kanade over all live points at once.

Each step tracks every live point forward (t-1 -> t) and back (t -> t-1) in two vectorized
calls (OpenCV 5's Python binding takes no prebuilt pyramids, so each call builds its own).
A point is lost when LK reports failure or its forward-backward error exceeds
`fb_threshold_px`; it left the view when it comes within `border_px` of the image border.
A lost point stays lost (NaN) for the rest of the clip. With `refine_iters` > 0 every live
point is then re-aligned against its patch at seeding (`gmvh_core.tracking.refine`), which
stops the frame-to-frame drift and follows the grain's rotation.

While a clip is tracked OpenCV's thread pool gets the process's cores less one, which the
decoding thread takes (`parallel.cpu_share`: a worker of `gmvh track --workers N` has its share
of the cores), and at least one thread; the caller's count is put back after. On 2 cores its
default pool (2 threads) split a step's few hundred points over both without making the step
faster, at a fifth more CPU time, which N workers pay in throughput. Each point is tracked
alone: the points come out the same on any number of threads.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from gmvh_core.parallel import cpu_share
from gmvh_core.tracking.backend import BackendOutput, Progress, inside_image
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.grid import QueryPlan
from gmvh_core.tracking.refine import Refiner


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


def _crop(
    prev: np.ndarray, cur: np.ndarray, p0: np.ndarray, config: TrackConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both frames cut to the points' bounding box plus what LK's pyramid window reaches (LK
    builds its pyramids on the whole image it is given), and the cut's top-left corner."""
    h, w = cur.shape[:2]
    reach = (config.win_size // 2 + 4) * 2**config.levels + 8  # window, pyramid filter, motion
    x0 = int(np.clip(np.floor(p0[:, 0].min()) - reach, 0, w - 1))
    y0 = int(np.clip(np.floor(p0[:, 1].min()) - reach, 0, h - 1))
    x1 = int(np.clip(np.ceil(p0[:, 0].max()) + reach + 1, x0 + 1, w))
    y1 = int(np.clip(np.ceil(p0[:, 1].max()) + reach + 1, y0 + 1, h))
    corner = np.array([x0, y0], dtype=np.float32)
    return prev[y0:y1, x0:x1], cur[y0:y1, x0:x1], corner


def _step(
    prev: np.ndarray,
    cur: np.ndarray,
    xy: np.ndarray,
    alive: np.ndarray,
    config: TrackConfig,
    refiner: Refiner | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One step of the live points (updates xy [R, N, 2] and alive [R, N] in place): the
    surviving points' (row, col) [K, 2], new positions [K, 2], fb and LK errors [K]."""
    h, w = cur.shape[:2]
    p0 = xy[alive]
    a, b, corner = _crop(prev, cur, p0, config)
    p1, st, err = _flow(a, b, p0 - corner, config)
    pb, stb, _ = _flow(b, a, p1, config)
    fb = np.linalg.norm(pb - (p0 - corner), axis=1)
    p1 += corner
    ok = st & stb & (fb <= config.fb_threshold_px)
    ok &= inside_image(p1, w, h, config.border_px)
    idx = np.argwhere(alive)
    if refiner is not None and ok.any():
        p1[ok] = refiner.refine(cur, idx[ok], p1[ok])
        ok &= inside_image(p1, w, h, config.border_px)
    xy[idx[:, 0], idx[:, 1]] = np.where(ok[:, None], p1, np.nan)
    alive[idx[:, 0], idx[:, 1]] = ok
    return idx[ok], p1[ok], fb[ok], err[ok]


def track_lk(
    frames: Iterable[np.ndarray],
    plan: QueryPlan,
    config: TrackConfig,
    progress: Progress | None = None,
) -> BackendOutput:
    """Track the plan's points through gray frames (H x W uint8, one per step, read once)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(max(1, cpu_share() - 1))
    try:
        return _track(frames, plan, config, progress)
    finally:
        cv2.setNumThreads(threads)


def _track(
    frames: Iterable[np.ndarray], plan: QueryPlan, config: TrackConfig, progress: Progress | None
) -> BackendOutput:
    t_n = plan.n_steps
    r_n, n_n = plan.query_xy.shape[:2]
    out = BackendOutput.empty(t_n, r_n, n_n)
    xy = np.full((r_n, n_n, 2), np.nan, dtype=np.float32)  # current positions
    alive = np.zeros((r_n, n_n), dtype=bool)
    refiner = Refiner(config, r_n, n_n) if config.refine_iters > 0 else None
    prev = np.zeros((1, 1), dtype=np.uint8)
    for t, frame in enumerate(frames):
        if t > 0 and alive.any():
            live, _, fb, err = _step(prev, frame, xy, alive, config, refiner)
            out.fb_error[t, live[:, 0], live[:, 1]] = fb
            out.app_error[t, live[:, 0], live[:, 1]] = np.clip(err / 255.0, 0, 1)
        prev = frame
        new = np.broadcast_to((plan.row_start_step == t)[:, None], (r_n, n_n))
        if new.any():
            xy[new] = plan.query_xy[new]
            alive[new] = True
            out.fb_error[t, new] = 0.0
            out.app_error[t, new] = 0.0
            if refiner is not None:
                refiner.seed(frame, new, xy[new])
        out.points[:, t] = np.moveaxis(np.where(alive[..., None], xy, np.nan), -1, 0)
        out.visible[t] = alive
        if progress is not None:
            progress((t + 1) / t_n)
    return out
