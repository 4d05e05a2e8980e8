"""`gmvh track`: outputs, cache, summary table, and one clear line for every bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from tracking_helpers import SYNTH, cut_frames, plain_clip

from gmvh_core.errors import GmvhError
from gmvh_core.recording import load_clip
from gmvh_core.tracking.result import TrackResult
from gmvh_core.tracking.synthetic import write_synthetic_clip
from workbench.cli import main


def test_track_writes_results_caches_and_prints_a_table(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tracks"
    assert main(["track", str(data_root), "--out", str(out), "--preset", "tiny"]) == 0
    first = capsys.readouterr().out
    assert "disks" in first and "2 clips tracked, 0 cached" in first
    assert "lost: share of the tracks that ended away from the image border (over 0.35" in first
    quality = json.loads((out / "disks" / "c0" / "quality.json").read_text())
    assert quality["provenance"]["packages"]["opencv-python-headless"] != "not installed"
    assert quality["provenance"]["git_commit"]  # which code tracked this clip
    with np.load(out / "disks" / "c0" / "tracks.npz", allow_pickle=False) as z:  # plain numpy
        assert z["points"].shape == (2, 24, 10, 5) and z["points"].dtype == np.float32
        assert z["visible"].dtype == bool and z["visible"].shape == (24, 10, 5)
    quality = json.loads((out / "disks" / "c0" / "quality.json").read_text())
    assert quality["truth"]["median_error_px"] < 1.0 and "failed" in quality
    config = json.loads((out / "tracking.json").read_text())
    assert config["config"]["grid_rows"] == 4
    summary = json.loads((out / "summary.json").read_text())
    for record in (config, summary):  # (which code made the folder; they named none)
        assert record["provenance"]["git_commit"] and "numpy" in record["provenance"]["packages"]
    stamp = (out / "disks" / "c0" / "tracks.npz").stat().st_mtime_ns
    assert main(["track", str(data_root), "--out", str(out), "--preset", "tiny"]) == 0
    assert "0 clips tracked, 2 cached" in capsys.readouterr().out
    assert (out / "disks" / "c0" / "tracks.npz").stat().st_mtime_ns == stamp
    # another grid is another config: refused in this folder (clips it did not reach would
    # keep the old tracks under a tracking.json naming the new), tracked in a new one
    args = ["track", str(data_root), "--out", str(out), "--preset", "tiny", "--grid", "3,4"]
    _bad([*args, "--max-clips", "1"], capsys, "tracking.json", "made with other settings")
    assert json.loads((out / "tracking.json").read_text())["config"]["grid_rows"] == 4
    assert (out / "disks" / "c0" / "tracks.npz").stat().st_mtime_ns == stamp
    args[3] = str(tmp_path / "tracks_3x4")
    assert main([*args, "--max-clips", "1"]) == 0
    assert "1 clips tracked, 0 cached" in capsys.readouterr().out
    # a clip whose video changed (simulated again in place) is tracked again, not reused
    video = data_root / "disks" / "c0" / "video.mp4"
    other = tmp_path / "copy"
    shutil.copytree(data_root, other)
    (other / "disks" / "c0" / "video.mp4").write_bytes(
        (data_root / "disks" / "c1" / "video.mp4").read_bytes()
    )
    assert video.read_bytes() != (other / "disks" / "c0" / "video.mp4").read_bytes()
    _bad(["track", str(other), "--out", str(out), "--preset", "tiny"], capsys,
         "tracking.json", f"of the data set {data_root.resolve()}")  # fmt: skip
    moved = tmp_path / "moved_tracks"
    shutil.copytree(out, moved)
    record = json.loads((moved / "tracking.json").read_text())
    record["data"] = str(other.resolve())
    (moved / "tracking.json").write_text(json.dumps(record))
    assert main(["track", str(other), "--out", str(moved), "--preset", "tiny"]) == 0
    assert "1 clips tracked, 1 cached" in capsys.readouterr().out
    # a clip whose meta.json changed (its phase a frame later: the tracked span) too
    meta_path = other / "disks" / "c1" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["phase_start_s"] += 1 / meta["fps"]
    meta_path.write_text(json.dumps(meta))
    assert main(["track", str(other), "--out", str(moved), "--preset", "tiny"]) == 0
    assert "1 clips tracked, 1 cached" in capsys.readouterr().out
    # but not one simulated again the same: only the wall-clock times of making it differ
    meta["extra"]["timings_s"] = {"render": 12.5}
    meta_path.write_text(json.dumps(meta, indent=1))
    assert main(["track", str(other), "--out", str(moved), "--preset", "tiny"]) == 0
    assert "0 clips tracked, 2 cached" in capsys.readouterr().out
    # nor tracks cached by an earlier gmvh, which hashed meta.json's bytes
    from gmvh_core.recording import load_clip
    from gmvh_core.tracking.core import legacy_clip_inputs

    saved = moved / "disks" / "c1" / "tracks.npz"
    old = TrackResult.load(saved)
    old.config["inputs"] = legacy_clip_inputs(load_clip(other / "disks" / "c1"))
    old.save(saved)
    assert main(["track", str(other), "--out", str(moved), "--preset", "tiny"]) == 0
    assert "0 clips tracked, 2 cached" in capsys.readouterr().out


def _bad(argv: list[str], capsys: pytest.CaptureFixture[str], *words: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err  # besides the progress bar: exactly one error line
    lines = [line for line in err.splitlines() if line.startswith("gmvh:")]
    assert len(lines) == 1, err
    err = lines[0]
    for w in words:
        assert w in err, err
    return err


def test_bad_roi(data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["track", str(data_root), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    # checked on every clip before any is tracked: one line (each clip's worker said it)
    assert main([*base, "--roi", "100,10,100,50"]) == 2
    err = capsys.readouterr().err
    assert err.count("not inside") == 1, err
    assert "--roi: " in err and "meta.json: ROI 100,10,100,50 is not inside the 160x120 frame " \
        "(and 1 more of the 2 clips)" in err  # fmt: skip
    assert not (tmp_path / "t").exists()
    _bad([*base, "--roi", "40,10,12,50"], capsys, "too small for a 4 x 5 grid")
    _bad([*base, "--roi", "1,2,3"], capsys, "--roi must be 4 integers")
    # a clip's own roi_px outside its frame names its meta.json
    import json
    import shutil

    data = tmp_path / "data"
    shutil.copytree(data_root, data)
    meta = sorted(data.glob("*/*/meta.json"))[0]
    d = json.loads(meta.read_text())
    meta.write_text(json.dumps({**d, "roi_px": [100, 10, 100, 50]}))
    argv = ["track", str(data), "--out", str(tmp_path / "t2"), "--preset", "tiny"]
    _bad(argv, capsys, str(meta), "not inside the 160x120 frame")


def test_unknown_backend(data_root: Path, tmp_path: Path, capsys) -> None:
    argv = ["track", str(data_root), "--out", str(tmp_path / "t"), "--backend", "sift"]
    _bad(argv, capsys, "unknown backend 'sift'")


def test_cotracker_missing(data_root: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "cotracker", None)
    monkeypatch.setitem(sys.modules, "cotracker.predictor", None)
    base = ["track", str(data_root), "--out", str(tmp_path / "t"), "--backend", "cotracker"]
    _bad(base, capsys, "needs --cotracker-checkpoint")
    _bad([*base, "--cotracker-checkpoint", str(tmp_path / "x.pth")], capsys, "x.pth", "not found")
    (tmp_path / "x.pth").write_bytes(b"0")
    _bad([*base, "--cotracker-checkpoint", str(tmp_path / "x.pth")], capsys, "CoTracker install")
    lk = ["track", str(data_root), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad([*lk, "--cotracker-checkpoint", str(tmp_path / "x.pth")], capsys,
         "--cotracker-checkpoint is for --backend cotracker")  # fmt: skip
    assert not (tmp_path / "t").exists()


def test_phase_shorter_than_tracking(tmp_path: Path, capsys) -> None:
    plain_clip(tmp_path / "d", "short", cut_frames(30, cut=99, seed=1), phase=(2, 20))
    argv = ["track", str(tmp_path / "d"), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, "video.mp4", "phase has 19 frames", "24 x 1 = 24")


def test_phase_past_the_video(tmp_path: Path, capsys) -> None:
    plain_clip(tmp_path / "d", "late", cut_frames(30, cut=99, seed=1), phase=(150, 160))
    argv = ["track", str(tmp_path / "d"), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, "meta.json", "phase 5.000..5.333 s holds no frame", "30 frames at 30 fps")


def test_a_phase_that_runs_on_past_the_video(tmp_path: Path, capsys) -> None:
    """A phase_end_s of 100 in a 1 s clip was tracked over the frames there were (estimate's
    force span and ingest refused it)."""
    plain_clip(tmp_path / "d", "long", cut_frames(30, cut=99, seed=1), phase=(6, 3000))
    argv = ["track", str(tmp_path / "d"), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, "meta.json", "phase 0.200..100.000 s runs outside the video (0.000..1.000 "
         "s: 30 frames at 30 fps)")  # fmt: skip
    assert not (tmp_path / "t").exists()


def test_video_shorter_than_the_phase(tmp_path: Path, capsys) -> None:
    data = tmp_path / "d"
    clip = write_synthetic_clip(data, "trunc", seed=1, cfg=SYNTH)
    short = plain_clip(tmp_path / "other", "s", cut_frames(12, cut=99, seed=1), phase=(0, 10))
    shutil.copyfile(short.video_path, clip.video_path)  # 12 frames where 40 are promised
    argv = ["track", str(data), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, "video.mp4", "video has 12 frames, meta.json says 40 (truncated?)")


def test_a_meta_json_whose_frame_rate_is_not_the_videos_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Its phase (in seconds) was read at the wrong frames, with only a warning that the clip
    is at another frame rate than the others."""
    data = tmp_path / "d"
    clip = write_synthetic_clip(data, "fast", seed=1, cfg=SYNTH)
    meta = json.loads((clip.path / "meta.json").read_text())
    (clip.path / "meta.json").write_text(json.dumps({**meta, "fps": 2 * meta["fps"]}))
    argv = ["track", str(data), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, "meta.json: says 60 fps, the video is 30 fps")


