"""Physical sanity of the drag on a small bed (the same function `gmvh physics` reports)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.sim.bed import pour_and_settle
from gmvh_core.sim.config import PRESETS
from gmvh_core.sim.drag import DragResult, run_drag
from gmvh_core.sim.physics import PhysicsConfig, PhysicsReport, physics_report


@pytest.fixture(scope="module", params=["base", "base_polygon"])
def report(request: pytest.FixtureRequest) -> PhysicsReport:
    """Disks and polygons: each shape drags with its own time step."""
    return physics_report(PhysicsConfig(material=request.param))


def test_force_grows_with_depth_like_h_squared(report: PhysicsReport) -> None:
    f = list(report.depth_force.values())
    assert f == sorted(f)
    assert 1.5 <= report.depth_exponent <= 2.5


def test_force_proportional_to_density(report: PhysicsReport) -> None:
    assert report.density_ratio == pytest.approx(2.0, rel=0.10)


def test_force_rises_with_friction(report: PhysicsReport) -> None:
    lo, hi = report.friction_force.values()
    assert hi > lo


def test_quasi_static_speed(report: PhysicsReport) -> None:
    assert report.speed_change < 0.10
    assert report.ok


def test_cohesive_bed_keeps_bonds_and_probe_is_resisted() -> None:
    mat = load_catalog()["beach_near"]
    cfg = PRESETS["tiny"]
    bed = pour_and_settle(mat, cfg, 0)
    drag = run_drag(bed, mat, cfg, cfg.bed_behind_mm)
    assert drag.bonds_start > len(bed.radius)  # about two bonds per grain
    assert 0 < drag.bonds_end < drag.bonds_start  # the probe breaks some
    assert np.isfinite(drag.grain_xy).all()  # bonds between frozen grains are detached
    f = drag.force_n(np.array([0.5, 0.7]), 0.1)
    assert (f[:, 0] < 0).all()  # the grains push back against the drag (+x)


def test_wet_bed_reforms_bridges_without_blowing_up() -> None:
    base = load_catalog()["beach_near"]
    cfg = PRESETS["tiny"]
    bed = pour_and_settle(base, cfg, 0)
    cemented = run_drag(bed, replace(base, cohesion_reform=0.0), cfg, cfg.bed_behind_mm)
    wet = run_drag(bed, replace(base, cohesion_reform=1.0), cfg, cfg.bed_behind_mm)
    assert cemented.bonds_reformed == 0 and wet.bonds_reformed > 0
    assert wet.bonds_start == cemented.bonds_start  # the same settled bonds to begin with
    assert wet.bonds_end > cemented.bonds_end  # new bridges keep the disturbed grains bonded
    # re-formed bridges pull at most their strength: no grain is flung far above the bed
    r = float(bed.radius.max())
    assert wet.grain_xy[..., 1].max() < bed.surface_mm + cfg.depth_mm + 10 * r
    assert np.isfinite(wet.grain_xy).all()
    t = np.array([0.5, 0.7])
    assert (wet.force_n(t, 0.1)[:, 0] < 0).all()


@pytest.mark.parametrize(("material", "disk"), [("glass_beads", True), ("coffee_bean", False)])
def test_each_shape_drags_with_its_own_step(material: str, disk: bool) -> None:
    mat = load_catalog()[material]
    cfg = PRESETS["tiny"].with_(frames=12)
    bed = pour_and_settle(mat, cfg, 0)
    assert bool(bed.is_disk.all()) is disk
    drag = run_drag(bed, mat, cfg, cfg.bed_behind_mm)
    frame_sim = 1.0 / cfg.fps / cfg.time_scale
    want_dt = cfg.step(disk)[0]
    assert drag.dt_sim == pytest.approx(frame_sim / max(1, round(frame_sim / want_dt)))
    assert len(drag.impulse) == cfg.frames * round(frame_sim / drag.dt_sim)


@pytest.mark.parametrize("field", ["disk_dt", "disk_iterations", "settle_dt", "settle_iterations"])
def test_step_settings_must_be_positive(field: str) -> None:
    with pytest.raises(GmvhError, match=f"sim config: {field} must be > 0"):
        PRESETS["tiny"].with_(**{field: 0}).validate()


def test_drag_speeds_far_apart_or_too_fast_are_refused_before_work() -> None:
    """1e-9 m/s stood for by 0.1 m/s simulated ran 1e8 physics steps a frame (a hang)."""
    with pytest.raises(GmvhError, match="runs 1e\\+08 times as fast: keep that between 0.1"):
        PRESETS["tiny"].with_(speed_mps=1e-9).validate()
    with pytest.raises(GmvhError, match="runs 0.01 times as fast"):  # hours of physics
        PRESETS["tiny"].with_(sim_speed_mps=0.001, speed_mps=0.1).validate()
    with pytest.raises(GmvhError, match="sim_speed_mps 9 m/s is over 5 m/s"):
        PRESETS["tiny"].with_(sim_speed_mps=9.0).validate()
    PRESETS["tiny"].with_(speed_mps=0.001).validate()  # 100 times: taken


@pytest.fixture(scope="module")
def beads_drag() -> DragResult:
    """A normal tiny-preset drag of glass beads (each test edits a copy of its motion)."""
    mat = load_catalog()["glass_beads"]
    cfg = PRESETS["tiny"]
    return run_drag(pour_and_settle(mat, cfg, 0), mat, cfg, cfg.bed_behind_mm)


def _copy(drag: DragResult) -> DragResult:
    return replace(drag, grain_xy=drag.grain_xy.copy())


def test_a_blown_up_drag_is_an_error_not_a_clip(tmp_path, beads_drag: DragResult) -> None:
    from gmvh_core.sim.clip import check_stable, flung_share

    cfg = PRESETS["tiny"]
    travel = cfg.speed_mps * 1000.0 / cfg.fps
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.uniform(0, 0.5 * travel, (cfg.frames, 50, 2)), axis=0)  # creeping
    assert flung_share(xy, 10 * travel) == 0.0
    xy[5:, :20, 1] += 30 * travel  # 20 of 50 grains jump 30 travels in one frame
    assert flung_share(xy, 10 * travel) == pytest.approx(0.4)
    drag = _copy(beads_drag)
    check_stable(drag, cfg, tmp_path)  # a normal drag passes
    drag.grain_xy[3:, : drag.grain_xy.shape[1] // 2, 1] += 200 * travel  # (over the probe's top)
    assert drag.grain_xy[..., 1].max() > drag.probe_top_y
    with pytest.raises(GmvhError, match=r"blew up: (49|50)% of the grains") as err:
        check_stable(drag, cfg, tmp_path / "glass_beads" / "c000")
    assert "c000" in str(err.value) and "outside the bed's box" not in str(err.value)
    # grains pressed through the floor (a 1000-frame tiny drag's heap jammed against the
    # bed's end did that, and was told to lower the material's cohesion alone)
    drag.grain_xy[-1, : drag.grain_xy.shape[1] // 4, 1] = -50.0
    with pytest.raises(GmvhError, match=r"\(2[45]% of the grains ended outside the bed's box, "
                       r"pressed through its walls: a heap jammed against the bed's end\? give "
                       r"fewer --frames or a smaller --depth-cm; else lower the material's "
                       "cohesion"):  # fmt: skip
        check_stable(drag, cfg, tmp_path / "glass_beads" / "c000")


def test_a_heap_that_climbs_over_the_probe_is_a_spill_not_a_blow_up(
    tmp_path, beads_drag: DragResult
) -> None:
    from gmvh_core.sim.clip import check_stable, over_the_probe

    cfg = PRESETS["tiny"]
    travel = cfg.speed_mps * 1000.0 / cfg.fps
    drag = _copy(beads_drag)
    assert over_the_probe(drag, 10 * travel) == 0.0
    n = drag.grain_xy.shape[1]
    rise = drag.probe_top_y + 5.0 - drag.grain_xy[0, : n // 20, 1]  # 5% climb over its top
    drag.grain_xy[:, : n // 20, 1] += np.linspace(0, 1, cfg.frames)[:, None] * rise
    assert over_the_probe(drag, 10 * travel) == pytest.approx((n // 20) / n)
    share = f"{(n // 20) / n:.0%}"
    with pytest.raises(GmvhError, match=r"c000: the heap the probe pushed ahead spilled over "
                       rf"it: {share} of the grains climbed over its top, 60 mm above the bed's "
                       r"surface .* give fewer --frames or a smaller --depth-cm; no clip "
                       "written"):  # fmt: skip
        check_stable(drag, cfg, tmp_path / "glass_beads" / "c000")


def test_a_long_tiny_drag_spills_its_heap_and_writes_no_clip(tmp_path) -> None:
    """Measured: at 1,000 frames the tiny preset's heap rises 81 mm over the surface, past the
    probe's 60, and 14% of millet's grains climb over it (only 3% fall fast enough to read as a
    blow-up; at 3,000 frames 30% did, and it was told to lower the cohesion)."""
    from gmvh_core.sim.clip import simulate_clip

    with pytest.raises(GmvhError, match=r"c000: the heap the probe pushed ahead spilled over it"):
        simulate_clip(load_catalog()["millet"], PRESETS["tiny"].with_(frames=1000), 1, "c000",
                      tmp_path)  # fmt: skip
    assert list(tmp_path.rglob("*")) == []  # (nothing, not even the material's folder)
