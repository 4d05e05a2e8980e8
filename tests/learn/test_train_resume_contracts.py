"""Contracts of checkpoint reading, resume, the data-parallel entry point and the phase rule
that a mutation test found unchecked: a missing or foreign checkpoint named as such, the loop
state's counts and flags, an older checkpoint's missing fields, the unseen set's order, a
diverged run resumed with more epochs, one process's provenance, WORLD_SIZE=1, --rerun-save
under torchrun, the anti-aliasing of a 2x denser force, a fall just before the end of a
record, and a stop's end read from its own tail."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import N, R, T, Tiny
from conftest import tiny_config as _cfg

from gmvh_core.errors import GmvhError
from gmvh_core.ingest import detect_phase, resample_force
from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.model import build_model
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.learn.train import (
    TrainState,
    config_diff,
    distributed_setup,
    read_checkpoint,
    read_resumable,
    save_checkpoint,
    train_run,
    world_note,
)
from gmvh_core.recording import Force


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    """A checkpoint as save_checkpoint writes it (no training), and its loaded contents."""
    cfg = TrainConfig(input_shape=[3, T, R, N], channels=4)
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters())
    path = tmp_path / "last.pt"
    st = TrainState(epoch=2, best_val=0.5, best_epoch=1, bad_epochs=1)
    save_checkpoint(path, model, opt, st, cfg, ForceNorm("clip"), ["millet", "sand"])
    return path, torch.load(path, map_location="cpu", weights_only=True)


def test_a_missing_checkpoint_is_named_not_found(tmp_path: Path) -> None:
    """A checkpoint path with no file says "checkpoint not found", naming the path."""
    path = tmp_path / "checkpoints" / "last.pt"
    with pytest.raises(GmvhError, match="checkpoint not found") as err:
        read_checkpoint(path)
    assert err.value.where == str(path)


def test_a_checkpoint_of_another_kind_of_object_is_one_error(tmp_path: Path) -> None:
    """A .pt holding a list, not a dict, is "not a gmvh checkpoint", naming what it holds."""
    path = tmp_path / "best.pt"
    torch.save([1, 2, 3], path)
    with pytest.raises(GmvhError, match=r"not a gmvh checkpoint \(holds a list\)") as err:
        read_checkpoint(path)
    assert err.value.where == str(path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"epoch": -1}, "its state's epochs are not counts"),
        ({"bad_epochs": -2}, "its state's epochs are not counts"),
        ({"epoch": True}, "its state's epochs are not counts"),
        ({"diverged": False}, "its state's epochs are not counts"),
        ({"finished": "yes"}, "its state's finished is not true or false"),
        ({"finished": 1}, "its state's finished is not true or false"),
        ({"best_val": True}, "its state's best_val is not a number"),
    ],
)
def test_the_loop_state_holds_counts_and_flags(
    saved: tuple[Path, dict[str, Any]], change: dict[str, Any], message: str
) -> None:
    """Epoch counts are non-negative integers (not bools), finished a bool, best_val a number."""
    path, good = saved
    torch.save({**good, "state": {**good["state"], **change}}, path)
    with pytest.raises(GmvhError, match=rf"not a gmvh checkpoint \({message}\)"):
        read_checkpoint(path)


def test_a_state_without_its_epoch_is_refused(saved: tuple[Path, dict[str, Any]]) -> None:
    """A loop state of known fields but no epoch is not a checkpoint's (it says what it holds)."""
    path, good = saved
    state = {k: v for k, v in good["state"].items() if k != "epoch"}
    torch.save({**good, "state": state}, path)
    with pytest.raises(GmvhError, match=r"its state holds \['bad_epochs', 'best_epoch'"):
        read_checkpoint(path)


