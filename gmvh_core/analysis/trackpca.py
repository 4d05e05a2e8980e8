"""Principal components of a run's featurized tracks, fit on its seen-train clips.

The force law's "tracks" form (calibrate.py) reads the per-unit-density force level
log(F / (g H^2 rho)) from these components rather than from the latent: a model trained on
per-clip scaled force learns the curve's shape, not its level, while friction and grain shape
(which set the level at equal density) show in how the grains move. The components are those of
control (a) in analyze.py, computed the same way; `gmvh embed` saves them as
`RUN/track_basis.npz` so that `gmvh estimate` projects a new video's tracks on the same basis.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.io import NPZ_ERRORS, atomic_save_npz, npz_problem

BASIS_NAME = "track_basis.npz"


def pca_basis(train: np.ndarray, dim: int, chunk: int = 16384) -> tuple[np.ndarray, np.ndarray]:
    """PCA of `train` [n, D] in Gram-matrix form (D may be large): (mean [D], comps [D, dim]).

    float64 throughout, `chunk` columns at a time (no float64 copy of the whole input)."""
    n, d = train.shape
    mean = train.mean(axis=0, dtype=np.float64)
    gram = np.zeros((n, n))
    for j in range(0, d, chunk):
        c = train[:, j : j + chunk] - mean[j : j + chunk]
        gram += c @ c.T
    vals, vecs = np.linalg.eigh(gram)
    top = np.argsort(vals)[::-1][:dim]
    w = vecs[:, top] / np.sqrt(np.maximum(vals[top], 1e-12))
    comps = np.empty((d, len(top)))
    for j in range(0, d, chunk):
        comps[j : j + chunk] = (train[:, j : j + chunk] - mean[j : j + chunk]).T @ w
    return mean, comps


@dataclass
class TrackBasis:
    """P principal components of flattened model inputs of shape `shape` (D values)."""

    mean: np.ndarray  # float32 [D]
    comps: np.ndarray  # float32 [D, P]
    scale: np.ndarray  # float32 [P] std of the fit clips' projections (projections: unit std)
    shape: tuple[int, ...]  # one clip's input shape (C, T, R, N)

    @classmethod
    def fit(cls, x: np.ndarray, dim: int) -> TrackBasis:
        """Fit on model inputs x [n, C, T, R, N] (n >= 2)."""
        if len(x) < 2:
            raise GmvhError(None, f"need at least 2 clips to fit a tracks basis, got {len(x)}")
        flat = x.reshape(len(x), -1)
        mean, comps = pca_basis(flat, min(dim, len(x) - 1))
        proj = (flat - mean) @ comps
        scale = np.where(proj.std(axis=0) > 1e-12, proj.std(axis=0), 1.0)
        return cls(mean.astype(np.float32), comps.astype(np.float32),
                   scale.astype(np.float32), tuple(int(v) for v in x.shape[1:]))  # fmt: skip

    @property
    def dim(self) -> int:
        return int(self.comps.shape[1])

    def project(self, x: np.ndarray, where: str | Path | None = None) -> np.ndarray:
        """Model inputs x [K, C, T, R, N] -> standardized components [K, P]."""
        if tuple(x.shape[1:]) != self.shape:
            raise GmvhError(where, f"tracks of shape {tuple(x.shape[1:])} do not fit the tracks "
                                   f"basis (made for {self.shape})")  # fmt: skip
        flat = x.reshape(len(x), -1)
        out = np.empty((len(x), self.dim), dtype=np.float64)
        for i in range(0, len(x), 256):  # in slices: no float64 copy of every input at once
            out[i : i + 256] = (flat[i : i + 256] - self.mean) @ self.comps
        return out / self.scale

    def save(self, path: str | Path) -> Path:
        return atomic_save_npz(path, mean=self.mean, comps=self.comps, scale=self.scale,
                               shape=np.array(self.shape, dtype=np.int64))  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> TrackBasis:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                mean, comps, scale, shape = (f[k] for k in ("mean", "comps", "scale", "shape"))
        except FileNotFoundError:
            raise GmvhError(path, "tracks basis not found (run `gmvh embed RUN`)") from None
        except NPZ_ERRORS as exc:
            raise GmvhError(path, f"not a tracks basis file ({npz_problem(exc)})") from None
        if comps.ndim != 2 or mean.shape != (comps.shape[0],) or scale.shape != (comps.shape[1],):
            raise GmvhError(path, f"inconsistent tracks basis (mean {mean.shape}, components "
                                  f"{comps.shape}, scale {scale.shape})")  # fmt: skip
        dims = tuple(int(v) for v in shape)
        if int(np.prod(dims)) != len(mean):
            raise GmvhError(path, f"tracks basis shape {dims} does not match its {len(mean)} "
                                  "values")  # fmt: skip
        return cls(mean, comps, scale, dims)
