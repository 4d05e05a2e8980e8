"""The `gmvh ingest` subcommand: flags -> IngestConfig -> ingest()."""

from __future__ import annotations

import argparse
from pathlib import Path

from gmvh_core.args import finite_float, int_at_least, max_side_arg, parse_roi
from gmvh_core.errors import GmvhError
from gmvh_core.ingest.core import LAYOUTS, IngestConfig, ingest, warn_if_too_short
from gmvh_core.ingest.forcecsv import FORCE_UNITS, TIME_UNITS, ColumnMapping
from gmvh_core.recording import EDGES, MAX_DEPTH_M, MAX_SPEED_MPS, MAX_TIME_S, MIN_DEPTH_M

COLUMNS = ColumnMapping()  # the default column names of the columns layout


def bed_arg(text: str) -> str:
    """A bed's name: printable, on one line, not empty."""
    name = text.strip()
    if not name or not name.isprintable():
        raise argparse.ArgumentTypeError("a bed's name must be printable text on one line")
    return name


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "ingest",
        help="bring a real recording (video + optional force CSV) into a data set",
        description="Turn a real video (any resolution, frame rate, codec) and an optional force "
        "CSV into DATA/<material>/<clip>/ (see docs/INGEST.md).",
    )
    p.add_argument("--video", type=Path, required=True, help="input video file")
    p.add_argument("--force", type=Path, help="force CSV (omit for a video-only clip)")
    p.add_argument("--material", required=True, help="catalog name of the material")
    p.add_argument("--out", type=Path, required=True, help="data set folder DATA")
    p.add_argument("--clip-id", help="clip folder name (default: the video file name)")
    p.add_argument("--catalog", type=Path, help="catalog TOML when DATA has none yet")
    p.add_argument("--layout", choices=LAYOUTS, default="columns", help="force CSV layout")
    p.add_argument(
        "--row", type=int_at_least(0), default=0, help="drag (0-based row) of a wide file"
    )
    p.add_argument(
        "--skip-rows",
        type=int_at_least(0),
        default=COLUMNS.skip_rows,
        help="lines at the top of the force CSV to skip (an instrument's preamble)",
    )
    p.add_argument("--time-col", default=COLUMNS.time_col, help="time column (columns layout)")
    p.add_argument("--fx-col", default=COLUMNS.fx_col, help="horizontal force column")
    p.add_argument("--fy-col", default=COLUMNS.fy_col, help="vertical force column")
    p.add_argument("--force-col", help="a resultant-force column instead of fx/fy")
    p.add_argument(
        "--time-unit", choices=sorted(TIME_UNITS), default=COLUMNS.time_unit, help="time unit"
    )
    p.add_argument(
        "--force-unit", choices=list(FORCE_UNITS), default=COLUMNS.force_unit, help="force unit"
    )
    p.add_argument(
        "--force-offset-s",
        type=finite_float(-MAX_TIME_S, high=MAX_TIME_S),
        default=0.0,
        help="force time of frame 0",
    )
    p.add_argument(
        "--tare-s", type=finite_float(0.0), default=0.0, help="zero the force on its first T s"
    )
    p.add_argument("--phase-start-s", type=finite_float(), help="phase start (skip detection)")
    p.add_argument("--phase-end-s", type=finite_float(), help="phase end (skip detection)")
    p.add_argument("--entry-edge", choices=EDGES, default="bottom", help="where grains enter")
    p.add_argument("--roi", type=parse_roi, help="tracking ROI X,Y,W,H in source-video pixels")
    p.add_argument(
        "--depth-m", type=finite_float(MIN_DEPTH_M, high=MAX_DEPTH_M), help="probe depth (m)"
    )
    p.add_argument(
        "--speed-mps", type=finite_float(positive=True, high=MAX_SPEED_MPS), help="drag speed (m/s)"
    )
    p.add_argument("--bed", type=bed_arg, default=None,
                   help="name of the bed preparation the drag went through: drags of one bed "
                   "share it, and `gmvh train --split-by bed` keeps them on one side of the "
                   "split (default: the clip is its own bed)")  # fmt: skip
    p.add_argument(
        "--first-frame", type=int_at_least(0), default=0, help="first video frame to keep"
    )
    p.add_argument(
        "--frames", type=int_at_least(1), help="frames to keep from --first-frame (default: all)"
    )
    p.add_argument(
        "--max-side",
        type=max_side_arg,
        default=1280,
        help="cap on the stored video's side (0: keep the full size)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing clip")
    p.set_defaults(func=run)


def _force_flags(args: argparse.Namespace) -> list[tuple[str, object, object]]:
    """The flags that only describe a force CSV: (flag, value given, its default)."""
    return [
        ("--row", args.row, 0),
        ("--skip-rows", args.skip_rows, COLUMNS.skip_rows),
        ("--time-col", args.time_col, COLUMNS.time_col),
        ("--fx-col", args.fx_col, COLUMNS.fx_col),
        ("--fy-col", args.fy_col, COLUMNS.fy_col),
        ("--force-col", args.force_col, None),
        ("--time-unit", args.time_unit, COLUMNS.time_unit),
        ("--force-unit", args.force_unit, COLUMNS.force_unit),
        ("--force-offset-s", args.force_offset_s, 0.0),
        ("--tare-s", args.tare_s, 0.0),
    ]


def config_from_args(args: argparse.Namespace) -> IngestConfig:
    mapping = ColumnMapping(
        time_col=args.time_col,
        fx_col=args.fx_col,
        fy_col=args.fy_col,
        force_col=args.force_col,
        time_unit=args.time_unit,
        force_unit=args.force_unit,
        skip_rows=args.skip_rows,
    )
    if args.layout != "columns" and args.force is None:
        raise GmvhError(None, f"--layout {args.layout} needs --force")
    if args.force is None:  # (a video-only clip would take them without a word)
        given = [flag for flag, value, default in _force_flags(args) if value != default]
        if given:
            verb = "describes" if len(given) == 1 else "describe"
            raise GmvhError(None, f"{', '.join(given)} {verb} --force: give --force too, or "
                            "leave them out for a video-only clip")  # fmt: skip
    return IngestConfig(
        video=args.video,
        material=args.material,
        out=args.out,
        force=args.force,
        clip_id=args.clip_id,
        catalog=args.catalog,
        layout=args.layout,
        row=args.row,
        mapping=mapping,
        force_offset_s=args.force_offset_s,
        tare_s=args.tare_s,
        phase_start_s=args.phase_start_s,
        phase_end_s=args.phase_end_s,
        entry_edge=args.entry_edge,
        roi=args.roi,
        depth_m=args.depth_m,
        speed_mps=args.speed_mps,
        bed=args.bed,
        max_side=args.max_side,
        first_frame=args.first_frame,
        frames=args.frames,
        overwrite=args.overwrite,
    )


def run(args: argparse.Namespace) -> int:
    clip = ingest(config_from_args(args))
    warn_if_too_short(clip)
    m = clip.meta
    kind = "video + force" if m.has_force else "video only (estimation, not training)"
    print(
        f"ingested {clip.path}: {m.width}x{m.height} {m.n_frames} frames at {m.fps:.3f} fps, "
        f"{kind}, phase {m.phase_start_s:.3f}..{m.phase_end_s:.3f} s"
    )
    return 0
