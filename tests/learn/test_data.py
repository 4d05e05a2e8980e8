"""Split, featurization, example loading and their bad inputs."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import CLIPS, MATERIALS, N, R, T, Tiny, _three_rows, build_tiny
from hypothesis import given, settings
from hypothesis import strategies as st

from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.data import (
    Split,
    bed_of,
    beds_of,
    dataset_beds,
    featurize_tracks,
    load_examples,
    load_track_input,
    make_split,
)
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.recording import ClipMeta, load_dataset
from gmvh_core.tracking.result import TrackResult, tracks_path


def test_split_is_deterministic_and_disjoint(tiny: Tiny, tmp_path: Path) -> None:
    ds = load_dataset(tiny.data)
    a = make_split(ds, ["litter"], seed=3)
    b = make_split(ds, ["litter"], seed=3)
    c = make_split(ds, ["litter"], seed=4)
    assert a == b
    assert a.train != c.train
    parts = [set(a.train), set(a.val), set(a.test), set(a.unseen)]
    assert sum(len(p) for p in parts) == len(MATERIALS) * CLIPS
    assert len(set().union(*parts)) == len(MATERIALS) * CLIPS
    assert {k.split("/")[0] for k in a.unseen} == {"litter"}
    assert len(a.val) == len(a.test) == 3  # one per seen material (10% of 6, at least 1)
    a.save(tmp_path / "split.json")
    assert Split.load(tmp_path / "split.json") == a


def _with_extra(src: Path, dst: Path, extra: dict) -> Path:
    """A copy of the data set at src whose clips' meta.json hold `extra`."""
    shutil.copytree(src, dst)
    for path in dst.glob("*/*/meta.json"):
        path.write_text(json.dumps({**json.loads(path.read_text()), "extra": extra}))
    return dst


def test_split_by_bed_holds_out_whole_beds(tiny: Tiny, tmp_path: Path) -> None:
    # clips simulated before the bed was recorded: clip c<i> lies on bed i % beds_per_material
    ds = load_dataset(
        _with_extra(tiny.data, tmp_path / "d", {"sim_config": {"beds_per_material": 3}})
    )
    beds = {c.key: bed_of(c) for c in ds.clips}
    assert beds["sand/c04"] == beds["sand/c01"] == "index-1" != beds["sand/c02"]
    a = make_split(ds, ["litter"], seed=3, split_by="bed")
    assert a == make_split(ds, ["litter"], seed=3, split_by="bed") and a.split_by == "bed"
    assert a.train != make_split(ds, ["litter"], seed=4, split_by="bed").train

    def mat_beds(keys: list[str]) -> set[tuple[str, str | None]]:
        return {(k.split("/")[0], beds[k]) for k in keys}

    assert not mat_beds(a.val + a.test) & mat_beds(a.train)  # no held-out clip on a train bed
    assert len(a.val) == len(a.test) == 3  # 3 beds of 2 clips: one bed, a val and a test clip
    assert len(mat_beds(a.val + a.test)) == 3  # one bed per seen material
    a.save(tmp_path / "split.json")
    assert Split.load(tmp_path / "split.json").split_by == "bed"
    by_clip = make_split(ds, ["litter"], seed=3)
    assert by_clip.split_by == "clip" and mat_beds(by_clip.val + by_clip.test) & mat_beds(
        by_clip.train
    )


