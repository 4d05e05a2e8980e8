"""`gmvh reproduce` builds its stages from the preset: the parallel options reach every stage."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from gmvh_core.presets import get_preset
from gmvh_core.report import STUDY_STAGES, timing_section
from workbench import demo
from workbench.demo import ESTIMATE, EXPORT, _run_stage, stages


def _option(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


def _study_before(tmp_path: Path, key: str) -> Path:
    """A gm15 study folder made before the setting `key` existed (its pipeline.json without
    it), one stage finished."""
    made = json.loads(json.dumps(get_preset("gm15").__dict__))
    del made[key]
    out = tmp_path / f"before_{key}"
    out.mkdir()
    (out / "pipeline.json").write_text(json.dumps(
        {"preset": "gm15", "config": made, "stages": {"simulate": {"runs": 1}}}))  # fmt: skip
    return out


@pytest.mark.parametrize("executor", ["process", "ray"])
def test_executor_and_workers_reach_simulate_and_track(tmp_path: Path, executor: str) -> None:
    cfg = get_preset("gm15", executor=executor, workers=5)
    plan = dict(stages(cfg, tmp_path))
    commands = plan["simulate"] + plan["track"]
    assert len(commands) == 6  # data, beach sands, controlled set: simulated and tracked
    for argv in commands:
        assert _option(argv, "--executor") == executor
        assert _option(argv, "--workers") == "5"
    assert all("--executor" not in argv for argv in plan["train"] + plan["analyze"])


@pytest.mark.parametrize("preset", ["demo", "gm15"])
def test_publish_checks_every_stage_the_study_runs(tmp_path: Path, preset: str) -> None:
    """`gmvh publish` refuses a study with a stage missing from report.STUDY_STAGES' list:
    that list must be the demo's own stages, in order."""
    names = [name for name, _ in stages(get_preset(preset), tmp_path)] + [ESTIMATE, EXPORT]
    assert names == list(STUDY_STAGES)


def test_gm15_preset_is_the_paper_scale_design(tmp_path: Path) -> None:
    cfg = get_preset("gm15")
    sim = dict(stages(cfg, tmp_path))["simulate"][0]
    assert _option(sim, "--clips") == "100"
    assert sim.count("--material") == len(cfg.seen) + len(cfg.unseen) == 15
    assert len(cfg.unseen) == 5


def test_an_interrupted_stage_keeps_its_time(tmp_path: Path, monkeypatch) -> None:
    state: dict[str, Any] = {"stages": {}}
    clock = [100.0]  # a fake clock: the stage takes what the test says, not the machine
    monkeypatch.setattr(demo, "time", SimpleNamespace(perf_counter=lambda: clock[0]))

    def interrupted() -> None:
        clock[0] += 7.0
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run_stage(state, tmp_path, "simulate", interrupted)
    _run_stage(state, tmp_path, "simulate", lambda: None)
    saved = json.loads((tmp_path / "pipeline.json").read_text())["stages"]["simulate"]
    assert saved["interrupted_runs"] == 1 and saved["runs"] == 1
    assert saved["seconds_total"] == 7.0 and saved["seconds_last"] == 0.0
    table = "\n".join(timing_section({"stages": {"simulate": saved}}))
    assert "| simulate |" in table and "| 1 | 1 |" in table


