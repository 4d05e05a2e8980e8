"""The compiled grain rasterizer against OpenCV's polygon fill, and its texture mapping."""

from __future__ import annotations

import cv2
import numpy as np

from gmvh_core.sim.raster import draw_grains
from gmvh_core.sim.render import drawn_outlines

H, W = 120, 160


def _outline(kind: str, r: float) -> np.ndarray:
    """[24, 2] grain-local outline: a 24-gon disk, or a 2:1 rectangle padded to 24 vertices."""
    if kind == "disk":
        phi = np.arange(24) * 2 * np.pi / 24
        return r * np.stack([np.cos(phi), np.sin(phi)], 1)
    box = np.array([[-r, -r / 2], [r, -r / 2], [r, r / 2], [-r, r / 2]])
    return np.concatenate([box, np.repeat(box[-1:], 20, 0)])


def _scene(kind: str, n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    r = rng.uniform(3, 14, n)
    xy = np.stack([rng.uniform(-10, W + 10, n), rng.uniform(-10, H + 10, n)], 1)
    ang = rng.uniform(-np.pi, np.pi, n)
    verts = np.stack([_outline(kind, float(ri)) for ri in r])
    vis = rng.random(n) > 0.1
    return xy.astype(np.float32), ang.astype(np.float32), verts.astype(np.float32), r, vis


def _cv_ids(xy: np.ndarray, ang: np.ndarray, verts: np.ndarray, vis: np.ndarray) -> np.ndarray:
    """Reference id map: one OpenCV convex fill per visible grain, in order."""
    ids = np.zeros((H, W), dtype=np.uint16)
    for g in np.flatnonzero(vis):
        c, s = np.cos(ang[g]), np.sin(ang[g])
        v = verts[g]
        p = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], 1) + xy[g]
        cv2.fillConvexPoly(ids, np.round(p * 4).astype(np.int32), int(g) + 1, cv2.LINE_8, 2)
    return ids


def _tiles(n: int, size: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def test_id_map_matches_opencv_polygon_fill() -> None:
    for kind, seed in (("disk", 0), ("box", 1)):
        xy, ang, verts, r, vis = _scene(kind, 60, seed)
        frame = np.zeros((H, W, 3), dtype=np.uint8)
        ids = np.zeros((H, W), dtype=np.uint16)
        tiles = _tiles(len(xy), 16, seed)
        n_verts = np.full(len(xy), 24 if kind == "disk" else 4)
        draw_grains(frame, ids, xy, ang, vis, verts, n_verts, r.astype(np.float32), tiles, False)
        ref = _cv_ids(xy, ang, verts, vis)
        # the two differ only in which edge pixels count as inside
        assert (ids == ref).mean() > 0.95
        assert abs((ids > 0).mean() - (ref > 0).mean()) < 0.02
        assert set(np.unique(ids)) <= set(np.flatnonzero(vis) + 1) | {0}
        # every drawn pixel takes its colour from its own grain's sprite
        for g in np.unique(ids[ids > 0])[:10]:
            colours = {tuple(c) for c in tiles[g - 1].reshape(-1, 3).tolist()}
            assert {tuple(c) for c in frame[ids == g].tolist()} <= colours


def test_texture_turns_and_moves_with_the_grain() -> None:
    """A grain drawn turned by 90 degrees shows its sprite turned by 90 degrees."""
    size, r = 32, 15.5
    verts = _outline("box", 40.0)[None].astype(np.float32)  # covers the whole sprite disk
    tiles = _tiles(1, size, 5)
    rad = np.array([r], dtype=np.float32)
    vis = np.ones(1, dtype=bool)
    out = []
    for angle, cx in ((0.0, 50.3), (np.pi / 2, 90.3)):  # off the texel ties
        frame = np.zeros((H, W, 3), dtype=np.uint8)
        ids = np.zeros((H, W), dtype=np.uint16)
        xy = np.array([[cx, 60.3]], dtype=np.float32)
        ang = np.array([angle], dtype=np.float32)
        draw_grains(frame, ids, xy, ang, vis, verts, np.array([4]), rad, tiles, False)
        out.append(frame[60 - 10 : 60 + 11, int(cx) - 10 : int(cx) + 11].astype(int))
    # nearest texels, one texel per pixel: the turned patch is the first patch turned by 90
    # degrees clockwise on screen (image y points down), up to a pixel of texel rounding
    turned = np.rot90(out[0], k=-1, axes=(0, 1))
    best = max(
        (np.abs(np.roll(turned, (dy, dx), (0, 1)) - out[1])[2:-2, 2:-2] <= 1).mean()
        for dy in (-1, 0, 1)
        for dx in (-1, 0, 1)
    )
    assert best > 0.95
    assert (np.abs(out[0] - out[1]) <= 1).mean() < 0.5  # and it did change


def test_bilinear_sampling_of_a_flat_sprite_is_exact_and_clipped_grains_are_safe() -> None:
    tiles = np.full((1, 32, 32, 3), (10, 120, 250), dtype=np.uint8)
    verts = _outline("disk", 12.0)[None].astype(np.float32)
    frame = np.zeros((H, W, 3), dtype=np.uint8)
    ids = np.zeros((H, W), dtype=np.uint16)
    # a grain half outside the top-left corner: only the inside part is drawn
    xy = np.array([[2.0, 3.0]], dtype=np.float32)
    rad = np.array([12.0], dtype=np.float32)
    ang, vis = np.zeros(1, np.float32), np.ones(1, bool)
    draw_grains(frame, ids, xy, ang, vis, verts, np.array([24]), rad, tiles, True)
    assert (ids > 0).sum() > 100
    assert (frame[ids > 0] == (10, 120, 250)).all()
    assert (frame[ids == 0] == 0).all()


def test_drawn_outlines_halve_disks_and_drop_the_padding() -> None:
    disk, box = _outline("disk", 5.0), _outline("box", 5.0)
    drawn, n = drawn_outlines(np.stack([disk, disk]).astype(np.float32))
    assert drawn.shape == (2, 12, 2) and n.tolist() == [12, 12]
    assert np.allclose(drawn[0], disk[::2])
    drawn, n = drawn_outlines(np.stack([box, disk]).astype(np.float32))  # a mixed bed
    assert drawn.shape == (2, 24, 2) and n.tolist() == [4, 24]
