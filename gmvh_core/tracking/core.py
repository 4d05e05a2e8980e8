"""`track_clip`: one clip -> its TrackResult, with the backend chosen by name."""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import logging
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.io import feed_file
from gmvh_core.recording import (
    MAKING_KEYS,
    META_NAME,
    WALL_CLOCK_KEYS,
    Clip,
    load_clip,
)
from gmvh_core.tracking.backend import BackendOutput, Progress
from gmvh_core.tracking.config import TrackConfig, checked
from gmvh_core.tracking.grid import (
    QueryPlan,
    check_grid_fits,
    checked_roi,
    make_plan,
    measure_drift,
    plan_from_result,
    resolve_roi,
    tracked_frames,
)
from gmvh_core.tracking.result import TrackResult, meta_inputs, recording_meta_bytes
from gmvh_core.video import iter_frames, prefetch, probe_video

log = logging.getLogger(__name__)


def cache_key(config: TrackConfig, roi: tuple[int, int, int, int] | None) -> str:
    """Key of a cached result: the config plus an explicit ROI (None: the clip's default)."""
    text = f"{config.key()}|{list(roi) if roi is not None else None}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


INPUTS_VERSION = 2  # of `clip_inputs`, kept with the tracks as "inputs_version"


def clip_inputs(clip: Clip, skip: tuple[str, ...] = MAKING_KEYS) -> str:
    """Fingerprint of what a clip's tracks are made from: its meta.json (without the wall-clock
    times of making it and the code that made it) and video bytes. A cached result is reused
    only for the same inputs (a data set simulated again in place with other settings, or
    another data set's clip of the same name, is tracked anew; one simulated again the same,
    by this gmvh or a newer one, is not)."""
    h = hashlib.sha256()
    h.update(recording_meta_bytes(clip.path, skip))
    h.update(b"|")
    _hash_file(h, clip.video_path)
    return h.hexdigest()[:16]


def same_inputs(kept: str, clip: Clip) -> bool:
    """Whether `kept` (a tracks file's "inputs") is `clip`'s fingerprint, as this gmvh makes it
    or as an earlier one did (with the clip's provenance, on 22-23 Dec 2026; of its files'
    bytes before): tracks cached under those are still the same inputs' (not tracked again on
    upgrade). Each further form is computed only when the one before does not match."""
    return (
        kept == clip_inputs(clip)
        or kept == clip_inputs(clip, skip=WALL_CLOCK_KEYS)
        or kept == legacy_clip_inputs(clip)
    )


def _hash_file(h: Any, path: Path) -> None:
    """Feed a file's bytes to hash `h`, and a separator."""
    feed_file(h, path)
    h.update(b"|")


def legacy_clip_inputs(clip: Clip) -> str:
    """`clip_inputs` as gmvh wrote it before 2026-12-22 (its meta.json's bytes, times and
    all): tracks cached under it are still the same inputs' (not tracked again on upgrade)."""
    h = hashlib.sha256()
    for path in (clip.path / META_NAME, clip.video_path):
        _hash_file(h, path)
    return h.hexdigest()[:16]


def iter_steps(
    clip: Clip, frame_index: np.ndarray, gray: bool
) -> Generator[np.ndarray, None, None]:
    """Decoded frames of the tracked steps, in order; GmvhError if the video ends early."""
    wanted = set(int(i) for i in frame_index)
    last, got = int(frame_index[-1]), 0
    for i, frame in enumerate(prefetch(iter_frames(clip.video_path, 0, last + 1, gray=gray))):
        if i in wanted:
            got += 1
            yield frame
    if got < len(wanted):
        raise GmvhError(
            clip.video_path,
            f"video ends before frame {last} (the end of the tracked phase; "
            f"{got} of {len(wanted)} tracked frames decoded)",
        )


def _gray(frame: np.ndarray) -> np.ndarray:
    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)


def plan_clip(
    clip: Clip, config: TrackConfig, roi: tuple[int, int, int, int] | None, gray: bool = True
) -> tuple[QueryPlan, Steps]:
    """Check the inputs, measure the drift and lay out the grid; the frames from step 0 on."""
    config.validate()
    edge = config.entry_edge or clip.meta.entry_edge
    frame_index = tracked_frames(clip, config)
    info = probe_video(clip.video_path)
    w, h = clip.meta.width, clip.meta.height
    if abs(info.width - w) > 1 or abs(info.height - h) > 1:  # the ROI is checked against meta
        raise GmvhError(
            clip.video_path, f"frames are {info.width}x{info.height}, but {META_NAME} says {w}x{h}"
        )
    box = resolve_roi(clip, config, roi)
    check_grid_fits(box, edge, config, clip.video_path, clip)
    frames = iter_steps(clip, frame_index, gray)
    try:
        k = min(config.reseed_every, config.steps - 1)
        head = list(itertools.islice(frames, k + 1))
        if len(head) < k + 1:
            raise GmvhError(clip.video_path, "video ends inside the tracked phase")
        m = config.grid_rows
        drift = measure_drift(_gray(head[0]), _gray(head[k]), box, edge, k, m) if k else 0.0
        plan = make_plan(config, box, edge, frame_index, drift)
    except BaseException:
        frames.close()  # stops the decoding thread now, not when the traceback is dropped
        raise
    return plan, Steps(head, frames)