def test_a_resumed_stage_names_the_code_that_did_its_work(tmp_path: Path, monkeypatch) -> None:
    """A study resumed at a later commit: its finished stages only check their outputs, in
    seconds. The table named the new commit alone, as if it had made them."""
    state: dict[str, Any] = {"stages": {}}
    clock, commit = [0.0], ["aaaa111"]
    monkeypatch.setattr(demo, "time", SimpleNamespace(perf_counter=lambda: clock[0]))
    monkeypatch.setattr(demo, "git_state", lambda: (commit[0], None))

    def takes(seconds: float) -> Any:
        def stage() -> None:
            clock[0] += seconds

        return stage

    _run_stage(state, tmp_path, "simulate", takes(2100.0))
    commit[0] = "bbbb222"  # (resumed after a fix)
    _run_stage(state, tmp_path, "simulate", takes(3.0))
    saved = json.loads((tmp_path / "pipeline.json").read_text())["stages"]["simulate"]
    assert saved["commit"] == "bbbb222"  # (the last run's, as before)
    assert [(r["commit"], r["seconds"]) for r in saved["history"]] == [
        ("aaaa111", 2100.0), ("bbbb222", 3.0)]  # fmt: skip
    row = next(r for r in timing_section(state) if r.startswith("| simulate |"))
    assert row.endswith("| `aaaa111` 2100.0 s, `bbbb222` 3.0 s |")
    older = {"stages": {"track": {"commit": "cccc333", "seconds_total": 5.0, "runs": 1}}}
    row = next(r for r in timing_section(older) if r.startswith("| track |"))
    assert row.endswith("| `cccc333` (last run) |")  # (a pipeline.json from before the list)


def test_frames_and_skip_baselines_reach_their_stages(tmp_path: Path) -> None:
    from workbench.cli import build_parser

    args = build_parser().parse_args(["reproduce", "--frames", "180", "--skip-baselines"])
    assert (args.frames, args.skip_baselines) == (180, True)
    plan = dict(stages(get_preset("gm15", sim_frames=180, baselines=False), tmp_path))
    assert [_option(argv, "--frames") for argv in plan["simulate"]] == ["180"] * 3
    assert "--skip-baselines" in plan["evaluate"][0]
    default = dict(stages(get_preset("gm15"), tmp_path))
    assert all("--frames" not in argv for argv in default["simulate"])
    assert "--skip-baselines" not in default["evaluate"][0]


