"""Appearance statistics of a clip's video, for the video-alone part of the OOD score.

One statistic, `log_pore_share`: the log of the share of the bed inside the tracking ROI that
shows the backdrop through gaps between grains, median over every `EVERY`-th tracked frame.
The backdrop colour is the median of the top `BACKDROP_ROWS` rows of the first tracked frame
(above the bed); a pixel within `BACKDROP_LEVELS` RGB levels of it is a gap. The bed starts
`BELOW_SURFACE_PX` below its surface (the first non-backdrop row of each ROI column) and ends at
the ROI's bottom.

Why: cohesion holds open pores that a cohesionless bed of the same grains closes. Measured on
simulated clips (180 frames, 10 seen materials x 10 clips, the tracking ROI): dry sand 0.009 to
0.015, millet 0.004 to 0.009, the seen materials 0 (the oily crushed peanut) to 0.24 (in-shell
peanut). The share depends on grain shape and size, so the OOD score judges it against the
clips whose latent is nearest (ood.py), not against all seen clips.

The statistic needs a plain backdrop above the bed, as the simulator renders and a lab rig
can have. Where the top rows are not plain (median deviation from their median colour over
`PLAIN_LEVELS`) or the ROI holds no bed, it is NaN and the appearance part is unknown.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gmvh_core.video import iter_frames

APPEARANCE_FEATURES = ("log_pore_share",)
BACKDROP_ROWS = 20  # top rows of the first tracked frame: the backdrop above the bed
BACKDROP_LEVELS = 25.0  # RGB distance to the backdrop colour that counts as a gap
PLAIN_LEVELS = 8.0  # backdrop rows deviating more than this (median, RGB levels): not plain
BELOW_SURFACE_PX = 12  # the bed starts this far below the first grain row of each column
EVERY = 10  # every 10th tracked frame is read
SHARE_FLOOR = 1e-3  # log(share + floor): a bed with no visible gap stays finite
MIN_BED_PX = 500  # fewer bed pixels in the ROI than this: NaN


def backdrop_colour(frame: np.ndarray) -> np.ndarray | None:
    """The backdrop's RGB colour [3] from the top rows of a frame [H, W, 3], or None when those
    rows are not plain."""
    top = frame[:BACKDROP_ROWS].reshape(-1, 3).astype(np.float32)
    colour = np.median(top, axis=0)
    if float(np.median(np.abs(top - colour))) > PLAIN_LEVELS:
        return None
    return colour


def pore_share(frame: np.ndarray, roi: np.ndarray, backdrop: np.ndarray) -> float:
    """Share of the bed inside roi (x, y, w, h) of frame [H, W, 3] that shows the backdrop
    colour [3]; NaN when the ROI holds too little bed."""
    x, y, w, h = (int(v) for v in roi)
    crop = frame[:, x : x + w].astype(np.float32)  # H w 3: each column from the frame's top
    gap = np.linalg.norm(crop - backdrop, axis=2) < BACKDROP_LEVELS
    grains = ~gap
    # first grain row of each column [w]; a column with no grain has no bed
    surface = np.where(grains.any(axis=0), np.argmax(grains, axis=0), frame.shape[0])
    rows = np.arange(frame.shape[0])[:, None]
    bed = (rows > surface[None, :] + BELOW_SURFACE_PX) & (rows >= y) & (rows < y + h)
    n_bed = int(bed.sum())
    return float((gap & bed).sum() / n_bed) if n_bed >= MIN_BED_PX else math.nan


def clip_appearance(video: str | Path, roi: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """APPEARANCE_FEATURES [1] of a clip's video over its tracked frames (frame_index [T]);
    NaN when the backdrop is not plain or the ROI holds no bed."""
    first, last = int(frame_index[0]), int(frame_index[-1])
    wanted = set(range(first, last + 1, EVERY))
    backdrop, shares = None, []
    for i, frame in enumerate(iter_frames(video, first, last + 1), start=first):
        if i == first:
            backdrop = backdrop_colour(frame)
            if backdrop is None:
                return np.full(len(APPEARANCE_FEATURES), np.nan)
        if i in wanted and backdrop is not None:
            shares.append(pore_share(frame, roi, backdrop))
    s = np.asarray(shares, dtype=float)
    if not np.isfinite(s).any():
        return np.full(len(APPEARANCE_FEATURES), np.nan)
    return np.array([math.log(float(np.nanmedian(s)) + SHARE_FLOOR)])
