"""The ROI grid and its re-seeding schedule: which point is queried where and when.

A row is a line of n points parallel to the entry edge (the image edge where new grains enter
as the camera advances). The m initial rows fill the ROI from the entry edge inward; every k
steps a new row is seeded at the entry edge, until there are m + dm rows. Rows are ordered so
that the row index grows against the drift: row 0 is the deepest initial row, the last row is
the last one seeded at the entry edge.

Row spacing. "roi" (the default): ROI depth / m, so the m initial rows sample the ROI as an
m x n grid (as the paper does) and cover all of it from the first step; every added row is
seeded at the entry edge, so added rows are spaced by k x the actual inflow and stay evenly
spaced among themselves. "drift": k x the inflow per step measured on the clip (LK of a probe
grid in the entry-edge strip between steps 0 and k), clipped to [min_cell_px, ROI depth / m],
so initial rows are spaced like the added ones. Why "roi" by default: in the simulator's
default ROI (the failure wedge in front of the probe) the inflow is only 0.1-0.9 px per frame
(grains are pushed along), so k x drift is under 4 px and "drift" would squeeze the 11 initial
rows into the first ~44 px of a 120 px ROI, leaving most of it untracked at the start.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.recording import META_NAME, Clip, check_roi
from gmvh_core.tracking.config import TrackConfig

log = logging.getLogger(__name__)

# inward unit direction (from the entry edge into the ROI) per entry edge
INWARD = {"right": (-1.0, 0.0), "left": (1.0, 0.0), "top": (0.0, 1.0), "bottom": (0.0, -1.0)}


@dataclass
class QueryPlan:
    """Where and when every point of the grid is seeded. R rows, N points, T steps."""

    roi: tuple[int, int, int, int]  # x, y, w, h pixels of the first tracked frame
    entry_edge: str  # "right", "left", "top" or "bottom"
    frame_index: np.ndarray  # int32 [T] video frame of each step
    row_start_step: np.ndarray  # int32 [R] step at which each row is seeded
    query_xy: np.ndarray  # float32 [R, N, 2] position of each point at its row's start step
    spacing_px: float  # distance between rows (px)
    drift_px: float  # measured drift per step towards the inside of the ROI (px)

    @property
    def n_steps(self) -> int:
        return int(self.frame_index.shape[0])


def tracked_frames(clip: Clip, config: TrackConfig) -> np.ndarray:
    """Video frame of each step: [T] int32 inside the constant-velocity phase, or GmvhError.

    `frame_stride` 0 picks the largest stride that fits `steps` into the phase (real videos at
    a higher frame rate than the 300-frame synthetic clips).
    """
    first, stop = clip.meta.phase_frames()
    n_phase = stop - first
    if n_phase <= 0:
        raise GmvhError(
            clip.path / META_NAME,
            f"phase {clip.meta.phase_start_s:.3f}..{clip.meta.phase_end_s:.3f} s holds no frame "
            f"of the video ({clip.meta.n_frames} frames at {clip.meta.fps:g} fps)",
        )
    # (as `gmvh ingest` places it: the end up to a frame past the last one; a phase_end_s of
    # 100 in a 1.3 s clip was tracked over the frames there were)
    meta, frame_s = clip.meta, 1.0 / clip.meta.fps
    video_end = meta.video_start_s + meta.n_frames * frame_s
    if meta.phase_end_s > video_end + 1e-6 or meta.phase_start_s < meta.video_start_s - 1e-6:
        raise GmvhError(
            clip.path / META_NAME,
            f"phase {meta.phase_start_s:.3f}..{meta.phase_end_s:.3f} s runs outside the video "
            f"({meta.video_start_s:.3f}..{video_end:.3f} s: {meta.n_frames} frames at "
            f"{meta.fps:g} fps)",
        )
    stride = config.frame_stride or max(n_phase // config.steps, 1)
    need = config.steps * stride
    if n_phase < need:
        raw = clip.meta.extra.get("ingest")
        ingest: dict[str, Any] = raw if isinstance(raw, dict) else {}
        video: dict[str, Any] = ingest["video"] if isinstance(ingest.get("video"), dict) else {}
        kept = ingest.get("source_frames")
        whole = video.get("frames")
        cut = (isinstance(kept, list) and len(kept) == 2
               and all(isinstance(v, int) for v in kept)
               and (kept[0] > 0 or (isinstance(whole, int) and kept[1] < whole)))  # fmt: skip
        if isinstance(whole, int) and 0 < whole < need:  # (no phase and no longer part would
            # do: a 20-frame video was told to give the phase)
            fix = (f"a recording of {whole} frames in all: record a longer drag, or at a "
                   "higher frame rate, or leave the clip out of the data set")  # fmt: skip
        elif ingest.get("phase_detected") and not cut:  # (the whole recording was ingested: its
            # phase was found too short from the force, often a late start on a short record)
            fix = ("a recording whose phase was detected from its force: give the phase, "
                   "`gmvh ingest ... --phase-start-s A --phase-end-s B --overwrite`, or leave "
                   "the clip out of the data set")  # fmt: skip
        elif ingest.get("phase_detected"):
            fix = ("a part of a recording, its phase detected from its force: ingest a longer "
                   "part of it, or give the phase (--phase-start-s, --phase-end-s)")  # fmt: skip
        elif ingest:
            fix = "a recording: ingest a longer part of it, or leave the clip out of the data set"
        else:
            fix = ("simulated clips: `gmvh track --preset tiny` for clips of `gmvh simulate "
                   "--preset tiny` (40 frames), or simulate more --frames")  # fmt: skip
        raise GmvhError(
            clip.video_path,
            f"constant-velocity phase has {n_phase} frames ({first}..{stop - 1}) but tracking "
            f"needs steps x frame_stride = {config.steps} x {stride} = {need} ({fix})",
        )
    return (first + np.arange(config.steps) * stride).astype(np.int32)


def checked_roi(roi: Any) -> tuple[int, int, int, int] | None:
    """A given ROI as four whole pixel numbers (x, y, w, h), or a GmvhError: a script's
    (10.5, 0, 100, 100) was cut to 10 without a word, and three numbers were a ValueError."""
    if roi is None:
        return None
    try:
        values = [float(v) for v in roi]
    except (TypeError, ValueError):
        values = []
    if len(values) != 4 or not all(math.isfinite(v) and v == int(v) for v in values):
        raise GmvhError(None, f"roi must be four whole pixel numbers x, y, w, h, not {roi!r}")
    x, y, w, h = (int(v) for v in values)
    return x, y, w, h


def resolve_roi(
    clip: Clip, config: TrackConfig, roi: tuple[int, int, int, int] | None
) -> tuple[int, int, int, int]:
    """The ROI to track: given, else the clip's `roi_px`, else the entry half of the frame."""
    m = clip.meta
    where = clip.video_path  # a given ROI is checked against the video's frame
    if roi is None and m.roi_px is not None:
        roi = (int(m.roi_px[0]), int(m.roi_px[1]), int(m.roi_px[2]), int(m.roi_px[3]))
        where = clip.path / "meta.json"  # its roi_px
    if roi is None:
        edge = config.entry_edge or m.entry_edge
        w, h, mx, my = m.width, m.height, m.width // 20, m.height // 20
        roi = {
            "right": (w // 2, my, w // 2 - mx, h - 2 * my),
            "left": (mx, my, w // 2 - mx, h - 2 * my),
            "top": (mx, my, w - 2 * mx, h // 2 - my),
            "bottom": (mx, h // 2, w - 2 * mx, h // 2 - my),
        }[edge]
    check_roi(roi, m.width, m.height, where)
    return roi


def _depth_and_across(roi: tuple[int, int, int, int], edge: str) -> tuple[float, float]:
    _, _, w, h = roi
    return (float(w), float(h)) if edge in ("right", "left") else (float(h), float(w))


def check_grid_fits(
    roi: tuple[int, int, int, int],
    edge: str,
    config: TrackConfig,
    where: object,
    clip: Clip | None = None,
) -> None:
    depth, across = _depth_and_across(roi, edge)
    m, n, cell = config.grid_rows, config.grid_cols, config.min_cell_px
    if depth / m < cell or across / n < cell:
        source = _source_pixels(clip, roi, m, n, cell)
        raise GmvhError(
            str(where),
            f"ROI {roi[2]}x{roi[3]} is too small for a {m} x {n} grid "
            f"(needs at least {cell:g} px per cell: {math.ceil(m * cell)} px deep, "
            f"{math.ceil(n * cell)} px across the {edge} edge){source}",
        )


def _source_pixels(clip: Clip | None, roi: tuple[int, int, int, int], m: int, n: int,
                   cell: float) -> str:  # fmt: skip
    """For a clip whose ROI was given in a larger source video's pixels and scaled down at
    ingest: the same said in those pixels (the user's 40x40 of a 4K video read as "ROI 7x7",
    and a retry at the 48 px it named refused again). "" for any other clip or ROI."""
    extra = clip.meta.extra.get("ingest") if clip is not None else None
    if not isinstance(extra, dict) or clip is None or clip.meta.roi_px is None:
        return ""
    video, given = extra.get("video"), extra.get("roi_source_px")
    scale = video.get("scale") if isinstance(video, dict) else None
    own = tuple(int(v) for v in clip.meta.roi_px) == tuple(roi)
    if not own or not isinstance(given, list) or len(given) != 4 or not isinstance(
        scale, (int, float)) or not 0 < scale < 1:  # fmt: skip
        return ""
    return (f"; in the source video's pixels, which ingest scaled by {scale:.3g}: the ROI given "
            f"is {given[2]}x{given[3]}, and the grid needs about {math.ceil(m * cell / scale)} "
            f"px deep, {math.ceil(n * cell / scale)} px across")  # fmt: skip


def measure_drift(
    frame0: np.ndarray, frame_k: np.ndarray, roi: tuple, edge: str, k: int, rows: int
) -> float:
    """Drift per step (px) towards the inside of the ROI where new grains enter: the median
    LK displacement (forward-backward checked) of a probe grid in the entry-edge strip (one
    ROI cell deep) from step 0 to step k; 0 if nothing there can be followed."""
    depth, _ = _depth_and_across(roi, edge)
    cell = depth / rows
    probe = row_positions(roi, edge, 16, np.linspace(0.1, 1.0, 4) * cell).reshape(-1, 1, 2)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(frame0, frame_k, probe, None, winSize=(15, 15), maxLevel=3)
    pb, stb, _ = cv2.calcOpticalFlowPyrLK(frame_k, frame0, p1, None, winSize=(15, 15), maxLevel=3)
    ok = (st.ravel() == 1) & (stb.ravel() == 1) & (np.linalg.norm(pb - probe, axis=2).ravel() < 1)
    if ok.sum() < 4:
        return 0.0
    ix, iy = INWARD[edge]
    d = (p1 - probe).reshape(-1, 2)[ok]
    return float(np.median(d[:, 0] * ix + d[:, 1] * iy)) / k


def row_positions(roi: tuple, edge: str, n: int, depth_px: np.ndarray) -> np.ndarray:
    """Points of rows at `depth_px` [R] from the entry edge: float32 [R, N, 2]."""
    x, y, w, h = (float(v) for v in roi)
    across = (np.arange(n) + 0.5) / n  # [N] fraction along the edge
    d = np.asarray(depth_px, dtype=np.float64)[:, None]  # [R, 1]
    out = np.empty((d.shape[0], n, 2), dtype=np.float64)
    if edge in ("right", "left"):
        out[..., 0] = x + w - d if edge == "right" else x + d
        out[..., 1] = y + across[None, :] * h
    else:
        out[..., 0] = x + across[None, :] * w
        out[..., 1] = y + d if edge == "top" else y + h - d
    return out.astype(np.float32)


def make_plan(
    config: TrackConfig,
    roi: tuple[int, int, int, int],
    edge: str,
    frame_index: np.ndarray,
    drift_px: float,
) -> QueryPlan:
    """The grid and schedule for one clip, given its ROI, entry edge and measured drift."""
    m, dm, k = config.grid_rows, config.extra_rows, config.reseed_every
    depth, _ = _depth_and_across(roi, edge)
    if config.row_spacing == "drift":
        spacing = float(np.clip(k * drift_px, config.min_cell_px, depth / m))
    else:
        spacing = depth / m
    starts = np.concatenate([np.zeros(m), (np.arange(dm) + 1) * k]).astype(np.int32)
    row_depth = np.concatenate([(m - 1 - np.arange(m)) * spacing, np.zeros(dm)]) + spacing / 2
    queries = row_positions(roi, edge, config.grid_cols, row_depth)
    log.debug("grid spacing %.2f px, drift %.3f px/step", spacing, drift_px)
    return QueryPlan(
        roi=roi,
        entry_edge=edge,
        frame_index=np.asarray(frame_index, dtype=np.int32),
        row_start_step=starts,
        query_xy=queries,
        spacing_px=spacing,
        drift_px=drift_px,
    )


def plan_from_result(points: np.ndarray, row_start_step: np.ndarray) -> np.ndarray:
    """Query points of a result: each row's positions at its start step, float32 [R, N, 2]."""
    rows = np.arange(row_start_step.shape[0])
    return np.moveaxis(points[:, row_start_step, rows, :], 0, -1).astype(np.float32)
