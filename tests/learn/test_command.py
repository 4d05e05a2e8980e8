"""The `train` and `evaluate` subcommands as the CLI parses them."""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import torch
from conftest import Tiny

from gmvh_core.analysis.calibrate import made_from, model_id
from gmvh_core.errors import GmvhError
from gmvh_core.learn import command
from gmvh_core.learn.evaluate import stale_results
from gmvh_core.learn.model import Classifier, input_shape
from gmvh_core.learn.run import load_run


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    command.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_train_resume_evaluate_via_cli(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    base = [
        "train",
        "--data",
        str(tiny.data),
        "--tracks",
        str(tiny.tracks),
        "--out",
        str(out),
        "--preset",
        "tiny",
        "--unseen",
        "litter",
        "--unseen",
        "sand",
        "--latent-dim",
        "3",
        "--force-norm",
        "dataset",
        "--seed",
        "5",
        "--split-by",
        "clip",
    ]
    args = _parse([*base, "--epochs", "1", "--rerun"])
    assert args.rerun and args.rerun_save is None
    calls: list[int] = []
    args.epoch_callbacks = [lambda info: calls.append(info.epoch)]
    assert args.func(args) == 0 and calls == [1]
    args = _parse([*base, "--epochs", "2", "--resume", "--split-by", "bed"])
    with pytest.raises(GmvhError, match="this run is split by clip: resume without --split-by"):
        args.func(args)  # a resumed run keeps its split: another --split-by is refused
    assert json.loads((out / "config.json").read_text())["epochs"] == 1  # nothing rewritten
    args = _parse([*base, "--epochs", "2", "--resume"])
    assert args.func(args) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["split_by"] == "clip" == json.loads((out / "split.json").read_text())["split_by"]
    assert (cfg["latent_dim"], cfg["force_norm"], cfg["seed"], cfg["epochs"]) == (
        3,
        "dataset",
        5,
        2,
    )
    assert sorted(cfg["unseen"]) == ["litter", "sand"]
    assert len(json.loads((out / "history.json").read_text())["epochs"]) == 2
    args = _parse(["evaluate", str(out), "--skip-baselines", "--sweep", ""])
    capsys.readouterr()
    assert args.func(args) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["main"]["unseen_per_material"]) == {"litter", "sand"}
    said = capsys.readouterr().out  # (it said only where metrics.json was)
    m = metrics["main"]
    assert (f"force MSE (normalized units), tracked points: test {m['test_mse']:.4f}, unseen "
            f"{m['unseen_mse']:.4f}") in said  # fmt: skip
    assert f"the report to {out / 'report.md'}" in said
    assert "comparison" not in metrics and "latent_sweep" not in metrics
    run = load_run(out)
    ex = run.examples(run.split.test)
    control = run.untrained(seed=1)
    z, z0 = run.encode(ex.x), control.encode(ex.x)
    assert z.shape == z0.shape == (len(ex), 3) and not np.allclose(z, z0)
    assert control.cfg.seed == 1 and run.cfg.seed != 1  # its config says what made it
    assert np.allclose(z0, run.untrained(seed=1).encode(ex.x))  # seeded
    assert (
        metrics["model_id"] == model_id(out)
        and metrics["model_id"] in (out / "report.md").read_text()
    )
    # the id is of the model, not of the file: its times and paths may differ (two runs of
    # one seed, a resume that trains nothing), its weights may not
    best = out / "checkpoints" / "best.pt"
    legacy = hashlib.sha1(best.read_bytes()).hexdigest()[:16]  # (what gmvh recorded before)
    blob = torch.load(best, map_location="cpu", weights_only=True)
    blob["history"] = [{**h, "seconds": 99.0} for h in blob["history"]]
    blob["config"] = {**blob["config"], "data": "/elsewhere/data"}
    torch.save(blob, best)
    assert model_id(out) == metrics["model_id"] and stale_results(out) == []
    assert made_from(out, model_id(out)) and not made_from(out, legacy)
    torch.save(blob, best)
    with open(best, "rb") as f:  # a record of the file's own SHA-1 still reads as current
        assert made_from(out, hashlib.sha1(f.read()).hexdigest()[:16])
    name = next(iter(blob["model"]))
    blob["model"][name] = blob["model"][name] + 1e-3
    torch.save(blob, best)
    assert model_id(out) != metrics["model_id"] and len(stale_results(out)) == 1


