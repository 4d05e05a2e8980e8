"""Compiled (Numba) grain rasterizer: one pass per frame draws every visible grain's sprite.

For each visible grain in order (later grains cover earlier ones) it walks the rows of its
turned outline, finds the row's span inside the convex outline, and writes each pixel's colour
from the grain's sprite (nearest texel, or bilinear) and the grain's id. It replaced an id map
filled polygon by polygon, per-pixel affine maps and a remap: three passes over the image and
a Python call per grain (a millet clip's frames: 3.3 -> 1.3 s).

Pixel centres are at integer coordinates (OpenCV's convention); a pixel is inside when its
centre is inside the outline grown by GROW.
"""

from __future__ import annotations

import math

import numpy as np

from gmvh_core.jit import njit

# outlines grow by this much (px), as OpenCV's polygon fill, which also draws the edge pixels,
# does: at 0.7 the covered area of a millet frame is within 0.5% of that fill's, and 96-97% of
# the pixels carry the same id
GROW = 0.7


@njit(nogil=True, inline="always")
def _bilinear(
    tiles: np.ndarray, g: int, u: float, v: float, frame: np.ndarray, y: int, x: int
) -> None:
    """frame[y, x] = grain g's sprite colour at texel (u, v) (texel centres at integers)."""
    n_y, n_x = tiles.shape[1], tiles.shape[2]
    u0, v0 = math.floor(u), math.floor(v)
    fu, fv = u - u0, v - v0
    x0 = min(max(int(u0), 0), n_x - 1)
    x1 = min(max(int(u0) + 1, 0), n_x - 1)
    y0 = min(max(int(v0), 0), n_y - 1)
    y1 = min(max(int(v0) + 1, 0), n_y - 1)
    for c in range(3):
        top = tiles[g, y0, x0, c] * (1 - fu) + tiles[g, y0, x1, c] * fu
        bot = tiles[g, y1, x0, c] * (1 - fu) + tiles[g, y1, x1, c] * fu
        frame[y, x, c] = min(max(int(top * (1 - fv) + bot * fv + 0.5), 0), 255)


@njit(nogil=True, fastmath=True, error_model="numpy")
def draw_grains(
    frame: np.ndarray,
    ids: np.ndarray,
    xy: np.ndarray,
    ang: np.ndarray,
    vis: np.ndarray,
    verts: np.ndarray,
    n_verts: np.ndarray,
    rad: np.ndarray,
    tiles: np.ndarray,
    linear: bool,
) -> None:
    """Draw the visible grains into `frame` (uint8 [H, W, 3]) and their 1-based index into
    `ids` (uint16 [H, W], 0 where no grain).

    xy [G, 2] centres and ang [G] angles in the image (px, rad); verts [G, V, 2] outlines in
    grain-local px, of which the first n_verts [G] are drawn (the rest pad); rad [G] bounding
    radii; tiles [G, S, S, 3] each grain's sprite (one contiguous block per grain: a grain's
    texels stay together in memory).
    """
    h, w = ids.shape
    n_max = verts.shape[1]
    px = np.empty(n_max)
    py = np.empty(n_max)
    e_lo = np.empty(n_max)  # each edge's lowest y, the x there and dx/dy
    e_hi = np.empty(n_max)
    e_x = np.empty(n_max)
    e_m = np.empty(n_max)
    n_y, n_x = tiles.shape[1], tiles.shape[2]
    half = n_x / 2
    for g in range(xy.shape[0]):
        if not vis[g]:
            continue
        cx, cy = xy[g, 0], xy[g, 1]
        c, s = math.cos(ang[g]), math.sin(ang[g])
        y_lo, y_hi = 1e30, -1e30
        n_v = n_verts[g]
        for k in range(n_v):
            vx, vy = verts[g, k, 0], verts[g, k, 1]
            px[k] = c * vx - s * vy + cx
            py[k] = s * vx + c * vy + cy
            y_lo, y_hi = min(y_lo, py[k]), max(y_hi, py[k])
        for k in range(n_v):
            k2 = k + 1 if k + 1 < n_v else 0
            lo, hi = (k, k2) if py[k] <= py[k2] else (k2, k)
            if py[hi] > py[lo]:
                e_lo[k], e_hi[k], e_x[k] = py[lo], py[hi], px[lo]
                e_m[k] = (px[hi] - px[lo]) / (py[hi] - py[lo])
            else:  # a level edge never decides a span: its ends belong to the edges beside it
                e_lo[k], e_hi[k], e_x[k], e_m[k] = 1e30, -1e30, 0.0, 0.0
        r0 = max(int(math.ceil(y_lo - GROW)), 0)
        r1 = min(int(math.floor(y_hi + GROW)), h - 1)
        sc = (half - 0.5) / rad[g]
        a, b = c * sc, s * sc
        ou = ov = half - 0.5  # the sprite's centre, texels
        gid = g + 1
        for y in range(r0, r1 + 1):
            yq = min(max(y, y_lo), y_hi)  # rows in the grown margin take the nearest span
            x_lo, x_hi = 1e30, -1e30
            for k in range(n_v):  # the row meets the convex outline in one span
                if e_lo[k] <= yq <= e_hi[k]:
                    xe = e_x[k] + (yq - e_lo[k]) * e_m[k]
                    x_lo = min(x_lo, xe)
                    x_hi = max(x_hi, xe)
            c0 = max(int(math.ceil(x_lo - GROW)), 0)
            c1 = min(int(math.floor(x_hi + GROW)), w - 1)
            dy = y - cy
            u = a * (c0 - cx) + b * dy + ou
            v = -b * (c0 - cx) + a * dy + ov
            for x in range(c0, c1 + 1):
                if linear:
                    _bilinear(tiles, g, u, v, frame, y, x)
                else:
                    iu = min(max(int(u + 0.5), 0), n_x - 1)
                    iv = min(max(int(v + 0.5), 0), n_y - 1)
                    frame[y, x, 0] = tiles[g, iv, iu, 0]
                    frame[y, x, 1] = tiles[g, iv, iu, 1]
                    frame[y, x, 2] = tiles[g, iv, iu, 2]
                ids[y, x] = gid
                u += a
                v -= b


def warm_up() -> None:
    """Compile (or load from Numba's cache) both sampling modes on a one-grain frame."""
    phi = np.arange(24) * 2 * np.pi / 24
    verts = (4.0 * np.stack([np.cos(phi), np.sin(phi)], 1))[None].astype(np.float32)
    for linear in (False, True):
        draw_grains(
            np.zeros((8, 8, 3), dtype=np.uint8),
            np.zeros((8, 8), dtype=np.uint16),
            np.full((1, 2), 4.0, dtype=np.float32),
            np.zeros(1, dtype=np.float32),
            np.ones(1, dtype=bool),
            verts,
            np.array([24], dtype=np.int64),
            np.full(1, 4.0, dtype=np.float32),
            np.zeros((1, 16, 16, 3), dtype=np.uint8),
            linear,
        )
