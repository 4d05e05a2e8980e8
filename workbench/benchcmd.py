"""`gmvh bench {sim,track,train,workbench}`: each area's measurements, recorded in one place.

An area provides a module with `add_arguments(parser)` and `run(args) -> (numbers, goals)`, and
may provide `section(args) -> str`: the results section a run records (default: the area's name).
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys
from pathlib import Path
from typing import Any

from gmvh_core.bench import check_results_file, default_destination, record
from gmvh_core.provenance import git_state

BENCHES = {
    "sim": "gmvh_core.sim.bench",
    "track": "gmvh_core.tracking.bench",
    "train": "gmvh_core.learn.bench",
    "workbench": "workbench.bench",
}


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="run a benchmark; write bench/results.json and the README")
    bsub = p.add_subparsers(dest="bench", required=True, metavar="WHAT")
    for name, module_name in BENCHES.items():
        bp = bsub.add_parser(name, help=f"benchmark {name}")
        module = importlib.import_module(module_name)
        module.add_arguments(bp)
        bp.add_argument(
            "--results",
            type=Path,
            default=None,
            help="JSON file to record in (default: the source checkout's bench/results.json, "
            "with README.md's numbers table refreshed; gmvh installed from a wheel: "
            "bench/results.json in this folder); a file of your own (new, or one gmvh bench "
            "wrote) leaves the README alone. A run of another setup than the README's "
            "(another preset, other clips or epochs) records in a section of its own, named "
            "by what differs",
        )
        bp.set_defaults(func=_runner(name, module))


def _runner(name: str, module: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        if args.results is not None:  # (before the measuring, which may take minutes)
            check_results_file(args.results)
        commit, diff = git_state()  # the code measured: the commit the run starts at
        numbers, goals = module.run(args)
        if git_state() != (commit, diff):  # (a +dirty one changed further too)
            commit += " (the tree changed during the run)"
        elif diff:
            commit += f" (changes {diff})"
        command = "gmvh " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        results, readme = default_destination()
        if args.results is not None:
            results, readme = args.results, None
        section = module.section(args) if hasattr(module, "section") else name
        record(section, command, numbers, goals, results=results, readme=readme, commit=commit)
        for k, v in numbers.items():
            print(f"{section}.{k} = {v}")
        print(f"recorded in {results}" + (f" and {readme.name}'s numbers table" if readme else ""))
        return 0

    return run
