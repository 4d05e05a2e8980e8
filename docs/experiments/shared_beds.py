"""How much do held-out clips gain from sharing a settled bed with training clips?

Usage: python docs/experiments/shared_beds.py RUN

`gmvh simulate` settles a few beds per material (`--beds`; the gm15 and demo presets: 4) and
drags the probe through each several times; each clip's bed is learn/data.dataset_beds. Split
by clip, a run's held-out clips share beds with its training clips. Real recordings usually
re-make the bed for each drag. For each held-out seen clip of RUN (val/test), it predicts the
force scaled per clip (the model's target) by the mean of its material's training clips on the
same bed, and by the mean of as many training clips of that material on other beds (50 random
draws). It prints both MSEs: a gap means the bed itself carries part of a clip's force. RUN
must be split by clip (`gmvh train --split-by clip`, or a run made before that option): split
by bed, no held-out clip shares a bed with a training clip.
"""

from __future__ import annotations

import sys

import numpy as np
from force_residual import split_targets

from gmvh_core.learn.data import dataset_beds
from gmvh_core.recording import load_dataset


def main(run_dir: str) -> None:
    run, ex, y, split, mats = split_targets(run_dir)
    ds = load_dataset(run.cfg.data)
    named = dataset_beds(ds)
    bed = np.array([named.get(k) or k for k in ex.keys])  # unknown: its own bed
    train, rng = split == "train", np.random.default_rng(0)
    same_mse, other_mse = [], []
    for i in np.flatnonzero(split != "train"):
        same = np.flatnonzero(train & (mats == mats[i]) & (bed == bed[i]))
        other = np.flatnonzero(train & (mats == mats[i]) & (bed != bed[i]))
        if len(same) == 0 or len(other) < len(same):
            continue
        same_mse.append(((y[i] - y[same].mean(0)) ** 2).mean())
        draws = [rng.choice(other, len(same), replace=False) for _ in range(50)]
        other_mse.append(np.mean([((y[i] - y[d].mean(0)) ** 2).mean() for d in draws]))
    if not same_mse:
        sys.exit(f"no held-out clip of {run_dir} shares a bed with a training clip "
                 f"(split_by {run.split.split_by!r})")  # fmt: skip
    same, other = np.mean(same_mse), np.mean(other_mse)
    print(f"{len(same_mse)} held-out clips: MSE from the same bed's training clips {same:.4f}, "
          f"from as many on other beds {other:.4f}")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__.split("\n\n")[1])
    main(sys.argv[1])
