"""docs/PYTHON.md's example runs as written, on the tiny trained run, and gives what the
commands give."""

from __future__ import annotations

import csv
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from analysis_helpers import TinyRun

from gmvh_core.analysis.estimate import EstimateConfig
from gmvh_core.errors import GmvhError
from gmvh_core.tracking.result import TrackResult, tracks_path
from workbench.cli import main

DOC = Path(__file__).parents[2] / "docs" / "PYTHON.md"


def _example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_the_documented_example_runs(tiny_run: TinyRun, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    (run / "calibration.json").unlink(missing_ok=True)  # made by the example, as documented
    code, n = re.subn(
        r"^RUN, CLIP = .*$",
        f"RUN, CLIP = Path({str(run)!r}), Path({str(tiny_run.data / 'pea' / 'c00')!r})",
        _example(),
        flags=re.M,
    )
    assert n == 1
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)  # noqa: S102 (the repository's own doc)

    clip = ns["clip"]
    assert ns["frames"].shape == (10, clip.meta.height, clip.meta.width, 3)
    assert ns["curve"].shape == (ns["run"].cfg.force_samples,) and np.isfinite(ns["curve"]).all()
    stored = TrackResult.load(tracks_path(tiny_run.tracks, "pea", "c00"))
    assert np.array_equal(ns["tracks"].points, stored.points, equal_nan=True)  # as `gmvh track`
    assert (run / "calibration.json").is_file()
    assert ns["data"].materials == sorted(["fine", "grit", "pea", "bean", "nut", "pebble"])

    # the normalized latent is latents.csv's row for that clip
    assert main(["embed", str(run), "--out", str(tmp_path / "latents.csv")]) == 0
    with open(tmp_path / "latents.csv", newline="") as f:
        row = next(r for r in csv.DictReader(f) if r["clip"] == "pea/c00")
    z_csv = np.array([float(row[f"z{i}"]) for i in range(len(ns["z"]))])
    np.testing.assert_allclose(ns["z_norm"], z_csv, rtol=1e-3, atol=1e-3)  # (float32 batches)
    assert not np.allclose(ns["z"], z_csv, atol=1e-3)  # (the raw latent is not it)
    assert set(ns["size"]) >= {"value", "lo", "hi", "unit"}
    assert ns["flagged"] in (True, False)
    assert "size" in ns["format_report"](ns["report"])


def test_configs_take_str_paths_and_check_their_values(tmp_path: Path) -> None:
    cfg = EstimateConfig(video=str(tmp_path / "v.mp4"), force=str(tmp_path / "f.csv"))  # type: ignore[arg-type]
    assert cfg.video == tmp_path / "v.mp4" and cfg.force == tmp_path / "f.csv"
    with pytest.raises(GmvhError, match="roi must be 4 integers"):
        EstimateConfig(video=tmp_path, roi=[1, 2])
    for bad in (0, True, 1, 19):  # (1 draw gave [1.196, 1.196] around an estimate of 0.979)
        with pytest.raises(GmvhError, match="n_bootstrap must be an integer >= 20"):
            EstimateConfig(video=tmp_path, n_bootstrap=bad)
    for bad_offset in (float("nan"), "1.0", True):  # (NaN moved every force time to NaN)
        with pytest.raises(GmvhError, match="force_offset_s must be a finite number"):
            EstimateConfig(video=tmp_path, force_offset_s=bad_offset)  # type: ignore[arg-type]
    assert EstimateConfig(video=tmp_path, force_offset_s=-2).force_offset_s == -2


def test_an_estimator_of_another_run_is_refused(tiny_run: TinyRun, tmp_path: Path) -> None:
    """Another run's estimator gave its latent and size, reported under this run's path."""
    from gmvh_core.analysis.calibrate import Calibration
    from gmvh_core.analysis.estimate import estimate, load_estimator

    clip = tiny_run.data / "pebble" / "c01"
    loaded = load_estimator(tiny_run.run)
    with pytest.raises(GmvhError, match="the estimator given was loaded from another run"):
        estimate(tmp_path, EstimateConfig(video=clip), loaded)
    cal: Calibration = loaded[1]
    with pytest.raises(GmvhError, match="a latent of shape \\(3,\\) for a calibration of 4"):
        cal.normalize(np.zeros(3))


def test_a_data_set_folder_to_estimate_says_how(tiny_run: TinyRun) -> None:
    """The command takes a data set folder (each of its clips); `estimate` takes one video."""
    from gmvh_core.analysis.estimate import estimate, estimate_inputs

    with pytest.raises(GmvhError, match="a data set folder: estimate its clips .*estimate_inputs"):
        estimate(tiny_run.run, EstimateConfig(video=tiny_run.data))
    keys = estimate_inputs([tiny_run.data])
    assert len(keys) == len(list(tiny_run.data.glob("*/*/meta.json")))


def test_a_clip_folders_force_offset_is_the_source_videos_as_ingest_took_it() -> None:
    """A review: --force-offset-s T on a clip folder was read as the force time of the clip's
    own video.mp4 frame 0, so an ingested clip (which starts some frames into its source, at
    video_start_s = T + first / fps) read the very log and T ingest was given moved by those
    frames (0.28 N for 0.82). T is the source video's, as ingest takes it."""
    from gmvh_core.analysis.estimate import clock_shift
    from gmvh_core.recording import Clip, ClipMeta

    def clip(start: float, extra: dict) -> Clip:
        meta = ClipMeta(clip_id="q", material="m", source="real", fps=30.0, width=8, height=8,
                        n_frames=34, phase_start_s=1.5, phase_end_s=2.0, video_start_s=start,
                        extra=extra)  # fmt: skip
        return Clip(path=Path("c"), meta=meta)

    ingested = clip(1.25 + 6 / 30, {"ingest": {"source_frames": [6, 40]}})
    assert clock_shift(ingested, 1.25) == pytest.approx(0.0, abs=1e-12)  # (read unmoved)
    assert clock_shift(ingested, None) == 0.0
    made_whole = clip(0.0, {})  # (the simulator's: frame 0 of the clip is the source's)
    assert clock_shift(made_whole, 1.25) == -1.25  # (its time t is t + 1.25 of the log)
    hand_edits = [{"ingest": {"source_frames": "6"}}, {"ingest": [6]},
                  {"ingest": {"source_frames": [True, 2]}}]  # fmt: skip
    for odd in hand_edits:  # (read as a clip made whole)
        assert clock_shift(clip(0.0, odd), 1.25) == -1.25
