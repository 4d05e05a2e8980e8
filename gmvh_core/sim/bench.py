"""`gmvh bench sim`: seconds per 300-frame clip (physics, render, encode), on one core.

Besides the cost, it measures what the physics settings cost in accuracy: the mean drag force
of the default settings and of the previous default (dt 1 ms, 10 iterations) against a
converged reference (dt 0.25 ms, 40 iterations) on the same settled beds.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.args import int_at_least
from gmvh_core.args import seed as seed_arg
from gmvh_core.catalog import Material, load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.sim.config import SimConfig, get_preset

# the engine, renderer and encoder are imported where they run: `gmvh --help` builds this
# module's parser

log = logging.getLogger(__name__)

# the step of every bed before the current defaults (disks 2.5 ms / 30, polygons 1.25 / 30)
PREVIOUS = {"dt": 0.001, "iterations": 10, "disk_dt": 0.001, "disk_iterations": 10}
# taken as converged for both shapes: the next coarser setting (0.5 ms, 20 or 40 iterations)
# read one millet bed 2-3% lower
REFERENCE = {"dt": 0.00025, "iterations": 40, "disk_dt": 0.00025, "disk_iterations": 40}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--material",
        nargs="+",
        action="extend",
        help="materials (one or more; default: millet, ~3100 grains, and cassia_seed, ~2300)",
    )
    p.add_argument("--preset", default="gm15", help="sim config preset (default gm15: 300 frames)")
    p.add_argument("--seed", type=seed_arg, default=0, help="bed and clip seed")
    p.add_argument(
        "--convergence-beds",
        type=int_at_least(0),
        default=3,
        help="beds of each material for the accuracy check against a converged reference (0: skip)",
    )
    p.add_argument("--all-cores", action="store_true", help="do not pin to one core")


def _pin_one_core() -> bool:
    if not hasattr(os, "sched_setaffinity"):
        return False
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    return True


def _clip_cost(mat: Material, cfg: SimConfig, seed: int) -> dict[str, Any]:
    """Settle a bed, then time one clip's physics, rendering and encoding (wall and CPU).

    The renderer is compiled (or loaded from Numba's cache) first: a worker pays that once,
    not per clip; it is reported as `jit_load_s`."""
    from gmvh_core.sim.bed import pour_and_settle
    from gmvh_core.sim.drag import run_drag
    from gmvh_core.sim.raster import warm_up
    from gmvh_core.sim.render import make_camera, make_look, make_truth, render_frame
    from gmvh_core.video import write_video

    t_jit = time.perf_counter()
    warm_up()
    jit_s = time.perf_counter() - t_jit
    wall, cpu = [time.perf_counter()], [time.process_time()]

    def tick() -> None:
        wall.append(time.perf_counter())
        cpu.append(time.process_time())

    bed = pour_and_settle(mat, cfg, seed)
    tick()
    drag = run_drag(bed, mat, cfg, cfg.bed_behind_mm + cfg.start_jitter_mm / 2)
    tick()
    cam = make_camera(drag, cfg)
    truth = make_truth(drag, bed, cam, cfg)
    look = make_look(mat, truth, cfg, np.random.default_rng(seed))
    frames = [render_frame(look, truth, f, cfg) for f in range(cfg.frames)]
    tick()
    with tempfile.TemporaryDirectory() as tmp:
        write_video(Path(tmp) / "v.mp4", frames, cfg.fps, crf=cfg.crf)
    tick()
    w, c = [float(v) for v in np.diff(wall)], [float(v) for v in np.diff(cpu)]
    return {
        "grains": len(bed.radius),
        "grains_visible_mean": round(float(truth["grain_visible"].sum(1).mean()), 1),
        "settle_s_per_bed": round(w[0], 3),
        "physics_s_per_clip": round(w[1], 3),
        "render_s_per_clip": round(w[2], 3),
        "encode_s_per_clip": round(w[3], 3),
        "s_per_clip": round(sum(w[1:]), 3),
        "cpu_s_per_clip": round(sum(c[1:]), 3),
        "cpu_physics_render_encode_s": [round(float(v), 3) for v in c[1:]],
        "realtime_factor": round(cfg.duration_s / sum(w[1:]), 3),
        "jit_load_s": round(jit_s, 3),
    }


def mean_force_n(mat: Material, cfg: SimConfig, bed: Any) -> tuple[float, float]:
    """(CPU s of the drag, mean drag force in N over the travel beyond x = H).

    A drag shorter than 2H (test presets) averages over its second half instead. The drag runs
    in this thread, so its CPU time is this thread's: the process's also counts whatever other
    threads of the process do meanwhile (thread pools of torch or the renderer, a viewer's
    logging threads), and once read a 0.03 s tiny drag as 0.41 s in a full test run.
    """
    from gmvh_core.sim.drag import run_drag

    c0 = time.thread_time()
    drag = run_drag(bed, mat, cfg, cfg.bed_behind_mm + cfg.start_jitter_mm / 2)
    cpu = time.thread_time() - c0
    f = -drag.force_n(drag.frame_t_s, 1.0 / cfg.fps)[:, 0]
    x = drag.probe_x - drag.probe_x[0]
    return cpu, float(f[x >= min(cfg.depth_mm, x[-1] / 2)].mean())


def _settings(cfg: SimConfig, disk: bool) -> str:
    dt, iterations = cfg.step(disk)
    return f"dt {dt * 1e3:g} ms, {iterations} iterations"


def convergence(mat: Material, cfg: SimConfig, beds: int, seed: int) -> dict[str, Any]:
    """Mean force of the default and the PREVIOUS settings against a converged reference, on
    the same beds of `mat`."""
    from gmvh_core.sim.bed import is_disk, pour_and_settle

    disk = is_disk(mat)
    ref_cfg, old_cfg = cfg.with_(**REFERENCE), cfg.with_(**PREVIOUS)
    variants = {"default": cfg, "previous": old_cfg, "reference": ref_cfg}
    got: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    for b in range(beds):
        bed = pour_and_settle(mat, cfg, seed + b)
        for name, v in variants.items():
            got[name].append(mean_force_n(mat, v, bed))
    ref = np.array([f for _, f in got["reference"]])
    out: dict[str, Any] = {"convergence_beds": beds}
    for name, v in variants.items():
        a = np.array(got[name])
        out[f"{name}_settings"] = _settings(v, disk)
        out[f"{name}_cpu_physics_s"] = round(float(a[:, 0].mean()), 3)
        if name != "reference":
            pct = (a[:, 1] / ref - 1) * 100
            out[f"{name}_force_vs_reference_pct"] = round(float(pct.mean()), 1)
            out[f"{name}_force_vs_reference_pct_range"] = [
                round(float(pct.min()), 1),
                round(float(pct.max()), 1),
            ]
    return out


def section(args: argparse.Namespace) -> str:
    """The results section this run records: `sim` for the README's setup (gm15, millet and
    cassia seed, every core check on), else named by what differs, so that a quick tiny run
    does not replace those numbers."""
    parts = ["sim"]
    if args.preset != "gm15":
        parts.append(args.preset)
    if args.material and sorted(args.material) != ["cassia_seed", "millet"]:
        parts.append("+".join(args.material))
    if args.convergence_beds != 3:
        parts.append(f"{args.convergence_beds}beds")
    if getattr(args, "all_cores", False):
        parts.append("allcores")
    return "_".join(parts)


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, str]]:
    pinned = False if args.all_cores else _pin_one_core()
    cfg = get_preset(args.preset)
    catalog = load_catalog()
    names = args.material or ["millet", "cassia_seed"]
    for name in names:
        if name not in catalog.names():
            raise GmvhError(None, f"unknown material {name!r}")
    numbers: dict[str, Any] = {"material": names[0], "frames": cfg.frames}
    for i, name in enumerate(names):
        at = "" if i == 0 else f"{name}."
        got = _clip_cost(catalog[name], cfg, args.seed)
        if args.convergence_beds > 0:
            got.update(convergence(catalog[name], cfg, args.convergence_beds, args.seed))
        numbers.update({f"{at}{k}": v for k, v in got.items()})
    numbers["load_avg_1min"] = round(os.getloadavg()[0], 2)
    numbers["one_core"] = pinned
    goals = {
        "s_per_clip": "<= 5 s for >= 2000 grains (one core; the settled bed is reused)",
        "cpu_s_per_clip": "<= 5 s (CPU time: fairer on a shared machine)",
        "grains": ">= 2000",
        "default_force_vs_reference_pct": "within +-5% (the clips' physics is converged)",
    }
    for name in names[1:]:
        goals[f"{name}.cpu_s_per_clip"] = "<= 5 s"
        goals[f"{name}.default_force_vs_reference_pct"] = "within +-5%"
    return numbers, goals