def test_inits_reach_the_evaluate_stage_the_command_and_the_report(tmp_path: Path) -> None:
    """`gmvh reproduce --inits 5`: evaluate trains each model 5 times, the study's command
    spells it out, REPORT.md shows the trainings' table; without it, none of them."""
    from workbench.cli import build_parser
    from workbench.demo import _setting

    assert build_parser().parse_args(["reproduce", "--inits", "5"]).inits == 5
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reproduce", "--inits", "0"])
    plan = dict(stages(get_preset("gm15", inits=5), tmp_path))
    assert _option(plan["evaluate"][0], "--inits") == "5"
    assert "--inits" not in dict(stages(get_preset("gm15"), tmp_path))["evaluate"][0]
    assert _setting("inits", 1, 5) == "made with --inits 1, not 5"
    from gmvh_core.errors import GmvhError

    # (a script's preset, as the CLI refuses --inits with --skip-baselines)
    with pytest.raises(GmvhError, match="inits=3 trains the baselines 3 times each: not with "
                       "baselines=False"):  # fmt: skip
        get_preset("gm15", baselines=False, inits=3)
    assert get_preset("gm15", baselines=False, inits=1).inits == 1
    for odd in (0, True, 2.0):
        with pytest.raises(GmvhError, match="inits must be an integer >= 1"):
            get_preset("gm15", inits=odd)
    with pytest.raises(GmvhError, match="3 frames leave no constant-speed phase"):
        get_preset("gm15", sim_frames=3)  # (a script's preset too, before any stage)
    assert get_preset("gm15", sim_frames=170).sim_frames == 170  # (a 0.5 s ramp + 155 steps)
    with pytest.raises(GmvhError, match="--frames 169: .* holds 154 frames"):
        get_preset("gm15", sim_frames=169)
    from workbench.demo import _load_state

    study = _study_before(tmp_path, "inits")
    assert _load_state(study, get_preset("gm15"))["stages"]  # (resumed as made)
    with pytest.raises(GmvhError, match="made with --inits 1, not 5"):
        _load_state(study, get_preset("gm15", inits=5))
    from gmvh_core.report import inits_section, study_command

    config = json.loads(json.dumps(get_preset("gm15", inits=5).__dict__))
    state = {"preset": "gm15", "config": config}
    assert study_command(state, tmp_path / "s").endswith("--inits 5 --out s")
    old = {k: v for k, v in config.items() if k != "inits"}  # (a study before the setting)
    assert "--inits" not in study_command({"preset": "gm15", "config": old}, tmp_path / "s")
    models = {m: {"test_mse_mean": 0.1 + i / 100, "test_mse_sd": 0.002, "unseen_mse_mean": 0.2,
                  "unseen_mse_sd": 0.004, "test_mse_mean_ratio_to_if": 1.0 + i / 10,
                  "ensemble_test_mse_ratio_to_if": 0.9, "unseen_mse_mean_ratio_to_if": None,
                  "ensemble_unseen_mse_ratio_to_if": 0.95}
              for i, m in enumerate(("if", "vf", "points"))}  # fmt: skip
    block = {"inits": 5, "force_norm": "clip", "seeds": [0, 1000], "models": models}
    text = "\n".join(inits_section({"comparison_inits": block}))
    assert "### 5 trainings of each model (force scaled per clip)" in text
    assert "| tracked points -> force | 0.1200 ± 0.0020 | 0.2000 ± 0.0040 | 1.200 | 0.900 |" in text
    assert "| n/a | 0.950 |" in text
    assert inits_section({}) == []
    # the comparison's other points row: the path's where the main run is the paper's model,
    # and the main run's points named as the path's where the other row is the paper's
    with_path = {**block, "models": {**models, "points_path": models["vf"]}}
    assert "| tracked points + motion path -> force (not the paper's) | 0.1100" in "\n".join(
        inits_section({"comparison_inits": with_path}))  # fmt: skip
    paper = {**block, "models": {**models, "points_paper": models["vf"]}}
    text = "\n".join(inits_section({"comparison_inits": paper}))
    assert "| tracked points + motion path -> force (not the paper's) | 0.1200" in text
    assert "| tracked points -> force (the paper's model, no motion path) | 0.1100" in text
    from workbench.cli import main as gmvh

    out = tmp_path / "refused"
    assert gmvh(["reproduce", "--inits", "2", "--skip-baselines", "--out", str(out)]) == 2
    assert not out.exists()  # (refused before any stage)


def test_report_reads_its_stage_files_or_names_them(tmp_path: Path) -> None:
    from gmvh_core.errors import GmvhError
    from gmvh_core.report import write_report

    state: dict[str, Any] = {"preset": "tiny", "config": {}, "stages": {}}
    (tmp_path / "run").mkdir()
    metrics = tmp_path / "run" / "metrics.json"
    metrics.write_text('{"comparison": ')  # cut short
    with pytest.raises(GmvhError) as err:
        write_report(tmp_path, state)
    assert err.value.where == str(metrics)
    metrics.write_text(json.dumps({"comparison": {"clip": {"if": {}}}}))  # no VF, no points
    with pytest.raises(GmvhError, match="lacks what REPORT.md reads") as err:
        write_report(tmp_path, state)
    assert err.value.where == str(tmp_path)
    row = {m: {"test_mse": 0.1, "unseen_mse": 0.2} for m in ("if", "vf", "points")}
    row["mean_curve"] = {"test_mse": 0.12, "unseen_mse": 0.25, "test_ratio_to_if": 1.2,
                         "unseen_ratio_to_if": 1.25}  # fmt: skip
    metrics.write_text(json.dumps({"comparison": {"clip": row}}))
    text = write_report(tmp_path, state).read_text()
    assert "| floor: the mean training curve for every clip | 0.1200 | 0.2500 | 1.200 |" in text
    assert "every other row trains inside `gmvh evaluate`" in text


