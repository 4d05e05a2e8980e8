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


def test_stage_code_of_runs_without_a_checkout_names_their_versions() -> None:
    """A wheel install has no commit: its runs are told apart by the package version (a
    resume by 0.1.1 of what 0.1.0 made read as one `unknown` row)."""
    from gmvh_core.report import stage_commits

    stage = {
        "history": [
            {"commit": "unknown", "gmvh": "0.1.0", "seconds": 41.9, "run": "finished"},
            {"commit": "unknown", "gmvh": "0.1.1", "seconds": 0.9, "run": "finished"},
            {"commit": "abc1234", "gmvh": "0.1.1", "seconds": 2.0, "run": "finished"},
        ]
    }
    assert stage_commits(stage) == (
        "gmvh 0.1.0 (commit unknown) 41.9 s, `abc1234` 2.0 s, gmvh 0.1.1 (commit unknown) 0.9 s"
    )
    # a pipeline.json written before the version was recorded keeps its commits
    assert stage_commits({"history": [{"commit": "unknown", "seconds": 3.0}]}) == "`unknown` 3.0 s"


def test_code_label_gives_the_version_where_there_is_no_commit() -> None:
    from gmvh_core.provenance import code_label

    assert code_label("unknown", "0.1.0") == "gmvh 0.1.0 (commit unknown)"
    assert code_label("abc1234+dirty", "0.1.0") == "gmvh 0.1.0 at commit `abc1234+dirty`"


def test_a_crafted_report_sources_line_reads_as_none(tmp_path: Path) -> None:
    """A REPORT.md whose sources line nests past the recursion limit, or that is not UTF-8,
    was a traceback in `gmvh publish`: it is a report without recorded sources (the times
    decide, as for one from before they were recorded)."""
    from gmvh_core.report import SOURCES_MARK, _recorded_sources

    report = tmp_path / "REPORT.md"
    report.write_text("# study\n" + SOURCES_MARK + '{"run/metrics.json": "ab"} -->\n')
    assert _recorded_sources(report) == {"run/metrics.json": "ab"}
    report.write_text("# study\n" + SOURCES_MARK + "[" * 100_000 + " -->\n")
    assert _recorded_sources(report) is None
    report.write_bytes(b"# study\n\xff\xfe not UTF-8\n")
    assert _recorded_sources(report) is None


def _row(test: float) -> dict[str, float]:
    return {"test_mse": test, "unseen_mse": 2 * test, "test_ratio_to_if": test / 0.1,
            "unseen_ratio_to_if": test / 0.1, "train_minutes": 1.0, "ms_per_case": 1.0}  # fmt: skip


def test_the_study_report_names_the_points_with_and_without_the_motion_path() -> None:
    """REPORT.md's comparison: the points with the motion path are not the paper's (no paper
    numbers beside them); the paper's model is, whichever of the two the study's main run is.
    A study evaluated before the second points row shows the three rows it has."""
    from gmvh_core.report import MODEL_NAMES, comparison_section, paper_reference

    paper = paper_reference()
    base = {"if": _row(0.1), "vf": _row(0.09), "points": _row(0.11)}
    for other, main_is in (("points_path", "the paper's"), ("points_paper", "the path")):
        lines = comparison_section({"comparison": {"clip": {**base, other: _row(0.08)}}}, paper)
        rows = [ln for ln in lines if ln.startswith("| tracked points")]
        path = next(ln for ln in rows if ln.startswith(f"| {MODEL_NAMES['points_path']}"))
        plain = next(ln for ln in rows if ln.startswith(f"| {MODEL_NAMES['points']} |")
                     or ln.startswith(f"| {MODEL_NAMES['points_paper']}"))  # fmt: skip
        assert len(rows) == 2, main_is
        assert path.endswith("| n/a | n/a | n/a | n/a |")
        assert plain.endswith(f"| {paper['mse']['points']['test']} | "
                              f"{paper['mse']['points']['unseen']} | 0.956 | 0.812 |")  # fmt: skip
        assert ("0.0800" in path) == (other == "points_path"), main_is
        assert any("cannot say when in the clip" in ln for ln in lines)
    old = comparison_section({"comparison": {"clip": base}}, paper)
    assert sum(ln.startswith("| tracked points") for ln in old) == 1
    assert not any("cannot say when in the clip" in ln for ln in old)
