"""The clip / data-set format: round trip and every bad input named in docs/FORMAT.md."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gmvh_core.errors import GmvhError
from gmvh_core.recording import (
    ClipMeta,
    Force,
    format_force_csv,
    init_dataset,
    load_clip,
    load_dataset,
    parse_force_csv,
    same_recordings,
    write_clip,
)


def _meta(**kw: object) -> ClipMeta:
    base = dict(
        clip_id="c000",
        material="sand",
        source="synthetic",
        fps=10.0,
        width=64,
        height=48,
        n_frames=8,
        phase_start_s=0.1,
        phase_end_s=0.6,
        seed=1,
        roi_px=[10, 10, 20, 20],
    )
    base.update(kw)
    return ClipMeta(**base)  # type: ignore[arg-type]


def _frames(n: int = 8) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


def _force() -> Force:
    t = np.linspace(0, 0.8, 81)
    return Force(t_s=t, fx_n=np.sin(t) + 1, fy_n=0.5 * t)


@pytest.fixture
def data(tmp_path: Path) -> Path:
    root = init_dataset(tmp_path / "data", "[materials]\n")
    write_clip(root, _meta(), _frames(), _force())
    return root


def test_round_trip(data: Path) -> None:
    ds = load_dataset(data, check_video=True)
    assert [c.key for c in ds.clips] == ["sand/c000"]
    clip = ds.clips[0]
    assert clip.meta.roi_px == [10, 10, 20, 20] and clip.meta.seed == 1
    f = clip.load_force()
    np.testing.assert_allclose(f.resultant, np.hypot(_force().fx_n, _force().fy_n), rtol=1e-5)
    phase = clip.phase_force(405)
    assert phase.shape == (405,) and np.isfinite(phase).all()
    assert clip.meta.phase_frames() == (1, 7)


def test_overwrite_is_atomic_and_leaves_no_temp(data: Path) -> None:
    write_clip(data, _meta(seed=2), _frames(), _force())
    assert load_clip(data / "sand" / "c000").meta.seed == 2
    assert not [p for p in (data / "sand").iterdir() if p.name.startswith(".")]


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    root = init_dataset(tmp_path / "d")
    with pytest.raises(GmvhError, match="wrote 8 frames"):
        write_clip(root, _meta(n_frames=9), _frames(8), _force())
    assert not (root / "sand" / "c000").exists()
    assert not list((root / "sand").iterdir())


def test_video_only_clip(tmp_path: Path) -> None:
    root = init_dataset(tmp_path / "d")
    clip = write_clip(root, _meta(source="real"), _frames(), None)
    clip = load_clip(clip.path)
    assert not clip.meta.has_force
    with pytest.raises(GmvhError, match="no force"):
        clip.load_force()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.update(format_version=7), "format version 7"),
        (lambda m: m.pop("fps"), "missing keys: fps"),
        (lambda m: m.update(colour="red"), "unknown keys: colour"),
        (lambda m: m.update(roi_px=[60, 10, 20, 20]), "not inside the 64x48 frame"),
        (lambda m: m.update(phase_end_s=0.0), "must exceed"),
        (lambda m: m.update(source="phone"), "source must be"),
        (lambda m: m.update(fps="thirty"), 'fps must be a finite number, not "thirty"'),
        (lambda m: m.update(width=64.5), "width must be an integer"),
        (lambda m: m.update(has_force="yes"), "has_force must be true or false"),
        (lambda m: m.update(roi_px=[1, 2]), r"roi_px must be \[x, y, w, h\]"),
        (lambda m: m.update(depth_m=-0.02), "depth_m must be > 0, or null where it is not known"),
        (lambda m: m.update(depth_m=0), "depth_m must be > 0, or null where it is not kn.*not 0"),
        (lambda m: m.update(speed_mps=-1.0), "speed_mps must be > 0"),
        (lambda m: m.update(speed_mps=1e300), r"speed_mps must be 1e-09..1e\+06, or null.*1e\+300"),
        (lambda m: m.update(depth_m=1e308), r"depth_m must be 1e-09..1e\+06, or null.*1e\+308"),
    ],
)
def test_bad_meta(data: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    path = data / "sand" / "c000" / "meta.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))
    with pytest.raises(GmvhError, match=message) as exc:
        load_clip(path.parent)
    assert str(path) in str(exc.value)


def test_corrupt_and_missing_video(data: Path) -> None:
    video = data / "sand" / "c000" / "video.mp4"
    video.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(GmvhError, match="video"):
        load_clip(video.parent)
    video.unlink()
    with pytest.raises(GmvhError, match="not found"):
        load_clip(video.parent)


def test_dataset_version_and_empty(tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="not found"):
        load_dataset(tmp_path / "none")
    root = init_dataset(tmp_path / "d")
    with pytest.raises(GmvhError, match="no clips"):
        load_dataset(root)
    (root / "dataset.json").write_text('{"format_version": 99}')
    with pytest.raises(GmvhError, match="version 99"):
        load_dataset(root)


def test_clip_id_must_match_its_folder_in_a_data_set(data: Path) -> None:
    path = data / "sand" / "c000" / "meta.json"
    meta = json.loads(path.read_text())
    path.write_text(json.dumps({**meta, "clip_id": "c001"}))
    load_clip(path.parent)  # a lone clip folder may be named anything
    with pytest.raises(GmvhError, match="sand/c001 do not match its folder sand/c000") as exc:
        load_dataset(data)
    assert str(path) in str(exc.value)


def test_a_material_the_data_set_lacks_is_named(data: Path) -> None:
    assert [c.key for c in load_dataset(data, materials=["sand"]).clips] == ["sand/c000"]
    with pytest.raises(
        GmvhError, match=r"no clips of material\(s\) snad \(the data set holds sand\)"
    ):
        load_dataset(data, materials=["sand", "snad"])  # (track --material with a typo)


def test_an_interrupted_writes_hidden_leftovers_are_no_clips(data: Path) -> None:
    import shutil

    # io.atomic_dir's temp and old folders, left by a kill in its last steps
    shutil.copytree(data / "sand" / "c000", data / "sand" / ".c000.old-123")
    shutil.copytree(data / "sand" / "c000", data / ".hidden" / "c000")
    assert [c.key for c in load_dataset(data).clips] == ["sand/c000"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("t,fx,fy\n0,1,2\n1,1,2\n", "header must be"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1", "truncated"),
        # cut inside the last number: every row whole, but no line end
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,2\n0.2,1,-0.00037", r"looks truncated: last line \(4\)"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,nan,2\n", "row 3 has a NaN"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.2,1,2\n0.1,1,2\n", "not strictly increasing at row 4"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,x,2\n0.2,1,2\n", "row 3: non-numeric value 'x'$"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1_0,2\n0.2,1,2\n", "row 3: non-numeric value '1_0'$"),
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,1,\n", r"row 3: non-numeric value '' \(truncated file\?\)"),
        ("t_s,fx_n,fy_n\n0,1,2\n", "fewer than 2"),
        # rows are numbered by their line in the file, blank lines counted
        ("t_s,fx_n,fy_n\n0,1,2\n\n0.1,x,2\n0.2,1,2\n", "row 4: non-numeric value 'x'$"),
        ("t_s,fx_n,fy_n\n\n0,1,2\n0.1,nan,2\n", "row 4 has a NaN"),
        ("t_s,fx_n,fy_n\n0,1,2\n\n0.2,1,2\n0.1,1,2\n", "not strictly increasing at row 5"),
        # finite but past any drag: 1e308 overflowed the phase fit and the scale into NaN
        ("t_s,fx_n,fy_n\n0,1,2\n0.1,2,-1e308\n", r"row 3: a force of 1e\+308 N in size, over"),
        # (its time differences overflowed with numpy's warning)
        ("t_s,fx_n,fy_n\n0,1,2\n1e308,2,1\n", r"row 3: a time of 1e\+308 s, over 1e\+12 s"),
    ],
)
def test_bad_force_csv(text: str, message: str) -> None:
    with pytest.raises(GmvhError, match=message):
        parse_force_csv(text, "force.csv")


def test_binary_force_csv_in_a_data_set(data: Path) -> None:
    clip = load_clip(data / "sand" / "c000")
    clip.force_path.write_bytes(bytes(range(256)))
    with pytest.raises(GmvhError, match="not a text CSV") as exc:
        clip.load_force()
    assert str(clip.force_path) in str(exc.value)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=2, max_size=40))
def test_force_csv_round_trip(values: list[tuple[float, float]]) -> None:
    t = np.arange(len(values)) * 0.01
    fx, fy = (np.array(v) for v in zip(*values, strict=True))
    back = parse_force_csv(format_force_csv(Force(t, fx, fy)), "x")
    np.testing.assert_allclose(back.t_s, t, atol=1e-6)
    np.testing.assert_allclose(back.fx_n, fx, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(back.fy_n, fy, rtol=1e-5, atol=1e-3)


def test_resample_spans_the_phase_from_its_start_to_its_end() -> None:
    """The n samples of a phase run from t0 to t1 inclusive: stopping one step short of t1
    (endpoint=False) stretched every curve in time and lost the force at the phase's end."""
    t = np.linspace(0.0, 2.0, 201)
    ramp = Force(t, 1.0 + 3.0 * t, 4.0 * t)  # resultant 1 + 3 t along x, 4 t along y
    got = ramp.resample(0.5, 1.5, 11)
    want = np.hypot(1.0 + 3.0 * np.linspace(0.5, 1.5, 11), 4.0 * np.linspace(0.5, 1.5, 11))
    assert got.dtype == np.float32 and got.shape == (11,)
    assert got[0] == pytest.approx(np.hypot(2.5, 2.0), rel=1e-5)  # the force at t0
    assert got[-1] == pytest.approx(np.hypot(5.5, 6.0), rel=1e-5)  # the force at t1
    np.testing.assert_allclose(got, want, rtol=1e-3)  # (interpolated between 10 ms samples)
    whole = ramp.resample(0.0, 2.0, 3)  # the whole recording: its first, middle, last sample
    np.testing.assert_allclose(whole, [1.0, np.hypot(4.0, 4.0), np.hypot(7.0, 8.0)], rtol=1e-5)


