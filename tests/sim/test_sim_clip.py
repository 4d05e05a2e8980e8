"""Simulated clips: format round trip, ground truth vs rendered texture, skip and atomicity."""

from __future__ import annotations

import importlib.metadata
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.catalog import Catalog, load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.provenance import git_commit
from gmvh_core.recording import load_clip, load_dataset
from gmvh_core.sim import PRESETS, derive_seed, simulate_clip, simulate_dataset
from gmvh_core.sim import render as render_mod
from gmvh_core.sim.bed import pour_and_settle
from gmvh_core.sim.drag import run_drag
from gmvh_core.video import read_frames


def test_round_trip_through_the_loader(tiny_data: Path) -> None:
    ds = load_dataset(tiny_data, check_video=True)
    assert ds.materials == ["beach_near", "glass_beads"]
    assert (tiny_data / "catalog.toml").read_text() == load_catalog().text
    cfg = PRESETS["tiny"]
    for clip in ds.clips:
        m = clip.meta
        assert m.source == "synthetic" and m.entry_edge == "right"
        assert (m.width, m.height, m.n_frames, m.fps) == (640, 480, cfg.frames, 30.0)
        assert (
            m.depth_m == pytest.approx(0.02)
            and m.speed_mps == 0.015
            and m.sim_speed_mps == cfg.sim_speed_mps
        )
        assert m.px_per_m == pytest.approx(4000)
        assert m.material_params == load_catalog()[m.material].to_dict()
        assert m.extra["n_grains"] > 0 and "timings_s" in m.extra
        made_by = m.extra["provenance"]  # which code made this clip
        assert made_by["git_commit"] == git_commit()
        assert made_by["packages"]["pymunk"] == importlib.metadata.version("pymunk")
        x, y, w, h = m.roi_px or [0, 0, 0, 0]
        assert (
            100 <= w <= 130
            and y < cfg.surface_px_y
            and y + h == pytest.approx(cfg.surface_px_y + cfg.depth_mm * cfg.px_per_mm, abs=1)
        )
        force = clip.load_force()
        assert np.median(np.diff(force.t_s)) <= 0.01  # >= 100 Hz
        assert force.t_s[0] <= m.phase_start_s and force.t_s[-1] >= m.phase_end_s
        assert np.isfinite(clip.phase_force(50)).all()
        truth = clip.load_truth()
        assert truth["grain_visible"].any(axis=1).all()
        box = truth["probe_box_px"]
        assert np.allclose(box[:, 0], box[0, 0], atol=1.0)  # the camera moves with the probe
        assert read_frames(clip.video_path).shape == (cfg.frames, 480, 640, 3)


def test_phase_spans_enough_frames_in_the_default_config() -> None:
    cfg = PRESETS["gm15"]
    assert cfg.frames == 300 and cfg.depth_cm == 6.0 and cfg.speed_mps == 0.015
    first, last = cfg.ramp_s * cfg.fps, cfg.frames - 1
    assert last - first + 1 >= 160


def _sample(img: np.ndarray, p: np.ndarray) -> np.ndarray:
    x, y = np.round(p[:, 0]).astype(int), np.round(p[:, 1]).astype(int)
    return img[y, x].astype(np.float64)