def test_unreadable_video(tmp_path: Path, capsys) -> None:
    data = tmp_path / "d"
    clip = write_synthetic_clip(data, "broken", seed=2, cfg=SYNTH)
    clip.video_path.write_bytes(b"\x00garbage" * 100)
    argv = ["track", str(data), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, "video.mp4", "unreadable")


def test_truth_backend_from_the_command_line(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "truth"
    argv = ["track", str(data_root), "--out", str(out), "--preset", "tiny", "--backend", "truth"]
    assert main([*argv, "--max-clips", "1"]) == 0
    assert "1 clips tracked" in capsys.readouterr().out
    with np.load(out / "disks" / "c0" / "tracks.npz", allow_pickle=False) as z:
        vis, pts = z["visible"], z["points"]
    assert vis.any() and np.isfinite(pts[:, vis]).all() and np.isnan(pts[:, ~vis]).all()


def test_out_that_would_overwrite_the_data_is_refused(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    shutil.copytree(data_root, data)
    before = sorted(str(p.relative_to(data)) for p in data.rglob("*"))
    _bad(["track", str(data), "--out", str(data), "--preset", "tiny"], capsys, "apart from")
    _bad(["track", str(data), "--out", str(data / "t"), "--preset", "tiny"], capsys, "apart from")
    assert sorted(str(p.relative_to(data)) for p in data.rglob("*")) == before
    (tmp_path / "file").write_text("x")
    _bad(["track", str(data), "--out", str(tmp_path / "file"), "--preset", "tiny"], capsys,
         "not a folder")  # fmt: skip


def test_truncated_tracks_file_is_one_line(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gmvh_core.errors import GmvhError
    from gmvh_core.tracking.result import TrackResult

    out = tmp_path / "tracks"
    assert main(["track", str(data_root), "--out", str(out), "--preset", "tiny"]) == 0
    path = out / "disks" / "c0" / "tracks.npz"
    path.write_bytes(path.read_bytes()[:500])  # a zip cut short: BadZipFile inside np.load
    with pytest.raises(GmvhError, match="unreadable tracks file"):
        TrackResult.load(path)
    # the cache sees a broken file as absent and tracks the clip again
    assert main(["track", str(data_root), "--out", str(out), "--preset", "tiny"]) == 0
    assert "1 clips tracked, 1 cached" in capsys.readouterr().out
    assert TrackResult.load(path).points.shape[0] == 2
    # a config that is not a JSON object names the file too
    import numpy as np

    arrays = dict(np.load(path, allow_pickle=False))
    for bad in ("{not json", "[1, 2]"):
        np.savez(path, **{**arrays, "config_json": np.array(bad)})
        with pytest.raises(GmvhError, match="config_json is not a JSON object") as err:
            TrackResult.load(path)
        assert str(path) in str(err.value)
    # arrays of the wrong shape or missing ones name the file and the array
    t, r, n = arrays["visible"].shape
    for change, message in (
        ({"points": arrays["points"][0]}, r"points have shape \(\d+, \d+, \d+\), expected"),
        ({"visible": arrays["visible"][:, :-1]}, rf"visible has shape \({t}, {r - 1}, {n}\)"),
        ({"frame_index": arrays["frame_index"][:-1]}, rf"frame_index has shape \({t - 1},\)"),
        ({"roi": arrays["roi"][:3]}, r"roi has shape \(3,\), expected \(4,\)"),
        (
            {"points": arrays["points"][:, :-2]},  # (it named visible alone)
            rf"visible has shape \({t}, {r}, {n}\), expected \({t - 2}, {r}, {n}\) \(points hold",
        ),
        (
            {
                "points": np.concatenate(
                    [arrays["points"][:, :1] + np.inf, arrays["points"][:, 1:]], 1
                )
            },
            "points hold infinite values",
        ),
        (  # (NaN is a lost point: it trained without a word)
            {
                "points": np.full_like(arrays["points"], np.nan),
                "visible": np.ones_like(arrays["visible"]),
            },  # fmt: skip
            rf"{r * n} points marked visible have no position \(NaN\)",
        ),
        # (crafted arrays: a TypeError traceback, or taken without a word)
        ({"points": np.full(arrays["points"].shape, "a")}, "points is of type <U1, not the float"),
        ({"row_start_step": arrays["row_start_step"] + 10**9}, "row_start_step holds steps"),
        (
            {"roi": np.array([-5, -5, 10**9, 10**9])},
            r"roi \[-5, -5, 1000000000, 1000000000\] is no",
        ),
        (
            {"frame_index": np.arange(t, dtype=np.uint64) + np.uint64(2**63)},
            "frame_index is not a rising run",
        ),
    ):
        np.savez(path, **{**arrays, **change})
        with pytest.raises(GmvhError, match=message) as err:
            TrackResult.load(path)
        assert str(path) in str(err.value)
    np.savez(path, **{**arrays, "config_json": np.array("[" * 100_000 + "]" * 100_000)})
    with pytest.raises(GmvhError, match="config_json is not a JSON object"):
        TrackResult.load(path)
    np.savez(path, **{k: v for k, v in arrays.items() if k not in ("fb_error", "roi")})
    with pytest.raises(GmvhError, match="missing arrays: fb_error, roi"):
        TrackResult.load(path)


def test_failed_track_leaves_no_folder_and_bare_clip_folders_are_named(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog
) -> None:
    out = tmp_path / "tracks"
    args = ["track", str(data_root), "--out", str(out), "--preset", "tiny", "--roi", "0,0,8,8"]
    _bad(args, capsys, "ROI")
    assert not out.exists()  # not even tracking.json
    data = tmp_path / "data"
    shutil.copytree(data_root, data)
    (data / "disks" / "c9").mkdir()  # a clip folder whose meta.json is missing
    with caplog.at_level("WARNING"):
        assert main(["track", str(data), "--out", str(out), "--preset", "tiny"]) == 0
    assert "1 clip folder(s) without meta.json skipped (disks/c9)" in caplog.text


def test_a_failed_run_leaves_no_stale_summary(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """summary.json describes a finished run only; a file-system error is one line too."""
    out = tmp_path / "t"
    base = ["track", str(data_root), "--out", str(out), "--preset", "tiny"]
    assert main(base) == 0
    capsys.readouterr()
    assert (out / "summary.json").is_file()
    shutil.rmtree(out / "disks")
    (out / "disks").write_text("in the way")  # a file where a material folder must go
    _bad(base, capsys, str(out / "disks"))
    assert not (out / "summary.json").exists()


def test_a_resume_that_fails_on_one_clip_keeps_the_summary_of_tracks_it_did_not_change(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A clip's video gone since its tracks were made: the resume fails on it, and summary.json
    keeps its material's row, as no tracks of it changed (it was deleted before the clips ran)."""
    data, out = tmp_path / "d", tmp_path / "t"
    shutil.copytree(data_root, data)
    base = ["track", str(data), "--out", str(out), "--preset", "tiny"]
    assert main(base) == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())["materials"]
    (data / "disks" / "c1" / "video.mp4").unlink()
    assert main(base) == 2 and "video.mp4" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["materials"] == summary


def test_every_failed_clip_is_named_not_only_the_first(tmp_path: Path, capsys, caplog) -> None:
    """A phase too short for the preset's steps, or a grid too large for the ROI, is known from
    meta.json: said before any clip is tracked, in one line naming every such clip (each
    clip's worker used to print its own ERROR line first), and nothing is written."""
    for name in ("a", "b", "c"):
        plain_clip(tmp_path / "d", name, cut_frames(30, cut=99, seed=1), phase=(2, 20))
        plain_clip(tmp_path / "e", name, cut_frames(30, cut=99, seed=1), phase=(2, 29))
    argv = ["track", str(tmp_path / "d"), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    with caplog.at_level("ERROR"):
        _bad(argv, capsys, "phase has 19 frames", "(+2 more: plain/b, plain/c)")
        assert not (tmp_path / "t").exists()
        small = ["track", str(tmp_path / "e"), "--out", str(tmp_path / "t"), "--preset", "tiny",
                 "--roi", "0,0,4,4"]  # fmt: skip
        _bad(small, capsys, "ROI 4x4 is too small for a", "(+2 more: plain/b, plain/c)")
    assert not [r for r in caplog.records if r.levelname == "ERROR"]
    assert not (tmp_path / "t").exists()


def test_clips_at_another_frame_rate_or_size_are_warned_about(tmp_path: Path, caplog) -> None:
    """A 60 fps phone clip among 30 fps clips is tracked a frame a step (its steps span half
    the time), a larger frame shows larger grains: both are said before tracking."""
    from dataclasses import replace

    data = tmp_path / "d"
    for i in range(3):
        write_synthetic_clip(data, f"c{i}", seed=10 + i, cfg=SYNTH)
    write_synthetic_clip(data, "fast", seed=20, cfg=replace(SYNTH, fps=60.0))
    write_synthetic_clip(data, "big", seed=21, cfg=replace(SYNTH, width=200, height=150))
    argv = ["track", str(data), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    with caplog.at_level("WARNING"):
        assert main(argv) == 0
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    rate = [w for w in warned if "unlike the commonest 30 fps" in w]
    assert len(rate) == 1 and rate[0].startswith("1 of 5 clips")
    assert "disks/fast (60 fps)" in rate[0]
    assert "with --frame-stride 1 a tracked step spans another time" in rate[0]
    size = [w for w in warned if "unlike the commonest 160 px longest side" in w]
    assert len(size) == 1 and "disks/big (200 px longest side)" in size[0]
    caplog.clear()
    shutil.rmtree(data / "disks" / "fast")
    shutil.rmtree(data / "disks" / "big")
    with caplog.at_level("WARNING"):  # alike clips: nothing to say
        assert main([*argv[:3], str(tmp_path / "t2"), *argv[4:]]) == 0
    assert not [r for r in caplog.records if "unlike the commonest" in r.getMessage()]


def test_tracks_of_a_moved_data_set_are_taken_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A study moved to another folder: its tracking.json names a data set path that is gone,
    so the tracks are the moved data set's (a data set still there is another one: refused)."""
    import json

    from gmvh_core.errors import GmvhError
    from gmvh_core.tracking.dataset import _check_same_settings

    root = tmp_path / "tracks"
    root.mkdir()
    record = {"key": "k", "data": str(tmp_path / "new_data")}
    (root / "tracking.json").write_text(json.dumps({"key": "k", "data": str(tmp_path / "old")}))
    _check_same_settings(root, record)
    assert "which is not there (moved?)" in caplog.text
    (tmp_path / "old").mkdir()
    with pytest.raises(GmvhError, match="these tracks are of the data set"):
        _check_same_settings(root, record)


def test_tracks_of_a_copied_data_set_are_the_copys_and_a_changed_clip_is_refused(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A study copied whole (its data set still at the old path too): the tracks folder's
    data set holds the same recordings as the copy, so it is taken, said at INFO; once a clip
    of the copy is another recording under the same name, it is refused."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.tracking.dataset import _check_same_settings, check_tracks_of

    old, new = tmp_path / "old", tmp_path / "new"
    write_synthetic_clip(old, "c0", seed=10, cfg=SYNTH)
    shutil.copytree(old, new)
    root = tmp_path / "tracks"
    root.mkdir()
    (root / "tracking.json").write_text(json.dumps({"key": "k", "data": str(old)}))
    with caplog.at_level("INFO"):
        _check_same_settings(root, {"key": "k", "data": str(new)})
        check_tracks_of(root, new)
    assert caplog.text.count("of the same recordings as") == 2
    write_synthetic_clip(new, "c0", seed=11, cfg=SYNTH)
    with pytest.raises(GmvhError, match="these tracks are of the data set"):
        _check_same_settings(root, {"key": "k", "data": str(new)})
    with pytest.raises(GmvhError, match="these tracks are of the data set"):
        check_tracks_of(root, new)


def test_a_run_on_some_materials_keeps_the_others_in_the_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Also when it fails: the rows of the materials it did not reach stay (the failed
    run's own materials are dropped: their tracks are not all there)."""
    data, out = tmp_path / "d", tmp_path / "t"
    for material in ("disks", "rods"):
        write_synthetic_clip(data, "c0", seed=10, cfg=SYNTH, material=material)
    base = ["track", str(data), "--out", str(out), "--preset", "tiny"]
    assert main(base) == 0
    assert main([*base, "--material", "disks"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["materials"]) == ["disks", "rods"]
    rods = summary["materials"]["rods"]
    capsys.readouterr()
    shutil.rmtree(out / "disks")
    (out / "disks").write_text("in the way")  # a file where a material folder must go
    _bad([*base, "--material", "disks"], capsys, str(out / "disks"))
    assert json.loads((out / "summary.json").read_text())["materials"] == {"rods": rods}


def test_cached_tracks_that_do_not_load_or_fit_are_tracked_again(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Their key alone (config_json) used to be enough: a cut or reshaped tracks.npz, or a
    broken quality.json, was reported cached and broke training and the workbench later."""
    out = tmp_path / "tracks"
    args = ["track", str(data_root), "--out", str(out), "--preset", "tiny"]
    assert main(args) == 0
    capsys.readouterr()
    path = out / "disks" / "c0" / "tracks.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    good = TrackResult.load(path)
    cases = {
        "float visible": {**arrays, "visible": arrays["visible"].astype(np.float32)},
        "a row short": {**arrays, "points": arrays["points"][:, :, :-1],
                        "visible": arrays["visible"][:, :-1],
                        "fb_error": arrays["fb_error"][:, :-1],
                        "app_error": arrays["app_error"][:, :-1],
                        "row_start_step": arrays["row_start_step"][:-1]},
        "no points": {k: v for k, v in arrays.items() if k != "points"},
    }  # fmt: skip
    for name, broken in cases.items():
        np.savez(path, **broken)
        assert main(args) == 0, name
        assert "1 clips tracked, 1 cached" in capsys.readouterr().out, name
        again = TrackResult.load(path)
        np.testing.assert_array_equal(again.points, good.points)
    (out / "disks" / "c0" / "quality.json").write_text("{not json")
    assert main(args) == 0
    assert "1 clips tracked, 1 cached" in capsys.readouterr().out
    np.savez(path, **{**arrays, "points": np.array([object()] * 3, dtype=object)})
    with pytest.raises(GmvhError, match="holds pickled Python objects, which gmvh never loads"):
        TrackResult.load(path)


def test_a_tracking_json_that_is_no_object_is_refused_where_tracks_are_read(
    tmp_path: Path,
) -> None:
    """The workbench read such a folder's tracks without a word; `gmvh track` refused it."""
    from gmvh_core.tracking.dataset import check_tracks_of

    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "tracking.json").write_text("[1, 2]")
    with pytest.raises(GmvhError, match=r"tracking\.json: not a tracks folder's tracking\.json"):
        check_tracks_of(tmp_path / "t", tmp_path / "d")


def test_tracking_a_data_set_being_written_says_so(
    data_root: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Found by a walkthrough: `gmvh track` beside a `gmvh simulate` of its data set tracked
    the clips finished so far and said nothing."""
    from gmvh_core.io import writing

    with writing(data_root, "gmvh simulate"):
        assert (
            main(["track", str(data_root), "--out", str(tmp_path / "t"), "--preset", "tiny"]) == 0
        )
    assert "`gmvh simulate` (process" in caplog.text
    assert "is writing this data set now: only its finished clips are tracked" in caplog.text


def test_tracks_into_the_data_set_itself_are_refused_without_a_false_writer(
    data_root: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """`--out DATA` warned that `gmvh track` (its own process) was writing the data set, then
    refused: only the refusal is said, and nothing is written into the data set."""
    before = sorted(p.relative_to(data_root) for p in data_root.rglob("*"))
    assert main(["track", str(data_root), "--out", str(data_root), "--preset", "tiny"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == f"gmvh: error: {data_root}: --out must be a folder apart from the input {data_root}"
    )
    assert "is writing this data set now" not in caplog.text
    assert sorted(p.relative_to(data_root) for p in data_root.rglob("*")) == before


def test_a_misspelt_backend_is_named_before_its_flags(
    data_root: Path, tmp_path: Path, capsys
) -> None:
    argv = ["track", str(data_root), "--out", str(tmp_path / "t"), "--backend", "CoTracker",
            "--cotracker-checkpoint", str(tmp_path / "x.pth")]  # fmt: skip
    _bad(argv, capsys, "unknown backend 'CoTracker' (choose from lk, cotracker, truth)")


def test_a_full_disk_stops_the_tracking_at_once(
    data_root: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A clip's tracks that cannot be saved on a full disk end the command (every clip after
    would fail the same, each tracked for nothing); a clip's other file errors do not."""
    import errno

    tried: list[Path] = []

    def full(self: TrackResult, path: Path) -> None:
        tried.append(path)
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(TrackResult, "save", full)
    out = tmp_path / "tracks"
    assert main(["track", str(data_root), "--out", str(out), "--preset", "tiny"]) == 2
    assert len(tried) == 1  # of the data set's 2 clips
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"gmvh: error: {out / 'disks' / 'c0' / 'tracks.npz'}: No space left on device"
    assert not out.exists()  # (nothing was tracked: no folder)


def test_tracks_are_known_by_the_fingerprints_of_the_clips_they_were_made_from(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A copied pair whose old data set path holds other recordings now: its tracks are still
    the copy's (the recorded path alone refused them), if every clip's fingerprint says so;
    and tracks of another seed's clips of the same names are refused for a moved data set
    (they were taken with a warning)."""
    from gmvh_core.tracking.dataset import check_tracks_of

    old = tmp_path / "old"
    for i in range(2):
        write_synthetic_clip(old, f"c{i}", seed=10 + i, cfg=SYNTH)
    tracks = tmp_path / "tracks"
    assert main(["track", str(old), "--out", str(tracks), "--preset", "tiny"]) == 0
    copy, copy_tracks = tmp_path / "copy" / "data", tmp_path / "copy" / "tracks"
    shutil.copytree(old, copy)
    shutil.copytree(tracks, copy_tracks)
    shutil.rmtree(old)  # (the sender's place now holds another data set)
    for i in range(2):
        write_synthetic_clip(old, f"c{i}", seed=20 + i, cfg=SYNTH)
    with caplog.at_level("INFO"):
        check_tracks_of(copy_tracks, copy)
    assert "of the same recordings as" in caplog.text
    write_synthetic_clip(copy, "c1", seed=99, cfg=SYNTH)  # (the copy's last clip made again)
    with pytest.raises(GmvhError, match="these tracks are of the data set .*old, not"):
        check_tracks_of(copy_tracks, copy)  # (every clip is checked here, not the first 5)
    write_synthetic_clip(copy, "c1", seed=11, cfg=SYNTH)  # (as it was)
    caplog.clear()
    with caplog.at_level("INFO"):  # (`gmvh track` takes the copy too)
        assert main(["track", str(copy), "--out", str(copy_tracks), "--preset", "tiny"]) == 0
    assert "of the same recordings as" in caplog.text
    with pytest.raises(GmvhError, match="these tracks are of the data set .*copy/data, not"):
        check_tracks_of(copy_tracks, old)
    shutil.rmtree(copy)  # (gone: a data set of the same clip names given for it)
    with pytest.raises(GmvhError, match=r"made from other recordings than .*old's \(e.g. disks/c0"):
        check_tracks_of(copy_tracks, old)


def test_another_data_sets_tracks_of_the_same_clip_name_are_refused_where_read(
    tmp_path: Path,
) -> None:
    """Another seed's tracks of c1 copied into a tracks folder were newer than the clip, so
    the sampled fingerprint check skipped them, and training took them (a QA sweep): the
    tracks keep their clip's meta.json fingerprint, checked for every clip they are read of."""
    from gmvh_core.learn.data import load_track_input
    from gmvh_core.tracking.result import meta_inputs

    ours, other = tmp_path / "ours", tmp_path / "other"
    for i in range(2):
        write_synthetic_clip(ours, f"c{i}", seed=10 + i, cfg=SYNTH)
        write_synthetic_clip(other, f"c{i}", seed=20 + i, cfg=SYNTH)
    tracks, others = tmp_path / "tracks", tmp_path / "other_tracks"
    for data, out in ((ours, tracks), (other, others)):
        assert main(["track", str(data), "--out", str(out), "--preset", "tiny"]) == 0
    clip = load_clip(ours / "disks" / "c1")
    kept = TrackResult.load(tracks / "disks" / "c1" / "tracks.npz").config["meta_inputs"]
    assert kept == meta_inputs(clip.path)
    load_track_input(tracks, clip)  # (its own tracks read)
    copy = tmp_path / "copy"  # (a copy of the data set: the same recordings, its tracks taken)
    shutil.copytree(ours, copy)
    load_track_input(tracks, load_clip(copy / "disks" / "c1"))
    shutil.copyfile(others / "disks" / "c1" / "tracks.npz", tracks / "disks" / "c1" / "tracks.npz")
    with pytest.raises(GmvhError, match=r"made from another recording of disks/c1 than the one "
                       r"in .*ours/disks/c1 \(its meta.json differs") as err:  # fmt: skip
        load_track_input(tracks, clip)
    assert err.value.where == str(tracks / "disks" / "c1" / "tracks.npz")


def test_a_data_set_made_again_by_a_newer_gmvh_keeps_its_tracks(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same clips simulated again by another gmvh commit (only meta.json's provenance
    differs): their tracks are theirs, cached by `gmvh track` and taken for a moved pair
    (they were refused as "made from other recordings")."""
    from gmvh_core.tracking.dataset import check_tracks_of

    old = tmp_path / "old"
    write_synthetic_clip(old, "c0", seed=10, cfg=SYNTH)
    tracks = tmp_path / "tracks"
    assert main(["track", str(old), "--out", str(tracks), "--preset", "tiny"]) == 0
    assert TrackResult.load(tracks / "disks" / "c0" / "tracks.npz").config["inputs_version"] == 2
    again = tmp_path / "again"
    shutil.copytree(old, again)
    meta = again / "disks" / "c0" / "meta.json"
    made = json.loads(meta.read_text())
    made.setdefault("extra", {})["provenance"] = {"git_commit": "a newer one"}
    meta.write_text(json.dumps(made))
    shutil.rmtree(old)
    capsys.readouterr()
    with caplog.at_level("INFO"):
        check_tracks_of(tracks, again)
    assert "of the same recordings as" in caplog.text
    assert main(["track", str(again), "--out", str(tracks), "--preset", "tiny"]) == 0
    assert "0 clips tracked, 1 cached" in capsys.readouterr().out


def test_tracks_of_a_data_set_made_again_in_place_are_refused(tmp_path: Path) -> None:
    """Tracks whose data set folder was simulated again (other seeds, the same clip names and
    path) were taken: training paired the old motion with the new forces. Refused now by the
    clips' fingerprints: the first few always, and every clip changed since its tracks."""
    import os

    from gmvh_core.tracking.dataset import check_tracks_of

    data = tmp_path / "data"
    for i in range(7):
        write_synthetic_clip(data, f"c{i}", seed=10 + i, cfg=SYNTH)
    tracks = tmp_path / "tracks"
    assert main(["track", str(data), "--out", str(tracks), "--preset", "tiny"]) == 0
    check_tracks_of(tracks, data)  # (its own: taken)
    write_synthetic_clip(data, "c6", seed=99, cfg=SYNTH)  # (the last clip made again, later)
    with pytest.raises(
        GmvhError, match=r"made from other recordings than .*data's \(e.g. disks/c6"
    ):
        check_tracks_of(tracks, data)
    write_synthetic_clip(data, "c6", seed=16, cfg=SYNTH)  # (as it was: its fingerprint agrees)
    check_tracks_of(tracks, data)
    write_synthetic_clip(data, "c0", seed=98, cfg=SYNTH)  # (the first, with its old times:
    made = (tracks / "disks" / "c0" / "tracks.npz").stat().st_mtime - 60  # a copy that kept
    for name in ("meta.json", "video.mp4"):  # them, `cp -a`)
        os.utime(data / "disks" / "c0" / name, (made, made))
    with pytest.raises(GmvhError, match=r"\(e.g. disks/c0"):
        check_tracks_of(tracks, data)
    write_synthetic_clip(data, "c0", seed=10, cfg=SYNTH)  # (as it was, with new times)
    check_tracks_of(tracks, data)
    npz = tracks / "disks" / "c0" / "tracks.npz"
    assert npz.stat().st_mtime < (data / "disks" / "c0" / "video.mp4").stat().st_mtime
    assert main(["track", str(data), "--out", str(tracks), "--preset", "tiny"]) == 0
    # (a cached clip found the same takes the time now: it is not hashed at every check)
    assert npz.stat().st_mtime >= (data / "disks" / "c0" / "video.mp4").stat().st_mtime
    moved = tmp_path / "moved"  # (a moved pair: the recorded folder is gone)
    data.rename(moved)
    check_tracks_of(tracks, moved)
    write_synthetic_clip(moved, "c6", seed=99, cfg=SYNTH)
    with pytest.raises(GmvhError, match=r"\(e.g. disks/c6"):
        check_tracks_of(tracks, moved)


def test_a_wrong_meta_json_stops_the_track_before_any_clip_is_tracked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A width of 9999 for a 160-pixel video was found as its clip's turn came: the command
    failed, leaving a new tracks folder with the clips before it tracked."""
    data = tmp_path / "d"
    write_synthetic_clip(data, "a", seed=1, cfg=SYNTH)
    bad = write_synthetic_clip(data, "b", seed=2, cfg=SYNTH)
    meta = json.loads((bad.path / "meta.json").read_text())
    (bad.path / "meta.json").write_text(json.dumps({**meta, "width": 9999}))
    argv = ["track", str(data), "--out", str(tmp_path / "t"), "--preset", "tiny"]
    _bad(argv, capsys, f"{bad.video_path}: video is 160x120, meta.json says 9999x120")
    assert not (tmp_path / "t").exists()


def test_a_tracks_folder_of_another_format_version_is_refused(
    data_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A tracking.json of format_version 99 was read as this gmvh's (train took it, track
    tracked into it)."""
    from gmvh_core.tracking.dataset import check_tracks_of

    out = tmp_path / "t"
    argv = ["track", str(data_root), "--out", str(out), "--preset", "tiny", "--max-clips", "1"]
    assert main(argv) == 0
    record = json.loads((out / "tracking.json").read_text())
    assert record["format_version"] == 1
    (out / "tracking.json").write_text(json.dumps({**record, "format_version": 99}))
    capsys.readouterr()
    _bad(argv, capsys, f"{out / 'tracking.json'}: format version 99 is not supported")
    with pytest.raises(GmvhError, match="format version 99 is not supported"):
        check_tracks_of(out, data_root)


def test_the_truth_backend_on_clips_without_truth_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each clip without truth.npz said its own error line (25 for 25 real clips)."""
    for i in range(3):
        plain_clip(tmp_path / "d", f"r{i}", cut_frames(60, cut=99, seed=i), phase=(2, 50))
    argv = ["track", str(tmp_path / "d"), "--out", str(tmp_path / "t"), "--backend", "truth",
            "--preset", "tiny"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"gmvh: error: {tmp_path / 'd'}: --backend truth needs the simulator's ground "
                   "truth: 3 of the 3 clips have no truth.npz (e.g. plain/r0; only synthetic "
                   "clips have it)"]  # fmt: skip
    assert not (tmp_path / "t").exists()


def test_a_first_track_that_fails_into_an_empty_folder_leaves_it_empty(
    data_root: Path, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`mkdir out` first, then a track that failed while tracking (a video corrupt midway,
    Ctrl-C): its tracking.json stayed, and the next track with other settings was refused as
    "these tracks were made with other settings" where there were none."""
    import gmvh_core.tracking.dataset as D

    def broken(*args: object, **kwargs: object) -> list[dict[str, object]]:
        raise KeyboardInterrupt  # (stopped while the clips were being tracked)

    made = tmp_path / "made"
    made.mkdir()
    argv = ["track", str(data_root), "--out", str(made), "--preset", "tiny"]
    with monkeypatch.context() as mp:
        mp.setattr(D, "map_tasks", broken)
        assert main(argv) == 130
    assert made.is_dir() and not any(made.iterdir())
    assert main([*argv, "--grid", "3,5"]) == 0  # other settings: a first track
