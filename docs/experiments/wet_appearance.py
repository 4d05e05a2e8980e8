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

Every 10th frame is read. It prints the pore share at the first frame and its largest value,
and the slope, for each clip.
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


def frames(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as c:
        return [
            f.to_ndarray(format="rgb24") for i, f in enumerate(c.decode(video=0)) if i % EVERY == 0
        ]


def stats(clip: Path) -> tuple[float, float, float]:
    """(pore share at frame 0, largest pore share, median 90th-percentile surface slope)."""
    meta = json.loads((clip / "meta.json").read_text(encoding="utf-8"))
    x, y, w, h = meta["roi_px"]
    imgs = frames(clip / "video.mp4")
    backdrop = np.median(imgs[0][:20].reshape(-1, 3).astype(np.float32), axis=0)
    pores, slopes = [], []
    for img in imgs:
        gap = np.linalg.norm(img.astype(np.float32) - backdrop, axis=2) < BACKDROP_LEVELS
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
    return float(pores[0]), float(max(pores)), float(np.median(slopes[3:]))


def main(clips: list[str]) -> None:
    for clip in clips:
        path = Path(clip)
        p0, p_max, slope = stats(path)
        print(
            f"{path.parent.name}/{path.name}: pore share {p0:.3f} at frame 0, "
            f"{p_max:.3f} at most; surface slope p90 {slope:.2f}"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
