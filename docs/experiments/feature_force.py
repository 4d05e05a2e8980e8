"""Which tracks input carries the force best: the positions alone, or with each point's motion?

Usage: python docs/experiments/feature_force.py OUT_ROOT RUN FEATURES [MEMBERS] [SEEDS]

The points model reads the tracked points as x, y and a visibility mask (`--features pos`, the
paper's input). `pos_disp` adds each point's displacement since its first visible step and
`pos_vel` each step's displacement (its velocity), as two more channels; `pos_fill` carries each
lost point on by its alive neighbours' steps (the same 3 channels). For each seed k of a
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

sys.path.insert(0, str(Path(__file__).parent))  # (its sibling's members and splits)
from ensemble_force import members, study_splits  # noqa: E402


def with_input(root: Path, first: TrainedRun, features: str, k: int,
               count: int) -> list[TrainedRun]:  # fmt: skip
    """`count` trainings of `first`'s recipe with the input `features`, on its split."""
    runs = []
    for j in range(count):
        out = root / f"{features}_s{k}_m{j}"
        if not (out / "checkpoints" / "best.pt").is_file():
            cfg = dataclasses.replace(first.cfg, seed=1000 * j + k, features=features,
                                      cache_dir="")  # fmt: skip
            train.train_run(cfg, out, split=first.split)
        runs.append(load_run(out))
    return runs


def ratios_line(groups: dict[str, list[TrainedRun]], keys: list[str]) -> tuple[str, float]:
    """Each group's members' mean MSE / their ensemble's on `keys`, and their ratios to the
    "if" group's; and IF's ensemble MSE."""
    res = {}
    for name, group in groups.items():
        each, ensemble = ensemble_mse(group, keys)
        res[name] = (float(np.mean(each)), ensemble)
    ref = res["if"]
    return "   ".join(
        f"{n} {m:.4f} / {e:.4f} ({m / ref[0]:.3f} / {e / ref[1]:.3f})" for n, (m, e) in res.items()
    ), ref[1]


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        sys.exit(__doc__.split("\n\n")[1])
    root, run_dir, features = Path(argv[0]), Path(argv[1]), argv[2]
    count = int(argv[3]) if len(argv) > 3 else 5
    seeds = int(argv[4]) if len(argv) > 4 else 3
    print(f"{count} members each; MSE: the members' mean / their ensemble (each over IF's)")
    for k, (seed, points, first) in enumerate(study_splits(run_dir, seeds)):
        runs = {"pos": members(root, points, "points", k, count),
                features: with_input(root, points, features, k, count),
                "if": members(root, first, "if", k, count)}  # fmt: skip
        train_f, held = _phase_forces(points, points.split.train), held_out_forces(points)
        oracle = material_mean(points, train_f, held["test"], points.cfg.force_norm)["test_mse"]
        for part in ("test", "unseen"):
            line, if_ensemble = ratios_line(runs, getattr(points.split, part))
            line = f"seed {seed} {part:6s} " + line
            if part == "test":
                line += f"   oracle {oracle:.4f} ({oracle / if_ensemble:.3f} of the IF ensemble)"
            print(line, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
