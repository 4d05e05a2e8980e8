"""Reading a RUN folder: bad files give one line naming the file and the problem."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from wb_helpers import alter_a_force, other_recordings

from gmvh_core.errors import GmvhError
from workbench.demo_data import DemoRun
from workbench.sources import load_run_data, read_axis_pairs, read_chosen_pair, read_latents


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "header must be clip,material,split"),
        ("clip,material,split,a,b\nx,m,train,1,2\n", "latent columns must be z0..z1"),
        ("clip,material,split,z0,z1\n", "no clips in the latents file"),
        ("clip,material,split,z0,z1\nx,m,train,1,oops\n", "non-numeric latent"),
        ("clip,material,split,z0,z1\nx,m,train,1\n", "line 2 has 4 fields, not the header's 5"),
        ("clip,material,split,z0,z1\nx,m,train,1,nan\n", "clip x: latent not finite"),
        ("clip,material,split,z0,z1\nx,m,train,1,2\ny,m,train,-inf,2\n", "clip y: latent not"),
    ],
)
def test_bad_latents(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "latents.csv"
    path.write_text(text)
    with pytest.raises(GmvhError, match=message) as err:
        read_latents(path)
    assert str(path) in str(err.value)


def test_bad_axis_pairs(tmp_path: Path) -> None:
    path = tmp_path / "axis_pairs.json"
    path.write_text(json.dumps({"pairs": [{"i": 0}]}))
    with pytest.raises(GmvhError, match="bad pair entry"):
        read_axis_pairs(path)
    path.write_text(json.dumps({"chosen": [0, 1]}))
    with pytest.raises(GmvhError, match="expected a list of pairs"):
        read_axis_pairs(path)
    assert read_chosen_pair(path, 4) == (0, 1)
    bad = [([1, 1], "two different"), ([0, "1"], "two different"), (3, "two different"),
           ([0, 4], "outside the run's 4-D latent")]  # fmt: skip
    for chosen, message in bad:
        path.write_text(json.dumps({"chosen": chosen}))
        with pytest.raises(GmvhError, match=message):
            read_chosen_pair(path, 4)
    path.write_text(json.dumps({"pairs": []}))
    assert read_chosen_pair(path, 4) is None


def test_ranked_pairs_outside_the_latent_are_left_out(demo: DemoRun) -> None:
    """A ranking holding z9/z2 of a 4-D latent was listed as it was in the report and the
    panel (only the chosen pair was checked; found by a QA sweep)."""
    path = demo.run / "axis_pairs.json"
    raw = json.loads(path.read_text())
    good = len(raw["pairs"])
    raw["pairs"][0]["i"], raw["pairs"][1]["i"] = 9, -1
    path.write_text(json.dumps(raw))
    data = load_run_data(demo.run, with_model=False)
    assert data.latents is not None and len(data.axis_pairs) == good - 2
    assert all(0 <= p.i < data.latents.dim and 0 <= p.j < data.latents.dim
               for p in data.axis_pairs)  # fmt: skip
    assert any("2 pair(s) outside the run's 4-D latent (e.g. 9," in w for w in data.warnings)


def test_a_latents_file_lacking_clips_says_so(demo: DemoRun) -> None:
    """A latents.csv missing some of the run's clips was drawn with no word (found by a QA
    sweep): the clips off the map are said."""
    path = demo.run / "latents.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-3]) + "\n")
    gone = sorted(line.split(",")[0] for line in lines[-3:])
    data = load_run_data(demo.run, with_model=False)
    assert data.latents is not None and len(data.latents.keys) == len(lines) - 4
    said = [w for w in data.warnings if "latents.csv: no row for 3 of the run's clips" in w]
    assert len(said) == 1 and f"(e.g. {gone[0]})" in said[0]


def test_bad_run_folder(demo: DemoRun, tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="run folder not found"):
        load_run_data(tmp_path / "nothing")
    (demo.run / "config.json").write_text(json.dumps({"latent_dim": 4}))
    with pytest.raises(GmvhError, match="no 'data' path"):
        load_run_data(demo.run)
    with pytest.raises(GmvhError, match="no_tracks: tracks folder not found"):  # (a typo)
        load_run_data(demo.run, data=demo.data, tracks=tmp_path / "no_tracks", with_model=False)
    kept = load_run_data(demo.run, data=demo.data, tracks=tmp_path / "no_tracks",
                         with_model=False, tracks_from_session=True)  # fmt: skip
    assert kept.tracks is None  # a session's folder gone since: said, the session still opens
    assert any("the session's tracks folder" in w and "is not there" in w
               and "give --tracks" in w for w in kept.warnings)  # fmt: skip
    (tmp_path / "a_file").write_text("t_s\n")  # (a file there: said so, not "not there")
    kept = load_run_data(demo.run, data=demo.data, tracks=tmp_path / "a_file",
                         with_model=False, tracks_from_session=True)  # fmt: skip
    assert kept.tracks is None and any("a_file is a file, not a folder: no tracked points"
                                       in w for w in kept.warnings)  # fmt: skip
    run = load_run_data(demo.run, data=demo.data, with_model=False)  # the run names none
    assert run.tracks is None and any("no tracks folder" in w for w in run.warnings)
    assert run.load_tracks(run.dataset.clips[0]) is None


def test_tracks_of_one_data_set_are_never_shown_on_another(demo: DemoRun, tmp_path: Path) -> None:
    """Tracks are read by clip name: another data set's clips of the same names must not get
    them (the run's own tracks, or a tracks folder whose tracking.json names another set)."""
    import shutil

    other = other_recordings(demo.data, tmp_path / "phone_data")
    run = load_run_data(demo.run, data=other, with_model=False)
    assert run.tracks is None
    assert any("without --tracks: no tracked points shown" in w for w in run.warnings)
    tracks = tmp_path / "tracks"
    shutil.copytree(demo.tracks, tracks)
    (tracks / "tracking.json").write_text(json.dumps({"data": str(demo.data.resolve())}))
    with pytest.raises(GmvhError, match="these tracks are of the data set"):
        load_run_data(demo.run, data=other, tracks=tracks, with_model=False)
    own = load_run_data(demo.run, data=demo.data, tracks=tracks, with_model=False)
    assert own.tracks == tracks  # its own data set, named: shown
    copy = tmp_path / "copy"  # the same recordings (a study copied whole): shown too
    shutil.copytree(demo.data, copy)
    assert load_run_data(demo.run, data=copy, tracks=tracks, with_model=False).tracks == tracks


def test_a_run_whose_data_set_moved_says_how_to_open_it(demo: DemoRun, tmp_path: Path) -> None:
    run = tmp_path / "moved_run"
    run.mkdir()
    config = json.loads((demo.run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "data": str(tmp_path / "gone")}))
    with pytest.raises(GmvhError, match=r"not there \(moved\?\): give --data DATA and --tracks"):
        load_run_data(run, with_model=False)


