"""Another tracks input against a study's own 5 trainings of each model (`--inits 5`).

Usage: python docs/experiments/feature_force_inits.py RUN OUT_ROOT FEATURES [MEMBERS]

`gmvh evaluate RUN --inits N` trains IF, VF and the points N times on the run's split
(training seeds 0, 1000, ...; the run itself and `ablations/<model>_clip[_init<j>]`). This
trains MEMBERS (default 5) points models with FEATURES (`pos_disp`, `pos_vel`, `pos_fill`) of
the same recipe, seeds and split into OUT_ROOT/<FEATURES>_m<j>, and prints, on the seen test and the
unseen clips, each group's members' mean MSE and the MSE of their mean curve (the ensemble),
with their ratios to IF's. Unlike `feature_force.py` (3 splits of a study, IF from analyze's
first-frame controls) it reads one split and evaluate's own IF and VF, so the `pos`, IF and
VF lines repeat metrics.json's `comparison_inits` to the last digit.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from gmvh_core.learn import train
from gmvh_core.learn.run import TrainedRun, load_run

sys.path.insert(0, str(Path(__file__).parent))  # (its sibling's line of ratios)
from feature_force import ratios_line  # noqa: E402


def study_members(run: Path, model: str, count: int) -> list[TrainedRun]:
    """The `count` trainings of `model` that `gmvh evaluate RUN --inits count` made."""
    abl = run / "ablations"
    first = load_run(run) if model == "points" else load_run(abl / f"{model}_clip")
    return [first] + [load_run(abl / f"{model}_clip_init{j}") for j in range(1, count)]


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        sys.exit(__doc__.split("\n\n")[1])
    run, root, features = Path(argv[0]), Path(argv[1]), argv[2]
    count = int(argv[3]) if len(argv) > 3 else 5
    points = load_run(run)
    groups = {name: study_members(run, model, count)
              for name, model in (("pos", "points"), ("if", "if"), ("vf", "vf"))}  # fmt: skip
    new = []
    for j in range(count):
        out = root / f"{features}_m{j}"
        if not (out / "checkpoints" / "best.pt").is_file():
            cfg = dataclasses.replace(points.cfg, seed=points.cfg.seed + 1000 * j,
                                      features=features, cache_dir="")  # fmt: skip
            train.train_run(cfg, out, split=points.split)
        new.append(load_run(out))
    groups[features] = new
    print(f"{count} members each; MSE: the members' mean / their ensemble (each over IF's)")
    for part in ("test", "unseen"):
        print(f"{part:6s} " + ratios_line(groups, getattr(points.split, part))[0], flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
