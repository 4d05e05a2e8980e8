"""The CoTracker adapter, driven by a stand-in with CoTracker's online call convention."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tracking_helpers import TINY

from gmvh_core.errors import GmvhError
from gmvh_core.recording import Clip
from gmvh_core.tracking.core import track_clip
from gmvh_core.tracking.cotracker import load_predictor


class StandInOnline:
    """Mimics CoTrackerOnlinePredictor: registers queries on the first call, then takes chunks
    of up to 2 x step frames (B T 3 H W) overlapping by `step` and returns the tracks of every
    frame so far (B T N 2) and visibility (B T N). Its 'tracking' moves every point by a known
    velocity from its query frame on."""

    def __init__(self, step: int, velocity: tuple[float, float], prob: bool = False) -> None:
        self.step, self.velocity, self.prob = step, np.array(velocity), prob
        self.seen, self.chunks, self.queries = 0, [], None

    def __call__(self, video_chunk, is_first_step=False, queries=None, grid_size=0):
        assert video_chunk.ndim == 5 and video_chunk.shape[:3] == (1, video_chunk.shape[1], 3)
        assert video_chunk.dtype == torch.float32 and video_chunk.shape[1] <= 2 * self.step
        if is_first_step:
            assert queries is not None and queries.shape[0] == 1 and queries.shape[2] == 3
            self.queries = queries[0].numpy()
            return None, None
        t_len = video_chunk.shape[1]
        self.seen = t_len if self.seen == 0 else self.seen + t_len - self.step
        self.chunks.append(t_len)
        t = np.arange(self.seen)[:, None]  # T 1
        tq, xy = self.queries[None, :, 0], self.queries[None, :, 1:]
        moved = xy + np.clip(t - tq, 0, None)[..., None] * self.velocity  # T N 2
        tracks = torch.from_numpy(moved.astype(np.float32))[None]
        vis = t >= tq
        if self.prob:  # some versions return a visibility probability (B T N 1)
            return tracks, torch.from_numpy(np.where(vis, 0.9, 0.1).astype(np.float32))[
                None, ..., None
            ]
        return tracks, torch.from_numpy(vis)[None]


@pytest.mark.parametrize("prob", [False, True])
def test_adapter_maps_online_output_into_the_result(clip: Clip, prob: bool) -> None:
    stand_in = StandInOnline(step=4, velocity=(-0.5, 0.25), prob=prob)
    res = track_clip(clip, TINY.with_(backend="cotracker"), predictor=stand_in)
    assert res.shape == (2, 24, 10, 5)
    assert stand_in.seen == 24  # every step reached the predictor, in chunks of <= 8 frames
    assert max(stand_in.chunks) == 8
    t = np.arange(24)[:, None]
    before = t < res.row_start_step[None, :]
    assert not res.visible[before].any() and np.isnan(res.points[:, before]).all()
    # an alive point sits where the stand-in put it: its query plus velocity x elapsed steps
    r, s = 5, int(res.row_start_step[5])
    q = res.points[:, s, r, :]
    later = res.points[:, s + 4, r, :]
    vis = res.visible[s + 4, r]
    assert vis.any()
    assert np.allclose(later[:, vis] - q[:, vis], np.array([[-2.0], [1.0]]), atol=1e-4)


def test_missing_checkpoint_and_install_are_clear(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "cotracker", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "cotracker.predictor", None)
    with pytest.raises(GmvhError, match="needs --cotracker-checkpoint"):
        load_predictor(None)
    with pytest.raises(GmvhError, match="checkpoint not found"):
        load_predictor(str(tmp_path / "nope.pth"))
    ckpt = tmp_path / "scaled_online.pth"
    ckpt.write_bytes(b"not a checkpoint")
    with pytest.raises(GmvhError, match="CoTracker install"):
        load_predictor(str(ckpt))


def test_checkpoint_is_loaded_weights_only_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Upstream's loader calls torch.load without weights_only: the adapter loads the file with
    weights_only=True first, so a checkpoint holding other objects never reaches it."""
    import sys
    import types

    built: list[str] = []

    class Predictor:  # the user's install: loads the checkpoint the way upstream does
        def __init__(self, checkpoint: str) -> None:
            built.append(checkpoint)
            self.state = torch.load(checkpoint, map_location="cpu", weights_only=False)

        def to(self, device: str) -> Predictor:
            return self

    module = types.ModuleType("cotracker.predictor")
    module.CoTrackerOnlinePredictor = Predictor  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "cotracker", types.ModuleType("cotracker"))
    monkeypatch.setitem(sys.modules, "cotracker.predictor", module)
    unsafe = tmp_path / "unsafe.pth"
    torch.save({"model": Path("not a tensor")}, unsafe)  # a pickled class: not weights-only
    with pytest.raises(GmvhError, match="not a weights-only checkpoint; not loaded") as err:
        load_predictor(str(unsafe))
    assert "\n" not in str(err.value) and "weights_only=False" not in str(err.value)
    assert built == []  # upstream's loader never saw it
    good = tmp_path / "good.pth"
    torch.save({"model": {"w": torch.zeros(2)}}, good)
    assert isinstance(load_predictor(str(good)), Predictor) and built == [str(good)]


def test_a_bad_checkpoint_is_one_error_before_any_clip(
    data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gmvh track` checks the checkpoint once, up front: it was reported once per clip."""
    import sys
    import types

    from gmvh_core.tracking.config import TrackConfig
    from gmvh_core.tracking.dataset import track_dataset

    module = types.ModuleType("cotracker.predictor")
    module.CoTrackerOnlinePredictor = object  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "cotracker", types.ModuleType("cotracker"))
    monkeypatch.setitem(sys.modules, "cotracker.predictor", module)
    bad = tmp_path / "cut.pth"
    bad.write_bytes(b"PK\x03\x04 not a whole checkpoint")
    config = TrackConfig(backend="cotracker", cotracker_checkpoint=str(bad))
    with pytest.raises(GmvhError, match="not a weights-only checkpoint") as err:
        track_dataset(data_root, tmp_path / "tracks", config)
    assert str(err.value.where) == str(bad) and "more)" not in str(err.value)
    assert not (tmp_path / "tracks").exists()
