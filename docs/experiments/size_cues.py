"""Which simple cues of a run's clips order the materials by size, and where does each put a
given material (default: the crushed peanut)?

Usage: python docs/experiments/size_cues.py RUN [MATERIAL]

For every material of the run's data set (all clips, whatever their split) it prints the true
size and three per-material means, each with its Spearman against size over all materials and
without MATERIAL:
- `alive`: the fraction of track entries alive (the model input's visibility mask). Where the
  tracker keeps or loses points: on large grains many grid points are seeded in pores and lost.
- `force_hf`: log of the force's relative high-frequency fluctuation over the phase, the std of
  the force minus its 31-sample running mean over the mean force (no tracks at all).
Then a linear leave-one-material-out map from the tracks to two targets: each fold fits a PCA
(4, 8 and 16 components) of the model inputs on the other materials' clips, a ridge regression
from it to the target, and predicts the held-out material's mean. Targets: `force_hf` (what the
force says of size, no property labels) and log size (the property itself). The Spearman of
those predictions against size says how far the tracks can carry each target to a material
they did not see, and the last column where MATERIAL lands (its predicted target).
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.ndimage import uniform_filter1d

from gmvh_core.analysis.controls import pca_fit_project
from gmvh_core.analysis.stats import spearman
from gmvh_core.catalog import load_catalog
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset

WINDOW = 31  # force samples of the running mean (of 405 over the phase)


def _rho(by: dict[str, float], size: dict[str, float], drop: str) -> tuple[float, float]:
    names = sorted(by)
    rest = [n for n in names if n != drop]

    def rho(keep: list[str]) -> float:
        return spearman(np.array([by[n] for n in keep]), np.array([size[n] for n in keep]))

    return rho(names), rho(rest)


def _lomo(x: np.ndarray, mats: np.ndarray, target: np.ndarray, dim: int) -> dict[str, float]:
    pred = {}
    for m in sorted(set(mats.tolist())):
        fit = mats != m
        z = pca_fit_project(x[fit], x, dim)
        z = (z - z[fit].mean(0)) / (z[fit].std(0) + 1e-9)
        a = np.c_[z, np.ones(len(z))]
        w = np.linalg.solve(a[fit].T @ a[fit] + np.eye(a.shape[1]), a[fit].T @ target[fit])
        pred[m] = float((a[~fit] @ w).mean())
    return pred


def main(run_dir: str, material: str) -> None:
    run = load_run(run_dir)
    dataset = load_dataset(run.cfg.data)
    catalog = load_catalog(dataset.catalog_path)
    keys = [c.key for c in dataset.clips]
    x = run.examples(keys).x
    mats = np.array([c.meta.material for c in dataset.clips])
    names = sorted(set(mats.tolist()))
    size = {m: float(np.log(catalog.materials[m].size_mm)) for m in names}
    hf = []
    for c in dataset.clips:
        f = c.phase_force(run.cfg.force_samples)
        hf.append(np.log((f - uniform_filter1d(f, WINDOW)).std() / abs(f.mean())))
    hf_arr, alive = np.array(hf), x[:, -1].reshape(len(x), -1).mean(axis=1)
    cues = {"alive": alive, "force_hf": hf_arr}
    mean = {k: {m: float(v[mats == m].mean()) for m in names} for k, v in cues.items()}
    print(f"{'material':16} size_mm " + " ".join(f"{k:>9}" for k in cues))
    for m in sorted(names, key=size.get):
        print(f"{m:16} {np.exp(size[m]):7.1f} " + " ".join(f"{mean[k][m]:9.3f}" for k in cues))
    for k in cues:
        r_all, r_rest = _rho(mean[k], size, material)
        print(f"Spearman of {k} with size: {r_all:.3f} (without {material}: {r_rest:.3f})")
    flat = x.reshape(len(x), -1)
    log_size = np.array([size[m] for m in mats])
    print("\nleave-one-material-out, tracks PCA -> ridge -> target:")
    for dim in (4, 8, 16):
        for label, target in (("force_hf", hf_arr), ("log size", log_size)):
            pred = _lomo(flat, mats, target, dim)
            r_all, r_rest = _rho(pred, size, material)
            at = pred.get(material, float("nan"))
            print(f"  {dim:2d} components -> {label:8}: {r_all:.3f} (without {material}: "
                  f"{r_rest:.3f}); {material} predicted {at:.2f}")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "crushed_peanut")
