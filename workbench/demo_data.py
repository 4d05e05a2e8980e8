"""A small, self-made DATA + TRACKS + RUN triple for the workbench's tests and its benchmark.

The clip is a textured field drifting towards the probe; the tracks follow the drift with some
points lost on the way; the latents place each material by its size and density class. Nothing
here is a result: it only gives the workbench real files in the documented formats to show.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gmvh_core.io import atomic_write_json, atomic_write_text
from gmvh_core.recording import ClipMeta, Force, init_dataset, write_clip
from gmvh_core.tracking.result import TrackResult, tracks_path

# material -> (size class, density class)
DEMO_MATERIALS = {
    "millet": ("small", "medium"),
    "coffee_bean": ("medium", "light"),
    "cat_litter": ("medium", "heavy"),
    "macaroni": ("large", "light"),
}
DEMO_UNSEEN = ("macaroni",)
SIZE_VALUE = {"small": 0.0, "medium": 1.0, "large": 2.0}
DENSITY_VALUE = {"light": 0.0, "medium": 1.0, "heavy": 2.0}


@dataclass
class DemoRun:
    data: Path
    tracks: Path
    run: Path
    keys: list[str]  # material/clip of every clip


def _frames(n: int, width: int, height: int, seed: int) -> Iterator[np.ndarray]:
    """A random grain texture drifting left by 1.5 px per frame, with a dark probe at the left."""
    rng = np.random.default_rng(seed)
    texture = rng.integers(40, 220, size=(height // 4, (width + 2 * n) // 4 + 1, 3), dtype=np.uint8)
    texture = np.repeat(np.repeat(texture, 4, axis=0), 4, axis=1)
    for i in range(n):
        x0 = int(1.5 * i)
        frame = np.ascontiguousarray(texture[:height, x0 : x0 + width])
        frame[:, : width // 10] = 20
        yield frame


def _tracks(meta: ClipMeta, rows: int, cols: int, seed: int) -> TrackResult:
    """A grid of `rows` lines parallel to the entry edge (right), `cols` points each, drifting
    with the texture. As in the paper, the first ~11/49 of the rows are seeded at step 0 and
    the others one by one at the entry edge; points die at random (so quality has something)."""
    rng = np.random.default_rng(seed)
    first, last = meta.phase_frames()
    frame_index = np.arange(first, last, dtype=np.int32)
    t = len(frame_index)
    x0, y0, w, h = meta.roi_px or [0, 0, meta.width, meta.height]
    m = max(1, round(rows * 11 / 49))
    every = max(1, (t - 1) // max(rows - m + 1, 1))
    start = np.concatenate([np.zeros(m), every * np.arange(1, rows - m + 1)]).astype(np.int32)
    x_seed = np.concatenate([np.linspace(x0, x0 + w, m), np.full(rows - m, x0 + w)])  # [R]
    ys = np.linspace(y0, y0 + h, cols)[None, None, :] + rng.normal(0, 0.2, (t, rows, cols))
    steps = np.arange(t)[:, None, None]
    age = steps - start[None, :, None]  # T R 1
    xs = x_seed[None, :, None] - 1.5 * age + rng.normal(0, 0.2, (t, rows, cols))
    death = rng.integers(t // 3, t * 2, size=(rows, cols))
    alive = (age >= 0) & (age < death[None]) & (xs > meta.width // 10)
    points = np.stack([xs, ys]).astype(np.float32)
    points[:, ~alive] = np.nan
    fb = np.where(alive, rng.gamma(1.5, 0.25, alive.shape), np.nan).astype(np.float32)
    app = np.where(alive, rng.uniform(0, 0.2, alive.shape), np.nan).astype(np.float32)
    return TrackResult(
        points=points,
        visible=alive,
        frame_index=frame_index,
        row_start_step=start,
        fb_error=fb,
        app_error=app,
        roi=np.asarray([x0, y0, w, h], dtype=np.int32),
        config={"backend": "demo", "grid_rows": m, "grid_cols": cols, "extra_rows": rows - m},
    )


def _force(meta: ClipMeta, level: float, seed: int) -> Force:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, meta.n_frames / meta.fps, 4 * meta.n_frames)
    ramp = np.clip(t / max(meta.phase_start_s, 1e-3), 0, 1)
    fx = level * ramp + rng.normal(0, 0.05 * level, t.size)
    return Force(t_s=t, fx_n=fx, fy_n=0.1 * fx)


def write_demo_run(
    root: str | Path,
    clips_per_material: int = 2,
    n_frames: int = 60,
    width: int = 160,
    height: int = 120,
    fps: float = 30.0,
    rows: int = 6,
    cols: int = 5,
) -> DemoRun:
    """Write `root/{data,tracks,run}`; returns their paths and the clip keys."""
    root = Path(root)
    data, tracks, run = root / "data", root / "tracks", root / "run"
    init_dataset(data)
    keys: list[str] = []
    for m_i, (material, (size, density)) in enumerate(DEMO_MATERIALS.items()):
        for c in range(clips_per_material):
            seed = 100 * m_i + c
            meta = ClipMeta(
                clip_id=f"clip{c:03d}",
                material=material,
                source="synthetic",
                fps=fps,
                width=width,
                height=height,
                n_frames=n_frames,
                phase_start_s=0.2 * n_frames / fps,
                phase_end_s=0.8 * n_frames / fps,
                seed=seed,
                roi_px=[width // 2, height // 4, width // 3, height // 2],
                material_params={"size_class": size, "density_class": density},
            )
            level = 1.0 + SIZE_VALUE[size] + 2 * DENSITY_VALUE[density]
            clip = write_clip(
                data, meta, _frames(n_frames, width, height, seed), _force(meta, level, seed)
            )
            _tracks(meta, rows, cols, seed).save(tracks_path(tracks, material, meta.clip_id))
            keys.append(clip.key)
    _write_run(run, data, tracks, keys)
    return DemoRun(data=data, tracks=tracks, run=run, keys=keys)


def _write_run(run: Path, data: Path, tracks: Path, keys: list[str]) -> None:
    run.mkdir(parents=True, exist_ok=True)
    from gmvh_core.learn.config import make_config

    config = make_config(data=str(data.resolve()), tracks=str(tracks.resolve()), latent_dim=4,
                         unseen=list(DEMO_UNSEEN))  # fmt: skip
    atomic_write_json(run / "config.json", config.to_json())  # (as gmvh train writes it)
    seen = [k for k in keys if k.split("/")[0] not in DEMO_UNSEEN]
    split = {
        "train": seen[::2],
        "val": [],
        "test": seen[1::2],
        "unseen": [k for k in keys if k not in seen],
    }
    atomic_write_json(run / "split.json", split)
    split_of = {k: s for s, ks in split.items() for k in ks}
    rng = np.random.default_rng(0)
    lines = [["clip", "material", "split", "z0", "z1", "z2", "z3"]]
    for key in keys:
        size, density = DEMO_MATERIALS[key.split("/")[0]]
        z = [SIZE_VALUE[size], DENSITY_VALUE[density], 0.0, 0.0] + rng.normal(0, 0.2, 4)
        lines.append([key, key.split("/")[0], split_of[key], *(f"{v:.5f}" for v in z)])
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(lines)
    atomic_write_text(run / "latents.csv", buf.getvalue())
    from workbench.sources import rank_axis_pairs, read_latents

    pairs = rank_axis_pairs(read_latents(run / "latents.csv"), DEMO_MATERIALS)
    atomic_write_json(run / "axis_pairs.json", {"pairs": [p.to_json() for p in pairs]})
