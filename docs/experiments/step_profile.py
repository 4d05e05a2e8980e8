"""Where a drag step's time goes: run it under a sampling profiler.

Usage: python docs/experiments/step_profile.py [MATERIAL] [STEPS] [PERF_DATA]
       perf report -i PERF_DATA --no-children -g none --sort symbol

Settles one gm15 bed of MATERIAL (default millet, seed 0), inserts the probe and steps the
space STEPS times (default 400) at the material's drag step and iterations with the probe
moving at the simulated drag speed, pinned to one core. With PERF_DATA it attaches Linux `perf`
to itself for the steps only (not the settling), writing its samples there. Unlike a drag, it
freezes no far grains (a drag keeps about 85% of a millet bed moving). It prints the
milliseconds per step; the profiler tells the contact solver, the collision search and Python
apart.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from gmvh_core.catalog import load_catalog
from gmvh_core.sim.bed import is_disk, pour_and_settle
from gmvh_core.sim.config import get_preset
from gmvh_core.sim.drag import build_world


def main(name: str, steps: int, perf_data: str | None) -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cfg = get_preset("gm15")
    mat = load_catalog()[name]
    bed = pour_and_settle(mat, cfg, 0)
    dt, iterations = cfg.step(is_disk(mat))
    world, _, _ = build_world(
        bed, mat, cfg, cfg.bed_behind_mm + cfg.start_jitter_mm / 2, iterations
    )
    world.probe.velocity = (cfg.sim_speed_mps * 1000.0, 0.0)
    for _ in range(20):
        world.space.step(dt)
    perf = None
    if perf_data:
        cmd = ["perf", "record", "-q", "-g", "-p", str(os.getpid()), "-o", perf_data]
        perf = subprocess.Popen(cmd)
        time.sleep(2.0)  # let it attach
    t0 = time.process_time()
    for _ in range(steps):
        world.space.step(dt)
    ms = (time.process_time() - t0) / steps * 1e3
    if perf is not None:
        perf.send_signal(signal.SIGINT)
        perf.wait(timeout=60)
    print(f"{name}: {len(bed.radius)} grains, dt {dt * 1e3:g} ms, {iterations} iterations: "
          f"{ms:.2f} ms per step")  # fmt: skip


if __name__ == "__main__":
    args = sys.argv[1:]
    main(
        args[0] if args else "millet",
        int(args[1]) if len(args) > 1 else 400,
        args[2] if len(args) > 2 else None,
    )
