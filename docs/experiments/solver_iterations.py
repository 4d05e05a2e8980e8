"""What fewer Chipmunk solver iterations would save, and what they cost in drag force.

Usage: python docs/experiments/solver_iterations.py MATERIAL [CORE [DT_MS/ITERATIONS ...]]

On three settled gm15 beds of MATERIAL (seeds 0, 1, 2, as `gmvh bench sim` uses), the mean
drag force over the travel beyond x = H at the material's default time step with 30, 20, 15
and 10 solver iterations, against the converged reference (dt 0.25 ms, 40 iterations) on the
same bed, and the CPU seconds of each drag. Pinned to one core (CORE, default 0). Given
variants such as `5/90` (a 5 ms step with 90 iterations), it measures those instead: does a
longer step with more iterations cost less for the same force?
"""

from __future__ import annotations

import os
import sys

import numpy as np

from gmvh_core.catalog import load_catalog
from gmvh_core.sim.bed import is_disk, pour_and_settle
from gmvh_core.sim.bench import REFERENCE, mean_force_n
from gmvh_core.sim.config import get_preset

ITERATIONS = (30, 20, 15, 10)
BEDS = 3


def main(name: str, core: int, variants: list[str]) -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    cfg = get_preset("gm15")
    mat = load_catalog()[name]
    default_dt = cfg.step(is_disk(mat))[0]
    steps = [(float(v.split("/")[0]) * 1e-3, int(v.split("/")[1])) for v in variants] or [
        (default_dt, it) for it in ITERATIONS
    ]
    ref: list[float] = []
    got: dict[tuple[float, int], list[tuple[float, float]]] = {s: [] for s in steps}
    for b in range(BEDS):
        bed = pour_and_settle(mat, cfg, b)
        ref.append(mean_force_n(mat, cfg.with_(**REFERENCE), bed)[1])
        for dt, it in steps:
            v = cfg.with_(dt=dt, iterations=it, disk_dt=dt, disk_iterations=it)
            got[(dt, it)].append(mean_force_n(mat, v, bed))
    for dt, it in steps:
        pct = [(f / r - 1) * 100 for (_, f), r in zip(got[(dt, it)], ref, strict=True)]
        cpu = float(np.mean([c for c, _ in got[(dt, it)]]))
        print(
            f"{name} dt {dt * 1e3:g} ms, {it} iterations: force vs reference {np.mean(pct):+.1f}% "
            f"(beds {', '.join(f'{p:+.1f}' for p in pct)}), drag CPU {cpu:.2f} s"
        )


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 0, sys.argv[3:])
