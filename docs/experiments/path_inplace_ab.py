"""What the in-place row summaries of the motion path gain at batch 1 (session of 2026-12-24).

Usage: python docs/experiments/path_inplace_ab.py

The same model weights with the path's forward of commit e585cc3 (`old`: step, mask and
VEL_SCALE as three products, then three means) and the current one (`new`: one diff, the mask
and abs in place, VEL_SCALE after the sums), and the paper's model (`plain`), at one torch
thread as `gmvh bench train --threads 1` times them. Blocks of 20 calls interleaved 40 times,
so the machine's drift falls on all three alike; prints each one's median of block medians
and the paired old - new difference. On the 2-core machine that day, three runs: old 1.665,
1.476 and 1.499 ms, new 1.511, 1.444 and 1.465, plain 0.998, 0.969 and 0.979; old - new 0.174,
0.034 and 0.036 ms. So the change takes about 0.035 ms off the path's 0.5 ms (the first run's
0.17 was the machine's drift).
"""

import copy
import dataclasses
import time
import types

import numpy as np
import torch

from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.data import VEL_SCALE
from gmvh_core.learn.model import build_model


def old_forward(self: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """MotionPath.forward of commit e585cc3 (rows design)."""
    alive = x[:, -1:]
    both = alive[:, :, 1:] * alive[:, :, :-1]
    step = (x[:, :2, 1:] - x[:, :2, :-1]) * both * VEL_SCALE
    h = torch.cat([step.mean(-1), step.abs().mean(-1), both.mean(-1)], 1)
    h = self.time(h.transpose(2, 3).flatten(1, 2))
    return torch.nn.functional.interpolate(h, self.n, mode="linear", align_corners=True)[:, 0]


def main() -> None:
    torch.set_num_threads(1)
    cfg = TrainConfig()
    torch.manual_seed(0)
    x = torch.randn(1, *cfg.input_shape)
    x[:, -1] = (x[:, -1] > 0).float()
    new = build_model(dataclasses.replace(cfg, motion_path=32)).eval()
    old = copy.deepcopy(new)
    old.motion.forward = types.MethodType(old_forward, old.motion)
    plain = build_model(cfg).eval()
    models = {"old": old, "new": new, "plain": plain}
    res: dict[str, list[float]] = {k: [] for k in models}
    with torch.inference_mode():
        print(f"max |old - new| {(old(x) - new(x)).abs().max().item():.2e}")
        for _ in range(40):
            for name, model in models.items():
                for _ in range(3):
                    model(x)
                times = []
                for _ in range(20):
                    t0 = time.perf_counter()
                    model(x)
                    times.append(time.perf_counter() - t0)
                res[name].append(float(np.median(times)) * 1e3)
    for name, v in res.items():
        print(f"{name}: median of 40 block medians {np.median(v):.3f} ms, min {np.min(v):.3f}")
    diff = np.median(np.array(res["old"]) - np.array(res["new"]))
    print(f"old - new, paired blocks: median {diff:.3f} ms")


if __name__ == "__main__":
    main()
