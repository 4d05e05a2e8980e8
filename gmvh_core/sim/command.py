"""CLI: `gmvh simulate`, `gmvh materials`, `gmvh physics`."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from gmvh_core.args import finite_float, int_at_least
from gmvh_core.args import seed as seed_arg
from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    atomic_write_json,
    check_not_inside_outputs,
    check_out_file,
    check_replaces_own,
    json_loads,
    json_text,
)
from gmvh_core.parallel import EXECUTORS
from gmvh_core.provenance import provenance
from gmvh_core.recording import CATALOG_NAME, DATASET_NAME, MAX_DEPTH_M, MAX_SPEED_MPS, MIN_DEPTH_M
from gmvh_core.sim.config import PRESETS, get_preset

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    p = sub.add_parser("simulate", help="simulate probe-drag clips into a data set folder")
    p.add_argument("--material", nargs="+", action="extend",
                   help="material names (one or more, or the flag again; default all)")  # fmt: skip
    p.add_argument(
        "--catalog", type=Path,
        help="catalog TOML (default: the --out data set's own catalog.toml, else shipped gm15)",
    )  # fmt: skip
    p.add_argument("--clips", type=int_at_least(1), default=1, help="clips per material")
    p.add_argument("--seed", type=seed_arg, default=0, help="base seed")
    p.add_argument("--preset", default="gm15", choices=list(PRESETS), help="sim config preset")
    p.add_argument(
        "--depth-cm",
        type=finite_float(100 * MIN_DEPTH_M, high=100 * MAX_DEPTH_M),
        help="probe depth, cm (overrides preset)",
    )
    p.add_argument(
        "--speed-mps",
        type=finite_float(positive=True, high=MAX_SPEED_MPS),
        help="drag speed the clips stand for, m/s",
    )
    p.add_argument(
        "--sim-speed-mps",
        type=finite_float(positive=True, high=MAX_SPEED_MPS),
        help="drag speed simulated, m/s",
    )
    p.add_argument("--frames", type=int_at_least(2), help="video frames per clip")
    p.add_argument("--beds", type=int_at_least(1),
                   help="settled beds per material, reused by its clips in turn (default: the "
                        "preset's, 4 for demo and gm15; --beds equal to --clips gives every "
                        "clip its own bed, at one bed's settling more per clip)")  # fmt: skip
    p.add_argument("--friction-jitter", type=finite_float(low=0, below=1),
                   help="vary each clip's grain friction by a factor in [1 - J, 1 + J] (J under "
                        "1), as day-to-day conditions do (default 0: the catalog's "
                        "friction)")  # fmt: skip
    p.add_argument("--packing-jitter", type=finite_float(low=0, high=1),
                   help="pour each settled bed with its grains' friction times a factor in "
                        "[1 - P, 1]: a bed poured with less friction packs denser, as one "
                        "raked and tapped between drags does (default 0: the catalog's "
                        "friction)")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="data set folder")
    p.add_argument("--workers", type=int_at_least(1), default=1, help="parallel workers")
    p.add_argument("--executor", default="process", choices=EXECUTORS, help="process pool or ray")
    p.set_defaults(func=cmd_simulate)

    m = sub.add_parser("materials", help="list the material catalog")
    m.add_argument("--catalog", type=Path, help="catalog TOML (default: shipped gm15)")
    shown = m.add_mutually_exclusive_group()
    shown.add_argument("--json", action="store_true", help="print the full entries as JSON")
    shown.add_argument(
        "--toml",
        action="store_true",
        help="print the catalog file itself, comments and all: the start of your own catalog "
        "(gmvh materials --toml > my.toml, edit, then --catalog my.toml)",
    )
    m.set_defaults(func=cmd_materials)

    ph = sub.add_parser("physics", help="physical sanity report of the simulated drag")
    ph.add_argument("--out", type=Path, help="write the report as JSON here")
    ph.add_argument("--seed", type=seed_arg, default=0, help="seed of the first bed")
    ph.add_argument(
        "--beds", type=int_at_least(1), default=4, help="beds to average each force over"
    )
    ph.add_argument(
        "--material",
        default="base",
        help="material of the catalog (default base: disks; base_polygon: polygons)",
    )
    ph.add_argument(
        "--catalog", type=Path,
        help="catalog TOML of --material (default: the shipped controlled catalog)",
    )  # fmt: skip
    ph.set_defaults(func=cmd_physics)


def cmd_simulate(args: argparse.Namespace) -> int:
    from gmvh_core.sim.clip import simulate_dataset

    cfg = get_preset(args.preset).with_(
        depth_cm=args.depth_cm,
        speed_mps=args.speed_mps,
        sim_speed_mps=args.sim_speed_mps,
        frames=args.frames,
        beds_per_material=args.beds,
        friction_jitter=args.friction_jitter,
        packing_jitter=args.packing_jitter,
    )
    cfg.validate()
    if cfg.packing_jitter > 0 and cfg.beds_per_material == 1 and args.clips > 1:
        log.warning("--packing-jitter varies the packing from one settled bed to the next, and "
                    "each material has one bed here (the %s preset's; --beds): its %d clips "
                    "share one packing (give --beds, e.g. --beds %d)", args.preset, args.clips,
                    args.clips)  # fmt: skip
    if args.workers < 1:
        raise GmvhError(None, "--workers must be >= 1")
    own = Path(args.out) / CATALOG_NAME  # (a data set's own catalog, as ingest takes it)
    takes_own = args.catalog is None and (Path(args.out) / DATASET_NAME).is_file() \
        and own.is_file()  # fmt: skip
    if takes_own:
        log.info("%s: the data set's own catalog (give --catalog for another)", own)
    catalog = load_catalog(own if takes_own else args.catalog)
    for name in args.material or []:
        if takes_own and name not in catalog:
            known = ", ".join(catalog.names())
            raise GmvhError(
                own, f"unknown material {name!r} in this data set's catalog (known: {known}): "
                "add its table to this file (its other materials unchanged), or simulate "
                "into a new --out",
            )  # fmt: skip
        catalog[name]  # unknown names fail before any work
    paths = simulate_dataset(
        args.out,
        catalog,
        args.material,
        args.clips,
        args.seed,
        cfg,
        workers=args.workers,
        executor=args.executor,
    )
    from gmvh_core.recording import load_dataset

    held = len(load_dataset(args.out).clips)  # (earlier runs' other materials or clips too)
    print(
        f"{len(paths)} clip{' asked for is' if len(paths) == 1 else 's asked for are'} in "
        f"{args.out}" + (f" (it holds {held})" if held != len(paths) else "")
    )
    return 0


def cmd_materials(args: argparse.Namespace) -> int:
    catalog = load_catalog(args.catalog)
    if args.toml:  # (the text load_catalog read and checked)
        sys.stdout.write(catalog.text)
        return 0
    if args.json:
        print(json_text({n: m.to_dict() for n, m in catalog.materials.items()}))
        return 0
    head = ("name", "size mm", "sim r mm", "kg/m^3", "mu", "coh kPa")
    print(f"{head[0]:16} {head[1]:>8} {head[2]:>8} {head[3]:>7} {head[4]:>5} {head[5]:>7}  classes")

    def num(v: float | None, width: int, digits: int) -> str:  # (-: not known, recordings only)
        return f"{'-':>{width}}" if v is None else f"{v:{width}.{digits}f}"

    for m in catalog.materials.values():
        print(
            f"{m.name:16} {num(m.size_mm, 8, 2)} {m.sim_radius_mm:8.2f} "
            f"{num(m.density_kg_m3, 7, 0)} {m.friction:5.2f} {m.cohesion:7.2f}  "
            f"{m.size_class or '-'}/{m.density_class or '-'}"
        )
    print(f"({len(catalog.materials)} materials from {catalog.path})")
    for line in catalog.class_contradictions():
        log.warning("%s: %s", catalog.path, line)
    return 0


PHYSICS_KEYS = ("depth_force", "density_ratio", "checks")  # what every physics report holds


def check_physics_out(out: Path) -> None:
    """Refuse an --out that exists and is not an earlier physics report (a user's notes were
    replaced by one: found by a walkthrough)."""
    check_replaces_own(out, _is_physics_report, "a physics report gmvh wrote", "--out")


def _is_physics_report(path: Path) -> bool:
    try:
        found = json_loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(found, dict) and all(k in found for k in PHYSICS_KEYS)


def cmd_physics(args: argparse.Namespace) -> int:
    from gmvh_core.sim.physics import PhysicsConfig, physics_report

    if args.out:
        check_out_file(args.out, probe=True)
        check_not_inside_outputs(Path(args.out), "--out")
        check_physics_out(Path(args.out))
    catalog = str(args.catalog) if args.catalog else None
    if catalog and args.material not in load_catalog(catalog):  # (the default, base, is the
        known = ", ".join(load_catalog(catalog).names())  # shipped controlled catalog's)
        raise GmvhError(args.catalog, f"no material {args.material!r} here (known: {known}): "
                        "give --material NAME")  # fmt: skip
    report = physics_report(
        PhysicsConfig(material=args.material, catalog=catalog, seed=args.seed, n_beds=args.beds)
    )
    d = {"material": args.material, "catalog": catalog or "shipped controlled",
         "seed": args.seed, "beds": args.beds, **report.to_dict(),
         "provenance": provenance()}  # fmt: skip
    if args.out:
        atomic_write_json(args.out, d)
    print(f"{args.material}: mean force over travel H..2H (N), {report.n_grains} grains per bed")
    print("  depth cm -> N: " + ", ".join(f"{k}: {v:.3f}" for k, v in report.depth_force.items()))
    print(f"  depth exponent: {report.depth_exponent:.2f}")
    print(f"  density x2 -> force x{report.density_ratio:.3f}")
    print(
        "  friction -> N: " + ", ".join(f"{k}: {v:.3f}" for k, v in report.friction_force.items())
    )
    print(
        "  sim speed m/s -> N: " + ", ".join(f"{k}: {v:.3f}" for k, v in report.speed_force.items())
    )
    print(f"  speed change: {100 * report.speed_change:.1f}%")
    for name, ok in report.checks.items():
        print(f"  [{'ok' if ok else 'FAIL'}] {name}")
    if args.out:
        print(f"report: {args.out}")
    return 0 if report.ok else 1
