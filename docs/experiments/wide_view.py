"""Does a wider view hold a clip's own force fluctuations? The force_residual.py check on runs
tracked with different ROIs, plus the trained points model against the label oracle.

Usage: python docs/experiments/wide_view.py RUN [RUN ...]

For each run: the smoothed (15-sample) residual of each held-out (val + test) clip's force
beyond its material's mean training curve, predicted by a ridge regression on time-lagged
motion series (force_residual.py's row series; and the mean speed and x velocity of 5 x 6
blocks of the grid), its R^2; and the held-out MSE of the run's model and of the label oracle.
Made for docs/RESULTS.md with two runs on the same clips:
`gmvh track DATA --out T1` (the default ROI, 120 px wide) and
`gmvh track DATA --out T2 --roi 112,130,480,260 --grid 11,48` (to the frame's edge), each
followed by `gmvh train --data DATA --tracks T --out RUN --preset demo --seed 0`.
"""

from __future__ import annotations

import sys

import numpy as np
from force_residual import LAGS, SMOOTH, motion_series, split_targets
from scipy.ndimage import uniform_filter1d


def block_series(x: np.ndarray, samples: int) -> np.ndarray:
    """Mean speed and x velocity of 5 x 6 blocks of the grid: [K, samples, 60]."""
    pos, alive = x[:, :2], x[:, 2] > 0
    both = alive[:, 1:] & alive[:, :-1]
    d = np.where(both[:, None], np.diff(pos, axis=2), 0.0)
    speed = np.hypot(d[:, 0], d[:, 1])
    k, t_steps, rows, cols = speed.shape
    out = []
    for rb in np.array_split(np.arange(rows), 5):
        for cb in np.array_split(np.arange(cols), 6):
            m = both[:, :, rb][:, :, :, cb]
            n = np.maximum(m.sum((2, 3)), 1)
            out.append(np.where(m, speed[:, :, rb][:, :, :, cb], 0).sum((2, 3)) / n)
            out.append(np.where(m, d[:, 0][:, :, rb][:, :, :, cb], 0).sum((2, 3)) / n)
    t, grid = np.linspace(0, t_steps - 1, samples), np.arange(t_steps)
    return np.stack([np.stack([np.interp(t, grid, s[i]) for i in range(k)]) for s in out], -1)


def report(run_dir: str) -> None:
    run, ex, y, split, mats = split_targets(run_dir)
    tr, held = split == "train", np.isin(split, ("val", "test"))
    mean = {m: y[tr & (mats == m)].mean(0) for m in set(mats[tr])}
    base = np.stack([mean[m] for m in mats])
    resid = y - base
    for name, fn in (("rows", motion_series), ("blocks", block_series)):
        f = fn(ex.x, y.shape[1])
        f = (f - f[tr].mean((0, 1))) / (f[tr].std((0, 1)) + 1e-9)
        z = np.concatenate([np.roll(f, lag, axis=1) for lag in LAGS], -1)
        a = z[tr].reshape(-1, z.shape[-1])
        target = uniform_filter1d(resid[tr], SMOOTH, axis=1).reshape(-1)
        w = np.linalg.solve(a.T @ a + 10.0 * np.eye(a.shape[1]), a.T @ target)
        se = uniform_filter1d(resid[held], SMOOTH, axis=1)
        r2 = 1 - float(((se - z[held] @ w) ** 2).mean()) / float((se**2).mean())
        print(f"{run_dir}: {name} series ({z.shape[-1]} features): held-out R^2 {r2:.3f}")
    pred = run.predict(ex.x)
    model = float(((pred[held] - y[held]) ** 2).mean())
    oracle = float(((base[held] - y[held]) ** 2).mean())
    print(f"{run_dir}: held-out MSE ({int(held.sum())} clips): model {model:.4f}, "
          f"label oracle {oracle:.4f}")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__.split("\n\n")[1])
    for r in sys.argv[1:]:
        report(r)
