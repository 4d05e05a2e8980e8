"""`gmvh bench train`: full training time at GM15 size, ms per case, FLOP/s vs matmul FLOP/s.

Without a GM15-size data set of tracks on disk this trains on synthetic arrays of the exact
input shape (3 x 155 x 49 x 12: x, y and the visibility mask of 49 x 12 points over 155 steps)
and count (800 train, 100 validation clips), through the same epoch loop as `gmvh train`
(checkpoints included); early stopping is off so every epoch of the preset is timed.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gmvh_core.args import int_at_least
from gmvh_core.args import seed as seed_arg
from gmvh_core.learn.config import MOTION_DESIGNS, PRESETS, make_config

if TYPE_CHECKING:
    from gmvh_core.learn.data import Examples

# torch and the model are imported where they run: `gmvh --help` builds this module's parser

log = logging.getLogger(__name__)
SHAPE = (3, 155, 49, 12)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="gm15", choices=sorted(PRESETS), help="training config")
    p.add_argument(
        "--train-clips", type=int_at_least(1), default=800, help="training clips (GM15: 800)"
    )
    p.add_argument(
        "--val-clips", type=int_at_least(1), default=100, help="validation clips (GM15: 100)"
    )
    p.add_argument("--epochs", type=int_at_least(1), help="epochs to time (default: the preset's)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the synthetic arrays")
    p.add_argument("--motion-path", type=int_at_least(0), default=0, metavar="C",
                   help="time the points model with a motion path of C channels (`gmvh train "
                   "--motion-path`; recorded as section train_motion_path; default 0: the "
                   "paper's model, section train)")  # fmt: skip
    p.add_argument(
        "--motion-design",
        choices=MOTION_DESIGNS,
        default="rows",
        help="that path's design (`gmvh train --motion-design`; default rows)",
    )
    p.add_argument(
        "--threads", type=int_at_least(0), default=0, help="torch threads (0: torch's default)"
    )
    p.add_argument(
        "--default-malloc",
        action="store_true",
        help="leave glibc's mmap and trim thresholds as they are (gmvh raises them for "
        "training), to measure what that gains",
    )


def section(args: argparse.Namespace) -> str:
    """The results section this run records: the paper's model and one with a motion path are
    both kept, and a run of another setup than the goals' (another preset, other clip counts,
    fewer or more epochs than the preset's) records beside them, named by what differs: a tiny
    run to try the command replaced the GM15 numbers in bench/results.json and the README.
    The goals' setup is the README's command: `--threads 1`, the rows design, gmvh's malloc."""
    base = "train_motion_path" if args.motion_path else "train"
    parts = [base]
    if args.preset != "gm15":
        parts.append(args.preset)
    if (args.train_clips, args.val_clips) != (800, 100):
        parts.append(f"{args.train_clips}+{args.val_clips}clips")
    if args.epochs is not None and args.epochs != PRESETS[args.preset].get("epochs"):
        parts.append(f"{args.epochs}epochs")
    if args.motion_path and args.motion_design != "rows":
        parts.append(args.motion_design)
    if args.threads != 1:  # (the README's numbers are of one thread: `--threads 1`)
        parts.append(f"{args.threads}threads" if args.threads else "defaultthreads")
    if args.default_malloc:
        parts.append("defaultmalloc")
    return "_".join(parts)


def synthetic(n: int, seed: int, force_samples: int = 405) -> Examples:
    """Random-walk tracks with a mask and smooth random force curves of the real shapes."""
    from gmvh_core.learn.data import Examples

    rng = np.random.default_rng(seed)
    x = np.empty((n, *SHAPE), np.float32)
    for i in range(n):
        walk = np.cumsum(rng.normal(0, 0.01, size=(2, *SHAPE[1:])), axis=1, dtype=np.float32)
        x[i, :2] = walk + rng.uniform(-1, 1, size=(2, 1, *SHAPE[2:]))
        x[i, 2] = rng.random(SHAPE[1:]) > 0.1
    t = np.linspace(0, 1, force_samples, dtype=np.float32)
    force = 1 + rng.random((n, 1)) * (1 + t) + 0.1 * rng.normal(size=(n, force_samples))
    return Examples(
        x=x,
        force=force.astype(np.float32),
        materials=[f"m{i % 10}" for i in range(n)],
        keys=[f"m{i % 10}/c{i:04d}" for i in range(n)],
    )


