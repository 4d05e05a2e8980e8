"""Contracts of the motion and appearance statistics, the tracks basis, video I/O and the
catalog that the module tests left open: numbers worked out by hand from the docstrings,
boundaries of the checks, and the errors a user sees."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np
import pytest

from gmvh_core.analysis import appearance
from gmvh_core.analysis.appearance import backdrop_colour, count_holes, track_appearance
from gmvh_core.analysis.motion import (
    LAG,
    MOTION_FEATURES,
    grid_edges,
    motion_features,
    window_stats,
)
from gmvh_core.analysis.trackpca import TrackBasis
from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.tracking.result import TrackResult
from gmvh_core.video import probe_video, read_frames, write_video

TOP10, KURT, COHERENT, EXTENT = range(len(MOTION_FEATURES))


# ---- motion statistics ------------------------------------------------------------------


def _grid(rows: int, cols: int) -> np.ndarray:
    """Positions [2, P] of a rows x cols grid of spacing 1 (x = column, y = row)."""
    r, n = np.divmod(np.arange(rows * cols), cols)
    return np.stack([n, r]).astype(float)


def _moved(p0: np.ndarray, cols: int, moves: dict[int, float], axis: int = 1) -> np.ndarray:
    """p0 with the points of column c moved by moves[c] along `axis`."""
    p1 = p0.copy()
    for c, v in moves.items():
        p1[axis, np.arange(p0.shape[1]) % cols == c] += v
    return p1


def _kurt_of_spikes(spikes: int, edges: int) -> float:
    """Pearson kurtosis of `spikes` equal strains among `edges` (the rest 0), by hand."""
    p = spikes / edges
    return ((1 - p) ** 3 + p**3) / (p * (1 - p))


def test_a_two_block_window_gives_the_statistics_worked_out_by_hand() -> None:
    """5 x 5 grid, its two left columns slide by 1: 5 crack edges of strain 1 among 40."""
    p0 = _grid(5, 5)
    p1 = _moved(p0, 5, {0: 1.0, 1: 1.0})
    ok = np.ones(25, bool)
    s = window_stats(p0, p1, ok, grid_edges(5, 5))
    assert s[TOP10] == pytest.approx(4 / 5)  # the 4 (10% of 40) largest of a total of 5
    assert s[KURT] == pytest.approx(math.log(_kurt_of_spikes(5, 40)))  # Pearson, not excess
    # moving edges touch the moved block: 5 + 8 inside it (carried along), 5 across the crack
    assert s[COHERENT] == pytest.approx(13 / 18)
    assert s[EXTENT] == pytest.approx(10 / 25)


def test_coherent_and_moving_thresholds_are_a_quarter_and_half_the_90th_percentile() -> None:
    """4 x 12 grid: columns 0-1 move 1, column 2 moves 0.4 (between a quarter and a half of
    the 90th-percentile move, 1), the rest stay."""
    p0 = _grid(4, 12)
    p1 = _moved(p0, 12, {0: 1.0, 1: 1.0, 2: 0.4})
    s = window_stats(p0, p1, np.ones(48, bool), grid_edges(4, 12))
    # moving (>= 0.25): 12 along-row and 9 across edges touching columns 0-2; coherent: the
    # 10 inside columns 0-1 and the 3 inside column 2
    assert s[COHERENT] == pytest.approx(13 / 21)
    assert s[EXTENT] == pytest.approx(8 / 48)  # points moving at least half of 1


def test_a_dead_points_position_takes_no_part() -> None:
    """A point not alive at both ends (its position garbage) drops out with its edges."""
    p0 = _grid(5, 5)
    p1 = _moved(p0, 5, {0: 1.0, 1: 1.0})
    ok = np.ones(25, bool)
    ok[14] = False  # row 2's last point, in the still block (3 edges)
    p1[:, 14] = 100.0
    s = window_stats(p0, p1, ok, grid_edges(5, 5))
    assert s[TOP10] == pytest.approx(4 / 5)
    assert s[COHERENT] == pytest.approx(13 / 18)
    assert s[EXTENT] == pytest.approx(10 / 24)


def test_a_window_needs_twenty_live_edges_and_twenty_are_enough() -> None:
    """3 x 5 grid (22 edges): one dead corner leaves 20 (finite), two leave 18 (NaN)."""
    p0 = _grid(3, 5)
    p1 = _moved(p0, 5, {0: 1.0, 1: 1.0})
    edges = grid_edges(3, 5)
    ok = np.ones(15, bool)
    ok[0] = False
    assert np.isfinite(window_stats(p0, p1, ok, edges)).all()
    ok[14] = False
    assert np.isnan(window_stats(p0, p1, ok, edges)).all()


def _clip(steps: int, rows: int = 5, cols: int = 10) -> np.ndarray:
    """Featurized tracks [3, T, R, N] (spacing 0.1): columns 0-1 slide down 0.1 a window in
    the first window, columns 0-2 in every later one."""
    p = _grid(rows, cols) * 0.1
    out = np.empty((2, steps, rows * cols))
    for t in range(steps):
        later = 0.1 * max(t - LAG, 0) / LAG
        first = 0.1 * min(t, LAG) / LAG + later
        out[:, t] = _moved(p, cols, {0: first, 1: first, 2: later})
    x = np.concatenate([out, np.ones((1, steps, rows * cols))])
    return x.reshape(3, steps, rows, cols).astype(np.float64)


def test_the_clip_value_is_the_median_over_three_windows() -> None:
    """Windows of 2 then 3 sliding columns (of 10): extents 0.2, 0.3, 0.3; median 0.3."""
    f = motion_features(_clip(3 * LAG + 1))
    assert f[EXTENT] == pytest.approx(0.3)
    assert f[COHERENT] == pytest.approx(22 / 27)  # 27 moving edges, 5 across the crack


def test_a_clip_needs_three_whole_windows() -> None:
    """3 * LAG steps hold two windows of LAG steps (NaN); one step more holds three."""
    assert np.isnan(motion_features(_clip(3 * LAG))).all()
    assert np.isfinite(motion_features(_clip(3 * LAG + 1))).all()


def test_a_point_that_dies_mid_window_is_left_out_of_that_window() -> None:
    """A still corner point lost (mask 0, position 0, as featurize writes) after step 12."""
    x = _clip(3 * LAG + 1)
    x[:, 12:, -1, -1] = 0.0
    f = motion_features(x)
    assert f[EXTENT] == pytest.approx(15 / 49)
    assert f[COHERENT] == pytest.approx(22 / 27)


def test_the_alive_mask_is_the_last_channel_and_nan_positions_are_not_alive() -> None:
    """pos_disp inputs (C = 5) read their mask from the last channel; a NaN position under a
    mask of 1 counts as not alive rather than making every window NaN."""
    x = _clip(3 * LAG + 1)
    five = np.concatenate([x[:2], np.zeros_like(x[:2]), x[2:]])
    np.testing.assert_allclose(motion_features(five), motion_features(x))
    lost, nan = x.copy(), x.copy()
    lost[-1, :, -1, -1] = 0.0
    nan[:2, :, -1, -1] = np.nan
    assert np.isfinite(motion_features(nan)).all()
    np.testing.assert_allclose(motion_features(nan), motion_features(lost))
    with pytest.raises(GmvhError, match=r"expected \(C >= 3"):
        motion_features(x[:2])  # positions without a mask


# ---- appearance: holes in the bed -------------------------------------------------------

H, W = 120, 160
BACK = np.array([60, 70, 90], np.uint8)
ROI = np.array([40, 30, 60, 80])  # x y w h: bottom row 110
SURFACE = 40


def _bed(surface: int = SURFACE, seed: int = 0) -> np.ndarray:
    """A frame: plain backdrop above `surface`, grains (far from the backdrop) below."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = BACK
    rng = np.random.default_rng(seed)
    img[surface:] = rng.integers(150, 230, (H - surface, W, 3)).astype(np.uint8)
    return img


