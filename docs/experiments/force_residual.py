"""Is a seen test clip's force, beyond its material's mean curve, predictable from its tracks?

Usage: python docs/experiments/force_residual.py RUN

For every clip of the run's split: the force scaled per clip (the model's target), minus the
mean training curve of its material (the label oracle of `gmvh evaluate`). A ridge regression
fit on the training clips then predicts that residual, at each force sample, from time-lagged
motion series of the tracks: mean x and y velocity, mean speed and the speed of every third
grid row. It prints the test MSE of the oracle alone and with the predicted residual, and the
R^2 of the smoothed (15-sample) residual. If the tracks carried a clip's own fluctuations, a
points model could beat material recognition on seen materials.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import uniform_filter1d

from gmvh_core.learn.run import load_run

LAGS = range(-12, 13, 3)  # force samples
SMOOTH = 15  # force samples


def motion_series(x: np.ndarray, samples: int) -> np.ndarray:
    """Featurized tracks [K, 3, T, R, N] -> motion series [K, samples, F], train-standardized
    later."""
    pos, alive = x[:, :2], x[:, 2] > 0
    both = alive[:, 1:] & alive[:, :-1]
    d = np.where(both[:, None], np.diff(pos, axis=2), 0.0)
    n = np.maximum(both.sum((2, 3)), 1)
    speed = np.hypot(d[:, 0], d[:, 1])
    rows = np.where(both, speed, 0).sum(3) / np.maximum(both.sum(3), 1)
    series = [d[:, 0].sum((2, 3)) / n, d[:, 1].sum((2, 3)) / n, speed.sum((2, 3)) / n]
    series += [rows[:, :, r] for r in range(0, rows.shape[2], 3)]
    t = np.linspace(0, series[0].shape[1] - 1, samples)
    grid = np.arange(series[0].shape[1])
    return np.stack([[np.interp(t, grid, row) for row in s] for s in series], -1)


def split_targets(run_dir: str) -> tuple[Any, Any, np.ndarray, np.ndarray, np.ndarray]:
    """(run, its examples, per-clip scaled force targets [K, S], split [K], materials [K]) of
    every clip of a run's split."""
    run = load_run(Path(run_dir))
    part = run.split.part_of()
    keys = sorted(part)
    ex = run.examples(keys)
    y = run.normalize_force(ex.force)
    return run, ex, y, np.array([part[k] for k in keys]), np.array(ex.materials)


def main(run_dir: str) -> None:
    _, ex, y, split, mats = split_targets(run_dir)
    tr, te = split == "train", split == "test"
    f = motion_series(ex.x, y.shape[1])
    f = (f - f[tr].mean((0, 1))) / (f[tr].std((0, 1)) + 1e-9)
    z = np.concatenate([np.roll(f, lag, axis=1) for lag in LAGS], -1)
    mean = {m: y[tr & (mats == m)].mean(0) for m in set(mats[tr])}
    base = np.stack([mean.get(m, np.zeros(y.shape[1])) for m in mats])
    resid = y - base
    a, b = z[tr].reshape(-1, z.shape[-1]), resid[tr].reshape(-1)
    w = np.linalg.solve(a.T @ a + 10.0 * np.eye(a.shape[1]), a.T @ b)
    oracle = float(((y[te] - base[te]) ** 2).mean())
    with_motion = float(((y[te] - base[te] - z[te] @ w) ** 2).mean())
    print(f"test MSE: label oracle {oracle:.4f}, oracle + motion-predicted residual "
          f"{with_motion:.4f}")  # fmt: skip
    smooth_tr = uniform_filter1d(resid[tr], SMOOTH, axis=1).reshape(-1)
    ws = np.linalg.solve(a.T @ a + 10.0 * np.eye(a.shape[1]), a.T @ smooth_tr)
    smooth_te = uniform_filter1d(resid[te], SMOOTH, axis=1)
    r2 = 1 - float(((smooth_te - z[te] @ ws) ** 2).mean()) / float((smooth_te**2).mean())
    share = float((smooth_te**2).mean()) / float((resid[te] ** 2).mean())
    print(f"smoothed residual: {share:.2f} of the residual's variance, R^2 from motion {r2:.3f}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__.split("\n\n")[1])
    main(sys.argv[1])
