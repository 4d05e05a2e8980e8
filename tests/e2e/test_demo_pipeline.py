"""The whole job on the tiny preset, through `gmvh demo`, asserting on what each stage wrote."""

from __future__ import annotations

import csv
import json
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.presets import get_preset
from gmvh_core.recording import load_dataset
from gmvh_core.report import stage_commits
from gmvh_core.tracking.result import TrackResult
from workbench.cli import main


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["demo", "--preset", "tiny", "--headless", "--out", str(out)]) == 0
    return out


def test_simulate_stage(demo_out: Path) -> None:
    cfg = get_preset("tiny")
    ds = load_dataset(demo_out / "data", check_video=True)
    counts = {m: len(c) for m, c in ds.by_material().items()}
    assert counts == {m: cfg.clips for m in cfg.materials}
    extra = load_dataset(demo_out / "extra_data")
    assert set(extra.materials) == set(cfg.extra)
    controlled = load_dataset(demo_out / "controlled_data")
    assert set(controlled.materials) == set(cfg.controlled)
    assert all(c.truth_path.is_file() for c in ds.clips)


def test_track_stage(demo_out: Path) -> None:
    ds = load_dataset(demo_out / "data")
    for clip in ds.clips:
        res = TrackResult.load(demo_out / "tracks" / clip.material / clip.clip_id / "tracks.npz")
        assert res.points.shape[0] == 2 and res.visible.any()
        assert np.isnan(res.points[:, ~res.visible]).all()


def test_train_and_evaluate_stage(demo_out: Path) -> None:
    run = demo_out / "run"
    for name in (
        "config.json",
        "split.json",
        "provenance.json",
        "checkpoints/best.pt",
        "metrics.json",
        "report.md",
    ):
        assert (run / name).is_file(), name
    made = json.loads((run / "provenance.json").read_text())  # the stage's command, not demo's
    assert made["command"][:2] == ["gmvh", "train"] and "called_by" in made
    split = json.loads((run / "split.json").read_text())
    assert {k.split("/")[0] for k in split["unseen"]} == set(get_preset("tiny").unseen)
    assert not set(split["train"]) & set(split["test"])
    assert list((run / "figures").glob("*.png"))


def test_embed_and_analyze_stage(demo_out: Path) -> None:
    run = demo_out / "run"
    with open(run / "latents.csv") as f:
        rows = list(csv.DictReader(f))
    n_clips = len(load_dataset(demo_out / "data").clips)
    assert len(rows) == n_clips
    assert all(np.isfinite(float(r["z0"])) for r in rows)
    assert (run / "axis_pairs.json").is_file()
    props = json.loads((run / "properties.json").read_text())
    external = {Path(e["data"]).name: e for e in props["external"]}
    assert set(external["extra_data"]["flag_rate"]) == set(get_preset("tiny").extra)
    groups = external["controlled_data"]["density_only"]
    assert groups and set(groups[0]["materials"]) == set(get_preset("tiny").controlled)
    # the tiny preset's short drags open no hole in any seen-train bed: the appearance part has
    # no unit and is left out (not scaled by nothing; the demo preset's beds do open them)
    score = json.loads((run / "calibration.json").read_text())["ood_score"]
    assert score["appearance_ref"] is None and score["appearance_unit"] is None
    parts = external["extra_data"]["median_appearance_part"]
    assert set(parts) == set(get_preset("tiny").extra)
    assert all(v is None or not np.isfinite(v) for v in parts.values())


def test_estimate_stage(demo_out: Path) -> None:
    est = json.loads((demo_out / "estimates.json").read_text())
    cfg = get_preset("tiny")
    assert f"{cfg.unseen[0]}-video" in est and f"{cfg.unseen[0]}-force" in est
    for name in est:
        assert "size" in json.dumps(est[name]["estimate"])
        assert est[name]["provenance"]["git_commit"]
        assert est[name]["estimate"]["ood_score"]["appearance_part"] is None  # (left out)
        inputs = est[name]["estimate"]["ood_score"]["inputs"]
        assert inputs == ("video alone" if name.endswith("-video") else "video + force")


