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


def checkpoint_file(checkpoint: str | None) -> Path:
    """The checkpoint's path, after checking it is a file with bytes in it."""
    if checkpoint is None:
        raise GmvhError(None, "backend 'cotracker' needs --cotracker-checkpoint PATH")
    path = Path(checkpoint).expanduser()  # (a quoted ~ reaches here as it is)
    if path.is_dir():
        raise GmvhError(path, "is a folder, not a CoTracker checkpoint file (e.g. "
                        "scaled_online.pth)")  # fmt: skip
    if not path.is_file():
        raise GmvhError(path, "CoTracker checkpoint not found")
    if path.stat().st_size == 0:
        raise GmvhError(path, "CoTracker checkpoint is an empty file")
    return path


def _predictor_class() -> Any:
    """CoTracker's online predictor class from the user's install, or why it cannot be had:
    not installed, installed but not importing (its own error), or without the class."""
    import importlib.util

    try:
        found = importlib.util.find_spec("cotracker") is not None
    except (ImportError, ValueError):  # (a stand-in module without a spec)
        found = True
    if not found:
        raise GmvhError(
            None,
            "backend 'cotracker' needs your own CoTracker install "
            "(pip install git+https://github.com/facebookresearch/co-tracker); not found",
        )
    try:
        from cotracker.predictor import CoTrackerOnlinePredictor
    except ImportError as exc:
        if "CoTrackerOnlinePredictor" in str(exc):
            raise GmvhError(None, "your CoTracker install has no CoTrackerOnlinePredictor "
                            "(gmvh uses CoTracker 2's or 3's online predictor)"
                            ) from None  # fmt: skip
        raise GmvhError(None, f"your CoTracker install does not import ({problem_line(exc)})"
                        ) from None  # fmt: skip
    return CoTrackerOnlinePredictor


def problem_line(exc: BaseException, limit: int = 300) -> str:
    """An exception as one line: its type and its text's lines joined (a state_dict mismatch
    names the keys on the lines after its first)."""
    text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    text = text if len(text) <= limit else text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


_DIGESTS: dict[tuple[str, int, int, int, int], str] = {}  # (path, inode, times, size) -> SHA-1


def weights_digest(path: Path) -> str:
    """SHA-1 of the checkpoint file: recorded with the tracks, so that new weights saved under
    the same name are not taken for the old (a cache of the old tracks). Kept per process
    while the file's time and size stay (the workbench asks on each preset's check)."""
    import hashlib

    st = path.stat()  # (ctime moves on any write, also one that keeps the mtime: cp -p)
    key = (str(path.resolve()), st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size)
    if key in _DIGESTS:
        return _DIGESTS[key]
    from gmvh_core.io import feed_file

    h = hashlib.sha1()
    feed_file(h, path)
    _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]


def pin_checkpoint(config: TrackConfig, checkpoint: str | None = None) -> TrackConfig:
    """`config` with its checkpoint (or `checkpoint`) as an absolute path and its weights'
    SHA-1: the tracks' record then names the file wherever the command was run from, and
    new weights under the same path are other settings. Given a `checkpoint` for a config
    that records weights (a run's, from `gmvh estimate`), the file must hold those weights."""
    path = checkpoint_file(checkpoint or config.cotracker_checkpoint).resolve()
    digest = weights_digest(path)
    if checkpoint is not None and config.cotracker_weights not in (None, digest):
        raise GmvhError(path, f"holds other weights (SHA-1 {digest[:12]}) than the run's tracks "
                        f"were made with ({config.cotracker_weights[:12]}): give that "
                        "checkpoint")  # fmt: skip
    return config.with_(cotracker_checkpoint=str(path), cotracker_weights=digest)


def relocated(
    config: TrackConfig, checkpoint: str | Path | None, device: str | None, flags: str
) -> TrackConfig:
    """A run's tracking `config` with its CoTracker checkpoint where it is now (`checkpoint`,
    which must hold the weights its tracks recorded) and `device`; refused for tracks of
    another backend, naming the `flags` given."""
    if config.backend != "cotracker":
        verb = "are" if " and " in flags else "is"
        raise GmvhError(None, f"{flags} {verb} for a run tracked with CoTracker; this run's "
                        f"tracks are {config.backend}'s")  # fmt: skip
    if checkpoint is not None:
        config = pin_checkpoint(config, str(checkpoint))
    return config if device is None else config.with_(cotracker_device=device)


