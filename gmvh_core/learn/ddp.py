"""Data-parallel training under torchrun (CPU, gloo):

    torchrun --nproc_per_node 2 -m gmvh_core.learn.ddp --data DATA --tracks TRACKS --out RUN

Each process trains on its DistributedSampler shard; gradients are averaged; rank 0 writes.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from gmvh_core.errors import INTERRUPTED, GmvhError, os_error_line
from gmvh_core.learn.command import add_train_arguments, train


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gmvh-ddp", description=__doc__.splitlines()[0])
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    args.ddp = True
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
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
    except KeyboardInterrupt:  # Ctrl-C reaches every rank: one line, from rank 0 (each rank
        # printed its traceback); the last checkpoint is whole (written atomically)
        if os.environ.get("RANK", "0") == "0":
            print(f"{INTERRUPTED} (resume with --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
