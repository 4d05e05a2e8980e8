"""Contracts of the simulator that a user's numbers rest on: units, physics, truth.npz geometry.

Each test checks a property of the physics or of the on-disk format (docs/FORMAT.md), on the
tiny preset or a hand-made scene, so the whole file runs in seconds.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pymunk
import pytest

from gmvh_core.catalog import Material, load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.sim import PRESETS, simulate_clip
from gmvh_core.sim import render as render_mod
from gmvh_core.sim.bed import (
    Bed,
    add_grain,
    ahead_mm,
    bed_height_mm,
    bed_length_mm,
    make_outlines,
    pour_and_settle,
    surface_height,
)
from gmvh_core.sim.clip import sensor_force
from gmvh_core.sim.config import SimConfig
from gmvh_core.sim.drag import MN_TO_N, PROBE_TYPE, DragResult, add_adhesion, run_drag
from gmvh_core.sim.physics import travel_mm
from gmvh_core.sim.raster import draw_grains

TINY = PRESETS["tiny"]
Drag = tuple[Material, SimConfig, Bed, DragResult]  # a material, its config, bed and drag


@pytest.fixture(scope="module")
def beads() -> Drag:
    """One whole tiny-preset drag through glass beads (disks)."""
    mat = load_catalog()["glass_beads"]
    bed = pour_and_settle(mat, TINY, 0)
    return mat, TINY, bed, run_drag(bed, mat, TINY, TINY.bed_behind_mm)


@pytest.fixture(scope="module")
def litter() -> Drag:
    """A short tiny-preset drag through cat litter (irregular polygons)."""
    mat = load_catalog()["cat_litter"]
    cfg = TINY.with_(frames=12)
    bed = pour_and_settle(mat, cfg, 5)
    return mat, cfg, bed, run_drag(bed, mat, cfg, cfg.bed_behind_mm + 2)


def test_grain_mass_is_bulk_density_over_packing_times_area_and_slab() -> None:
    """A grain's mass (kg) is its area x the slab's thickness x the grain density, which is
    the catalog's bulk density / packing: the force scales with it (SimConfig units)."""
    cat = load_catalog()
    cfg = TINY
    for name in ("glass_beads", "coffee_bean"):
        mat = cat[name]
        assert mat.density_kg_m3 is not None
        r, outline = make_outlines(mat, 3, 2.5, np.random.default_rng(0))
        disk = name == "glass_beads"
        space = pymunk.Space()
        for i in range(3):
            body, _ = add_grain(space, mat, cfg, outline[i], disk, r[i], (0.0, 0.0), 0.0)
            area_m2 = math.pi * (r[i] * 1e-3) ** 2  # (outlines are area-equivalent to r)
            want = mat.density_kg_m3 / cfg.packing * area_m2 * cfg.slab_mm * 1e-3
            assert body.mass == pytest.approx(want, rel=1e-6), name


def test_outlines_are_area_equivalent_and_have_the_materials_aspect() -> None:
    """make_outlines' radii are area-equivalent (outline area = pi r^2) and an elongated
    material's grains are `aspect` times as long as wide."""
    cat = load_catalog()
    for mat in (cat["coffee_bean"], replace(cat["glass_beads"], aspect=1.6)):
        r, pts = make_outlines(mat, 200, 2.0, np.random.default_rng(1))
        x, y = pts[..., 0], pts[..., 1]
        area = 0.5 * np.abs(np.sum(x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y, 1))
        np.testing.assert_allclose(area, np.pi * r**2, rtol=1e-9)
        ratio = np.ptp(x, 1) / np.ptp(y, 1)  # length along x / width along y, at angle 0
        assert float(np.median(ratio)) == pytest.approx(mat.aspect, rel=0.12), mat.name


def test_surface_height_is_the_top_of_the_grains() -> None:
    """The bed surface (the probe's depth is measured from it) is the height of the grains'
    tops, centre + radius, not of their centres."""
    x = np.arange(1.0, 100.0, 2.0)
    xy = np.stack([x, np.full_like(x, 10.0)], 1)
    assert surface_height(xy, np.full(len(x), 2.0), 0.0, 100.0, 8.0) == pytest.approx(12.0)