def test_a_grown_data_set_names_each_bed_once(tiny: Tiny, tmp_path: Path) -> None:
    # simulated before extra.bed was written (c00-c02), then grown by resume (c03-c05), which
    # records each bed's seed: clip c<i> still lies on bed i % 3
    root = _with_extra(tiny.data, tmp_path / "d", {"sim_config": {"beds_per_material": 3}})
    for path in root.glob("*/*/meta.json"):
        meta = json.loads(path.read_text())
        i = int(meta["clip_id"][1:])
        if i >= 3:
            meta["extra"]["bed"] = f"seed-of-bed-{i % 3}"
            path.write_text(json.dumps(meta))
    ds = load_dataset(root)
    sand = [c for c in ds.clips if c.material == "sand"]
    assert {bed_of(c) for c in sand} == {f"index-{j}" for j in range(3)} | {
        f"seed-of-bed-{j}" for j in range(3)
    }  # clip by clip: each bed under two names
    beds = beds_of(sand)
    assert beds["sand/c04"] == beds["sand/c01"] == "index-1" and len(set(beds.values())) == 3
    whole = dataset_beds(ds)  # every material at once, each named as beds_of names it
    assert set(whole) == {c.key for c in ds.clips} and {k: whole[k] for k in beds} == beds
    for seed in range(6):
        a = make_split(ds, ["litter"], seed=seed, split_by="bed")
        assert a.split_by == "bed"
        for mat in ("sand", "millet", "macaroni"):
            b = beds_of([c for c in ds.clips if c.material == mat])
            held = {b[k] for k in a.val + a.test if k.startswith(mat + "/")}
            assert held and not held & {b[k] for k in a.train if k.startswith(mat + "/")}
    # a data set whose clips all record their bed keeps the recorded names
    for path in root.glob("*/*/meta.json"):
        meta = json.loads(path.read_text())
        meta["extra"]["bed"] = f"seed-of-bed-{int(meta['clip_id'][1:]) % 3}"
        path.write_text(json.dumps(meta))
    assert set(beds_of([c for c in load_dataset(root).clips if c.material == "sand"]).values()) == {
        f"seed-of-bed-{j}" for j in range(3)
    }


def test_split_by_bed_falls_back_to_clips_with_one_or_unknown_beds(
    tiny: Tiny, tmp_path: Path
) -> None:
    one = load_dataset(_with_extra(tiny.data, tmp_path / "one", {"bed": "the only bed"}))
    split = make_split(one, ["litter"], seed=3, split_by="bed")
    assert split.split_by == "clip" and len(split.val) == len(split.test) == 3
    assert bed_of(one.clips[0]) == "the only bed"  # a recorded bed wins
    unknown = load_dataset(tiny.data)  # no bed in meta.json: each clip is its own bed
    assert bed_of(unknown.clips[0]) is None
    assert make_split(unknown, [], seed=0, split_by="bed").split_by == "clip"
    with pytest.raises(GmvhError, match="unknown split_by 'beds'"):
        make_split(unknown, [], seed=0, split_by="beds")
    old = TrainConfig().to_json()
    del old["split_by"]  # a run made before the option was split by clip
    assert TrainConfig.from_json(old).split_by == "clip" and TrainConfig().split_by == "bed"
    with pytest.raises(GmvhError, match="split_by must be"):
        TrainConfig.from_json({**old, "split_by": "material"})


def test_a_split_by_bed_with_some_materials_by_clip_is_mixed_and_reads_back(
    tiny: Tiny, tmp_path: Path
) -> None:
    # (a leave-one-material-out fold's 12 clips per material: some materials have too few
    # beds; its split.json could not be read back, and the study's analyze stopped)
    root = shutil.copytree(tiny.data, tmp_path / "d")
    for path in root.glob("sand/*/meta.json"):
        meta = json.loads(path.read_text())
        path.write_text(json.dumps({**meta, "extra": {"sim_config": {"beds_per_material": 3}}}))
    split = make_split(load_dataset(root), ["litter"], seed=3, split_by="bed")
    assert split.split_by == "mixed"
    sand_beds = {bed_of(c) for c in load_dataset(root).clips if c.key in split.val + split.test}
    assert len(sand_beds - {None}) == 1  # sand held out one whole bed; the others by clip
    assert Split.load(split.save(tmp_path / "split.json")) == split


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("epochs", "60", "'epochs' must be int, not '60'"),
        ("latent_dim", None, "'latent_dim' must be int, not None"),
        ("epochs", True, "'epochs' must be int, not True"),
        ("lr", "fast", "'lr' must be float"),
        ("unseen", "rice", "'unseen' must be a list like []"),
        ("input_shape", [3, 155, 49, 12.5], "'input_shape' must be a list like [3, 155, 49, 12]"),
        ("model", 3, "'model' must be str, not 3"),
        ("lr", float("nan"), "lr must be a finite number >= 0, not nan"),  # (a torch traceback)
        ("lr", -1.0, "lr must be a finite number >= 0, not -1.0"),
        ("force_window", "drag", "force_window must be one of tracked, phase, not 'drag'"),
    ],
)
def test_config_json_of_the_wrong_type_names_the_key(key: str, value: Any, message: str) -> None:
    good = {**TrainConfig().to_json(), "lr": 1}  # an int where a float is asked is a number
    assert TrainConfig.from_json(good, "RUN/config.json").lr == 1
    with pytest.raises(GmvhError, match=re.escape(message)) as err:
        TrainConfig.from_json({**good, key: value}, "RUN/config.json")
    assert "RUN/config.json" in str(err.value)


