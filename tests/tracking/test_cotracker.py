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
    text = tmp_path / "notes.pth"
    text.write_text("ice cream")  # (read "not a weights-only checkpoint (KeyError: 105)")
    with pytest.raises(GmvhError, match="not a torch checkpoint .* it begins b'ice '"):
        load_predictor(str(text))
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


class Garbling(StandInOnline):
    """The stand-in, its last answer garbled one way (or raising in the middle of a clip)."""

    def __init__(self, how: str) -> None:
        super().__init__(step=4, velocity=(-0.5, 0.25))
        self.how = how

    def __call__(self, video_chunk, is_first_step=False, queries=None, grid_size=0):
        got = super().__call__(video_chunk, is_first_step, queries, grid_size)
        if is_first_step:
            return got
        tracks, vis = got
        if self.how == "raises":
            raise RuntimeError("CUDA out of memory.\nTried to allocate 2 GiB")
        if self.how == "three":
            return tracks, vis, vis
        if self.how == "numpy":  # arrays, not tensors: taken as they are
            return tracks.numpy(), vis.numpy()
        if self.how == "nan":
            tracks[0, -1, 0] = float("nan")
        if self.how == "logits":
            return tracks, torch.where(vis, 3.0, -3.0)
        if self.how == "nan_vis":
            return tracks, torch.full(vis.shape, float("nan"))
        if self.how == "short":
            return tracks[:, :2], vis[:, :2]
        return tracks, vis


@pytest.mark.parametrize(
    ("how", "said"),
    [
        ("raises", "CoTracker failed (RuntimeError: CUDA out of memory.; Tried to allocate 2 GiB)"),
        ("three", "CoTracker returned a 3-tuple, not (tracks, visibility)"),
        ("nan", "CoTracker returned 1 visible points that are NaN or infinite"),
        ("logits", "not a probability (from -3 to 3: logits?)"),
        ("nan_vis", "not a probability (1200 NaN: logits?)"),
        ("short", "CoTracker returned tracks of 2 frames for the 24 it was given"),
    ],
)
def test_a_predictor_that_fails_or_returns_garbage_is_one_error_naming_the_clip(
    clip: Clip, how: str, said: str
) -> None:
    with pytest.raises(GmvhError) as err:
        track_clip(clip, TINY.with_(backend="cotracker"), predictor=Garbling(how))
    assert err.value.where == str(clip.video_path) and said in err.value.problem
    assert "\n" not in str(err.value)


def test_a_predictor_without_a_step_or_of_numpy_arrays(clip: Clip) -> None:
    numpy_out = track_clip(clip, TINY.with_(backend="cotracker"), predictor=Garbling("numpy"))
    tensors = track_clip(clip, TINY.with_(backend="cotracker"), predictor=Garbling("none"))
    assert np.array_equal(numpy_out.visible, tensors.visible) and tensors.visible.any()
    no_step = Garbling("none")
    del no_step.step
    with pytest.raises(GmvhError, match="predictor's step is None, not a whole number"):
        track_clip(clip, TINY.with_(backend="cotracker"), predictor=no_step)


def _install(monkeypatch: pytest.MonkeyPatch, predictor: object | None = None) -> None:
    import sys
    import types

    module = types.ModuleType("cotracker.predictor")
    if predictor is not None:
        module.CoTrackerOnlinePredictor = predictor  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "cotracker", types.ModuleType("cotracker"))
    monkeypatch.setitem(sys.modules, "cotracker.predictor", module)


def test_checkpoint_and_install_problems_say_what_they_are(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A folder or an empty file is said as such; an install without the online predictor
    says so (it read as not installed); a predictor that cannot be built says why, whole."""
    import gmvh_core.tracking.cotracker as cot

    _install(monkeypatch)
    with pytest.raises(GmvhError, match="is a folder, not a CoTracker checkpoint file"):
        load_predictor(str(tmp_path))
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    with pytest.raises(GmvhError, match="is an empty file"):
        load_predictor(str(empty))
    good = tmp_path / "good.pth"
    torch.save({"model": {"w": torch.zeros(2)}}, good)
    with pytest.raises(GmvhError, match="has no CoTrackerOnlinePredictor"):
        load_predictor(str(good))

    class Mismatch:
        def __init__(self, checkpoint: str) -> None:
            raise RuntimeError("Error(s) in loading state_dict:\n\tMissing key(s): 'fnet.w'")

    _install(monkeypatch, Mismatch)
    monkeypatch.setattr(cot, "_LOADED", {})
    with pytest.raises(GmvhError) as err:
        load_predictor(str(good))
    assert "could not build its predictor from this checkpoint on cpu" in str(err.value)
    assert "Missing key(s): 'fnet.w'" in str(err.value) and "\n" not in str(err.value)


def test_the_checkpoint_is_pinned_by_its_absolute_path_and_weights(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The tracks' settings name the checkpoint wherever the command ran (a relative path
    read as another setting, and failed from another folder) and its weights (new weights
    under the same name were taken for the old)."""
    import gmvh_core.tracking.cotracker as cot

    class Predictor:
        def __init__(self, checkpoint: str) -> None:
            self.step = 4

        def to(self, device: str) -> Predictor:
            return self

    _install(monkeypatch, Predictor)
    monkeypatch.setattr(cot, "_LOADED", {})
    ckpt = tmp_path / "scaled_online.pth"
    torch.save({"model": {"w": torch.zeros(2)}}, ckpt)
    monkeypatch.chdir(tmp_path)
    config = TINY.with_(backend="cotracker", cotracker_checkpoint="scaled_online.pth")
    pinned = cot.pin_checkpoint(config)
    assert pinned.cotracker_checkpoint == str(ckpt) and pinned.cotracker_weights
    assert cot.pin_checkpoint(config.with_(cotracker_checkpoint=str(ckpt))) == pinned
    assert pinned.key() != TINY.with_(backend="cotracker", cotracker_checkpoint=str(ckpt)).key()
    import hashlib
    import json

    before = {k: v for k, v in TINY.to_json().items() if k != "cotracker_weights"}
    text = json.dumps(before, sort_keys=True)  # (the key as it was before the field came)
    assert TINY.key() == hashlib.sha256(text.encode()).hexdigest()[:16]  # (lk keys as before)
    load_predictor(pinned.cotracker_checkpoint, "cpu", pinned.cotracker_weights)
    torch.save({"model": {"w": torch.ones(2)}}, ckpt)  # new weights under the same name
    monkeypatch.setattr(cot, "_LOADED", {})  # (another process: the one loaded had the old)
    with pytest.raises(GmvhError, match="holds other weights than the tracks' settings record"):
        load_predictor(pinned.cotracker_checkpoint, "cpu", pinned.cotracker_weights)
    with pytest.raises(GmvhError, match="holds other weights .* than the run's tracks"):
        cot.pin_checkpoint(pinned, str(ckpt))