def check_available(config: TrackConfig) -> None:
    """GmvhError unless a CoTracker install is there and builds its predictor from the
    checkpoint (loaded weights-only first): checked once before a data set is tracked (a bad
    file was reported once per clip)."""
    load_predictor(config.cotracker_checkpoint, config.cotracker_device, config.cotracker_weights)


_LOADED: dict[tuple[str, str, str | None], Any] = {}  # (checkpoint, device, weights) -> predictor


def load_predictor(checkpoint: str | None, device: str = "cpu", weights: str | None = None) -> Any:
    """The user's CoTrackerOnlinePredictor on `device`, or a GmvhError saying what is missing;
    with `weights` (a SHA-1), the file must still hold them.

    Loaded once per process and reused: every clip starts with `is_first_step=True`, which
    resets CoTracker's online state."""
    path = checkpoint_file(checkpoint)
    predictor_class = _predictor_class()
    key = (str(path), device, weights)
    if key in _LOADED:  # (its weights checked when it was loaded)
        return _LOADED[key]
    if weights is not None and weights_digest(path) != weights:
        raise GmvhError(path, "holds other weights than the tracks' settings record (another "
                        "file under the same name): give the checkpoint they were made with "
                        "(estimate: --cotracker-checkpoint PATH), or track again into a new "
                        "tracks folder")  # fmt: skip
    _check_weights_only(path)
    try:
        _LOADED[key] = predictor_class(checkpoint=str(path)).to(device)
        return _LOADED[key]
    except Exception as exc:  # noqa: BLE001 - the user's install may raise anything
        raise GmvhError(
            path, f"CoTracker could not build its predictor from this checkpoint on {device} "
            f"({problem_line(exc)})"
        ) from None  # fmt: skip


def _check_weights_only(path: Path) -> None:
    """Load the checkpoint once with `weights_only=True` before CoTracker's own loader reads it
    (upstream calls torch.load without that flag): a file holding anything but tensors and
    plain containers is refused before any of its code could run."""
    import torch

    with open(path, "rb") as f:  # (a text file read "not a weights-only checkpoint
        head = f.read(4)  # (KeyError: 105)", as if it held code)
    if not (head.startswith(b"PK\x03\x04") or head.startswith(b"\x80")):
        raise GmvhError(path, "not a torch checkpoint (neither torch.save's zip archive nor "
                        f"its older pickle: it begins {head!r}); not loaded")  # fmt: skip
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


def _run_online(
    predictor: Any, frames: Iterable[np.ndarray], queries: np.ndarray, device: str
) -> Any:
    """Feed RGB frames (H x W x 3 uint8) chunk by chunk; the last call's return (the tracks
    and visibility of every frame so far), (None, None) for no frames."""
    import torch

    step = getattr(predictor, "step", None)
    if not isinstance(step, int | np.integer) or step < 1:
        raise GmvhError(None, f"the CoTracker predictor's step is {step!r}, not a whole number "
                        "of frames (CoTracker's online predictor has one)")  # fmt: skip
    q = torch.from_numpy(queries)[None].to(device)  # B N 3
    buf: list[np.ndarray] = []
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
                    predictor(video_chunk=chunk(2 * step))
            buf.append(frame)
            del buf[: -2 * step]
        if i < 0:
            return None, None
        if first:
            predictor(video_chunk=chunk(2 * step), is_first_step=True, queries=q)
        return predictor(video_chunk=chunk(i % step + step + 1))  # (the tracks so far)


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
    try:
        got = _run_online(predictor, counted, _queries(plan), config.cotracker_device)
    except GmvhError:
        raise
    except Exception as exc:  # noqa: BLE001 - the user's install may raise anything
        raise GmvhError(None, f"CoTracker failed ({problem_line(exc)})") from None
    xy, v = _checked_output(got, t_n, r_n * n_n)
    xy, v = xy.reshape(t_n, r_n, n_n, 2), v.reshape(t_n, r_n, n_n)
    out = BackendOutput.empty(t_n, r_n, n_n)
    started = np.arange(t_n)[:, None] >= plan.row_start_step[None, :]  # T R
    v &= started[..., None] & inside_image(xy, *size, config.border_px)
    v = _end_at_first_loss(v, plan.row_start_step)
    out.points[:] = np.moveaxis(np.where(v[..., None], xy, np.nan), -1, 0)
    out.visible[:] = v
    out.fb_error[:] = np.where(v, np.float32(0.0), np.nan)  # no backward pass: 0 where alive
    out.app_error[:] = np.where(v, np.float32(0.0), np.nan)
    return out


