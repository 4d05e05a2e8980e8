"""`gmvh track DATA --out TRACKS`: track every clip, skip cached ones, print a summary table."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from gmvh_core.args import int_at_least, parse_ints
from gmvh_core.errors import GmvhError
from gmvh_core.parallel import EXECUTORS
from gmvh_core.tracking.config import BACKEND_NAMES, PRESETS, preset

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    p = sub.add_parser("track", help="track the ROI grid of every clip of a data set")
    p.add_argument("data", help="data set folder (DATA)")
    p.add_argument("--out", required=True, help="tracks folder (TRACKS)")
    p.add_argument("--backend", default=None, help=f"one of {', '.join(BACKEND_NAMES)} (lk)")
    p.add_argument(
        "--preset",
        default="default",
        help=f"tracking preset, one of {', '.join(PRESETS)} (the one named 'default' unless given)",
    )
    p.add_argument(
        "--roi",
        default=None,
        help="X,Y,W,H in the stored clips' pixels, on the first tracked frame (ingest's --roi "
        "is in the source video's)",
    )
    p.add_argument("--grid", default=None, help="M,N: initial rows and points per row")
    p.add_argument("--workers", type=int_at_least(1), default=1, help="parallel clips")
    p.add_argument("--executor", default="process", choices=EXECUTORS, help="process pool or ray")
    p.add_argument("--material", nargs="+", action="extend", default=None, help="only these")
    p.add_argument("--max-clips", type=int_at_least(1), default=None, help="track at most N clips")
    p.add_argument(
        "--frame-stride",
        type=int_at_least(0),
        default=None,
        help="video frames per time step (0: the largest that fits the phase; default: the "
        "preset's, 1)",
    )
    p.add_argument("--cotracker-checkpoint", default=None,
                   help="checkpoint of your CoTracker (e.g. CoTracker 3's scaled_online.pth); "
                   "recorded as an absolute path with its SHA-1")  # fmt: skip
    p.add_argument("--cotracker-device", default=None,
                   help="torch device CoTracker runs on, e.g. cuda (default: cpu)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gmvh_core.tracking.dataset import format_table, legend, track_dataset

    config = preset(args.preset)
    if args.backend is not None and args.backend not in BACKEND_NAMES:  # (before its flags)
        config.with_(backend=args.backend).validate()
    for flag, value in (("--cotracker-checkpoint", args.cotracker_checkpoint),
                        ("--cotracker-device", args.cotracker_device)):  # fmt: skip
        if value and (args.backend or config.backend) != "cotracker":
            raise GmvhError(None, f"{flag} is for --backend cotracker (it would change the "
                            "tracks' settings and be ignored)")  # fmt: skip
    grid = parse_ints(args.grid, 2, "--grid") if args.grid else (None, None)
    config = config.with_(
        backend=args.backend,
        grid_rows=grid[0],
        grid_cols=grid[1],
        frame_stride=args.frame_stride,
        cotracker_checkpoint=args.cotracker_checkpoint,
        cotracker_device=args.cotracker_device,
    )
    if config.backend == "cotracker":
        from gmvh_core.tracking.cotracker import pin_checkpoint

        config = pin_checkpoint(config)
    roi = parse_ints(args.roi, 4, "--roi") if args.roi else None
    summary = track_dataset(
        args.data,
        args.out,
        config,
        workers=args.workers,
        executor=args.executor,
        materials=args.material,
        max_clips=args.max_clips,
        roi=roi,  # type: ignore[arg-type]
    )
    print(format_table(summary))
    print(legend())
    print(f"{summary['tracked']} clips tracked, {summary['cached']} cached -> {args.out}")
    return 0
