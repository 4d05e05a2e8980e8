"""Contracts of the data split, the model inputs, `gmvh evaluate`'s scores and report and the
training config that a mutation test of data.py, evaluate.py, report.py and config.py found
unchecked."""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from conftest import CLIPS, N, R, T, Tiny, _three_rows

import gmvh_core.learn.evaluate as evaluate_mod
from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import TrainConfig, make_config
from gmvh_core.learn.data import (
    Split,
    _file_digest,
    bed_of,
    clip_frames,
    featurize_tracks,
    force_span,
    load_examples,
    load_frame_examples,
    make_split,
)
from gmvh_core.learn.evaluate import (
    CLASSIFIER,
    ablation,
    evaluate_run,
    material_mean,
    score_classifier,
    score_force_run,
)
from gmvh_core.learn.report import report_markdown
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import train_run
from gmvh_core.recording import ClipMeta, load_dataset
from gmvh_core.tracking.result import TrackResult, tracks_path

# ---------------------------------------------------------------- the split


def _bed_dataset(beds: list[str], materials: tuple[str, ...] = ("a", "b")) -> Any:
    """A stand-in data set: each material's clip c<i> lies on settled bed beds[i]."""
    mats = {
        m: [
            SimpleNamespace(
                key=f"{m}/c{i:02d}",
                meta=SimpleNamespace(
                    has_force=True, extra={"bed": b}, clip_id=f"c{i:02d}", source="synthetic"
                ),
            )  # fmt: skip
            for i, b in enumerate(beds)
        ]
        for m in materials
    }
    return SimpleNamespace(root=Path("."), by_material=lambda: mats)


def _parts(split: Split, mat: str) -> tuple[list[str], list[str], list[str]]:
    return tuple(  # type: ignore[return-value]
        [k for k in getattr(split, p) if k.startswith(mat + "/")] for p in ("train", "val", "test")
    )


def _bed(key: str, beds: list[str]) -> str:
    return beds[int(key.split("/c")[1])]


@pytest.mark.parametrize(
    ("beds", "val_frac", "test_frac", "want"),
    [
        # 10 clips on 5 beds; 1 val + 3 test asked: two beds (4 clips) held, 1/4 of them val
        ([f"b{i % 5}" for i in range(10)], 0.1, 0.3, (6, 1, 3)),
        # 20 clips on 10 beds; 2 val + 1 test asked: two beds held, 4 * 0.1/0.11 rounds to 4,
        # but the test part keeps one clip
        ([f"b{i % 10}" for i in range(20)], 0.1, 0.01, (16, 3, 1)),
    ],
)
def test_a_split_by_bed_divides_the_held_beds_in_the_asked_ratio(
    beds: list[str], val_frac: float, test_frac: float, want: tuple[int, int, int]
) -> None:
    """split_by "bed": the held-out beds' clips go to val and test in val_frac : test_frac,
    each part keeping at least one clip, and no held-out clip shares a bed with training."""
    for seed in range(3):
        split = make_split(_bed_dataset(beds), [], seed=seed, val_frac=val_frac,
                           test_frac=test_frac, split_by="bed")  # fmt: skip
        assert split.split_by == "bed"
        for mat in ("a", "b"):
            train, val, test = _parts(split, mat)
            assert (len(train), len(val), len(test)) == want, (seed, mat)
            assert not {_bed(k, beds) for k in val + test} & {_bed(k, beds) for k in train}


def test_a_split_by_bed_never_holds_out_every_bed() -> None:
    """Two beds of 2 and 1 clips, 2 clips asked to be held out: holding out both beds would
    leave nothing to train on, so such a material is split by clip; every material trains."""
    beds = ["x", "x", "y"]
    for seed in range(8):
        split = make_split(_bed_dataset(beds), [], seed=seed, split_by="bed")
        for mat in ("a", "b"):
            train, val, test = _parts(split, mat)
            assert (len(train), len(val), len(test)) == (1, 1, 1), (seed, mat)


def test_a_split_by_bed_holds_out_at_most_twice_the_asked_clips() -> None:
    """A bed of 5 of a material's 8 clips, where 2 are asked to be held out, is not held out
    (more than twice the ask): that material is split by clip instead."""
    beds = ["A"] * 5 + ["B"] + ["C"] * 2
    for seed in range(8):
        split = make_split(_bed_dataset(beds), [], seed=seed, split_by="bed")
        for mat in ("a", "b"):
            _, val, test = _parts(split, mat)
            assert 2 <= len(val + test) <= 4, (seed, mat)