DRIVER = """
import signal, sys
from pathlib import Path
from workbench import cli, demo
signal.signal(signal.SIGTERM, cli.terminate)
sys.executable = sys.argv[1]  # the stage commands: a stand-in that waits to be stopped
plan = {name: [[name]] for name in ("evaluate", "embed", "analyze")}
Path(sys.argv[2]).mkdir()
try:
    demo._run_side_by_side({"stages": {}}, Path(sys.argv[2]), plan, demo.SIDE_BY_SIDE, 2)
except KeyboardInterrupt:
    sys.exit(130)
"""
FAKE = """#!/bin/sh
trap 'kill $nap; touch "$MARKS/stopped-$3"; exit 143' TERM
touch "$MARKS/started-$3"
sleep 60 &
nap=$!
wait
"""


def test_kill_stops_the_side_by_side_stages_and_starts_no_next(tmp_path: Path) -> None:
    """`kill` reaches only the study's own process: it stops the stage commands running side
    by side (evaluate | embed -> analyze), and analyze never starts."""
    import os
    import signal
    import subprocess
    import sys
    import time

    marks = tmp_path / "marks"
    marks.mkdir()
    fake = tmp_path / "fake_python"
    fake.write_text(FAKE)
    fake.chmod(0o755)
    env = {**os.environ, "MARKS": str(marks)}
    study = subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(fake), str(tmp_path / "study")], env=env
    )
    try:
        deadline = time.monotonic() + 120  # (a wait for the children to start, not a timing)
        while not {"started-evaluate", "started-embed"} <= {p.name for p in marks.iterdir()}:
            assert study.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        study.send_signal(signal.SIGTERM)
        assert study.wait(timeout=60) == 130
    finally:
        if study.poll() is None:
            study.kill()
    names = {p.name for p in marks.iterdir()}
    assert {"stopped-evaluate", "stopped-embed"} <= names
    assert "started-analyze" not in names  # the next stage of the branch was not started


def test_an_interrupted_stage_command_interrupts_the_study() -> None:
    """Exit 130 or 143 (the command's own Ctrl-C or kill) is an interrupt, not a failed stage
    (exit 2)."""
    from gmvh_core.errors import GmvhError, Terminated

    with pytest.raises(KeyboardInterrupt) as stop:
        demo._call(lambda argv: 130, ["train"])
    assert not isinstance(stop.value, Terminated)
    with pytest.raises(Terminated):  # (its `kill`: exit 143, so the study's exit says kill too)
        demo._call(lambda argv: 143, ["train"])
    with pytest.raises(GmvhError, match="stage command failed \\(exit 2\\)"):
        demo._call(lambda argv: 2, ["train"])

    def refused(argv: list[str]) -> int:  # (a stage's CLI raises its error past it, in a study)
        raise GmvhError("/d/run/config.json", "not a run folder")

    with pytest.raises(GmvhError) as err:  # one line: the stage's error, naming the stage
        demo._call(refused, ["train", "--out", "/d/run"])
    assert str(err.value) == "/d/run/config.json: not a run folder (stage: gmvh train --out /d/run)"


def test_the_estimates_table_says_why_each_clip_has_its_own_threshold() -> None:
    from gmvh_core.report import estimates_section

    est = {"score": 7.47, "threshold": 4.71, "inputs": "video alone"}
    lines = estimates_section(
        {"beach_near-c000": {"estimate": {"ood": True, "ood_score": est, "nearest": []},
                             "command": "gmvh estimate RUN --video V"}},
        None,
    )  # fmt: skip
    text = "\n".join(lines)
    assert "| beach_near-c000 |" in text and "**yes** (7.47 / 4.71, video alone; no)" in text
    assert "scales made with the clip itself" in text and "`gmvh estimate RUN --video V`" in text
    # an interval bound no draw gave is null in estimates.json (standard JSON): n/a, not a
    # failed report ("a stage's output lacks what REPORT.md reads")
    extra = {"size_mm": [7.39, None, None], "density_force_kg_m3": [None, None, None]}
    lines = estimates_section(
        {"rice-force": {"estimate": {"ood": False, "ood_score": est, "nearest": [],
                                     "extra": extra}, "command": "gmvh estimate"}}, None,
    )  # fmt: skip
    row = next(ln for ln in lines if ln.startswith("| rice-force |"))
    assert "| 7.39 [n/a, n/a] |" in row and row.count("| n/a |") >= 2