def test_workbench_export_and_report(demo_out: Path) -> None:
    rrd = demo_out / "export" / "workbench.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 10_000
    report = (demo_out / "REPORT.md").read_text()
    assert "paper" in report.lower() and "| stage |" in report
    assert "not the growth of holes in the bed: no seen-train clip's bed opens one" in report
    state = json.loads((demo_out / "pipeline.json").read_text())
    stages = state["stages"]
    assert {"simulate", "track", "train", "evaluate", "embed", "analyze", "estimate"} <= set(stages)
    # 2 workers: evaluate ran beside embed -> analyze, each stage logging to its own file
    assert state["side_by_side"] == [["evaluate"], ["embed", "analyze"]]
    for name in ("evaluate", "embed", "analyze"):
        assert f"$ gmvh {name} " in (demo_out / "logs" / f"{name}.log").read_text()
        assert stages[name]["runs"] >= 1 and stages[name]["seconds_last"] > 0
        assert stages[name]["packages"]["torch"] == version("torch")  # (what the stage ran)
    assert "ran side by side" in report
    # each side-by-side stage records the line that gives back its numbers (one torch thread
    # each) and the study's own command (it recorded the child's workbench/cli.py argv)
    for made in (
        json.loads((demo_out / "run" / "metrics.json").read_text())["provenance"],
        json.loads((demo_out / "run" / "calibration.json").read_text())["provenance"],
    ):
        assert made["command"][:5] == ["env", "OMP_NUM_THREADS=1", "MKL_NUM_THREADS=1", "gmvh",
                                       made["command"][4]] and "called_by" in made  # fmt: skip
        assert made["command"][4] in ("evaluate", "embed")


def test_side_by_side_stage_failure_names_its_log(tmp_path: Path) -> None:
    from gmvh_core.errors import GmvhError
    from workbench.demo import _child, _Children

    with pytest.raises(GmvhError) as err:
        _child("evaluate", [["evaluate", str(tmp_path / "no_run")]], tmp_path, 1, _Children())
    msg = str(err.value)
    assert "evaluate.log" in msg and "stage command failed (exit 2)" in msg
    assert "no_run" in msg and "\n" not in msg


def test_rerun_resumes_without_redoing(demo_out: Path) -> None:
    before = (demo_out / "data" / "millet" / "c000" / "meta.json").stat().st_mtime_ns
    assert main(["demo", "--preset", "tiny", "--headless", "--out", str(demo_out)]) == 0
    assert (demo_out / "data" / "millet" / "c000" / "meta.json").stat().st_mtime_ns == before
    stages = json.loads((demo_out / "pipeline.json").read_text())["stages"]
    assert stages["simulate"]["runs"] == 2


def test_publish_copies_the_study_with_its_provenance(demo_out: Path, tmp_path: Path) -> None:
    dest = tmp_path / "reports" / "tiny"
    assert main(["publish", str(demo_out), str(dest)]) == 0
    published = (dest / "REPORT.md").read_text()  # the study's report, its links renamed
    assert "Details: `run-report.md`, `properties.md`, `figures/`, `export/`." in published
    assert published.replace("`run-report.md`", "`run/report.md`").replace(
        "`properties.md`", "`run/properties.md`").replace("`figures/`", "`run/figures/`") == (
        demo_out / "REPORT.md").read_text()  # fmt: skip
    for path in ("run-report.md", "properties.md", "figures", "export", "export/session.json"):
        assert (dest / path).exists()
    # the recording stays in the study (megabytes of frames): the export's report says where
    export = (dest / "export" / "report.md").read_text()
    rrd = (demo_out / "export" / "workbench.rrd").resolve()
    assert rrd.is_file() and not (dest / "export" / "workbench.rrd").exists()
    assert (
        "the command in ../README.md writes it into the study's export/ folder (a viewer" in export
    )
    assert "Open `workbench.rrd`" not in export
    assert (dest / "metrics.json").read_bytes() == (demo_out / "run" / "metrics.json").read_bytes()
    figures = sorted(p.name for p in (demo_out / "run" / "figures").glob("*.png"))
    assert figures and sorted(p.name for p in (dest / "figures").glob("*.png")) == figures
    readme = (dest / "README.md").read_text()
    state = json.loads((demo_out / "pipeline.json").read_text())
    assert "gmvh reproduce --preset tiny" in readme  # the demo runs the same stages
    for name, stage in state["stages"].items():
        assert f"| {name} | {stage_commits(stage)} |" in readme  # (every run's commit)
        assert f"`{stage['commit']}` " in stage_commits(stage)
    # an existing folder is never overwritten, and the first copy stays whole
    before = {p: p.read_bytes() for p in dest.rglob("*") if p.is_file()}
    assert main(["publish", str(demo_out), str(dest)]) != 0
    assert main(["publish", str(demo_out), str(dest / "again")]) == 2  # nor nested in it
    assert {p: p.read_bytes() for p in dest.rglob("*") if p.is_file()} == before


