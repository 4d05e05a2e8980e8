"""Physical sanity of the simulated drag (shared by the tests and `gmvh physics`).

The mean force over the travel x = H..2H after the drag starts should grow with depth H with
a power-law exponent in [1.5, 2.5], scale with density (within 10%), rise with friction and
change by less than 10% between slow and fast simulated drags (quasi-static).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gmvh_core.catalog import Material, load_catalog, shipped_catalog_path
from gmvh_core.sim.bed import pour_and_settle
from gmvh_core.sim.clip import check_grain_counts
from gmvh_core.sim.config import SimConfig
from gmvh_core.sim.drag import MN_TO_N, DragResult, run_drag

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PhysicsConfig:
    """What the sanity report simulates (a small bed; lengths in cm or mm as named)."""

    material: str = "base"  # material of the catalog
    catalog: str | None = None  # catalog TOML (None: the shipped controlled catalog)
    depths_cm: tuple[float, ...] = (2.0, 3.0, 4.0)  # probe depths for the exponent fit
    speeds_mps: tuple[float, ...] = (0.015, 0.1)  # simulated speeds (slowest first)
    frictions: tuple[float, float] = (0.3, 0.6)  # friction coefficients compared
    density_factor: float = 2.0  # density multiplier compared against the base
    sim_speed_mps: float = 0.1  # simulated speed of all other runs (the clips' default)
    seed: int = 0  # seed of the first bed
    n_beds: int = 4  # forces are averaged over this many beds (one drag: ~7% chaotic noise)


@dataclass
class PhysicsReport:
    """Mean force (N) over travel H..2H for each variant, and the verdicts."""

    depth_force: dict[str, float]  # depth (cm) -> force
    depth_exponent: float  # fitted power of F ~ H^k
    density_ratio: float  # F(density x factor) / F(density), expected = factor
    friction_force: dict[str, float]  # friction -> force
    speed_force: dict[str, float]  # simulated speed (m/s) -> force
    speed_change: float  # max |F(v) / F(slowest) - 1|
    checks: dict[str, bool] = field(default_factory=dict)  # verdict per property
    n_grains: int = 0  # grains in the bed

    @property
    def ok(self) -> bool:
        return all(self.checks.values())

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "ok": self.ok}


def travel_mm(t_rep: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """Probe travel (mm) at represented time t: ramp of `ramp_s`, then constant speed."""
    v, r = cfg.speed_mps * 1000.0, cfg.ramp_s
    t = np.asarray(t_rep, dtype=np.float64)
    return np.where(t < r, v * t**2 / (2 * r), v * (t - r / 2)) if r > 0 else v * t


def window_force(drag: DragResult, cfg: SimConfig) -> float:
    """Magnitude of the mean force on the probe over the travel x = H..2H (N)."""
    x = travel_mm(drag.step_t_s, cfg)
    sel = (x >= cfg.depth_mm) & (x <= 2 * cfg.depth_mm)
    mean = drag.impulse[sel].sum(0) / (sel.sum() * drag.dt_sim) * MN_TO_N
    return float(np.hypot(mean[0], mean[1]))


def drag_config(depth_cm: float, sim_speed: float) -> SimConfig:
    """A short, small-bed drag long enough to cover the travel 2H."""
    cfg = SimConfig(depth_cm=depth_cm, sim_speed_mps=sim_speed, ramp_s=0.5)
    t = 2 * cfg.depth_mm / (cfg.speed_mps * 1000) + cfg.ramp_s / 2 + 0.1
    return replace(
        cfg,
        frames=int(math.ceil(t * cfg.fps)) + 1,
        bed_behind_mm=30.0,
        bed_ahead_mm=2 * cfg.depth_mm + 20,
        below_tip_mm=10.0,
        start_jitter_mm=0.0,
        settle_s=0.8,
        insert_settle_s=0.1,
    )


def _force(beds: list[Any], material: Material, depth_cm: float, speed: float) -> float:
    """Window force averaged over the beds."""
    cfg = drag_config(depth_cm, speed)
    return float(
        np.mean([window_force(run_drag(b, material, cfg, cfg.bed_behind_mm), cfg) for b in beds])
    )


def physics_report(config: PhysicsConfig | None = None) -> PhysicsReport:
    """Run the sanity drags on one small settled bed and judge them."""
    pc = config or PhysicsConfig()
    path = Path(pc.catalog) if pc.catalog else shipped_catalog_path("controlled")
    base = load_catalog(path)[pc.material]
    h_ref = pc.depths_cm[-1]
    bed_cfg = drag_config(max(pc.depths_cm), pc.sim_speed_mps)
    check_grain_counts([base], bed_cfg, path)  # (no density, or a bed of too many grains)
    beds = [pour_and_settle(base, bed_cfg, pc.seed + i) for i in range(pc.n_beds)]
    runs: list[tuple[str, Material, float, float]] = [
        (f"depth:{h}", base, h, pc.sim_speed_mps) for h in pc.depths_cm
    ]
    assert base.density_kg_m3 is not None  # (check_grain_counts refuses a material without)
    heavy = replace(base, density_kg_m3=base.density_kg_m3 * pc.density_factor)
    runs.append(("density", heavy, h_ref, pc.sim_speed_mps))
    runs += [
        (f"friction:{mu}", replace(base, friction=mu), h_ref, pc.sim_speed_mps)
        for mu in pc.frictions
    ]
    runs += [(f"speed:{v}", base, h_ref, v) for v in pc.speeds_mps]
    forces: dict[str, float] = {}
    for key, mat, h, v in tqdm(runs, desc="physics", unit="drag"):
        forces[key] = _force(beds, mat, h, v)
        log.debug("%s: %.4f N", key, forces[key])
    depth_force = {str(h): forces[f"depth:{h}"] for h in pc.depths_cm}
    k = float(np.polyfit(np.log(pc.depths_cm), np.log(list(depth_force.values())), 1)[0])
    f_ref = forces[f"depth:{h_ref}"]
    ratio = forces["density"] / f_ref
    fric = {str(mu): forces[f"friction:{mu}"] for mu in pc.frictions}
    speed = {str(v): forces[f"speed:{v}"] for v in pc.speeds_mps}
    slow = speed[str(pc.speeds_mps[0])]
    change = max(abs(f / slow - 1) for f in speed.values())
    checks = {
        "depth exponent in [1.5, 2.5]": 1.5 <= k <= 2.5,
        "force proportional to density within 10%": abs(ratio / pc.density_factor - 1) < 0.10,
        "force rises with friction": fric[str(pc.frictions[1])] > fric[str(pc.frictions[0])],
        "speed change < 10%": change < 0.10,
    }
    return PhysicsReport(
        depth_force=depth_force,
        depth_exponent=k,
        density_ratio=ratio,
        friction_force=fric,
        speed_force=speed,
        speed_change=change,
        checks=checks,
        n_grains=len(beds[0].radius),
    )