def test_a_resume_that_trains_on_says_the_metrics_are_of_the_earlier_checkpoint(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A run resumed by hand (outside `gmvh reproduce`) kept its old metrics and report
    without a word."""
    out = tmp_path / "run"
    base = ["train", "--data", str(tiny.data), "--tracks", str(tiny.tracks), "--out", str(out),
            "--preset", "tiny", "--unseen", "sand"]  # fmt: skip
    args = _parse([*base, "--epochs", "1"])
    assert args.func(args) == 0
    args = _parse(["evaluate", str(out), "--skip-baselines", "--sweep", ""])
    assert args.func(args) == 0
    with caplog.at_level("WARNING"):
        args = _parse([*base, "--epochs", "1", "--resume"])  # trains nothing: still current
        assert args.func(args) == 0
        assert "of an earlier checkpoint" not in caplog.text
        args = _parse([*base, "--epochs", "3", "--resume"])
        assert args.func(args) == 0
    said = "metrics.json and report.md are of an earlier checkpoint (trained since): run "
    assert f"{said}`gmvh evaluate {out}` again" in caplog.text
    args = _parse(["evaluate", str(out), "--skip-baselines", "--sweep", ""])
    assert args.func(args) == 0
    assert stale_results(out) == []
    metrics = json.loads((out / "metrics.json").read_text())
    del metrics["model_id"]  # written before metrics named their checkpoint: by file times
    (out / "metrics.json").write_text(json.dumps(metrics))
    assert stale_results(out) == []
    (out / "checkpoints" / "best.pt").touch()
    os.utime(out / "metrics.json", (1.0, 1.0))
    assert len(stale_results(out)) == 1


def test_bad_unseen_name(tiny: Tiny, tmp_path: Path) -> None:
    args = _parse(
        [
            "train",
            "--data",
            str(tiny.data),
            "--tracks",
            str(tiny.tracks),
            "--out",
            str(tmp_path / "r"),
            "--preset",
            "tiny",
            "--unseen",
            "gravel",
        ]
    )
    with pytest.raises(GmvhError, match="gravel"):
        args.func(args)


def test_tracks_of_another_data_set(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Tracks are read by clip name: a tracks folder whose tracking.json names another data
    set that is there is refused by name (it failed on a missing clip's tracks, or trained on
    wrong ones); one whose data set is gone from that path (the pair moved) is taken, said."""
    import shutil

    from gmvh_core.tracking.dataset import check_tracks_of

    tracks, other = tmp_path / "tracks", tmp_path / "other"
    shutil.copytree(tiny.tracks, tracks)
    other.mkdir()
    (tracks / "tracking.json").write_text(json.dumps({"data": str(other)}))
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tracks),
            "--out", str(tmp_path / "r"), "--preset", "tiny"]  # fmt: skip
    args = _parse(argv)
    with pytest.raises(GmvhError, match="these tracks are of the data set .*other, not"):
        args.func(args)
    assert not (tmp_path / "r").exists()
    other.rmdir()
    check_tracks_of(tracks, tiny.data)
    assert "which is not there; read as the tracks of" in caplog.text


