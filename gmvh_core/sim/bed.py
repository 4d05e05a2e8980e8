"""A settled bed of grains: generate grain outlines, pour them into a box, let them settle.

Units: mm, s, kg (so a force in the engine is in mN). World y points up. A settled bed is
kept as arrays (`Bed`) and rebuilt into a fresh pymunk space for every clip: settling costs
more than a drag, so `settled_bed` caches it per (material, geometry, bed seed) in-process.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace

import numpy as np
import pymunk
import pymunk.batch

from gmvh_core.catalog import Material
from gmvh_core.sim.config import SimConfig

log = logging.getLogger(__name__)
GRAVITY_MM_S2 = 9810.0
N_OUTLINE = 24  # vertices per stored grain outline (disks as a 24-gon)
WALL = 2.0  # wall segment radius, mm


@dataclass
class Bed:
    """A settled bed. G grains; outlines are grain-local (mm, y up) at angle 0."""

    radius: np.ndarray  # float64 [G] bounding radius, mm
    area: np.ndarray  # float64 [G] grain area, mm^2
    outline: np.ndarray  # float64 [G, V, 2] convex outline, mm (disks: 24-gon)
    is_disk: np.ndarray  # bool [G]
    xy: np.ndarray  # float64 [G, 2] settled centres, mm
    angle: np.ndarray  # float64 [G] settled angles, rad (counter-clockwise, y up)
    length_mm: float  # inner length of the box
    surface_mm: float  # bed surface height above the floor (median of the top profile)
    settle_wall_s: float  # seconds spent settling
    pour_friction: float | None = None  # grain friction it was poured with (packing_jitter)


# The heap the plate pushes grows with its travel and reaches further ahead of it: with the
# tiny preset's 40 mm beyond the final position, a 1000-frame millet drag (travel 500 mm,
# depth 20 mm) jammed its heap against the bed's end when the end was 1.26 sqrt(travel x
# depth) ahead, and pressed grains through the floor ("the simulation blew up"); with 1.45 it
# ran. The bed's end is kept at least this far ahead of the final position. The presets'
# own margins are already as long (gm15 1.49, demo 2.04, tiny 2.08): their beds do not change.
HEAP_AHEAD = 1.45


def ahead_mm(cfg: SimConfig) -> float:
    """Bed length ahead of the probe's final position: the config's, or longer where a long
    travel's heap would reach the bed's end (HEAP_AHEAD)."""
    return max(cfg.bed_ahead_mm, HEAP_AHEAD * math.sqrt(cfg.travel_mm * cfg.depth_mm))


def bed_length_mm(cfg: SimConfig) -> float:
    return cfg.bed_behind_mm + cfg.start_jitter_mm + cfg.travel_mm + ahead_mm(cfg)


def bed_height_mm(cfg: SimConfig) -> float:
    return cfg.depth_mm + cfg.below_tip_mm


def grain_radius_mm(material: Material, cfg: SimConfig) -> float:
    return max(material.sim_radius_mm, cfg.min_radius_mm)


def is_disk(material: Material) -> bool:
    """Round grains of aspect <= 1.1 are simulated as disks; all others as convex polygons."""
    return material.shape == "round" and material.aspect <= 1.1


RADIUS_RANGE = (0.55, 1.6)  # a grain's radius / the mean radius is clipped into this range


def simulated_spread(rel_std: float) -> float:
    """The relative standard deviation of the radii `make_outlines` draws for a material of
    `size_rel_std` rel_std (a normal clipped into RADIUS_RANGE: 0.3 gives 0.275, 0.5 0.360)."""
    if rel_std <= 0:
        return 0.0
    a, b = RADIUS_RANGE
    lo, hi = (a - 1) / rel_std, (b - 1) / rel_std
    cdf = [0.5 * (1 + math.erf(z / math.sqrt(2))) for z in (lo, hi)]
    pdf = [math.exp(-z * z / 2) / math.sqrt(2 * math.pi) for z in (lo, hi)]
    inner = cdf[1] - cdf[0]
    mean = a * cdf[0] + b * (1 - cdf[1]) + inner + rel_std * (pdf[0] - pdf[1])
    square = a * a * cdf[0] + b * b * (1 - cdf[1]) + inner + 2 * rel_std * (pdf[0] - pdf[1]) \
        + rel_std**2 * (inner + lo * pdf[0] - hi * pdf[1])  # fmt: skip
    return math.sqrt(max(square - mean * mean, 0.0)) / mean


def make_outlines(
    material: Material, n: int, r_mean: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-equivalent radii [n] and convex outlines [n, V, 2] (mm, grain-local, angle 0)."""
    r = r_mean * np.clip(1 + material.size_rel_std * rng.standard_normal(n), *RADIUS_RANGE)
    disk = is_disk(material)
    nv = N_OUTLINE if disk else material.n_vertices  # round but elongated: an n-gon ellipse
    base = np.linspace(0, 2 * np.pi, nv, endpoint=False) + (0 if disk else np.pi / nv)  # flat sides
    phi = base[None, :] + (0 if disk else 0.25 * (2 * np.pi / nv)) * rng.uniform(-1, 1, (n, nv))
    rad = np.ones((n, nv)) if material.shape == "round" else rng.uniform(0.85, 1.15, (n, nv))
    sx, sy = math.sqrt(material.aspect), 1 / math.sqrt(material.aspect)
    pts = np.stack([rad * np.cos(phi) * sx, rad * np.sin(phi) * sy], axis=-1)
    unit_area = 0.5 * np.abs(
        np.sum(
            pts[..., 0] * np.roll(pts[..., 1], -1, 1) - np.roll(pts[..., 0], -1, 1) * pts[..., 1], 1
        )
    )
    pts *= (r / np.sqrt(unit_area / np.pi))[:, None, None]
    return r, pts


