"""Which tracks input carries the force best: the positions alone, or with each point's motion?

Usage: python docs/experiments/feature_force.py OUT_ROOT RUN FEATURES [MEMBERS] [SEEDS]

The points model reads the tracked points as x, y and a visibility mask (`--features pos`, the
paper's input). `pos_disp` adds each point's displacement since its first visible step and
`pos_vel` each step's displacement (its velocity), as two more channels. For each seed k of a
study (default 3: RUN, RUN/seeds/s1, ...; IF: RUN/controls/first_frame/sK, as
`ensemble_force.py`) this trains MEMBERS (default 5) points models with FEATURES on the seed's
split (training seeds 1000 j + k; into OUT_ROOT/<FEATURES>_s<k>_m<j>) and prints, over the run's
force window and scaling, the members' mean MSE and the MSE of their mean curve (the ensemble)
on the seen test and the unseen clips, beside the shipped `pos` members and IF's, which
`ensemble_force.py OUT_ROOT RUN MEMBERS SEEDS` trains into the same OUT_ROOT (this script
trains those too where they are missing), and their ratios to IF's.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from gmvh_core.learn import train
from gmvh_core.learn.evaluate import _phase_forces, ensemble_mse, held_out_forces, material_mean
from gmvh_core.learn.run import TrainedRun, load_run


def trained(out: Path, cfg: train.TrainConfig, first: TrainedRun) -> TrainedRun:
    if not (out / "checkpoints" / "best.pt").is_file():
        train.train_run(cfg, out, split=first.split)
    return load_run(out)


def members(root: Path, first: TrainedRun, name: str, k: int, count: int,
            features: str | None = None) -> list[TrainedRun]:  # fmt: skip
    """`count` trainings of `first`'s recipe on its split: the study's own and count - 1 more
    (ensemble_force.py's names), or, with `features`, `count` new ones with that input."""
    if features is None:
        return [first] + [trained(root / f"{name}_s{k}_m{j}",
                                  dataclasses.replace(first.cfg, seed=1000 * j + k), first)
                          for j in range(1, count)]  # fmt: skip
    return [trained(root / f"{features}_s{k}_m{j}",
                    dataclasses.replace(first.cfg, seed=1000 * j + k, features=features,
                                        cache_dir=""), first)
            for j in range(count)]  # fmt: skip


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        sys.exit(__doc__.split("\n\n")[1])
    root, run_dir, features = Path(argv[0]), Path(argv[1]), argv[2]
    count = int(argv[3]) if len(argv) > 3 else 5
    seeds = int(argv[4]) if len(argv) > 4 else 3
    main_run = load_run(run_dir)
    print(f"{count} members each; MSE: the members' mean / their ensemble (each over IF's)")
    for k in range(seeds):
        seed = main_run.cfg.seed + k
        points = main_run if k == 0 else load_run(run_dir / "seeds" / f"s{seed}")
        first = load_run(run_dir / "controls" / "first_frame" / f"s{seed}")
        if points.split.test != first.split.test:
            sys.exit(f"seed {seed}: the first-frame control is of another split")
        runs = {"pos": members(root, points, "points", k, count),
                features: members(root, points, "points", k, count, features),
                "if": members(root, first, "if", k, count)}  # fmt: skip
        train_f, held = _phase_forces(points, points.split.train), held_out_forces(points)
        oracle = material_mean(points, train_f, held["test"], points.cfg.force_norm)["test_mse"]
        for part in ("test", "unseen"):
            keys = getattr(points.split, part)
            res = {}
            for name, group in runs.items():
                each, ensemble = ensemble_mse(group, keys)
                res[name] = (float(np.mean(each)), ensemble)
            ref = res["if"]
            line = f"seed {seed} {part:6s} " + "   ".join(
                f"{n} {m:.4f} / {e:.4f} ({m / ref[0]:.3f} / {e / ref[1]:.3f})"
                for n, (m, e) in res.items()
            )
            if part == "test":
                line += f"   oracle {oracle:.4f} ({oracle / ref[1]:.3f} of the IF ensemble)"
            print(line, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
