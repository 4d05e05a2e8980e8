"""Contracts of the learning code that a mutation test found unchecked: the documented layer
shapes, the classifier's force branch, the ROI scale of each axis, the split's fractions, the
force window of a run's inputs, the batch order, the best checkpoint, a resume's loop state,
the stored force scale, weights-only loading and atomic checkpoints."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import N, R, T, Tiny
from conftest import tiny_config as _cfg
from torch import nn

import gmvh_core.learn.train as train_mod
from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.data import featurize_tracks, load_examples, make_split
from gmvh_core.learn.model import build_model
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import (
    TrainState,
    _train_epoch,
    examples_for,
    save_checkpoint,
    train_run,
)
from gmvh_core.recording import ClipMeta, load_dataset
from gmvh_core.tracking.result import TrackResult


def _scripted_val(monkeypatch: pytest.MonkeyPatch, losses: list[float]) -> None:
    """fit's validation losses, epoch by epoch, as given (the training itself is real)."""
    it: Iterator[float] = iter(losses)
    monkeypatch.setattr(train_mod, "evaluate_loss", lambda *a, **k: next(it))


def _state(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def test_the_points_model_has_the_documented_layers() -> None:
    """model.py's docstring: conv1 -> 32 x 39 x 25 x 6, conv2 -> 32 x 20 x 13 x 3, ReLU after
    each (two convolutions with nothing between them are one linear map), FC 24,960 -> l; the
    decoder FC l -> 32 x 25, then 25 -> 50 -> 100 -> 200 -> 406, cropped to 405."""
    model = build_model(TrainConfig(input_shape=[3, 155, 49, 12], latent_dim=4))
    enc, dec = model.encoder, model.decoder
    kinds = [type(m) for m in enc.convs]
    assert kinds == [nn.Conv3d, nn.ReLU, nn.Conv3d, nn.ReLU]
    h = enc.convs[1](enc.convs[0](torch.zeros(1, 3, 155, 49, 12)))
    assert h.shape == (1, 32, 39, 25, 6)
    assert enc.convs[3](enc.convs[2](h)).shape == (1, 32, 20, 13, 3)
    assert enc.fc.in_features == 24960 and enc.fc.out_features == 4
    assert dec.fc.out_features == 32 * 25
    lengths, g = [], torch.zeros(1, 32, 25)
    for m in dec.deconvs:
        g = m(g)
        if isinstance(m, nn.ConvTranspose1d):
            lengths.append(g.shape[-1])
    assert lengths == [50, 100, 200, 406] and sum(isinstance(m, nn.ReLU) for m in dec.deconvs) == 4
    assert model(torch.zeros(2, 3, 155, 49, 12)).shape == (2, 405)  # (cropped)


def test_the_initial_weights_are_drawn_from_the_config_seed() -> None:
    """config.py: the seed seeds the initial weights, whatever torch's global generator
    drew before (the untrained control, `TrainedRun.untrained(seed)`, relies on it)."""
    cfg = TrainConfig(input_shape=[3, T, R, N], channels=4)
    a = build_model(cfg).state_dict()
    torch.rand(7)  # (another draw of the global generator between)
    b = build_model(cfg).state_dict()
    c = build_model(replace(cfg, seed=1)).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_the_classifier_latent_reads_the_force() -> None:
    """The classifier's hidden layer joins the video's and the force's features: another
    force with the same video is another latent."""
    c = build_model(TrainConfig(model="classifier", n_classes=3, latent_dim=4, frames=8,
                                image_width=32, image_height=24))  # fmt: skip
    v = torch.randn(2, 1, 8, 24, 32, generator=torch.Generator().manual_seed(0))
    f1 = torch.randn(2, 405, generator=torch.Generator().manual_seed(1))
    f2 = torch.randn(2, 405, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        assert not torch.allclose(c.encode(v, f1), c.encode(v, f2))


def test_each_axis_is_scaled_by_its_own_roi_side() -> None:
    """x from the ROI's left over its width, y from its top over its height (x=170, y=35 in
    the wide ROI [20, 10, 200, 100] -> (0.5, -0.5)); a point with visible
    False is masked even where its position is finite."""
    pts = np.array([[[[170.0, 30.0]]], [[[35.0, 90.0]]]], np.float32)  # 2 T=1 R=1 N=2
    visible = np.array([[[True, False]]])
    res = TrackResult(
        points=pts, visible=visible, frame_index=np.arange(1, dtype=np.int32),
        row_start_step=np.zeros(1, np.int32), fb_error=np.zeros((1, 1, 2), np.float32),
        app_error=np.zeros((1, 1, 2), np.float32), roi=np.array([20, 10, 200, 100]), config={},
    )  # fmt: skip
    meta = ClipMeta(clip_id="c", material="m", source="synthetic", fps=10, width=200,
                    height=100, n_frames=1, phase_start_s=0.0, phase_end_s=0.1)  # fmt: skip
    x = featurize_tracks(res, meta)
    np.testing.assert_allclose(x[:, 0, 0, 0], [0.5, -0.5, 1.0], atol=1e-6)
    np.testing.assert_array_equal(x[:, 0, 0, 1], [0.0, 0.0, 0.0])


def test_the_dataset_scale_is_the_training_sets_not_each_curves() -> None:
    f = np.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0]])
    out = ForceNorm.fit("dataset", f).normalize(f)
    np.testing.assert_allclose(out, 2.0 * (f - 1.0) / 29.0 - 1.0, atol=1e-6)


