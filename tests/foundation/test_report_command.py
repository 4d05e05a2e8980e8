"""REPORT.md names the exact `gmvh reproduce` command of its study."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from gmvh_core.presets import get_preset
from gmvh_core.report import study_command


def test_command_spells_out_what_differs_from_the_preset() -> None:
    cfg = asdict(get_preset("gm15", clips=20))
    state = {"preset": "gm15", "config": cfg}
    expected = "gmvh reproduce --preset gm15 --clips 20 --out out"
    assert study_command(state, Path("/x/out")) == expected


def test_command_of_a_default_study_has_no_extra_options() -> None:
    state = {"preset": "tiny", "config": asdict(get_preset("tiny"))}
    assert study_command(state, Path("o")) == "gmvh reproduce --preset tiny --out o"


def test_command_is_quoted_for_the_shell() -> None:
    """A study in `$d & 'x'` was named unquoted: pasted, the shell split (and ran) it."""
    import shlex

    state = {"preset": "tiny", "config": asdict(get_preset("tiny"))}
    text = study_command(state, Path("/tmp/Stud ü/$d & 'x'"))
    assert shlex.split(text) == ["gmvh", "reproduce", "--preset", "tiny", "--out", "$d & 'x'"]
