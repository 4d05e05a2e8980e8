"""Simulator configuration: one dataclass, named presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from gmvh_core.errors import GmvhError


@dataclass(frozen=True)
class SimConfig:
    """Probe-drag simulation and rendering settings (lengths in mm unless named otherwise)."""

    frames: int = 300  # video frames
    fps: float = 30.0  # video frame rate (represented time)
    width: int = 640  # image width, px
    height: int = 480  # image height, px
    px_per_mm: float = 4.0  # image scale
    depth_cm: float = 6.0  # probe tip depth below the bed surface
    speed_mps: float = 0.015  # drag speed the clip stands for
    # drag speed actually simulated (quasi-static stand-in): `gmvh physics` checks the force at
    # 0.1 m/s against 0.015 m/s (0.15 m/s read 3-14% more over 4-bed means: not used)
    sim_speed_mps: float = 0.1
    ramp_s: float = 0.5  # represented time of the acceleration at the start of the drag
    # physics time step of a drag, s (simulated; rounded to a whole number per frame) and
    # solver iterations per step, for beds of polygons and (disk_*) of disks. The step costs,
    # the iterations less (Chipmunk's AVX2 contact solver): 10 instead of 30 saves 18-24% of a
    # drag and reads the force 17% (disks) to 26% (polygons) low, 20 reads it ~5% low
    # (docs/experiments/solver_iterations.py). Mean drag force against dt
    # 0.25 ms / 40 iterations on the same 3 beds (`gmvh bench sim` repeats this; one drag varies
    # ~7% by chaos alone): disks (millet) at 2.5 ms / 30 -0.1% (-4.1..+5.8; the old
    # 1 ms / 10: -3.2% at 1.6x the cost); polygons (cassia) at 1.25 ms / 30 +0.4% (-6.1..+4.6),
    # 1 ms / 30 +4.6%, 1.67 ms / 40 -3.0%, 2.5 ms ~-30%, the old 1 ms / 10 -12%
    dt: float = 0.00125
    iterations: int = 30
    disk_dt: float = 0.0025
    disk_iterations: int = 30
    settle_dt: float = 0.001  # time step while pouring and settling a bed (grains fall fast)
    settle_iterations: int = 10  # solver iterations while settling
    settle_s: float = 1.2  # simulated time to settle a freshly poured bed
    insert_settle_s: float = 0.08  # simulated time to relax after inserting the probe
    min_radius_mm: float = 0.0  # floor on grain radius (coarse-grain further for speed)
    bed_behind_mm: float = 40.0  # bed length behind the probe's start position
    bed_ahead_mm: float = 140.0  # bed ahead of the probe's final position, at least (bed.ahead_mm)
    below_tip_mm: float = 20.0  # bed depth below the probe tip
    # simulate grains up to this many depths ahead of the probe (beyond: frozen). Measured on
    # millet at 6 cm: 2 depths read 5-15% more force late in the drag than 6, 3 depths 3-8%
    active_ahead_depths: float = 5.0
    active_margin_mm: float = 20.0  # ... plus this margin
    bond_check_every: int = 4  # steps between checks of cohesive bonds for breaking
    reform_every_checks: int = 2  # bond checks between re-forming bonds (cohesion_reform > 0)
    slab_mm: float = 20.0  # out-of-plane thickness the 2-D slice stands for (probe width)
    packing: float = 0.82  # bulk / grain density (2-D packing fraction)
    probe_thick_mm: float = 4.0  # probe plate thickness
    probe_px_x: float = 100.0  # probe centre x in the image, px
    surface_px_y: float = 150.0  # bed surface y in the image, px
    roi_w_px: int = 120  # default ROI width in front of the probe, px
    roi_above_px: int = 20  # ROI top above the surface, px
    start_jitter_mm: float = 15.0  # random shift of the probe start along the bed, per clip
    # per-clip grain friction factor, uniform in [1 - j, 1 + j] (day-to-day conditions such as
    # humidity; 0: every clip has its material's friction). The bed is settled with the
    # catalog's friction; the clip's factor applies from the probe's insertion on
    friction_jitter: float = 0.0
    # how each settled bed was prepared: it is poured with its grains' friction times a factor
    # uniform in [1 - p, 1] (from the bed's seed), and dragged with the catalog's. A bed poured
    # with less friction packs denser, as one raked and tapped between drags does (measured on
    # glass beads, gm15: a 2-D packing of 0.82 poured without friction against 0.80 with it,
    # 10% more drag force, a heap that rises more; 0: every bed poured with the catalog's)
    packing_jitter: float = 0.0
    beds_per_material: int = 4  # distinct settled beds per material (reused across clips)
    force_hz: float = 120.0  # force sampling rate (represented time)
    force_noise_n: float = 0.02  # sensor white noise, N (std)
    force_rel_noise: float = 0.01  # sensor noise proportional to the force (std, fraction)
    force_offset_n: float = 0.05  # sensor offset, N (std across clips, per axis)
    image_noise: float = 3.0  # pixel noise std (0..255 units)
    blur_px: float = 0.7  # Gaussian blur sigma, px
    light_change: float = 0.06  # amplitude of the slow lighting change (fraction)
    crf: int = 23  # H.264 quality

    @property
    def time_scale(self) -> float:
        """Represented seconds per simulated second."""
        return self.sim_speed_mps / self.speed_mps

    @property
    def duration_s(self) -> float:
        """Represented duration of the video."""
        return self.frames / self.fps

    @property
    def travel_mm(self) -> float:
        """Probe travel over the video."""
        return self.speed_mps * 1000.0 * (self.duration_s - self.ramp_s / 2)

    @property
    def depth_mm(self) -> float:
        return self.depth_cm * 10.0

    def validate(self) -> None:
        positive = ("frames", "fps", "width", "height", "px_per_mm", "depth_cm", "speed_mps")
        steps = ("dt", "iterations", "disk_dt", "disk_iterations", "settle_dt", "settle_iterations")
        for name in (*positive, "sim_speed_mps", *steps):
            if not getattr(self, name) > 0:
                raise GmvhError(None, f"sim config: {name} must be > 0")
        # (simulated time scales as 1 / time_scale: 1e-9 m/s stood for by 0.1 m/s ran 2.4e8
        # physics steps while the probe was inserted, a hang; 0.1 is 67 times the default's)
        if not 0.1 <= self.time_scale <= 1e3:
            raise GmvhError(
                None,
                f"sim config: a simulated drag at {self.sim_speed_mps:g} m/s standing for "
                f"{self.speed_mps:g} m/s runs {self.time_scale:.3g} times as fast: keep that "
                "between 0.1 and 1000 (--sim-speed-mps, --speed-mps)",
            )
        if self.sim_speed_mps > 5.0:
            raise GmvhError(None, f"sim config: sim_speed_mps {self.sim_speed_mps:g} m/s is "
                            "over 5 m/s: grains would be flung, not dragged")  # fmt: skip
        if not 0.0 <= self.friction_jitter < 1.0:
            raise GmvhError(None, f"sim config: friction_jitter {self.friction_jitter:g} must be "
                            "in [0, 1) (the clip's friction factor is 1 +- it)")  # fmt: skip
        if not 0.0 <= self.packing_jitter <= 1.0:
            raise GmvhError(None, f"sim config: packing_jitter {self.packing_jitter:g} must be "
                            "in [0, 1] (a bed's pouring friction factor is 1 - p..1)")  # fmt: skip
        if self.ramp_s >= (self.frames - 1) / self.fps:
            raise GmvhError(
                None,
                f"sim config: {self.frames} frames leave no constant-speed phase after the "
                f"{self.ramp_s} s start ramp (use more frames)",
            )

    def step(self, disk: bool) -> tuple[float, int]:
        """(time step s, solver iterations) of a drag through a bed of disks or of polygons."""
        return (self.disk_dt, self.disk_iterations) if disk else (self.dt, self.iterations)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_(self, **changes: Any) -> SimConfig:
        """A copy with some fields changed (None values are ignored)."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


PRESETS: dict[str, SimConfig] = {
    # a few frames on a short, shallow bed of coarse grains: for tests. 40 frames leave a
    # 34-frame constant-speed phase, enough for `gmvh track --preset tiny` (24 steps)
    "tiny": SimConfig(
        frames=40,
        depth_cm=2.0,
        ramp_s=0.2,
        settle_s=0.6,
        min_radius_mm=3.0,
        bed_behind_mm=30.0,
        bed_ahead_mm=40.0,
        below_tip_mm=10.0,
        start_jitter_mm=5.0,
        beds_per_material=1,
        surface_px_y=200.0,
    ),
    # shorter clips, shallower bed: a quick look at every material
    "demo": SimConfig(frames=180, depth_cm=4.0, bed_ahead_mm=120.0, surface_px_y=180.0),
    # the GM15-VF set-up: 300 frames, 6 cm deep, 0.015 m/s
    "gm15": SimConfig(),
}


def get_preset(name: str) -> SimConfig:
    try:
        return PRESETS[name]
    except KeyError:
        known = ", ".join(PRESETS)
        raise GmvhError(None, f"unknown sim preset {name!r} (known: {known})") from None
