"""docs/CLI.md is every command's --help as the parser prints it now."""

from __future__ import annotations

from pathlib import Path

from workbench.cli import build_parser
from workbench.clidoc import _commands, reference

DOC = Path(__file__).resolve().parents[2] / "docs" / "CLI.md"


def _words(text: str) -> list[str]:
    """The text without its layout: argparse's column widths differ between Python versions
    (3.13 aligns a subcommand list its own way)."""
    return text.split()


def test_cli_reference_is_current() -> None:
    want = reference()
    assert _words(DOC.read_text(encoding="utf-8")) == _words(want), (
        "docs/CLI.md is out of date: run `python -m workbench.clidoc > docs/CLI.md`"
    )


def test_cli_reference_holds_every_command_and_flag() -> None:
    text = reference()
    progs = [prog for prog, _ in _commands(build_parser())]
    assert {"gmvh track", "gmvh bench workbench", "gmvh estimate"} <= set(progs)
    for prog, parser in _commands(build_parser()):
        section = text.split(f"## `{prog}`\n", 1)[1].split("\n## ", 1)[0]
        for action in parser._actions:
            for flag in action.option_strings:
                assert flag in section, (prog, flag)