def test_a_settled_bed_is_as_deep_as_the_preset_asks() -> None:
    """A settled bed's surface stands at least the probe depth plus `below_tip_mm` above the
    floor (the probe tip must sit in grains, not at the floor)."""
    mat = load_catalog()["glass_beads"]
    bed = pour_and_settle(mat, TINY, 3)
    want = bed_height_mm(TINY)
    assert 0.95 * want <= bed.surface_mm <= 1.5 * want


def test_each_bed_seed_lays_its_own_bed_and_a_clip_is_dragged_through_it(tmp_path: Path) -> None:
    """Clips of other bed seeds are dragged through other settled beds (val and test split by
    bed: one bed for all would leak); the same bed seed lays the same bed."""
    mat = load_catalog()["glass_beads"]
    cfg = TINY.with_(frames=8)
    a, b = (pour_and_settle(mat, cfg, s).xy for s in (1, 2))
    assert a.shape != b.shape or not np.allclose(a, b)
    assert np.array_equal(pour_and_settle(mat, cfg, 1).xy, a)
    truths = []
    for bed_seed in (1, 2):
        clip = simulate_clip(mat, cfg, 11, "c000", tmp_path / str(bed_seed), bed_seed=bed_seed)
        with np.load(clip / "truth.npz") as z:
            truths.append(z["grain_xy"][0])
    assert truths[0].shape != truths[1].shape or not np.allclose(truths[0], truths[1])


def _steady_drag(force_mn: tuple[float, float], dt: float, scale: float, n: int) -> DragResult:
    """A drag whose grains push on the probe with a constant force (mN = kg mm / s^2)."""
    return DragResult(
        frame_t_s=np.zeros(1),
        grain_xy=np.zeros((1, 0, 2)),
        grain_angle=np.zeros((1, 0)),
        keep=np.zeros(0, dtype=np.int64),
        probe_x=np.zeros(1),
        step_t_s=(np.arange(n) + 1) * dt * scale,
        impulse=np.tile(np.array(force_mn) * dt, (n, 1)),
        dt_sim=dt,
        time_scale=scale,
        tip_y=0.0,
        surface_y=0.0,
    )


def test_force_n_converts_engine_impulses_to_newtons() -> None:
    """force_n is the impulse per simulated second in newtons (engine units kg mm / s^2 =
    1e-3 N), over a window of represented time: the same whatever the time scale."""
    drag = _steady_drag((3.0, -1.5), 0.002, 5.0, 400)
    f = drag.force_n(np.array([1.0, 2.0]), 0.5)
    np.testing.assert_allclose(f, [[3e-3, -1.5e-3]] * 2, rtol=1e-9)


def test_the_sensor_adds_noise_in_proportion_to_the_force() -> None:
    """sensor_force: the probe's force on the grains (the grains' on the probe, negated) plus
    white noise of std force_noise_n + force_rel_noise x |F| and one offset per clip."""
    cfg = TINY.with_(frames=300)  # 10 s: 1200 samples at 120 Hz
    drag = _steady_drag((-1e4, 0.0), 0.001, cfg.time_scale, int(cfg.duration_s / 0.001 / 6) + 10)
    force = sensor_force(drag, cfg, np.random.default_rng(0))
    want_std = cfg.force_noise_n + cfg.force_rel_noise * 10.0
    assert float(np.std(force.fx_n)) == pytest.approx(want_std, rel=0.1)
    assert float(np.std(force.fy_n)) == pytest.approx(want_std, rel=0.1)
    assert float(np.mean(force.fx_n)) == pytest.approx(10.0, abs=5 * cfg.force_offset_n)


def test_disks_and_polygons_drag_with_the_configured_steps() -> None:
    """Beds of disks drag at `disk_dt` and polygons at `dt` (to a whole number of steps per
    frame): polygons at the disks' 2.5 ms read the force ~30% low (SimConfig)."""
    cat = load_catalog()
    cfg = TINY.with_(frames=8)
    frame_sim = 1.0 / cfg.fps / cfg.time_scale
    for name, want in (("glass_beads", cfg.disk_dt), ("coffee_bean", cfg.dt)):
        mat = cat[name]
        drag = run_drag(pour_and_settle(mat, cfg, 0), mat, cfg, cfg.bed_behind_mm)
        assert drag.dt_sim == pytest.approx(frame_sim / round(frame_sim / want)), name
        assert drag.dt_sim == pytest.approx(want, rel=0.2), name