class Steps:
    """The frames of the tracked steps: those read already, then the rest of the stream.
    `close()` (also on an unstarted one) stops the decoding thread of the stream."""

    def __init__(self, head: list[np.ndarray], rest: Generator[np.ndarray, None, None]) -> None:
        self._it = itertools.chain(head, rest)
        self._rest = rest

    def __iter__(self) -> Steps:
        return self

    def __next__(self) -> np.ndarray:
        return next(self._it)

    def close(self) -> None:
        self._rest.close()


def run_backend(
    clip: Clip,
    plan: QueryPlan,
    frames: Iterator[np.ndarray] | None,
    config: TrackConfig,
    progress: Progress | None = None,
    predictor: Any = None,
) -> BackendOutput:
    """The chosen backend's tracks of a plan (frames: gray for lk, RGB for cotracker)."""
    size = (clip.meta.width, clip.meta.height)
    if config.backend == "lk":
        from gmvh_core.tracking.lk import track_lk

        assert frames is not None
        return track_lk(frames, plan, config, progress)
    if config.backend == "truth":
        from gmvh_core.tracking.truth import track_truth

        return track_truth(clip.load_truth(), plan, config, size, progress)
    from gmvh_core.tracking.cotracker import load_predictor, track_cotracker

    assert frames is not None
    if predictor is None:
        predictor = load_predictor(
            config.cotracker_checkpoint, config.cotracker_device, config.cotracker_weights
        )
    return track_cotracker(frames, plan, config, size, predictor, progress)


def track_clip(
    clip: Clip | str | Path,
    config: TrackConfig,
    roi: tuple[int, int, int, int] | None = None,
    progress: Progress | None = None,
    predictor: Any = None,
) -> TrackResult:
    """Track one clip's ROI grid through its constant-velocity phase.

    `clip` is a loaded clip or its folder; `roi` (x, y, w, h on the first tracked frame)
    overrides the clip's `roi_px`; `progress` gets the finished fraction; `predictor` injects
    a CoTracker-style online predictor.
    """
    if not isinstance(clip, Clip):
        clip = load_clip(clip)
    config = checked(config)
    roi = checked_roi(roi)
    if config.backend == "cotracker" and predictor is None:
        from gmvh_core.tracking.cotracker import load_predictor

        predictor = load_predictor(
            config.cotracker_checkpoint, config.cotracker_device, config.cotracker_weights
        )
    if config.backend == "truth":
        clip.load_truth()  # fail before decoding anything
    plan, frames = plan_clip(clip, config, roi, gray=config.backend != "cotracker")
    with contextlib.closing(frames):  # a failed backend stops the decoding thread at once
        stream = None if config.backend == "truth" else frames
        try:
            out = run_backend(clip, plan, stream, config, progress, predictor)
        except GmvhError as exc:  # (a backend's own problem, e.g. CoTracker's: name the clip)
            if exc.where is not None:
                raise
            raise GmvhError(clip.video_path, exc.problem) from None
    return _result(clip, plan, out, config, cache_key(config, roi))


def _result(clip: Clip, plan: QueryPlan, out: BackendOutput, config: TrackConfig, key: str):
    meta = {
        **config.to_json(),
        "key": key,
        "inputs": clip_inputs(clip),
        "inputs_version": INPUTS_VERSION,
        "meta_inputs": meta_inputs(clip.path),
        "clip": clip.key,
        "image_size": [clip.meta.width, clip.meta.height],
        "entry_edge": plan.entry_edge,
        "spacing_px": round(plan.spacing_px, 4),
        "drift_px_per_step": round(plan.drift_px, 4),
    }
    result = TrackResult(
        points=out.points,
        visible=out.visible,
        frame_index=plan.frame_index,
        row_start_step=plan.row_start_step,
        fb_error=out.fb_error,
        app_error=out.app_error,
        roi=np.asarray(plan.roi, dtype=np.int32),
        config=meta,
    )
    result.validate(clip.path)
    return result


def truth_like(clip: Clip, result: TrackResult) -> TrackResult:
    """True tracks of exactly the query points (and steps) of `result` (synthetic clips)."""
    from gmvh_core.tracking.truth import track_truth

    cfg = TrackConfig.from_json(result.config).with_(backend="truth")
    r = result.roi
    plan = QueryPlan(
        roi=(int(r[0]), int(r[1]), int(r[2]), int(r[3])),
        entry_edge=str(result.config.get("entry_edge", clip.meta.entry_edge)),
        frame_index=result.frame_index,
        row_start_step=result.row_start_step,
        query_xy=plan_from_result(result.points, result.row_start_step),
        spacing_px=float(result.config.get("spacing_px", 0.0)),
        drift_px=float(result.config.get("drift_px_per_step", 0.0)),
    )
    out = track_truth(clip.load_truth(), plan, cfg, (clip.meta.width, clip.meta.height))
    return _result(clip, plan, out, cfg, "truth-of-" + str(result.config.get("key")))
