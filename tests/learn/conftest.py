"""A tiny data set (4 materials x 6 clips) with tracks, built once per test session."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from gmvh_core.learn.config import TrainConfig, make_config
from gmvh_core.recording import ClipMeta, Force, init_dataset, write_clip
from gmvh_core.tracking.result import TrackResult, tracks_path

MATERIALS = {"millet": (1.0, 0.5), "sand": (2.0, 1.0), "macaroni": (1.5, 3.0), "litter": (3.0, 1.5)}
CLIPS, FRAMES, W, H = 6, 20, 64, 48
T, R, N = 12, 6, 4


@dataclass
class Tiny:
    data: Path
    tracks: Path


def _tracks(rng: np.random.Generator, step: float) -> TrackResult:
    grid = np.stack(np.meshgrid(np.linspace(10, 50, N), np.linspace(5, 40, R)), 0)  # 2 R N
    walk = np.cumsum(rng.normal(0, step, size=(2, T, R, N)), axis=1)
    pts = (grid[:, None] + walk).astype(np.float32)
    visible = rng.random((T, R, N)) > 0.15
    pts[:, ~visible] = np.nan
    fb = np.where(visible, 0.1, np.nan).astype(np.float32)
    return TrackResult(
        points=pts,
        visible=visible,
        frame_index=np.arange(T, dtype=np.int32),
        row_start_step=np.zeros(R, np.int32),
        fb_error=fb,
        app_error=fb.copy(),
        roi=np.array([5, 2, 54, 44], np.int32),
        config={"backend": "test"},
    )


def _three_rows() -> TrackResult:
    """Tracks of 3 grid rows, where every other clip's have R: a clip of another shape."""
    t = _tracks(np.random.default_rng(0), 1.0)
    t.points, t.visible = t.points[:, :, :3], t.visible[:, :3]
    t.fb_error, t.app_error, t.row_start_step = (
        t.fb_error[:, :3],
        t.app_error[:, :3],
        t.row_start_step[:3],
    )
    return t


def build_tiny(root: Path, seed: int = 0) -> Tiny:
    data, tracks = root / "data", root / "tracks"
    init_dataset(data)
    rng = np.random.default_rng(seed)
    for m_i, (mat, (level, size)) in enumerate(MATERIALS.items()):
        for c in range(CLIPS):
            meta = ClipMeta(
                clip_id=f"c{c:02d}",
                material=mat,
                source="synthetic",
                fps=10.0,
                width=W,
                height=H,
                n_frames=FRAMES,
                phase_start_s=0.2,
                phase_end_s=1.7,
                seed=c,
            )
            frames = [
                rng.integers(0, 255, (H, W, 3), dtype=np.uint8) // (m_i + 1) for _ in range(FRAMES)
            ]
            t = np.linspace(0, 2.0, 200)
            f = level * (1 + 0.2 * t) + 0.1 * size * rng.normal(size=t.size)
            write_clip(data, meta, frames, Force(t, f, 0.3 * f))
            _tracks(rng, 0.3 * size).save(tracks_path(tracks, mat, meta.clip_id))
    return Tiny(data=data, tracks=tracks)


@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Tiny:
    torch.set_num_threads(1)
    return build_tiny(tmp_path_factory.mktemp("tiny"))


def tiny_config(tiny: Tiny, **kw: object) -> TrainConfig:
    """The tiny preset's config on `tiny`'s clips, litter held out, batches of 4; `kw` on top."""
    base: dict[str, object] = {"data": str(tiny.data), "tracks": str(tiny.tracks),
                               "unseen": ["litter"], "batch_size": 4}  # fmt: skip
    base.update(kw)
    return make_config("tiny", **base)