def test_a_clip_needs_a_constant_speed_phase_after_the_ramp() -> None:
    """validate() takes a clip only when its last frame, at (frames - 1) / fps, comes after
    the start ramp: the phase_start_s..phase_end_s of its meta.json is not empty."""
    for frames in range(2, 12):
        cfg = TINY.with_(frames=frames)
        if (frames - 1) / cfg.fps > cfg.ramp_s:
            cfg.validate()
        else:
            with pytest.raises(GmvhError, match="no constant-speed phase"):
                cfg.validate()


def test_the_probe_moves_at_the_represented_speed(beads: Drag) -> None:
    """probe_x follows the ramp and then `speed_mps` in represented (video) time, as
    physics.travel_mm says (the force window H..2H is read off it)."""
    _, cfg, _, drag = beads
    travel = drag.probe_x - drag.probe_x[0]
    np.testing.assert_allclose(travel, travel_mm(drag.frame_t_s, cfg), atol=1e-6)
    after = drag.frame_t_s > cfg.ramp_s
    v = np.diff(drag.probe_x)[after[1:]] * cfg.fps
    np.testing.assert_allclose(v, cfg.speed_mps * 1000.0, rtol=1e-6)


def test_drag_force_is_of_the_order_of_the_grains_weight(beads: Drag) -> None:
    """The mean drag force over the constant-speed phase of the tiny preset (2 cm deep,
    2 cm slab of glass beads) is a fraction of rho g H^2 w (~0.12 N; measured 0.35-0.45 of
    it): a wrong unit or density factor moves it by orders of magnitude."""
    mat, cfg, _, drag = beads
    assert mat.density_kg_m3 is not None
    t = np.linspace(0.6, 1.3, 30)
    fx = -drag.force_n(t, 0.05)[:, 0].mean()  # (force_n: of the grains on the probe)
    h, w = cfg.depth_mm * 1e-3, cfg.slab_mm * 1e-3
    weight = mat.density_kg_m3 * 9.81 * h * h * w
    assert 0.1 * weight < fx < 3.0 * weight, (fx, weight)


def test_the_sensor_records_the_probe_on_the_grains_along_the_drag(beads: Drag) -> None:
    """force.csv's convention (docs/FORMAT.md): the force of the probe on the grains, fx_n
    positive in a drag, at force_hz over the whole video."""
    _, cfg, _, drag = beads
    force = sensor_force(drag, cfg, np.random.default_rng(0))
    assert len(force.t_s) == int(cfg.duration_s * cfg.force_hz)
    phase = (force.t_s > 0.6) & (force.t_s < 1.3)
    assert force.fx_n[phase].mean() > 0.02


def test_truth_outlines_put_each_grain_where_the_simulation_has_it(litter: Drag) -> None:
    """truth.npz: grain_xy + R(grain_angle) @ grain_vertices (image px, y down) is the
    simulated outline (world mm, y up) seen through the camera, in every frame."""
    _, cfg, bed, drag = litter
    cam = render_mod.make_camera(drag, cfg)
    truth = render_mod.make_truth(drag, bed, cam, cfg)
    xy_px = cam.to_px(drag.grain_xy)
    rad = bed.radius[drag.keep] * cfg.px_per_mm
    vis = (
        (xy_px[..., 0] > -rad)
        & (xy_px[..., 0] < cfg.width + rad)
        & (xy_px[..., 1] > -rad)
        & (xy_px[..., 1] < cfg.height + rad)
    ).any(0)
    ever = drag.keep[vis]
    assert len(ever) == truth["grain_xy"].shape[1] > 10
    for f in (0, cfg.frames - 1):
        a = drag.grain_angle[f][vis]
        c, s = np.cos(a)[:, None], np.sin(a)[:, None]
        loc = bed.outline[ever]
        world = (
            np.stack([c * loc[..., 0] - s * loc[..., 1], s * loc[..., 0] + c * loc[..., 1]], -1)
            + drag.grain_xy[f][vis][:, None, :]
        )
        want = np.stack(
            [(world[..., 0] - cam.x0[f]) * cam.ppmm, (cam.y_top - world[..., 1]) * cam.ppmm], -1
        )
        ta = truth["grain_angle"][f].astype(np.float64)
        tc, ts = np.cos(ta)[:, None], np.sin(ta)[:, None]
        v = truth["grain_vertices"].astype(np.float64)
        got = np.stack(
            [tc * v[..., 0] - ts * v[..., 1], ts * v[..., 0] + tc * v[..., 1]], -1
        ) + truth["grain_xy"][f][:, None, :].astype(np.float64)
        np.testing.assert_allclose(got, want, atol=0.05)