def test_publish_refuses_a_report_older_than_the_results(
    demo_out: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A command run on the study after its REPORT.md (analyze --lomo, say) makes the report
    disagree with the files published beside it. Told by content (REPORT.md records what it
    describes): a study copied with `cp -r`, whose files all get new times, was refused."""
    import os
    import shutil

    study = tmp_path / "study"
    shutil.copytree(
        demo_out,
        study,
        ignore=shutil.ignore_patterns("data", "tracks", "*_data", "*_tracks"),
        copy_function=shutil.copy,
    )  # fmt: skip  (new times, as cp -r)
    later = (study / "REPORT.md").stat().st_mtime + 10
    os.utime(study / "run" / "properties.json", (later, later))  # (a time alone: the same file)
    config = study / "run" / "config.json"  # (repointed, as `gmvh train --resume` does)
    kept_config = config.read_text()
    config.write_text(json.dumps({**json.loads(kept_config), "data": str(tmp_path / "moved")}))
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 0
    shutil.rmtree(tmp_path / "pub")
    config.write_text(kept_config)
    props = study / "run" / "properties.json"
    props.write_text(props.read_text() + " ")  # (written again since, with other numbers)
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 2
    assert "REPORT.md: older than run/properties.json" in capsys.readouterr().err
    assert not (tmp_path / "pub").exists()
    shutil.copy(demo_out / "run" / "properties.json", props)
    for name in ("run/calibration.json", "run/checkpoints/best.pt"):  # (train --resume since)
        (study / name).write_bytes((study / name).read_bytes() + b"\n")
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 2
    err = capsys.readouterr().err
    assert "older than run/calibration.json, run/checkpoints/best.pt" in err
    assert not (tmp_path / "pub").exists()
    for name in ("run/calibration.json", "run/checkpoints/best.pt"):
        shutil.copy(demo_out / name, study / name)
    # a report from before it recorded its sources: told by the files' times, as before
    report = study / "REPORT.md"
    kept = report.read_text()
    report.write_text("\n".join(kept.splitlines()[:-1]) + "\n")
    earlier = report.stat().st_mtime - 20
    for f in study.rglob("*"):
        if f.is_file() and f != report:
            os.utime(f, (earlier, earlier))
    os.utime(props, (later + 30, later + 30))
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 2
    assert "REPORT.md: older than run/properties.json" in capsys.readouterr().err
    os.utime(props, (earlier, earlier))
    (study / "run" / "metrics.json").write_text("{bad")  # (it was published as it was)
    os.utime(study / "run" / "metrics.json", (earlier, earlier))
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 2
    assert "run/metrics.json: not valid JSON (" in capsys.readouterr().err
    assert not (tmp_path / "pub").exists()


def test_publish_refuses_an_unfinished_study(
    demo_out: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    half = tmp_path / "half"
    half.mkdir()
    (half / "pipeline.json").write_text((demo_out / "pipeline.json").read_text())
    assert main(["publish", str(half), str(tmp_path / "pub")]) != 0
    assert not (tmp_path / "pub").exists()
    capsys.readouterr()
    assert main(["publish", str(tmp_path / "nothing"), str(tmp_path / "pub")]) == 2
    assert "nothing: study folder not found" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "nothing")]) == 2
    assert "nothing: run folder not found" in capsys.readouterr().err


def test_publish_and_reproduce_refuse_wrong_places(
    demo_out: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["publish", str(demo_out), str(demo_out / "pub")]) == 2
    assert "publish outside the study" in capsys.readouterr().err
    assert not (demo_out / "pub").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "REPORT.md").write_text("# x\n")
    for text in ("[]", '{"stages": [1]}', '{"config": "x"}'):
        (bad / "pipeline.json").write_text(text)
        assert main(["publish", str(bad), str(tmp_path / "pub")]) == 2
        assert "not a gmvh pipeline record" in capsys.readouterr().err
        assert main(["reproduce", "--preset", "tiny", "--out", str(bad), "--headless"]) == 2
        assert "not a gmvh pipeline record" in capsys.readouterr().err
    assert (
        main(["reproduce", "--preset", "tiny", "--out", str(demo_out / "data"), "--headless"]) == 2
    )
    assert "holds a data set (dataset.json)" in capsys.readouterr().err
    # a run folder for a study, and a place under a file: named (they said "file not found"
    # of pipeline.json, and "File exists")
    assert main(["publish", str(demo_out / "run"), str(tmp_path / "pub")]) == 2
    assert capsys.readouterr().err == (
        f"gmvh: error: {demo_out / 'run'}: a training run, not a study (no pipeline.json): "
        "publish the folder that `gmvh reproduce --out` (or `gmvh demo --out`) wrote\n"
    )
    (tmp_path / "afile").write_text("x")
    assert main(["publish", str(demo_out), str(tmp_path / "afile" / "pub")]) == 2
    assert "already exists, or lies under a file" in capsys.readouterr().err
    assert not (tmp_path / "pub").exists()


def test_a_study_resumes_only_with_its_own_settings(
    demo_out: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Other settings would mix with what the stages find on disk (a trained run is resumed)."""
    before = (demo_out / "pipeline.json").read_bytes()
    clips = get_preset("tiny").clips
    argv = ["reproduce", "--preset", "tiny", "--out", str(demo_out), "--headless"]
    assert main([*argv, "--clips", str(clips + 1)]) == 2
    err = capsys.readouterr().err  # (in the flags a user gives)
    assert f"made with other settings (made with --clips {clips}, not {clips + 1})" in err
    assert main([*argv, "--seed", "3", "--skip-baselines"]) == 2
    err = capsys.readouterr().err
    assert "made without --skip-baselines" in err and "made with --seed 0, not 3" in err
    assert (demo_out / "pipeline.json").read_bytes() == before


def test_a_copied_then_moved_study_resumes_at_its_new_place(demo_out: Path, tmp_path: Path) -> None:
    """A study sent to a collaborator (copied: the original still there) and then moved (the
    path the copy's files name is gone) resumes with its own files: every run and tracks
    folder then names the study's own data set, and the original is left as it was."""
    import shutil

    original = {p: p.read_bytes() for p in demo_out.rglob("config.json")}
    copy = tmp_path / "copy"
    shutil.copytree(demo_out, copy)
    argv = ["demo", "--preset", "tiny", "--headless", "--out"]
    assert main([*argv, str(copy)]) == 0
    moved = tmp_path / "moved"
    copy.rename(moved)
    assert main([*argv, str(moved)]) == 0
    for path in [*moved.rglob("config.json"), *moved.rglob("tracking.json")]:
        text = path.read_text()
        assert str(demo_out) not in text and str(copy) + "/" not in text, path
    assert json.loads((moved / "run" / "config.json").read_text())["data"] == str(moved / "data")
    assert {p: p.read_bytes() for p in demo_out.rglob("config.json")} == original


def test_a_study_killed_in_its_first_stage_resumes_and_one_that_failed_leaves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """pipeline.json is written before the first stage: a study killed there (kill -9) holds
    it and its clips, and is resumed, not refused as a folder of the user's files. A first run
    that fails before any clip leaves no folder, so the corrected command runs."""
    out = tmp_path / "study"
    argv = ["reproduce", "--preset", "tiny", "--out", str(out), "--headless", "--workers", "1"]
    assert main([*argv, "--frames", "3"]) == 2  # too few frames: refused before any stage
    err = capsys.readouterr().err
    assert err.strip().splitlines() == ["gmvh: error: sim config: 3 frames leave no "
                                        "constant-speed phase after the 0.2 s start ramp (use "
                                        "more frames)"] and not out.exists()  # fmt: skip
    assert main([*argv, "--frames", "10"]) == 2  # a phase shorter than the tracking's steps:
    err = capsys.readouterr().err.strip().splitlines()  # refused before simulating three sets
    assert err == ["gmvh: error: --frames 10: the clips' constant-speed phase holds 4 frames "
                   "(after the 0.2 s start ramp), and the 'tiny' tracking preset needs 24 (its "
                   "steps): give more --frames"] and not out.exists()  # fmt: skip
    assert main([*argv, "--frames", "50000"]) == 2  # a bed too long for its grains: the same
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fill this preset's bed" in err[0] and not out.exists()
    import workbench.demo as D

    real = D.stages

    def too_few_frames(cfg: object, where: Path) -> list:  # (the simulate stage itself fails)
        plan = real(cfg, where)  # type: ignore[arg-type]
        (name, cmds), *rest = plan
        return [(name, [[*cmds[0], "--frames", "3"], *cmds[1:]]), *rest]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(D, "stages", too_few_frames)
        assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()  # one line: the stage's own, naming it
    assert len(err) == 1 and "frames leave no constant-speed phase" in err[0], err
    assert "(stage: gmvh simulate " in err[0] and not out.exists()

    def killed(*_: object) -> None:  # as if the process died in the first stage, after a
        (out / "data" / "sand" / "c000").mkdir(parents=True)  # clip
        (out / "data" / "sand" / "c000" / "meta.json").write_text("{}")
        raise SystemExit(137)  # (no clean-up runs on kill -9; SystemExit skips ours too)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(D, "stages", killed)
        with pytest.raises(SystemExit):
            main(argv)
    assert json.loads((out / "pipeline.json").read_text())["preset"] == "tiny"
    from gmvh_core.io import check_out_folder

    check_out_folder(out, "pipeline.json", own=D.STUDY_PARTS)  # resumed, not refused


def test_publish_refuses_a_study_whose_stage_failed_last(demo_out: Path, tmp_path: Path) -> None:
    import shutil

    study = tmp_path / "study"
    shutil.copytree(demo_out, study, ignore=shutil.ignore_patterns("data", "tracks", "*_data",
                                                                     "*_tracks"))  # fmt: skip
    state = json.loads((study / "pipeline.json").read_text())
    assert all(s.get("last_run") == "finished" for s in state["stages"].values())
    state["stages"]["evaluate"]["last_run"] = "failed"
    (study / "pipeline.json").write_text(json.dumps(state))
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 2
    assert not (tmp_path / "pub").exists()
    del state["stages"]["estimate"]
    state["stages"]["evaluate"]["last_run"] = "finished"
    (study / "pipeline.json").write_text(json.dumps(state))
    assert main(["publish", str(study), str(tmp_path / "pub")]) == 2


def test_study_command_spells_out_frames_and_baselines() -> None:
    from gmvh_core.report import study_command

    state = {"preset": "gm15", "config": {"clips": 100, "seed": 3, "sim_frames": 60,
                                          "baselines": False}}  # fmt: skip
    cmd = study_command(state, Path("out"))
    assert cmd == "gmvh reproduce --preset gm15 --seed 3 --frames 60 --skip-baselines --out out"