def test_a_small_fraction_still_takes_one_clip() -> None:
    """10% (or 5%) of 6 clips rounds to 0 or 1: val and test each take at least one clip."""
    split = make_split(_bed_dataset([f"b{i}" for i in range(6)]), [], seed=0, val_frac=0.05,
                       test_frac=0.05, split_by="clip")  # fmt: skip
    for mat in ("a", "b"):
        assert [len(p) for p in _parts(split, mat)] == [4, 1, 1]


def test_seen_materials_leave_out_the_unseen_ones() -> None:
    """Split.seen_materials: the materials of train, val and test, not the held-out ones."""
    split = Split(train=["a/c0"], val=["b/c0"], test=["a/c1"], unseen=["z/c0"])
    assert split.seen_materials == ["a", "b"]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"split_by": "banana"}, "split_by must be 'bed', 'clip' or 'mixed', not 'banana'"),
        ({"seed": "3"}, "seed must be a whole number, not '3'"),
        ({"unseen_materials": [1]}, "unseen_materials must be a list of material names"),
        ({"test": ["sand/c00/x"]}, "clips must be named MATERIAL/CLIP"),
    ],
)
def test_a_split_json_with_a_bad_field_is_refused(
    tmp_path: Path, edit: dict[str, Any], message: str
) -> None:
    """Split.load names the file and the field of a split.json it cannot read back."""
    path = Split(train=["sand/c01"], val=["sand/c02"], test=["sand/c03"]).save(tmp_path / "s.json")
    path.write_text(json.dumps({**json.loads(path.read_text()), **edit}))
    with pytest.raises(GmvhError, match=re.escape(message)) as err:
        Split.load(path)
    assert str(path) in str(err.value)


def test_only_simulated_clips_have_a_bed_by_their_index() -> None:
    """bed_of: clip c<i> of a simulated set with B beds lies on bed i % B; a real recording's
    index says nothing of its bed."""
    extra = {"sim_config": {"beds_per_material": 3}}

    def clip(source: str) -> Any:
        return SimpleNamespace(meta=SimpleNamespace(extra=extra, clip_id="c04", source=source))

    assert bed_of(clip("synthetic")) == "index-1"
    assert bed_of(clip("real")) is None


# ---------------------------------------------------------------- the model inputs


def _result(pts: np.ndarray, visible: np.ndarray, roi: list[int]) -> TrackResult:
    t, r, n = visible.shape
    return TrackResult(
        points=pts.astype(np.float32), visible=visible, frame_index=np.arange(t, dtype=np.int32),
        row_start_step=np.zeros(r, np.int32), fb_error=np.zeros((t, r, n), np.float32),
        app_error=np.zeros((t, r, n), np.float32), roi=np.array(roi), config={},
    )  # fmt: skip


_META = ClipMeta(clip_id="c", material="m", source="synthetic", fps=10, width=200, height=100,
                 n_frames=1, phase_start_s=0.0, phase_end_s=0.1)  # fmt: skip


def test_tracks_without_a_roi_are_scaled_over_the_whole_frame() -> None:
    """An empty ROI (w, h <= 0) scales over the frame from its corner: (150, 25) in a
    200 x 100 frame is (0.5, -0.5), wherever the ROI's x, y pointed."""
    pts = np.array([[[[150.0]]], [[[25.0]]]])  # 2 T=1 R=1 N=1
    x = featurize_tracks(_result(pts, np.ones((1, 1, 1), bool), [20, 10, 0, 0]), _META)
    np.testing.assert_allclose(x[:, 0, 0, 0], [0.5, -0.5, 1.0], atol=1e-6)


