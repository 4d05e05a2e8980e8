"""Does a time-aligned path from the motion to the force let the tracked points beat one frame?

Usage: python docs/experiments/motion_path.py RUN [RUN ...]

force_residual.py found that a ridge regression on time-lagged motion series of the tracks
predicts part of a seen test clip's force beyond its material's mean curve (on the 20-clip
packing set of session 43, P = 0: the label oracle's test MSE 0.1089 becomes 0.0927), while the
points model, whose 4-D latent is all its decoder sees, stays above the oracle: a 4-D code of
the whole clip cannot say when in it the force rises and falls. `gmvh train --motion-path C`
adds a path from the motion around each step to the force at that time. For each RUN
(`gmvh train`, any --motion-path; runs of one seed share their split and may share their IF
and VF ablations: copy `ablations/` from one to the other first) this trains or reuses the IF
and VF ablations on the run's split (as `gmvh evaluate` does, the run's force scaling only) and
prints the seen test and unseen MSE of IF, VF, the points, the points the comparison trains
beside them (with the path where RUN has none, without it where RUN has it), the label
oracle and the mean training curve, with their ratios to IF, and each model's training
minutes and ms per case.
"""

from __future__ import annotations

import sys

from gmvh_core.learn.evaluate import comparison
from gmvh_core.learn.run import load_run

ROWS = ("if", "vf", "points", "points_path", "points_paper", "material_mean", "mean_curve")


def cells(row: dict[str, dict[str, float | None]], part: str) -> str:
    out = []
    for m in (m for m in ROWS if m in row):
        got, ratio = row[m].get(f"{part}_mse"), row[m].get(f"{part}_ratio_to_if")
        if got is not None and ratio is not None:
            out.append(f"{m} {got:.4f} ({ratio:.3f})")
    return ", ".join(out)


def main(runs: list[str]) -> None:
    for run_dir in runs:
        run = load_run(run_dir)
        row = comparison(run, both_norms=False)[run.cfg.force_norm]
        head = f"{run_dir} (motion_path {run.cfg.motion_path}, seed {run.cfg.seed})"
        print(f"{head}: seen test MSE (/ IF): {cells(row, 'test')}", flush=True)
        if run.split.unseen:
            print(f"{head}: unseen MSE (/ IF): {cells(row, 'unseen')}", flush=True)
        cost = ", ".join(f"{m} {row[m]['train_minutes']:.1f} min, {row[m]['ms_per_case']:.2f} ms"
                         for m in ROWS[:5] if m in row)  # fmt: skip
        print(f"{head}: training minutes and ms per case: {cost}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__.split("\n\n")[1])
    main(sys.argv[1:])