def test_another_data_sets_embedded_clips_are_placed_on_the_latent_map(
    demo: DemoRun, tmp_path: Path
) -> None:
    """`gmvh embed RUN --data DATA` writes RUN/latents_<DATA>.csv: the workbench opened on DATA
    puts those clips on the map beside the run's; without the file it says how to make it."""
    import shutil

    phone = tmp_path / "phone"
    shutil.copytree(demo.data, phone)
    own = load_run_data(demo.run, with_model=False).latents
    assert own is not None
    copied = load_run_data(demo.run, data=phone, with_model=False)  # the run's own recordings
    assert not any("not on the latent map" in w for w in copied.warnings)  # (a copied study)
    assert copied.latents is not None and copied.latents.keys == own.keys
    alter_a_force(phone)  # now other recordings under its names
    shown = load_run_data(demo.run, data=phone, with_model=False)
    assert shown.latents is not None and shown.latents.keys == own.keys
    assert any("clips are not on the latent map (`gmvh embed" in w for w in shown.warnings)
    dims = ",".join(f"z{k}" for k in range(own.dim))
    rows = [f"{k},{k.split('/')[0]},external," + ",".join(["0.5"] * own.dim) for k in own.keys[:2]]
    (demo.run / "latents_phone.csv").write_text(
        f"clip,material,split,{dims}\n" + "\n".join(rows) + "\n"
    )
    data = load_run_data(demo.run, data=phone, with_model=False)
    placed = data.latents
    assert placed is not None and placed.z.shape[0] == len(own.keys) + 2 and data.external
    # the run's own clips of the shown clips' names are keyed apart: a clip's key finds the
    # clip shown (its own latent, split and ring were the run's clip of that name's)
    assert placed.keys == [f"run:{k}" for k in own.keys[:2]] + own.keys[2:] + own.keys[:2]
    assert placed.splits[-2:] == ["external", "external"]
    assert placed.splits[placed.keys.index(own.keys[0])] == "external"
    assert not load_run_data(demo.run, with_model=False).external


