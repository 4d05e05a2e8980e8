"""`gmvh estimate`: relative size and density of one video, with uncertainty and OOD flag.

The video may be a clip folder, a clip's `video.mp4`, or any raw video (ingested into a
temporary clip first: no force unless `--force`, entry edge, ROI and depth from flags). It is
tracked with the tracking config of the run's training tracks, featurized, encoded, and read
through `RUN/calibration.json` (made by `gmvh embed`; made here if missing).
"""

from __future__ import annotations

import logging
import math
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.analysis.bootstrap import PropertyEstimate, estimate_latent
from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration, CalibrationConfig
from gmvh_core.errors import GmvhError
from gmvh_core.recording import META_NAME, Clip, load_clip, parse_force_csv
from gmvh_core.tracking.result import TrackResult, tracks_path

log = logging.getLogger(__name__)


@dataclass
class EstimateConfig:
    """One `gmvh estimate` call."""

    video: Path  # clip folder, a clip's video.mp4, or a raw video file
    force: Path | None = None  # force CSV (t_s,fx_n,fy_n) for density from force
    roi: list[int] | None = None  # tracking ROI X,Y,W,H (source pixels of a raw video)
    entry_edge: str = "bottom"  # raw video: where new grains enter the view
    depth_m: float | None = None  # probe depth (m) when the clip does not say
    n_bootstrap: int = 200  # bootstrap draws
    seed: int = 0  # seed of the bootstrap


def load_calibration(run_dir: Path) -> Calibration:
    """RUN/calibration.json, made (by embedding the run's own split) when missing."""
    path = run_dir / CALIBRATION_NAME
    if path.is_file():
        return Calibration.load(path)
    from gmvh_core.analysis.embed import own_embedding

    log.info("%s missing: embedding the run's clips to calibrate", path)
    *_, cal = own_embedding(run_dir, None, CalibrationConfig())
    cal.save(path)
    return cal


def _ingest(cfg: EstimateConfig, run_cfg: Any, tmp: Path) -> Clip:
    from gmvh_core.catalog import load_catalog
    from gmvh_core.ingest.core import IngestConfig, ingest

    cat_path = Path(run_cfg.data) / "catalog.toml"
    catalog = load_catalog(cat_path if cat_path.is_file() else None)
    placeholder = catalog.names()[0]  # the clip's label is unknown; ingest needs a name
    icfg = IngestConfig(
        video=cfg.video, material=placeholder, out=tmp / "data", force=cfg.force,
        clip_id="query", catalog=catalog.path, entry_edge=cfg.entry_edge, roi=cfg.roi,
        depth_m=cfg.depth_m,
    )  # fmt: skip
    return ingest(icfg)


def resolve_clip(cfg: EstimateConfig, run_cfg: Any, tmp: Path) -> tuple[Clip, bool]:
    """The clip to estimate, and whether it was ingested from a raw video."""
    v = Path(cfg.video)
    if v.is_dir():
        return load_clip(v), False
    if not v.is_file():
        raise GmvhError(v, "video not found")
    if (v.parent / META_NAME).is_file():
        return load_clip(v.parent), False
    return _ingest(cfg, run_cfg, tmp), True


def track_config_of(run_cfg: Any, split_keys: list[str]) -> Any:
    """The tracking config of the run's training tracks (so the input shape matches)."""
    from gmvh_core.tracking.config import TrackConfig

    for key in split_keys:
        mat, cid = key.split("/", 1)
        path = tracks_path(run_cfg.tracks, mat, cid)
        if path.is_file():
            return TrackConfig.from_json(TrackResult.load(path).config)
    raise GmvhError(run_cfg.tracks, "no training tracks to take the tracking config from")


def clip_tracks(clip: Clip, run: Any, ingested: bool, roi: list[int] | None) -> TrackResult:
    """Stored tracks of a run's own clip, else track it with the run's tracking config."""
    from gmvh_core.tracking.core import track_clip

    stored = tracks_path(run.cfg.tracks, clip.material, clip.clip_id)
    own = Path(run.cfg.data).resolve() == clip.path.parent.parent.resolve()
    if own and not ingested and roi is None and stored.is_file():
        return TrackResult.load(stored)
    tcfg = track_config_of(run.cfg, run.split.train)
    log.info("tracking %s (%s backend)", clip.path, tcfg.backend)
    use_roi = None if ingested or roi is None else (roi[0], roi[1], roi[2], roi[3])
    return track_clip(clip, tcfg, use_roi)