def test_a_study_never_replaces_a_users_report_or_estimates(tmp_path: Path) -> None:
    """Without pipeline.json (written before the first stage) REPORT.md and estimates.json in
    --out are the user's own: refused before any work."""
    from workbench.cli import main

    out = tmp_path / "mine"
    out.mkdir()
    (out / "REPORT.md").write_text("MY OWN REPORT")
    (out / "estimates.json").write_text('{"mine": 1}')
    assert main(["reproduce", "--preset", "tiny", "--out", str(out), "--headless"]) == 2
    assert (out / "REPORT.md").read_text() == "MY OWN REPORT"
    assert sorted(p.name for p in out.iterdir()) == ["REPORT.md", "estimates.json"]


def test_a_users_files_in_the_export_folder_are_refused_before_any_stage(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The export is the last stage: its folder is checked before the first."""
    from workbench.cli import main

    out = tmp_path / "study"
    (out / "export").mkdir(parents=True)
    (out / "export" / "report.md").write_text("my notes")
    assert main(["reproduce", "--preset", "tiny", "--out", str(out), "--headless"]) == 2
    assert "an export would replace your report.md" in capsys.readouterr().err
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "export",
        "export/report.md",
    ]


def test_publish_of_a_file_says_it_is_a_file(tmp_path: Path) -> None:
    """It said "study folder not found" of a path that was there (found by a walkthrough)."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.report import publish_study

    report = tmp_path / "REPORT.md"
    report.write_text("# a study's report\n")
    with pytest.raises(GmvhError, match="a file, not a study folder"):
        publish_study(report, tmp_path / "dest")
    with pytest.raises(GmvhError, match="study folder not found"):
        publish_study(tmp_path / "none", tmp_path / "dest")
    assert not (tmp_path / "dest").exists()


def test_features_reach_the_train_stage_and_the_study_command(tmp_path: Path) -> None:
    """`gmvh reproduce --features pos_disp`: the study's points model reads that input (its
    train command says so), REPORT.md's command spells it out, and a study made before the
    setting resumes as made (pos), not under another input."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.report import study_command
    from workbench.cli import build_parser
    from workbench.demo import _load_state

    assert build_parser().parse_args(["reproduce", "--features", "pos_vel"]).features == "pos_vel"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reproduce", "--features", "vel"])
    train = dict(stages(get_preset("gm15", features="pos_disp"), tmp_path))["train"][0]
    assert _option(train, "--features") == "pos_disp"
    assert "--features" not in dict(stages(get_preset("gm15"), tmp_path))["train"][0]
    with pytest.raises(GmvhError, match="features must be one of pos, pos_disp, pos_vel"):
        get_preset("gm15", features="vel")
    config = json.loads(json.dumps(get_preset("gm15", features="pos_disp").__dict__))
    assert study_command({"preset": "gm15", "config": config}, tmp_path / "s").endswith(
        "--features pos_disp --out s")  # fmt: skip
    old = {k: v for k, v in config.items() if k != "features"}  # (a study before the setting)
    assert "--features" not in study_command({"preset": "gm15", "config": old}, tmp_path / "s")
    study = _study_before(tmp_path, "features")
    assert _load_state(study, get_preset("gm15"))["stages"]  # (resumed as made)
    with pytest.raises(GmvhError, match="made with --features pos, not pos_disp"):
        _load_state(study, get_preset("gm15", features="pos_disp"))


def test_a_motion_path_reaches_the_train_stage_and_the_study_command(tmp_path: Path) -> None:
    """`gmvh reproduce --motion-path 16`: the study's points model has the path (its train
    command says so), REPORT.md's command spells it out, a study made before the setting
    resumes as made (none), and a negative count is refused."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.report import study_command
    from workbench.cli import build_parser
    from workbench.demo import _load_state

    assert build_parser().parse_args(["reproduce", "--motion-path", "16"]).motion_path == 16
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reproduce", "--motion-path", "-2"])
    train = dict(stages(get_preset("gm15", motion_path=16), tmp_path))["train"][0]
    assert _option(train, "--motion-path") == "16"
    assert "--motion-path" not in dict(stages(get_preset("gm15"), tmp_path))["train"][0]
    with pytest.raises(GmvhError, match="motion_path must be an integer >= 0"):
        get_preset("gm15", motion_path=-1)
    config = json.loads(json.dumps(get_preset("gm15", motion_path=16).__dict__))
    assert study_command({"preset": "gm15", "config": config}, tmp_path / "s").endswith(
        "--motion-path 16 --out s")  # fmt: skip
    from gmvh_core.presets import STUDY_FLAGS, study_before

    assert set(study_before({"motion_path": 16})) <= set(
        STUDY_FLAGS
    )  # (REPORT.md's command spells each as its flag)
    study = _study_before(tmp_path, "motion_path")
    assert _load_state(study, get_preset("gm15"))["stages"]  # (resumed as made)
    with pytest.raises(GmvhError, match="made with --motion-path 0, not 16"):
        _load_state(study, get_preset("gm15", motion_path=16))


