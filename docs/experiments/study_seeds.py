"""Tracked points over IF on every seed of a study, without training anything: `gmvh analyze`
retrains the points model for each extra seed (RUN/seeds/sK) and trains a first-frame control
for every seed (RUN/controls/first_frame/sK), which is an IF model of the run's recipe on
that seed's split. `gmvh evaluate` compares points with IF for seed 0 alone.

Usage: python docs/experiments/study_seeds.py RUN [SEEDS]

For each seed (default 3: the run's seed and the next ones) it prints the test and unseen MSE
of both models, their ratio, the label oracle (the material's mean training curve) and the
mean training curve, all over the run's force window and force scaling.
Made for docs/RESULTS.md on the 20-clip study of session 35 (reports/gm15-20clips).
"""

from __future__ import annotations

import sys
from pathlib import Path

from gmvh_core.learn.evaluate import (
    _phase_forces,
    held_out_forces,
    material_mean,
    mean_curve,
    score_force_run,
)
from gmvh_core.learn.run import load_run


def seed_row(run_dir: Path, offset: int) -> dict[str, float]:
    main = load_run(run_dir)
    seed = main.cfg.seed + offset
    points = main if offset == 0 else load_run(run_dir / "seeds" / f"s{seed}")
    first = load_run(run_dir / "controls" / "first_frame" / f"s{seed}")
    if points.split.test != first.split.test or points.cfg.force_window != first.cfg.force_window:
        raise SystemExit(f"seed {seed}: the first-frame control is of another split or window")
    p, f = score_force_run(points), score_force_run(first)
    norm = points.cfg.force_norm
    train, held = _phase_forces(points, points.split.train), held_out_forces(points)
    floor = mean_curve(train, held, norm)
    return {
        "seed": seed,
        "points_test": p["test_mse"],
        "if_test": f["test_mse"],
        "oracle_test": material_mean(points, train, held["test"], norm)["test_mse"],
        "mean_curve_test": floor["test_mse"],
        "points_unseen": p["unseen_mse"],
        "if_unseen": f["unseen_mse"],
        "mean_curve_unseen": floor["unseen_mse"],
    }


def main(argv: list[str]) -> None:
    run_dir, seeds = Path(argv[0]), int(argv[1]) if len(argv) > 1 else 3
    print("seed  points/IF test  oracle/IF  points/IF unseen   (MSE: points, IF, oracle; unseen)")
    for k in range(seeds):
        r = seed_row(run_dir, k)
        print(f"{r['seed']:4d}  {r['points_test'] / r['if_test']:14.3f}  "
              f"{r['oracle_test'] / r['if_test']:9.3f}  "
              f"{r['points_unseen'] / r['if_unseen']:16.3f}   ({r['points_test']:.4f}, "
              f"{r['if_test']:.4f}, {r['oracle_test']:.4f}; {r['points_unseen']:.4f}, "
              f"{r['if_unseen']:.4f})")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