def test_a_visible_point_at_nan_is_masked_not_nan() -> None:
    """featurize_tracks is never NaN: a point marked visible whose position is NaN counts as
    not alive (mask 0, position 0)."""
    pts = np.array([[[[np.nan, 60.0]]], [[[10.0, 50.0]]]])
    x = featurize_tracks(_result(pts, np.ones((1, 1, 2), bool), [0, 0, 200, 100]), _META)
    assert np.isfinite(x).all()
    np.testing.assert_array_equal(x[:, 0, 0, 0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(x[:, 0, 0, 1], [-0.4, 0.0, 1.0], atol=1e-6)


def test_a_subset_keeps_each_clips_own_force(tiny: Tiny) -> None:
    """Examples.subset picks the same clips' inputs, forces, materials and keys."""
    keys = [c.key for c in load_dataset(tiny.data).clips[:3]]
    ex = load_examples(tiny.data, tiny.tracks, keys, force_window="phase")
    sub = ex.subset([2, 0])
    assert sub.keys == [keys[2], keys[0]] and sub.materials == [ex.materials[2], ex.materials[0]]
    np.testing.assert_array_equal(sub.x, ex.x[[2, 0]])
    np.testing.assert_array_equal(sub.force, ex.force[[2, 0]])


def test_a_tracked_force_window_needs_two_tracked_frames(tiny: Tiny) -> None:
    """force_span "tracked" spans the first to the last tracked frame: one frame spans
    nothing, and the clip is named."""
    clip = load_dataset(tiny.data).clips[0]
    with pytest.raises(GmvhError, match="'tracked' needs the clip's tracked frames") as err:
        force_span(clip, "tracked", np.array([3]))
    assert str(clip.path) in str(err.value)


def test_the_odd_shape_is_named_even_when_its_clip_comes_first(tiny: Tiny, tmp_path: Path) -> None:
    """load_examples names the clip whose tracks differ from the others' shape, even if it is
    the first one read."""
    tracks = shutil.copytree(tiny.tracks, tmp_path / "tracks")
    keys = [c.key for c in load_dataset(tiny.data).clips[:3]]
    t = _three_rows()
    odd = tracks_path(tracks, *keys[0].split("/"))
    t.save(odd)
    with pytest.raises(GmvhError, match=re.escape(f"shape {(T, 3, N)} (T, R, N), the other 2 "
                                                  f"clips {(T, R, N)}")) as err:  # fmt: skip
        load_examples(tiny.data, tracks, keys, force_window="phase")
    assert str(odd) in str(err.value)


def test_the_video_digest_sees_a_change_in_the_middle_or_in_place(tmp_path: Path) -> None:
    """_file_digest (the frame cache's tag of a video) changes when a byte in the middle of a
    3 MiB file changes, and when the file is rewritten in place at the same size."""
    path = tmp_path / "video.mp4"
    data = bytearray(3 << 20)
    path.write_bytes(bytes(data))
    before = _file_digest(path)
    data[len(data) // 2] = 1
    other = tmp_path / "other.mp4"
    other.write_bytes(bytes(data))
    assert _file_digest(other) != before
    st = path.stat()
    path.write_bytes(bytes(data))  # (same size, new content)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert _file_digest(path) != before


def test_the_if_input_is_the_first_phase_frame_scaled_to_unit_range(
    tiny: Tiny, tmp_path: Path
) -> None:
    """load_frame_examples: x is the cached frames v in [0, 255] as v / 127.5 - 1, and with
    first_only the phase's first frame alone."""
    clip = load_dataset(tiny.data).clips[0]
    frames = clip_frames(clip, 4, 16, 12, tmp_path / "cache").astype(np.float64)
    for first_only, want in ((False, frames), (True, frames[:1])):
        ex = load_frame_examples(tiny.data, [clip.key], 4, 16, 12, tmp_path / "cache",
                                 need_force=False, first_only=first_only)  # fmt: skip
        assert ex.x.shape == (1, 1, len(want), 12, 16)
        np.testing.assert_allclose(ex.x[0, 0], want / 127.5 - 1.0, atol=1e-6)
    assert not np.array_equal(frames[0], frames[-1])  # (the first is not any frame)


# ---------------------------------------------------------------- gmvh evaluate


@pytest.fixture(scope="module")
def evaluated(tiny: Tiny, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A tiny run evaluated with its baselines (one force scaling): its folder, metrics.json."""
    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), unseen=["litter"],
                      epochs=1, batch_size=4)  # fmt: skip
    run = train_run(cfg, tmp_path_factory.mktemp("evaluated") / "run")
    path = evaluate_run(run, baselines=True, both_norms=False, figures=False)
    return run, json.loads(path.read_text())


def test_per_material_scores_are_the_mean_and_std_of_each_clips_mse(
    evaluated: tuple[Path, dict],
) -> None:
    """metrics.json's <part>_per_material: mean, standard deviation and count of the
    normalized-force MSE of each material's clips; train_minutes the history's seconds / 60."""
    run_dir, metrics = evaluated
    run = load_run(run_dir)
    for part in ("test", "unseen"):
        ex = run.examples(getattr(run.split, part))
        err = ((run.predict(ex.x) - run.normalize_force(ex.force)) ** 2).mean(axis=1)
        got = metrics["main"][f"{part}_per_material"]
        assert set(got) == set(ex.materials)
        for mat, v in got.items():
            mine = err[[m == mat for m in ex.materials]]
            assert v["clips"] == len(mine) == (1 if part == "test" else CLIPS)
            assert v["mean"] == pytest.approx(mine.mean(), rel=1e-5)
            assert v["std"] == pytest.approx(mine.std(), rel=1e-4, abs=1e-9)
    seconds = json.loads((run_dir / "history.json").read_text())["train_seconds"]
    assert metrics["main"]["train_minutes"] == pytest.approx(seconds / 60)
    # a run sent without its history.json: its time and epochs are not known (were 0 and 0)
    history = (run_dir / "history.json").read_bytes()
    try:
        (run_dir / "history.json").unlink()
        row = score_force_run(load_run(run_dir))
    finally:
        (run_dir / "history.json").write_bytes(history)
    assert row["train_minutes"] is None and row["epochs"] is None


def test_the_classifier_scores_its_test_accuracy_against_chance(
    evaluated: tuple[Path, dict],
) -> None:
    """metrics.json's classifier: the share of test clips whose largest logit is their
    material, and chance 1 / (seen materials)."""
    run_dir, metrics = evaluated
    cls = load_run(run_dir / "ablations" / CLASSIFIER)
    ex = cls.examples(cls.split.test)
    logits = cls.predict(ex.x, ex.force)  # B C
    hits = [
        cls.classes[int(np.argmax(row))] == m for row, m in zip(logits, ex.materials, strict=True)
    ]
    got = metrics["classifier"]
    assert got["chance"] == pytest.approx(1 / 3) and got["classes"] == [
        "macaroni",
        "millet",
        "sand",
    ]
    assert got["test_accuracy"] == pytest.approx(sum(hits) / len(hits))
    # (3 test clips of 3 classes: scored on 6 clips, a clip's logits are not a class's)
    cls.split = replace(cls.split, test=cls.split.test + cls.split.val)
    ex = cls.examples(cls.split.test)
    logits = cls.predict(ex.x, ex.force)
    hits = [
        cls.classes[int(np.argmax(row))] == m for row, m in zip(logits, ex.materials, strict=True)
    ]
    assert len(hits) == 6
    assert score_classifier(cls)["test_accuracy"] == pytest.approx(sum(hits) / len(hits))


def test_each_method_is_compared_to_if_by_its_mse_over_ifs(evaluated: tuple[Path, dict]) -> None:
    """comparison[norm][model][part_ratio_to_if] = the model's MSE / IF's (None where the
    model has none: the label oracle on unseen clips)."""
    row = evaluated[1]["comparison"]["clip"]
    assert set(row) == {"if", "vf", "points", "points_path", "mean_curve", "material_mean"}
    for model, s in row.items():
        for part in ("test", "unseen"):
            if s[f"{part}_mse"] is None:
                assert s[f"{part}_ratio_to_if"] is None
                continue
            want = s[f"{part}_mse"] / row["if"][f"{part}_mse"]
            assert s[f"{part}_ratio_to_if"] == pytest.approx(want), (model, part)
    assert row["vf"]["test_ratio_to_if"] != 1.0


def test_metrics_hold_the_papers_numbers_and_whether_training_finished(
    evaluated: tuple[Path, dict],
) -> None:
    """metrics.json's paper: Zhang et al.'s test / unseen MSE of each method (PAPER.md:
    IF 0.1431 / 0.1982, VF 0.1711 / 0.2134, points 0.1368 / 0.1609)."""
    metrics = evaluated[1]
    assert metrics["paper"] == {
        "if": {"test_mse": 0.1431, "unseen_mse": 0.1982},
        "vf": {"test_mse": 0.1711, "unseen_mse": 0.2134},
        "points": {"test_mse": 0.1368, "unseen_mse": 0.1609},
    }
    assert metrics["training_finished"] is True


def test_evaluate_refuses_a_baseline_run(evaluated: tuple[Path, dict]) -> None:
    """gmvh evaluate scores a tracked-points run; given an IF run it says so."""
    with pytest.raises(GmvhError, match="evaluate a tracked-points run, not a 'if' run"):
        evaluate_run(evaluated[0] / "ablations" / "if_clip", baselines=False, figures=False)


def test_a_sweep_size_below_two_is_refused_before_anything_trains(tmp_path: Path) -> None:
    """evaluate_run: a latent size under 2 in the sweep is refused at once (Python API; the
    CLI's --sweep says so itself), before the run is even read."""
    with pytest.raises(GmvhError, match="latent sizes of the sweep must be at least 2, not 1"):
        evaluate_run(tmp_path / "no-run", sweep=[4, 1])


def test_a_finished_ablation_asked_for_more_patience_is_resumed(
    evaluated: tuple[Path, dict], monkeypatch: pytest.MonkeyPatch
) -> None:
    """ablation: a finished run is reused at the same patience and resumed at a higher one."""
    main = load_run(evaluated[0])
    ablation(main, "if_patience", model="if", patience=3)
    calls: list[bool] = []
    real = evaluate_mod.train_run

    def spy(cfg: TrainConfig, out: Path, resume: bool = False, **kw: Any) -> Path:
        calls.append(resume)
        return real(cfg, out, resume=resume, **kw)

    monkeypatch.setattr(evaluate_mod, "train_run", spy)
    ablation(main, "if_patience", model="if", patience=3)
    assert calls == []
    ablation(main, "if_patience", model="if", patience=5)
    assert calls == [True]


def test_an_ablation_on_another_split_is_refused(evaluated: tuple[Path, dict]) -> None:
    """ablation: a reused run whose split.json is not the main run's is refused, naming it."""
    main = load_run(evaluated[0])
    path = main.path / "ablations" / "if_clip" / "split.json"
    text = path.read_text()
    d = json.loads(text)
    d["train"][0], d["val"][0] = d["val"][0], d["train"][0]
    path.write_text(json.dumps(d))
    try:
        with pytest.raises(GmvhError, match="ablation split differs") as err:
            ablation(main, "if_clip", model="if", force_norm="clip")
        assert str(path) in str(err.value)
    finally:
        path.write_text(text)


def test_the_label_oracle_predicts_each_materials_mean_training_curve() -> None:
    """material_mean: each test clip is predicted its material's mean training curve, on the
    training set's scale (dataset: train 0 .. 4 N)."""
    main: Any = SimpleNamespace(split=SimpleNamespace(train=["a/1", "a/2", "b/1"],
                                                      test=["a/3", "b/2"]))  # fmt: skip
    train = np.array([[0.0, 4.0], [2.0, 4.0], [4.0, 0.0]])
    test = np.array([[8.0, 4.0], [4.0, 2.0]])
    got = material_mean(main, train, test, "dataset")
    # normalized: a's curves [-1, 1], [0, 1] (mean [-0.5, 1]), b's [1, -1]; test [3, 1], [1, 0]
    assert got["test_mse"] == pytest.approx((3.5**2 + 0 + 0 + 1**2) / 4)
    assert got["unseen_mse"] is None and got["model"] == "material_mean"


# ---------------------------------------------------------------- the report


def test_the_report_prints_each_number_in_its_column() -> None:
    """report.md from metrics.json: 4 decimals, n/a for a missing number, per-material mean
    before std, test before unseen, each sweep size's epochs; metrics made before force_window
    and split_by were recorded read as the whole phase, split by clip."""
    metrics = {
        "run": "/r", "paper": {},
        "main": {"force_norm": "clip", "latent_dim": 4, "test_mse": 0.123456, "unseen_mse": None,
                 "test_per_material": {"sand": {"mean": 0.5, "std": 0.25, "clips": 2}}},
        "comparison": {"clip": {"if": {
            "test_mse": 0.2, "unseen_mse": 0.3, "test_ratio_to_if": 1.0, "unseen_ratio_to_if": 1.0,
            "train_minutes": 0.5, "ms_per_case": 2.0}}},
        "latent_sweep": {"2": {"val_mse": 0.01, "epochs": 7}},
    }  # fmt: skip
    lines = report_markdown(metrics).splitlines()
    main = (
        "Tracked points, force scaled per clip over the whole phase, latent 4: test MSE "
        "0.1235, unseen MSE n/a (each the mean over the clips, not over the materials)."
    )
    assert main in lines
    assert lines[
        lines.index("| material | split | MSE mean | sd (population) | clips |") - 2
    ].startswith("Seen materials split by clip: test clips may share")
    assert "| sand | test | 0.5000 | 0.2500 | 2 |" in lines
    assert "| if | 0.2000 | 0.3000 | 1.0000 | 1.0000 | 0.5000 | 2.0000 |" in lines
    assert "| 2 | 0.0100 | 7 |" in lines


# ---------------------------------------------------------------- the config


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"patience": 0}, "patience must be >= 1, not 0"),
        ({"input_shape": [3, 155, 49]}, "input_shape must be [C, T, R, N], not [3, 155, 49]"),
        # (make_config took any type: epochs "5" was a TypeError, 4.5 and True were taken)
        ({"epochs": "5"}, "config key 'epochs' must be int, not '5'"),
        ({"latent_dim": 4.5}, "config key 'latent_dim' must be int, not 4.5"),
        ({"seed": True}, "config key 'seed' must be int, not True"),
        # (a negative fraction drew clips; val 0.5 + test 0.5 said "too few clips (need >= 3)")
        ({"val_frac": -0.3}, "val_frac and test_frac must be >= 0 with a sum below 1"),
        ({"val_frac": 0.5, "test_frac": 0.5}, "must be >= 0 with a sum below 1 (the rest"),
    ],
)
def test_a_config_out_of_range_is_refused(changes: dict[str, Any], message: str) -> None:
    """TrainConfig.validate names the field and its value."""
    with pytest.raises(GmvhError, match=re.escape(message)):
        make_config("tiny", **changes)


def test_a_learning_rate_of_zero_is_a_config() -> None:
    """lr: a finite number >= 0 (0 freezes the weights, as a control may)."""
    assert make_config(lr=0.0).lr == 0.0


def test_config_json_with_an_unknown_key_is_refused() -> None:
    """TrainConfig.from_json names the keys it does not know, and the file."""
    with pytest.raises(GmvhError, match="unknown config keys: colour, size") as err:
        TrainConfig.from_json(
            {**TrainConfig().to_json(), "size": 1, "colour": 2}, "RUN/config.json"
        )
    assert "RUN/config.json" in str(err.value)


def test_make_config_takes_a_path_and_one_unseen_name() -> None:
    """make_config: a script's Path is stored as the CLI's str (config.json is JSON), and one
    unseen name is a list of one, not of its letters."""
    cfg = make_config("tiny", data=Path("/d/data"), tracks=Path("/d/tracks"), unseen="rice")
    assert (cfg.data, cfg.tracks, cfg.unseen) == ("/d/data", "/d/tracks", ["rice"])
    json.dumps(cfg.to_json())
    # a name given twice (--unseen rice --unseen rice) is held out once, in the order given
    assert make_config("tiny", unseen=["sand", "rice", "sand"]).unseen == ["sand", "rice"]


def test_a_cut_tracks_file_is_named_when_its_tracked_frames_are_read(tmp_path: Path) -> None:
    """The IF, VF and classifier inputs read a clip's tracked frames from its tracks file: a
    cut file was a zipfile.BadZipFile traceback, not a one-line error naming it."""
    from gmvh_core.learn.data import tracked_frame_index
    from gmvh_core.tracking.result import tracks_path

    path = tracks_path(tmp_path, "sand", "c0001")
    path.parent.mkdir(parents=True)
    np.savez(path, frame_index=np.arange(40))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    clip = SimpleNamespace(material="sand", clip_id="c0001")
    with pytest.raises(GmvhError, match=r"unreadable tracks \(") as err:
        tracked_frame_index(tmp_path, clip)  # type: ignore[arg-type]
    assert err.value.where == str(path)


def test_make_config_takes_numpy_numbers_as_pythons() -> None:
    """A script's `for seed in np.arange(3)` gave make_config np.int64 seeds, taken before its
    type checks and to be taken still: as Python numbers, so config.json holds plain ones."""
    cfg = make_config("tiny", seed=np.int64(3), epochs=np.int64(2), val_frac=np.float32(0.25),
                      input_shape=list(np.array([3, 155, 49, 12])))  # fmt: skip
    assert (cfg.seed, cfg.epochs, cfg.input_shape) == (3, 2, [3, 155, 49, 12])
    assert type(cfg.seed) is int and type(cfg.val_frac) is float and cfg.val_frac == 0.25
    assert all(type(v) is int for v in cfg.input_shape)
    with pytest.raises(GmvhError, match="config key 'seed' must be int, not 2.5"):
        make_config("tiny", seed=np.float64(2.5))
