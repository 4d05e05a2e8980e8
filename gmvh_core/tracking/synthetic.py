"""Tiny synthetic clips with known motion for tracking tests and the tracking bench.

Textured disks (random blurred spots, so LK has features) on a hexagonal bed drift towards the
probe as the camera advances (+x), each wobbling and rotating on its own, with a consistent
`truth.npz` (docs/FORMAT.md). Independent of the simulator, so tracking accuracy can be tested
against exactly known material-point motion.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gmvh_core.recording import Clip, ClipMeta, init_dataset, write_clip


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic clip of textured disks."""

    width: int = 160  # image width (px)
    height: int = 120  # image height (px)
    n_frames: int = 40  # frames in the video
    fps: float = 30.0  # frame rate
    phase: tuple[int, int] = (4, 36)  # first and last frame of the constant-velocity phase
    radius_px: float = 6.0  # mean grain radius
    drift_px: float = 1.2  # camera-induced drift per frame towards -x (px)
    spin_rad: float = 0.03  # std of each grain's rotation per frame (rad)
    wobble_px: float = 0.6  # amplitude of each grain's own sinusoidal wobble (px)
    texture: float = 1.0  # contrast of the spots on each grain (0 = featureless)
    crf: int = 18  # H.264 quality of the written video


def _textures(rng: np.random.Generator, radii: np.ndarray, size: int, contrast: float):
    """One gray texture patch per grain, float32 [G, size, size] in 0..255, and its disk mask."""
    noise = rng.random((radii.shape[0], size, size)).astype(np.float32)
    base = np.asarray(rng.uniform(110, 190, radii.shape[0]), dtype=np.float32)
    tex = np.stack([cv2.GaussianBlur(n, (0, 0), 1.3) for n in noise])
    tex -= tex.mean(axis=(1, 2), keepdims=True)
    tex /= tex.std(axis=(1, 2), keepdims=True) + 1e-6
    tex = np.clip(base[:, None, None] + 45 * contrast * tex, 0, 255)
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    dist = np.hypot(xx, yy)[None]
    mask = np.clip(radii[:, None, None] + 0.5 - dist, 0, 1).astype(np.float32)
    return tex.astype(np.float32), mask


