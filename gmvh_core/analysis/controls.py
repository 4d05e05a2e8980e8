"""Control latents: PCA of the tracks (a; and of their visibility mask alone, a'), the
untrained encoder (b), a trained first-frame-only
model (c; plus a first-step PCA of the tracks, what one frame of tracks holds) and chance (d).
Each array control returns [K, l] for the embedding's clips; (c) is a run of its own.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gmvh_core.analysis.embed import Embedding
from gmvh_core.analysis.trackpca import pca_basis
from gmvh_core.errors import GmvhError

log = logging.getLogger(__name__)
DONE_NAME = "done.json"


def pca_fit_project(train: np.ndarray, allx: np.ndarray, dim: int) -> np.ndarray:
    """PCA fit on `train` [n, D] (Gram-matrix form, D may be large), project `allx`: [K, dim]."""
    mean, comps = pca_basis(train, dim)
    return np.asarray((allx - mean) @ comps, dtype=np.float32)


def _train_mask(emb: Embedding) -> np.ndarray:
    mask = np.asarray(emb.splits) == "train"
    if mask.sum() < 2:
        raise GmvhError(None, "controls need at least 2 seen-train clips")
    return mask


def tracks_pca(emb: Embedding, dim: int) -> np.ndarray:
    """(a) PCA of the whole featurized tracks, no force at all.

    The embedding's tracks components (trackpca.py, fit on the same seen-train clips) are
    this PCA already, each scaled to unit std, which the calibration's z-scoring undoes: they
    are reused rather than fit twice."""
    if emb.track_pcs is not None and emb.track_pcs.shape[1] == dim:
        return np.asarray(emb.track_pcs, dtype=np.float32)
    if emb.x is None:
        raise GmvhError(None, "the embedding was made without its inputs (keep_x)")
    flat = emb.x.reshape(len(emb.x), -1)
    return pca_fit_project(flat[_train_mask(emb)], flat, dim)


def visibility_pca(emb: Embedding, dim: int) -> np.ndarray:
    """(a') PCA of the tracks' visibility mask alone: which grid points are alive at which
    step, with no positions and no force. What a score owes to where the tracker keeps or
    loses points (on large grains many grid points are seeded in pores and lost)."""
    if emb.x is None:
        raise GmvhError(None, "the embedding was made without its inputs (keep_x)")
    flat = emb.x[:, -1].reshape(len(emb.x), -1)  # the mask is the last channel (data.py)
    return pca_fit_project(flat[_train_mask(emb)], flat, dim)


def first_step_pca(emb: Embedding, dim: int) -> np.ndarray:
    """(c') PCA of the tracks' first step of motion only: each point's move from the first
    tracked frame to the next, and which points are alive then. (The first time step itself
    is the seeding grid, the same for every clip: a PCA of it read nothing, n/a in every
    report.)"""
    if emb.x is None:
        raise GmvhError(None, "the embedding was made without its inputs (keep_x)")
    x = emb.x  # B C T R N: positions (and displacements), then the visibility mask
    if x.shape[2] < 2:
        raise GmvhError(None, "tracks of one step have no first step of motion")
    alive = (x[:, -1, 0] > 0.5) & (x[:, -1, 1] > 0.5)  # B R N: at both steps (a point's
    # entries are 0 where it is not alive: its position would read as its move)
    move = np.where(alive[:, None], x[:, :-1, 1] - x[:, :-1, 0], 0.0)  # B C-1 R N
    flat = np.concatenate([move, x[:, -1:, 1]], axis=1).reshape(len(x), -1)
    return pca_fit_project(flat[_train_mask(emb)], flat, dim)


@torch.no_grad()
def untrained_encoder(emb: Embedding, cfg, seed: int) -> np.ndarray:
    """(b) The run's encoder architecture with fresh weights from `seed`, no training."""
    from gmvh_core.learn.config import TrainConfig
    from gmvh_core.learn.run import build_model

    if emb.x is None:
        raise GmvhError(None, "the embedding was made without its inputs (keep_x)")
    c = TrainConfig(**{**cfg.to_json(), "seed": seed})
    model = build_model(c).eval()
    enc = getattr(model, "encode")  # noqa: B009 - ForceModel.encode
    out = [enc(torch.from_numpy(np.ascontiguousarray(emb.x[i : i + 64]))).numpy()
           for i in range(0, len(emb.x), 64)]  # fmt: skip
    return np.concatenate(out).astype(np.float32)


def chance(emb: Embedding, dim: int, seed: int) -> np.ndarray:
    """(d) Random latents: what a score reaches by luck with this many materials."""
    return np.random.default_rng(seed).normal(size=(len(emb.keys), dim)).astype(np.float32)


def first_frame_run(run: Any, out: Path, seed: int, **changes: Any) -> Path:
    """(c) The paper's IF model (the phase's first frame -> force, same encoder-decoder family,
    latent size, force scaling, optimizer, epochs, patience and seed as `run`, with `changes`)
    trained into `out` (reused when done, resumed when interrupted). It sees one frame: size
    that it ranks is in the first image, not in the motion."""
    from gmvh_core.io import atomic_write_json
    from gmvh_core.learn.config import NO_MOTION_PATH, TrainConfig
    from gmvh_core.learn.train import follow_move, train_run

    base = {**run.cfg.to_json(), "model": "if", "seed": seed, "n_classes": 0, **NO_MOTION_PATH}
    cfg = TrainConfig(**{**base, **changes})
    if check_done(out, {"epochs": cfg.epochs}, "--seed-epochs / --lomo-epochs"):
        follow_move(out, cfg)
        return out
    log.info("training the first-frame control (seed %d) into %s", seed, out)
    train_run(cfg, out, resume=(out / "checkpoints" / "last.pt").is_file())
    atomic_write_json(out / DONE_NAME, {"seed": seed, "model": "if", "epochs": cfg.epochs})
    return out


def check_done(out: Path, settings: dict[str, Any], flags: str) -> bool:
    """Whether `out` holds a finished retrained model (its done.json) made with `settings`;
    a GmvhError naming the file when it was made with others (older files that do not record
    them are taken as they are)."""
    from gmvh_core.io import read_json

    path = out / DONE_NAME
    if not path.is_file():
        return False
    done = read_json(path)
    other = {k: done[k] for k in settings if isinstance(done, dict) and k in done}
    diff = [f"{k} {other[k]}, not {v}" for k, v in settings.items() if k in other and other[k] != v]
    if diff:
        raise GmvhError(path, f"made with {'; '.join(diff)}: use those settings ({flags}), or "
                        f"move {out.parent} away to train again")  # fmt: skip
    return True
