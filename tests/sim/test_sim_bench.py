"""`gmvh bench sim` on the tiny preset: the cost split and the convergence check are real."""

from __future__ import annotations

import argparse
import math

import pytest

from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.sim import bench
from gmvh_core.sim.config import get_preset


def _args(**kw: object) -> argparse.Namespace:
    base = {"material": ["coffee_bean"], "preset": "tiny", "seed": 0, "convergence_beds": 1}
    return argparse.Namespace(all_cores=True, **{**base, **kw})


def test_bench_sim_splits_the_cost_and_compares_with_the_reference() -> None:
    numbers, goals = bench.run(_args())
    parts = numbers["cpu_physics_render_encode_s"]
    assert len(parts) == 3 and all(p > 0 for p in parts)
    assert numbers["cpu_s_per_clip"] == pytest.approx(sum(parts), abs=0.01)
    assert numbers["grains"] > 0 and numbers["frames"] == get_preset("tiny").frames
    # the reference is measured with its own, finer settings (what each costs is for `gmvh
    # bench sim` to say, not for a test on a shared machine)
    assert numbers["reference_settings"] != numbers["default_settings"]
    assert numbers["reference_cpu_physics_s"] > 0 and numbers["default_cpu_physics_s"] > 0
    # a tiny bed's drag force is chaotic (it can differ several-fold between settings), so only
    # that it was measured is checked here; `gmvh bench sim` measures the bias on gm15 beds
    assert math.isfinite(numbers["default_force_vs_reference_pct"])
    assert "default_force_vs_reference_pct" in goals


def test_convergence_reports_each_setting() -> None:
    mat = load_catalog()["coffee_bean"]
    out = bench.convergence(mat, get_preset("tiny"), beds=1, seed=3)
    assert out["reference_settings"] == "dt 0.25 ms, 40 iterations"
    assert out["default_settings"] == "dt 1.25 ms, 30 iterations"  # polygons
    assert out["previous_settings"] == "dt 1 ms, 10 iterations"
    lo, hi = out["default_force_vs_reference_pct_range"]
    assert lo <= out["default_force_vs_reference_pct"] <= hi


def test_convergence_compares_each_bed_with_its_own_reference(monkeypatch) -> None:
    """The percentages are each bed's force against the reference on that bed, then averaged."""
    from gmvh_core.sim import bed as bed_mod

    monkeypatch.setattr(bed_mod, "pour_and_settle", lambda mat, cfg, seed: seed)
    monkeypatch.setattr(bed_mod, "is_disk", lambda mat: False)

    def mean_force(mat: object, cfg: object, bed: int) -> tuple[float, float]:
        dt = cfg.dt  # type: ignore[attr-defined]
        if dt == bench.REFERENCE["dt"]:
            return 1.0, {3: 10.0, 4: 2.0}[bed]
        if dt == bench.PREVIOUS["dt"]:
            return 0.5, {3: 9.0, 4: 1.0}[bed]  # -10% and -50%
        return 0.25, {3: 11.0, 4: 2.6}[bed]  # +10% and +30%

    monkeypatch.setattr(bench, "mean_force_n", mean_force)
    out = bench.convergence(load_catalog()["coffee_bean"], get_preset("tiny"), beds=2, seed=3)
    assert out["default_force_vs_reference_pct"] == pytest.approx(20.0)
    assert out["default_force_vs_reference_pct_range"] == pytest.approx([10.0, 30.0])
    assert out["previous_force_vs_reference_pct"] == pytest.approx(-30.0)
    assert out["previous_force_vs_reference_pct_range"] == pytest.approx([-50.0, -10.0])
    assert out["reference_cpu_physics_s"] == 1.0 and out["default_cpu_physics_s"] == 0.25


def test_convergence_of_disks_compares_the_previous_step() -> None:
    mat = load_catalog()["glass_beads"]
    cfg = get_preset("tiny")
    out = bench.convergence(mat, cfg, beds=1, seed=3)
    assert (
        out["default_settings"] == f"dt {cfg.disk_dt * 1e3:g} ms, {cfg.disk_iterations} iterations"
    )
    assert out["previous_settings"] == "dt 1 ms, 10 iterations"
    assert {"default_force_vs_reference_pct", "previous_force_vs_reference_pct"} <= set(out)


def test_unknown_material_is_one_clear_error() -> None:
    with pytest.raises(GmvhError, match="unknown material 'nope'"):
        bench.run(_args(material=["nope"]))