def test_train_refuses_a_latent_of_one_and_names_a_missing_data_set(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 1-D latent trained, but embed and estimate could never read it (they read pairs);
    a missing data set was named as "tracks of another data set"."""
    from workbench.cli import main

    base = ["train", "--tracks", str(tiny.tracks), "--out", str(tmp_path / "r")]
    with pytest.raises(SystemExit) as stop:  # (argparse's own exit)
        main([*base, "--data", str(tiny.data), "--latent-dim", "1"])
    assert stop.value.code == 2 and "--latent-dim: must be >= 2" in capsys.readouterr().err
    for flag in ("--latent-dim", "--channels", "--motion-path"):  # (1e6: killed for memory,
        with pytest.raises(SystemExit) as stop:  # with a half-made run folder)
            main([*base, "--data", str(tiny.data), flag, "1000000"])
        assert stop.value.code == 2
        assert f"{flag}: must be <= 1024, not 1000000" in capsys.readouterr().err
    assert main([*base, "--data", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.strip().endswith("nope: data set folder not found")
    assert not (tmp_path / "r").exists()
    # an --out that takes no file is refused before any work (it failed at the first write)
    args = ["train", "--tracks", str(tiny.tracks), "--data", str(tiny.data)]
    assert main([*args, "--out", "/proc/gmvh-run"]) == 2
    assert "/proc/gmvh-run: --out: cannot write in /proc (" in capsys.readouterr().err
    gone = tmp_path / "no_tracks"  # (it named the first clip's tracks.npz)
    assert main(["train", "--data", str(tiny.data), "--tracks", str(gone), "--out",
                 str(tmp_path / "r")]) == 2  # fmt: skip
    said = f"{gone}: tracks folder not found (make it with `gmvh track DATA --out TRACKS`)"
    assert capsys.readouterr().err.strip().endswith(said)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("model", ["if", "vf", "classifier"])
def test_train_a_baseline_via_cli(tiny: Tiny, tmp_path: Path, model: str) -> None:
    """`--model` trains the paper's baselines into a run of their own: the config says which,
    and the checkpoint loads as that model, not as the points model."""
    out = tmp_path / "run"
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tiny.tracks), "--out", str(out),
            "--preset", "tiny", "--epochs", "1", "--model", model, "--seed", "2"]  # fmt: skip
    args = _parse(argv)
    assert args.func(args) == 0
    assert json.loads((out / "config.json").read_text())["model"] == model
    run = load_run(out)
    assert run.cfg.model == model
    assert len(json.loads((out / "history.json").read_text())["epochs"]) == 1
    if model == "classifier":
        assert isinstance(run.model, Classifier) and run.classes == sorted(run.classes)
        return
    want = (1, 1 if model == "if" else run.cfg.frames, run.cfg.image_height, run.cfg.image_width)
    assert input_shape(run.cfg) == want != input_shape(replace(run.cfg, model="points"))
    first = cast(Any, run.model).encoder.convs[0]
    assert first.in_channels == 1  # a grey video, not the tracks' channels


def test_train_names_the_tracks_of_another_shape(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One clip tracked with another grid: `gmvh train` names its tracks file and both shapes,
    exits 2 and leaves no run behind."""
    import shutil
    from dataclasses import replace as swap

    from gmvh_core.tracking.result import TrackResult
    from workbench.cli import main

    tracks = tmp_path / "tracks"
    shutil.copytree(tiny.tracks, tracks)
    odd = sorted(tracks.glob("*/*/*.npz"))[3]
    res = TrackResult.load(odd)
    fewer = swap(res, points=res.points[:, :, :-1], visible=res.visible[:, :-1],
                 row_start_step=res.row_start_step[:-1], fb_error=res.fb_error[:, :-1],
                 app_error=res.app_error[:, :-1])  # fmt: skip
    fewer.save(odd)
    _, t, r, n = res.shape
    out = tmp_path / "run"
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tracks), "--out", str(out),
            "--preset", "tiny", "--epochs", "1"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(odd) in err[0]
    n_clips = len(list(tracks.glob("*/*/*.npz")))  # the odd one is named, wherever it is read
    assert (
        f"tracks have shape ({t}, {r - 1}, {n}) (T, R, N), the other {n_clips - 1} clips "
        f"({t}, {r}, {n}): track the data set with one grid and steps" in err[0]
    )
    assert not out.exists()