def test_the_motion_paths_design_reaches_the_train_stage_and_resumes_as_made(
    tmp_path: Path,
) -> None:
    """`gmvh reproduce --motion-path 16 --motion-design grid` trains that design; a study made
    with a path before the design existed read the grid (session 44's) and resumes only as
    that, while one made without a path resumes whatever the design."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.report import study_command
    from workbench.demo import _load_state

    rows = dict(stages(get_preset("gm15", motion_path=16), tmp_path))["train"][0]
    assert _option(rows, "--motion-design") == "rows"
    grid = get_preset("gm15", motion_path=16, motion_design="grid")
    assert _option(dict(stages(grid, tmp_path))["train"][0], "--motion-design") == "grid"
    assert "--motion-design" not in dict(stages(get_preset("gm15"), tmp_path))["train"][0]
    with pytest.raises(GmvhError, match="motion_design must be one of rows, grid"):
        get_preset("gm15", motion_path=16, motion_design="cols")
    made = json.loads(json.dumps(get_preset("gm15", motion_path=16).__dict__))
    del made["motion_design"]
    out = tmp_path / "with_path"
    out.mkdir()
    (out / "pipeline.json").write_text(json.dumps(
        {"preset": "gm15", "config": made, "stages": {"simulate": {"runs": 1}}}))  # fmt: skip
    assert _load_state(out, grid)["stages"]  # (resumed as made)
    with pytest.raises(GmvhError, match="made with --motion-design grid, not rows"):
        _load_state(out, get_preset("gm15", motion_path=16))
    assert study_command({"preset": "gm15", "config": made}, out).endswith(
        "--motion-path 16 --motion-design grid --out with_path")  # fmt: skip
    plain = _study_before(tmp_path, "motion_design")
    assert _load_state(plain, get_preset("gm15"))["stages"]
    assert "--motion-design" not in study_command(json.loads(
        (plain / "pipeline.json").read_text()), plain)  # fmt: skip


def test_a_study_whose_clips_hold_fewer_phase_frames_than_the_tracking_steps_is_refused() -> None:
    """The tiny preset's 0.2 s ramp takes 6 frames at 30 fps and its tracking 24 steps: 30
    frames are the fewest a study of it can track."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.presets import get_preset

    assert get_preset("tiny", sim_frames=30).sim_frames == 30
    with pytest.raises(GmvhError, match="--frames 29: the clips' constant-speed phase holds 23"):
        get_preset("tiny", sim_frames=29)