def _as_array(x: Any) -> np.ndarray:
    """A tensor (on any device) or array-like as a numpy array."""
    if hasattr(x, "detach"):
        x = x.detach().cpu()
        if x.dtype.is_floating_point:  # (half and bfloat16 have no numpy twin)
            x = x.float()
        return np.asarray(x.numpy())
    return np.asarray(x)


def _checked_output(got: Any, t_n: int, n_q: int) -> tuple[np.ndarray, np.ndarray]:
    """The predictor's last (tracks, visibility) as float32 [T, N, 2] and bool [T, N], or a
    GmvhError saying what is wrong with them: CoTracker returns B T N 2 tracks and B T N (or
    B T N 1) visibility, a bool or a probability, for every frame it was given."""
    if not (isinstance(got, tuple | list) and len(got) == 2):
        kind = f"a {len(got)}-tuple" if isinstance(got, tuple | list) else type(got).__name__
        raise GmvhError(None, f"CoTracker returned {kind}, not (tracks, visibility)")
    tracks, vis = got
    if tracks is None or vis is None:
        raise GmvhError(None, "CoTracker returned no tracks (clip shorter than one chunk?)")
    xy, v = _as_array(tracks), _as_array(vis)
    if xy.ndim != 4 or xy.shape[0] != 1 or xy.shape[-1] != 2:
        raise GmvhError(None, f"CoTracker returned tracks of shape {xy.shape}, not (1, T, N, 2)")
    xy = xy[0].astype(np.float32)
    v = v.reshape(v.shape[:3]) if v.ndim == 4 and v.shape[-1] == 1 else v
    if v.ndim != 3 or v.shape[0] != 1 or v.shape[1:] != xy.shape[:2]:
        raise GmvhError(None, f"CoTracker returned visibility of shape {v.shape} for tracks of "
                        f"shape (1, {xy.shape[0]}, {xy.shape[1]}, 2)")  # fmt: skip
    v = v[0]
    if xy.shape[1] != n_q:
        raise GmvhError(None, f"CoTracker returned {xy.shape[1]} tracks for {n_q} queries")
    if xy.shape[0] != t_n:
        raise GmvhError(None, f"CoTracker returned tracks of {xy.shape[0]} frames for the "
                        f"{t_n} it was given")  # fmt: skip
    if v.dtype.kind == "f":
        finite = v[np.isfinite(v)]
        if finite.size < v.size or finite.min() < 0 or finite.max() > 1:
            span = f"from {finite.min():.3g} to {finite.max():.3g}" if finite.size else ""
            nan = f"{v.size - finite.size} NaN" if finite.size < v.size else ""
            raise GmvhError(None, "CoTracker returned a visibility that is not a probability "
                            f"({', '.join(w for w in (span, nan) if w)}: logits?); gmvh takes "
                            "a bool or a value in [0, 1]")  # fmt: skip
        v = v > 0.5
    else:
        v = v.astype(bool)
    bad = v & ~np.isfinite(xy).all(-1)
    if bad.any():
        raise GmvhError(None, f"CoTracker returned {int(bad.sum())} visible points that are NaN "
                        "or infinite")  # fmt: skip
    return xy, v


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