def test_a_data_set_moved_without_its_run_is_named_and_followed(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """evaluate and embed said only "data set folder not found", and evaluate had no way to
    the new place; `train --data NEW --tracks NEW --out RUN --resume`, no other flag, now
    points a finished run at it (its own settings stay, nothing is trained)."""
    import shutil

    from workbench.cli import main

    data, tracks, run = tmp_path / "data", tmp_path / "tracks", tmp_path / "run"
    shutil.copytree(tiny.data, data)
    shutil.copytree(tiny.tracks, tracks)
    (tracks / "tracking.json").unlink(missing_ok=True)  # (made for the fixture's own data)
    argv = ["train", "--data", str(data), "--tracks", str(tracks), "--out", str(run),
            "--preset", "tiny", "--epochs", "1", "--latent-dim", "3", "--seed", "4"]  # fmt: skip
    assert main(argv) == 0
    before = json.loads((run / "config.json").read_text())
    weights = (run / "checkpoints" / "last.pt").read_bytes()
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    data.rename(moved / "data")
    tracks.rename(moved / "tracks")
    capsys.readouterr()
    for cmd in (["evaluate", str(run), "--skip-baselines", "--sweep", ""], ["embed", str(run)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip()
        assert err == (f"gmvh: error: {data}: the run's data set folder is not there (moved?): "
                       "point the run at where its data set and tracks are now with `gmvh "
                       f"train --data DATA --tracks TRACKS --out {run} --resume` (a finished "
                       "run trains nothing; its settings stay)")  # fmt: skip
    # a data set that lacks some of the run's clips is not its own (the old path is gone, so
    # nothing else tells them apart)
    other = tmp_path / "other"
    shutil.copytree(moved / "data", other)
    shutil.rmtree(next(p for p in sorted(other.glob("*/*")) if p.is_dir()))
    lacking = ["train", "--data", str(other), "--tracks", str(moved / "tracks"), "--out",
               str(run), "--resume"]  # fmt: skip
    assert main(lacking) == 2
    assert "lacks 1 of this run's" in capsys.readouterr().err
    follow = ["train", "--data", str(moved / "data"), "--tracks", str(moved / "tracks"),
              "--out", str(run), "--resume"]  # fmt: skip
    assert main(follow) == 0
    after = json.loads((run / "config.json").read_text())
    assert after["data"] == str(moved / "data") and after["tracks"] == str(moved / "tracks")
    same = {k: v for k, v in after.items() if k not in ("data", "tracks")}  # (its own cache)
    assert same == {k: v for k, v in before.items() if k not in ("data", "tracks")}
    assert (run / "checkpoints" / "last.pt").read_bytes() == weights
    assert main(["evaluate", str(run), "--skip-baselines", "--sweep", ""]) == 0
    # a flag given on resume is taken, the others stay the run's: another latent is refused
    assert main([*follow, "--latent-dim", "5"]) == 2
    assert "resume with another config (latent_dim)" in capsys.readouterr().err


def test_a_frames_run_needs_no_tracks_folder() -> None:
    """if, vf and the classifier read frames: their tracks folder gone is no error (embed of
    such a run was refused once the check came)."""
    from types import SimpleNamespace

    from gmvh_core.learn.run import check_data_there

    here = str(Path(__file__).parent)
    for model, refused in (("if", False), ("points", True)):
        cfg = SimpleNamespace(model=model, data=here, tracks="/no/such/tracks")
        split = SimpleNamespace(train=[], val=[], test=[], unseen=[])
        run = SimpleNamespace(path=Path("r"), cfg=cfg, split=split)
        if refused:
            with pytest.raises(GmvhError, match="the run's tracks folder is not there"):
                check_data_there(run)  # type: ignore[arg-type]
        else:
            check_data_there(run)  # type: ignore[arg-type]


def test_a_run_made_before_force_window_resumes_under_a_preset(tiny: Tiny, tmp_path: Path) -> None:
    """A study's `gmvh train ... --preset X --resume` of a run made before force_window (its
    config.json and checkpoints without the field) was refused as "another config
    (force_window)": the preset's default, "tracked", met the run's "phase"."""
    import torch

    out = tmp_path / "run"
    base = ["train", "--data", str(tiny.data), "--tracks", str(tiny.tracks), "--out", str(out),
            "--preset", "tiny", "--unseen", "sand"]  # fmt: skip
    args = _parse([*base, "--epochs", "1", "--force-window", "phase"])
    assert args.func(args) == 0
    config = json.loads((out / "config.json").read_text())
    del config["force_window"]  # (as a run of before 23 Dec 2026 wrote it)
    (out / "config.json").write_text(json.dumps(config))
    for ckpt in (out / "checkpoints").glob("*.pt"):
        blob = torch.load(ckpt, weights_only=True)
        del blob["config"]["force_window"], blob["arch"]["force_window"]
        torch.save(blob, ckpt)
    args = _parse([*base, "--epochs", "2", "--resume"])
    assert args.func(args) == 0
    assert json.loads((out / "config.json").read_text())["force_window"] == "phase"
    assert len(json.loads((out / "history.json").read_text())["epochs"]) == 2


def test_a_resume_at_tracks_of_other_settings_is_refused(tiny: Tiny, tmp_path: Path) -> None:
    """With the old tracks folder gone, any folder of tracks of the same shape was taken as
    the run's own; RUN/inputs.json says which settings they were tracked with."""
    import shutil

    from gmvh_core.learn.train import _check_moved_inputs
    from gmvh_core.tracking.result import TrackResult
    from workbench.cli import main

    tracks, other = tmp_path / "tracks", tmp_path / "other"
    shutil.copytree(tiny.tracks, tracks)
    (tracks / "tracking.json").unlink(missing_ok=True)
    run = tmp_path / "run"
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tracks), "--out", str(run),
            "--preset", "tiny", "--epochs", "1"]  # fmt: skip
    assert main(argv) == 0
    shutil.copytree(tracks, other)
    for path in other.glob("*/*/tracks.npz"):  # the same shape, another tracker
        res = TrackResult.load(path)
        res.config = {**res.config, "backend": "cotracker"}
        res.save(path)
    loaded = load_run(run)
    moved = replace(loaded.cfg, tracks=str(other))
    with pytest.raises(GmvhError, match=r"tracked with other settings than this run's tracks "
                       r"\(backend; see .*inputs.json\): not its tracks"):  # fmt: skip
        _check_moved_inputs(run, loaded.cfg, moved, loaded.split, set())
    gone = replace(loaded.cfg, tracks=str(tmp_path / "x"))  # (no tracks there to compare:
    _check_moved_inputs(run, loaded.cfg, gone, loaded.split, set())  # left to loading them)


def test_a_run_whose_config_lost_its_folders_is_named(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """A config.json without "data" (or "tracks") read the empty path as this process's
    folder: "`.`: not a gmvh data set", or a relative clip's tracks.npz not found."""
    from workbench.cli import main

    out = tmp_path / "run"
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tiny.tracks), "--out", str(out),
            "--preset", "tiny", "--epochs", "1", "--unseen", "sand"]  # fmt: skip
    assert main(argv) == 0
    good = (out / "config.json").read_text()
    monkeypatch.chdir(tiny.data)  # (where the empty path was read as a data set)
    for key in ("data", "tracks"):
        for edit in ("drop", "empty"):
            cfg = json.loads(good)
            if edit == "drop":
                del cfg[key]
            else:
                cfg[key] = ""
            (out / "config.json").write_text(json.dumps(cfg))
            for stage in (["evaluate", str(out), "--skip-baselines", "--sweep", ""],
                            ["embed", str(out)]):  # fmt: skip
                assert main(stage) == 2, (key, edit, stage)
                err = capsys.readouterr().err.strip()
                said = f'no {key} folder recorded (a hand edit?): put back its "{key}" path'
                assert err.endswith(f"{out / 'config.json'}: {said}, or train again"), err