def _rot(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    return np.concatenate([c * d[:, :1] - s * d[:, 1:], s * d[:, :1] + c * d[:, 1:]], 1)


def test_truth_transform_lands_on_the_same_texture() -> None:
    mat = load_catalog()["cat_litter"]
    cfg = PRESETS["tiny"].with_(frames=45, image_noise=0.0, blur_px=0.0, light_change=0.0)
    bed = pour_and_settle(mat, cfg, 5)
    drag = run_drag(bed, mat, cfg, cfg.bed_behind_mm + 2)
    cam = render_mod.make_camera(drag, cfg)
    truth = render_mod.make_truth(drag, bed, cam, cfg)
    look = render_mod.make_look(mat, truth, cfg, np.random.default_rng(0))
    k = cfg.frames - 1
    img0, imgk = (render_mod.render_frame(look, truth, f, cfg) for f in (0, k))
    xy0, xyk = truth["grain_xy"][0], truth["grain_xy"][k]
    a0, ak = truth["grain_angle"][0], truth["grain_angle"][k]
    r = truth["grain_radius_px"]

    def inside(p: np.ndarray) -> np.ndarray:
        return (p[:, 0] > r + 2) & (p[:, 0] < 600) & (p[:, 1] > r + 2) & (p[:, 1] < 470 - r)

    turned = np.flatnonzero(inside(xy0) & inside(xyk) & (np.abs(ak - a0) > 0.25))
    assert len(turned) >= 5, "too few grains turned to test the angle convention"
    rng = np.random.default_rng(1)
    g = np.repeat(turned, 8)
    phi = rng.uniform(0, 2 * np.pi, len(g))
    d0 = 0.4 * r[g, None] * np.stack([np.cos(phi), np.sin(phi)], 1)  # offsets in frame 0
    ok = _sample(img0, xy0[g] + d0)
    good = _sample(imgk, xyk[g] + _rot(ak[g] - a0[g], d0))
    wrong = _sample(imgk, xyk[g] + _rot(a0[g] - ak[g], d0))
    err_good = np.abs(ok - good).mean()
    err_wrong = np.abs(ok - wrong).mean()
    print(f"texture error: true convention {err_good:.1f}, flipped {err_wrong:.1f}")
    assert err_good < 0.5 * err_wrong, (err_good, err_wrong)
    # and the docs' formula: a grain-local point (u, v) is at xy + R(angle) (u, v)
    uv = _rot(-a0[g], d0)
    assert np.allclose(xy0[g] + _rot(a0[g], uv), xy0[g] + d0, atol=1e-4)


def test_skip_finished_and_new_clips(tiny_data: Path, tmp_path: Path) -> None:
    data = tmp_path / "data"  # a copy: the session's tiny_data stays one clip a material
    shutil.copytree(tiny_data, data)
    meta = data / "glass_beads" / "c000" / "meta.json"
    before = meta.stat().st_mtime_ns
    paths = simulate_dataset(data, load_catalog(), ["glass_beads"], 2, 3, PRESETS["tiny"])
    assert [p.name for p in paths] == ["c000", "c001"]
    assert meta.stat().st_mtime_ns == before
    assert load_clip(paths[1]).meta.seed == derive_seed(3, "glass_beads", 1)
    # the tiny preset settles one bed per material: both clips name it (learn/data.bed_of)
    bed = str(derive_seed(3, "glass_beads", "bed", 0))
    assert [load_clip(p).meta.extra["bed"] for p in paths] == [bed, bed]


def test_seeds_are_stable_and_distinct() -> None:
    assert derive_seed(0, "sand", 0) == derive_seed(0, "sand", 0)
    assert len({derive_seed(0, m, i) for m in ("sand", "millet") for i in range(5)}) == 10
    assert derive_seed(0, "sand", 0) != derive_seed(1, "sand", 0)
    assert 0 <= derive_seed(2**40, "x") < 2**63


def test_same_seed_same_clip(tmp_path: Path) -> None:
    mat = load_catalog()["glass_beads"]
    a = simulate_clip(mat, PRESETS["tiny"], 11, "c000", tmp_path / "a")
    b = simulate_clip(mat, PRESETS["tiny"], 11, "c000", tmp_path / "b")
    assert (a / "force.csv").read_text() == (b / "force.csv").read_text()


def test_friction_jitter_varies_each_clips_drag_and_records_it(tmp_path: Path) -> None:
    from gmvh_core.sim.clip import clip_material

    mat, tiny = load_catalog()["glass_beads"], PRESETS["tiny"]
    assert clip_material(mat, tiny, 11) is mat  # off by default: the catalog's friction
    shaky = tiny.with_(friction_jitter=0.3)
    got = [clip_material(mat, shaky, s).friction for s in range(40)]
    assert min(got) >= 0.7 * mat.friction and max(got) <= 1.3 * mat.friction
    assert np.ptp(got) > 0.4 * mat.friction and len(set(got)) == 40
    assert clip_material(mat, shaky, 11) == clip_material(mat, shaky, 11)  # from the seed
    plain = simulate_clip(mat, tiny, 11, "c000", tmp_path / "a")
    varied = simulate_clip(mat, shaky, 11, "c000", tmp_path / "b")
    meta = json.loads((varied / "meta.json").read_text())
    assert meta["extra"]["friction"] == clip_material(mat, shaky, 11).friction
    assert meta["material_params"]["friction"] == mat.friction  # the catalog's, as before
    assert "friction" not in json.loads((plain / "meta.json").read_text())["extra"]
    assert (plain / "force.csv").read_text() != (varied / "force.csv").read_text()
    for bad in (-0.1, 1.0):
        with pytest.raises(GmvhError, match="friction_jitter"):
            tiny.with_(friction_jitter=bad).validate()


def test_packing_jitter_pours_each_bed_with_less_friction_and_records_it(tmp_path: Path) -> None:
    from gmvh_core.sim.bed import pour_and_settle, pour_friction

    mat, tiny = load_catalog()["glass_beads"], PRESETS["tiny"]
    assert pour_friction(mat, tiny, 5) == mat.friction  # off by default
    varied = tiny.with_(packing_jitter=1.0)
    got = [pour_friction(mat, varied, s) for s in range(40)]
    assert min(got) >= 0.0 and max(got) <= mat.friction and np.ptp(got) > 0.7 * mat.friction
    assert pour_friction(mat, varied, 5) == pour_friction(mat, varied, 5)  # from the bed's seed
    plain, loose = pour_and_settle(mat, tiny, 5), pour_and_settle(mat, varied, 5)
    assert plain.pour_friction is None and loose.pour_friction == pour_friction(mat, varied, 5)
    assert np.array_equal(plain.radius, loose.radius)  # the same grains, otherwise packed
    assert not np.array_equal(plain.xy, loose.xy)
    clip = simulate_clip(mat, varied, 11, "c000", tmp_path / "a", bed_seed=5)
    meta = json.loads((clip / "meta.json").read_text())
    assert meta["extra"]["pour_friction"] == loose.pour_friction
    assert meta["material_params"]["friction"] == mat.friction  # dragged with the catalog's
    for bad in (-0.1, 1.5):
        with pytest.raises(GmvhError, match="packing_jitter"):
            tiny.with_(packing_jitter=bad).validate()


def test_interrupted_clip_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: object) -> object:
        yield np.zeros((480, 640, 3), np.uint8)
        raise KeyboardInterrupt

    monkeypatch.setattr("gmvh_core.sim.clip.iter_video", boom)
    with pytest.raises(KeyboardInterrupt):
        simulate_clip(load_catalog()["glass_beads"], PRESETS["tiny"], 1, "c000", tmp_path)
    assert list((tmp_path / "glass_beads").iterdir()) == []