def _holes(n: int, cols: range = range(44, 150, 12), size: int = 8) -> np.ndarray:
    """A bed with n holes of size x size px in the columns `cols` (rows 60 to 100)."""
    img = _bed()
    spots = [(r, c) for r in range(60, 100, 12) for c in cols]
    for r, c in spots[:n]:
        img[r : r + size, c : c + size] = BACK
    return img


def _count(img: np.ndarray, min_area: float = 36.0) -> float:
    return count_holes(img, ROI, BACK.astype(np.float32), (40, W), min_area)


def test_only_holes_in_the_bed_count() -> None:
    """A gap within 12 px below the surface or below the ROI's bottom is not a hole; one
    inside counts."""
    img = _bed()
    img[SURFACE + 2 : SURFACE + 10, 60:68] = BACK  # just under the surface
    img[111:119, 60:68] = BACK  # below the ROI (its bottom row is 109)
    assert _count(img) == 0
    img[96:104, 60:68] = BACK  # inside the bed, above the ROI's bottom
    assert _count(img) == 1


def test_a_hole_of_one_grid_cell_counts_and_diagonal_pieces_join() -> None:
    """Holes of exactly min_area px count; two 5x5 pieces touching at a corner are one
    8-connected hole of 50 px."""
    img = _bed()
    img[60:66, 60:66] = BACK  # 36 px
    assert _count(img, 36.0) == 1
    img = _bed()
    img[60:65, 60:65] = BACK
    img[65:70, 65:70] = BACK
    assert _count(img, 36.0) == 1


