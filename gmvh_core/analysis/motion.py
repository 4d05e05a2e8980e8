"""Motion statistics of one clip's tracked grid, for the video-alone part of the OOD score.

The idea: a cohesive (wet) material should move as rigid blocks separated by cracks, so the
relative displacement of neighbouring grid points is near zero inside a block and concentrated
on a few edges (strain localization), unlike a flowing granular wedge. Each statistic is taken
over windows of `LAG` steps (the displacement of every point alive at both ends of a window)
and the clip's value is the median over windows:

- `strain_top10`: share of the total neighbour strain carried by the 10% most strained edges.
  Edge strain = |relative displacement of its two points| / edge length; edges join grid
  neighbours (same row, and the same point of adjacent rows). Uniform shear gives about 0.1;
  blocks with a few cracks give close to 1.
- `log_strain_kurtosis`: log of the (Pearson) kurtosis of the edge strains: heavy-tailed
  (localized) strain gives a large value, smooth flow about log 3.
- `coherent_fraction`: among edges that move (either point moves at least a quarter of the
  window's 90th-percentile displacement), the fraction whose relative displacement is under
  20% of their displacement: neighbours carried along together, as in a block.
- `moving_extent`: fraction of alive points that move at least half the window's
  90th-percentile displacement: how much of the view takes part in the motion.

Displacements in the last two are taken relative to the window's median displacement (the
common translation, e.g. the camera following the probe), so a bed that only translates in the
view does not count as moving. All four are dimensionless and, but for tracking noise, do not
depend on the overall speed or the pixel scale. They
are computed from the featurized tracks (positions in ROI units and the alive mask), so the
score sees exactly what the model sees. A clip with fewer than `MIN_WINDOWS` windows of at
least `MIN_EDGES` live edges gets NaN statistics (its motion part is then unknown).

Measured (gm15 study, 20 clips per material): the simulated wet `beach_near` sand does not
move as blocks in the view. Its statistics lie among the seen materials' (motion part about 1,
the seen-train typical value), and so does its true grain motion: the top-10% strain share of
the simulator's grain positions in the ROI is that of dry sand and `beach_far`. This part
therefore does not flag it; it is kept as a generic check of unusual motion.
"""

from __future__ import annotations

import numpy as np

from gmvh_core.errors import GmvhError

MOTION_FEATURES = ("strain_top10", "log_strain_kurtosis", "coherent_fraction", "moving_extent")
LAG = 8  # steps per window
MIN_EDGES = 20  # live edges a window needs
MIN_WINDOWS = 3  # windows a clip needs


def grid_edges(rows: int, cols: int) -> np.ndarray:
    """Neighbour pairs [E, 2] of a rows x cols grid (flat indices r * cols + n)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    along = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1)
    across = np.stack([idx[:-1].ravel(), idx[1:].ravel()], axis=1)
    return np.concatenate([along, across])


def window_stats(p0: np.ndarray, p1: np.ndarray, ok: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """MOTION_FEATURES of one window: positions p0, p1 [2, P] at its ends, alive at both ok [P],
    grid edges [E, 2]. NaN when fewer than MIN_EDGES edges are live."""
    e = edges[ok[edges[:, 0]] & ok[edges[:, 1]]]
    if len(e) < MIN_EDGES:
        return np.full(len(MOTION_FEATURES), np.nan)
    d = p1 - p0  # 2 P
    rel = np.linalg.norm(d[:, e[:, 0]] - d[:, e[:, 1]], axis=0)  # E
    length = np.linalg.norm(p0[:, e[:, 0]] - p0[:, e[:, 1]], axis=0)
    strain = rel / np.maximum(length, 1e-9)
    total = strain.sum()
    d = d - np.median(d[:, ok], axis=1, keepdims=True)  # without the common translation
    mag = np.linalg.norm(d[:, ok], axis=0)
    top = np.percentile(mag, 90)
    if total <= 0 or top <= 0:
        return np.full(len(MOTION_FEATURES), np.nan)
    k = max(1, int(np.ceil(0.1 * len(strain))))
    share = np.sort(strain)[-k:].sum() / total
    c = strain - strain.mean()
    kurt = (c**4).mean() / max((c**2).mean() ** 2, 1e-300)
    mag_all = np.linalg.norm(d, axis=0)  # P
    edge_mag = np.maximum(mag_all[e[:, 0]], mag_all[e[:, 1]])
    moving = edge_mag >= 0.25 * top
    coherent = float(np.mean(rel[moving] < 0.2 * edge_mag[moving])) if moving.any() else np.nan
    extent = float(np.mean(mag >= 0.5 * top))
    return np.array([share, np.log(max(kurt, 1e-12)), coherent, extent])


def motion_features(x: np.ndarray) -> np.ndarray:
    """MOTION_FEATURES of featurized tracks x [C, T, R, N] (channels 0, 1 = x, y; last = alive
    mask): [F], NaN where the clip has too few live windows."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 4 or x.shape[0] < 3:
        raise GmvhError(None, f"tracks for motion statistics have shape {x.shape}, expected "
                        "(C >= 3, T, R, N)")  # fmt: skip
    _, t_steps, rows, cols = x.shape
    pos = x[:2].reshape(2, t_steps, rows * cols)  # 2 T P
    alive = (x[-1] > 0.5).reshape(t_steps, rows * cols) & np.isfinite(pos).all(axis=0)  # T P
    edges = grid_edges(rows, cols)
    wins = [window_stats(pos[:, t], pos[:, t + LAG], alive[t] & alive[t + LAG], edges)
            for t in range(0, t_steps - LAG, LAG)]  # fmt: skip
    w = np.array(wins).reshape(-1, len(MOTION_FEATURES))
    good = np.isfinite(w).all(axis=1)
    if good.sum() < MIN_WINDOWS:
        return np.full(len(MOTION_FEATURES), np.nan)
    return np.median(w[good], axis=0)


def clip_motion_features(x: np.ndarray) -> np.ndarray:
    """motion_features of each clip of x [K, C, T, R, N]: [K, F]."""
    return np.stack([motion_features(xk) for xk in np.asarray(x)]) if len(x) else np.zeros((0, 4))