def test_split_errors(tiny: Tiny, tmp_path: Path) -> None:
    ds = load_dataset(tiny.data)
    with pytest.raises(GmvhError, match="gravel"):
        make_split(ds, ["gravel"], seed=0)
    with pytest.raises(GmvhError, match="single material"):
        make_split(load_dataset(tiny.data, materials=["sand"]), [], seed=0)
    with pytest.raises(GmvhError, match="too few"):
        make_split(ds, [], seed=0, max_clips_per_material=2)
    with pytest.raises(GmvhError, match="nothing to train"):
        make_split(ds, list(MATERIALS), seed=0)
    last = sorted(MATERIALS)[-1]  # one seen material calibrates nothing (embed failed late)
    with pytest.raises(GmvhError, match=f"one seen material \\({last}\\) is left"):
        make_split(ds, sorted(MATERIALS)[:-1], seed=0)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "dataset.json").write_text('{"format_version": 1}')
    with pytest.raises(GmvhError, match="no clips"):
        load_dataset(tmp_path / "empty")
    split = make_split(ds, [], seed=0)
    edits = {
        "a split needs training, validation and test clips": {"val": []},
        "needs training, validation and test": {"test": []},  # (was "DATA: no clips to load")
        "clips must be named MATERIAL/CLIP": {"test": ["sand"]},
        "more than one place": {"test": [split.train[0]]},
    }
    for message, edit in edits.items():
        path = split.save(tmp_path / "split.json")
        path.write_text(json.dumps({**json.loads(path.read_text()), **edit}))
        with pytest.raises(GmvhError, match=message) as exc:
            Split.load(path)
        assert str(path) in str(exc.value)
    with pytest.raises(GmvhError, match="no clips to load"):
        load_examples(tiny.data, tiny.tracks, [])


def test_featurize_masks_nan(tiny: Tiny) -> None:
    ds = load_dataset(tiny.data)
    clip = ds.clips[0]
    result = TrackResult.load(tracks_path(tiny.tracks, clip.material, clip.clip_id))
    x = featurize_tracks(result, clip.meta)
    assert x.shape == (3, T, R, N) and x.dtype == np.float32
    assert np.isfinite(x).all()
    missing = ~np.isfinite(result.points).all(axis=0)
    assert missing.any()
    assert (x[2][missing] == 0).all() and (x[:2][:, missing] == 0).all()
    assert (x[2][~missing & result.visible] == 1).all()


def test_load_examples_shapes(tiny: Tiny) -> None:
    keys = [c.key for c in load_dataset(tiny.data).clips[:5]]
    ex = load_examples(tiny.data, tiny.tracks, keys)
    assert ex.x.shape == (5, 3, T, R, N)
    assert ex.force.shape == (5, 405) and np.isfinite(ex.force).all()
    assert ex.materials == [k.split("/")[0] for k in keys]


