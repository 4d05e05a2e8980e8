"""Helpers: a tiny data set tracked with the real tracker (tiny preset), a tiny trained run.

Materials differ in grain size (disk radius and wobble) and density (force level only, as in a
rigid cohesionless bed). Built once per test session.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gmvh_core.recording import ClipMeta, Force, init_dataset, write_clip
from gmvh_core.tracking.config import preset
from gmvh_core.tracking.core import track_clip
from gmvh_core.tracking.result import tracks_path
from gmvh_core.tracking.synthetic import SynthConfig, render, synth_truth

# name: (size_mm, density kg/m^3, size class, density class)
MATERIALS = {
    "fine": (1.0, 1500.0, "small", "heavy"),
    "grit": (2.0, 700.0, "small", "light"),
    "pea": (3.0, 1200.0, "medium", "medium"),
    "bean": (4.0, 900.0, "medium", "light"),
    "nut": (5.0, 1400.0, "large", "heavy"),
    "pebble": (6.0, 1000.0, "large", "medium"),
}
UNSEEN = ["grit", "pea", "nut"]
CLIPS = 6
DEPTH_M = 0.06
BASE = SynthConfig(width=112, height=84, n_frames=30, fps=30.0, phase=(2, 28), crf=23)


@dataclass
class TinyRun:
    data: Path
    tracks: Path
    run: Path


def synth_material(size_mm: float) -> SynthConfig:
    return replace(BASE, radius_px=2.5 + 0.9 * size_mm, wobble_px=0.2 + 0.25 * size_mm)


def write_material_clip(data: Path, name: str, c: int, params: tuple, cfg: SynthConfig):
    """One synthetic clip with a force whose level is rho g H^2 and noise grows with size."""
    size, rho, s_cls, d_cls = params
    seed = 1000 * (list(MATERIALS).index(name) + 1) + c if name in MATERIALS else 99000 + c
    truth, _ = synth_truth(cfg, seed)
    rng = np.random.default_rng(seed)
    t = np.linspace(0, cfg.n_frames / cfg.fps, 120)
    level = 0.5 * 9.81 * rho * DEPTH_M**2 * (1 + 0.1 * t)
    f = level * (1 + 0.04 * size * rng.normal(size=t.size))
    meta = ClipMeta(
        clip_id=f"c{c:02d}", material=name, source="synthetic", fps=cfg.fps,
        width=cfg.width, height=cfg.height, n_frames=cfg.n_frames,
        phase_start_s=cfg.phase[0] / cfg.fps, phase_end_s=cfg.phase[1] / cfg.fps, seed=seed,
        depth_m=DEPTH_M, entry_edge="right",
        roi_px=[int(0.3 * cfg.width), int(0.1 * cfg.height), int(0.6 * cfg.width),
                int(0.8 * cfg.height)],
        material_params={"size_mm": size, "density_kg_m3": rho, "size_class": s_cls,
                         "density_class": d_cls},
    )  # fmt: skip
    return write_clip(data, meta, render(cfg, truth, seed), Force(t, f, 0.2 * f), truth)


def build_data(root: Path, materials: dict, clips: int, tracks: Path) -> Path:
    init_dataset(root)
    for name, params in materials.items():
        cfg = synth_material(params[0]) if name != "wet" else WET
        for c in range(clips):
            clip = write_material_clip(root, name, c, params, cfg)
            res = track_clip(clip, preset("tiny"))
            res.save(tracks_path(tracks, name, clip.clip_id))
    return root


# off the pattern: large erratic motion of medium grains (like wet sand cracking in blocks)
WET = replace(BASE, radius_px=5.0, wobble_px=4.0, spin_rad=0.3)


def train_tiny(data: Path, tracks: Path, out: Path, seed: int = 0) -> Path:
    from gmvh_core.learn.config import make_config
    from gmvh_core.learn.train import train_run

    cfg = make_config("tiny", data=str(data), tracks=str(tracks), unseen=list(UNSEEN),
                      seed=seed, epochs=2, threads=1)  # fmt: skip
    return train_run(cfg, out)


def log_size(name: str) -> float:
    return math.log(MATERIALS[name][0])