def _fake_dataset(clips_per_material: int) -> SimpleNamespace:
    mats = {m: [SimpleNamespace(key=f"{m}/c{i:02d}", meta=SimpleNamespace(has_force=True))
                for i in range(clips_per_material)] for m in ("a", "b", "c")}  # fmt: skip
    return SimpleNamespace(root=Path("."), by_material=lambda: mats)


def test_the_split_takes_the_asked_fractions_of_each_material() -> None:
    """10% of 17 clips is 1.7: 2 for val, 2 for test, 13 for training (per material); a test
    fraction other than the validation one is the test part's."""
    split = make_split(_fake_dataset(17), ["c"], seed=0, split_by="clip")  # type: ignore[arg-type]
    for mat in ("a", "b"):
        parts = [[k for k in getattr(split, p) if k.startswith(mat + "/")]
                 for p in ("train", "val", "test")]  # fmt: skip
        assert [len(p) for p in parts] == [13, 2, 2]
    assert len(split.unseen) == 17
    other = make_split(_fake_dataset(10), [], seed=0, val_frac=0.1, test_frac=0.3,
                       split_by="clip")  # type: ignore[arg-type]  # fmt: skip
    assert (len(other.train), len(other.val), len(other.test)) == (18, 3, 9)


@pytest.mark.parametrize("model", ["points", "if"])
def test_a_run_reads_its_force_over_its_own_window(tiny: Tiny, tmp_path: Path, model: str) -> None:
    """examples_for (what training and a loaded run read) takes the config's force window."""
    keys = [c.key for c in load_dataset(tiny.data).clips[:2]]
    tracked = load_examples(tiny.data, tiny.tracks, keys, force_window="tracked").force
    phase = load_examples(tiny.data, tiny.tracks, keys, force_window="phase").force
    assert not np.allclose(tracked, phase)
    for window, want in (("tracked", tracked), ("phase", phase)):
        cfg = replace(_cfg(tiny, model=model, force_window=window), input_shape=[3, T, R, N])
        got = examples_for(cfg, keys, tmp_path / "cache").force
        np.testing.assert_allclose(got, want)


