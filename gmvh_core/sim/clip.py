"""Simulate clips and data sets: physics, rendering, force sensor, then `write_clip`."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import time
from collections.abc import Iterable
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.catalog import UNSIMULATED_KEYS, Catalog, Material, load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    atomic_write_json,
    atomic_write_text,
    check_out_folder,
    read_json,
    remove_leftovers,
    removed_if_unfinished,
    writing,
)
from gmvh_core.parallel import map_tasks
from gmvh_core.provenance import code_provenance, provenance
from gmvh_core.recording import (
    CATALOG_NAME,
    DATASET_NAME,
    META_NAME,
    UNFINISHED_NAME,
    ClipMeta,
    Force,
    clip_exists,
    clip_meta_paths,
    first_clip_whose_source,
    init_dataset,
    load_clip,
    record_run,
    unfinished_mark,
    write_clip,
)
from gmvh_core.sim.bed import bed_height_mm, bed_length_mm, grain_radius_mm, settled_bed
from gmvh_core.sim.config import SimConfig
from gmvh_core.sim.drag import DragResult, run_drag
from gmvh_core.sim.render import RENDER_VERSION, iter_video, make_camera, make_look, make_truth

log = logging.getLogger(__name__)
FORCE_CONVENTION = "force of the probe on the grains; x along the drag, y up (N)"


def derive_seed(seed: int, *parts: object) -> int:
    """A stable 63-bit seed from a base seed and labels (not Python's salted hash())."""
    text = ":".join([str(int(seed)), *(str(p) for p in parts)])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def default_roi(cfg: SimConfig) -> list[int]:
    """ROI in front of the probe: from a little above the surface down to the probe tip."""
    x = int(round(cfg.probe_px_x + cfg.probe_thick_mm / 2 * cfg.px_per_mm + 4))
    y = int(round(cfg.surface_px_y - cfg.roi_above_px))
    h = int(round(cfg.depth_mm * cfg.px_per_mm + cfg.roi_above_px))
    w = min(cfg.roi_w_px, cfg.width - x)
    return [x, max(y, 0), w, min(h, cfg.height - max(y, 0))]


MAX_GRAINS = 20000  # a bed of more is refused: the shipped catalog's largest is 3546 (gm15)


def check_grain_counts(materials: Iterable[Material], cfg: SimConfig, catalog: Path) -> None:
    """GmvhError, before any work, for a material without a true size or density (recordings
    only), or one whose grains would fill this preset's bed
    with more than MAX_GRAINS (a true sand radius of 0.15 mm: 177,000 in the demo's bed, a
    simulation of hours and gigabytes that seemed to hang)."""
    length, height = bed_length_mm(cfg), bed_height_mm(cfg)
    area = length * height * 0.8  # (as pour_and_settle counts them)
    for m in materials:
        lacks = [f for f in ("size_mm", "density_kg_m3") if getattr(m, f) is None]
        if lacks:  # (the truth of a simulated material is known: it is made with it)
            raise GmvhError(catalog, f"materials.{m.name} has no {' or '.join(lacks)}: a "
                            "material of recordings only, which cannot be simulated; give "
                            "the value")  # fmt: skip
        disk = math.pi * grain_radius_mm(m, cfg) ** 2  # (0.0 for 1e-300 mm: ZeroDivisionError)
        n = area / disk if disk > 0 else math.inf
        if n > MAX_GRAINS:
            many = f"about {n:,.0f}" if math.isfinite(n) else "more than can be counted"
            raise GmvhError(
                catalog, f"materials.{m.name}: grains of sim_radius_mm {m.sim_radius_mm:g} "
                f"fill this preset's bed ({length:.0f} x {height:.0f} mm for {cfg.frames} frames "
                f"at {cfg.depth_cm:g} cm) with {many} grains (at most {MAX_GRAINS:,} are "
                "taken: the 2-D simulation slows with their count); give fewer --frames or a "
                "smaller --depth-cm where those made the bed long or deep, else a larger "
                "sim_radius_mm, as the shipped catalog coarse-grains fine grains to 1.4-1.7 mm "
                "(size_mm stays the true size that is scored)",
            )  # fmt: skip


def too_large_for_view(materials: Iterable[Material], cfg: SimConfig) -> list[str]:
    """A line for each material whose grains (2 x sim_radius_mm) are wider than the ROI's
    shorter side: its tracking grid would sit on one or two grains."""
    _, _, w, h = default_roi(cfg)
    side_mm = min(w, h) / cfg.px_per_mm
    return [
        f"{m.name}: grains of {2 * m.sim_radius_mm:g} mm (2 x sim_radius_mm) are wider than "
        f"the ROI's {side_mm:g} mm side in this preset: the tracking grid sits on one grain "
        "or two, and gmvh track's quality check will fail its clips"
        for m in materials
        if 2 * m.sim_radius_mm > side_mm
    ]


def wider_than_the_bed_below(materials: Iterable[Material], cfg: SimConfig) -> list[str]:
    """A line for each material whose grains (2 x sim_radius_mm, or the preset's floor) are
    as wide as the bed below the probe tip (`below_tip_mm`): they wedge between the tip and
    the floor (a radius-8 grain in the tiny preset's 10 mm: force spikes of 100-184 N against
    a mean of 0.1-10 N)."""
    out = []
    for m in materials:
        width = 2 * max(m.sim_radius_mm, cfg.min_radius_mm)
        if width >= cfg.below_tip_mm:
            out.append(f"{m.name}: grains of {width:g} mm are at least as wide as the "
                       f"{cfg.below_tip_mm:g} mm of bed below the probe tip in this preset: "
                       "they wedge under the tip, and its force spikes (a deeper preset: demo "
                       "or gm15)")  # fmt: skip
    return out


def narrowed_spread(materials: Iterable[Material]) -> list[str]:
    """A line for each material whose size_rel_std the simulator cannot give: radii are
    clipped to 0.55-1.6x the mean (RADIUS_RANGE), which narrows a spread over about 0.33 by
    more than 10% (0.5 gives 0.36)."""
    from gmvh_core.sim.bed import RADIUS_RANGE, simulated_spread

    out = []
    for m in materials:
        got = simulated_spread(m.size_rel_std)
        if got < 0.9 * m.size_rel_std:
            out.append(f"{m.name}: size_rel_std {m.size_rel_std:g} is simulated as {got:.2f} "
                       f"(grain radii are kept within {RADIUS_RANGE[0]:g}-{RADIUS_RANGE[1]:g} "
                       "times the mean)")  # fmt: skip
    return out


def floored_by_preset(materials: Iterable[Material], cfg: SimConfig) -> str | None:
    """A line naming the materials whose sim_radius_mm is under the preset's smallest grain
    radius (`min_radius_mm`, the tiny preset's 3 mm), where they are of more than one size:
    they are simulated at that radius, so the preset does not tell them apart by size (a
    0.01 mm and a 3 mm material gave the same clips to the last digit, and their meta.json
    records the radius asked for)."""
    floored = [m for m in materials if m.sim_radius_mm < cfg.min_radius_mm]
    if len({m.sim_radius_mm for m in floored}) < 2:  # (one of them, or grains of one size
        return None  # anyway, as a pair that differs in density only: nothing lost here)
    small = sorted(m.name for m in floored)
    names = ", ".join(small[:8]) + (f" and {len(small) - 8} more" if len(small) > 8 else "")
    return (f"grains of sim_radius_mm under this preset's smallest, {cfg.min_radius_mm:g} mm "
            f"(min_radius_mm), are simulated at {cfg.min_radius_mm:g} mm: {names}; their "
            "sizes are not told apart here (the demo and gm15 presets have no floor)")  # fmt: skip


def sensor_force(drag: DragResult, cfg: SimConfig, rng: np.random.Generator) -> Force:
    """The drag force as an F/T sensor records it: binned, with noise and an offset."""
    n = int(np.floor(cfg.duration_s * cfg.force_hz))
    t = (np.arange(n) + 0.5) / cfg.force_hz
    f = -drag.force_n(t, 1.0 / cfg.force_hz)  # the probe pushes the grains
    mag = np.hypot(f[:, 0], f[:, 1])[:, None]
    noise = rng.standard_normal((n, 2)) * (cfg.force_noise_n + cfg.force_rel_noise * mag)
    f = f + noise + rng.normal(0, cfg.force_offset_n, 2)
    return Force(t_s=t, fx_n=f[:, 0], fy_n=f[:, 1])


UNSTABLE_SPEED = 10.0  # a grain faster than this many drag travels per frame was flung
UNSTABLE_SHARE = 0.1  # ... and a clip where this share of grains was is a numerical blow-up
SPILL_SHARE = 0.01  # a clip where this share of grains climbed over the probe's top spilled


def flung_share(grain_xy: np.ndarray, max_step_mm: float) -> float:
    """Share of grains (world centres [F, G, 2], mm) that ever move over `max_step_mm` in one
    frame."""
    if grain_xy.shape[0] < 2 or grain_xy.shape[1] == 0:
        return 0.0
    step = np.linalg.norm(np.diff(grain_xy, axis=0), axis=-1).max(axis=0)
    return float((step > max_step_mm).mean())


def over_the_probe(drag: DragResult, max_step_mm: float) -> float:
    """Share of grains whose centre climbed over the probe plate's top, never rising over
    `max_step_mm` in one frame: a heap pushed ahead of a long drag that spilled behind the
    probe (grains flung over it by a blow-up rise faster)."""
    y = drag.grain_xy[..., 1]
    if y.shape[0] < 2 or y.shape[1] == 0:
        return 0.0
    climbed = (y.max(axis=0) > drag.probe_top_y) & (np.diff(y, axis=0).max(axis=0) <= max_step_mm)
    return float(climbed.mean())


def check_stable(drag: DragResult, cfg: SimConfig, where: Path) -> None:
    """GmvhError when the drag blew up (strong bonds or large steps can fling grains out of the
    bed; measured: beach_near at 40 kPa flings half of them, the shipped materials under 1%) or
    when the heap it pushed ahead spilled over the probe (a tiny-preset drag of 1,000 frames: 14%
    of its grains; the presets' own frames: none)."""
    travel = cfg.speed_mps * 1000.0 / cfg.fps
    over = over_the_probe(drag, UNSTABLE_SPEED * travel)
    if over > SPILL_SHARE:
        raise GmvhError(
            where,
            f"the heap the probe pushed ahead spilled over it: {over:.0%} of the grains climbed "
            f"over its top, {drag.probe_top_y - drag.surface_y:.0f} mm above the bed's surface "
            "(a 2-D drag's heap grows with its length, where a real probe's sides shed grains); "
            "give fewer --frames or a smaller --depth-cm; no clip written",
        )
    share = flung_share(drag.grain_xy, UNSTABLE_SPEED * travel)
    if share > UNSTABLE_SHARE:
        why = ("lower the material's cohesion or adhesion, or make its grains rounder; "
               "strong bonds and slender polygons need a smaller time step than the preset's "
               "dt")  # fmt: skip
        left = left_the_box(drag.grain_xy[-1], bed_length_mm(cfg))
        if left >= share / 4:  # (a heap jammed against the bed's end pressed grains out)
            why = (f"{left:.0%} of the grains ended outside the bed's box, pressed through its "
                   "walls: a heap jammed against the bed's end? give fewer --frames or a "
                   f"smaller --depth-cm; else {why}")  # fmt: skip
        raise GmvhError(
            where,
            f"the simulation blew up: {share:.0%} of the grains moved over "
            f"{UNSTABLE_SPEED:g}x the probe's travel in one frame ({why}); no clip written",
        )


def left_the_box(final_xy: np.ndarray, length_mm: float) -> float:
    """Share of grains (final world centres [G, 2], mm) below the bed's floor or beyond its
    end walls (x 0..length_mm): grains a jam or a blow-up pressed through a wall."""
    if final_xy.shape[0] == 0:
        return 0.0
    x, y = final_xy[:, 0], final_xy[:, 1]
    return float(((y < 0) | (x < 0) | (x > length_mm)).mean())


def clip_material(material: Material, config: SimConfig, seed: int) -> Material:
    """The material as this clip's drag has it: its friction times a per-clip factor when
    `config.friction_jitter` > 0 (from its own seed, so the clip's other draws are as without)."""
    if config.friction_jitter <= 0:
        return material
    j = config.friction_jitter
    factor = np.random.default_rng(derive_seed(seed, "friction")).uniform(1 - j, 1 + j)
    return replace(material, friction=float(material.friction * factor))


def simulate_clip(
    material: Material,
    config: SimConfig,
    seed: int,
    clip_id: str,
    out_root: str | Path,
    bed_seed: int | None = None,
) -> Path:
    """Simulate one drag of `material` and write it as `out_root/<material>/<clip_id>/`."""
    config.validate()
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    bed_seed = derive_seed(seed, "bed") if bed_seed is None else bed_seed
    bed = settled_bed(material, config, bed_seed)
    t_bed = time.perf_counter() - t0
    start_x = config.bed_behind_mm + rng.uniform(0, config.start_jitter_mm)
    dragged = clip_material(material, config, seed)
    drag = run_drag(bed, dragged, config, start_x)
    check_stable(drag, config, Path(out_root) / material.name / clip_id)
    cam = make_camera(drag, config)
    truth = make_truth(drag, bed, cam, config)
    look = make_look(material, truth, config, rng)
    force = sensor_force(drag, config, rng)
    meta = _meta(material, config, seed, clip_id, bed, drag, truth)
    meta.extra["bed"] = str(bed_seed)  # clips of one settled bed share it (learn/data.bed_of)
    if dragged is not material:
        meta.extra["friction"] = dragged.friction  # this clip's (SimConfig.friction_jitter)
    if bed.pour_friction is not None:
        meta.extra["pour_friction"] = bed.pour_friction  # its bed's (SimConfig.packing_jitter)
    t1 = time.perf_counter()
    clip = write_clip(out_root, meta, iter_video(look, truth, config), force, truth, crf=config.crf)
    meta.extra["timings_s"] = {
        "bed": round(t_bed, 3),
        "settle_of_this_bed": round(bed.settle_wall_s, 3),
        **{k: round(v, 3) for k, v in drag.timings.items()},
        "render_encode": round(time.perf_counter() - t1, 3),
    }
    from gmvh_core.io import atomic_write_json

    atomic_write_json(clip.path / "meta.json", meta.to_json())
    return clip.path


def _meta(
    material: Material,
    cfg: SimConfig,
    seed: int,
    clip_id: str,
    bed: Any,
    drag: DragResult,
    truth: dict[str, np.ndarray],
) -> ClipMeta:
    return ClipMeta(
        clip_id=clip_id,
        material=material.name,
        source="synthetic",
        fps=cfg.fps,
        width=cfg.width,
        height=cfg.height,
        n_frames=cfg.frames,
        phase_start_s=cfg.ramp_s,
        phase_end_s=(cfg.frames - 1) / cfg.fps,
        video_start_s=0.0,
        depth_m=cfg.depth_mm / 1000.0,
        speed_mps=cfg.speed_mps,
        sim_speed_mps=cfg.sim_speed_mps,
        seed=int(seed),
        entry_edge="right",
        roi_px=default_roi(cfg),
        px_per_m=cfg.px_per_mm * 1000.0,
        material_params=material.to_dict(),
        extra={
            "n_grains": int(len(bed.radius)),
            "n_grains_truth": int(truth["grain_xy"].shape[1]),
            "bonds_start": drag.bonds_start,
            "bonds_end": drag.bonds_end,
            "bonds_reformed": drag.bonds_reformed,
            "render_version": RENDER_VERSION,
            "force_convention": FORCE_CONVENTION,
            "sim_config": cfg.to_dict(),
            "provenance": code_provenance(),
        },
    )


@dataclass(frozen=True)
class ClipTask:
    """One clip to simulate (picklable: goes to a worker process or a Ray task)."""

    material: Material  # what to simulate
    config: SimConfig  # how
    seed: int  # per-clip seed
    bed_seed: int  # seed of the settled bed (shared by several clips)
    clip_id: str  # folder name
    out_root: str  # data set folder


def run_task(task: ClipTask) -> str:
    """Simulate one task's clip (skipping it if it is already complete)."""
    if clip_exists(task.out_root, task.material.name, task.clip_id):
        return str(Path(task.out_root) / task.material.name / task.clip_id)
    path = simulate_clip(
        task.material, task.config, task.seed, task.clip_id, task.out_root, bed_seed=task.bed_seed
    )
    return str(path)


class DiskWatch:
    """Warns once, as clips finish, when the clips still to simulate would need more disk than
    is free, at the mean size of the clips written so far (a long simulate ran for hours and
    then stopped at a full disk; its finished clips are kept either way)."""

    def __init__(self, out: str | Path, todo: int) -> None:
        self.out, self.left, self.sizes, self.warned = Path(out), todo, list[int](), False

    def __call__(self, task: ClipTask, path: str) -> None:
        import shutil

        self.left -= 1
        try:  # (a word of advice: never what stops a run)
            self.sizes.append(sum(f.stat().st_size for f in Path(path).iterdir() if f.is_file()))
            free = shutil.disk_usage(self.out).free
        except OSError:
            return
        if self.warned or self.left <= 0:
            return
        need = self.left * sum(self.sizes) / len(self.sizes)
        if need > free:
            self.warned = True
            each = sum(self.sizes) / len(self.sizes)
            log.warning("%s: the %d clips still to simulate need about %s at the size of the "
                        "%d written (%s each), and %s are free: it will stop at a full disk "
                        "(the clips finished by then are kept)", self.out, self.left,
                        _megabytes(need), len(self.sizes), _megabytes(each),
                        _megabytes(free))  # fmt: skip


def _megabytes(n: float) -> str:
    return f"{n / 1e6:,.1f} MB"


def plan_dataset(
    out: str | Path,
    catalog: Catalog,
    materials: list[str] | None,
    clips_per_material: int,
    seed: int,
    config: SimConfig,
) -> list[ClipTask]:
    """Every clip of the data set, in order; seeds derive from (seed, material, index)."""
    names = list(dict.fromkeys(materials or catalog.names()))  # a name given twice: once
    return [
        _task(catalog[name], config, seed, i, out)
        for name in names
        for i in range(clips_per_material)
    ]


def _task(mat: Material, config: SimConfig, seed: int, i: int, out: str | Path) -> ClipTask:
    """Clip `i` of material `mat`: its seeds derive from (seed, material, index)."""
    return ClipTask(
        material=mat,
        config=config,
        seed=derive_seed(seed, mat.name, i),
        bed_seed=derive_seed(seed, mat.name, "bed", i % max(config.beds_per_material, 1)),
        clip_id=f"c{i:03d}",
        out_root=str(out),
    )


def _as_json(d: dict[str, Any]) -> dict[str, Any]:
    """`d` as meta.json stores it (tuples become lists)."""
    out: dict[str, Any] = json.loads(json.dumps(d))
    return out


def check_finished(task: ClipTask) -> None:
    """A clip that is already there must come from this task's material, settings and seed:
    a resumed run never mixes clips of other settings into a data set."""
    path = Path(task.out_root) / task.material.name / task.clip_id / META_NAME
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise GmvhError(path, "not a clip's meta.json (not a JSON object)")
    extra: dict[str, Any] = meta["extra"] if isinstance(meta.get("extra"), dict) else {}
    got_cfg, want_cfg = extra.get("sim_config") or {}, _as_json(task.config.to_dict())
    got_mat, want_mat = meta.get("material_params") or {}, _as_json(task.material.to_dict())
    # a field newer than the clip counts as its default (what the clip was made with)
    cfg_default = _as_json(SimConfig().to_dict())
    mat_default = {f.name: f.default for f in fields(Material) if f.default is not MISSING}
    diffs = [f"{k} {_shown(got_cfg.get(k, cfg_default.get(k)))}, asked {_shown(want_cfg[k])}"
             for k in sorted(want_cfg)
             if got_cfg.get(k, cfg_default.get(k)) != want_cfg[k]]  # fmt: skip
    diffs += [
        f"material {k} {_shown(got_mat.get(k, mat_default.get(k)))}, asked {_shown(want_mat[k])}"
        for k in sorted(want_mat)  # (a label or note edited is no other simulation)
        if k not in UNSIMULATED_KEYS and got_mat.get(k, mat_default.get(k)) != want_mat[k]
    ]
    if meta.get("seed") != task.seed:
        diffs.append("seed")
    rendered = extra.get("render_version", 1)  # clips before the field: the first renderer
    if rendered != RENDER_VERSION:
        diffs.append(f"renderer version {rendered}, this gmvh draws {RENDER_VERSION}")
    if diffs:
        shown = ", ".join(diffs[:4]) + (", ..." if len(diffs) > 4 else "")
        raise GmvhError(
            path,
            f"this clip was simulated with other settings ({shown}); simulate into a new "
            "--out (or delete the old clips) rather than mix them",
        )
    _check_whole(path.parent)


def _shown(value: Any) -> str:
    """A setting as the resume refusal shows it: a number as %g, the rest as JSON (cut)."""
    if isinstance(value, float):
        return f"{value:g}"
    text = json.dumps(value) if not isinstance(value, str) else value
    return text if len(text) <= 40 else text[:37] + "..."


def _check_whole(folder: Path) -> None:
    """A finished clip's files still load (a video or force.csv deleted, cut or edited since
    would otherwise count as done): else a GmvhError naming the file and the way out."""
    try:
        clip = load_clip(folder, check_video=True)
        if clip.meta.has_force:
            clip.load_force()
    except GmvhError as exc:
        why = f"{exc.problem}: this clip was changed since it was simulated"
        raise GmvhError(exc.where, f"{why}; delete its folder to simulate it again") from None


def _first_clips(out: Path) -> dict[str, Path]:
    """Each material's first simulated clip (its meta.json) already in the data set `out`."""
    first: dict[str, Path] = {}
    for meta in sorted(out.glob(f"*/c[0-9][0-9][0-9]/{META_NAME}")):
        first.setdefault(meta.parent.parent.name, meta)
    return first


def _check_catalog_of(out: Path, planned: list[Material], held: dict[str, Path]) -> list[str]:
    """A data set has one catalog.toml: a resumed run's materials with clips already (`held`)
    must be in it, unchanged (another --catalog would leave clips that the data set's catalog
    does not describe). A planned material with no clip yet may take the given catalog's
    table (a material that blew up, its values lowered: the advice was a new --out, losing
    the other clips): the names of those whose table the data set's file lacks or holds
    otherwise."""
    path = out / CATALOG_NAME
    if not path.is_file():
        return []
    have, anew = load_catalog(path), []
    for mat in {m.name: m for m in planned}.values():
        old = have.materials.get(mat.name)
        diffs = [] if old is None else [
            f"material {f.name}" for f in fields(Material) if f.name not in UNSIMULATED_KEYS
            and getattr(old, f.name) != getattr(mat, f.name)]  # fmt: skip
        if mat.name not in held:
            if old is None or diffs:
                anew.append(mat.name)
        elif old is None:
            raise GmvhError(
                path, f"has no material {mat.name!r}: this data set was made from another "
                "catalog; simulate into a new --out, or add its table to this file (its other "
                "materials unchanged) and give it as --catalog",
            )  # fmt: skip
        elif diffs:
            raise GmvhError(
                path, f"{mat.name!r} differs from the catalog given to this run "
                f"({', '.join(diffs)}); simulate into a new --out",
            )  # fmt: skip
    return anew


def _take_catalog(out: Path, cat: Catalog, anew: list[str]) -> None:
    """DATA/catalog.toml becomes the given catalog where materials without clips took its
    tables (every material with clips was checked to be the same in both)."""
    if not anew or cat.path is None or Path(cat.path).resolve() == (out / CATALOG_NAME).resolve():
        return
    atomic_write_text(out / CATALOG_NAME, cat.text)
    log.warning("%s: now %s (%s, with no clip yet, take its tables; the materials with clips "
                "are the same in both)", out / CATALOG_NAME, cat.path, ", ".join(anew))  # fmt: skip


def _check_clips_in_catalog(out: Path, cat: Catalog, held: dict[str, Path]) -> None:
    """Every clip already in the data set (`held`: each material's first) must be of a
    material of the catalog this run uses: with DATA/catalog.toml deleted, or a material's
    table taken out, a clip of it escaped the same-settings-and-seed check (_other_clips), so
    a demo clip of seed 9 went in beside tiny ones of seed 0, and the catalog written lacked
    the data set's own materials (QA sweep)."""
    for name, meta in held.items():
        if name not in cat.materials:
            fix = ("put DATA/catalog.toml back" if not (out / CATALOG_NAME).is_file()
                   else "add its table to the catalog")  # fmt: skip
            raise GmvhError(meta, f"a clip of material {name!r}, which the catalog {cat.path} "
                            f"lacks: more clips with it would mix clips its catalog does not "
                            f"describe; give the catalog the data set was made with as "
                            f"--catalog ({fix}), or simulate into a new --out")  # fmt: skip


def _other_clips(
    out: Path, cat: Catalog, planned: list[ClipTask], seed: int, cfg: SimConfig
) -> list[ClipTask]:
    """The data set's simulated clips that this run does not plan (other materials, higher
    indices), as the tasks this run's settings would have made them with: checking them
    refuses a resumed run with other settings (a mix of clips made two ways)."""
    mine = {(t.material.name, t.clip_id) for t in planned}
    found = [(m.parent.parent.name, m.parent.name)
             for m in sorted(out.glob(f"*/c[0-9][0-9][0-9]/{META_NAME}"))]  # fmt: skip
    # (a material the catalog lacks is refused before: _check_clips_in_catalog)
    return [_task(cat[name], cfg, seed, int(cid[1:]), out) for name, cid in found
            if (name, cid) not in mine and name in cat.materials]  # fmt: skip


def _check_no_recordings(out: Path) -> None:
    """Simulated clips never go into a data set of real recordings (or ingested videos)."""
    path = first_clip_whose_source(out, lambda source: source == "real")
    if path is not None:
        raise GmvhError(
            path, "a real recording: simulate into another --out, not into a data set "
            "of recordings (a mix of simulated and real clips)",
        )  # fmt: skip


def simulate_dataset(
    out: str | Path,
    catalog: Catalog | str | Path | None = None,
    materials: list[str] | None = None,
    clips_per_material: int = 1,
    seed: int = 0,
    config: SimConfig | None = None,
    workers: int = 1,
    executor: str = "process",
) -> list[Path]:
    """Simulate `clips_per_material` clips of each material into `out`; skip finished clips.
    One command at a time writes a data set (io.writing)."""
    with writing(out, "gmvh simulate"):
        return _simulate_dataset(
            out, catalog, materials, clips_per_material, seed, config, workers, executor
        )


def _simulate_dataset(
    out: str | Path,
    catalog: Catalog | str | Path | None,
    materials: list[str] | None,
    clips_per_material: int,
    seed: int,
    config: SimConfig | None,
    workers: int,
    executor: str,
) -> list[Path]:
    cat = catalog if isinstance(catalog, Catalog) else load_catalog(catalog)
    cfg = config or SimConfig()
    cfg.validate()
    if clips_per_material < 1:
        raise GmvhError(None, "clips per material must be >= 1")
    check_out_folder(out, DATASET_NAME)
    _check_no_recordings(Path(out))
    tasks = plan_dataset(out, cat, materials, clips_per_material, seed, cfg)
    held = _first_clips(Path(out))
    anew = _check_catalog_of(Path(out), [t.material for t in tasks], held)
    _check_clips_in_catalog(Path(out), cat, held)
    its_materials = {t.material.name: t.material for t in tasks}.values()
    check_grain_counts(its_materials, cfg, cat.path)
    for line in [*too_large_for_view(its_materials, cfg),
                 *wider_than_the_bed_below(its_materials, cfg),
                 *narrowed_spread(its_materials)]:  # fmt: skip
        log.warning("%s", line)
    if floor := floored_by_preset(its_materials, cfg):
        log.warning("%s", floor)
    for line in cat.class_contradictions():  # (the classes rank axis pairs, the values calibrate)
        log.warning("%s: %s", cat.path, line)
    with removed_if_unfinished(out, lambda d: bool(clip_meta_paths(d))):  # no clip done
        # (held: none of another command's; depth 3: a finished clip's meta.json is written
        # again with its timings, and a kill then leaves `.meta.json.x.tmp` in its folder)
        if left := remove_leftovers(out, depth=3):
            log.info("%s: removed %d temporary folder(s) of a simulate that was killed", out, left)
        init_dataset(out, cat.text)
        done = [clip_exists(t.out_root, t.material.name, t.clip_id) for t in tasks]
        for t in (t for t, d in zip(tasks, done, strict=True) if d):
            check_finished(t)
        for t in _other_clips(Path(out), cat, tasks, seed, cfg):  # not in this run's plan
            check_finished(t)
        _take_catalog(Path(out), cat, anew)
        todo = [t for t, d in zip(tasks, done, strict=True) if not d]
        log.info(
            "%d clips planned, %d already there, %d to simulate",
            len(tasks),
            len(tasks) - len(todo),
            len(todo),
        )
        marker = Path(out) / UNFINISHED_NAME  # (removed once every planned clip is there)
        earlier, _ = unfinished_mark(out)  # an earlier simulate's plan, if it did not finish
        planned = earlier | {f"{t.material.name}/{t.clip_id}" for t in tasks}
        _mark_unfinished(marker, planned, out)
        try:
            map_tasks(run_task, todo, workers=workers, executor=executor, desc="simulate",
                      on_result=DiskWatch(out, len(todo)))  # fmt: skip
        except BaseException:  # (a Ctrl-C's mark names the clips still to go, not the plan;
            with contextlib.suppress(Exception):  # its failure, a full disk, is not the error)
                _mark_unfinished(marker, planned, out)
            raise
        _mark_unfinished(marker, planned, out)
        record_run(out, {
            "made": "simulate", "seed": seed, "clips_per_material": clips_per_material,
            "materials": sorted({t.material.name for t in tasks}), "simulated": len(todo),
            **provenance(),
        })  # fmt: skip
    return [Path(t.out_root) / t.material.name / t.clip_id for t in tasks]


def _mark_unfinished(marker: Path, planned: set[str], out: str | Path) -> None:
    """Mark the planned clips still to go, or remove the mark when none are (a later simulate
    of fewer materials leaves an earlier one's unfinished clips marked)."""
    pending = {c for c in planned if not clip_exists(out, *c.split("/"))}
    if not pending:
        marker.unlink(missing_ok=True)
        return
    mark = {"planned": len(planned), "to_simulate": len(pending), "clips": sorted(pending)}
    atomic_write_json(marker, {**mark, "planned_clips": sorted(planned)})
