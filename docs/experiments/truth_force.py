"""Is the tracker what keeps the tracked points from beating one frame (IF) on seen materials?

Usage: python docs/experiments/truth_force.py LK_RUN TRUTH_RUN [LK_RUN TRUTH_RUN ...]

On the seen test clips the points model reads about what IF reads, and neither beats the label
oracle (each clip's material's mean training curve; docs/RESULTS.md, "Force from motion"). The
LK tracks are noisy and lose points in pores. Here each pair is two `gmvh train` runs on one
data set with the same seed and recipe, one on `gmvh track` (LK) tracks and one on
`gmvh track --backend truth` (the simulator's own grain motion at the same grid). The split
must be the same (it is a function of the data set and the seed): the script refuses a pair
whose splits differ. It prints, force scaled per clip, the seen test MSE of the points on LK
and on true motion, of the LK run's IF ablation (`ablations/if_clip`, as `gmvh evaluate`
trained it) and of the label oracle, each over IF.
"""

from __future__ import annotations

import sys

import numpy as np

from gmvh_core.learn.evaluate import (
    _phase_forces,
    held_out_forces,
    material_mean,
    score_force_run,
)
from gmvh_core.learn.run import load_run


def pair_scores(lk_dir: str, truth_dir: str) -> dict[str, float]:
    """Seen test MSE of the four predictors of one pair (force scaled per clip)."""
    lk, truth = load_run(lk_dir), load_run(truth_dir)
    if lk.split != truth.split:
        sys.exit(f"{truth_dir}: its split differs from {lk_dir}'s")
    if lk.cfg.force_norm != "clip" or truth.cfg.force_norm != "clip":
        sys.exit(f"{lk_dir}, {truth_dir}: both runs must scale the force per clip")
    if_run = load_run(lk.path / "ablations" / "if_clip")
    if if_run.split != lk.split:
        sys.exit(f"{if_run.path}: its split differs from {lk_dir}'s")
    train = _phase_forces(lk, lk.split.train)
    oracle = material_mean(lk, train, held_out_forces(lk)["test"], "clip")["test_mse"]
    return {
        "points_lk": score_force_run(lk)["test_mse"],
        "points_truth": score_force_run(truth)["test_mse"],
        "if": score_force_run(if_run)["test_mse"],
        "oracle": oracle,
    }


def main(args: list[str]) -> None:
    if len(args) < 2 or len(args) % 2:
        sys.exit(__doc__.split("\n\n")[1])
    ratios: dict[str, list[float]] = {}
    for lk_dir, truth_dir in zip(args[::2], args[1::2], strict=True):
        s = pair_scores(lk_dir, truth_dir)
        cells = ", ".join(f"{k} {v:.4f} ({v / s['if']:.3f})" for k, v in s.items())
        print(f"{truth_dir}: seen test MSE (/ IF): {cells}")
        for k, v in s.items():
            ratios.setdefault(k, []).append(v / s["if"])
    print("mean over IF: " + ", ".join(f"{k} {np.mean(v):.3f}" for k, v in ratios.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