def clip_force(clip: Clip, cfg: EstimateConfig, ingested: bool) -> tuple[float, float] | None:
    """(mean phase force N, depth m) for the force path, or None without --force."""
    if cfg.force is None:
        return None
    depth = cfg.depth_m or clip.meta.depth_m
    if not depth:
        raise GmvhError(clip.path, "density from force needs the probe depth (--depth-m)")
    if ingested:
        return float(clip.phase_force().mean()), float(depth)
    try:
        text = Path(cfg.force).read_text(encoding="utf-8")
    except OSError as exc:
        raise GmvhError(cfg.force, f"unreadable force file ({exc.strerror})") from None
    force = parse_force_csv(text, cfg.force)
    try:
        f = force.resample(clip.meta.phase_start_s, clip.meta.phase_end_s, 405)
    except GmvhError as exc:
        raise GmvhError(cfg.force, exc.problem) from None
    return float(f.mean()), float(depth)


def estimate(run_dir: str | Path, cfg: EstimateConfig) -> dict[str, Any]:
    """Track, featurize, encode and read one video; returns the JSON-ready report."""
    from gmvh_core.learn.run import load_run

    run_dir = Path(run_dir)
    run = load_run(run_dir)
    if run.cfg.model not in ("points",):
        raise GmvhError(
            run_dir, f"estimate needs a tracked-points run, not model {run.cfg.model!r}"
        )
    cal = load_calibration(run_dir)
    with tempfile.TemporaryDirectory(prefix="gmvh-estimate-") as tmp:
        clip, ingested = resolve_clip(cfg, run.cfg, Path(tmp))
        result = clip_tracks(clip, run, ingested, cfg.roi)
        x = run.featurize(result, clip.meta)[None]
        force = clip_force(clip, cfg, ingested)
    run.check_input(x, cfg.video)
    z = cal.normalize(run.encode(x)[0].astype(float))
    est = estimate_latent(cal, z, cfg.n_bootstrap, cfg.seed, force)
    rep = report(est, cal, z, clip, ingested, force)
    alive = float(x[0, -1].mean())  # the mask channel
    failed = alive < float(cal.config.get("min_alive", 0.1))
    rep.update(alive_fraction=alive, tracking_failed=failed, ood_latent=est.ood,
               ood=bool(est.ood or failed))  # fmt: skip
    return rep


def report(
    est: PropertyEstimate, cal: Calibration, z: np.ndarray, clip: Clip, ingested: bool,
    force: tuple[float, float] | None,
) -> dict[str, Any]:  # fmt: skip
    d = asdict(est)
    d.update(
        video=str(clip.path) if not ingested else "ingested raw video",
        clip=None if ingested else clip.key,
        latent=z.tolist(),
        force_mean_n=None if force is None else force[0],
        depth_m=None if force is None else force[1],
        calibration={"size": cal.size_kind, "density": cal.density_kind,
                     "seen_materials": sorted(set(cal.ref_materials))},
    )  # fmt: skip
    return d


def format_report(d: dict[str, Any]) -> str:
    """Human-readable summary of an estimate report."""
    lines = [f"video: {d['video']}"]
    for key, label in (("size", "size"), ("density_video", "density (video alone)"),
                       ("density_force", "density (force)")):  # fmt: skip
        iv = d.get(key)
        if iv is None:
            lines.append(f"{label}: not available")
            continue
        rel = "" if math.isnan(iv["relative"]) else f", relative {iv['relative']:.2f} of seen range"
        lines.append(
            f"{label}: {iv['value']:.3f} [{iv['lo']:.3f}, {iv['hi']:.3f}] {iv['unit']}{rel}"
        )
    for name, vals in d["extra"].items():
        lines.append(f"  {name}: {vals[0]:.4g} (90% {vals[1]:.4g}..{vals[2]:.4g})")
    near = ", ".join(f"{n} ({dist:.2f}, {kind})" for n, dist, kind in d["nearest"])
    lines.append(f"nearest materials: {near}")
    flag = "OUT OF DISTRIBUTION" if d["ood"] else "in distribution"
    lines.append(
        f"OOD: {flag} (distance {d['ood_distance']:.2f}, threshold {d['ood_threshold']:.2f})"
    )
    return "\n".join(lines)