def test_the_force_target_spans_the_tracked_frames(tiny: Tiny, tmp_path: Path) -> None:
    """The force target spanned the whole phase while the tracks covered its first 54% (the
    gm15 preset's 155 one-frame steps of 285): the second half was learnt from no motion, and
    a motion-to-force regression read R^2 -0.02 misaligned, 0.10 over the tracked span. New
    runs learn the force from the first to the last tracked frame; runs before the field, and
    force_window "phase", the phase."""
    from gmvh_core.learn.data import force_span, load_frame_examples, tracked_frame_index

    ds = load_dataset(tiny.data)
    keys = [c.key for c in ds.clips[:3]]
    tracked = load_examples(tiny.data, tiny.tracks, keys, force_window="tracked")
    phase = load_examples(tiny.data, tiny.tracks, keys, force_window="phase")
    for k, key in enumerate(keys):
        clip = ds.clip(key)
        fi = TrackResult.load(tracks_path(tiny.tracks, *key.split("/"))).frame_index
        assert np.array_equal(tracked_frame_index(tiny.tracks, clip), fi)
        t0, t1 = force_span(clip, "tracked", fi)
        m = clip.meta
        first, last = m.video_start_s + fi[0] / m.fps, m.video_start_s + fi[-1] / m.fps
        # (within the phase, where the force is read: these synthetic tracks start at frame 0)
        assert (t0, t1) == (max(first, m.phase_start_s), min(last, m.phase_end_s))
        assert t1 - t0 < m.phase_end_s - m.phase_start_s
        np.testing.assert_allclose(tracked.force[k], clip.load_force().resample(t0, t1, 405))
        np.testing.assert_allclose(phase.force[k], clip.phase_force(405))
        assert force_span(clip, "phase", None) == (m.phase_start_s, m.phase_end_s)
    assert not np.allclose(tracked.force, phase.force)  # (the tiny tracks cover part of it)
    frames = load_frame_examples(tiny.data, keys, 2, 16, 12, tmp_path / "cache",
                                 force_window="tracked", tracks_root=tiny.tracks)  # fmt: skip
    np.testing.assert_allclose(frames.force, tracked.force)  # (IF and VF learn the same target)
    with pytest.raises(GmvhError, match="give the run's tracks folder"):
        load_frame_examples(tiny.data, keys, 2, 16, 12, tmp_path / "cache", force_window="tracked")
    assert TrainConfig().force_window == "tracked"
    before = TrainConfig().to_json()
    del before["force_window"]
    assert TrainConfig.from_json(before).force_window == "phase"  # (a run made before the field)
    with pytest.raises(GmvhError, match="missing config keys: input_shape .*cut or edited"):
        TrainConfig.from_json({k: v for k, v in before.items() if k != "input_shape"})
    with pytest.raises(GmvhError, match="force_window must be one of tracked, phase"):
        TrainConfig(force_window="drag").validate()


def test_bad_tracks_shape_and_nan_force(tmp_path: Path) -> None:
    tiny = build_tiny(tmp_path / "bad", seed=1)
    ds = load_dataset(tiny.data)
    odd = ds.clips[1]
    t = _three_rows()
    t.save(tracks_path(tiny.tracks, odd.material, odd.clip_id))
    keys = [c.key for c in ds.clips[:3]]
    with pytest.raises(GmvhError, match=f"{odd.clip_id}.*tracks have shape"):
        load_examples(tiny.data, tiny.tracks, keys)
    bad = ds.clips[4]
    text = bad.force_path.read_text().splitlines()
    text[5] = "0.1,nan,0.2"
    bad.force_path.write_text("\n".join(text) + "\n")
    with pytest.raises(GmvhError, match="force.csv.*NaN"):
        load_examples(tiny.data, tiny.tracks, [bad.key])
    shutil.rmtree(tracks_path(tiny.tracks, ds.clips[0].material, ds.clips[0].clip_id).parent)
    with pytest.raises(GmvhError, match="tracks file not found"):
        load_examples(tiny.data, tiny.tracks, [ds.clips[0].key])


def test_force_norm_modes() -> None:
    f = np.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0]])
    clip = ForceNorm.fit("clip", f).normalize(f)
    np.testing.assert_allclose(clip, [[-1, 0, 1], [-1, 0, 1]])
    ds = ForceNorm.fit("dataset", f)
    out = ds.normalize(f)
    assert out.min() == -1 and out.max() == 1
    np.testing.assert_allclose(ForceNorm.from_json(ds.to_json()).normalize(f), out)
    assert (ForceNorm.fit("clip", f).normalize(np.ones((1, 3))) == 0).all()


@settings(max_examples=30, deadline=None)
@given(
    t=st.integers(1, 6),
    r=st.integers(1, 5),
    n=st.integers(1, 5),
    seed=st.integers(0, 2**31 - 1),
    p_nan=st.floats(0.0, 1.0),
)
def test_featurize_property(t: int, r: int, n: int, seed: int, p_nan: float) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 100, size=(2, t, r, n)).astype(np.float32)
    gone = rng.random((t, r, n)) < p_nan
    pts[:, gone] = np.nan
    visible = ~gone & (rng.random((t, r, n)) < 0.9)
    res = TrackResult(
        points=pts,
        visible=visible,
        frame_index=np.arange(t, dtype=np.int32),
        row_start_step=np.zeros(r, np.int32),
        fb_error=np.zeros((t, r, n), np.float32),
        app_error=np.zeros((t, r, n), np.float32),
        roi=np.array([0, 0, 100, 100]),
        config={},
    )
    meta = load_dataset_meta()
    x = featurize_tracks(res, meta)
    assert x.shape == (3, t, r, n) and np.isfinite(x).all()
    np.testing.assert_array_equal(x[2] == 1, visible)
    assert (np.abs(x[:2]) <= 1 + 1e-6).all()