class _Recorder(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.zeros(1))
        self.seen: list[int] = []

    def forward(self, x: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        self.seen += [int(v) for v in x[:, 0]]
        return x * 0 + self.w


def _order(seed: int, epoch: int, n: int = 16) -> list[int]:
    net = _Recorder()
    x = torch.arange(n, dtype=torch.float32)[:, None]
    cfg = TrainConfig(batch_size=4, seed=seed)
    _train_epoch(cfg, net, torch.optim.SGD(net.parameters(), lr=0.0), (x, x), x[:, 0], epoch)
    return net.seen


def test_the_batch_order_of_an_epoch_is_a_permutation_seeded_by_seed_plus_epoch() -> None:
    """train.py: the batch order of epoch e is a permutation of every clip, a function of the
    seed and the epoch alone (another each epoch, another for another seed), so a resume
    continues bit for bit. (How the sampler draws it is torch's.)"""
    for seed, epoch in ((0, 0), (0, 1), (3, 0), (3, 2)):
        order = _order(seed, epoch)
        assert sorted(order) == list(range(16)) and order == _order(seed, epoch), (seed, epoch)
    assert _order(0, 0) != _order(0, 1) and _order(0, 0) != _order(5, 0)
    assert _order(0, 0) != list(range(16))  # (shuffled)


def test_best_pt_holds_the_best_epoch_and_load_run_reads_it(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Validation losses 1.0, 0.5, 0.9, 0.8 with patience 2: epoch 2 is the best, the run
    stops after epoch 4; best.pt holds epoch 2's weights (not the last epoch's), and a loaded
    run's model is best.pt's."""
    _scripted_val(monkeypatch, [1.0, 0.5, 0.9, 0.8])
    out = train_run(_cfg(tiny, epochs=10, patience=2), tmp_path / "run")
    monkeypatch.undo()
    hist = json.loads((out / "history.json").read_text())
    assert (hist["best_epoch"], len(hist["epochs"]), hist["stopped_early"]) == (2, 4, True)
    best, last = _state(out / "checkpoints/best.pt"), _state(out / "checkpoints/last.pt")
    assert (best["state"]["epoch"], last["state"]["epoch"]) == (2, 4)
    assert any(not torch.equal(best["model"][k], last["model"][k]) for k in best["model"])
    loaded = load_run(out).model.state_dict()
    assert all(torch.equal(loaded[k], best["model"][k]) for k in loaded)


def test_a_resume_keeps_the_best_epoch_and_its_patience(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The best validation loss and the epochs since it go on across --resume: a run stopped
    after epoch 3 (best 2) and resumed ends as the unbroken run does."""
    losses = [1.0, 0.5, 0.9, 0.8, 0.7]
    _scripted_val(monkeypatch, losses)
    full = train_run(_cfg(tiny, epochs=10, patience=3), tmp_path / "full")
    _scripted_val(monkeypatch, losses[:3])
    half = train_run(_cfg(tiny, epochs=3, patience=3), tmp_path / "half")
    _scripted_val(monkeypatch, losses[3:])
    train_run(_cfg(tiny, epochs=10, patience=3), half, resume=True)
    monkeypatch.undo()
    a, b = (json.loads((d / "history.json").read_text()) for d in (full, half))
    assert (a["best_epoch"], len(a["epochs"])) == (2, 5)
    assert (b["best_epoch"], b["best_val_loss"], len(b["epochs"])) == (2, 0.5, 5)
    assert _state(half / "checkpoints/best.pt")["state"]["epoch"] == 2


def test_a_checkpoint_of_another_force_scale_is_refused(tiny: Tiny, tmp_path: Path) -> None:
    """force_norm changes what the outputs mean: a run whose config.json now says another
    scale than its checkpoint was made with is not loaded under it."""
    out = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    cfg = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**cfg, "force_norm": "dataset"}))
    with pytest.raises(GmvhError, match=r"another config: force_norm='clip'"):
        load_run(out)


class _Runs:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (os.mkdir, (str(self.marker),))


def test_a_checkpoint_is_loaded_weights_only(tiny: Tiny, tmp_path: Path) -> None:
    """A checkpoint holding a pickled object (code run on load) is refused, and nothing of it
    runs."""
    out = train_run(_cfg(tiny, epochs=1), tmp_path / "run")
    best = out / "checkpoints" / "best.pt"
    marker = tmp_path / "ran"
    torch.save({**_state(best), "extra": _Runs(marker)}, best)
    with pytest.raises(GmvhError, match="unreadable checkpoint"):
        load_run(out)
    assert not marker.exists()


def test_a_checkpoint_is_replaced_whole_or_not_at_all(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """save_checkpoint writes a temporary file and renames it: a stop before the rename
    leaves the old checkpoint as it was (and no temporary file)."""
    cfg = TrainConfig(input_shape=[3, T, R, N], channels=4)
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters())
    path = tmp_path / "checkpoints" / "last.pt"
    save_checkpoint(path, model, opt, TrainState(epoch=1), cfg, ForceNorm("clip"), [])
    before = path.read_bytes()

    def stopped(*_: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", stopped)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, model, opt, TrainState(epoch=2), cfg, ForceNorm("clip"), [])
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]


