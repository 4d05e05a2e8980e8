"""Out-of-distribution distance: mean Mahalanobis distance to the k nearest seen clips."""

from __future__ import annotations

import numpy as np

from gmvh_core.errors import GmvhError


def knn_distance(ref: np.ndarray, query: np.ndarray, inv_cov: np.ndarray, k: int) -> np.ndarray:
    """Mean Mahalanobis distance of each query [Q, l] to its k nearest references [K, l]: [Q]."""
    if len(ref) == 0:
        raise GmvhError(None, "no reference clips for the out-of-distribution distance")
    diff = query[:, None, :] - ref[None, :, :]  # Q K l
    d2 = np.einsum("qki,ij,qkj->qk", diff, inv_cov, diff)
    d = np.sqrt(np.maximum(d2, 0.0))
    k = min(k, len(ref))
    return np.sort(d, axis=1)[:, :k].mean(axis=1)


def heldout_distances(
    ref: np.ndarray,
    ref_materials: list[str],
    inv_cov: np.ndarray,
    k: int,
    mode: str,
    heldout: np.ndarray | None = None,
) -> np.ndarray:
    """Distances of held-out seen clips, the sample the OOD threshold is a quantile of.

    mode "materials": each seen material's clips against the other materials' clips (how far a
    new, ordinary material lies). mode "clips": the given held-out seen clips against `ref`.
    """
    if mode == "clips":
        if heldout is None or len(heldout) == 0:
            raise GmvhError(None, "OOD mode 'clips' needs held-out seen clips (val/test)")
        return knn_distance(ref, heldout, inv_cov, k)
    if mode != "materials":
        raise GmvhError(None, f"unknown OOD mode {mode!r} (choose 'materials' or 'clips')")
    mats = np.asarray(ref_materials)
    names = sorted(set(ref_materials))
    if len(names) < 2:
        raise GmvhError(None, "OOD mode 'materials' needs at least 2 seen materials")
    parts = [knn_distance(ref[mats != m], ref[mats == m], inv_cov, k) for m in names]
    return np.concatenate(parts)
