"""The `cotracker` backend: an adapter to the user's own CoTracker installation.

CoTracker's licence is non-commercial, so none of its code is here: this module imports the
user's `cotracker` package, builds its online predictor from a checkpoint the user gives, and
feeds it the clip in overlapping chunks of 2 x `step` frames (so a long video never sits in
memory as one tensor). The online call convention is CoTracker's own:
`predictor(video_chunk, is_first_step=True, queries=Q)` once to register the queries
(Q: B N 3 with (t, x, y)), then `predictor(video_chunk=chunk)` per chunk, which returns the
tracks so far (B T N 2) and their visibility (B T N or B T N 1).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError, torch_load_problem
from gmvh_core.tracking.backend import BackendOutput, Progress, inside_image
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.grid import QueryPlan


def _predictor_class(checkpoint: str | None) -> Any:
    """CoTracker's online predictor class, after checking the checkpoint path exists."""
    if checkpoint is None:
        raise GmvhError(None, "backend 'cotracker' needs --cotracker-checkpoint PATH")
    path = Path(checkpoint)
    if not path.is_file():
        raise GmvhError(path, "CoTracker checkpoint not found")
    try:
        from cotracker.predictor import CoTrackerOnlinePredictor
    except ImportError:
        raise GmvhError(
            None,
            "backend 'cotracker' needs your own CoTracker install "
            "(pip install git+https://github.com/facebookresearch/co-tracker); not found",
        ) from None
    return CoTrackerOnlinePredictor


def check_available(checkpoint: str | None) -> None:
    """GmvhError unless a CoTracker install is there and the checkpoint loads weights-only:
    checked once before a data set is tracked (a bad file was reported once per clip)."""
    _predictor_class(checkpoint)
    _check_weights_only(Path(str(checkpoint)))


_LOADED: dict[tuple[str, str], Any] = {}  # (checkpoint, device) -> predictor, per process


def load_predictor(checkpoint: str | None, device: str = "cpu") -> Any:
    """The user's CoTrackerOnlinePredictor on `device`, or a GmvhError saying what is missing.

    Loaded once per process and reused: every clip starts with `is_first_step=True`, which
    resets CoTracker's online state."""
    predictor_class = _predictor_class(checkpoint)
    path = Path(str(checkpoint))
    if (str(path), device) in _LOADED:
        return _LOADED[(str(path), device)]
    _check_weights_only(path)
    try:
        _LOADED[(str(path), device)] = predictor_class(checkpoint=str(path)).to(device)
        return _LOADED[(str(path), device)]
    except Exception as exc:  # noqa: BLE001 - any failure to load is the checkpoint's fault
        raise GmvhError(
            path, f"CoTracker could not load this checkpoint ({torch_load_problem(exc)})"
        ) from None


def _check_weights_only(path: Path) -> None:
    """Load the checkpoint once with `weights_only=True` before CoTracker's own loader reads it
    (upstream calls torch.load without that flag): a file holding anything but tensors and
    plain containers is refused before any of its code could run."""
    import torch

    try:
        torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a bad file
        raise GmvhError(
            path, f"not a weights-only checkpoint; not loaded ({torch_load_problem(exc)})"
        ) from None


def _queries(plan: QueryPlan) -> np.ndarray:
    """CoTracker queries (t, x, y) per point, float32 [R * N, 3] (row-major over R, N)."""
    r_n, n_n = plan.query_xy.shape[:2]
    t = np.repeat(plan.row_start_step.astype(np.float32), n_n)
    return np.concatenate([t[:, None], plan.query_xy.reshape(r_n * n_n, 2)], axis=1)


def _run_online(predictor: Any, frames: Iterable[np.ndarray], queries: np.ndarray, device: str):
    """Feed RGB frames (H x W x 3 uint8) chunk by chunk; the last tracks and visibility."""
    import torch

    step = int(predictor.step)
    q = torch.from_numpy(queries)[None].to(device)  # B N 3
    buf: list[np.ndarray] = []
    tracks = vis = None
    first = True

    def chunk(n: int) -> Any:
        arr = np.stack(buf[-n:])  # T H W 3
        return torch.from_numpy(arr).to(device).float().permute(0, 3, 1, 2)[None]  # B T 3 H W

    i = -1
    with torch.no_grad():
        for i, frame in enumerate(frames):
            if i % step == 0 and i > 0:
                if first:  # register the queries (CoTracker returns nothing on this call)
                    predictor(video_chunk=chunk(2 * step), is_first_step=True, queries=q)
                    first = False
                else:
                    tracks, vis = predictor(video_chunk=chunk(2 * step))
            buf.append(frame)
            del buf[: -2 * step]
        if i < 0:
            return None, None
        if first:
            predictor(video_chunk=chunk(2 * step), is_first_step=True, queries=q)
        tracks, vis = predictor(video_chunk=chunk(i % step + step + 1))
    return tracks, vis


def track_cotracker(
    frames: Iterable[np.ndarray],
    plan: QueryPlan,
    config: TrackConfig,
    size: tuple[int, int],
    predictor: Any,
    progress: Progress | None = None,
) -> BackendOutput:
    """Track the plan with a CoTracker-style online predictor over RGB frames (one per step)."""
    t_n, (r_n, n_n) = plan.n_steps, plan.query_xy.shape[:2]
    counted = _counting(frames, t_n, progress)
    tracks, vis = _run_online(predictor, counted, _queries(plan), config.cotracker_device)
    if tracks is None:
        raise GmvhError(None, "CoTracker returned no tracks (clip shorter than one chunk?)")
    xy = tracks[0].detach().cpu().numpy().astype(np.float32)  # T' N 2
    v = vis[0].detach().cpu().numpy()  # T' N (or T' N 1): bool, or a probability
    v = v > 0.5 if v.dtype.kind == "f" else v.astype(bool)
    v = v.reshape(v.shape[0], -1)
    if xy.shape[1] != r_n * n_n or v.shape[1] != r_n * n_n:
        raise GmvhError(None, f"CoTracker returned {xy.shape[1]} tracks for {r_n * n_n} queries")
    out = BackendOutput.empty(t_n, r_n, n_n)
    t_got = min(xy.shape[0], t_n)
    xy, v = xy[:t_got].reshape(t_got, r_n, n_n, 2), v[:t_got].reshape(t_got, r_n, n_n)
    started = np.arange(t_got)[:, None] >= plan.row_start_step[None, :]  # T' R
    v &= started[..., None] & inside_image(xy, *size, config.border_px)
    v = _end_at_first_loss(v, plan.row_start_step)
    out.points[:, :t_got] = np.moveaxis(np.where(v[..., None], xy, np.nan), -1, 0)
    out.visible[:t_got] = v
    out.fb_error[:t_got] = np.where(v, np.float32(0.0), np.nan)  # no backward pass: 0 where alive
    out.app_error[:t_got] = np.where(v, np.float32(0.0), np.nan)
    return out


def _end_at_first_loss(v: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A track ends when its point is first not visible after its start step ([T, R, N])."""
    out = np.zeros_like(v)
    for r, s in enumerate(start):
        out[s:, r] = np.logical_and.accumulate(v[s:, r], axis=0)
    return out


def _counting(frames: Iterable[np.ndarray], total: int, progress: Progress | None):
    for i, f in enumerate(frames):
        yield f
        if progress is not None:
            progress((i + 1) / total)


PredictorFactory = Callable[[str | None, str], Any]
