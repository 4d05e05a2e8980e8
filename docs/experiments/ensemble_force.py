"""Does averaging several trainings of one model bring the tracked points to the label oracle?

Usage: python docs/experiments/ensemble_force.py OUT_ROOT RUN [MEMBERS] [SEEDS]

On every seed of the 20-clip study the points read 1-8% above the label oracle (the material's
mean training curve) on the seen test clips, and IF further (docs/RESULTS.md, "Force from
motion"). A model that only recognizes the material should reach the oracle; the rest of its
error is a fit to its own training clips' fluctuations, which differs between two trainings of
one recipe. Averaging MEMBERS trainings (default 5) that differ only in their initialization
and batch order (the training seed; the split held) cuts that part. Both the points and IF
are averaged alike, so their ratio stays a fair comparison.

For each seed k of the study (default 3: RUN, RUN/seeds/s1, ...; IF: RUN/controls/first_frame/sK,
IF models of the run's recipe on each seed's split) this trains MEMBERS - 1 more of each into
OUT_ROOT/<model>_s<k>_m<j> (training seed 1000 * j + k, the split the study's) and prints, over
the run's force window and scaling, the test and unseen MSE of one training (the study's) and of
the average of the members' predicted curves, for both models, beside the label oracle.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gmvh_core.learn import train
from gmvh_core.learn.evaluate import (
    _phase_forces,
    ensemble_mse,
    held_out_forces,
    material_mean,
)
from gmvh_core.learn.run import TrainedRun, load_run


def members(root: Path, first: TrainedRun, name: str, k: int, count: int) -> list[TrainedRun]:
    """The study's own training of a model and count - 1 more on its split."""
    runs = [first]
    for j in range(1, count):
        out = root / f"{name}_s{k}_m{j}"
        if not (out / "checkpoints" / "best.pt").is_file():
            cfg = dataclasses.replace(first.cfg, seed=1000 * j + k)
            train.train_run(cfg, out, split=first.split)
        runs.append(load_run(out))
    return runs


def study_splits(run_dir: Path, seeds: int) -> Iterator[tuple[int, TrainedRun, TrainedRun]]:
    """(seed, the study's points run, its first-frame IF control) of each of `seeds` splits:
    RUN, RUN/seeds/s1, ... and RUN/controls/first_frame/sK."""
    main_run = load_run(run_dir)
    for k in range(seeds):
        seed = main_run.cfg.seed + k
        points = main_run if k == 0 else load_run(run_dir / "seeds" / f"s{seed}")
        first = load_run(run_dir / "controls" / "first_frame" / f"s{seed}")
        if points.split.test != first.split.test:
            sys.exit(f"seed {seed}: the first-frame control is of another split")
        yield seed, points, first


def mse(runs: list[TrainedRun], keys: list[str]) -> tuple[float, float, float]:
    """(one training's MSE, the members' mean MSE, the MSE of their mean curve)."""
    each, ensemble = ensemble_mse(runs, keys)
    return each[0], float(np.mean(each)), ensemble


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        sys.exit(__doc__.split("\n\n")[1])
    root, run_dir = Path(argv[0]), Path(argv[1])
    count = int(argv[2]) if len(argv) > 2 else 5
    seeds = int(argv[3]) if len(argv) > 3 else 3
    print(f"{count} members; MSE: one training / mean of the members' MSE / their mean curve")
    for k, (seed, points, first) in enumerate(study_splits(run_dir, seeds)):
        p_runs = members(root, points, "points", k, count)
        f_runs = members(root, first, "if", k, count)
        train_f, held = _phase_forces(points, points.split.train), held_out_forces(points)
        oracle = material_mean(points, train_f, held["test"], points.cfg.force_norm)["test_mse"]
        for part in ("test", "unseen"):
            keys = getattr(points.split, part)
            p, f = mse(p_runs, keys), mse(f_runs, keys)
            line = (f"seed {seed} {part:6s} points {p[0]:.4f} / {p[1]:.4f} / {p[2]:.4f}   "
                    f"IF {f[0]:.4f} / {f[1]:.4f} / {f[2]:.4f}   ratio one {p[0] / f[0]:.3f}, "
                    f"ensemble {p[2] / f[2]:.3f}")  # fmt: skip
            if part == "test":
                line += f"   oracle {oracle:.4f} ({oracle / f[2]:.3f} of the IF ensemble)"
            print(line, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