def test_the_probe_box_is_the_plate_down_to_its_tip(litter: Drag) -> None:
    """probe_box_px is the probe plate: `probe_thick_mm` wide, centred on probe_px_x, from
    the image top down to the tip, `depth_mm` below the surface at surface_px_y."""
    _, cfg, bed, drag = litter
    cam = render_mod.make_camera(drag, cfg)
    box = render_mod.make_truth(drag, bed, cam, cfg)["probe_box_px"]
    ppmm = cfg.px_per_mm
    np.testing.assert_allclose(box[:, 2] - box[:, 0], cfg.probe_thick_mm * ppmm, atol=1e-3)
    np.testing.assert_allclose((box[:, 0] + box[:, 2]) / 2, cfg.probe_px_x, atol=1e-3)
    np.testing.assert_allclose(box[:, 1], 0.0)
    bottom = min(cfg.surface_px_y + cfg.depth_mm * ppmm, cfg.height)
    np.testing.assert_allclose(box[:, 3], bottom, atol=1e-3)


def test_a_grain_over_the_whole_frame_covers_every_pixel() -> None:
    """The rasterizer draws a grain up to the frame's last row and column (a grain that
    covers the image leaves no pixel without an id)."""
    h, w = 40, 50
    verts = (100.0 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]] * 6))[None].astype(np.float32)
    frame = np.zeros((h, w, 3), dtype=np.uint8)
    ids = np.zeros((h, w), dtype=np.uint16)
    tiles = np.full((1, 16, 16, 3), 200, dtype=np.uint8)
    xy = np.array([[w / 2, h / 2]], dtype=np.float32)
    one = np.ones(1, dtype=bool)
    args = (xy, np.zeros(1, np.float32), one, verts, np.array([4]), np.full(1, 30.0, np.float32))
    draw_grains(frame, ids, *args, tiles, False)
    assert (ids == 1).all() and (frame == 200).all()


def test_bilinear_sampling_reproduces_a_linear_sprite() -> None:
    """Bilinear sampling of a sprite whose colour ramps linearly along u (red) and along v
    (green) gives, at each pixel, that ramp at the pixel's texel (within rounding)."""
    size, r = 32, 15.5
    u = np.arange(size)
    tiles = np.zeros((1, size, size, 3), dtype=np.uint8)
    tiles[0, :, :, 0] = (8 * u)[None, :]  # red along u (sprite columns)
    tiles[0, :, :, 1] = (8 * u)[:, None]  # green along v (sprite rows)
    box = 40.0 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]] * 6)
    verts = box[None].astype(np.float32)
    one = np.ones(1, dtype=bool)
    # angle 0 and 1 texel per pixel (r = 15.5); centres that put pixels between texels
    for cx, cy in ((30.45, 30.0), (30.3, 29.6), (29.8, 30.25)):
        frame = np.zeros((60, 60, 3), dtype=np.uint8)
        ids = np.zeros((60, 60), dtype=np.uint16)
        xy = np.array([[cx, cy]], dtype=np.float32)
        rad = np.full(1, r, np.float32)
        draw_grains(frame, ids, xy, np.zeros(1, np.float32), one, verts, np.array([4]), rad,
                    tiles, True)  # fmt: skip
        ys, xs = np.mgrid[20:40, 20:40]
        tu = xs - cx + (size / 2 - 0.5)
        tv = ys - cy + (size / 2 - 0.5)
        np.testing.assert_allclose(frame[20:40, 20:40, 0], 8 * tu, atol=0.75)
        np.testing.assert_allclose(frame[20:40, 20:40, 1], 8 * tv, atol=0.75)


