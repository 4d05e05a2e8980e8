"""Does augmenting the tracks lift the points model past one frame (IF) on seen materials?

Usage: python docs/experiments/augment_force.py OUT_ROOT NOISE DROP LK_RUN [LK_RUN ...]

The points model's training loss ends below its validation loss, and weight decay or dropout
did not close that (docs/RESULTS.md, "Force from motion"). Augmenting its input was not tried.
For each LK_RUN (a `gmvh train` run on LK tracks whose `gmvh evaluate` trained
`ablations/if_clip`) this trains the same recipe on the same split into OUT_ROOT/<run name>,
with every training batch changed afresh: Gaussian noise of std NOISE (in the input's ROI
units, where the ROI's width is 2) on the x and y of the alive points, and each grid point's
whole track dropped (mask and position 0) with probability DROP. Validation and test inputs
are not changed. It prints, force scaled per clip, the seen test MSE over the LK run's IF of
the points without and with augmentation and of the label oracle.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch.utils.data.distributed import DistributedSampler

from gmvh_core.learn import train
from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.evaluate import _phase_forces, held_out_forces, material_mean, score_force_run
from gmvh_core.learn.run import load_run


def augmented_epoch(noise: float, drop: float) -> Any:
    """train._train_epoch (one process) with each batch's tracks changed."""

    def epoch_fn(cfg: TrainConfig, net: torch.nn.Module, opt: torch.optim.Optimizer,
                 xy: tuple[torch.Tensor, torch.Tensor], force: torch.Tensor,
                 epoch: int) -> float:  # fmt: skip
        x, y = xy
        sampler: DistributedSampler[int] = DistributedSampler(
            cast(Any, range(len(x))), num_replicas=1, rank=0, seed=cfg.seed
        )
        sampler.set_epoch(epoch)
        order = torch.tensor(list(sampler), dtype=torch.long)
        gen = torch.Generator().manual_seed(cfg.seed * 1000 + epoch)
        net.train()
        total, count = 0.0, 0
        for i in range(0, len(order), cfg.batch_size):
            idx = order[i : i + cfg.batch_size]
            xb = x[idx].clone()  # B C T R N: x, y, mask
            mask = xb[:, -1:]
            keep = (torch.rand(xb.shape[0], 1, 1, *xb.shape[3:], generator=gen) >= drop).float()
            mask = mask * keep
            pos = xb[:, :-1] + noise * torch.randn(xb[:, :-1].shape, generator=gen)
            xb = torch.cat([pos * mask, mask], dim=1)
            opt.zero_grad()
            loss = train._loss(cfg, net(xb, force[idx]), y[idx])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        return total / max(count, 1)

    return epoch_fn


def main(args: list[str]) -> None:
    if len(args) < 4:
        sys.exit(__doc__.split("\n\n")[1])
    root, noise, drop = Path(args[0]), float(args[1]), float(args[2])
    train._train_epoch = augmented_epoch(noise, drop)  # type: ignore[assignment]
    ratios: dict[str, list[float]] = {}
    for lk_dir in args[3:]:
        lk = load_run(lk_dir)
        if lk.cfg.force_norm != "clip" or lk.cfg.features != "pos":
            sys.exit(f"{lk_dir}: the run must scale the force per clip and take 'pos' tracks")
        out = root / lk.path.name
        if not (out / "checkpoints" / "best.pt").is_file():
            train.train_run(lk.cfg, out, split=lk.split)
        aug = load_run(out)
        if_run = load_run(lk.path / "ablations" / "if_clip")
        if if_run.split != lk.split or aug.split != lk.split:
            sys.exit(f"{lk_dir}: the splits differ")
        oracle = material_mean(lk, _phase_forces(lk, lk.split.train),
                               held_out_forces(lk)["test"], "clip")["test_mse"]  # fmt: skip
        s = {"points": score_force_run(lk)["test_mse"],
             "points_aug": score_force_run(aug)["test_mse"],
             "if": score_force_run(if_run)["test_mse"], "oracle": oracle}  # fmt: skip
        best = min(h["val_loss"] for h in aug.history["epochs"])
        cells = ", ".join(f"{k} {v:.4f} ({v / s['if']:.3f})" for k, v in s.items())
        print(f"{out}: seen test MSE (/ IF): {cells}; best val {best:.4f}", flush=True)
        for k, v in s.items():
            ratios.setdefault(k, []).append(v / s["if"])
    print("mean over IF: " + ", ".join(f"{k} {np.mean(v):.3f}" for k, v in ratios.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
