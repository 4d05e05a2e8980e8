"""Training runs: folder contents, resume equivalence, config checks, every model kind."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import N, R, T, Tiny
from conftest import tiny_config as _cfg

from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import NO_MOTION_PATH, TrainConfig, make_config
from gmvh_core.learn.model import build_model
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import EpochInfo, train_run


def test_model_shapes() -> None:
    cfg = TrainConfig(input_shape=[3, 155, 49, 12], latent_dim=4)
    model = build_model(cfg)
    x = torch.zeros(2, 3, 155, 49, 12)
    assert model.encode(x).shape == (2, 4)  # type: ignore[operator]
    assert model(x).shape == (2, 405)
    for kind, shape in (("if", (2, 1, 1, 48, 64)), ("vf", (2, 1, 32, 48, 64))):
        m = build_model(TrainConfig(model=kind, latent_dim=3))
        assert m(torch.zeros(shape)).shape == (2, 405)
    c = build_model(TrainConfig(model="classifier", n_classes=5, latent_dim=4))
    v, f = torch.zeros(2, 1, 32, 48, 64), torch.zeros(2, 405)
    assert c(v, f).shape == (2, 5) and c.encode(v, f).shape == (2, 4)  # type: ignore[operator]
    # its branch norms put the force's features on the video's scale whatever the force's
    # (without them a small force branch went unused); a run made before them has none
    v, f = torch.randn(2, 1, 32, 48, 64), 1e-3 * torch.randn(2, 405)
    feats = c.force_ln(c.force_fc(c.force(f[:, None, :])))  # type: ignore[operator]
    assert torch.allclose(feats.std(1, unbiased=False), torch.ones(2), atol=1e-2)
    old = build_model(TrainConfig(model="classifier", n_classes=5, branch_norm=False))
    assert not any(isinstance(m, torch.nn.LayerNorm) for m in old.modules())
    assert set(old.state_dict()) < set(c.state_dict())  # (the same weights, and the norms')


@pytest.mark.parametrize("design", ["rows", "grid"])
def test_the_motion_path_adds_a_force_term_from_the_motion_around_each_step(design: str) -> None:
    cfg = TrainConfig(input_shape=[3, 155, 49, 12], motion_path=8, motion_design=design)
    model = build_model(cfg)
    x = torch.zeros(1, 3, 155, 49, 12)
    x[:, 2] = 1.0  # every point alive, none moving
    moved = x.clone()
    moved[:, 0, 80:, 20:30] += 0.05  # some points step right between steps 79 and 80
    with torch.no_grad():
        assert torch.equal(model.encode(x), build_model(replace(cfg, **NO_MOTION_PATH)).encode(x))
        path = model.motion(moved) - model.motion(x)  # type: ignore[operator]
        total = model(moved) - model(x)
        assert path.shape == (1, 405)
        changed = torch.nonzero(path[0].abs() > 1e-7)[:, 0]
        # (the step lies at force sample 79 / 153 * 404 = 209; two kernels of 5 see +-4 steps)
        near = (209 - 14 <= int(changed.min())) and (int(changed.max()) <= 209 + 14)
        assert changed.numel() > 0 and near
        lost, still = moved.clone(), x.clone()
        lost[:, 2, 80, 20:30] = still[:, 2, 80, 20:30] = 0.0  # lost by the tracker at step 80
        # (their step there is not read: only the mask says they were lost)
        assert torch.equal(model.motion(lost[:, :, :81]), model.motion(still[:, :, :81]))  # type: ignore[operator]
    # the latent sees the whole clip and the path only its moment; the curve is their sum
    assert not torch.allclose(total, path)
    plain = build_model(TrainConfig(input_shape=[3, 155, 49, 12]))
    assert not any("motion" in k for k in plain.state_dict())  # the paper's model, unchanged


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"motion_path": -1}, "motion_path must be >= 0"),
        ({"motion_path": 4, "model": "if"}, "needs the points model"),
        ({"motion_path": 4, "force_window": "phase"}, "force_window 'tracked'"),
        ({"motion_path": 4, "motion_design": "cols"}, "motion_design must be one of rows, grid"),
        ({"motion_design": "grid"}, "motion_design 'grid' needs a motion path"),
    ],
)
def test_a_motion_path_it_cannot_have_is_refused(changes: dict[str, object], match: str) -> None:
    with pytest.raises(GmvhError, match=match):
        TrainConfig(**changes).validate()  # type: ignore[arg-type]


@pytest.mark.parametrize("design", ["rows", "grid"])
def test_a_motion_path_run_trains_its_baselines_without_one(
    tiny: Tiny, tmp_path: Path, design: str
) -> None:
    from gmvh_core.learn.evaluate import ablation, other_points

    out = train_run(_cfg(tiny, epochs=2, motion_path=4, motion_design=design), tmp_path / "run")
    run = load_run(out)
    assert run.cfg.motion_path == 4 and any("motion" in k for k in run.model.state_dict())
    ex = run.examples(run.split.test)
    assert run.predict(ex.x).shape == (len(ex), 405) and np.isfinite(run.predict(ex.x)).all()
    baseline = ablation(run, "if_clip", model="if").cfg
    assert (baseline.motion_path, baseline.motion_design) == (0, "rows")
    # evaluate's comparison trains the paper's model beside it on the same split
    name, changes = other_points(run.cfg)  # type: ignore[misc]
    paper = ablation(run, f"{name}_clip", **changes)
    assert name == "points_paper" and paper.cfg.motion_path == 0 and paper.model.motion is None  # type: ignore[union-attr]
    assert other_points(replace(run.cfg, force_window="phase", **NO_MOTION_PATH)) is None
    assert run.cfg.motion_design == design
    assert (run.model.motion.grid is None) == (design == "rows")  # type: ignore[union-attr]
    if design == "grid":
        return
    cfg = json.loads((out / "config.json").read_text())
    del cfg["motion_design"]  # a run made before the field read the grid (session 44's path)
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(GmvhError, match=r"best\.pt.*motion_design='rows'"):
        load_run(out)
    del cfg["motion_path"]  # a run made before that field was made without the path
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(GmvhError, match=r"best\.pt.*motion_path=4"):
        load_run(out)


def test_a_run_without_a_path_from_before_the_design_stands_as_one_made_now(
    tiny: Tiny, tmp_path: Path
) -> None:
    """A run without a motion path has no design to read: one made before motion_design loads
    and its IF ablation is reused by a run made now, not refused as another config."""
    from gmvh_core.learn.evaluate import ablation

    out = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    before = ablation(load_run(out), "if_clip", model="if")
    made = out / "ablations" / "if_clip" / "config.json"
    for path in (out / "config.json", made):
        cfg = json.loads(path.read_text())
        del cfg["motion_design"]
        path.write_text(json.dumps(cfg))
    run = load_run(out)
    assert (run.cfg.motion_path, run.cfg.motion_design) == (0, "rows")
    again = ablation(run, "if_clip", model="if")  # (reused: not trained again)
    assert again.cfg == before.cfg and (made.parent / "checkpoints" / "best.pt").is_file()


def test_run_folder_and_callbacks(tiny: Tiny, tmp_path: Path) -> None:
    seen: list[EpochInfo] = []
    out = train_run(_cfg(tiny), tmp_path / "run", callbacks=[seen.append])
    for name in ("config.json", "split.json", "provenance.json", "history.json"):
        assert (out / name).is_file()
    assert (out / "checkpoints/last.pt").is_file() and (out / "checkpoints/best.pt").is_file()
    cfg = json.loads((out / "config.json").read_text())
    assert Path(cfg["data"]).is_absolute() and cfg["input_shape"] == [3, T, R, N]
    hist = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in hist["epochs"]] == [1, 2, 3] and hist["finished"]
    assert [i.epoch for i in seen] == [1, 2, 3]
    assert seen[0].latents.shape == (len(seen[0].keys), 4) and np.isfinite(seen[0].latents).all()
    run = load_run(out)
    ex = run.examples(run.split.test)
    assert run.predict(ex.x).shape == (len(ex), 405)
    norm = run.normalize_force(ex.force)
    assert norm.min() >= -1 - 1e-6 and norm.max() <= 1 + 1e-6
    with pytest.raises(GmvhError, match="already holds a run"):
        train_run(_cfg(tiny), out)


def test_a_pos_fill_run_reads_its_own_input(tiny: Tiny, tmp_path: Path) -> None:
    """`--features pos_fill` trains, and its run featurizes a clip as pos_fill does (the carried
    points, not zeros), where a `pos` run of the same seed reads other inputs."""
    from gmvh_core.learn.data import featurize_tracks
    from gmvh_core.recording import load_dataset
    from gmvh_core.tracking.result import TrackResult, tracks_path

    out = train_run(_cfg(tiny, features="pos_fill", epochs=1), tmp_path / "fill")
    run = load_run(out)
    assert run.cfg.features == "pos_fill" and run.cfg.input_shape == [3, T, R, N]
    clip = load_dataset(tiny.data).clips[0]
    result = TrackResult.load(tracks_path(tiny.tracks, clip.material, clip.clip_id))
    x = run.featurize(result, clip.meta)
    np.testing.assert_array_equal(x, featurize_tracks(result, clip.meta, "pos_fill"))
    assert not np.array_equal(x, featurize_tracks(result, clip.meta, "pos"))
    ex = run.examples(run.split.test)
    assert np.isfinite(run.predict(ex.x)).all()


def test_a_script_keeps_its_random_state_and_plot_backend(tiny: Tiny, tmp_path: Path) -> None:
    """train_run and TrainedRun.untrained reseeded torch's global generator; evaluate's
    figures set matplotlib's backend to Agg (a notebook's inline plots stopped)."""
    import matplotlib

    from gmvh_core.learn.report import plot_errors

    torch.manual_seed(1234)
    before = torch.get_rng_state()
    out = train_run(_cfg(tiny), tmp_path / "run")
    assert torch.equal(torch.get_rng_state(), before)
    load_run(out).untrained(99)
    assert torch.equal(torch.get_rng_state(), before)
    was = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        png = plot_errors({"test_per_material": {"sand": {"mean": 0.1, "std": 0.01}}})
        assert png.startswith(b"\x89PNG") and matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(was)


def test_a_script_s_bad_settings_and_inputs_are_one_error(tiny: Tiny, tmp_path: Path) -> None:
    """A TypeError, a latent of 1 trained and then refused by the calibration, a shape said
    without its batch axis, torch's dtype error."""
    with pytest.raises(GmvhError, match="unknown training setting\\(s\\): nope"):
        make_config("tiny", nope=1)
    with pytest.raises(GmvhError, match="latent_dim must be >= 2, not 1"):
        make_config("tiny", latent_dim=1)
    with pytest.raises(GmvhError, match="channels must be <= 1024, not 5000"):  # (memory)
        make_config("tiny", channels=5000)
    run = load_run(train_run(_cfg(tiny), tmp_path / "run"))
    x = run.examples(run.split.test[:1]).x
    with pytest.raises(GmvhError, match="has no batch axis: give x\\[None\\]"):
        run.encode(x[0])
    with pytest.raises(GmvhError, match="input of dtype float64: the model takes float32"):
        run.encode(x.astype(np.float64))
    assert run.encode(x).shape == (1, 4)