def test_adhesion_pulls_a_touching_grain_by_its_strength_and_the_probe_feels_it() -> None:
    """Adhesion (kPa) pulls a grain touching the probe onto it with adhesion x grain radius x
    slab; its reaction on the probe, recorded as the grains' impulse, points from the probe
    to the grain (Newton's third law)."""
    mat = replace(load_catalog()["glass_beads"], adhesion=0.4)
    cfg, dt = TINY, 1e-4
    space = pymunk.Space()
    probe = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    h = cfg.probe_thick_mm / 2
    plate = pymunk.Poly(probe, [(-h, -10.0), (h, -10.0), (h, 10.0), (-h, 10.0)])
    plate.collision_type = PROBE_TYPE
    space.add(probe, plate)
    radius = 2.0
    body, _ = add_grain(space, mat, cfg, np.zeros((24, 2)), True, radius, (h + 1.99, 0.0), 0.0)
    acc = [0.0, 0.0]
    add_adhesion(space, mat, cfg, dt, acc)
    space.step(dt)
    pull_n = mat.adhesion * 1e3 * (radius * 1e-3) * (cfg.slab_mm * 1e-3)
    assert acc[0] / dt * MN_TO_N == pytest.approx(pull_n, rel=1e-3)  # toward the grain (+x)
    assert acc[1] == pytest.approx(0.0, abs=1e-9 * abs(acc[0]))


def test_grain_grain_friction_is_the_catalogs_coefficient() -> None:
    """Two touching grains slide with the catalog's friction coefficient (Chipmunk multiplies
    the two shapes' coefficients: each carries its square root)."""
    mat = replace(load_catalog()["glass_beads"], friction=0.36)
    space = pymunk.Space()
    outline = np.zeros((24, 2))
    for x in (0.0, 3.9):
        add_grain(space, mat, TINY, outline, True, 2.0, (x, 0.0), 0.0)
    space.step(1e-4)
    got: list[float] = []
    for body in space.bodies:
        body.each_arbiter(lambda arb: got.append(arb.friction))
    assert got and all(g == pytest.approx(0.36) for g in got)


def test_the_physics_report_averages_over_distinct_beds(monkeypatch: pytest.MonkeyPatch) -> None:
    """`gmvh physics --beds N` averages each force over N different settled beds (one drag
    varies ~7% by chaos alone): N copies of one bed would not lower that noise."""
    from gmvh_core.sim import physics

    seeds: list[int] = []

    class Poured(Exception):
        pass

    def spy(material: Material, cfg: SimConfig, seed: int) -> Bed:
        seeds.append(seed)
        if len(seeds) == 3:
            raise Poured
        return None  # type: ignore[return-value]  # (never dragged: the third stops it)

    monkeypatch.setattr(physics, "pour_and_settle", spy)
    with pytest.raises(Poured):
        physics.physics_report(physics.PhysicsConfig(n_beds=3, seed=5))
    assert len(set(seeds)) == 3


def test_derived_seeds_fit_in_63_bits() -> None:
    """Every derived seed (meta.json's `seed`, the bed's `extra.bed`) is a 63-bit
    non-negative integer: readers of meta.json may hold it in a signed 64-bit int."""
    from gmvh_core.sim import derive_seed

    seeds = [
        derive_seed(s, m, i) for s in (0, 3, 2**40) for m in ("sand", "millet") for i in range(50)
    ]
    assert all(0 <= s < 2**63 for s in seeds)
    assert max(seeds) >= 2**61  # (and they use those bits)


def test_a_long_drag_gets_a_longer_bed_ahead_and_the_presets_keep_theirs() -> None:
    # (a 1000-frame tiny drag jammed its heap against the bed's end 40 mm ahead and blew up)
    for name, cfg in PRESETS.items():
        assert ahead_mm(cfg) == cfg.bed_ahead_mm, name
        parts = cfg.bed_behind_mm + cfg.start_jitter_mm + cfg.travel_mm + cfg.bed_ahead_mm
        assert bed_length_mm(cfg) == parts, name
    long = replace(PRESETS["tiny"], frames=1000)
    assert ahead_mm(long) == pytest.approx(1.45 * math.sqrt(long.travel_mm * long.depth_mm))
    assert ahead_mm(long) > 3 * long.bed_ahead_mm
    assert bed_length_mm(long) - bed_length_mm(PRESETS["tiny"]) > long.travel_mm