def load_dataset_meta() -> ClipMeta:
    return ClipMeta(
        clip_id="c",
        material="m",
        source="synthetic",
        fps=10,
        width=100,
        height=100,
        n_frames=10,
        phase_start_s=0.0,
        phase_end_s=0.5,
    )


def test_pos_disp_features(tiny: Tiny) -> None:
    clip = load_dataset(tiny.data).clips[2]
    result = TrackResult.load(tracks_path(tiny.tracks, clip.material, clip.clip_id))
    x = featurize_tracks(result, clip.meta, "pos_disp")
    assert x.shape == (5, T, R, N) and np.isfinite(x).all()
    mask = x[4] == 1
    first = np.argmax(mask, axis=0)
    for r in range(R):
        for n in range(N):
            if mask[:, r, n].any():
                assert x[2, first[r, n], r, n] == 0 and x[3, first[r, n], r, n] == 0
                t = np.flatnonzero(mask[:, r, n])[-1]
                np.testing.assert_allclose(
                    x[2:4, t, r, n], x[0:2, t, r, n] - x[0:2, first[r, n], r, n], atol=1e-6
                )
    with pytest.raises(GmvhError, match="unknown track features"):
        featurize_tracks(result, clip.meta, "velocity")


def test_pos_vel_features_are_each_steps_displacement(tiny: Tiny) -> None:
    """Channels 2-3 of "pos_vel": x and y minus the step before's, x VEL_SCALE, where the point
    is alive at both steps; 0 at its first alive step, after a gap and where it is not alive."""
    from gmvh_core.learn.data import VEL_SCALE

    clip = load_dataset(tiny.data).clips[2]
    result = TrackResult.load(tracks_path(tiny.tracks, clip.material, clip.clip_id))
    x = featurize_tracks(result, clip.meta, "pos_vel")
    assert x.shape == (5, T, R, N) and np.isfinite(x).all()
    pos = featurize_tracks(result, clip.meta, "pos")
    np.testing.assert_array_equal(x[[0, 1, 4]], pos)  # (the positions and mask as "pos")
    alive = x[4] == 1
    moved = 0
    for t in range(T):
        for r in range(R):
            for n in range(N):
                both = t > 0 and alive[t, r, n] and alive[t - 1, r, n]
                step = x[0:2, t, r, n] - x[0:2, t - 1, r, n]
                want = step * VEL_SCALE if both else np.zeros(2)
                np.testing.assert_allclose(x[2:4, t, r, n], want, atol=1e-4)
                moved += bool(np.any(want != 0))
    assert moved > T  # (the tiny clips' points move: the check is not of zeros alone)
    r, n = np.argwhere(alive[2:5].all(axis=0))[0]  # a point alive at steps 2-4
    assert np.any(x[2:4, 4, r, n] != 0)
    result.visible[3, r, n] = False  # a gap at step 3: neither it nor step 4 has a velocity
    gap = featurize_tracks(result, clip.meta, "pos_vel")
    assert (gap[2:4, 3, r, n] == 0).all() and (gap[2:4, 4, r, n] == 0).all()


def test_fill_lost_carries_a_point_on_by_its_neighbours_steps() -> None:
    """A point lost at step 3 follows the mean step of its alive neighbours within FILL_REACH
    (here all move by (1, 0.5) a step, one far point by (5, 5)); a point never seeded stays
    NaN until its first alive step; alive points keep their own positions."""
    from gmvh_core.learn.data import FILL_REACH, fill_lost

    t_n, r_n, n_n = 6, 3, 8
    steps = np.arange(t_n, dtype=np.float64)
    pos = np.zeros((2, t_n, r_n, n_n))
    pos[0] = steps[:, None, None] + np.arange(n_n)[None, None, :] * 10.0
    pos[1] = 0.5 * steps[:, None, None] + np.arange(r_n)[None, :, None] * 10.0
    far = n_n - 1  # beyond FILL_REACH of column 0: moves by (5, 5) a step
    assert far > FILL_REACH
    pos[:, :, :, far] = 5.0 * steps[None, :, None] + 100.0
    alive = np.ones((t_n, r_n, n_n), dtype=bool)
    alive[3:, 1, 0] = False  # lost at step 3
    alive[:2, 2, 3] = False  # seeded at step 2
    out = fill_lost(pos, alive)
    np.testing.assert_array_equal(out[:, alive], pos[:, alive])
    for t in range(3, t_n):
        np.testing.assert_allclose(out[:, t, 1, 0], pos[:, 2, 1, 0] + (t - 2) * np.array([1, 0.5]))
    assert np.isnan(out[:, :2, 2, 3]).all()
    none_near = alive.copy()
    none_near[2:, :, : FILL_REACH + 1] = False  # column 0's neighbours lost too: every alive
    alone = fill_lost(pos, none_near)  # point's mean step, columns FILL_REACH + 1 .. 7
    cols = range(FILL_REACH + 1, n_n)
    mean = np.mean([[1.0, 0.5] if c != far else [5.0, 5.0] for c in cols], axis=0)
    np.testing.assert_allclose(alone[:, 3, 1, 0] - alone[:, 2, 1, 0], mean)