def test_failed_first_simulate_leaves_no_data_set(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def boom(task: object) -> object:
        raise GmvhError(None, "drag blew up")

    monkeypatch.setattr("gmvh_core.sim.clip.run_task", boom)
    with pytest.raises(GmvhError, match="blew up"):
        simulate_dataset(tmp_path / "new", load_catalog(), ["glass_beads"], 1, 0, PRESETS["tiny"])
    assert not (tmp_path / "new").exists()  # not even dataset.json and catalog.toml


def test_cohesive_drag_is_reproducible(tmp_path: Path) -> None:
    """Bonded (cohesive) beds must repeat bit for bit: Chipmunk lists contacts in a
    pointer-keyed order, so the simulator sorts them before gluing grains."""
    material = load_catalog()["beach_near"]
    cfg = PRESETS["tiny"]
    forces = []
    for run in ("a", "b"):
        clip = simulate_clip(material, cfg, 7, "c000", tmp_path / run)
        forces.append((clip / "force.csv").read_bytes())
    assert forces[0] == forces[1]


def test_simulate_never_mixes_into_a_data_set_of_recordings(tmp_path: Path) -> None:
    cat, tiny = load_catalog(), PRESETS["tiny"]
    simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 3, tiny)
    meta = tmp_path / "glass_beads" / "c000" / "meta.json"
    real = tmp_path / "glass_beads" / "phone1"  # as gmvh ingest names a clip: its video's name
    real.mkdir()
    recorded = {**json.loads(meta.read_text()), "source": "real", "clip_id": "phone1"}
    (real / "meta.json").write_text(json.dumps(recorded))
    with pytest.raises(GmvhError, match=r"phone1/meta\.json: a real recording: simulate into"):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 2, 3, tiny)
    assert not (tmp_path / "glass_beads" / "c001").exists()


