"""Do simple statistics of the tracked motion order the materials by size, the crushed peanut
included? (A check of whether a hand-made motion cue could stand in where the latent's
leave-one-material-out order stops under 0.9; no training, no calibration.)

Usage: python docs/experiments/motion_cues.py RUN

Over every clip of the run's data set (whatever its split), from the model inputs (positions in
ROI units and the visibility mask), per clip:
- `nb_fluct` (`nb_fluct_l2`): the median over windows of 8 (2) steps of the median relative
  displacement of grid neighbours, over the window's 90th-percentile displacement (large grains
  put neighbouring grid points on different grains);
- `strain_kurt_l4`: the median over windows of 4 steps of the log kurtosis of the edges' strains
  (an edge's relative displacement over its length; the motion statistics' `log_strain_kurtosis`
  takes 8-step windows and its own edge scale);
- `t_jitter`, `t_jitter2`: a point's step-to-step change of velocity over its speed (median over
  the 90th percentile; mean over mean): the motion's own high-frequency part, as the force's
  relative fluctuation (which orders size at 0.97) is the force's;
- `speed_cv`: the spread of the moving points' speeds over their mean;
- the four statistics of `gmvh_core.analysis.motion` (the OOD score's motion part) and `alive`
  (the alive fraction of the visibility mask).
It prints each material's mean and each cue's Spearman with log size over the materials' means
(all, and without the crushed peanut) and over the clips. A scalar cue needs no calibration: its
order is its estimate's order, so the materials' Spearman is what a monotone map of it reads.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.stats import kurtosis

from gmvh_core.analysis.embed import clip_motion_features
from gmvh_core.analysis.motion import MOTION_FEATURES, grid_edges
from gmvh_core.analysis.stats import spearman
from gmvh_core.catalog import load_catalog
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset

MIN_EDGES = 20  # live edges a window needs


def neighbour_fluct(p: np.ndarray, a: np.ndarray, edges: np.ndarray, lag: int) -> float:
    """Median over windows of `lag` steps of the neighbours' median relative displacement
    over the window's 90th-percentile displacement (p [2, T, P], a [T, P])."""
    vals = []
    for t in range(0, p.shape[1] - lag, lag):
        ok = a[t] & a[t + lag]
        d = p[:, t + lag] - p[:, t]
        e = edges[ok[edges[:, 0]] & ok[edges[:, 1]]]
        scale = np.percentile(np.linalg.norm(d[:, ok], axis=0), 90) if ok.any() else 0.0
        if len(e) < MIN_EDGES or scale <= 0:
            continue
        vals.append(np.median(np.linalg.norm(d[:, e[:, 0]] - d[:, e[:, 1]], axis=0)) / scale)
    return float(np.median(vals)) if vals else float("nan")


def window_strains(p: np.ndarray, a: np.ndarray, edges: np.ndarray, lag: int) -> list[np.ndarray]:
    """The live edges' strains (relative displacement over the edge's length at the window's
    start) of each window of `lag` steps with MIN_EDGES of them and some spread."""
    out = []
    for t in range(0, p.shape[1] - lag, lag):
        ok = a[t] & a[t + lag]
        e = edges[ok[edges[:, 0]] & ok[edges[:, 1]]]
        if len(e) < MIN_EDGES:
            continue
        d = p[:, t + lag] - p[:, t]
        length = np.linalg.norm(p[:, t, e[:, 0]] - p[:, t, e[:, 1]], axis=0)
        strain = np.linalg.norm(d[:, e[:, 0]] - d[:, e[:, 1]], axis=0) / np.maximum(length, 1e-6)
        if strain.std() > 0:
            out.append(strain)
    return out


def strain_kurtosis(p: np.ndarray, a: np.ndarray, edges: np.ndarray, lag: int) -> float:
    """Median over windows of `lag` steps of the log Pearson kurtosis of the edges' strains."""
    vals = [np.log(kurtosis(s, fisher=False)) for s in window_strains(p, a, edges, lag)]
    return float(np.median(vals)) if vals else float("nan")


def jitter(p: np.ndarray, a: np.ndarray) -> tuple[float, float, float]:
    """t_jitter, t_jitter2 and speed_cv of one clip (NaN where too few points move)."""
    v = np.diff(p, axis=1)
    va = a[1:] & a[:-1]
    acc = np.linalg.norm(np.diff(v, axis=1), axis=0)[va[1:] & va[:-1]]
    speed = np.linalg.norm(v, axis=0)[va]
    if speed.size <= 100 or np.percentile(speed, 90) <= 0:
        return (float("nan"),) * 3
    moving = speed[speed > 0.25 * np.percentile(speed, 90)]
    return (float(np.median(acc) / np.percentile(speed, 90)), float(acc.mean() / speed.mean()),
            float(moving.std() / moving.mean()))  # fmt: skip


def cues_of(x: np.ndarray) -> dict[str, np.ndarray]:
    """Every cue of every clip (model inputs x [K, C, T, R, N], the mask last): name -> [K]."""
    k_all, _, t_all, rows, cols = x.shape
    edges = grid_edges(rows, cols)
    names = ("nb_fluct", "nb_fluct_l2", "strain_kurt_l4", "t_jitter", "t_jitter2", "speed_cv")
    out = {n: np.full(k_all, np.nan) for n in names}
    for k in range(k_all):
        p = x[k, :2].astype(np.float64).reshape(2, t_all, rows * cols)
        a = (x[k, -1] > 0.5).reshape(t_all, rows * cols)
        out["nb_fluct"][k] = neighbour_fluct(p, a, edges, 8)
        out["nb_fluct_l2"][k] = neighbour_fluct(p, a, edges, 2)
        out["strain_kurt_l4"][k] = strain_kurtosis(p, a, edges, 4)
        out["t_jitter"][k], out["t_jitter2"][k], out["speed_cv"][k] = jitter(p, a)
    motion = clip_motion_features(x)
    out |= {n: motion[:, j] for j, n in enumerate(MOTION_FEATURES)}
    out["alive"] = x[:, -1].reshape(k_all, -1).mean(axis=1)
    return out


def main(run_dir: str, material: str = "crushed_peanut") -> None:
    run = load_run(run_dir)
    dataset = load_dataset(run.cfg.data)
    catalog = load_catalog(dataset.catalog_path)
    x = run.examples([c.key for c in dataset.clips]).x
    mats = np.array([c.meta.material for c in dataset.clips])
    names = sorted(set(mats.tolist()))
    size = {m: float(np.log(catalog.materials[m].size_mm)) for m in names}
    cues = cues_of(x)
    print(f"{'material':16} size " + " ".join(f"{k[:10]:>10}" for k in cues))
    for m in sorted(names, key=size.get):
        means = " ".join(f"{np.nanmean(v[mats == m]):10.4f}" for v in cues.values())
        print(f"{m:16} {np.exp(size[m]):4.1f} {means}")
    sz = np.array([size[m] for m in names])
    rest = np.array([m != material for m in names])
    clip_size = np.array([size[m] for m in mats])
    for name, v in cues.items():
        mm = np.array([np.nanmean(v[mats == m]) for m in names])
        ok = np.isfinite(v)
        by_clip = spearman(v[ok], clip_size[ok])
        print(f"{name:20} materials {spearman(mm, sz):+.3f}, without {material} "
              f"{spearman(mm[rest], sz[rest]):+.3f}; clips {by_clip:+.3f}")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(*sys.argv[1:3])