def test_tracks_past_the_end_of_their_clips_video_are_refused(
    demo: DemoRun, tmp_path: Path
) -> None:
    """A longer clip's tracks put in a clip's place used to be shown with steps past the
    video's last frame (no frame under the points there)."""
    import shutil

    from gmvh_core.tracking.result import TrackResult, tracks_path

    tracks = tmp_path / "tracks"
    shutil.copytree(demo.tracks, tracks)
    run = load_run_data(demo.run, data=demo.data, tracks=tracks, with_model=False)
    clip = run.dataset.clips[0]
    path = tracks_path(tracks, clip.material, clip.clip_id)
    result = run.load_tracks(clip)
    assert result is not None
    result.frame_index = result.frame_index + clip.meta.n_frames - int(result.frame_index[0])
    result.save(path)
    with pytest.raises(GmvhError, match=r"past the clip's last \(\d+\): tracks of another clip"):
        run.load_tracks(clip)
    result.frame_index[1] = result.frame_index[0]  # not rising: any reader refuses it
    np.savez(path, **{**dict(np.load(path)), "frame_index": result.frame_index})
    with pytest.raises(GmvhError, match="frame_index is not a rising run") as err:
        TrackResult.load(path)
    assert str(path) in str(err.value)


def test_a_latents_file_that_is_not_the_runs_is_not_drawn(demo: DemoRun) -> None:
    """(as `gmvh pairs` refuses it) another run's latent size, or a clip under another split."""
    path = demo.run / "latents.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(",".join(r.split(",")[:5]) for r in lines) + "\n")  # 2-D
    run = load_run_data(demo.run, with_model=False)
    assert run.latents is None
    assert any("2 latent columns, the run's latent_dim is 4" in w for w in run.warnings)


def test_with_the_runs_data_set_gone_only_one_holding_its_clips_is_its_own(
    demo: DemoRun, tmp_path: Path
) -> None:
    """Any --data was taken for the run's own, moved, once the old folder was gone (found by
    a review): another data set's embedded clips were then left off the map, silently."""
    import shutil

    config = json.loads((demo.run / "config.json").read_text())
    (demo.run / "config.json").write_text(json.dumps({**config, "data": str(tmp_path / "gone")}))
    moved = tmp_path / "moved"
    shutil.copytree(demo.data, moved)
    own = load_run_data(demo.run, data=moved, with_model=False)
    assert not any("not on the latent map" in w for w in own.warnings)
    other = tmp_path / "other"
    shutil.copytree(demo.data, other)
    shutil.rmtree(other / demo.keys[0])  # (not every clip of the run's split)
    shown = load_run_data(demo.run, data=other, with_model=False)
    assert any("not on the latent map" in w for w in shown.warnings)


def test_an_unreadable_calibration_is_said(demo: DemoRun) -> None:
    """It was logged at INFO only, when a clip was re-tracked: invisible without -v."""
    (demo.run / "calibration.json").write_text("{")
    run = load_run_data(demo.run, with_model=False)
    said = [w for w in run.warnings if w.startswith(f"{demo.run / 'calibration.json'}: not valid")]
    assert len(said) == 1 and said[0].endswith("; re-tracked clips stay where they are on the map")


def test_another_data_sets_tracks_of_other_settings_are_said(demo: DemoRun, tmp_path: Path) -> None:
    """Another data set's tracks made with other tracking settings than the run's (truth
    tracks of the same shape) were fit by the model and mapped as its own kind of input,
    without a word; `gmvh embed --data` refuses them, the workbench shows them with a warning."""
    import shutil
    from dataclasses import replace

    from gmvh_core.learn.inputs import record_inputs
    from gmvh_core.tracking.result import TrackResult

    record_inputs(demo.run, str(demo.data), str(demo.tracks), demo.keys)  # (as gmvh train)
    other = other_recordings(demo.data, tmp_path / "phone_data")
    tracks = tmp_path / "tracks"
    shutil.copytree(demo.tracks, tracks)
    (tracks / "tracking.json").write_text(json.dumps({"data": str(other.resolve())}))
    said = "tracked with other settings than this run's tracks (backend; see"
    alike = load_run_data(demo.run, data=other, tracks=tracks, with_model=False)
    assert alike.tracks == tracks and not any(said in w for w in alike.warnings)
    for path in tracks.glob("*/*/tracks.npz"):
        res = TrackResult.load(path)
        replace(res, config={**res.config, "backend": "truth"}).save(path)
    shown = load_run_data(demo.run, data=other, tracks=tracks, with_model=False)
    assert shown.tracks == tracks
    assert any(f"{tracks}: {said}" in w and "its force fits are not" in w for w in shown.warnings)
