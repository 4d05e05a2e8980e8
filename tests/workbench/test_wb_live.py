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
