"""Contracts of `gmvh embed`'s latents and calibration counts and of `gmvh analyze`'s OOD and
density-only reports that the other tests left unchecked (each test names the one it holds)."""

from __future__ import annotations

import copy
import json
import math
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from analysis_helpers import DEPTH_M, UNSEEN, WET, TinyRun, write_material_clip

import gmvh_core.analysis.analyze as A
import gmvh_core.learn.run as R
from gmvh_core.analysis.analyze import (
    AnalyzeConfig,
    _clean,
    analyze,
    density_only_groups_report,
    own_ood_report,
)
from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration, CalibrationConfig
from gmvh_core.analysis.embed import (
    Embedding,
    _fresh_calibration,
    by_material_path,
    calibrate,
    check_own_latents,
    embed_external,
    embed_keys,
    embed_run,
    external_latents_path,
    latents_csv,
    load_known,
    rank_from_file,
    read_latents,
    run_embed,
)
from gmvh_core.analysis.known import Known
from gmvh_core.errors import GmvhError
from gmvh_core.learn.run import load_run
from gmvh_core.recording import init_dataset
from gmvh_core.tracking.result import TrackResult, meta_inputs, tracks_path

# --- read_latents, where the latents of another data set go -----------------------------------


def test_latent_columns_out_of_order_are_refused(tmp_path: Path) -> None:
    """A latents header whose columns are not z0, z1, ... is refused, naming what it has."""
    path = tmp_path / "latents.csv"
    path.write_text("clip,material,split,z0,z2\na/c00,a,train,0.1,0.2\n")
    with pytest.raises(GmvhError, match=r"latent columns must be z0\.\.z1, got z0,z2") as exc:
        read_latents(path)
    assert str(exc.value).startswith(f"{path}: ")


def test_a_header_without_the_split_column_is_refused(tmp_path: Path) -> None:
    """A latents header must start clip,material,split: another third column is refused."""
    path = tmp_path / "latents.csv"
    path.write_text("clip,material,part,z0,z1\na/c00,a,train,0.1,0.2\n")
    with pytest.raises(GmvhError, match="header must be clip,material,split,z0,z1"):
        read_latents(path)