def test_the_evaluate_summary_reads_the_comparison() -> None:
    from gmvh_core.learn.command import evaluate_summary

    row = {"test_mse": 0.06, "unseen_mse": 0.1}
    metrics = {
        "main": {"force_norm": "clip", "test_mse": 0.05, "unseen_mse": 0.08},
        "comparison": {"clip": {"if": row, "vf": {"test_mse": 0.07, "unseen_mse": None},
                                "points": {"test_ratio_to_if": 0.8333, "unseen_ratio_to_if": 0.8},
                                "points_path": {"test_ratio_to_if": 0.7,
                                                "unseen_ratio_to_if": 0.6}}},
        "classifier": {"test_accuracy": 1.0},
    }  # fmt: skip
    assert evaluate_summary(metrics) == [
        "force MSE (normalized units), tracked points: test 0.0500, unseen 0.0800",
        "  IF (one frame): test 0.0600, unseen 0.1000",
        "  VF (video): test 0.0700, unseen n/a",
        "  points / IF: test 0.8333, unseen 0.8000 (below 1: points do better)",
        "  points (with the motion path) / IF: test 0.7000, unseen 0.6000",
        "classifier (video + force -> material): test accuracy 1.0000",
    ]


def test_diverged_trainings_are_named_in_the_summary_and_both_reports(tmp_path: Path) -> None:
    """A training whose loss went NaN stops at its best finite epoch: metrics.json's
    `diverged_at_epoch` beside its score is named in `gmvh evaluate`'s summary, the run's
    report.md and the study's REPORT.md, each training once; none is named when none
    diverged (and metrics made before the field name none)."""
    from gmvh_core.learn.command import evaluate_summary
    from gmvh_core.learn.report import report_markdown
    from gmvh_core.report import diverged_trainings, write_report

    row = {"test_mse": 0.06, "unseen_mse": 0.1, "test_ratio_to_if": 1.0,
           "unseen_ratio_to_if": 1.0, "train_minutes": 0.1, "ms_per_case": 1.0}  # fmt: skip
    main = {**row, "force_norm": "clip", "latent_dim": 4, "diverged_at_epoch": None}
    keys = (("", "_mse_mean"), ("", "_mse_sd"), ("ensemble_", "_mse"),
            ("", "_mse_mean_ratio_to_if"), ("ensemble_", "_mse_ratio_to_if"))  # fmt: skip
    inits = {f"{a}{part}{b}": 0.1 for part in ("test", "unseen") for a, b in keys}
    metrics: dict[str, Any] = {
        "run": "r", "main": main, "paper": {},
        "comparison": {
            "clip": {"if": {**row, "diverged_at_epoch": 7},
                     "vf": {**row, "diverged_at_epoch": None},
                     "points": {**row, "diverged_at_epoch": None}},
            "dataset": {"if": row, "vf": {**row, "diverged_at_epoch": 2}, "points": row},
        },
        "comparison_inits": {"inits": 3, "force_norm": "clip", "seeds": [0, 1000, 2000],
                             "models": {"if": {**inits, "diverged_at_epoch": [7, None, None]},
                                        "vf": {**inits, "diverged_at_epoch": [None] * 3},
                                        "points": {**inits,
                                                   "diverged_at_epoch": [None, None, 12]}}},
        "classifier": {"test_accuracy": 0.5, "chance": 0.5, "epochs": 3, "max_epochs": 9,
                       "diverged_at_epoch": 5},
        "latent_sweep": {"2": {"val_mse": 0.1, "epochs": 3, "diverged_at_epoch": 3},
                         "4": {"val_mse": 0.1, "epochs": 3, "diverged_at_epoch": None}},
    }  # fmt: skip
    want = ["if (force scaled per clip) at epoch 7", "vf (force scaled per dataset) at epoch 2",
            "points training 3 of 3 at epoch 12", "the classifier at epoch 5",
            "latent size 2 at epoch 3"]  # fmt: skip
    assert diverged_trainings(metrics) == want
    named = "; ".join(want)
    assert evaluate_summary(metrics)[-1] == (
        f"diverged (scored at the best finite epoch): {named}")  # fmt: skip
    assert f"finite epoch, so its numbers are of a model trained less): {named}." in (
        report_markdown(metrics))  # fmt: skip
    metrics["main"] = {**main, "diverged_at_epoch": 9}  # (the main run is its sweep's and
    # its comparison's points row too: named once)
    metrics["comparison"]["clip"]["points"]["diverged_at_epoch"] = 9
    metrics["latent_sweep"]["4"]["diverged_at_epoch"] = 9
    assert diverged_trainings(metrics)[0] == "the tracked points model at epoch 9"
    assert len(diverged_trainings(metrics)) == len(want) + 1
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.json").write_text(json.dumps(metrics))
    text = write_report(tmp_path, {"preset": "tiny", "config": {}, "stages": {}}).read_text()
    assert "**Diverged**" in text and "the tracked points model at epoch 9; if (force" in text
    calm = json.loads(json.dumps(metrics))
    for entry in [calm["main"], calm["classifier"], *calm["latent_sweep"].values(),
                  *(e for r in calm["comparison"].values() for e in r.values())]:  # fmt: skip
        entry.pop("diverged_at_epoch", None)
    calm.pop("comparison_inits")
    assert diverged_trainings(calm) == []
    assert "Diverged" not in report_markdown(calm) and not evaluate_summary(calm)[-1].startswith(
        "diverged")  # fmt: skip


