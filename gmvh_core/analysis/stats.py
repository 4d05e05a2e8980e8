"""Small statistics shared by the analysis modules (pure numpy/scipy)."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

SIZE_CLASSES = ("small", "medium", "large")
DENSITY_CLASSES = ("light", "medium", "heavy")
SEEN_SPLITS = ("train", "val", "test")  # the seen materials' parts of a split (not "unseen")


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation; NaN when fewer than 3 values or either side is constant."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(stats.spearmanr(a, b).statistic)


def material_means(latents: np.ndarray, materials: list[str]) -> tuple[list[str], np.ndarray]:
    """Per-material mean latents: (sorted names [M], means [M, l])."""
    names = sorted(set(materials))
    mats = np.asarray(materials)
    means = np.stack([latents[mats == m].mean(axis=0) for m in names])
    return names, means


def pooled_within_cov(latents: np.ndarray, materials: list[str], ridge: float = 1e-3) -> np.ndarray:
    """Covariance of clips around their material mean, pooled over materials: [l, l]."""
    mats = np.asarray(materials)
    resid = [latents[mats == m] - latents[mats == m].mean(axis=0) for m in sorted(set(materials))]
    r = np.concatenate(resid)
    dof = max(len(r) - len(resid), 1)
    cov = r.T @ r / dof
    return cov + ridge * np.eye(cov.shape[0]) * max(float(np.trace(cov)) / cov.shape[0], 1e-12)


def ridge_fit(x: np.ndarray, y: np.ndarray, lam: float) -> np.ndarray:
    """Ridge regression with an unpenalized intercept: weights [l + 1] (last = intercept)."""
    mx, my = x.mean(axis=0), float(y.mean())
    xc = x - mx
    w = np.linalg.solve(xc.T @ xc + lam * len(x) * np.eye(x.shape[1]), xc.T @ (y - my))
    return np.append(w, my - mx @ w)


def ridge_predict(weights: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.asarray(x @ weights[:-1] + weights[-1])