def test_resume_refuses_clips_of_other_settings(tmp_path: Path) -> None:
    cat, tiny = load_catalog(), PRESETS["tiny"]
    simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 3, tiny)
    meta = tmp_path / "glass_beads" / "c000" / "meta.json"
    with pytest.raises(
        GmvhError,
        match=r"meta\.json: this clip was simulated with other settings \(depth_cm 2, asked 3\)",
    ):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 2, 3, tiny.with_(depth_cm=3.0))
    with pytest.raises(GmvhError, match=r"\(seed\)"):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 4, tiny)
    heavy = replace(cat["glass_beads"], density_kg_m3=3000.0)
    with pytest.raises(GmvhError, match=r"\(material density_kg_m3\)"):
        other = Catalog(cat.path, cat.text, {"glass_beads": heavy})
        simulate_dataset(tmp_path, other, ["glass_beads"], 1, 3, tiny)
    assert not (tmp_path / "glass_beads" / "c001").exists()  # refused before simulating
    assert meta.is_file()
    # a clip made before a field existed was made with its default: same default, resumes;
    # a material that sets the newer field is another material
    old = json.loads(meta.read_text())
    del old["material_params"]["cohesion_reform"], old["extra"]["sim_config"]["reform_every_checks"]
    meta.write_text(json.dumps(old))
    simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 3, tiny)
    wet = replace(cat["glass_beads"], cohesion_reform=0.5)
    with pytest.raises(GmvhError, match=r"\(material cohesion_reform\)"):
        simulate_dataset(tmp_path, Catalog(cat.path, cat.text, {"glass_beads": wet}),
                         ["glass_beads"], 1, 3, tiny)  # fmt: skip
    # a clip drawn by the first renderer (before meta.json named one) is not mixed in
    del old["extra"]["render_version"]
    meta.write_text(json.dumps(old))
    with pytest.raises(GmvhError, match=r"renderer version 1, this gmvh draws 2"):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 3, tiny)
    meta.write_text("[]")  # valid JSON, but no clip's record
    with pytest.raises(GmvhError, match=r"meta\.json: not a clip's meta\.json"):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 3, tiny)