def test_same_recordings_tells_a_copy_from_another_data_set(data: Path, tmp_path: Path) -> None:
    """Tracks and runs key clips by name: a copy (a study sent on) holds the same recordings
    under those names; another recording under the same name, or no shared name, does not."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    write_clip(copy, _meta(clip_id="c001"), _frames(), _force())  # more clips: still a copy
    assert same_recordings(data, copy) and same_recordings(copy, data)
    force = copy / "sand" / "c000" / "force.csv"
    force.write_text(force.read_text().replace("0.", "2.", 1))
    assert not same_recordings(data, copy)
    other = init_dataset(tmp_path / "other", "[materials]\n")
    write_clip(other, _meta(clip_id="c009"), _frames(), _force())
    assert not same_recordings(data, other)  # no clip name in common
    redone = tmp_path / "redone"
    shutil.copytree(data, redone)
    write_clip(redone, _meta(), [f // 3 for f in _frames()], _force())  # another video only
    assert not same_recordings(data, redone)


def test_a_named_pipe_in_place_of_a_file_is_refused_not_read(data: Path) -> None:
    """A QA sweep: a FIFO as a clip's meta.json hung `gmvh track`, `simulate` and `train` until
    they were killed (a FIFO's read waits for a writer), and a FIFO video or force.csv was
    "file not found". Each is now named for what it is, before it is read (a video read in
    several passes cannot come through a pipe; a --force the user names may, below)."""
    import os

    from gmvh_core.video import iter_frames, probe_video, video_damage

    clip = data / "sand" / "c000"
    os.mkfifo(data / "pipe.mp4")
    for call in (probe_video, lambda p: next(iter_frames(p))):
        with pytest.raises(GmvhError, match="a named pipe \\(FIFO\\), not a video file"):
            call(data / "pipe.mp4")
    assert video_damage(data / "pipe.mp4") == "a named pipe (FIFO), not a video file"
    (clip / "force.csv").unlink()
    os.mkfifo(clip / "force.csv")
    with pytest.raises(GmvhError, match="force.csv: a named pipe \\(FIFO\\), not a force file"):
        load_clip(clip, check_video=False)
    (clip / "force.csv").unlink()
    (clip / "meta.json").rename(clip / "meta.kept")
    os.mkfifo(clip / "meta.json")
    with pytest.raises(GmvhError, match="meta.json: a named pipe \\(FIFO\\), not a JSON file"):
        load_dataset(data)


def test_a_link_to_nothing_in_a_data_set_is_said(data: Path, tmp_path: Path, caplog) -> None:
    """A QA sweep: a material linked to a drive not mounted (or a clip linked to a folder
    since moved) read as a data set without it, exit 0, without a word."""
    write_clip(data, _meta(material="rice", clip_id="c000"), _frames(), _force())
    (data / "rice").rename(tmp_path / "elsewhere")
    (data / "rice").symlink_to(tmp_path / "unmounted" / "rice")
    (data / "sand" / "c001").symlink_to(tmp_path / "gone")
    with caplog.at_level("WARNING"):
        clips = load_dataset(data).clips
    assert [c.key for c in clips] == ["sand/c000"]
    assert "2 link(s) to nothing skipped (rice -> " in caplog.text
    assert "a drive not mounted, or a folder moved?" in caplog.text


def test_a_file_the_user_names_may_come_through_a_pipe(data: Path) -> None:
    """A review: refusing every FIFO also refused `--force <(...)` and `--marks <(...)`, which
    worked before. A file the user names is read from a pipe; one gmvh finds in a data set
    (a video it fingerprints: a repeat `gmvh track` and `gmvh train` hung there) is not."""
    import hashlib
    import os
    import threading

    from gmvh_core.ingest.forcecsv import read_text
    from gmvh_core.io import feed_file, read_json

    pipe = data / "pipe"
    for text, read in (
        ("t_s,fx_n,fy_n\n0,1,2\n", read_text),
        ('{"sand": {"size_class": 0}}', lambda p: read_json(p, pipe_ok=True)),
    ):
        os.mkfifo(pipe)
        writer = threading.Thread(target=pipe.write_text, args=(text,))
        writer.start()
        got = read(pipe)
        writer.join(timeout=10)
        assert got in (text, {"sand": {"size_class": 0}})
        pipe.unlink()
    os.mkfifo(pipe)
    with pytest.raises(GmvhError, match="pipe: a named pipe \\(FIFO\\), not a file"):
        feed_file(hashlib.sha256(), pipe)
    with pytest.raises(GmvhError, match="pipe: a named pipe \\(FIFO\\), not a JSON file"):
        read_json(pipe)