def _pad_outline(verts: list[tuple[float, float]]) -> np.ndarray:
    v = np.asarray(verts, dtype=np.float64)
    if len(v) < N_OUTLINE:
        v = np.concatenate([v, np.repeat(v[-1:], N_OUTLINE - len(v), 0)])
    return v[:N_OUTLINE]


def new_space(r_mean: float, r_max: float, n: int, iterations: int) -> pymunk.Space:
    space = pymunk.Space()
    space.use_spatial_hash(4.4 * r_max, 4 * n + 64)
    space.gravity = (0.0, -GRAVITY_MM_S2)
    space.iterations = iterations
    # allowed overlap, mm (the default 0.1 assumes pixels). With 3% of a radius, drags at
    # 0.1 m/s read 15-25% more force than at 0.015 m/s; with 0.5% they agree within ~3%
    space.collision_slop = 0.005 * r_mean
    # correct overlaps faster than the default (10% left after 1/60 s): with 30% the mean
    # force at 0.15 m/s came within ~3% of 0.015 m/s over 4 beds (default: ~3-11%)
    space.collision_bias = (1 - 0.3) ** 60
    space.solver_mode = pymunk.SolverMode.AUTO
    return space


def add_box(space: pymunk.Space, length: float, height: float, material: Material) -> None:
    """Floor and two side walls (static segments), friction as the grains'."""
    pts = [((0, 0), (length, 0)), ((0, 0), (0, 4 * height)), ((length, 0), (length, 4 * height))]
    for a, b in pts:
        seg = pymunk.Segment(space.static_body, a, b, WALL)
        seg.friction = math.sqrt(material.friction)
        seg.elasticity = math.sqrt(material.restitution)
        space.add(seg)


def add_grain(
    space: pymunk.Space,
    material: Material,
    cfg: SimConfig,
    outline: np.ndarray,
    disk: bool,
    radius: float,
    xy: tuple[float, float],
    angle: float,
) -> tuple[pymunk.Body, pymunk.Shape]:
    assert material.density_kg_m3 is not None  # (check_grain_counts refuses a material without)
    rho = material.density_kg_m3 / cfg.packing * 1e-6 * cfg.slab_mm * 1e-3  # kg per mm^2
    if disk:
        mass = rho * math.pi * radius**2
        body = pymunk.Body(mass, pymunk.moment_for_circle(mass, 0, radius))
        shape: pymunk.Shape = pymunk.Circle(body, radius)
    else:
        verts = [tuple(p) for p in outline]
        shape_tmp = pymunk.Poly(None, verts)
        mass = rho * shape_tmp.area
        body = pymunk.Body(mass, pymunk.moment_for_poly(mass, verts))
        shape = pymunk.Poly(body, verts)
    body.position = xy
    body.angle = angle
    shape.friction = math.sqrt(material.friction)
    shape.elasticity = math.sqrt(material.restitution)
    space.add(body, shape)
    return body, shape


