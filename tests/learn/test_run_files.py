"""A run folder's files edited by hand: one line naming the file and the field, never a
traceback where the value is first used (found by a review of the learning commands)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from conftest import Tiny

from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import make_config
from gmvh_core.learn.inputs import read_inputs
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import train_run


@pytest.fixture(scope="module")
def run(tiny: Tiny, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), unseen=["litter"],
                      batch_size=4, epochs=1)  # fmt: skip
    return train_run(cfg, tmp_path_factory.mktemp("run") / "run")


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(run, out)
    return out


def _edit(path: Path, change) -> None:
    d = json.loads(path.read_text())
    change(d)
    path.write_text(json.dumps(d))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["view"].update(frame=[640]), "view must hold frame [width, height]"),
        (lambda d: d["view"].update(roi_px="abc"), "view must hold frame"),
        (lambda d: d["view"].update(fps="x"), "view must hold frame"),
        (lambda d: d["track_config"].update(steps="x"), "track_config.steps is not a int"),
        (lambda d: d.update(frame_stride=0), "frame_stride must be a whole number of frames"),
    ],
)
def test_a_hand_edited_inputs_record(run: Path, tmp_path: Path, change, message: str) -> None:
    out = _copy(run, tmp_path)
    assert read_inputs(out) is not None  # (as trained: it reads)
    _edit(out / "inputs.json", change)
    with pytest.raises(GmvhError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
        read_inputs(out)
    assert str(err.value.where).endswith("inputs.json")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[]", r"not a run's history \(not a JSON object\)"),
        ('{"train_seconds": "x"}', "train_seconds is not a float"),
        ('{"epochs": 3}', "epochs is not a list"),
        ('{"best_val_loss": "low"}', "best_val_loss is not a number"),
    ],
)
def test_a_hand_edited_history(run: Path, tmp_path: Path, text: str, message: str) -> None:
    out = _copy(run, tmp_path)
    (out / "history.json").write_text(text)
    with pytest.raises(GmvhError, match=message):
        load_run(out)


def test_a_split_and_checkpoints_edited_by_hand(
    run: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    out = _copy(run, tmp_path)
    _edit(out / "split.json", lambda d: d.update(split_by="banana"))
    with pytest.raises(GmvhError, match="split_by must be 'bed', 'clip' or 'mixed', not 'banana'"):
        load_run(out)
    _edit(out / "split.json", lambda d: d.update(split_by="mixed"))  # (made so: it reads)
    assert load_run(out).split.split_by == "mixed"
    shutil.copyfile(run / "split.json", out / "split.json")
    (out / "checkpoints" / "best.pt").unlink()  # silently scored last.pt before
    with caplog.at_level("WARNING"):
        assert load_run(out).path == out
    assert "best.pt: not there; read checkpoints/last.pt instead" in caplog.text
    blob = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    name = next(iter(blob["model"]))
    blob["model"][name] = torch.zeros(3, 3, 3)
    torch.save(blob, out / "checkpoints" / "last.pt")
    with pytest.raises(GmvhError, match=rf"weights do not fit the model \(.*{name}"):
        load_run(out)  # (it named the model only: "Error(s) in loading state_dict for ...:")


def test_loading_a_run_from_a_script(run: Path, tiny: Tiny) -> None:
    """Loading a run leaves torch's global random state as it was (a notebook's own draws
    go on the same), and a script's Path and one unseen name are taken as the CLI's."""
    torch.manual_seed(5)
    expected = torch.rand(4)
    torch.manual_seed(5)
    load_run(run)
    assert torch.equal(torch.rand(4), expected)
    cfg = make_config("tiny", data=tiny.data, tracks=tiny.tracks, unseen="litter")
    assert cfg.data == str(tiny.data) and cfg.tracks == str(tiny.tracks)
    assert cfg.unseen == ["litter"]


def test_a_run_stopped_short_is_said_so_where_it_is_scored(
    run: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from gmvh_core.learn.evaluate import evaluate_run

    assert load_run(run).unfinished() is None
    out = _copy(run, tmp_path)
    _edit(out / "history.json", lambda d: d.update(finished=False))  # (a full disk, Ctrl-C)
    note = load_run(out).unfinished()
    assert note is not None and "has not finished (1 of 1 epochs" in note and "--resume" in note
    with caplog.at_level("WARNING"):
        path = evaluate_run(out, baselines=False, figures=False, both_norms=False)
    assert json.loads(path.read_text())["training_finished"] is False
    assert f"{out}: its training has not finished" in caplog.text