def test_a_stop_while_best_pt_is_written_resumes_that_epoch(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """last.pt is an epoch's commit point, written after best.pt: a stop while epoch 3 (the
    best) writes best.pt resumes epoch 3, whose best.pt then holds it."""
    real = train_mod.save_checkpoint

    def stop_at_best_of_epoch_3(path: Path, model, opt, st, *rest) -> None:  # type: ignore[no-untyped-def]
        if path.name == "best.pt" and st.epoch == 3:
            raise KeyboardInterrupt
        real(path, model, opt, st, *rest)

    _scripted_val(monkeypatch, [1.0, 0.9, 0.8])
    monkeypatch.setattr(train_mod, "save_checkpoint", stop_at_best_of_epoch_3)
    with pytest.raises(KeyboardInterrupt):
        train_run(_cfg(tiny, epochs=3, patience=10), tmp_path / "run")
    monkeypatch.undo()
    _scripted_val(monkeypatch, [0.8])
    train_run(_cfg(tiny, epochs=3, patience=10), tmp_path / "run", resume=True)
    monkeypatch.undo()
    assert json.loads((tmp_path / "run" / "history.json").read_text())["best_epoch"] == 3
    assert _state(tmp_path / "run" / "checkpoints/best.pt")["state"]["epoch"] == 3


def test_the_validation_loss_is_the_mean_over_every_clip() -> None:
    """evaluate_loss weights each batch by its clips: 5 clips in batches of 2 are the mean of
    the 5 squared errors, not of 6."""

    class Zero(nn.Module):
        def forward(self, x: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
            return torch.zeros_like(x)

    y = torch.tensor([[1.0], [2.0], [3.0], [4.0], [5.0]])
    cfg = TrainConfig()
    loss = train_mod.evaluate_loss(cfg, Zero(), torch.zeros(5, 1), y, torch.zeros(5), batch=2)
    assert loss == pytest.approx(float((y**2).mean()))


def test_each_part_of_the_split_is_trained_and_validated_on_its_own_clips(
    tiny: Tiny, tmp_path: Path
) -> None:
    """load_split_examples reads every part's tracks in one go and slices them: each part
    holds its own clips (validation never scores training clips)."""
    from gmvh_core.learn.train import load_split_examples

    split = make_split(load_dataset(tiny.data), ["litter"], seed=0, split_by="clip")
    cfg = replace(_cfg(tiny, force_window="phase"), input_shape=[3, T, R, N])
    parts = load_split_examples(cfg, split, tmp_path / "cache")
    assert set(parts) == {"train", "val", "test", "unseen"}
    for name, ex in parts.items():
        keys = getattr(split, name)
        assert ex.keys == keys and ex.materials == [k.split("/")[0] for k in keys], name
        alone = examples_for(cfg, keys, tmp_path / "cache")
        np.testing.assert_array_equal(ex.x, alone.x)
        np.testing.assert_array_equal(ex.force, alone.force)


def test_tracks_of_other_clips_differ_in_what_they_record_of_each_clip_not_in_settings() -> None:
    """check_tracked_alike compares tracking settings, not a clip's own record (its key,
    inputs, measured drift): the demo's external data set, other clips tracked alike, was
    refused as "tracked with other settings (clip, drift_px_per_step, inputs, meta_inputs)"."""
    from gmvh_core.learn.inputs import settings_diff

    ours = {"backend": "lk", "grid_rows": 11, "clip": "a/c000", "drift_px_per_step": 1.5,
            "inputs": "x", "meta_inputs": "y", "entry_edge": "right",
            "cotracker_device": "cpu"}  # fmt: skip
    theirs = {**ours, "clip": "b/c003", "drift_px_per_step": 2.5, "inputs": "z",
              "meta_inputs": "w", "entry_edge": "left", "cotracker_device": "cuda"}  # fmt: skip
    assert settings_diff(ours, theirs) == []
    assert settings_diff(ours, {**theirs, "backend": "truth", "grid_rows": 9}) == [
        "backend", "grid_rows"]  # fmt: skip
