"""Does the wet sand look different in the video, where its motion does not? Two statistics of
the frames alone, per clip.

Usage: python docs/experiments/wet_appearance.py CLIP [CLIP ...]   (clip folders)

- `pore share`: the share of the bed inside the clip's ROI (below its surface) that shows the
  backdrop through gaps between grains. The backdrop colour is the median of the top 20 rows of
  the first frame (above the bed); a pixel within 25 RGB levels of it is a gap. Cohesive sand
  can hold open pores and cracks that dry sand cannot.
- `surface slope`: the bed surface (the first grain row in each column from the ROI's left edge
  to the frame's right edge, smoothed over 4 px) and the 90th percentile of its |slope|, median
  over frames: cohesion can hold faces steeper than the angle of repose.

- `big holes`: the backdrop's connected pieces below the bed surface from the ROI's left edge
  to the frame's right edge (12 px below the surface, 4-connected, at least 3 px) that are at
  least 20 times the clip's median piece: open holes and cracks, not a packing's pores (the
  median piece is a pore, so the count does not depend on the grain size). Median over the
  frames read from the first quarter of the clip on.

Every 10th frame is read. It prints the pore share at the first frame and its largest value,
the slope and the big holes, for each clip.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import av
import cv2
import numpy as np

BACKDROP_LEVELS = 25.0  # RGB distance to the backdrop colour that counts as a gap
EVERY = 10  # frames
HOLE_X_MEDIAN = 20.0  # a piece of backdrop this many times the median piece is a hole


def frames(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as c:
        return [
            f.to_ndarray(format="rgb24") for i, f in enumerate(c.decode(video=0)) if i % EVERY == 0
        ]


def big_holes(gap: np.ndarray, x: int) -> int:
    """Pieces of backdrop (gap: bool [H, W]) below the surface right of x, of at least
    HOLE_X_MEDIAN times the median piece."""
    region = gap[:, x:]
    surface = np.argmax(~region, axis=0)
    below = np.arange(region.shape[0])[:, None] > surface[None, :] + 12
    below[-10:] = False  # the frame's bottom edge
    _, _, st, _ = cv2.connectedComponentsWithStats(
        (region & below).astype(np.uint8), connectivity=4
    )
    area = st[1:, cv2.CC_STAT_AREA].astype(float)
    area = area[area >= 3]
    return int((area >= HOLE_X_MEDIAN * np.median(area)).sum()) if len(area) >= 5 else 0


def stats(clip: Path) -> tuple[float, float, float, float]:
    """(pore share at frame 0, largest pore share, median 90th-percentile surface slope, median
    number of big holes)."""
    meta = json.loads((clip / "meta.json").read_text(encoding="utf-8"))
    x, y, w, h = meta["roi_px"]
    imgs = frames(clip / "video.mp4")
    backdrop = np.median(imgs[0][:20].reshape(-1, 3).astype(np.float32), axis=0)
    pores, slopes, holes = [], [], []
    for i, img in enumerate(imgs):
        gap = np.linalg.norm(img.astype(np.float32) - backdrop, axis=2) < BACKDROP_LEVELS
        if i >= len(imgs) // 4:
            holes.append(big_holes(gap, x))
        roi = gap[y : y + h, x : x + w]
        surface = np.argmax(~roi, axis=0)  # first grain row of each ROI column
        bed = np.arange(h)[:, None] > surface[None, :] + 8
        pores.append((roi & bed).sum() / max(int(bed.sum()), 1))
        grain = cv2.morphologyEx((~gap).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((9, 9)))
        cols = grain[:, x : img.shape[1] - 10]
        top = np.argmax(cols, axis=0).astype(float)
        top[~cols.any(0)] = np.nan
        smooth = cv2.GaussianBlur(top[None], (0, 0), 4)[0]
        slopes.append(float(np.nanpercentile(np.abs(np.gradient(smooth)), 90)))
    return float(pores[0]), float(max(pores)), float(np.median(slopes[3:])), float(np.median(holes))


def main(clips: list[str]) -> None:
    for clip in clips:
        path = Path(clip)
        p0, p_max, slope, holes = stats(path)
        print(
            f"{path.parent.name}/{path.name}: pore share {p0:.3f} at frame 0, "
            f"{p_max:.3f} at most; surface slope p90 {slope:.2f}; big holes {holes:.1f}"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