def test_an_older_checkpoint_without_the_newer_state_fields_is_read(
    saved: tuple[Path, dict[str, Any]],
) -> None:
    """A checkpoint from before `diverged` and `finished` were saved is still resumable."""
    path, good = saved
    state = {k: v for k, v in good["state"].items() if k not in ("diverged", "finished")}
    torch.save({**good, "state": state}, path)
    blob = read_resumable(path, TrainConfig(input_shape=[3, T, R, N], channels=4))
    assert blob["state"] == {"epoch": 2, "best_val": 0.5, "best_epoch": 1, "bad_epochs": 1}


def test_a_checkpoint_without_its_history_is_not_resumed(
    saved: tuple[Path, dict[str, Any]],
) -> None:
    """A resume needs the epoch history too: its absence is named, not a KeyError."""
    path, good = saved
    torch.save({k: v for k, v in good.items() if k != "history"}, path)
    cfg = TrainConfig(input_shape=[3, T, R, N], channels=4)
    with pytest.raises(GmvhError, match=r"not a checkpoint to resume from \(no history\)$"):
        read_resumable(path, cfg)
    read_checkpoint(path, cfg)  # (loading its weights needs no history)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"history": [{"epoch": 1}, 3]}, "its history holds other things than epochs"),
        ({"model": {0: torch.zeros(2)}}, "its model holds other things than named tensors"),
    ],
)
def test_a_history_or_weights_of_other_things_are_refused(
    saved: tuple[Path, dict[str, Any]], change: dict[str, Any], message: str
) -> None:
    """Each epoch of the history is a dict; the weights are tensors under string names."""
    path, good = saved
    torch.save({**good, **change}, path)
    with pytest.raises(GmvhError, match=rf"not a gmvh checkpoint \({message}\)"):
        read_checkpoint(path)


def test_an_empty_checkpoint_is_no_checkpoint_not_another_config(tmp_path: Path) -> None:
    """`torch.save({})` was "made with another config: model=None (config says 'points'),
    ..." for every field."""
    path = tmp_path / "best.pt"
    torch.save({}, path)
    cfg = TrainConfig(input_shape=[3, T, R, N], channels=4)
    with pytest.raises(GmvhError, match=r"not a gmvh checkpoint \(no model weights, no arch\)$"):
        read_checkpoint(path, cfg)


def test_the_order_of_the_unseen_materials_is_no_config_difference() -> None:
    """unseen is a set: the same materials in another order do not refuse a resume."""
    old = TrainConfig(unseen=["litter", "sand"])
    assert config_diff(old, TrainConfig(unseen=["sand", "litter"])) == []
    assert config_diff(old, TrainConfig(unseen=["sand"])) == ["unseen"]
    # a run made before --unseen X twice was recorded once resumes with X given once
    assert config_diff(TrainConfig(unseen=["sand", "sand"]), TrainConfig(unseen=["sand"])) == []


def test_a_diverged_run_resumed_with_more_epochs_rewrites_nothing(
    tiny: Tiny, tmp_path: Path
) -> None:
    """A diverged run stays finished under more epochs: its config.json keeps the epochs it
    trained to and provenance.json records no resume (nothing was trained)."""
    out = train_run(_cfg(tiny, epochs=2, patience=10), tmp_path / "run")
    last = out / "checkpoints" / "last.pt"
    blob = torch.load(last, weights_only=True)
    blob["state"] = {**blob["state"], "finished": True, "diverged": 3}
    torch.save(blob, last)
    config, prov = (out / "config.json").read_bytes(), (out / "provenance.json").read_bytes()
    before = last.read_bytes()
    train_run(_cfg(tiny, epochs=8, patience=10), out, resume=True)
    assert last.read_bytes() == before
    assert json.loads((out / "config.json").read_bytes())["epochs"] == 2
    assert (out / "config.json").read_bytes() == config
    assert (out / "provenance.json").read_bytes() == prov


def test_one_process_records_its_threads_and_no_data_parallel(tiny: Tiny, tmp_path: Path) -> None:
    """A run of one process records its torch threads and no `ddp` entry in provenance.json."""
    assert world_note() == {"torch_threads": torch.get_num_threads()}
    out = train_run(_cfg(tiny, epochs=1, threads=1), tmp_path / "run")
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["torch_threads"] == 1 and "ddp" not in prov


