"""`gmvh bench track`: seconds per 300-frame clip, ratio to plain decoding, accuracy vs truth.

Clips come from the simulator (`gmvh_core.sim`, its default 300-frame preset) when it is
installed, else from the tracking test generator (textured disks, 640 x 480, 300 frames), and
the source is recorded. Decoding is timed on the same video in the same run, over the frames
that tracking decodes (from the first frame to the last tracked one: `core.iter_steps`), with
`iter_frames` as RGB (plain decoding) and as gray, after one untimed decode of the whole video
(so that neither pays for a cold file cache). The first clip is tracked once, untimed, before
the clips are measured: what that first tracking costs over the same clip's next one (loading the
compiled re-alignment, or compiling it on a fresh checkout, and starting OpenCV) is paid once per
tracking process, not per clip, and is reported on its own as `startup_s`.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gmvh_core.args import int_at_least
from gmvh_core.args import seed as seed_arg
from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.recording import Clip, load_dataset
from gmvh_core.tracking.config import PRESETS, preset
from gmvh_core.tracking.core import track_clip, truth_like
from gmvh_core.tracking.dataset import format_table, legend, summarize
from gmvh_core.tracking.quality import diagnose
from gmvh_core.tracking.synthetic import SynthConfig, write_synthetic_clip
from gmvh_core.video import iter_frames

log = logging.getLogger(__name__)
SIM_MATERIALS = "millet,coffee_bean,large_macaroni,glass_beads,crushed_peanut"
FALLBACK = SynthConfig(
    width=640, height=480, n_frames=300, phase=(60, 240), radius_px=14, drift_px=2.0,
    wobble_px=1.0, spin_rad=0.01, crf=23,
)  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default=None, help="use the clips of this data set (else simulate)")
    p.add_argument("--materials", help=f"materials to simulate (default: {SIM_MATERIALS})")
    p.add_argument("--clips", type=int_at_least(1), help="clips per material (default: 2)")
    p.add_argument("--sim-preset", help="simulator preset (default: gm15, 300 frames)")
    p.add_argument(
        "--preset",
        default="default",
        choices=sorted(PRESETS),
        help=f"tracking preset, one of {', '.join(PRESETS)} (the one named 'default' unless given)",
    )
    p.add_argument("--seed", type=seed_arg, help="seed of the simulated clips (default: 0)")
    p.add_argument("--workers", type=int_at_least(1),
                   help="processes simulating clips (default: 2)")  # fmt: skip


def _simulate(root: Path, args: argparse.Namespace) -> str:
    """Write the bench clips under root; what made them."""
    try:
        from gmvh_core.sim import get_preset, simulate_dataset
    except ImportError:
        log.warning("no simulator (gmvh_core.sim): clips from the tracking generator")
        for i in tqdm(range(args.clips), desc="generate", unit="clip"):
            write_synthetic_clip(root, f"b{i:02d}", args.seed + i, FALLBACK)
        return "tracking generator: textured disks 640x480, 300 frames"
    simulate_dataset(
        root,
        materials=args.materials.split(","),
        clips_per_material=args.clips,
        seed=args.seed,
        config=get_preset(args.sim_preset),
        workers=args.workers,
    )
    return f"simulator preset {args.sim_preset}"


def _decode_s(clip: Clip, stop: int, gray: bool) -> tuple[float, float]:
    """Wall and CPU seconds (of all this process's threads) to decode frames 0 <= i < stop, as
    tracking does."""
    t, cpu = time.perf_counter(), time.process_time()
    n = sum(1 for _ in iter_frames(clip.video_path, 0, stop, gray=gray))
    assert n == stop, (n, stop)
    return time.perf_counter() - t, time.process_time() - cpu


def _measure(clip: Clip, args: argparse.Namespace) -> dict[str, Any]:
    config = preset(args.preset)
    sum(1 for _ in iter_frames(clip.video_path, gray=True))  # warm the file cache, untimed
    t, cpu = time.perf_counter(), time.process_time()
    result = track_clip(clip, config)
    track, track_cpu = time.perf_counter() - t, time.process_time() - cpu
    stop = int(result.frame_index[-1]) + 1  # tracking decodes frames 0..the last tracked one
    decode, decode_cpu = _decode_s(clip, stop, gray=False)
    decode_gray, _ = _decode_s(clip, stop, gray=True)
    truth = truth_like(clip, result) if clip.truth_path.is_file() else None
    q = diagnose(result, truth)
    return {"material": clip.material, "clip": clip.clip_id, "cached": False, "quality": q,
            "decode_s": decode, "decode_gray_s": decode_gray, "track_s": track,
            "decode_cpu_s": decode_cpu, "track_cpu_s": track_cpu,
            "frames": clip.meta.n_frames, "frames_decoded": stop,
            "steps": int(result.shape[1]), "shape": list(result.shape)}  # fmt: skip


def _first_track_s(clip: Clip, args: argparse.Namespace) -> float:
    """Seconds of this process's first tracking (of clip, its file cache warm)."""
    sum(1 for _ in iter_frames(clip.video_path, gray=True))
    t = time.perf_counter()
    track_clip(clip, preset(args.preset))
    return time.perf_counter() - t


SIM_FLAGS = {"materials": SIM_MATERIALS, "clips": 2, "sim_preset": "gm15", "seed": 0,
             "workers": 2}  # (their defaults)  # fmt: skip


def section(args: argparse.Namespace) -> str:
    """The results section this run records: `track` for the README's setup (the default
    tracking preset on the default simulated clips), else named by what differs, so that a
    quick run of another preset or on a user's own clips does not replace those numbers."""
    parts = ["track"]
    if args.preset != "default":
        parts.append(args.preset)
    if args.data:
        parts.append("data")
    else:
        parts += [f"{k}_{getattr(args, k)}".replace(",", "+") for k in ("materials", "clips",
                  "sim_preset") if getattr(args, k, None) not in (None, SIM_FLAGS[k])]  # fmt: skip
    return "_".join(parts)


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, str]]:
    given = [k for k in SIM_FLAGS if getattr(args, k, None) is not None]
    if args.data and given:  # (they were ignored, and recorded in the result's command)
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise GmvhError(None, f"{flags} choose the clips the bench simulates: not with --data "
                        f"{args.data}, whose clips it benches")  # fmt: skip
    for key, default in SIM_FLAGS.items():
        if getattr(args, key, None) is None:
            setattr(args, key, default)
    with tempfile.TemporaryDirectory(prefix="gmvh-bench-track-") as tmp:
        if args.data:
            source, root = f"data set {args.data}", Path(args.data)
        else:
            root = Path(tmp) / "data"
            source = _simulate(root, args)
        dataset = load_dataset(root)
        clips = dataset.clips
        first = _first_track_s(clips[0], args)
        rows = [_measure(c, args) for c in tqdm(clips, desc="bench track", unit="clip")]
        free = _free_flowing(dataset)
    summary = summarize(rows)
    print(format_table(summary))
    print(legend())
    per300 = [r["track_s"] * 300 / r["frames_decoded"] for r in rows]
    ratio = [r["track_s"] / r["decode_s"] for r in rows]
    numbers: dict[str, Any] = {
        "clips": len(rows),
        "source": source,
        "shape": "x".join(str(v) for v in rows[0]["shape"]),
        "frames_per_clip": float(np.mean([r["frames"] for r in rows])),
        "frames_decoded_per_clip": float(np.mean([r["frames_decoded"] for r in rows])),
        "track_s_per_300_frames": float(np.mean(per300)),
        "decode_s_per_300_frames": float(
            np.mean([r["decode_s"] * 300 / r["frames_decoded"] for r in rows])
        ),
        "ratio_to_decode": float(np.mean(ratio)),
        "ratio_to_gray_decode": float(np.mean([r["track_s"] / r["decode_gray_s"] for r in rows])),
        # the same in CPU seconds: tracking decodes in a thread beside its own work, so its
        # wall time overlaps the decoding, its CPU time does not
        "cpu_ratio_to_decode": float(np.mean([r["track_cpu_s"] / r["decode_cpu_s"] for r in rows])),
        "startup_s": first - rows[0]["track_s"],  # once per tracking process, not in the above
        "accuracy": summary["materials"],
    }
    goals = {"ratio_to_decode": "<= 3"}
    for mat, e in summary["materials"].items():
        for key in ("median_error_px", "within_4px", "failed"):
            if e.get(key) is not None:
                numbers[f"{mat}.{key}"] = e[key]
        if "median_error_px" in e and mat in free:
            goals[f"{mat}.median_error_px"] = "<= 1 (textured free-flowing)"
    return numbers, goals


def _free_flowing(dataset: Any) -> set[str]:
    """Materials the accuracy goal is for: without cohesion or an oil film (catalog), or every
    material of a data set without a catalog (the test generator's disks)."""
    try:
        catalog = load_catalog(dataset.catalog_path)
    except GmvhError:
        return set(dataset.materials)
    return {m for m in dataset.materials if m not in catalog
            or (catalog[m].cohesion == 0 and catalog[m].oil_film == 0)}  # fmt: skip
