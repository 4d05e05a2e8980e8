"""Data-parallel training under torchrun (CPU, gloo):

    torchrun --nproc_per_node 2 -m gmvh_core.learn.ddp --data DATA --tracks TRACKS --out RUN

Each process trains on its DistributedSampler shard; gradients are averaged; rank 0 writes.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

from gmvh_core.errors import (
    INTERRUPTED,
    GmvhError,
    Terminated,
    interrupt,
    new_command_signals,
    os_error_line,
    terminate,
)
from gmvh_core.learn.command import add_train_arguments, train
from gmvh_core.provenance import command_line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gmvh-ddp", description=__doc__.splitlines()[0])
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    args.ddp = True
    rank = os.environ.get("RANK", "0")
    # every rank said each line (rank 0 speaks for them; an error is said by the rank it is of)
    logging.basicConfig(level=logging.INFO if rank == "0" else logging.ERROR,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    ours = logging.getLogger("gmvh_core")
    # (torchrun stops the other ranks with SIGTERM when one dies: a new run folder was left
    # with its config and no checkpoint, as `gmvh train` leaves none)
    new_command_signals()
    level, term = ours.level, signal.signal(signal.SIGTERM, terminate)
    sigint = signal.signal(signal.SIGINT, interrupt)  # (a second signal let pass: see there)
    if rank != "0":
        ours.setLevel(logging.ERROR)
    try:
        with command_line(torchrun_command(argv if argv is not None else sys.argv[1:])):
            return _main(args, rank)
    finally:  # (as they were: a script's, or a test's, process goes on)
        ours.setLevel(level)
        if term is not None:
            signal.signal(signal.SIGTERM, term)
        if sigint is not None:
            signal.signal(signal.SIGINT, sigint)


def torchrun_command(argv: list[str], env: dict[str, str] | None = None) -> list[str]:
    """The command a run records (provenance.json's `command`): the torchrun line that starts
    these ranks, as far as torchrun tells them (processes a node, nodes), not this module's
    path, whose line run again trains in one process. The process's own is `called_by`."""
    env = dict(os.environ) if env is None else env
    line = ["torchrun", "--nproc_per_node", env.get("LOCAL_WORLD_SIZE", "1")]
    if env.get("GROUP_WORLD_SIZE", "1") != "1":
        line += ["--nnodes", env["GROUP_WORLD_SIZE"]]
    return [*line, "-m", "gmvh_core.learn.ddp", *argv]


def _main(args: argparse.Namespace, rank: str) -> int:
    try:
        if getattr(args, "rerun", False) or getattr(args, "rerun_save", None):
            raise GmvhError(None, "--rerun / --rerun-save stream from `gmvh train`; under "
                            "torchrun they are not supported")  # fmt: skip
        return train(args)
    except GmvhError as exc:
        print(f"gmvh: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the system refuses, as `gmvh train` reports it
        print(f"gmvh: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C reaches every rank: one line, from rank 0
        # (each rank printed its traceback); the last checkpoint is whole (written atomically)
        if rank == "0":
            print(f"{INTERRUPTED} (resume with --resume)", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130


if __name__ == "__main__":
    sys.exit(main())