def test_too_little_bed_gives_nan_and_enough_gives_a_count() -> None:
    """Region 120 columns wide, bed rows from surface + 13 to 109: 480 px is too few (NaN),
    600 px is enough."""
    assert math.isnan(_count(_bed(surface=93)))
    assert _count(_bed(surface=92)) == 0


def test_the_backdrop_is_judged_on_all_its_top_rows() -> None:
    """Top rows plain for 5 rows and textured below, up to row 20: not a plain backdrop."""
    img = _bed()
    img[5:20] = np.random.default_rng(1).integers(0, 255, (15, W, 3)).astype(np.uint8)
    assert backdrop_colour(img) is None


def _fake_video(monkeypatch: pytest.MonkeyPatch, frames: list[np.ndarray]) -> None:
    """clip_appearance reads `frames` as iter_frames would a video (start, stop, step)."""

    def fake(
        video: object, start: int = 0, stop: int | None = None, gray: bool = False, step: int = 1
    ) -> Iterator[np.ndarray]:
        return iter(frames[start:stop:step])

    monkeypatch.setattr(appearance, "iter_frames", fake)


def test_growth_is_the_median_of_the_last_third_over_the_first_read_from_the_first_frame(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Tracked frames 30..150, every 15th read (9): early holes 0, 0, 9 (median 0), late
    5, 10, 10 (median 10, the last tracked frame included); untracked frames hold 12."""
    holes = {30: 0, 45: 0, 60: 9, 75: 5, 90: 5, 105: 5, 120: 5, 135: 10, 150: 10}
    base = _holes(12)
    frames = [_holes(holes[i]) if i in holes else base for i in range(151)]
    _fake_video(monkeypatch, frames)
    got = appearance.clip_appearance("v.mp4", ROI, np.arange(30, 151), 6.0, "right")
    assert got[0] == pytest.approx(math.log1p(10) - math.log1p(0))


def _tracks(n_points: int, config: dict[str, str]) -> TrackResult:
    t, r = 31, 2
    return TrackResult(
        points=np.zeros((2, t, r, n_points), np.float32),
        visible=np.ones((t, r, n_points), bool),
        frame_index=np.arange(t, dtype=np.int32),
        row_start_step=np.zeros(r, np.int32),
        fb_error=np.zeros((t, r, n_points), np.float32),
        app_error=np.zeros((t, r, n_points), np.float32),
        roi=ROI.astype(np.int32),
        config=config,
    )


def test_track_appearance_uses_the_grid_spacing_and_the_tracks_entry_edge(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """ROI 60 px wide, 7 points a row: cell 10 px, so a 9x9 hole (81 px) is a pore; holes right
    of the ROI count where the grains enter from the right, not where the tracks say left."""
    pores = [_bed()] * 16 + [_holes(6, size=9)] * 15
    _fake_video(monkeypatch, pores)
    assert track_appearance("v.mp4", _tracks(7, {}), "right")[0] == 0.0
    right = [_bed()] * 16 + [_holes(6, cols=range(110, 150, 12), size=11)] * 15
    _fake_video(monkeypatch, right)
    assert track_appearance("v.mp4", _tracks(7, {}), "right")[0] > 1.0
    assert track_appearance("v.mp4", _tracks(7, {"entry_edge": "left"}), "right")[0] == 0.0


# ---- the tracks basis -------------------------------------------------------------------


def _inputs(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 3, 4, 2, 3)) + 5.0).astype(np.float32)


def test_basis_is_centred_and_keeps_at_most_n_minus_1_components() -> None:
    """The fit clips' projections have mean 0 (the data mean is removed); 3 clips span 2."""
    x = _inputs(12)
    basis = TrackBasis.fit(x, 4)
    np.testing.assert_allclose(basis.mean, x.reshape(12, -1).mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(basis.project(x).mean(axis=0), 0.0, atol=1e-4)
    assert TrackBasis.fit(x[:3], 4).dim == 2


def test_projecting_more_than_256_clips_projects_every_clip() -> None:
    """(x - mean) @ comps / scale for each of 300 clips, not only the first slice."""
    x = _inputs(300, seed=1)
    basis = TrackBasis.fit(x[:20], 3)
    got = basis.project(x)
    want = (x.reshape(300, -1).astype(np.float64) - basis.mean) @ basis.comps / basis.scale
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(got[256:], basis.project(x[256:]), rtol=1e-6)


def test_a_basis_file_whose_parts_disagree_is_refused(tmp_path: Path) -> None:
    """A scale of the wrong length, or a shape not matching the mean, names the file."""
    bad = tmp_path / "b.npz"
    np.savez(bad, mean=np.zeros(24), comps=np.zeros((24, 2)), scale=np.ones(3),
             shape=np.array([3, 4, 2]))  # fmt: skip
    with pytest.raises(GmvhError, match="inconsistent tracks basis") as err:
        TrackBasis.load(bad)
    assert str(bad) in str(err.value)
    np.savez(bad, mean=np.zeros(24), comps=np.zeros((24, 2)), scale=np.ones(2),
             shape=np.array([5, 5]))  # fmt: skip
    # (the shape read "(np.int64(5), np.int64(5))": numpy's reprs)
    with pytest.raises(GmvhError, match=r"tracks basis shape \(5, 5\) does not match its 24 "):
        TrackBasis.load(bad)


# ---- video ------------------------------------------------------------------------------


def _grey(n: int) -> list[np.ndarray]:
    return [np.full((32, 48, 3), 10 * i, np.uint8) for i in range(n)]


def test_write_video_without_frames_names_the_file(tmp_path: Path) -> None:
    """No frames is an error naming the file, not a 0-frame video."""
    path = tmp_path / "none.mp4"
    with pytest.raises(GmvhError, match="no frames to write") as err:
        write_video(path, [], 30.0)
    assert str(path) in str(err.value)


def test_a_fractional_frame_rate_and_the_crf_are_kept(tmp_path: Path) -> None:
    """29.97 fps reads back as 29.97; a higher crf writes a smaller file."""
    path = tmp_path / "ntsc.mp4"
    write_video(path, _grey(6), 29.97)
    assert probe_video(path).fps == pytest.approx(29.97, abs=0.005)
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(4)]
    sizes = []
    for crf in (10, 40):
        write_video(tmp_path / f"c{crf}.mp4", noise, 30.0, crf=crf)
        sizes.append((tmp_path / f"c{crf}.mp4").stat().st_size)
    assert sizes[1] < sizes[0] / 2


def test_a_folder_and_an_empty_range_are_named(tmp_path: Path) -> None:
    """A folder given as a video says so; a range past the end says which range."""
    folder = tmp_path / "clip.mp4"
    folder.mkdir()
    with pytest.raises(GmvhError, match="clip.mp4: is a folder, not a video file"):
        probe_video(folder)
    path = tmp_path / "v.mp4"
    write_video(path, _grey(5), 30.0)
    with pytest.raises(GmvhError, match=r"v.mp4: no decodable frames in range \[50, 60\)"):
        read_frames(path, 50, 60)


def test_a_matroska_file_missing_a_quarter_is_named_truncated(tmp_path: Path) -> None:
    """A cut well inside the tolerance of the header's duration (3 s) is still a cut."""
    full = tmp_path / "full.mkv"
    rng = np.random.default_rng(0)
    with av.open(str(full), "w") as c:
        s = c.add_stream("mpeg4", rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        for _ in range(90):
            img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            for packet in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(packet)
        for packet in s.encode():
            c.mux(packet)
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 3 // 4])
    with pytest.raises(GmvhError, match="cut.mkv: its streams end at .* the file is truncated"):
        probe_video(cut)


# ---- catalog ----------------------------------------------------------------------------

MATERIAL = """[materials.{name}]
label = "{name}"
size_mm = {size}
sim_radius_mm = 1.5
size_rel_std = 0.08
shape = "round"
n_vertices = 12
aspect = 1.05
density_kg_m3 = 760
friction = 0.35
restitution = 0.15
cohesion = 0.0
colour = [228, 196, 104]
colour_var = 0.08
texture = 0.35
size_class = "{cls}"
{extra}
"""


def _catalog(tmp_path: Path, *materials: tuple[str, float, str], extra: str = "") -> Path:
    """A catalog file of (name, size_mm, size_class) materials, `extra` lines in the first."""
    text = "".join(MATERIAL.format(name=n, size=s, cls=c, extra=extra if i == 0 else "")
                   for i, (n, s, c) in enumerate(materials))  # fmt: skip
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def test_edge_values_load_and_integers_load_as_floats(tmp_path: Path) -> None:
    """sim_radius_mm 20, colour 255, a 100-character name load; an integer density is a float."""
    path = _catalog(tmp_path, ("a" * 100, 2.0, "small"))
    text = path.read_text().replace("sim_radius_mm = 1.5", "sim_radius_mm = 20")
    path.write_text(text.replace("[228, 196, 104]", "[255, 255, 255]"))
    m = load_catalog(path)["a" * 100]
    assert m.sim_radius_mm == 20.0 and m.colour == (255, 255, 255)
    assert type(m.density_kg_m3) is float and m.density_kg_m3 == 760.0


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ("density_kg_m3 = 0", "materials.a.density_kg_m3 must be > 0"),
        ("texture = -0.1", "materials.a.texture must be in 0..1"),
        ("friction = -0.5", "materials.a.friction must be >= 0"),
        ("friction = true", "materials.a.friction must be a number"),
        # (booleans were taken as 1 and 0 and reached meta.json as true and false)
        ("colour = [true, false, 1]", r"materials.a.colour must be \[r, g, b\] with integers"),
    ],
)
def test_bad_values_at_the_edges_are_named(tmp_path: Path, line: str, problem: str) -> None:
    """Zero where > 0 is needed, below 0 where 0..1 or >= 0, a boolean for a number."""
    path = _catalog(tmp_path, ("a", 2.0, "small"))
    field = line.split(" =")[0]
    lines = [line if ln.startswith(f"{field} =") else ln for ln in path.read_text().splitlines()]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(GmvhError, match=problem) as err:
        load_catalog(path)
    assert str(path) in str(err.value)


