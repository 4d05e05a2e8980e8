"""docs/CLI.md: every `gmvh` command's --help, as argparse prints it (one source: the parser).

`python -m workbench.clidoc > docs/CLI.md` writes it again; a test checks it is current."""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator

WIDTH = 100  # the help's line width in the file (a terminal's would vary)

HEADER = """# gmvh command reference

Every command's `--help`, as `gmvh` prints it. Written by `python -m workbench.clidoc >
docs/CLI.md` (`tests/foundation/test_cli_doc.py` fails when it is out of date). What the
commands write: [FORMAT.md](FORMAT.md); how the pieces fit: the [README](../README.md).
"""


def _commands(
    parser: argparse.ArgumentParser,
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """(prog, parser) of `parser` and of each subcommand under it, depth first."""
    yield parser.prog, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # (aliases: once)
                yield from _commands(sub)


def reference() -> str:
    """The markdown of docs/CLI.md."""
    from workbench.cli import build_parser

    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(WIDTH)  # (argparse sizes its help from the terminal)
    try:
        parts = [HEADER]
        for prog, parser in _commands(build_parser()):
            parts.append(f"## `{prog}`\n\n```text\n{parser.format_help().rstrip()}\n```\n")
    finally:
        if before is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = before
    return "\n".join(parts)


if __name__ == "__main__":
    print(reference(), end="")
