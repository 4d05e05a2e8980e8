"""Does a simulated bed crack open? Count the voids inside it, ahead of the probe.

Usage: python docs/experiments/wet_cracks.py CLIP [CLIP ...]   (synthetic clip folders)

For frames 0, 150 and the last, it draws the clip's true grains (truth.npz) into an id map and
counts the holes between grains, below the bed's surface and ahead of the probe, larger than
two mean grain areas and not touching the image border: open cracks, not the pores of a
packing. It prints the count and the holes' share of that region for each frame.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from gmvh_core.sim.raster import draw_grains
from gmvh_core.sim.render import drawn_outlines


def voids(truth: dict[str, np.ndarray], f: int, height: int, width: int) -> tuple[int, float]:
    """(holes larger than two grain areas, their share of the bed region) at frame f."""
    rad = truth["grain_radius_px"]
    outline, n_verts = drawn_outlines(truth["grain_vertices"])
    ids = np.zeros((height, width), np.uint16)
    canvas = np.zeros((height, width, 3), np.uint8)
    tiles = np.zeros((len(rad), 16, 16, 3), np.uint8)
    args = truth["grain_xy"][f], truth["grain_angle"][f], truth["grain_visible"][f]
    draw_grains(canvas, ids, *args, outline, n_verts, rad, tiles, False)
    x0 = int(truth["probe_box_px"][f][2]) + 4  # ahead of the probe
    covered = ids[:, x0:] > 0
    surface = np.argmax(covered, axis=0)  # first grain row of each column
    bed = np.arange(height)[:, None] > surface[None, :] + 2 * rad.mean()
    hole = (~covered & bed).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(hole, connectivity=4)
    big = 2 * np.pi * rad.mean() ** 2
    count, area = 0, 0
    for k in range(1, n):
        x, y, w, h, a = stats[k]
        touches = x == 0 or y == 0 or x + w >= hole.shape[1] or y + h >= hole.shape[0]
        if a >= big and not touches:
            count, area = count + 1, area + int(a)
    return count, area / max(int(bed.sum()), 1)


def main(clips: list[str]) -> None:
    for clip in clips:
        path = Path(clip)
        with np.load(path / "truth.npz") as z:
            truth = {k: z[k] for k in z.files}
        meta = json.loads((path / "meta.json").read_text(encoding="utf-8"))
        n_frames = len(truth["frame_t_s"])
        parts = []
        for f in (0, min(150, n_frames - 1), n_frames - 1):
            count, share = voids(truth, f, int(meta["height"]), int(meta["width"]))
            parts.append(f"frame {f}: {count} voids ({100 * share:.1f}%)")
        print(f"{path.parent.name}/{path.name}: " + "; ".join(parts))


if __name__ == "__main__":
    main(sys.argv[1:])