def test_the_latents_of_data_given_as_a_dot_are_named_after_its_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gmvh embed RUN --data .` writes latents_<the folder's name>.csv, not latents_.csv."""
    beach = tmp_path / "beach"
    beach.mkdir()
    monkeypatch.chdir(beach)
    assert external_latents_path(tmp_path / "run", ".") == tmp_path / "run" / "latents_beach.csv"


def test_a_data_set_named_by_material_gets_latents_that_are_not_the_runs_means(
    tmp_path: Path,
) -> None:
    """`--data by_material...` writes latents_data_by_material...csv, never a name that reads
    as (or whose means would replace) the run's own latents_by_material.csv."""
    run = tmp_path / "run"
    lat = external_latents_path(run, tmp_path / "by_material")
    assert lat == run / "latents_data_by_material.csv"
    assert by_material_path(lat) == run / "latents_by_material_data_by_material.csv"
    assert external_latents_path(run, tmp_path / "beach") == run / "latents_beach.csv"


# --- embed: the checks and counts of a run's own embedding -------------------------------------


def test_the_collapse_check_reads_the_seen_train_clips_alone() -> None:
    """Seen-train latents all at one point are refused even when val/test clips differ."""
    mats = ["a", "a", "b", "b", "a", "b"]
    splits = ["train"] * 4 + ["val", "test"]
    raw = np.array([[1.0, 2.0]] * 4 + [[0.0, 5.0], [3.0, -1.0]], dtype=np.float32)
    keys = [f"{m}/c{k:02d}" for k, m in enumerate(mats)]
    emb = Embedding(keys, mats, splits, raw, np.zeros(6), np.zeros(6))
    with pytest.raises(GmvhError, match="the latent is the same for all 4 seen-train clips"):
        check_own_latents(emb, "RUN")


@dataclass
class Own:
    """The tiny run's own embedding and its calibration."""

    emb: Embedding
    known: Known
    cal: Calibration
    split: dict[str, list[str]]


@pytest.fixture(scope="module")
def own(tiny_run: TinyRun) -> Own:
    emb = embed_run(load_run(tiny_run.run))
    known = load_known(tiny_run.data, None)
    split = json.loads((tiny_run.run / "split.json").read_text())
    return Own(emb, known, calibrate(emb, known, CalibrationConfig()), split)


def test_held_out_beds_of_two_materials_are_two_beds(own: Own) -> None:
    """Beds are counted per material: two materials' beds of one name are not one bed."""
    held = own.split["val"] + own.split["test"]
    one_name = replace(own.emb, beds=["bed0"] * len(own.emb.keys))
    o = calibrate(one_name, own.known, CalibrationConfig()).ood_score
    assert o is not None
    assert o.n_heldout_beds == len({k.split("/")[0] for k in held}) > 1


def test_a_clip_of_unknown_depth_has_a_nan_depth(tiny_run: TinyRun, tmp_path: Path) -> None:
    """A clip whose meta.json gives no probe depth is embedded with depth NaN, not 0 m."""
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(tiny_run.data / "dataset.json", data)
    keys = ["bean/c04", "fine/c00"]
    for key in keys:
        shutil.copytree(tiny_run.data / key, data / key)
    meta_path = data / keys[0] / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "depth_m": None}))
    tracks = tmp_path / "tracks"  # (tracks of the edited clip, as tracking it again makes them)
    shutil.copytree(tiny_run.tracks, tracks)
    edited = TrackResult.load(tracks_path(tracks, *keys[0].split("/")))
    edited.config["meta_inputs"] = meta_inputs(data / keys[0])
    edited.save(tracks_path(tracks, *keys[0].split("/")))
    run = load_run(tiny_run.run)
    emb = embed_keys(run, keys, ["external"] * 2, str(data), str(tracks))
    assert math.isnan(emb.depth_m[0]) and emb.depth_m[1] == DEPTH_M


def test_pairs_notes_count_the_seen_materials_alone(
    own: Own, tiny_run: TinyRun, tmp_path: Path
) -> None:
    """`gmvh pairs` says how many of the seen (ranked) materials have a mark, not of all."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    (run / "latents.csv").write_text(latents_csv(own.emb, own.cal.normalize(own.emb.raw)))
    seen = sorted({k.split("/")[0] for k in own.split["train"]})
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({seen[0]: {"size": "small"}}))
    _, _, notes = rank_from_file(run, marks, None)
    assert f"size: 1 of the {len(seen)} ranked materials have a size" in notes[0]


# --- analyze: the OOD report of the run's own clips --------------------------------------------


def _non_train_counts(split: dict[str, list[str]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for part in ("val", "test", "unseen"):
        for key in split[part]:
            counts[key.split("/")[0]] = counts.get(key.split("/")[0], 0) + 1
    return counts


def test_own_ood_report_scores_every_clip_but_the_seen_train_ones(own: Own) -> None:
    """ood_own holds the val/test clips of seen materials and every clip of unseen ones."""
    rep = own_ood_report(own.emb, own.cal)
    assert {n: len(s) for n, s in rep["clip_scores"].items()} == _non_train_counts(own.split)
    assert {n for n, k in rep["kind"].items() if k == "unseen"} == set(UNSEEN)


def test_a_clip_whose_tracking_failed_is_flagged_with_or_without_a_score(own: Own) -> None:
    """A tracking failure flags its clip: flag rates are 1 when every clip failed, both with
    the calibrated score and with the old latent-distance rule alone."""
    failed = replace(own.emb, alive=np.zeros(len(own.emb.keys)))
    names = set(_non_train_counts(own.split))
    rep = own_ood_report(failed, own.cal)
    assert rep["tracking_failed_rate"] == dict.fromkeys(names, 1.0)
    assert rep["flag_rate"] == dict.fromkeys(names, 1.0)
    assert rep["flag_rate_video"] == dict.fromkeys(names, 1.0)
    old = own_ood_report(failed, replace(own.cal, ood_score=None))
    assert old["flag_rate"] == dict.fromkeys(names, 1.0)


def test_a_clip_without_force_is_left_out_of_its_materials_median_force_part(own: Own) -> None:
    """One clip of a material with no force leaves the median of the others, not n/a."""
    assert own.emb.force_feats is not None
    feats = own.emb.force_feats.copy()
    first = {m: own.emb.materials.index(m) for m in UNSEEN}
    feats[list(first.values())] = np.nan
    rep = own_ood_report(replace(own.emb, force_feats=feats), own.cal)
    counts = _non_train_counts(own.split)
    for m in UNSEEN:
        assert rep["with_force"][m] == pytest.approx((counts[m] - 1) / counts[m])
        assert math.isfinite(rep["median_force_part"][m]), m


# --- analyze: density-only groups and the strict JSON -------------------------------------------


def test_chance_accuracy_is_one_over_the_groups_size() -> None:
    """A density-only group of three materials has a chance accuracy of 1/3."""
    rng = np.random.default_rng(1)
    mats = ["a"] * 4 + ["b"] * 4 + ["c"] * 4
    dens = {"a": 800.0, "b": 1200.0, "c": 2000.0}
    z = rng.normal(size=(12, 2))
    fd = np.log([dens[m] for m in mats])
    rep = density_only_groups_report(z, fd, mats, Known(density_kg_m3=dens), [["a", "b", "c"]])
    assert len(rep) == 1
    assert rep[0]["chance_accuracy"] == pytest.approx(1 / 3)
    assert rep[0]["force_assignment_accuracy"] == 1.0


def test_nan_inside_a_tuple_is_written_as_null() -> None:
    """properties.json is strict JSON: a NaN in a tuple (as in a list) becomes null."""
    cleaned = _clean({"pair": (1.0, math.nan), "rates": [math.nan, 0.5], "n": 3})
    assert cleaned == {"pair": [1.0, None], "rates": [None, 0.5], "n": 3}
    json.dumps(cleaned, allow_nan=False)


# --- analyze: what it checks first and the notes it writes -------------------------------------


def test_analyze_refuses_no_seeds_before_any_work(
    tiny_run: TinyRun, monkeypatch: pytest.MonkeyPatch
) -> None:
    """AnalyzeConfig(seeds=0) is refused before anything is embedded or trained."""
    monkeypatch.setattr(A, "embed_run", None)
    with pytest.raises(GmvhError, match="--seeds must be at least 1"):
        analyze(tiny_run.run, AnalyzeConfig(seeds=0))


def test_analyze_refuses_a_run_that_is_not_a_points_run(
    tiny_run: TinyRun, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run of another model is refused by name before anything is embedded."""
    run = R.load_run(tiny_run.run)
    run.cfg = replace(run.cfg, model="if")
    monkeypatch.setattr(R, "load_run", lambda _: run)
    monkeypatch.setattr(A, "embed_run", None)
    with pytest.raises(GmvhError, match="analyze needs a tracked-points run, not 'if'"):
        analyze(tiny_run.run, AnalyzeConfig(seeds=1))


def test_properties_json_and_md_keep_the_few_unseen_materials_note(
    tiny_run: TinyRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The note that 3 unseen materials rank little is written, not only logged."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    monkeypatch.setattr(A, "method_scores", lambda *_: {})  # (the seeds and controls train)
    analyze(run, AnalyzeConfig(seeds=1))
    names = ", ".join(sorted(UNSEEN))
    notes = json.loads((run / "properties.json").read_text())["notes"]
    assert len(notes) == 1 and notes[0].startswith(f"3 unseen materials ({names}): a rank")
    assert f"Note: 3 unseen materials ({names}): a rank" in (run / "properties.md").read_text()


def test_a_density_only_group_with_one_material_present_is_left_out() -> None:
    """A group of which the clips hold one material alone has nothing to tell apart."""
    z = np.arange(8.0).reshape(4, 2)
    known = Known(density_kg_m3={"a": 800.0, "b": 1600.0})
    assert density_only_groups_report(z, np.log([800.0] * 4), ["a"] * 4, known, [["a", "b"]]) == []


def test_a_clip_without_a_force_estimate_is_assigned_no_material() -> None:
    """A NaN force density counts as a miss, never as the group's first material."""
    z = np.array([[0.0, 1.0], [0.1, 1.1], [5.0, 5.0], [5.1, 5.2]])
    fd = np.array([math.nan, math.nan, math.log(1600.0), math.log(1600.0)])
    known = Known(density_kg_m3={"a": 800.0, "b": 1600.0})
    rep = density_only_groups_report(z, fd, ["a", "a", "b", "b"], known, [["a", "b"]])
    assert rep[0]["force_assignment_accuracy"] == 0.5
    assert rep[0]["video_nearest_centroid_accuracy"] == 1.0


def test_embed_data_reuses_a_calibration_only_of_its_settings_and_catalog(
    own: Own, tiny_run: TinyRun, tmp_path: Path
) -> None:
    """`gmvh embed RUN --data` keeps RUN's calibration only when it was made with the settings
    asked for and the catalog values the data set still has; else it is made again."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    path = run / CALIBRATION_NAME
    copy.deepcopy(own.cal).save(path)
    assert _fresh_calibration(run, CalibrationConfig()) is not None
    assert _fresh_calibration(run, CalibrationConfig(force_form="latent")) is None
    d = json.loads(path.read_text())
    seen = sorted(d["size_known"])[0]
    d["size_known"][seen] += 0.5  # (the catalog's value corrected since)
    path.write_text(json.dumps(d))
    assert _fresh_calibration(run, CalibrationConfig()) is None


def test_embed_data_names_the_by_material_file_it_wrote_at_out(
    own: Own, tiny_run: TinyRun, tmp_path: Path
) -> None:
    """With --data and --out X.csv, the per-material path said is X.by_material.csv."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    copy.deepcopy(own.cal).save(run / CALIBRATION_NAME)
    out, data = tmp_path / "ext.csv", tmp_path / "ext_data"
    shutil.copytree(tiny_run.data, data)  # (the run's own is refused as --data)
    res = run_embed(run, data, tiny_run.tracks, out=out)
    assert res.latents == out and res.by_material == tmp_path / "ext.by_material.csv"
    assert res.by_material.read_text().startswith("material,kind,n_clips,z0,")


def test_embed_data_refuses_tracks_made_for_another_data_set(
    tiny_run: TinyRun, tmp_path: Path
) -> None:
    """Tracks whose tracking.json names another data set are refused, not read by clip name."""
    other = tmp_path / "other"
    init_dataset(other)
    write_material_clip(other, "wet", 0, (3.0, 1000.0, "medium", "medium"), WET)
    tracks = tmp_path / "tracks"
    shutil.copytree(tiny_run.tracks, tracks)
    (tracks / "tracking.json").write_text(json.dumps({"data": str(tiny_run.data)}))
    with pytest.raises(GmvhError, match="these tracks are of the data set"):
        embed_external(load_run(tiny_run.run), other, tracks)


def test_a_density_only_group_without_any_force_has_no_force_accuracy() -> None:
    """With no clip's force density known (no force recorded, or no force law), the force
    accuracy read 0.000 in properties.md, worse than chance; it is not known (NaN: n/a)."""
    z = np.random.default_rng(0).normal(size=(8, 4))
    mats = ["a"] * 4 + ["b"] * 4
    known = Known(density_kg_m3={"a": 800.0, "b": 1600.0})
    (row,) = density_only_groups_report(z, np.full(8, np.nan), mats, known, [["a", "b"]])
    assert math.isnan(row["force_assignment_accuracy"])
    assert row["force_density_estimate_kg_m3"] == {} and row["chance_accuracy"] == 0.5