def test_a_catalog_not_in_utf8_is_named_unreadable(tmp_path: Path) -> None:
    """Latin-1 bytes in a catalog give a one-line error naming the file, not a traceback."""
    path = _catalog(tmp_path, ("a", 2.0, "small"))
    path.write_bytes(path.read_bytes().replace(b'label = "a"', b'label = "caf\xe9"'))
    with pytest.raises(GmvhError, match="unreadable catalog") as err:
        load_catalog(path)
    assert str(path) in str(err.value)


def test_class_contradictions_name_the_smallest_and_count_the_rest(tmp_path: Path) -> None:
    """A small material of 9 mm is larger than the medium ones of 3 and 5 mm (the smallest
    named, one more counted); equal sizes of different classes do not contradict."""
    path = _catalog(tmp_path, ("big", 9.0, "small"), ("m3", 3.0, "medium"),
                    ("m5", 5.0, "medium"), ("l9", 9.0, "large"))  # fmt: skip
    lines = load_catalog(path).class_contradictions()
    assert lines == [
        "materials.big: size_class 'small' with size_mm 9, more than m3's 3 of class "
        "'medium' (and 1 more)"
    ]
    path = _catalog(tmp_path, ("one", 3.0, "small"), ("two", 5.0, "medium"), ("l", 4.0, "large"))
    assert load_catalog(path).class_contradictions() == [
        "materials.two: size_class 'medium' with size_mm 5, more than l's 4 of class 'large'"
    ]
