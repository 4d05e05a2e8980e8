"""A run folder's files edited by hand: one line naming the file and the field, never a
traceback where the value is first used (found by a review of the learning commands)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import Tiny, build_tiny

from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import make_config
from gmvh_core.learn.inputs import read_inputs
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import train_run
from gmvh_core.recording import load_dataset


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
        # (every clip was then flagged "view unlike training", told to pass --entry-edge diagonal)
        (lambda d: d["view"].update(entry_edge="diagonal"), "entry_edge .one of right, left, top"),
        (
            lambda d: d["view"].update(roi_px=[5000, 5000, 100, 100]),
            "roi_px [x, y, w, h] inside it",
        ),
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
        # (-1e9 went into metrics.json as -16666666.67 minutes)
        ('{"train_seconds": -1e9}', r"train_seconds is negative \(-1e\+09; a hand edit\?\)"),
        ('{"best_val_loss": NaN}', "best_val_loss is NaN"),
        (
            '{"epochs": [{"epoch": 1, "train_loss": 0.5}, {"epoch": 2, "train_loss": "x"}]}',
            "epoch 2 of epochs is not a record of numbers",
        ),
        ('{"epochs": [3]}', "epoch 1 of epochs is not a record of numbers"),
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
    # a run sent without its checkpoints: it said to train again, as if stopped short
    shutil.rmtree(out / "checkpoints")
    with pytest.raises(GmvhError, match="not there, though the run trained 1 epochs "
                       r"\(history.json\): its checkpoints were removed or not sent"):  # fmt: skip
        load_run(out)


def test_a_run_sent_alone_names_the_files_it_lacks(run: Path, tiny: Tiny, tmp_path: Path) -> None:
    """Without its data set, a run missing track_basis.npz said only that the data set folder
    was not found; one missing inputs.json, that there were no training tracks."""
    from gmvh_core.analysis.embed import BASIS_NAME, load_track_basis
    from gmvh_core.analysis.estimate import track_config_of

    out = _copy(run, tmp_path)
    gone = {"data": str(tmp_path / "gone"), "tracks": str(tmp_path / "gone_tracks")}
    _edit(out / "config.json", lambda d: d.update(gone))
    sent = load_run(out)
    with pytest.raises(GmvhError, match=f"{BASIS_NAME}: not there, nor the run's data set"):
        load_track_basis(sent)
    (out / "inputs.json").unlink()
    with pytest.raises(GmvhError, match="and the run has no inputs.json .send it with the run."):
        track_config_of(sent.cfg, sent.split.train, out)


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
    with caplog.at_level("WARNING"):  # (a notebook's load_run says it too, not only commands)
        note = load_run(out).unfinished()
    assert note is not None and "has not finished (1 of 1 epochs" in note and "--resume" in note
    assert caplog.text.count(f"{out}: its training has not finished") == 1
    caplog.clear()
    with caplog.at_level("WARNING"):
        path = evaluate_run(out, baselines=False, figures=False, both_norms=False)
    metrics = json.loads(path.read_text())
    assert metrics["training_finished"] is False and metrics["training_note"] == note
    assert caplog.text.count(f"{out}: its training has not finished") == 1
    from gmvh_core.learn.report import report_markdown  # (it read as a finished run's)

    assert f"**Not a finished run:** {note}." in report_markdown(metrics)
    metrics["training_finished"] = True
    assert "Not a finished run" not in report_markdown(metrics)


def test_a_run_refuses_other_recordings_under_its_clip_names(tmp_path: Path) -> None:
    """A copied run read whatever data set lay at its recorded path (a colleague's, another
    seed's) as its own, and a resume took another seed's data set of the same clip names."""
    from gmvh_core.learn.clips import CLIPS_NAME
    from gmvh_core.learn.run import check_data_there

    own, other = build_tiny(tmp_path / "own"), build_tiny(tmp_path / "other", seed=1)

    def cfg(data: Path, epochs: int) -> object:
        return make_config("tiny", data=str(data), tracks=str(own.tracks), unseen=["litter"],
                           batch_size=4, epochs=epochs)  # fmt: skip

    run = train_run(cfg(own.data, 1), tmp_path / "run")  # type: ignore[arg-type]
    clips = json.loads((run / CLIPS_NAME).read_text())["clips"]
    assert len(clips) == 24 and all(len(v) == 16 for v in clips.values())
    check_data_there(load_run(run))
    moved = tmp_path / "moved"
    shutil.move(own.data, moved)
    shutil.copytree(other.data, own.data)  # (another data set at the run's recorded path)
    with pytest.raises(GmvhError, match="24 of the 24 clips this run was trained on are other "
                       r"recordings here \(e.g. "):  # fmt: skip
        check_data_there(load_run(run))
    with pytest.raises(GmvhError, match="are other recordings here"):
        train_run(cfg(own.data, 2), run, resume=True)  # type: ignore[arg-type]
    # a run sent without its track basis fitted one from the other clips, and kept it
    from gmvh_core.analysis.embed import BASIS_NAME, load_track_basis

    sent = tmp_path / "sent"
    shutil.copytree(run, sent)
    (sent / BASIS_NAME).unlink(missing_ok=True)
    with pytest.raises(GmvhError, match="are other recordings here"):
        load_track_basis(load_run(sent))
    assert not (sent / BASIS_NAME).exists()
    # its own data set, moved, while the other one lies at its old path: taken (it was
    # "resume with another config (data)")
    train_run(cfg(moved, 2), run, resume=True)  # type: ignore[arg-type]
    check_data_there(load_run(run))
    assert json.loads((run / "config.json").read_text())["data"] == str(moved)
    with pytest.raises(GmvhError, match=r"resume with another config \(data\)"):
        train_run(cfg(other.data, 2), run, resume=True)  # type: ignore[arg-type]
    # a BOM an editor puts before a meta.json is the same recording
    from gmvh_core.recording import clip_identity

    meta = moved / "millet" / "c00" / "meta.json"
    before = clip_identity(meta.parent)
    meta.write_bytes(b"\xef\xbb\xbf" + meta.read_bytes())
    assert clip_identity(meta.parent) == before
    check_data_there(load_run(run))


def test_a_split_naming_clips_the_data_set_lacks_is_named(run: Path, tmp_path: Path) -> None:
    """A split.json naming sand/c999 was "DATA: no clip 'sand/c999' in this data set", as if
    the data set were at fault."""
    from gmvh_core.learn.run import check_data_there

    out = _copy(run, tmp_path)
    _edit(out / "split.json", lambda d: d["test"].append("sand/c999"))
    with pytest.raises(GmvhError, match=r"names 1 clip\(s\) the data set .* does not hold "
                       r"\(e.g. sand/c999\): clips removed since the training, or split.json "
                       "edited") as err:  # fmt: skip
        check_data_there(load_run(out))
    assert err.value.where == str(out / "split.json")


def test_another_data_set_at_the_runs_path_is_named_before_its_missing_clips(
    run: Path, tmp_path: Path
) -> None:
    """A data set of other recordings that also lacks a clip of the run's split: named as not
    the run's data set (with the way on), not as a split.json that names clips it lacks."""
    from gmvh_core.learn.run import check_data_there

    out = _copy(run, tmp_path)
    other = build_tiny(tmp_path / "other", seed=1)  # (the same clip names, other recordings)
    test = json.loads((out / "split.json").read_text())["test"][0]
    shutil.rmtree(other.data / test)
    _edit(out / "config.json", lambda d: d.update(data=str(other.data), tracks=str(other.tracks)))
    with pytest.raises(GmvhError, match="clips this run was trained on are other recordings here"):
        check_data_there(load_run(out))


def test_a_batch_of_no_clip_or_of_values_not_finite(run: Path) -> None:
    """encode and predict of 0 clips were numpy's "need at least one array to concatenate";
    one NaN in a clip's input made its whole latent and force curve NaN, without a word (QA
    sweep of the Python API)."""
    loaded = load_run(run)
    shape = tuple(loaded.cfg.input_shape)
    empty = np.zeros((0, *shape), np.float32)
    assert loaded.encode(empty).shape == (0, loaded.cfg.latent_dim)
    assert loaded.predict(empty).shape == (0, loaded.cfg.force_samples)
    x = np.zeros((3, *shape), np.float32)
    x[1, 0, 0, 0, 0] = np.nan
    x[2, 1, 0, 0, 0] = np.inf
    for call in (loaded.encode, loaded.predict):
        with pytest.raises(GmvhError, match=r"input of 2 of 3 clip\(s\) holds NaN or infinite"):
            call(x)


def test_a_scripts_training_numbers_and_force_window_are_checked(tiny: Tiny) -> None:
    """make_config took force_samples 0 (train_run then failed in numpy), and target_force
    read any window but "phase" as "tracked", a NaN or reversed frame index as a NaN or
    reversed curve, and no clip folder (QA sweep of the Python API)."""
    from gmvh_core.learn.config import make_config
    from gmvh_core.learn.data import target_force

    for key, value in (("force_samples", 0), ("frames", 0), ("image_width", 2), ("threads", -7),
                       ("max_clips_per_material", -1), ("n_classes", -2)):  # fmt: skip
        with pytest.raises(GmvhError, match=f"{key} must be >= "):
            make_config("tiny", **{key: value})
    clip = load_dataset(tiny.data).clips[0]
    np.testing.assert_array_equal(target_force(clip.path, 5, "phase"), target_force(clip, 5))
    with pytest.raises(GmvhError, match="force window must be one of tracked, phase, not 'Phase'"):
        target_force(clip, 5, "Phase")
    for frames in (np.array([6.0, np.nan]), np.array([29, 6])):
        with pytest.raises(GmvhError, match="tracked frames must rise from the first to the last"):
            target_force(clip, 5, "tracked", frames)


def test_a_checkpoint_copied_from_another_run_is_refused(
    run: Path, tiny: Tiny, tmp_path: Path
) -> None:
    """The weights of another run of the same architecture (another seed, another unseen
    material) put in a run's checkpoints/ were scored on this run's split, whose test clips
    they may have trained on: refused, naming the file and what differs. A moved run (its
    config.json naming the data set's new path) still loads."""
    other = train_run(
        make_config(
            "tiny",
            data=str(tiny.data),
            tracks=str(tiny.tracks),
            unseen=["sand"],
            batch_size=4,
            epochs=1,
            seed=7,
        ),
        tmp_path / "other",
    )
    out = _copy(run, tmp_path / "copy")
    shutil.copy(other / "checkpoints" / "best.pt", out / "checkpoints" / "best.pt")
    with pytest.raises(GmvhError, match=r"best\.pt: a checkpoint of another run \(.*seed=7"):
        load_run(out)
    assert load_run(out, "last").cfg.seed == load_run(run).cfg.seed  # (its own, untouched)
    moved_data = tmp_path / "moved_data"
    shutil.copytree(tiny.data, moved_data)
    _edit(out / "config.json", lambda d: d.update(data=str(moved_data)))
    shutil.copy(run / "checkpoints" / "best.pt", out / "checkpoints" / "best.pt")
    assert load_run(out).cfg.data == str(moved_data)