def test_world_size_one_joins_no_process_group(monkeypatch: pytest.MonkeyPatch) -> None:
    """WORLD_SIZE=1 (torchrun with one process) is one process: no process group is made."""
    monkeypatch.setenv("WORLD_SIZE", "1")
    for name in ("RANK", "MASTER_ADDR", "MASTER_PORT", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    assert distributed_setup() is False
    assert not torch.distributed.is_initialized()


def test_ddp_refuses_rerun_save(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--rerun-save, like --rerun, is refused under torchrun in one line, before any folder."""
    from gmvh_core.learn.ddp import main

    argv = ["--data", str(tiny.data), "--tracks", str(tiny.tracks), "--preset", "tiny",
            "--out", str(tmp_path / "run"), "--rerun-save", str(tmp_path / "x.rrd")]  # fmt: skip
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == (
        "gmvh: error: --rerun / --rerun-save stream from `gmvh train`; under torchrun they "
        "are not supported"
    )
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("rank", "said"), [("0", True), ("1", False)])
def test_rank_0_speaks_for_the_ranks(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, rank: str, said: bool
) -> None:
    """Under torchrun rank 0 logs gmvh's info lines, another rank only its errors; the
    process's own SIGTERM handler comes back after."""
    import logging
    import signal

    import gmvh_core.learn.ddp as ddp

    def says(args: object) -> int:
        logging.getLogger("gmvh_core.learn.train").info("epoch line")
        return 0

    def own(signum: int, frame: object) -> None:
        raise AssertionError("not called")

    monkeypatch.setattr(ddp, "train", says)
    monkeypatch.setenv("RANK", rank)
    before = signal.signal(signal.SIGTERM, own)
    try:
        with caplog.at_level(logging.INFO):
            assert ddp.main(["--data", "d", "--tracks", "t", "--out", "r"]) == 0
        assert signal.getsignal(signal.SIGTERM) is own
    finally:
        signal.signal(signal.SIGTERM, before)
    assert ("epoch line" in caplog.text) is said


def _force(t: np.ndarray, f: np.ndarray) -> Force:
    return Force(t_s=t, fx_n=f, fy_n=np.zeros_like(f))


def test_a_force_twice_as_dense_as_the_grid_is_averaged() -> None:
    """200 Hz samples on a 100 Hz grid are averaged in pairs: +-1 alternation averages out."""
    t = np.arange(0, 2, 0.005)
    f = 2.0 + np.where(np.arange(len(t)) % 2 == 0, 1.0, -1.0)
    out = resample_force(_force(t, f), np.arange(0.5, 1.5, 0.01))
    np.testing.assert_allclose(out.fx_n, 2.0, atol=1e-9)


def test_a_fall_shorter_than_the_least_tail_is_no_stop() -> None:
    """A fall 0.1 s before the end of the record (under min_tail_s, 0.2 s): the phase runs to
    the end of the record."""
    t = np.arange(0, 6, 0.01)
    f = np.clip((t - 0.5) / 0.3, 0, 1) * np.clip((5.9 - t) / 0.05, 0, 1) * 3.0 + 0.2
    _, end = detect_phase(_force(t, f), "f.csv")
    assert end == pytest.approx(t[-1])


def test_a_stop_ends_at_80_percent_up_from_its_own_tail() -> None:
    """Baseline 0 N, drag 4 N, a linear 1 s fall from t = 5 s to a 1.5 N tail: the phase ends
    where the force is last 1.5 + 0.8 x 2.5 = 3.5 N, 0.2 s into the fall."""
    t = np.arange(0, 8, 0.01)
    f = np.clip((t - 1.0) / 0.4, 0, 1) * 4.0 - np.clip((t - 5.0) / 1.0, 0, 1) * 2.5
    start, end = detect_phase(_force(t, f), "f.csv")
    assert start == pytest.approx(1.4, abs=0.05)
    assert end == pytest.approx(5.2, abs=0.03)