def test_training_clips_whose_tracking_failed_are_said_once(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The tiny demo trained on 14 clips of 20 that `gmvh track` judged failed, no word; said
    by the command, not again by each ablation or seed it trains."""
    import shutil

    from gmvh_core.learn.data import Split
    from gmvh_core.tracking.result import QUALITY_NAME, tracks_path

    tracks = tmp_path / "tracks"
    shutil.copytree(tiny.tracks, tracks)
    for clip in (f"c{c:02d}" for c in range(6)):  # (every millet clip)
        path = tracks_path(tracks, "millet", clip).parent / QUALITY_NAME
        path.write_text(json.dumps({"failed": True, "fail_reasons": ["lost 0.6"]}))
    for clip in (f"c{c:02d}" for c in range(6)):  # (no verdict: counted as passed, said)
        (tracks_path(tracks, "sand", clip).parent / QUALITY_NAME).write_text("{oops")
    out = tmp_path / "run"
    args = _parse(["train", "--data", str(tiny.data), "--tracks", str(tracks), "--out", str(out),
                   "--preset", "tiny", "--unseen", "litter", "--epochs", "1"])  # fmt: skip
    with caplog.at_level("WARNING"):
        assert args.func(args) == 0
    train = Split.load(out / "split.json").train
    failed = sum(k.startswith("millet/") for k in train)
    said = f"{failed} of the {len(train)} training clips failed gmvh track's quality check "
    assert failed > 0 and caplog.text.count(said + "(millet)") == 1
    sand = [k for k in train if k.startswith("sand/")]
    first = tracks_path(tracks, *sand[0].split("/")).parent / QUALITY_NAME
    said = (f"{first}: no verdict of gmvh track's quality check (the file unreadable, edited or "
            "missing)")  # fmt: skip
    assert caplog.text.count(f"{said} (and {len(sand) - 1} more)") == 1


def test_a_failed_clips_deleted_quality_file_is_not_counted_as_passed(tmp_path: Path) -> None:
    """Deleting a failed clip's quality.json dropped it from the failed count without a word
    (a QA sweep); beside tracks `gmvh track` made (tracking.json), a missing one is unknown."""
    from gmvh_core.tracking.result import QUALITY_NAME, failed_clips, tracks_path

    keys = ["m/c0", "m/c1"]
    for key, failed in zip(keys, (True, False), strict=True):
        path = tracks_path(tmp_path, *key.split("/"))
        path.parent.mkdir(parents=True)
        path.write_bytes(b"")  # (only its being there counts here)
        (path.parent / QUALITY_NAME).write_text(json.dumps({"failed": failed}))
    unknown: list[Path] = []
    assert failed_clips(tmp_path, keys, unknown) == ["m/c0"] and unknown == []
    gone = tracks_path(tmp_path, "m", "c0").parent / QUALITY_NAME
    gone.unlink()
    assert failed_clips(tmp_path, keys, unknown) == [] and unknown == []  # (hand-made tracks)
    (tmp_path / "tracking.json").write_text(json.dumps({"format_version": 1}))
    assert failed_clips(tmp_path, keys, unknown) == [] and unknown == [gone]


def test_train_takes_the_learning_rate_patience_channels_and_features(
    tiny: Tiny, tmp_path: Path
) -> None:
    """The optimizer's and the network's settings that config.json holds have flags too: the
    run trains with them, records them, and a resume at another learning rate is refused."""
    out = tmp_path / "run"
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tiny.tracks), "--out", str(out),
            "--preset", "tiny", "--epochs", "1", "--lr", "3e-4", "--patience", "4",
            "--channels", "8", "--features", "pos_disp", "--motion-path", "3",
            "--motion-design", "grid"]  # fmt: skip
    args = _parse(argv)
    assert args.func(args) == 0
    made = json.loads((out / "config.json").read_text())
    assert (made["lr"], made["patience"], made["channels"], made["features"]) == (
        3e-4, 4, 8, "pos_disp")  # fmt: skip
    assert (made["motion_path"], made["motion_design"]) == (3, "grid")
    assert cast(Any, load_run(out).model).motion.grid is not None
    run = load_run(out)
    first = cast(Any, run.model).encoder.convs[0]
    assert (first.in_channels, first.out_channels) == (5, 8)  # x, y, visibility, dx, dy
    blob = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert blob["optim"]["param_groups"][0]["lr"] == 3e-4  # (what Adam stepped with)
    own = argv[:7]  # (no --preset: a resume keeps the run's own settings but those given)
    again = _parse([*own, "--epochs", "2", "--lr", "1e-3", "--resume"])
    with pytest.raises(GmvhError, match=r"resume with another config \(lr\)"):
        again.func(again)
    longer = _parse([*own, "--epochs", "2", "--patience", "6", "--resume"])
    assert longer.func(longer) == 0  # (patience is how long it trains, not what)
    assert json.loads((out / "config.json").read_text())["patience"] == 6


@pytest.mark.parametrize(
    ("flag", "value", "said"),
    [("--lr", "0", "must be > 0, not 0"), ("--lr", "nan", "must be a finite number"),
     ("--channels", "0", "must be >= 1"), ("--patience", "0", "must be >= 1"),
     ("--features", "disp", "invalid choice: 'disp'"), ("--motion-path", "-1", "must be >= 0"),
     ("--motion-design", "cols", "invalid choice: 'cols'")],
)  # fmt: skip
def test_train_refuses_a_zero_learning_rate_channels_or_patience(
    flag: str, value: str, said: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(["train", "--data", "d", "--tracks", "t", "--out", "r", flag, value])
    assert exc.value.code == 2
    assert f"argument {flag}: {said}" in capsys.readouterr().err


def test_a_config_of_no_channels_is_refused() -> None:
    """(a torch error in the first convolution before)"""
    from gmvh_core.learn.config import TrainConfig

    with pytest.raises(GmvhError, match="channels must be >= 1, not 0"):
        TrainConfig(channels=0).validate()


def test_a_corrupt_catalog_stops_the_training_before_it_starts(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A data set's catalog.toml that is not TOML was found by `gmvh embed`, after the
    training; the run's known sizes come from it, so train reads it first."""
    import shutil

    from workbench.cli import main

    data = tmp_path / "data"
    shutil.copytree(tiny.data, data)
    (data / "catalog.toml").write_text("[[broken\n")
    out = tmp_path / "run"
    argv = ["train", "--data", str(data), "--tracks", str(tiny.tracks), "--out", str(out),
            "--preset", "tiny", "--epochs", "1"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"gmvh: error: {data / 'catalog.toml'}: not valid TOML"), err
    assert not out.exists()


def test_weights_that_are_not_finite_leave_the_runs_metrics_as_they_were(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A best.pt of NaN weights was evaluated to a metrics.json of nulls over the run's own,
    with exit 0 (embed and estimate refused it)."""
    from workbench.cli import main

    run = tmp_path / "run"
    argv = ["train", "--data", str(tiny.data), "--tracks", str(tiny.tracks), "--out", str(run),
            "--preset", "tiny", "--epochs", "1", "--unseen", "sand"]  # fmt: skip
    assert main(argv) == 0
    assert main(["evaluate", str(run), "--skip-baselines", "--sweep", ""]) == 0
    metrics = (run / "metrics.json").read_bytes()
    best = run / "checkpoints" / "best.pt"
    blob = torch.load(best, weights_only=True)
    next(v for v in blob["model"].values() if v.is_floating_point()).fill_(float("nan"))
    torch.save(blob, best)
    capsys.readouterr()
    for cmd in (["evaluate", str(run), "--skip-baselines", "--sweep", ""], ["embed", str(run)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"gmvh: error: {best}: weights are not finite")
    assert (run / "metrics.json").read_bytes() == metrics
