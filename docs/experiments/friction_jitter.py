"""Do the tracked points beat one frame (IF) once clips differ in a condition the motion shows?

Usage: python docs/experiments/friction_jitter.py RUN [RUN ...]

On the shipped simulator the seen test clips' forces differ from their material's mean only by
what the tracked motion does not show (docs/RESULTS.md, "Force from motion"), so IF, VF and the
points all stop at recognizing the material. Real drags also differ from day to day (humidity
changes a material's friction). `gmvh simulate --friction-jitter J` draws each clip's friction
factor in [1 - J, 1 + J]: the first frame (the bed before the drag) cannot show it, the heap
that grows in front of the probe can. For each RUN (`gmvh train`, force scaled per clip) this
trains or reuses the IF and VF ablations on the run's split (as `gmvh evaluate` does; both
force scalings), then prints the seen test MSE of IF, VF, the points and the label oracle
(each clip's material's mean training curve), their ratios to IF, and how well the clip's
friction factor (from its meta.json, 1 where the set has none) is read from the points model's
latent and from the tracks' motion (force_residual.py's series, summarized): the
leave-one-clip-out R^2 of a linear fit of the factor within each material. Run it from this
folder (it imports force_residual.py).
"""

from __future__ import annotations

import sys

import numpy as np
from force_residual import motion_series
from scipy.stats import spearmanr

from gmvh_core.learn.evaluate import comparison
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset

RIDGE = 100.0  # the motion summary's ridge (40 features, 20 clips a material)


def friction_factors(data: str, keys: list[str]) -> np.ndarray:
    """Each clip's friction over its material's (1 where the data set varied none)."""
    ds = load_dataset(data)
    out = []
    for k in keys:
        meta = ds.clip(k).meta
        out.append(meta.extra.get("friction", meta.material_params["friction"])
                   / meta.material_params["friction"])  # fmt: skip
    return np.array(out)


def loo_r2(z: np.ndarray, y: np.ndarray, mats: np.ndarray, ridge: float = 0.0) -> float:
    """Leave-one-clip-out R^2 of y from a linear (ridge) fit on standardized z, fitted within
    each material."""
    resid, total = [], []
    for m in np.unique(mats):
        i = np.flatnonzero(mats == m)
        x = (z[i] - z[i].mean(0)) / (z[i].std(0) + 1e-9)
        for j in range(len(i)):
            keep = np.arange(len(i)) != j
            xm, ym = x[keep].mean(0), y[i][keep].mean()
            a = x[keep] - xm
            w = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]) + 1e-9 * np.eye(a.shape[1]),
                                a.T @ (y[i][keep] - ym))  # fmt: skip
            resid.append(y[i][j] - ym - (x[j] - xm) @ w)
            total.append(y[i][j] - ym)
    return 1 - float(np.sum(np.square(resid)) / max(np.sum(np.square(total)), 1e-12))


def force_effect(force: np.ndarray, f: np.ndarray, mats: np.ndarray) -> str:
    """What the friction factor does to the raw force: Spearman, within each material, with
    the clip's mean force and with its late-over-early ratio (the curve's shape, which is what
    per-clip scaling leaves), as a range over the materials."""
    level, shape = [], []
    for m in np.unique(mats):
        i = mats == m
        level.append(spearmanr(f[i], force[i].mean(1))[0])
        quarter = force.shape[1] // 4
        ratio = force[i, -quarter:].mean(1) / np.maximum(force[i, :quarter].mean(1), 1e-9)
        shape.append(spearmanr(f[i], ratio)[0])
    return (f"friction factor against the force within a material, Spearman: mean force "
            f"{min(level):.2f} to {max(level):.2f}, late / early {min(shape):.2f} to "
            f"{max(shape):.2f}")  # fmt: skip


def motion_summary(x: np.ndarray) -> np.ndarray:
    """Per clip: each motion series of force_residual.py over the phase, its mean and its
    late-minus-early mean [K, 2F] (what a heap that grows otherwise would change)."""
    s = motion_series(x, 40)
    return np.concatenate([s.mean(1), s[:, 20:].mean(1) - s[:, :20].mean(1)], 1)


def main(runs: list[str]) -> None:
    for run_dir in runs:
        run = load_run(run_dir)
        table = comparison(run, both_norms=True)
        cells = [f"{norm}: " + ", ".join(
                     f"{m} {row[m]['test_mse']:.4f} ({row[m]['test_ratio_to_if']:.3f})"
                     for m in ("if", "vf", "points", "material_mean"))
                 for norm, row in table.items()]  # fmt: skip
        ex = run.examples(sorted(run.split.part_of()))
        z = run.encode(ex.x)
        mats = np.array(ex.materials)
        f = friction_factors(run.cfg.data, ex.keys)
        varied = np.ptp(f) > 0
        r2 = loo_r2(z, f, mats) if varied else float("nan")
        r2_motion = loo_r2(motion_summary(ex.x), f, mats, RIDGE) if varied else float("nan")
        if varied:
            print(f"{run_dir}: {force_effect(ex.force, f, mats)}")
        print(f"{run_dir}: seen test MSE (/ IF): {'; '.join(cells)}; friction factor from "
              f"the latent, R^2 {r2:.3f}, from the tracks' motion, R^2 {r2_motion:.3f} "
              f"({len(ex.keys)} clips)")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__.split("\n\n")[1])
    main(sys.argv[1:])
