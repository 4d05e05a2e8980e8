"""Live training stream: losses and latents of every epoch on an `epoch` timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from wb_helpers import read_rrd

from gmvh_core.learn.train import EpochInfo
from workbench import log as L
from workbench.live import TrainingStreamer


def test_streamer_writes_every_epoch(tmp_path: Path) -> None:
    out = tmp_path / "train.rrd"
    classes = {"millet": ("small", "medium"), "sand": ("small", "heavy")}
    streamer = TrainingStreamer(save=out, classes=classes, unseen={"sand"})
    rng = np.random.default_rng(0)
    keys = ["millet/a", "millet/b", "sand/a"]
    for epoch in range(1, 4):
        streamer(
            EpochInfo(
                epoch,
                1.0 / epoch,
                1.2 / epoch,
                rng.normal(size=(3, 4)).astype(np.float32),
                keys,
                ["millet", "millet", "sand"],
            )
        )
    streamer(EpochInfo(4, 0.2, float("nan"), np.zeros((0, 4), np.float32), [], []))
    streamer.close()
    ents = read_rrd(out)
    assert ents[f"{L.LOSS}/train"].instances["Scalars:scalars"] == 4
    assert ents[f"{L.LOSS}/val"].instances["Scalars:scalars"] == 3  # NaN val is not drawn
    assert L.EPOCH in ents[f"{L.LOSS}/train"].timelines
    assert ents[L.LATENT_CLIPS].rows == 3 and L.EPOCH in ents[L.LATENT_CLIPS].timelines
    assert ents[L.LATENT_CLIPS].instances["Points2D:positions"] == 9
    assert ents[L.LATENT_UNSEEN].instances["Boxes2D:half_sizes"] == 3  # one unseen clip x 3
    assert ents[L.LATENT_3D].instances["Points3D:positions"] == 9
    assert streamer.epochs == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.rrd"]  # the partial renamed


def test_rerun_save_replaces_a_recording_only_with_a_whole_stream(tmp_path: Path) -> None:
    import pytest

    from gmvh_core.errors import GmvhError

    out = tmp_path / "train.rrd"
    out.write_bytes(b"RRF2 an earlier recording")
    streamer = TrainingStreamer(save=out)  # a training that fails before its first epoch
    assert out.read_bytes() == b"RRF2 an earlier recording"  # while it streams, the old one stays
    streamer.close()
    assert out.read_bytes() == b"RRF2 an earlier recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.rrd"]
    streamer = TrainingStreamer(save=out)
    streamer(EpochInfo(1, 0.5, 0.6, np.ones((2, 4), np.float32), ["a/1", "b/1"], ["a", "b"]))
    assert out.read_bytes() == b"RRF2 an earlier recording"
    streamer.close()
    assert read_rrd(out)[f"{L.LOSS}/train"].instances["Scalars:scalars"] == 1
    (tmp_path / "a_folder.rrd").mkdir()
    (tmp_path / "notes.rrd").write_text("keep me")  # (a user's file, named so)
    for bad, message in ((tmp_path / "config.json", "give a FILE.rrd"),
                         (tmp_path / "a_folder.rrd", "is a folder"),
                         (tmp_path / "notes.rrd", "exists and is not a Rerun recording: give a "
                          "new file for --rerun-save")):  # fmt: skip
        with pytest.raises(GmvhError, match=message):
            TrainingStreamer(save=bad)
    assert (tmp_path / "notes.rrd").read_text() == "keep me"
    nested = tmp_path / "new" / "folder" / "t.rrd"  # its folder is made
    streamer = TrainingStreamer(save=nested)
    streamer(EpochInfo(1, 0.5, 0.6, np.ones((2, 4), np.float32), ["a/1", "b/1"], ["a", "b"]))
    streamer.close()
    assert nested.is_file()


def test_rerun_flag_starts_a_viewer_and_streams(monkeypatch, tmp_path: Path) -> None:
    """`gmvh train --rerun` with no viewer running: one is started on loopback and fed."""
    import argparse
    import urllib.request

    from workbench import live
    from workbench.viewer import free_port

    port = free_port("127.0.0.1")
    monkeypatch.setattr(live, "DEFAULT_VIEWER", ("127.0.0.1", port))
    args = argparse.Namespace(rerun=True, rerun_save=None, data=None, unseen=["sand"])
    streamer = live.streamer_from_args(args)
    try:
        assert streamer.viewer is not None and streamer.viewer.grpc_port == port
        streamer(
            EpochInfo(1, 0.5, 0.6, np.ones((2, 4), np.float32), ["a/1", "sand/1"], ["a", "sand"])
        )
        streamer.close()
        with urllib.request.urlopen(streamer.viewer.web_url, timeout=5) as r:  # noqa: S310
            assert r.status == 200
        assert streamer.epochs == 1
    finally:
        streamer.rec.disconnect()
        streamer.viewer.stop()


def test_other_ranks_write_nothing(monkeypatch, tmp_path: Path) -> None:
    """Under torchrun every rank builds the callback; only rank 0 may touch the file."""
    import argparse

    from workbench import live

    monkeypatch.setenv("RANK", "1")
    out = tmp_path / "rank1.rrd"
    args = argparse.Namespace(rerun=False, rerun_save=str(out), data=None, unseen=None)
    streamer = live.streamer_from_args(args)
    streamer(EpochInfo(1, 0.5, 0.6, np.ones((2, 4), np.float32), ["a/1", "b/1"], ["a", "b"]))
    streamer.close()
    assert not out.exists()
    assert streamer.rec.is_enabled() is False


def test_resume_does_not_replace_the_earlier_epochs_stream(monkeypatch, tmp_path: Path) -> None:
    import argparse

    import pytest

    from gmvh_core.errors import GmvhError
    from workbench import live

    monkeypatch.delenv("RANK", raising=False)
    old = tmp_path / "train.rrd"
    old.write_bytes(b"epochs 1..k")
    args = argparse.Namespace(rerun=False, rerun_save=str(old), data=None, unseen=None,
                              resume=True)  # fmt: skip
    with pytest.raises(GmvhError, match=r"train\.rrd: holds the stream of the epochs before"):
        live.streamer_from_args(args)
    assert old.read_bytes() == b"epochs 1..k"
    args.rerun_save = str(tmp_path / "resumed.rrd")  # a new file is fine
    live.streamer_from_args(args).close()


def test_a_training_refused_before_its_first_epoch_leaves_no_viewer(
    monkeypatch, tmp_path: Path, capsys
) -> None:
    from workbench import cli, live, viewer

    started: list[viewer.Viewer] = []
    real = viewer.start_viewer

    def spy(*args: object, **kwargs: object) -> viewer.Viewer:
        started.append(real(*args, **kwargs))  # type: ignore[arg-type]
        return started[-1]

    monkeypatch.setattr(viewer, "start_viewer", spy)
    monkeypatch.setattr(live, "DEFAULT_VIEWER", ("127.0.0.1", viewer.free_port("127.0.0.1")))
    argv = ["train", "--data", str(tmp_path / "none"), "--tracks", str(tmp_path / "t"),
            "--out", str(tmp_path / "run"), "--rerun"]  # fmt: skip
    assert cli.main(argv) == 2
    assert "data set folder not found" in capsys.readouterr().err
    assert len(started) == 1 and started[0].process.poll() is not None  # stopped again


def test_rerun_save_never_goes_inside_a_data_set(monkeypatch, tmp_path: Path) -> None:
    """As the workbench's --save: a data set's (tracks', run's) folders are what gmvh reads."""
    import argparse

    import pytest

    from gmvh_core.errors import GmvhError
    from gmvh_core.recording import init_dataset
    from workbench import live

    monkeypatch.delenv("RANK", raising=False)
    data = init_dataset(tmp_path / "data")
    inside = data / "sand" / "c000" / "stream.rrd"
    args = argparse.Namespace(rerun=False, rerun_save=str(inside), data=None, unseen=None)
    with pytest.raises(GmvhError, match="--rerun-save lies inside a data set"):
        live.streamer_from_args(args)
    assert not (data / "sand").exists()