def test_resume_is_bit_for_bit(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    full = train_run(_cfg(tiny, epochs=4, patience=10), tmp_path / "full")
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert "train points: 100%" in bar and "4/4" in bar  # the last epoch counted
    train_run(_cfg(tiny, epochs=2, patience=10), tmp_path / "half")
    half = train_run(_cfg(tiny, epochs=4, patience=10), tmp_path / "half", resume=True)
    a = load_run(full, "last").model.state_dict()
    b = load_run(half, "last").model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ha = json.loads((full / "history.json").read_text())["epochs"]
    hb = json.loads((half / "history.json").read_text())["epochs"]
    assert [h["val_loss"] for h in ha] == [h["val_loss"] for h in hb]


def test_a_resume_that_saves_no_epoch_leaves_the_runs_records(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A QA sweep: `train --resume --epochs 6` on a full disk failed at its first checkpoint,
    exit 2, but config.json already said 6 epochs and provenance.json "resumed", of a run
    still finished after 3 (a plain --resume then said "already finished after 3 epochs").
    Those records are written once the resume has saved an epoch."""
    import errno

    import gmvh_core.learn.train as train

    out = train_run(_cfg(tiny, epochs=2, patience=10), tmp_path / "run")
    kept = {n: (out / n).read_bytes() for n in ("config.json", "provenance.json")}

    def full(path: Path, *args: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    with monkeypatch.context() as m:
        m.setattr(train, "save_checkpoint", full)
        with pytest.raises(OSError, match="No space left"):
            train_run(_cfg(tiny, epochs=4, patience=10), out, resume=True)
    assert {n: (out / n).read_bytes() for n in kept} == kept
    train_run(_cfg(tiny, epochs=4, patience=10), out, resume=True)
    assert json.loads((out / "config.json").read_text())["epochs"] == 4
    assert len(json.loads((out / "provenance.json").read_text())["resumed"]) == 1


def test_resume_of_a_stopped_run_trains_nothing(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """lr 0 and patience 1 stop the run early; resuming it with the same config must not train
    on. The progress bar counts the epochs trained and says it stopped early."""
    cfg = _cfg(tiny, epochs=8, patience=1, lr=0.0)
    out = train_run(cfg, tmp_path / "run")
    hist = json.loads((out / "history.json").read_text())
    assert hist["finished"] and len(hist["epochs"]) < 8  # stopped early
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert f"{len(hist['epochs'])}/8" in bar
    assert f"stopped early: best epoch {hist['best_epoch']}" in bar
    before = (out / "checkpoints" / "last.pt").read_bytes()
    first = json.loads((out / "provenance.json").read_text())
    config = (out / "config.json").read_bytes()
    train_run(cfg, out, resume=True)
    assert (out / "checkpoints" / "last.pt").read_bytes() == before
    # more epochs with the same patience: still stopped, and config.json keeps the epochs it
    # was trained to (it said 20 of a run that trains nothing)
    train_run(_cfg(tiny, epochs=20, patience=1, lr=0.0), out, resume=True)
    assert (out / "checkpoints" / "last.pt").read_bytes() == before
    assert (out / "config.json").read_bytes() == config
    # a resume that trains nothing records nothing; one that trains on records its code
    assert json.loads((out / "provenance.json").read_text()) == first
    train_run(_cfg(tiny, epochs=len(hist["epochs"]) + 1, patience=8, lr=0.0), out, resume=True)
    assert (out / "checkpoints" / "last.pt").read_bytes() != before
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["git_commit"] == first["git_commit"] and len(prov["resumed"]) == 1
    assert {"git_commit", "packages", "command"} <= set(prov["resumed"][0])


def test_early_stopping_stops_patience_epochs_after_the_best(tiny: Tiny, tmp_path: Path) -> None:
    """`patience` is the number of epochs without a better validation loss that ends a run:
    it stops after best_epoch + patience epochs, not one later."""
    from gmvh_core.learn.train import TrainState, _update

    cfg = _cfg(tiny, epochs=20, patience=2)
    st = TrainState()
    for epoch, val in enumerate([1.0, 0.8, 0.9, 0.7, 0.75, 0.7, 0.9, 0.6]):
        _update(st, epoch, 1.0, val, 0.1, cfg)
        if st.finished:
            break
    # a bad epoch (3) is forgiven by a better one (4); an equal loss (6) is no better
    assert (st.epoch, st.best_epoch, st.bad_epochs) == (6, 4, 2)
    # lr 0: no epoch improves on the first, so a run with patience 2 trains 3 of its 10
    out = train_run(_cfg(tiny, epochs=10, patience=2, lr=0.0), tmp_path / "run")
    hist = json.loads((out / "history.json").read_text())
    assert hist["finished"] and hist["best_epoch"] == 1
    assert len(hist["epochs"]) == hist["best_epoch"] + 2 == 3


def test_a_resume_with_another_learning_rate_seed_or_batch_size_is_refused(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """How a run trains (its lr, seed, batch size) is part of what it is, not of how long it
    trains (RESUME_FREE): a resume with another one would go on as another run, half of each.
    It is refused like another latent size, naming the field, and rewrites nothing."""
    out = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    config = (out / "config.json").read_bytes()
    last = (out / "checkpoints" / "last.pt").read_bytes()
    for change, named in (({"lr": 1e-4}, "lr"), ({"seed": 3}, "seed"),
                          ({"batch_size": 2}, "batch_size"),
                          ({"lr": 1e-4, "seed": 3}, "seed, lr")):  # fmt: skip
        with pytest.raises(
            GmvhError,
            match=rf"resume with another config \({named}\): "
            "without --preset and those flags it resumes as it was set up$",
        ):
            train_run(_cfg(tiny, epochs=2, **change), out, resume=True)
    assert (out / "config.json").read_bytes() == config
    assert (out / "checkpoints" / "last.pt").read_bytes() == last
    with caplog.at_level("INFO"):
        train_run(_cfg(tiny, epochs=2, patience=5), out, resume=True)  # (how long: free)
    assert len(json.loads((out / "history.json").read_text())["epochs"]) == 2
    # (said: a --preset resets a patience chosen by flag without one)
    assert f"{out}: resumed with patience 5 (the run was set up with 3)" in caplog.text
    assert f"{out}: resumed with epochs 2 (the run was set up with 1)" in caplog.text


def test_seeded_determinism_and_config_mismatch(tiny: Tiny, tmp_path: Path) -> None:
    a = train_run(_cfg(tiny, epochs=1), tmp_path / "a")
    b = train_run(_cfg(tiny, epochs=1), tmp_path / "b")
    wa, wb = load_run(a).model.state_dict(), load_run(b).model.state_dict()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    cfg = json.loads((a / "config.json").read_text())
    cfg["latent_dim"] = 6
    (a / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(GmvhError, match=r"best\.pt.*latent_dim=4"):
        load_run(a)
    with pytest.raises(GmvhError, match="another config"):
        train_run(_cfg(tiny, epochs=2, model="if"), b, resume=True)
    best = b / "checkpoints" / "best.pt"
    best.write_bytes(np.random.default_rng(0).bytes(4000))
    with pytest.raises(GmvhError, match="unreadable checkpoint") as exc:
        load_run(b)
    assert "weights_only=False" not in str(exc.value) and "\n" not in str(exc.value)
    good = (a / "checkpoints" / "best.pt").read_bytes()
    best.write_bytes(good[: len(good) // 2])  # cut short: torch's first sentence, whole
    with pytest.raises(GmvhError, match="unreadable checkpoint") as exc:
        load_run(b)
    assert str(exc.value).endswith("failed finding central directory)"), str(exc.value)
    with pytest.raises(GmvhError, match="apart from the input"):  # a run into its own data
        train_run(_cfg(tiny, epochs=1), tiny.tracks / "run")


@pytest.mark.parametrize("model", ["if", "vf", "classifier"])
def test_baselines_train(tiny: Tiny, tmp_path: Path, model: str) -> None:
    out = train_run(_cfg(tiny, model=model, epochs=2), tmp_path / model)
    run = load_run(out)
    ex = run.examples(run.split.test)
    z = run.encode(ex.x, ex.force)
    assert z.shape == (len(ex), 4) and np.isfinite(z).all()
    cache = list((out / "cache").rglob("frames_*.npz"))
    assert len(cache) == 24  # every clip decoded once and cached
    if model == "classifier":
        assert run.predict(ex.x, ex.force).shape == (len(ex), 3)


def test_bench_train_small() -> None:
    import argparse

    from gmvh_core.learn import bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(
        ["--preset", "tiny", "--train-clips", "8", "--val-clips", "4", "--epochs", "1"]
    )
    numbers, goals = bench.run(args)
    assert numbers["epochs"] == 1 and numbers["train_minutes"] > 0
    assert numbers["ms_per_case"] > 0 and 0 < numbers["flops_fraction"] < 5
    lo, hi = numbers["ms_per_case_blocks_min"], numbers["ms_per_case_blocks_max"]
    assert 0 < lo <= numbers["ms_per_case"] <= hi  # (the median of the blocks' medians)
    slow, fast = (numbers[f"matmul_gflops_per_s_around_blocks_{k}"] for k in ("min", "max"))
    assert 0 < slow <= fast
    # scaled to the fastest sample, no block reads slower than it ran, nor faster than
    # the fastest block would at the slowest ratio of speeds
    assert lo * slow / fast <= numbers["ms_per_case_at_fastest_matmul"] <= hi
    assert numbers["ms_per_case_batched"] > 0 and numbers["batched_inference_batch"] == 8
    assert numbers["ms_per_case_estimate_threads"] > 0
    assert set(goals) <= set(numbers)
    assert numbers["freed_memory_kept"] is True  # fit() raised glibc's thresholds


def test_bench_train_default_malloc_leaves_glibc_as_it_is() -> None:
    """The baseline of the memory change: in a fresh process (the thresholds are process-wide)."""
    import subprocess
    import sys

    code = (
        "import argparse\n"
        "from gmvh_core.learn import bench\n"
        "p = argparse.ArgumentParser()\n"
        "bench.add_arguments(p)\n"
        "a = p.parse_args(['--preset', 'tiny', '--train-clips', '4', '--val-clips', '2',\n"
        "                  '--epochs', '1', '--default-malloc'])\n"
        "print(bench.run(a)[0]['freed_memory_kept'])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split()[-1] == "False"


def test_run_rejects_tracks_of_another_shape(tiny: Tiny, tmp_path: Path) -> None:
    run = load_run(train_run(_cfg(tiny, epochs=1), tmp_path / "run"))
    with pytest.raises(GmvhError, match=r"does not fit this run's model"):
        run.encode(np.zeros((2, 3, T + 1, R, N), np.float32))


def test_stopped_in_the_last_epoch_resumes_to_the_same_files(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """last.pt is an epoch's commit point: a stop after best.pt / history.json but before it
    (Ctrl-C) is resumed into the files an uninterrupted run writes."""
    import gmvh_core.learn.train as train_mod

    full = train_run(_cfg(tiny, epochs=3, patience=10), tmp_path / "full")
    real = train_mod.save_checkpoint

    def stop_before_last_of_epoch_3(path: Path, model, opt, st, *rest) -> None:  # type: ignore[no-untyped-def]
        if path.name == "last.pt" and st.epoch == 3:
            raise KeyboardInterrupt
        real(path, model, opt, st, *rest)

    monkeypatch.setattr(train_mod, "save_checkpoint", stop_before_last_of_epoch_3)
    half = tmp_path / "half"
    with pytest.raises(KeyboardInterrupt):
        train_run(_cfg(tiny, epochs=3, patience=10), half)
    monkeypatch.undo()
    train_run(_cfg(tiny, epochs=3, patience=10), half, resume=True)
    for name in ("last", "best"):
        a, b = load_run(full, name).model.state_dict(), load_run(half, name).model.state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a), name
    ha, hb = (json.loads((d / "history.json").read_text()) for d in (full, half))
    assert ha["finished"] and hb["finished"]
    assert [h["val_loss"] for h in ha["epochs"]] == [h["val_loss"] for h in hb["epochs"]]


def test_a_refused_resume_rewrites_nothing(tiny: Tiny, tmp_path: Path) -> None:
    out = train_run(_cfg(tiny, epochs=2, patience=10), tmp_path / "run")
    config = (out / "config.json").read_bytes()
    with pytest.raises(GmvhError, match="has trained 2 epochs: resume with --epochs 2 or more"):
        train_run(_cfg(tiny, epochs=1, patience=10), out, resume=True)
    (out / "checkpoints" / "last.pt").write_bytes(b"cut short")
    with pytest.raises(GmvhError, match="unreadable checkpoint"):
        train_run(_cfg(tiny, epochs=5, patience=10), out, resume=True)
    assert (out / "config.json").read_bytes() == config


def test_a_given_split_is_the_runs(tiny: Tiny, tmp_path: Path) -> None:
    """evaluate's ablations train on the main run's split, and a resumed one must hold it."""
    main_run = load_run(train_run(_cfg(tiny, epochs=1), tmp_path / "main"))
    abl = train_run(_cfg(tiny, epochs=1, seed=7), tmp_path / "abl", split=main_run.split)
    assert load_run(abl).split == main_run.split  # not the one seed 7 would draw
    other = load_run(train_run(_cfg(tiny, epochs=1, seed=7), tmp_path / "other")).split
    assert other != main_run.split
    with pytest.raises(GmvhError, match="split differs from the one it must have"):
        train_run(_cfg(tiny, epochs=2, seed=7), tmp_path / "other", resume=True,
                  split=main_run.split)  # fmt: skip


@pytest.mark.parametrize("seed", [-1, 2**32])
def test_seed_out_of_range(tiny: Tiny, tmp_path: Path, seed: int) -> None:
    with pytest.raises(GmvhError, match="seed must be an integer from 0 to 2"):
        train_run(_cfg(tiny, seed=seed), tmp_path / "run")
    assert not (tmp_path / "run" / "config.json").exists()


def test_a_checkpoint_without_weights_or_scale_names_itself(tiny: Tiny, tmp_path: Path) -> None:
    run = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    best = run / "checkpoints" / "best.pt"
    good = torch.load(best, map_location="cpu", weights_only=True)
    for change, message in (
        ({"norm": None}, "no norm"),
        ({"model": None}, "no model"),
        ({"norm": {"mode": "dataset", "lo": 1.0, "hi": 1.0}}, "is not one gmvh fits"),
        ({"norm": {"mode": "dataset"}}, "force scale must be {mode, lo, hi}"),
    ):
        blob = {**good, **change}
        blob = {k: v for k, v in blob.items() if v is not None}
        torch.save(blob, best)
        with pytest.raises(GmvhError, match=message) as err:
            load_run(run)
        assert err.value.where == str(best)
    with pytest.raises(GmvhError, match="checkpoint must be 'best' or 'last', not 'bset'"):
        load_run(run, checkpoint="bset")


def test_a_malformed_checkpoint_is_one_error_for_loading_and_resuming(
    tiny: Tiny, tmp_path: Path
) -> None:
    """A checkpoint torch loads but gmvh did not write so (its parts of other kinds) was a
    TypeError, KeyError or AttributeError traceback in `load_run` and in a resume."""
    run = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    last, best = run / "checkpoints" / "last.pt", run / "checkpoints" / "best.pt"
    good = torch.load(last, map_location="cpu", weights_only=True)
    state = good["state"]
    for change, message in (
        ({"arch": [1, 2]}, "its arch is a list, not a dict"),
        ({"classes": 5}, "its classes is a int, not a list"),
        ({"classes": [1]}, "its classes are not names"),
        ({"model": {"w": "x"}}, "its model holds other things than named tensors"),
        ({"state": "x"}, "its state is a str, not a dict"),
        ({"state": {"foo": 1}}, r"its state holds \['foo'\]"),
        ({"state": {**state, "epoch": "3"}}, "its state's epochs are not counts"),
        ({"state": {**state, "best_val": "low"}}, "its state's best_val is not a number"),
        ({"history": 5}, "its history is a int, not a list"),
        ({"optim": "x"}, "its optim is a str, not a dict"),
        ({"optim": {"state": {}}}, "its optim is no optimizer state"),
    ):
        torch.save({**good, **change}, last)
        with pytest.raises(GmvhError, match=message) as err:
            train_run(_cfg(tiny, epochs=2), run, resume=True)
        assert err.value.where == str(last)
        torch.save({**good, **change}, best)
        with pytest.raises(GmvhError, match=message):
            load_run(run)
    torch.save({k: v for k, v in good.items() if k != "state"}, last)
    with pytest.raises(GmvhError, match=r"not a checkpoint to resume from \(no state\)"):
        train_run(_cfg(tiny, epochs=2), run, resume=True)
    groups = {**good["optim"], "param_groups": good["optim"]["param_groups"] * 2}
    torch.save({**good, "optim": groups}, last)
    with pytest.raises(GmvhError, match="weights or optimizer state do not fit the model"):
        train_run(_cfg(tiny, epochs=2), run, resume=True)
    weights = {k: v[:1] for k, v in good["model"].items()}
    torch.save({**good, "model": weights}, last)
    with pytest.raises(GmvhError, match="weights or optimizer state do not fit the model"):
        train_run(_cfg(tiny, epochs=2), run, resume=True)
    torch.save(good, last)  # (and the run as it was resumes)
    train_run(_cfg(tiny, epochs=2), run, resume=True)
    assert torch.load(last, weights_only=True)["state"]["epoch"] == 2


def test_a_new_run_never_replaces_a_users_own_files(tiny: Tiny, tmp_path: Path) -> None:
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "config.json").write_text('{"camera": "phone"}')
    with pytest.raises(GmvhError, match="holds config.json but no gmvh run's config.json"):
        train_run(_cfg(tiny, epochs=1), mine)
    assert (mine / "config.json").read_text() == '{"camera": "phone"}'
    models = tmp_path / "models"  # a user's own checkpoints/ (and cache/): not gmvh's
    (models / "checkpoints").mkdir(parents=True)
    (models / "checkpoints" / "best.pt").write_text("my precious model")
    with pytest.raises(GmvhError, match="holds checkpoints but no gmvh run's config.json"):
        train_run(_cfg(tiny, epochs=1), models)
    assert (models / "checkpoints" / "best.pt").read_text() == "my precious model"
    # a run that stopped before its first checkpoint starts again in its own folder
    out = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    made = json.loads((out / "inputs.json").read_text())
    (out / "checkpoints" / "last.pt").unlink()
    (out / "checkpoints" / "best.pt").unlink()
    (out / "inputs.json").write_text(json.dumps({**made, "frame_stride": 9}))  # other tracks'
    frames = out / "cache" / "0123456789" / "millet" / "c00" / "frames_8x64x48_ab.npz"
    frames.parent.mkdir(parents=True)
    frames.write_bytes(b"decoded frames it kept for this rerun")
    train_run(_cfg(tiny, epochs=1), out)
    assert (out / "checkpoints" / "last.pt").is_file()
    assert json.loads((out / "inputs.json").read_text()) == made  # a new run's own
    # a VF run stopped while decoding keeps its frames, before its config.json: rerun there
    kept = tmp_path / "vf"
    (kept / frames.relative_to(out)).parent.mkdir(parents=True)
    (kept / frames.relative_to(out)).write_bytes(b"frames")
    train_run(_cfg(tiny, epochs=1), kept)
    assert (kept / "checkpoints" / "last.pt").is_file()
    other = tmp_path / "other"  # a cache/ holding other files is the user's
    (other / "cache").mkdir(parents=True)
    (other / "cache" / "notes.txt").write_text("mine")
    with pytest.raises(GmvhError, match="holds cache but no gmvh run's config.json"):
        train_run(_cfg(tiny, epochs=1), other)


def test_a_new_run_stopped_before_its_first_checkpoint_leaves_no_folder(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gmvh_core.learn import train as T

    def stopped(*_: object) -> None:
        raise KeyboardInterrupt  # (Ctrl-C while the first epoch runs)

    monkeypatch.setattr(T, "fit", stopped)
    with pytest.raises(KeyboardInterrupt):
        train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    assert not (tmp_path / "run").exists()  # no config, split or provenance left behind
    (tmp_path / "kept").mkdir()  # a folder the user made is kept
    with pytest.raises(KeyboardInterrupt):
        train_run(_cfg(tiny, epochs=1), tmp_path / "kept")
    assert (tmp_path / "kept").is_dir()


def test_a_copied_run_resumes_at_its_new_place_and_another_data_set_is_refused(
    tiny: Tiny, tmp_path: Path
) -> None:
    """A run copied with its data set and tracks (a study sent to a collaborator) resumes
    with the copies, whose config.json then names them; a data set whose clip of the same
    name is another recording is still another config."""
    import shutil

    old = tmp_path / "a"
    shutil.copytree(tiny.data, old / "data")
    shutil.copytree(tiny.tracks, old / "tracks")
    record = {"key": "k", "data": str(old / "data")}
    (old / "tracks" / "tracking.json").write_text(json.dumps(record))
    cfg = _cfg(tiny, data=str(old / "data"), tracks=str(old / "tracks"), epochs=1)
    train_run(cfg, old / "run")
    new = tmp_path / "b"
    shutil.copytree(old, new)
    moved = replace(cfg, data=str(new / "data"), tracks=str(new / "tracks"), epochs=2)
    train_run(moved, new / "run", resume=True)
    saved = json.loads((new / "run" / "config.json").read_text())
    assert (saved["data"], saved["tracks"]) == (str(new / "data"), str(new / "tracks"))
    assert saved["cache_dir"] == str((new / "run" / "cache").resolve())
    assert json.loads((old / "run" / "history.json").read_text())["epochs"][-1]["epoch"] == 1
    assert json.loads((new / "run" / "history.json").read_text())["epochs"][-1]["epoch"] == 2
    other = tmp_path / "c"  # a copy whose millet/c00 is another recording, tracked anew
    shutil.copytree(old, other)
    force = other / "data" / "millet" / "c00" / "force.csv"
    force.write_text(force.read_text().replace("0.", "1.", 1))
    (other / "tracks" / "tracking.json").write_text(
        json.dumps({"key": "k", "data": str(other / "data")})
    )
    at_c = replace(cfg, data=str(other / "data"), tracks=str(other / "tracks"), epochs=2)
    with pytest.raises(GmvhError, match=r"resume with another config \(data, tracks\)"):
        train_run(at_c, other / "run", resume=True)


def test_frame_cache_follows_a_moved_run_and_keeps_a_chosen_one(tmp_path: Path) -> None:
    """A copied run's config names the original's RUN/cache: the copy (and its ablations,
    seeds and folds, which share it) use their own, so nothing is written into the original."""
    from gmvh_core.learn.train import frame_cache

    run = tmp_path / "new" / "run"
    (run / "lomo" / "sand" / "s0").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    old = str(tmp_path / "old" / "run" / "cache")
    own = str((run / "cache").resolve())
    assert frame_cache(TrainConfig(cache_dir=""), run) == own
    assert frame_cache(TrainConfig(cache_dir=old), run) == own
    assert frame_cache(TrainConfig(cache_dir=old), run / "lomo" / "sand" / "s0") == own
    fold = run / "lomo" / "sand" / "s0"  # a fold and its first-frame control are runs too:
    (fold / "first_frame").mkdir()  # they share the main run's cache, not the fold's own
    (fold / "config.json").write_text("{}")
    (fold / "first_frame" / "config.json").write_text("{}")
    for sub in (fold, fold / "first_frame"):
        assert frame_cache(TrainConfig(cache_dir=own), sub) == own
        assert frame_cache(TrainConfig(cache_dir=old), sub) == own
    chosen = str(tmp_path / "frames")
    assert frame_cache(TrainConfig(cache_dir=chosen), run) == chosen
    (tmp_path / "old" / "run").mkdir(parents=True)  # `cp -r run run2`: the original is there
    (tmp_path / "old" / "run" / "config.json").write_text("{}")
    copy = tmp_path / "old" / "run2"
    copy.mkdir()
    (copy / "config.json").write_text("{}")
    assert frame_cache(TrainConfig(cache_dir=old), copy) == str((copy / "cache").resolve())
    (tmp_path / "data" / "frames").mkdir(parents=True)  # a chosen folder named cache: kept
    mine = str(tmp_path / "data" / "frames" / "cache")
    assert frame_cache(TrainConfig(cache_dir=mine), copy) == mine


def test_a_run_is_cleared_of_the_temporary_files_a_killed_command_left(
    tiny: Tiny, tmp_path: Path
) -> None:
    """A `kill -9` while a checkpoint, the history or a clip's frame cache was being written
    left its `.NAME.x.tmp`; no later command removed it (found by a walkthrough: 18 KB a clip
    in a vf run's cache). `gmvh train`, which holds the whole run, now removes them."""
    out = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    left = [out / ".history.json.k7m.tmp", out / "checkpoints" / ".last.pt.x1y.tmp",
            out / "cache" / "bean" / "c01" / ".frames_32x64x48_ab.npz.q2w.tmp",
            out / "lomo" / "bean" / "s0" / "checkpoints" / ".best.pt.z9z.tmp"]  # fmt: skip
    for p in left:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"half")
    mine = out / "notes.tmp"  # (not a name the atomic writers give: kept)
    mine.write_text("mine")
    train_run(_cfg(tiny, epochs=2), out, resume=True)
    assert not any(p.exists() for p in left) and mine.read_text() == "mine"


def test_train_waits_for_no_one_and_names_who_writes_its_tracks(tiny: Tiny, tmp_path: Path) -> None:
    """`gmvh train` on tracks `gmvh track` was still writing said a clip's tracks file was not
    found, "run `gmvh track` first" (found by a walkthrough). It now names the writer."""
    from gmvh_core.io import writing

    with writing(tiny.tracks, "gmvh track"):
        with pytest.raises(GmvhError, match="`gmvh track` \\(process \\d+\\) is writing this "
                           "tracks folder now: wait for it"):  # fmt: skip
            train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_resume_of_a_run_killed_in_its_first_epoch_and_with_other_threads(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Found by a walkthrough: a run killed before its first checkpoint said only "nothing to
    resume (no checkpoint)"; `--threads` changed on resume was taken silently, while the
    resumed weights then differ from an unbroken run's (by about 3e-8)."""
    import logging
    import shutil

    out = train_run(_cfg(tiny, epochs=1, threads=1), tmp_path / "run")
    caplog.set_level(logging.WARNING, logger="gmvh_core.learn.train")
    train_run(_cfg(tiny, epochs=2, threads=2), out, resume=True)
    assert "2 torch threads now, the run trained with 1: the resumed run is not bit" in caplog.text
    # the default (torch's own count) changed by the machine or OMP_NUM_THREADS: said too,
    # and each training's count is recorded
    caplog.clear()
    torch.set_num_threads(1)  # (--threads 2 above set it for the process)
    default = train_run(_cfg(tiny, epochs=1), tmp_path / "default")
    torch.set_num_threads(2)
    try:
        train_run(_cfg(tiny, epochs=2), default, resume=True)
    finally:
        torch.set_num_threads(1)  # (the tests' own count)
    assert "2 torch threads now, the run trained with 1" in caplog.text
    prov = json.loads((default / "provenance.json").read_text())
    assert prov["torch_threads"] == 1 and prov["resumed"][-1]["torch_threads"] == 2
    shutil.rmtree(out / "checkpoints")  # (as a `kill -9` in the first epoch leaves it)
    with pytest.raises(GmvhError, match="nothing to resume: its training stopped before the "
                       "first epoch ended \\(run the same `gmvh train` again without"):  # fmt: skip
        train_run(_cfg(tiny, epochs=2, threads=2), out, resume=True)


def test_a_training_clip_with_a_flat_force_is_said(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A force.csv that recorded a constant trained without a word (per-clip scaling maps it
    to 0, and the OOD force part and the force law lose it)."""
    import shutil

    from gmvh_core.learn.data import Split
    from gmvh_core.recording import load_dataset

    data = tmp_path / "data"
    shutil.copytree(tiny.data, data)
    out = train_run(_cfg(tiny, data=str(data), epochs=1), tmp_path / "run")
    first = Split.load(out / "split.json").train[0]
    path = data / first / "force.csv"
    rows = path.read_text().splitlines()
    path.write_text("\n".join([rows[0], *(f"{r.split(',')[0]},0.5,0" for r in rows[1:])]) + "\n")
    assert load_dataset(data).clip(first).load_force().resultant.std() == 0
    with caplog.at_level("WARNING"):
        train_run(_cfg(tiny, data=str(data), epochs=1), tmp_path / "again")
    assert f"1 of the {len(Split.load(out / 'split.json').train)} training clips have a " \
        f"constant force over their force window (first {first})" in caplog.text  # fmt: skip
    caplog.clear()
    with caplog.at_level("WARNING"):
        train_run(_cfg(tiny, epochs=1), tmp_path / "clean")
    assert "constant force" not in caplog.text


def test_a_diverging_run_stops_at_its_last_finite_epoch(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A loss that is not a number ends training as early stopping does (it counted NaN
    epochs as not better, trained on to the patience and called the run finished): a run
    with no finite epoch is an error naming the run, the epoch and the lr; one that diverges
    later keeps its finite epochs, says so, and a resume does not train the same epoch
    again."""
    with pytest.raises(GmvhError, match=r"run: epoch 1: the training loss is nan .*diverged at "
                       r"lr 1e\+06 \(config.json's lr.*no epoch was saved") as err:  # fmt: skip
        train_run(_cfg(tiny, epochs=4, lr=1e6), tmp_path / "run")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "run").exists()  # a new run that saved nothing is not left behind
    out = train_run(_cfg(tiny, epochs=2, patience=10), tmp_path / "ok")
    last, best = out / "checkpoints" / "last.pt", out / "checkpoints" / "best.pt"
    kept = best.read_bytes()
    blob = torch.load(last, weights_only=True)  # weights gone bad: epoch 3 diverges
    blob["model"]["encoder.fc.weight"][0, 0] = float("inf")
    torch.save(blob, last)
    with caplog.at_level("WARNING"):
        train_run(_cfg(tiny, epochs=6, patience=10), out, resume=True)
    assert f"{out}: epoch 3: the training loss is nan" in caplog.text
    assert "stopped there, as early stopping: best.pt holds epoch" in caplog.text
    hist = json.loads((out / "history.json").read_text())
    assert len(hist["epochs"]) == 2 and hist["diverged_at_epoch"] == 3
    assert hist["finished"] and hist["stopped_early"]
    assert best.read_bytes() == kept  # (the best finite epoch)
    state = torch.load(last, weights_only=True)["state"]
    assert state["epoch"] == 2 and state["diverged"] == 3 and state["finished"]
    before = last.read_bytes()
    train_run(_cfg(tiny, epochs=8, patience=10), out, resume=True)  # (more epochs: the same)
    assert last.read_bytes() == before
    assert load_run(out, "best").history["diverged_at_epoch"] == 3
    from gmvh_core.learn.evaluate import score_force_run

    # metrics.json says so beside its scores (a diverged baseline read as a trained one)
    assert score_force_run(load_run(out, "best"))["diverged_at_epoch"] == 3


def test_a_training_clip_whose_tracks_are_all_lost_is_said(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A clip whose every tracked point was lost (an ROI off the grains) trained without a word
    on an input of zeros: only its quality.json said so."""
    import shutil

    from gmvh_core.learn.data import Split
    from gmvh_core.tracking.result import TrackResult, tracks_path

    tracks = tmp_path / "tracks"
    shutil.copytree(tiny.tracks, tracks)
    out = train_run(_cfg(tiny, tracks=str(tracks), epochs=1), tmp_path / "run")
    first = Split.load(out / "split.json").train[0]
    path = tracks_path(tracks, *first.split("/"))
    res = TrackResult.load(path)
    res.visible[:] = False
    res.points[:] = np.nan
    res.save(path)
    with caplog.at_level("WARNING"):
        train_run(_cfg(tiny, tracks=str(tracks), epochs=1), tmp_path / "again")
    n = len(Split.load(out / "split.json").train)
    assert f"1 of the {n} training clips have under 10% of their tracked points alive " \
        f"(first {first}: 0.0%)" in caplog.text  # fmt: skip
    caplog.clear()
    with caplog.at_level("WARNING"):
        train_run(_cfg(tiny, epochs=1), tmp_path / "clean")
    assert "points alive" not in caplog.text
