"""Helpers for the tracking tests: tiny config and clips made from given frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gmvh_core.recording import Clip, ClipMeta, init_dataset, write_clip
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.synthetic import SynthConfig

TINY = TrackConfig(grid_rows=4, grid_cols=5, extra_rows=6, reseed_every=3, steps=24)
SYNTH = SynthConfig()  # 160 x 120, 40 frames, phase frames 4..36


def cut_frames(n: int, cut: int, seed: int, size: tuple[int, int] = (160, 120)) -> list:
    """Smooth random texture drifting 1 px/frame left, replaced by unrelated texture at `cut`."""
    import cv2

    rng = np.random.default_rng(seed)
    w, h = size

    def texture() -> np.ndarray:
        t = cv2.GaussianBlur(rng.random((h, w + n)).astype(np.float32), (0, 0), 1.5)
        return np.clip(128 + (t - t.mean()) / t.std() * 40, 0, 255).astype(np.uint8)

    a, b = texture(), texture()
    frames = []
    for f in range(n):
        src = a if f < cut else b
        g = src[:, f : f + w]
        frames.append(np.stack([g, g, g], axis=-1))
    return frames


def plain_clip(root: Path, clip_id: str, frames: list, phase: tuple[int, int], **meta) -> Clip:
    """A clip from given RGB frames (no force, no truth)."""
    init_dataset(root)
    h, w = frames[0].shape[:2]
    m = ClipMeta(
        clip_id=clip_id,
        material=meta.pop("material", "plain"),
        source="synthetic",
        fps=30.0,
        width=w,
        height=h,
        n_frames=len(frames),
        phase_start_s=phase[0] / 30.0,
        phase_end_s=phase[1] / 30.0,
        entry_edge="right",
        roi_px=meta.pop("roi_px", [40, 10, 100, 100]),
        **meta,
    )
    return write_clip(root, m, frames, None, crf=18)