def step_flops(cfg: Any, batch: int) -> tuple[float, float]:
    """FLOPs per clip of one training step (forward + backward) and of inference."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from gmvh_core.learn.model import build_model

    model = build_model(cfg)
    x, y = torch.zeros(batch, *SHAPE), torch.zeros(batch, cfg.force_samples)
    with FlopCounterMode(display=False) as fc:
        torch.nn.functional.mse_loss(model(x), y).backward()
    train = fc.get_total_flops() / batch
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        model(x)
    return float(train), float(fc.get_total_flops() / batch)


def inference_ms(
    cfg: Any, cases: int = 40, blocks: int = 5, batch: int = 1, rates: list[float] | None = None
) -> list[float]:
    """The encoder-decoder's time per clip at a batch of `batch`, ms: the median of each of
    `blocks` blocks of `cases` calls, after a warm-up (on a shared machine one median of 50
    calls moved 2x minutes apart: the blocks' spread says how much of it is the machine's).
    With `rates`, a matmul sample (GFLOP/s, the mean of one before and one after) is appended
    for each block, so that each block's time can be read against the machine's speed then."""
    import torch

    from gmvh_core.bench import matmul_sample
    from gmvh_core.learn.model import build_model

    model = build_model(cfg).eval()
    x = torch.randn(batch, *SHAPE)
    out = []
    with torch.inference_mode():  # (as TrainedRun.encode and .predict run it)
        for _ in range(5):
            model(x)
        for _ in range(blocks):
            before = matmul_sample() if rates is not None else 0.0
            times = []
            for _ in range(cases):
                t0 = time.perf_counter()
                model(x)
                times.append((time.perf_counter() - t0) * 1e3 / batch)
            out.append(float(np.median(times)))
            if rates is not None:
                rates.append((before + matmul_sample()) / 2)
    return out


def at_fastest(ms: list[float], rates: list[float]) -> float:
    """The median block time scaled to the fastest matmul sample of the same blocks: what the
    model takes when the machine runs at its best in this run (each block's ms x its matmul
    rate / the fastest rate; a block that ran while the machine was slowed counts as it would
    have at full speed, since both are compute-bound on the same core)."""
    best = max(rates)
    return float(np.median([m * r / best for m, r in zip(ms, rates, strict=True)]))


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, str]]:
    import torch

    from gmvh_core.bench import matmul_gflops
    from gmvh_core.learn.train import fit
    from gmvh_core.memory import keep_freed_memory, leave_default

    if args.default_malloc:
        leave_default()
    estimate_threads = torch.get_num_threads()  # (gmvh estimate's: torch's default)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    path = {"motion_path": args.motion_path, "motion_design": args.motion_design}
    cfg = make_config(args.preset, input_shape=list(SHAPE), **path)
    cfg.epochs = args.epochs or cfg.epochs
    cfg.patience = cfg.epochs + 1  # time every epoch
    data = {
        "train": synthetic(args.train_clips, args.seed),
        "val": synthetic(args.val_clips, args.seed + 1),
    }
    load_before = round(os.getloadavg()[0], 2)  # other work on the machine slows every number
    peak_before = matmul_gflops()
    with tempfile.TemporaryDirectory(prefix="gmvh-bench-train-") as tmp:
        t0 = time.perf_counter()
        st = fit(cfg, data, Path(tmp))
        seconds = time.perf_counter() - t0
    peak_after = matmul_gflops()  # the machine's best of before and after is the peak
    gflops_peak = max(peak_before, peak_after)
    per_train, per_infer = step_flops(cfg, cfg.batch_size)
    flops = st.epoch * (per_train * args.train_clips + per_infer * args.val_clips)
    achieved = flops / seconds / 1e9
    rates: list[float] = []
    ms_blocks = inference_ms(cfg, blocks=9, rates=rates)
    ms = float(np.median(ms_blocks))
    batched = float(np.median(inference_ms(cfg, cases=8, blocks=3, batch=cfg.batch_size)))
    threads = torch.get_num_threads()
    at_estimate = ms
    if threads != estimate_threads:  # (timed as `gmvh estimate` runs the model too)
        torch.set_num_threads(estimate_threads)
        at_estimate = float(np.median(inference_ms(cfg)))
        torch.set_num_threads(threads)
    numbers = {
        "data": f"synthetic arrays {'x'.join(map(str, SHAPE))}, {args.train_clips} train + "
        f"{args.val_clips} val clips (random values of the tracks' shape: the cost does not "
        "depend on them)",
        "motion_path": f"{args.motion_path} ({args.motion_design})" if args.motion_path else 0,
        "torch_threads": threads,
        "load_average_1min_before": load_before,
        # (after the inference timing: near 1 with one thread busy, higher with other work)
        "load_average_1min_after": round(os.getloadavg()[0], 2),
        # fit() raised glibc's mmap/trim thresholds (gmvh_core.memory): False where it could not
        "freed_memory_kept": keep_freed_memory(),
        "epochs": st.epoch,
        "train_minutes": seconds / 60,
        "seconds_per_epoch": seconds / max(st.epoch, 1),
        "inference_batch": 1,
        "ms_per_case": ms,  # (the median of the blocks' medians)
        "ms_per_case_blocks_min": min(ms_blocks),
        "ms_per_case_blocks_max": max(ms_blocks),
        # the same blocks scaled to the fastest matmul sample taken around them (at_fastest)
        "ms_per_case_at_fastest_matmul": at_fastest(ms_blocks, rates),
        "matmul_gflops_per_s_around_blocks_min": min(rates),
        "matmul_gflops_per_s_around_blocks_max": max(rates),
        "estimate_torch_threads": estimate_threads,
        "ms_per_case_estimate_threads": at_estimate,  # (batch 1 at those threads)
        "batched_inference_batch": cfg.batch_size,  # (throughput, as over a data set's clips)
        "ms_per_case_batched": batched,
        "train_gflops_per_s": achieved,
        "matmul_gflops_per_s_before": peak_before,
        "matmul_gflops_per_s_after": peak_after,
        "matmul_gflops_per_s": gflops_peak,
        "flops_fraction": achieved / gflops_peak,
        "inference_fraction": per_infer / (ms / 1e3) / 1e9 / gflops_peak,
    }
    # (the ms goal is read at the machine's fastest speed in this run: the raw median moves
    # 1.8-3.3 ms with the neighbours' load, the time x matmul rate within +-15%; README)
    goals = {"ms_per_case_at_fastest_matmul": "<= 2", "flops_fraction": ">= 0.3"}
    full = make_config(args.preset, input_shape=list(SHAPE), **path).epochs
    if (args.train_clips, args.val_clips, st.epoch) == (800, 100, full):  # the GM15 run
        goals["train_minutes"] = "<= 10"
    if numbers["inference_fraction"] > 1 or numbers["flops_fraction"] > 1:
        log.warning("a measured rate exceeds the matmul peak: the peak sample was low "
                    "(another load on the machine?); run the benchmark again")  # fmt: skip
    return numbers, goals