def test_pos_fill_features(tiny: Tiny) -> None:
    """ "pos_fill": the mask and the alive points' positions as "pos"; every point finite and,
    once seeded, non-zero somewhere after it is lost (carried on, not zeroed)."""
    clip = load_dataset(tiny.data).clips[2]
    result = TrackResult.load(tracks_path(tiny.tracks, clip.material, clip.clip_id))
    pos = featurize_tracks(result, clip.meta, "pos")
    x = featurize_tracks(result, clip.meta, "pos_fill")
    assert x.shape == pos.shape and np.isfinite(x).all()
    alive = pos[2] == 1
    np.testing.assert_array_equal(x[2], pos[2])
    np.testing.assert_array_equal(x[:2, alive], pos[:2, alive])
    seeded = np.maximum.accumulate(alive, axis=0)
    lost = seeded & ~alive
    assert lost.any()  # (the tiny clips lose points: the check is not of alive ones alone)
    assert (x[:2, lost] != 0).any(axis=0).all()
    assert (x[:2, ~seeded] == 0).all()


def test_frame_cache_follows_the_video(tiny: Tiny, tmp_path: Path) -> None:
    """A clip whose video is replaced in place (ingested again) is decoded again, not served
    from the cache of its old video."""
    from gmvh_core.learn.data import clip_frames
    from gmvh_core.recording import load_clip

    data = tmp_path / "data"
    shutil.copytree(tiny.data, data)
    clips = load_dataset(data).clips
    a, b = clips[0], next(c for c in clips[1:] if c.material != clips[0].material)
    cache = tmp_path / "cache"
    before = clip_frames(a, 4, 16, 12, cache)
    assert np.array_equal(clip_frames(a, 4, 16, 12, cache), before)  # served from the cache
    copy = tmp_path / "copy"  # `cp -r`: another path, new file times, the same videos
    shutil.copytree(data, copy, copy_function=shutil.copyfile)
    with pytest.MonkeyPatch.context() as mp:  # served from the cache: nothing decoded
        mp.setattr("gmvh_core.video.iter_frames", None)
        copied = clip_frames(load_clip(copy / a.material / a.clip_id), 4, 16, 12, cache)
    assert np.array_equal(copied, before)
    shutil.copyfile(b.video_path, a.video_path)
    after = clip_frames(load_clip(a.path), 4, 16, 12, cache)
    assert np.array_equal(after, clip_frames(b, 4, 16, 12, tmp_path / "fresh"))
    assert not np.array_equal(after, before)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        # (points at -5000 px trained without a word)
        (lambda t: t.points.__setitem__(np.s_[:, t.visible], -5000.0),
         r"points lie far outside the clip's 64x48 frame \(e.g. -5000, -5000\)"),
        (lambda t: setattr(t, "roi", np.array([5000, 5000, 10, 10], np.int32)),
         "roi 5000,5000,10,10 is not inside the clip's 64x48 frame"),
        # (a roi edited small left the points 20-45 roi units out, trained without a word)
        (lambda t: setattr(t, "roi", np.array([0, 0, 2, 2], np.int32)),
         r"points start far from their roi 0,0,2,2 \(e.g. at [\d.]+, [\d.]+\), where the grid "
         r"is seeded: the roi or the points edited\?"),
    ],
)  # fmt: skip
def test_tracks_that_cannot_be_of_their_clip_are_refused(
    tiny: Tiny, tmp_path: Path, edit, message: str
) -> None:
    tracks = tmp_path / "tracks"
    shutil.copytree(tiny.tracks, tracks)
    clip = load_dataset(tiny.data).clips[0]
    path = tracks_path(tracks, clip.material, clip.clip_id)
    result = TrackResult.load(path)
    edit(result)
    result.save(path)
    with pytest.raises(GmvhError, match=message) as err:
        load_track_input(tracks, clip)
    assert err.value.where == str(path)


