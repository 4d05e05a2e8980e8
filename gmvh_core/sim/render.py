"""Render a drag as video frames and its ground truth (docs/FORMAT.md `truth.npz`).

Every grain carries a sprite (texture + shading in grain-local coordinates), so its texture
turns with it; each frame's grains and their id map are drawn in one compiled pass
(`gmvh_core/sim/raster.py`, renderer version `RENDER_VERSION`). Optional sheen is fixed to
the light, not to the grain: it sits where the surface faces a lamp on the camera rig, so it
slides over a grain that moves. An optional oil film (`oil_film`) fills the narrow gaps
between grains with a film of their colour and smears outlines (and highlights) into
neighbours: a low-contrast, merged mass.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from gmvh_core.catalog import Material
from gmvh_core.sim.bed import Bed
from gmvh_core.sim.config import SimConfig
from gmvh_core.sim.drag import DragResult
from gmvh_core.sim.raster import draw_grains

SPRITE = 32  # sprite side, texels (16 for grains under 10 px radius: fewer bytes per grain)
N_SPRITES = 48  # distinct grain textures per clip
N_NOISE = 8  # pre-drawn sensor-noise frames
FILM_SMEAR = 0.6  # blur of the oil film smear, x film_px (Gaussian sigma)
FILM_REACH = 1.0  # how far from an outline the smear reaches, x film_px
PROBE_RGB = np.array([150, 154, 160], dtype=np.float32)
# 1: OpenCV id map + per-pixel sprite maps + remap (to 250f636); 2: the compiled rasterizer
# (edge pixels and texel centres differ by a fraction of a pixel). Stored in meta.json: a
# resumed `gmvh simulate` does not mix clips of two renderers
RENDER_VERSION = 2


@dataclass
class Camera:
    """World (mm, y up) to image (px, y down) for each frame."""

    x0: np.ndarray  # [F] world x of the image's left edge, mm
    y_top: float  # world y of the image's top edge, mm
    ppmm: float  # px per mm

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """[F, G, 2] world mm -> [F, G, 2] image px."""
        x = (xy[..., 0] - self.x0[:, None]) * self.ppmm
        y = (self.y_top - xy[..., 1]) * self.ppmm
        return np.stack([x, y], -1)


def make_camera(drag: DragResult, cfg: SimConfig) -> Camera:
    ppmm = cfg.px_per_mm
    return Camera(
        x0=drag.probe_x - cfg.probe_px_x / ppmm,
        y_top=drag.surface_y + cfg.surface_px_y / ppmm,
        ppmm=ppmm,
    )


def make_truth(drag: DragResult, bed: Bed, cam: Camera, cfg: SimConfig) -> dict[str, np.ndarray]:
    """Ground truth of the grains visible in at least one frame (docs/FORMAT.md)."""
    xy = cam.to_px(drag.grain_xy)  # F G 2
    rad = bed.radius[drag.keep] * cam.ppmm
    vis = (
        (xy[..., 0] > -rad)
        & (xy[..., 0] < cfg.width + rad)
        & (xy[..., 1] > -rad)
        & (xy[..., 1] < cfg.height + rad)
    )
    ever = vis.any(0)
    outline = bed.outline[drag.keep][ever] * np.array([cam.ppmm, -cam.ppmm])
    return {
        "frame_t_s": drag.frame_t_s.astype(np.float64),
        "grain_xy": xy[:, ever].astype(np.float32),
        "grain_angle": (-drag.grain_angle[:, ever]).astype(np.float32),
        "grain_visible": vis[:, ever],
        "grain_vertices": outline.astype(np.float32),
        "grain_radius_px": rad[ever].astype(np.float32),
        "probe_box_px": probe_boxes(drag, cam, cfg).astype(np.float32),
    }


def probe_boxes(drag: DragResult, cam: Camera, cfg: SimConfig) -> np.ndarray:
    """[F, 4] probe rectangle x0, y0, x1, y1 in the image (clipped to it)."""
    h = cfg.probe_thick_mm / 2
    x0 = (drag.probe_x - h - cam.x0) * cam.ppmm
    x1 = (drag.probe_x + h - cam.x0) * cam.ppmm
    y1 = np.full_like(x0, min((cam.y_top - drag.tip_y) * cam.ppmm, cfg.height))
    return np.stack([x0, np.zeros_like(x0), x1, y1], 1)


def _sprites(material: Material, rng: np.random.Generator, size: int) -> np.ndarray:
    """[N_SPRITES, size, size] float32 shading factors: texture spots x soft vignette."""
    c = (np.arange(size) + 0.5) / size * 2 - 1
    rr = c[None, :] ** 2 + c[:, None] ** 2
    vignette = np.clip(1.0 - 0.35 * rr, 0.5, 1.0)
    out = np.empty((N_SPRITES, size, size), dtype=np.float32)
    for k in range(N_SPRITES):
        raw = rng.standard_normal((size, size)).astype(np.float32)
        noise = np.asarray(cv2.GaussianBlur(raw, (0, 0), 1.6 * size / 32), dtype=np.float32)
        noise = noise / (noise.std() + 1e-6)
        spots = np.tanh(1.5 * noise)  # blobs with sharp-ish edges: corners to track
        out[k] = vignette * (1 + 0.45 * material.texture * spots)
    return out


@dataclass
class _Look:
    """Per-clip appearance: what every grain looks like and the fixed scene."""

    rad: np.ndarray  # float32 [G] bounding radius, px
    sprite: int  # sprite side, texels
    draw_verts: np.ndarray  # float32 [G, V', 2] the outline as drawn (24-gon disks as 12-gons)
    n_verts: np.ndarray  # int64 [G] vertices of each drawn outline (the rest repeat the last)
    tiles: np.ndarray  # uint8 [G, S, S, 3] one coloured, textured sprite per grain
    background: np.ndarray  # uint8 [H, W, 3]
    grid: tuple[np.ndarray, np.ndarray]  # float32 [H, W] pixel x and y
    noise: list[tuple[np.ndarray, np.ndarray]]  # (add, subtract) uint8 [H, W, 3] frames
    gain: np.ndarray  # float32 [F] slow global lighting change
    sheen: float  # strength of the light-fixed highlight
    oil_film: float = 0.0  # oil film bridging and smearing grain outlines, 0..1
    film_px: float = 0.0  # the film's reach (median grain radius x oil_film), px


def _tiles(material: Material, g: int, rng: np.random.Generator, size: int) -> np.ndarray:
    """uint8 [G, size, size, 3]: a sprite per grain (texture x shading x the grain's colour)."""
    var = material.colour_var
    tone = 1 + var * rng.standard_normal((g, 1))  # brightness, shared by channels
    hue = 1 + 0.3 * var * rng.standard_normal((g, 3))
    colour = np.clip(np.array(material.colour, dtype=np.float32) * tone * hue, 0, 255)
    tex = _sprites(material, rng, size)
    shade = tex[rng.integers(0, N_SPRITES, g)]  # G S S
    return np.clip(shade[..., None] * colour[:, None, None, :], 0, 255).astype(np.uint8)


def _is_24gon(verts: np.ndarray) -> bool:
    """True when no outline is padded (all 24 vertices distinct): disks."""
    return bool(len(verts)) and bool((np.abs(np.diff(verts, axis=1)).sum(-1) > 1e-6).all())


def drawn_outlines(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The outlines as drawn: 24-gon disks as 12-gons (enough at these sizes), and the number
    of vertices of each before its padding (a polygon repeats its last vertex up to 24)."""
    drawn = np.ascontiguousarray(verts[:, ::2] if _is_24gon(verts) else verts, dtype=np.float32)
    moves = np.abs(np.diff(drawn, axis=1)).sum(-1) > 1e-6  # [G, V'-1]
    # the last vertex that differs from the one before it, + 1 (at least 3 for a polygon)
    last = drawn.shape[1] - 1 - np.argmax(moves[:, ::-1], axis=1)
    n_verts = np.where(moves.any(1), last + 1, drawn.shape[1])
    return drawn, np.maximum(n_verts, min(3, drawn.shape[1])).astype(np.int64)


def make_look(
    material: Material, truth: dict[str, np.ndarray], cfg: SimConfig, rng: np.random.Generator
) -> _Look:
    g = len(truth["grain_radius_px"])
    size = 16 if float(truth["grain_radius_px"].max(initial=0)) <= 10 else SPRITE
    tiles = _tiles(material, g, rng, size)
    drawn, n_verts = drawn_outlines(truth["grain_vertices"])
    h, w = cfg.height, cfg.width
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = 1.0 + 0.08 * (1 - xx / w) - 0.06 * (yy / h)
    wall = (np.array([70, 74, 82], dtype=np.float32) + 12 * (1 - yy / h)[..., None]) * light[
        ..., None
    ]
    noise = []
    for _ in range(N_NOISE):  # float32 draws (make_look of a millet clip: 0.27 -> 0.16 s)
        n = rng.standard_normal((h, w, 3), dtype=np.float32)
        n *= cfg.image_noise
        noise.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
    t = np.arange(cfg.frames) / cfg.fps
    phase = rng.uniform(0, 2 * np.pi)
    gain = 1 + cfg.light_change * np.sin(2 * np.pi * t / 11.0 + phase)
    return _Look(
        rad=truth["grain_radius_px"],
        sprite=size,
        draw_verts=drawn,
        n_verts=n_verts,
        tiles=tiles,
        background=np.clip(wall, 0, 255).astype(np.uint8),
        grid=(xx, yy),
        noise=noise,
        gain=gain.astype(np.float32),
        sheen=material.sheen,
        oil_film=material.oil_film,
        film_px=material.oil_film * float(np.median(truth["grain_radius_px"])) if g else 0.0,
    )


def render_frame(look: _Look, truth: dict[str, np.ndarray], f: int, cfg: SimConfig) -> np.ndarray:
    """One RGB uint8 frame [H, W, 3]."""
    h, w = cfg.height, cfg.width
    xy, ang = truth["grain_xy"][f], truth["grain_angle"][f]
    vis = truth["grain_visible"][f]
    frame = look.background.copy()
    ids = np.zeros((h, w), dtype=np.uint16)
    # the oil film blurs grains into a black surround (as before the film): draw on black
    canvas = np.zeros_like(frame) if look.oil_film > 0 else frame
    # small sprites are near 1 texel per pixel: nearest is enough
    linear = look.sprite >= SPRITE
    outline = look.draw_verts, look.n_verts
    draw_grains(canvas, ids, xy, ang, vis, *outline, look.rad, look.tiles, linear)
    top = int(np.clip(np.min(xy[vis, 1] - look.rad[vis], initial=h), 0, h - 1))  # first grain row
    band = ids[top:]
    grains = canvas[top:]
    if look.sheen > 0:
        grains[:] = _add_sheen(grains, look, xy, band, top, cfg)
    if look.oil_film > 0:
        mask = (band != 0).view(np.uint8)
        film, closed = _oil_film(grains, look, band, mask)
        cv2.copyTo(film, closed, frame[top:])
    box = truth["probe_box_px"][f]
    p0, p1 = (int(box[0]), int(box[1])), (int(box[2]), int(box[3]))
    cv2.rectangle(frame, p0, p1, PROBE_RGB.tolist(), thickness=-1)
    cv2.rectangle(frame, p0, p1, (90.0, 92.0, 96.0), thickness=1)
    img = cv2.convertScaleAbs(frame, alpha=float(look.gain[f]))
    if cfg.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.blur_px)
    add, sub = look.noise[f % N_NOISE]
    return cv2.subtract(cv2.add(img, add), sub)


def _oil_film(
    grains: np.ndarray, look: _Look, ids: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Oil bridging grains: gaps narrower than ~2 `film_px` fill with a film of the local grain
    colour and outlines blur into their neighbours within ~`film_px` of a boundary."""
    r = max(look.film_px, 0.5)
    k = 2 * int(np.ceil(r)) + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    sigma = FILM_SMEAR * r
    # 8-bit blurs (OpenCV's fixed-point path, ~2.5x faster than float; within ~1 level): the
    # grains are drawn on black, so blurring them is blurring grains x mask
    gap = (closed & ~mask) != 0  # bridged by the film
    wsum = cv2.GaussianBlur(mask * 255, (0, 0), sigma)[gap].astype(np.float32)
    mean = cv2.GaussianBlur(grains, (0, 0), sigma)[gap].astype(np.float32)
    mean *= (255 * 0.93) / np.maximum(wsum, 0.255)[:, None]  # 0.93: a film over darker depths
    img = grains.copy()
    img[gap] = np.clip(mean + 0.5, 0, 255).astype(np.uint8)
    edge = np.zeros(ids.shape, dtype=bool)  # pixels beside another grain or the wall
    edge[:, 1:] |= ids[:, 1:] != ids[:, :-1]
    edge[:, :-1] |= ids[:, 1:] != ids[:, :-1]
    edge[1:] |= ids[1:] != ids[:-1]
    edge[:-1] |= ids[1:] != ids[:-1]
    dist = cv2.distanceTransform((~edge).view(np.uint8), cv2.DIST_L2, 3)
    wgt = look.oil_film * np.exp(-((dist / (FILM_REACH * r)) ** 2))
    smeared = cv2.GaussianBlur(img, (0, 0), sigma)
    wgt = wgt.astype(np.float32)
    return cv2.blendLinear(img, smeared, 1 - wgt, wgt), closed


def _add_sheen(
    frame: np.ndarray, look: _Look, xy: np.ndarray, ids: np.ndarray, top: int, cfg: SimConfig
) -> np.ndarray:
    """A highlight on each grain where its surface normal bisects the directions to the camera
    (out of the image) and to a lamp on the camera rig, close above the bed in front of the
    probe: fixed to the light, it does not turn with the grain and slides over it as the grain
    passes the lamp."""
    lamp = np.array([cfg.probe_px_x + 0.5 * cfg.roi_w_px, cfg.surface_px_y - 40.0])
    d = np.concatenate([lamp - xy, np.full((len(xy), 1), 60.0)], 1)  # lamp 60 px off-plane
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] += 1.0  # + view direction
    n = d / np.linalg.norm(d, axis=1, keepdims=True)  # the normal facing the lamp
    off = 0.9 * look.rad[:, None] * n[:, :2]
    r = np.concatenate([[1.0], look.rad]).astype(np.float32)
    hx = np.concatenate([[-1e4], xy[:, 0] + off[:, 0]]).astype(np.float32)
    hy = np.concatenate([[-1e4], xy[:, 1] + off[:, 1]]).astype(np.float32)
    xx, yy = look.grid[0][top:], look.grid[1][top:]
    ix = ids.astype(np.intp)
    rr = r[ix]
    d2 = (xx - hx[ix]) ** 2 + (yy - hy[ix]) ** 2
    glow = (look.sheen * 150) * np.exp(-d2 / (0.12 * rr * rr))
    return cv2.add(frame, cv2.merge([glow, glow, glow]).astype(np.uint8))


def iter_video(look: _Look, truth: dict[str, np.ndarray], cfg: SimConfig) -> Iterator[np.ndarray]:
    for f in range(cfg.frames):
        yield render_frame(look, truth, f, cfg)
