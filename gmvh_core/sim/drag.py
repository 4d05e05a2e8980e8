"""One probe drag through a settled bed: insert the probe, drag it, record grains and force.

Only grains near the probe are simulated: grains outside a window around it are frozen
(static bodies; at rest in a settled bed they would not move) and thawed as the probe comes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pymunk
import pymunk.batch

from gmvh_core.catalog import Material
from gmvh_core.sim.bed import Bed, add_box, add_grain, bed_height_mm, body_state, new_space
from gmvh_core.sim.config import SimConfig

MN_TO_N = 1e-3  # engine force unit (kg mm / s^2) in newtons
PROBE_TYPE = 1  # collision type of the probe (grains keep the default 0)
DYNAMIC = pymunk.Body.DYNAMIC


@dataclass
class DragResult:
    """Everything a drag produced. F frames, G grains kept (those not removed by the probe)."""

    frame_t_s: np.ndarray  # float64 [F] represented time of each frame
    grain_xy: np.ndarray  # float64 [F, G, 2] world centres, mm (y up)
    grain_angle: np.ndarray  # float64 [F, G] world angle, rad (counter-clockwise)
    keep: np.ndarray  # int64 [G] indices into the bed's grains
    probe_x: np.ndarray  # float64 [F] probe centre x, mm
    step_t_s: np.ndarray  # float64 [S] represented time at the end of each step
    impulse: np.ndarray  # float64 [S, 2] impulse of the grains on the probe, kg mm / s
    dt_sim: float  # simulated seconds per step
    time_scale: float  # represented seconds per simulated second
    tip_y: float  # probe tip height, mm
    surface_y: float  # local bed surface height before the drag, mm
    probe_top_y: float = math.inf  # the probe plate's top, mm (grains over it spilled behind)
    bonds_start: int = 0  # cohesive bonds at the start of the drag
    bonds_end: int = 0  # bonds left at the end (re-formed ones included)
    bonds_reformed: int = 0  # bonds formed during the drag (wet grains, cohesion_reform)
    timings: dict[str, float] = field(default_factory=dict)  # wall seconds per part

    def force_n(self, t_s: np.ndarray, window_s: float) -> np.ndarray:
        """Mean force of the grains on the probe (N) over [t - w/2, t + w/2]: [K, 2].

        Times are represented (video) time.
        """
        cum = np.concatenate([np.zeros((1, 2)), np.cumsum(self.impulse, 0)])
        st = np.concatenate([[self.step_t_s[0] - self.dt_sim * self.time_scale], self.step_t_s])
        a = np.clip(t_s - window_s / 2, st[0], st[-1])
        b = np.clip(t_s + window_s / 2, st[0], st[-1])
        ia = np.stack([np.interp(a, st, cum[:, k]) for k in range(2)], 1)
        ib = np.stack([np.interp(b, st, cum[:, k]) for k in range(2)], 1)
        sim_w = np.maximum(b - a, 1e-12)[:, None] / self.time_scale
        return (ib - ia) / sim_w * MN_TO_N


PROBE_ABOVE_MM = 40.0  # the probe plate stands this far over the surface past the tip's depth


def probe_top(surface: float, cfg: SimConfig) -> float:
    """Height of the probe plate's top, mm: as far above the surface as the tip is under it,
    plus PROBE_ABOVE_MM (a heap pushed ahead that rises past it spills behind the probe)."""
    return surface + cfg.depth_mm + PROBE_ABOVE_MM


def _probe(
    space: pymunk.Space, material: Material, cfg: SimConfig, x: float, tip: float, top: float
) -> tuple[pymunk.Body, pymunk.Shape]:
    body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    body.position = (x, 0.0)
    h = cfg.probe_thick_mm / 2
    shape = pymunk.Poly(body, [(-h, tip), (h, tip), (h, top), (-h, top)])
    shape.friction = math.sqrt(material.friction)
    shape.collision_type = PROBE_TYPE
    shape.elasticity = math.sqrt(material.restitution)
    space.add(body, shape)
    return body, shape


NewBond = tuple[pymunk.Constraint, float, int, int]  # joint, breaking impulse, grain a, b


def pair_key(a: int, b: int) -> tuple[int, int]:
    """A grain pair, either way round."""
    return (int(a), int(b)) if a < b else (int(b), int(a))


@dataclass
class Bonds:
    """Cohesive bonds (pivot joints) between touching grains; B bonds (re-formed ones appended)."""

    joints: list[pymunk.Constraint]  # [B]
    limit: np.ndarray  # float64 [B] impulse per step that breaks a bond
    a: np.ndarray  # int64 [B] grain index of one end
    b: np.ndarray  # int64 [B] grain index of the other end
    attached: np.ndarray  # bool [B] in the space now (a bond between two frozen grains is not)
    broken: np.ndarray  # bool [B]
    intact: set[tuple[int, int]] = field(default_factory=set)  # pair_key of unbroken bonds
    n_initial: int = 0  # bonds of the settled bed (the rest re-formed during the drag)

    def __post_init__(self) -> None:
        if not self.intact:
            self.intact = {pair_key(i, j) for i, j in zip(self.a, self.b, strict=True)}
        self.n_initial = self.n_initial or len(self.joints)

    def sync(self, space: pymunk.Space, frozen: np.ndarray) -> None:
        """Detach bonds whose both grains are frozen (static-static joints give NaN)."""
        want = ~(frozen[self.a] & frozen[self.b]) & ~self.broken
        for i in np.flatnonzero(want != self.attached).tolist():
            (space.add if want[i] else space.remove)(self.joints[i])
        self.attached = want

    def break_overloaded(self, space: pymunk.Space) -> None:
        for i in np.flatnonzero(self.attached).tolist():
            if self.joints[i].impulse > self.limit[i]:
                space.remove(self.joints[i])
                self.attached[i], self.broken[i] = False, True
                self.intact.discard(pair_key(self.a[i], self.b[i]))

    def add(self, space: pymunk.Space, new: list[NewBond]) -> None:
        """Attach new bonds (joint, breaking impulse, grain a, grain b)."""
        if not new:
            return
        for joint, *_ in new:
            space.add(joint)
        self.joints += [j for j, *_ in new]
        self.limit = np.append(self.limit, [lim for _, lim, _, _ in new])
        self.a = np.append(self.a, [a for *_, a, _ in new]).astype(np.int64)
        self.b = np.append(self.b, [b for *_, b in new]).astype(np.int64)
        self.attached = np.append(self.attached, np.ones(len(new), bool))
        self.broken = np.append(self.broken, np.zeros(len(new), bool))
        self.intact.update(pair_key(a, b) for *_, a, b in new)

    @property
    def n_intact(self) -> int:
        return int((~self.broken).sum())


def _contacts(space: pymunk.Space, index: dict[int, int]) -> list[tuple[int, int, list[float]]]:
    """Touching grain pairs (grain indices, in the arbiter's order) and a contact point, sorted.

    Chipmunk lists arbiters in the order of a pointer-keyed hash set: sorting by grain index
    makes the joints (and so the solver's order) the same in every run."""
    buf = pymunk.batch.Buffer()
    af = pymunk.batch.ArbiterFields
    fields = af.BODY_A_ID | af.BODY_B_ID | af.POINT_A_1
    pymunk.batch.get_space_arbiters(space, fields, buf)
    ids = np.frombuffer(buf.int_buf(), dtype=np.uintp).reshape(-1, 2)
    pts = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(len(ids), -1)
    out = []
    for (ia, ib), p in zip(ids.tolist(), pts.tolist(), strict=True):
        if ia in index and ib in index:
            out.append((index[ia], index[ib], p))
    return sorted(out)


def bond_strength(material: Material, radius_mm: float, cfg: SimConfig) -> float:
    """Tensile strength of one bond (engine force units): cohesion x grain radius x slab."""
    return material.cohesion * 1e3 * (radius_mm * 1e-3) * (cfg.slab_mm * 1e-3) / MN_TO_N


def _bond(
    space: pymunk.Space,
    bodies: list[pymunk.Body],
    index: dict[int, int],
    material: Material,
    bed: Bed,
    keep: np.ndarray,
    cfg: SimConfig,
    dt: float,
) -> Bonds | None:
    """Glue touching grains with pivot joints that break above the cohesive strength."""
    if material.cohesion <= 0:
        return None
    joints: list[pymunk.Constraint] = []
    limits: list[float] = []
    ends: list[tuple[int, int]] = []
    wet = material.cohesion_reform > 0  # liquid bridges yield at their strength (below)
    for a, b, p in _contacts(space, index):
        joint = pymunk.PivotJoint(bodies[a], bodies[b], (p[0], p[1]))
        r = min(bed.radius[keep[a]], bed.radius[keep[b]])
        strength = bond_strength(material, r, cfg)
        if wet:
            joint.max_force = strength
        space.add(joint)
        joints.append(joint)
        limits.append(strength * dt * (0.999 if wet else 1.0))
        ends.append((a, b))
    e = np.array(ends, dtype=np.int64).reshape(-1, 2)
    n = len(joints)
    return Bonds(joints, np.array(limits), e[:, 0], e[:, 1], np.ones(n, bool), np.zeros(n, bool))


def reform_bonds(
    space: pymunk.Space,
    bonds: Bonds,
    bodies: list[pymunk.Body],
    index: dict[int, int],
    material: Material,
    radius: np.ndarray,
    cfg: SimConfig,
    dt: float,
) -> int:
    """Wet grains: bond every touching pair without an intact bond (a new liquid bridge, of
    `cohesion_reform` x the strength). Returns the number of new bonds."""
    new: list[NewBond] = []
    for a, b, p in _contacts(space, index):
        frozen = bodies[a].body_type != DYNAMIC and bodies[b].body_type != DYNAMIC
        if frozen or pair_key(a, b) in bonds.intact:
            continue  # two frozen grains (an arbiter cached for a few steps), or bonded already
        r = min(radius[a], radius[b])
        strength = material.cohesion_reform * bond_strength(material, r, cfg)
        joint = pymunk.PivotJoint(bodies[a], bodies[b], (p[0], p[1]))
        joint.max_force = strength  # a bridge pulls at most its strength (it then breaks)
        new.append((joint, strength * dt * 0.999, a, b))
    bonds.add(space, new)
    return len(new)


@dataclass
class _World:
    space: pymunk.Space
    bodies: list[pymunk.Body]
    ids: np.ndarray  # uintp [G] body ids of the kept grains
    keep: np.ndarray  # [G] bed indices
    probe: pymunk.Body
    mass: np.ndarray  # [G] (mass, moment) for thawing
    moment: np.ndarray
    frozen: np.ndarray  # bool [G]


def build_world(
    bed: Bed, material: Material, cfg: SimConfig, start_x: float, iterations: int
) -> tuple[_World, float, float]:
    """A fresh space from the settled bed, with the probe inserted at `start_x` (tip depth H)."""
    n = len(bed.radius)
    space = new_space(float(np.median(bed.radius)), float(bed.radius.max()), n, iterations)
    add_box(space, bed.length_mm, bed_height_mm(cfg), material)
    bodies = []
    for i in range(n):
        body, _ = add_grain(
            space,
            material,
            cfg,
            bed.outline[i],
            bool(bed.is_disk[i]),
            float(bed.radius[i]),
            tuple(bed.xy[i]),
            float(bed.angle[i]),
        )
        bodies.append(body)
    x0 = start_x - 15 * cfg.probe_thick_mm
    surface = _local_surface(bed, x0, start_x + cfg.depth_mm)
    tip = surface - cfg.depth_mm
    probe, shape = _probe(space, material, cfg, start_x, tip, probe_top(surface, cfg))
    hit = {id(q.shape.body) for q in space.shape_query(shape) if q.shape.body is not None}
    keep = []
    for i, b in enumerate(bodies):
        if id(b) in hit:
            space.remove(b, *b.shapes)
        else:
            keep.append(i)
    kept = [bodies[i] for i in keep]
    world = _World(
        space=space,
        bodies=kept,
        ids=np.array([b.id for b in kept], dtype=np.uintp),
        keep=np.array(keep, dtype=np.int64),
        probe=probe,
        mass=np.array([b.mass for b in kept]),
        moment=np.array([b.moment for b in kept]),
        frozen=np.zeros(len(kept), dtype=bool),
    )
    return world, tip, surface


def _local_surface(bed: Bed, x0: float, x1: float) -> float:
    from gmvh_core.sim.bed import surface_height

    return surface_height(bed.xy, bed.radius, x0, x1, 4 * float(np.median(bed.radius)))


def _update_frozen(world: _World, x: np.ndarray, probe_x: float, cfg: SimConfig) -> None:
    """Freeze grains outside [probe - behind, probe + ahead]; thaw those inside."""
    lo = probe_x - cfg.bed_behind_mm * 0.9
    hi = probe_x + cfg.active_ahead_depths * cfg.depth_mm + cfg.active_margin_mm
    want = (x < lo) | (x > hi)
    for i in np.flatnonzero(want != world.frozen):
        b = world.bodies[i]
        if want[i]:
            b.body_type = pymunk.Body.STATIC
        else:
            b.body_type = pymunk.Body.DYNAMIC
            b.mass, b.moment = float(world.mass[i]), float(world.moment[i])
            b.velocity, b.angular_velocity = (0.0, 0.0), 0.0
    world.frozen = want


def add_adhesion(
    space: pymunk.Space, material: Material, cfg: SimConfig, dt: float, acc: list[float]
) -> None:
    """Sticky grains: a grain touching the probe is pulled onto it by the adhesive strength.

    The pull (adhesion kPa x grain radius x slab) acts along the contact normal; its reaction
    on the probe is added to `acc`, the impulse of the grains on the probe in this step.
    """
    if material.adhesion <= 0:
        return
    per_mm = material.adhesion * 1e3 * 1e-3 * (cfg.slab_mm * 1e-3) / MN_TO_N * dt

    def pull(arb: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
        probe_shape, grain = arb.shapes
        body = grain.body
        if body is None or body.body_type != pymunk.Body.DYNAMIC:
            return
        n = arb.normal  # from the probe to the grain
        bb = grain.bb
        j = per_mm * (bb.right - bb.left) / 2  # ~ grain radius, mm
        pts = arb.contact_point_set.points
        at = pts[0].point_b if pts else body.position
        body.apply_impulse_at_world_point((-n.x * j, -n.y * j), at)
        acc[0] += n.x * j
        acc[1] += n.y * j

    space.on_collision(PROBE_TYPE, None, post_solve=pull)


def probe_speed(t_rep: float, cfg: SimConfig) -> float:
    """Represented probe speed (mm/s) at represented time t: linear ramp, then constant."""
    v = cfg.speed_mps * 1000.0
    return v * min(1.0, max(t_rep, 0.0) / cfg.ramp_s) if cfg.ramp_s > 0 else v


def _insert(
    bed: Bed, material: Material, cfg: SimConfig, start_x: float
) -> tuple[_World, float, float, int, float]:
    """The world with the probe inserted at `start_x` and relaxed: (world, tip y, surface y,
    engine steps per frame, engine step)."""
    step_dt, iterations = cfg.step(bool(bed.is_disk.all()))
    world, tip, surface = build_world(bed, material, cfg, start_x, iterations)
    frame_sim = 1.0 / cfg.fps / cfg.time_scale
    spf = max(1, round(frame_sim / step_dt))
    dt = frame_sim / spf
    for _ in range(int(cfg.insert_settle_s / dt)):
        world.space.step(dt)
    return world, tip, surface, spf, dt


def run_drag(bed: Bed, material: Material, cfg: SimConfig, start_x: float) -> DragResult:
    """Insert the probe at `start_x`, relax, then drag it over the video's frames."""
    t0 = time.perf_counter()
    world, tip, surface, spf, dt = _insert(bed, material, cfg, start_x)
    space, probe = world.space, world.probe
    index = {int(i): k for k, i in enumerate(world.ids)}
    bonds = _bond(space, world.bodies, index, material, bed, world.keep, cfg, dt)
    t_build = time.perf_counter() - t0
    buf = pymunk.batch.Buffer()
    n_f, n_steps = cfg.frames, cfg.frames * spf
    xy = np.empty((n_f, len(world.ids), 2))
    ang = np.empty((n_f, len(world.ids)))
    probe_x = np.empty(n_f)
    impulse = np.zeros((n_steps, 2))
    acc = [0.0, 0.0]

    def add_impulse(arb: pymunk.Arbiter) -> None:
        j = arb.total_impulse
        acc[0] += j.x
        acc[1] += j.y

    add_adhesion(space, material, cfg, dt, acc)
    reform = bonds is not None and material.cohesion_reform > 0
    radius = bed.radius[world.keep]
    x_probe, v_set = start_x, -1.0
    for k in range(n_steps):
        if k % spf == 0:
            f = k // spf
            st = body_state(space, world.ids, buf)
            xy[f], ang[f], probe_x[f] = st[:, :2], st[:, 2], x_probe
            _update_frozen(world, st[:, 0], x_probe, cfg)
            if bonds is not None:
                bonds.sync(space, world.frozen)
        t_mid = (k + 0.5) * dt * cfg.time_scale
        v = probe_speed(t_mid, cfg) * cfg.time_scale
        if v != v_set:  # constant after the ramp: setting it costs a Python call
            probe.velocity, v_set = (v, 0.0), v
        acc[0] = acc[1] = 0.0
        space.step(dt)  # (adhesion adds its reaction to acc during the step)
        x_probe += v * dt
        probe.each_arbiter(add_impulse)
        impulse[k] = acc
        if bonds is not None and k % cfg.bond_check_every == 0:
            bonds.break_overloaded(space)
            if reform and k % (cfg.bond_check_every * cfg.reform_every_checks) == 0:
                reform_bonds(space, bonds, world.bodies, index, material, radius, cfg, dt)
    return DragResult(
        frame_t_s=np.arange(n_f) / cfg.fps,
        grain_xy=xy,
        grain_angle=ang,
        keep=world.keep,
        probe_x=probe_x,
        step_t_s=(np.arange(n_steps) + 1) * dt * cfg.time_scale,
        impulse=impulse,
        dt_sim=dt,
        time_scale=cfg.time_scale,
        tip_y=tip,
        surface_y=surface,
        probe_top_y=probe_top(surface, cfg),
        bonds_start=bonds.n_initial if bonds else 0,
        bonds_end=bonds.n_intact if bonds else 0,
        bonds_reformed=len(bonds.joints) - bonds.n_initial if bonds else 0,
        timings={"build_s": t_build, "drag_s": time.perf_counter() - t0 - t_build},
    )