def test_one_clips_tracks_copied_over_anothers_are_refused(tiny: Tiny, tmp_path: Path) -> None:
    """A tracks.npz copied over another clip's of the same frames was trained as the other's
    (the data set's fingerprint check samples 5 clips; the tracks name their clip)."""
    tracks = tmp_path / "tracks"
    shutil.copytree(tiny.tracks, tracks)
    a, b = load_dataset(tiny.data).clips[:2]
    assert a.meta.n_frames == b.meta.n_frames
    load_track_input(tracks, b)  # (its own tracks read)
    own = TrackResult.load(tracks_path(tracks, a.material, a.clip_id))
    own.config["clip"] = a.key  # (as `gmvh track` names it; this fixture's tracks are made)
    own.save(tracks_path(tracks, b.material, b.clip_id))
    with pytest.raises(GmvhError, match=f"the tracks of clip {a.key}, not of {b.key}: another "
                       "clip's tracks put in its place") as err:  # fmt: skip
        load_track_input(tracks, b)
    assert err.value.where == str(tracks_path(tracks, b.material, b.clip_id))


def test_a_folder_in_place_of_a_tracks_file_is_named_as_one(tiny: Tiny, tmp_path: Path) -> None:
    """It was "tracks file not found (run `gmvh track` first)"."""
    tracks = tmp_path / "tracks"
    shutil.copytree(tiny.tracks, tracks)
    clip = load_dataset(tiny.data).clips[0]
    path = tracks_path(tracks, clip.material, clip.clip_id)
    path.unlink()
    path.mkdir()
    with pytest.raises(GmvhError, match=r"a folder, not a tracks file \(remove it") as err:
        load_track_input(tracks, clip)
    assert err.value.where == str(path)


def test_tracks_of_no_steps_are_named_as_such(tmp_path: Path) -> None:
    """Tracks of 0 steps were "the force window 'tracked' needs the clip's tracked frames",
    naming the clip."""
    empty = np.zeros((2, 0, R, N), np.float32)
    result = TrackResult(
        points=empty, visible=np.zeros((0, R, N), bool), frame_index=np.zeros(0, np.int32),
        row_start_step=np.zeros(R, np.int32), fb_error=empty[0], app_error=empty[0],
        roi=np.array([5, 2, 54, 44], np.int32), config={"backend": "test"},
    )  # fmt: skip
    with pytest.raises(GmvhError, match=r"holds 0 time steps"):
        result.save(tmp_path / "tracks.npz")
    assert not (tmp_path / "tracks.npz").exists()


def test_an_edited_steps_in_a_tracks_config_is_refused(tiny: Tiny, tmp_path: Path) -> None:
    """A tracks.npz whose config says other steps or another grid than its points hold was
    read as tracked so; now named, where the tracks are read."""
    clip = load_dataset(tiny.data).clips[0]
    path = tracks_path(tiny.tracks, clip.material, clip.clip_id)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    _, t, r, n = arrays["points"].shape
    config = {**json.loads(str(arrays["config_json"])), "steps": t, "grid_cols": n,
              "grid_rows": r - 2, "extra_rows": 2}  # (as `gmvh track` writes them)  # fmt: skip

    def saved(name: str, cfg: dict) -> Path:
        out = tmp_path / f"{name}.npz"
        np.savez(out, **{**arrays, "config_json": np.array(json.dumps(cfg))})
        return out

    assert TrackResult.load(saved("as_made", config)).points.shape == (2, t, r, n)
    for key, value, said in (("steps", t + 5, f"steps {t + 5} where the points hold {t}"),
                             ("grid_cols", n - 1, f"grid_cols {n - 1} where the points hold {n}"),
                             ("extra_rows", 3, f"grid_rows \\+ extra_rows {r + 1} where the "
                              f"points hold {r}")):  # fmt: skip
        with pytest.raises(GmvhError, match=f"its config says {said} \\(the config or the"):
            TrackResult.load(saved(key, {**config, key: value}))