def _pour_positions(
    length: float,
    height: float,
    r_mean: float,
    r_max: float,
    n_target: int,
    rng: np.random.Generator,
) -> np.ndarray:
    s = 2.05 * r_max
    nx = max(int((length - 2 * WALL) // s), 1)
    rows = math.ceil(n_target / nx)
    x = WALL + s / 2 + s * np.arange(nx)
    y = WALL + s / 2 + s * np.arange(rows)
    xx, yy = np.meshgrid(x, y)
    xy = np.stack([xx.ravel(), yy.ravel()], 1)[:n_target]
    return xy + rng.uniform(-0.02, 0.02, xy.shape) * s


def surface_height(xy: np.ndarray, radius: np.ndarray, x0: float, x1: float, col: float) -> float:
    """Median over columns of width `col` in [x0, x1] of the highest grain top."""
    tops = []
    for a in np.arange(x0, x1, col):
        m = (xy[:, 0] >= a) & (xy[:, 0] < a + col)
        if m.any():
            tops.append(float(np.max(xy[m, 1] + radius[m])))
    return float(np.median(tops)) if tops else 0.0


def body_state(space: pymunk.Space, ids: np.ndarray, buf: pymunk.batch.Buffer) -> np.ndarray:
    """[G, 5] x, y, angle, vx, vy of the bodies with `ids` (pymunk body ids), in that order."""
    buf.clear()
    fields = (
        pymunk.batch.BodyFields.BODY_ID
        | pymunk.batch.BodyFields.POSITION
        | pymunk.batch.BodyFields.ANGLE
        | pymunk.batch.BodyFields.VELOCITY
    )
    pymunk.batch.get_space_bodies(space, fields, buf)
    got_ids = np.frombuffer(buf.int_buf(), dtype=np.uintp)
    layout = pymunk.batch.get_body_layout(fields)
    vals = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, layout.float_stride)
    order = np.argsort(got_ids)
    idx = order[np.searchsorted(got_ids, ids, sorter=order)]
    p, a, v = (layout[f][0] for f in (fields.POSITION, fields.ANGLE, fields.VELOCITY))
    return vals[idx][:, [p, p + 1, a, v, v + 1]]


def pour_friction(material: Material, cfg: SimConfig, seed: int) -> float:
    """The grain friction a bed of `seed` is poured with: the material's, times a factor
    uniform in [1 - cfg.packing_jitter, 1] drawn from its own stream of the seed (the bed's
    other draws are as without)."""
    if cfg.packing_jitter <= 0:
        return material.friction
    u = float(np.random.default_rng([seed, PACKING_STREAM]).uniform())
    return material.friction * (1.0 - cfg.packing_jitter * u)


PACKING_STREAM = 0x9ACC  # the second seed word of the pouring friction's draw


def pour_and_settle(material: Material, cfg: SimConfig, seed: int) -> Bed:
    """Pour a bed of `material` into the box for `cfg` and let it come to rest (with the
    friction `pour_friction` gives: packing_jitter)."""
    t0 = time.perf_counter()
    poured_with = pour_friction(material, cfg, seed)
    if poured_with != material.friction:
        material = replace(material, friction=poured_with)
    rng = np.random.default_rng(seed)
    length, height = bed_length_mm(cfg), bed_height_mm(cfg)
    r_mean = grain_radius_mm(material, cfg)
    n = max(int(length * height * 0.8 / (math.pi * r_mean**2)), 8)
    radius, outline = make_outlines(material, n, r_mean, rng)
    bound = np.linalg.norm(outline, axis=-1).max(1)
    disk = is_disk(material)
    pos = _pour_positions(length, height, r_mean, float(bound.max()), n, rng)
    angles = rng.uniform(0, 2 * np.pi, n)
    space = new_space(r_mean, float(bound.max()), n, cfg.settle_iterations)
    space.damping = 0.3
    add_box(space, length, height, material)
    bodies, outlines = [], []
    for i in range(n):
        body, shape = add_grain(
            space, material, cfg, outline[i], disk, radius[i], tuple(pos[i]), angles[i]
        )
        bodies.append(body)
        if disk:
            outlines.append(_pad_outline([tuple(p) for p in outline[i]]))
        else:
            outlines.append(_pad_outline([tuple(v) for v in shape.get_vertices()]))
    ids = np.array([b.id for b in bodies], dtype=np.uintp)
    buf = pymunk.batch.Buffer()
    steps = int(cfg.settle_s / cfg.settle_dt)
    for k in range(steps):
        space.step(cfg.settle_dt)
        if k % 100 == 99 and k > steps // 3:
            st = body_state(space, ids, buf)
            if np.abs(st[:, 3:5]).max() < 2.0:
                break
    st = body_state(space, ids, buf)
    outl = np.stack(outlines)
    area = np.array([_poly_area(o) for o in outl]) if not disk else math.pi * radius**2
    bed = Bed(
        radius=bound if not disk else radius,
        area=np.asarray(area, dtype=np.float64),
        outline=outl,
        is_disk=np.full(n, disk),
        xy=st[:, :2].copy(),
        angle=st[:, 2].copy(),
        length_mm=length,
        surface_mm=surface_height(st[:, :2], bound, 10, length - 10, 4 * r_mean),
        settle_wall_s=time.perf_counter() - t0,
        pour_friction=poured_with if cfg.packing_jitter > 0 else None,
    )
    log.debug("settled %d grains of %s in %.2f s", n, material.name, bed.settle_wall_s)
    return bed


def _poly_area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return float(0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


_CACHE: dict[tuple[object, ...], Bed] = {}


def settled_bed(material: Material, cfg: SimConfig, bed_seed: int) -> Bed:
    """A settled bed, computed once per process for each (material, geometry, seed)."""
    key = (
        material,
        bed_length_mm(cfg),
        bed_height_mm(cfg),
        cfg.min_radius_mm,
        cfg.settle_dt,
        cfg.settle_iterations,
        cfg.settle_s,
        cfg.packing,
        cfg.packing_jitter,
        cfg.slab_mm,
        bed_seed,
    )
    if key not in _CACHE:
        if len(_CACHE) > 8:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = pour_and_settle(material, cfg, bed_seed)
    return _CACHE[key]
