"""`gmvh bench sim`: seconds per 300-frame clip (physics, render, encode), on one core."""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.catalog import load_catalog
from gmvh_core.sim.bed import pour_and_settle
from gmvh_core.sim.config import get_preset
from gmvh_core.sim.drag import run_drag
from gmvh_core.sim.render import make_camera, make_look, make_truth, render_frame
from gmvh_core.video import write_video

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--material", default="millet", help="material (default: millet, ~3000 grains)")
    p.add_argument("--preset", default="gm15", help="sim config preset (default gm15: 300 frames)")
    p.add_argument("--seed", type=int, default=0, help="bed and clip seed")
    p.add_argument("--all-cores", action="store_true", help="do not pin to one core")


def _pin_one_core() -> bool:
    if not hasattr(os, "sched_setaffinity"):
        return False
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    return True


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, str]]:
    pinned = False if args.all_cores else _pin_one_core()
    cfg = get_preset(args.preset)
    mat = load_catalog()[args.material]
    wall, cpu = [time.perf_counter()], [time.process_time()]

    def tick() -> None:
        wall.append(time.perf_counter())
        cpu.append(time.process_time())

    bed = pour_and_settle(mat, cfg, args.seed)
    tick()
    drag = run_drag(bed, mat, cfg, cfg.bed_behind_mm + cfg.start_jitter_mm / 2)
    tick()
    cam = make_camera(drag, cfg)
    truth = make_truth(drag, bed, cam, cfg)
    look = make_look(mat, truth, cfg, np.random.default_rng(args.seed))
    frames = [render_frame(look, truth, f, cfg) for f in range(cfg.frames)]
    tick()
    with tempfile.TemporaryDirectory() as tmp:
        write_video(Path(tmp) / "v.mp4", frames, cfg.fps, crf=cfg.crf)
    tick()
    w, c = [float(v) for v in np.diff(wall)], [float(v) for v in np.diff(cpu)]
    numbers = {
        "material": mat.name,
        "frames": cfg.frames,
        "grains": len(bed.radius),
        "grains_visible_mean": round(float(truth["grain_visible"].sum(1).mean()), 1),
        "settle_s_per_bed": w[0],
        "physics_s_per_clip": w[1],
        "render_s_per_clip": w[2],
        "encode_s_per_clip": w[3],
        "s_per_clip": sum(w[1:]),
        "cpu_s_per_clip": sum(c[1:]),
        "cpu_physics_render_encode_s": [round(float(v), 3) for v in c[1:]],
        "realtime_factor": cfg.duration_s / sum(w[1:]),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "one_core": pinned,
    }
    goals = {
        "s_per_clip": "<= 5 s for >= 2000 grains (one core; the settled bed is reused)",
        "cpu_s_per_clip": "<= 5 s (CPU time: fairer on a shared machine)",
        "grains": ">= 2000",
    }
    return numbers, goals
