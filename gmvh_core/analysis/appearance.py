"""Appearance statistics of a clip's video, for the video-alone part of the OOD score.

One statistic, `hole_growth`: how much the number of holes in the bed ahead of the probe grows
during the drag, log(1 + holes late) - log(1 + holes early), where a hole is a connected piece
(8-connected) of backdrop-coloured pixels at least as large as one cell of the tracking grid
(the grid spacing squared), and early / late are the medians over the first / last third of
the frames read (every `EVERY`-th tracked frame). The backdrop colour is the median of the top
`BACKDROP_ROWS` rows of the first tracked frame (above the bed); a pixel within
`BACKDROP_LEVELS` RGB levels of it is backdrop. The region is the ROI widened to the frame's
edge on the side new grains enter from (left or right: ahead of the probe), from
`BELOW_SURFACE_PX` below the bed's surface (the first non-backdrop row of each column) to the
ROI's bottom.

Why: a cohesive (wet) bed cracks open ahead of the probe as the drag goes on, where a
cohesionless bed closes every gap larger than a pore. The count itself depends on grain shape
and size (large, angular grains leave gaps as large as a grid cell between them from the
start), its growth much less; the OOD score judges it together with the latent (ood.py).
Measured (docs/experiments/ood_video_alone.py; simulated 180-frame clips, 8 to 12 training
clips per material): the 10 seen materials' training clips read -0.89 to 1.79 (glass beads
the highest), the wet `beach_near` sand 2.80 (median of 6 clips), `beach_far` 0.35.

The statistic needs a plain backdrop above the bed, as the simulator renders and a lab rig
can have. Where the top rows are not plain (median deviation from their median colour over
`PLAIN_LEVELS`) or the region holds too little bed, it is NaN and the appearance part is
unknown.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from gmvh_core.tracking.result import TrackResult
from gmvh_core.video import iter_frames

APPEARANCE_FEATURES = ("hole_growth",)
BACKDROP_ROWS = 20  # top rows of the first tracked frame: the backdrop above the bed
BACKDROP_LEVELS = 25.0  # RGB distance to the backdrop colour that counts as backdrop
PLAIN_LEVELS = 8.0  # backdrop rows deviating more than this (median, RGB levels): not plain
BELOW_SURFACE_PX = 12  # the bed starts this far below the first grain row of each column
EVERY = 15  # every 15th tracked frame is read
MIN_BED_PX = 500  # fewer bed pixels in the region than this: NaN


def backdrop_colour(frame: np.ndarray) -> np.ndarray | None:
    """The backdrop's RGB colour [3] from the top rows of a frame [H, W, 3], or None when those
    rows are not plain."""
    top = frame[:BACKDROP_ROWS].reshape(-1, 3).astype(np.float32)
    colour = np.median(top, axis=0)
    if float(np.median(np.abs(top - colour))) > PLAIN_LEVELS:
        return None
    return colour


def region_columns(roi: np.ndarray, width: int, entry_edge: str | None) -> tuple[int, int]:
    """Columns [x0, x1) of the region: the ROI widened to the frame's edge on the entry side."""
    x, w = int(roi[0]), int(roi[2])
    if entry_edge == "right":
        return x, width
    if entry_edge == "left":
        return 0, x + w
    return x, x + w


def count_holes(
    frame: np.ndarray, roi: np.ndarray, backdrop: np.ndarray, cols: tuple[int, int],
    min_area: float,
) -> float:  # fmt: skip
    """Holes (backdrop pieces of at least min_area px) in the bed of frame [H, W, 3] within
    columns `cols` down to the ROI (x, y, w, h)'s bottom; NaN when too little bed is there."""
    crop = frame[:, cols[0] : cols[1]].astype(np.float32)  # H w 3: columns from the frame's top
    gap = np.linalg.norm(crop - backdrop, axis=2) < BACKDROP_LEVELS
    grains = ~gap
    # first grain row of each column [w]; a column with no grain has no bed
    surface = np.where(grains.any(axis=0), np.argmax(grains, axis=0), frame.shape[0])
    rows = np.arange(frame.shape[0])[:, None]
    bed = (rows > surface[None, :] + BELOW_SURFACE_PX) & (rows < int(roi[1]) + int(roi[3]))
    if int(bed.sum()) < MIN_BED_PX:
        return math.nan
    _, _, stats, _ = cv2.connectedComponentsWithStats((gap & bed).astype(np.uint8), connectivity=8)
    return float((stats[1:, cv2.CC_STAT_AREA] >= min_area).sum())


def clip_appearance(
    video: str | Path, roi: np.ndarray, frame_index: np.ndarray, cell_px: float,
    entry_edge: str | None,
) -> np.ndarray:  # fmt: skip
    """APPEARANCE_FEATURES [1] of a clip's video over its tracked frames (frame_index [T]),
    with holes of at least one grid cell (cell_px squared); NaN when the backdrop is not plain
    or the region holds no bed."""
    first, last = int(frame_index[0]), int(frame_index[-1])
    nan = np.full(len(APPEARANCE_FEATURES), np.nan)
    frames = iter_frames(video, first, last + 1, step=EVERY)
    head = next(frames, None)
    backdrop = None if head is None else backdrop_colour(head)
    if head is None or backdrop is None:
        return nan
    cols = region_columns(roi, head.shape[1], entry_edge)
    counts = [count_holes(f, roi, backdrop, cols, cell_px**2) for f in (head, *frames)]
    third = max(len(counts) // 3, 1)
    early, late = np.asarray(counts[:third]), np.asarray(counts[-third:])
    if not (np.isfinite(early).any() and np.isfinite(late).any()):
        return nan
    return np.array([math.log1p(np.nanmedian(late)) - math.log1p(np.nanmedian(early))])


def track_appearance(video: str | Path, tracks: TrackResult, clip_edge: str | None) -> np.ndarray:
    """clip_appearance of a clip's video over its tracks' ROI, frames, grid spacing (the ROI's
    width over its points per row less one) and entry edge (the clip's, `clip_edge`, where the
    tracks do not record one): [A]."""
    cell = float(tracks.roi[2]) / max(tracks.points.shape[3] - 1, 1)
    edge = tracks.config.get("entry_edge") or clip_edge
    return clip_appearance(video, tracks.roi, tracks.frame_index, cell, edge)