def _bed(cfg: SynthConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Hexagonal bed covering everything the camera will see: centres [G, 2], radii [G]."""
    pitch = 2 * cfg.radius_px * 1.15 + 2 * cfg.wobble_px
    span = cfg.width + cfg.drift_px * cfg.n_frames + 4 * pitch
    rows = np.arange(-1, cfg.height / (pitch * 0.866) + 2)
    cols = np.arange(-1, span / pitch + 1)
    cy, cx = np.meshgrid(rows * pitch * 0.866, cols * pitch, indexing="ij")
    cx = cx + (rows[:, None] % 2) * pitch / 2
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    radii = cfg.radius_px * np.asarray(rng.uniform(0.85, 1.1, centres.shape[0]))
    return centres, radii


def synth_truth(cfg: SynthConfig, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Ground truth of a clip (FORMAT.md keys) and the grain radii."""
    rng = np.random.default_rng(seed)
    c0, radii = _bed(cfg, rng)
    g, f = c0.shape[0], np.arange(cfg.n_frames)[:, None]
    omega = rng.normal(0, cfg.spin_rad, g)
    phase = rng.uniform(0, 2 * np.pi, (2, g))
    freq = rng.uniform(0.05, 0.15, g)
    xy = np.empty((cfg.n_frames, g, 2))
    xy[..., 0] = c0[:, 0] - cfg.drift_px * f + cfg.wobble_px * np.sin(freq * f + phase[0])
    xy[..., 1] = c0[:, 1] + cfg.wobble_px * np.sin(freq * f + phase[1])
    angle = omega * f + rng.uniform(0, 2 * np.pi, g)
    r = radii[None, :]
    visible = (
        (xy[..., 0] + r > 0)
        & (xy[..., 0] - r < cfg.width)
        & (xy[..., 1] + r > 0)
        & (xy[..., 1] - r < cfg.height)
    )
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    verts = radii[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)[None]
    box = np.array([0, 0, 0.12 * cfg.width, 0.6 * cfg.height], dtype=np.float32)
    truth = {
        "frame_t_s": np.arange(cfg.n_frames) / cfg.fps,
        "grain_xy": xy.astype(np.float32),
        "grain_angle": angle.astype(np.float32),
        "grain_visible": visible,
        "grain_vertices": verts.astype(np.float32),
        "grain_radius_px": radii.astype(np.float32),
        "probe_box_px": np.tile(box, (cfg.n_frames, 1)),
    }
    return truth, radii


def render(cfg: SynthConfig, truth: dict[str, np.ndarray], seed: int) -> Iterator[np.ndarray]:
    """RGB frames (H x W x 3 uint8) of the truth: each disk's texture warped to its pose."""
    rng = np.random.default_rng(seed + 1)
    radii = truth["grain_radius_px"].astype(np.float64)
    size = int(2 * np.ceil(radii.max()) + 5)
    tex, mask = _textures(rng, radii, size, cfg.texture)
    tc = (size - 1) / 2
    for f in range(cfg.n_frames):
        img = np.full((cfg.height, cfg.width), 28.0, dtype=np.float32)
        for g in np.flatnonzero(truth["grain_visible"][f]):
            _paste(img, tex[g], mask[g], truth["grain_xy"][f, g], truth["grain_angle"][f, g], tc)
        x0, y0, x1, y1 = truth["probe_box_px"][f]
        img[int(y0) : int(np.ceil(y1)) + 1, int(x0) : int(np.ceil(x1)) + 1] = 128.0
        gray = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        yield np.stack([gray, gray, (gray * 0.9).astype(np.uint8)], axis=-1)


def _paste(img, tex, mask, centre, angle: float, tc: float) -> None:
    """Composite one grain texture at pose (centre, angle) into img, in place."""
    h, w = img.shape
    half = int(tc) + 2
    cx, cy = float(centre[0]), float(centre[1])
    x0, y0 = int(np.floor(cx)) - half, int(np.floor(cy)) - half
    x1, y1 = x0 + 2 * half + 2, y0 + 2 * half + 2
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    shift = np.array([cx - x0, cy - y0]) - rot @ np.array([tc, tc])
    m = np.hstack([rot, shift[:, None]]).astype(np.float64)
    dsize = (x1 - x0, y1 - y0)
    t = cv2.warpAffine(tex, m, dsize, flags=cv2.INTER_LINEAR)
    a = cv2.warpAffine(mask, m, dsize, flags=cv2.INTER_LINEAR)
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if ix0 >= ix1 or iy0 >= iy1:
        return
    sub = (slice(iy0 - y0, iy1 - y0), slice(ix0 - x0, ix1 - x0))
    region = img[iy0:iy1, ix0:ix1]
    region[:] = region * (1 - a[sub]) + t[sub] * a[sub]


def write_synthetic_clip(
    data_root: str | Path, clip_id: str, seed: int, cfg: SynthConfig, material: str = "disks"
) -> Clip:
    """Write one synthetic clip (video, truth, meta; no force) under `data_root/material/`."""
    init_dataset(data_root)
    truth, _ = synth_truth(cfg, seed)
    first, last = cfg.phase
    meta = ClipMeta(
        clip_id=clip_id,
        material=material,
        source="synthetic",
        fps=cfg.fps,
        width=cfg.width,
        height=cfg.height,
        n_frames=cfg.n_frames,
        phase_start_s=first / cfg.fps,
        phase_end_s=last / cfg.fps,
        seed=seed,
        entry_edge="right",
        roi_px=[
            int(0.3 * cfg.width),
            int(0.1 * cfg.height),
            int(0.6 * cfg.width),
            int(0.8 * cfg.height),
        ],
        extra={"generator": "gmvh_core.tracking.synthetic", "drift_px": cfg.drift_px},
    )
    return write_clip(data_root, meta, render(cfg, truth, seed), None, truth, crf=cfg.crf)