def test_resume_refuses_a_finished_clip_whose_files_were_changed(tmp_path: Path) -> None:
    """Its meta.json alone made it count as done: a deleted video or a cut force.csv was
    reported "in the data set"."""
    cat, tiny = load_catalog(), PRESETS["tiny"].with_(frames=8)
    simulate_dataset(tmp_path, cat, ["glass_beads"], 1, 3, tiny)
    clip = tmp_path / "glass_beads" / "c000"
    force = (clip / "force.csv").read_text()
    (clip / "force.csv").write_text(force[: len(force) // 2])
    with pytest.raises(GmvhError, match=r"force\.csv: .*changed since it was simulated; delete"):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 2, 3, tiny)
    (clip / "force.csv").write_text(force)
    (clip / "video.mp4").unlink()
    with pytest.raises(GmvhError, match=r"video\.mp4: .*delete its folder to simulate it again"):
        simulate_dataset(tmp_path, cat, ["glass_beads"], 2, 3, tiny)
    assert not (tmp_path / "glass_beads" / "c001").exists()  # refused before simulating


def test_resume_with_other_settings_for_other_materials_is_refused(tmp_path: Path) -> None:
    """A resumed run checks the data set's clips it does not plan too, and the data set's
    catalog: clips of two settings or two catalogs never share a data set."""
    cat, tiny = load_catalog(), PRESETS["tiny"]
    simulate_dataset(tmp_path, cat, ["millet"], 1, 0, tiny)
    with pytest.raises(
        GmvhError, match=r"millet/c000/meta\.json: .*other settings \(frames 40, asked 20, seed"
    ):
        simulate_dataset(tmp_path, cat, ["rice"], 1, 7, tiny.with_(frames=20))
    assert not (tmp_path / "rice").exists()
    simulate_dataset(tmp_path, cat, ["rice"], 1, 0, tiny)  # the same settings: added
    assert (tmp_path / "rice" / "c000" / "meta.json").is_file()
    root = Path(__file__).parents[2]
    controlled = load_catalog(root / "gmvh_core" / "catalogs" / "controlled.toml")
    with pytest.raises(GmvhError, match=r"millet/c000/meta\.json: a clip of material 'millet', "
                       "which the catalog .*controlled.toml lacks"):  # fmt: skip
        simulate_dataset(tmp_path, controlled, ["base"], 1, 0, tiny)
    assert not (tmp_path / "base").exists()


def test_a_material_named_twice_is_planned_once(tmp_path: Path) -> None:
    from gmvh_core.sim.clip import plan_dataset

    tasks = plan_dataset(tmp_path, load_catalog(), ["millet", "millet"], 2, 0, PRESETS["tiny"])
    assert [(t.material.name, t.clip_id) for t in tasks] == [("millet", "c000"), ("millet", "c001")]


def test_beds_are_shared_by_every_beds_th_clip(tmp_path: Path) -> None:
    """`--beds N` lays N beds per material and drags clip i through bed i mod N; val and test
    take whole beds on that (learn/data.bed_of), so every clip on one bed would leak."""
    from gmvh_core.sim.clip import plan_dataset

    def beds(n: int, clips: int = 4) -> list[int]:
        cfg = replace(PRESETS["tiny"], beds_per_material=n)
        tasks = plan_dataset(tmp_path, load_catalog(), ["millet", "rice"], clips, 7, cfg)
        assert [t.seed for t in tasks] == [
            derive_seed(7, m, i) for m in ("millet", "rice") for i in range(clips)
        ]  # (the drag's own seed does not follow the bed)
        return [t.bed_seed for t in tasks]

    two = beds(2)
    assert two[0] == two[2] != two[1] == two[3]  # millet: beds 0, 1, 0, 1
    assert len(set(two[:4]) | set(two[4:])) == 4  # rice's beds are its own
    one = beds(1)
    assert len(set(one[:4])) == 1 and len(set(one)) == 2
    assert len(set(beds(4))) == 8  # --beds equal to --clips: a bed per clip


def test_grains_wider_than_the_roi_are_warned_about() -> None:
    """No shipped material in any preset; a catalog typo of a 19 mm radius in the tiny view
    (its ROI's shorter side 25 mm) is named once per material."""
    from gmvh_core.sim.clip import too_large_for_view

    cat = load_catalog()
    for cfg in PRESETS.values():
        assert too_large_for_view(cat.materials.values(), cfg) == []
    huge = replace(cat["millet"], name="huge", sim_radius_mm=19.0)
    (line,) = too_large_for_view([huge, cat["millet"]], PRESETS["tiny"])
    assert line.startswith("huge: grains of 38 mm") and "ROI's 25 mm side" in line


def test_grains_as_wide_as_the_bed_below_the_tip_are_named() -> None:
    """A radius-8 gravel in the tiny preset's 10 mm of bed below the tip wedged under it:
    force spikes of 100-184 N, no word. The shipped materials in demo and gm15: none."""
    from gmvh_core.sim.clip import wider_than_the_bed_below

    cat = load_catalog()
    for name in ("demo", "gm15"):
        assert wider_than_the_bed_below(cat.materials.values(), PRESETS[name]) == []
    coarse = replace(cat["millet"], name="coarse_gravel", sim_radius_mm=8.0)
    (line,) = wider_than_the_bed_below([coarse, cat["millet"]], PRESETS["tiny"])
    assert line.startswith("coarse_gravel: grains of 16 mm are at least as wide as the 10 mm")


def test_a_spread_the_simulator_narrows_is_named() -> None:
    """Radii are clipped to 0.55-1.6x the mean: a size_rel_std of 0.5 was simulated as 0.36
    without a word. The formula is checked against the radii make_outlines draws."""
    from gmvh_core.sim.bed import make_outlines, simulated_spread
    from gmvh_core.sim.clip import narrowed_spread

    cat = load_catalog()
    assert narrowed_spread(cat.materials.values()) == []  # (the widest shipped: 0.3 -> 0.275)
    for rel in (0.1, 0.3, 0.5):
        wide = replace(cat["millet"], size_rel_std=rel)
        r, _ = make_outlines(wide, 100_000, 2.0, np.random.default_rng(0))
        assert abs(float(r.std() / r.mean()) - simulated_spread(rel)) < 0.003
    (line,) = narrowed_spread([replace(cat["millet"], name="mixed", size_rel_std=0.5)])
    assert line == ("mixed: size_rel_std 0.5 is simulated as 0.36 (grain radii are kept within "
                    "0.55-1.6 times the mean)")  # fmt: skip


def test_grains_under_a_presets_floor_are_named() -> None:
    """The tiny preset simulates every grain of radius under 3 mm at 3 mm: a 0.01 mm
    material gave the 3 mm one's clips to the last digit, with no word."""
    from gmvh_core.sim.clip import floored_by_preset

    cat = load_catalog()
    fine = replace(cat["millet"], name="flour", sim_radius_mm=0.01)
    grit = replace(cat["millet"], name="grit", sim_radius_mm=2.0)
    line = floored_by_preset([fine, grit, cat["coffee_bean"]], PRESETS["tiny"])
    said = "3 mm: flour, grit; their sizes are not told apart here (the demo and gm15 presets"
    assert line is not None and line.endswith(f"{said} have no floor)")
    assert floored_by_preset(cat.materials.values(), PRESETS["demo"]) is None
    pair = [fine, replace(fine, name="flour_heavy", density_kg_m3=900.0)]  # (one size: no word)
    assert floored_by_preset(pair, PRESETS["tiny"]) is None
