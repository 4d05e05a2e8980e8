"""`gmvh bench workbench`: logging speed, `.rrd` size against the MP4, GUI-to-Rerun latency.

The clip is a simulated 300-frame gm15 clip tracked with the default tracker (the paper's
2 x 155 x 49 x 12 grid) when the simulator is there (`--source sim`), else a self-made clip of
the same size (`--source demo`). The latency is measured in process: a viser dropdown is set,
the state changes, the latent map is re-logged and flushed to a real Rerun viewer over gRPC.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from gmvh_core.args import int_at_least

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", choices=("sim", "demo"), default="sim", help="clip to log")
    parser.add_argument(
        "--repeats", type=int_at_least(1), default=3, help="timed logging runs (median)"
    )
    parser.add_argument("--changes", type=int_at_least(1), default=20, help="GUI changes timed")
    parser.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="keep the files here (a new or empty folder, or an earlier --workdir)",
    )


def _sim_clip(data: Path, tracks: Path) -> str:
    """Simulate one gm15 clip into the demo data set and track it with the default config."""
    from gmvh_core.catalog import load_catalog
    from gmvh_core.recording import load_clip
    from gmvh_core.sim.clip import simulate_clip
    from gmvh_core.sim.config import get_preset
    from gmvh_core.tracking.config import TrackConfig
    from gmvh_core.tracking.core import track_clip
    from gmvh_core.tracking.result import tracks_path

    catalog = load_catalog()
    name = "coffee_bean" if "coffee_bean" in catalog.materials else sorted(catalog.materials)[0]
    t0 = time.perf_counter()
    clip = load_clip(simulate_clip(catalog.materials[name], get_preset("gm15"), 7, "bench", data))
    result = track_clip(clip, TrackConfig())
    result.save(tracks_path(tracks, clip.material, clip.clip_id))
    logger.info("simulated and tracked %s in %.1f s", clip.key, time.perf_counter() - t0)
    return clip.key


def _log_once(bench: Any, key: str, path: Path) -> float:
    """Seconds to log one clip (video, tracks, quality, force, latents) into a finished .rrd."""
    from workbench import log as L
    from workbench.viewer import RrdFile

    rrd = RrdFile(path, L.blueprint(), "gmvh_bench")  # (as `--save` and exports write)
    rec = rrd.start(recording_id=f"bench-{time.time_ns()}")
    t0 = time.perf_counter()
    bench.rec = rec
    L.log_clip(rec, bench.run.clip(key))
    bench.log_tracks(key)
    bench.log_latents()
    rrd.write()
    return time.perf_counter() - t0


def _latency(bench: Any, panel: Any, n: int) -> list[float]:
    """ms from setting a viser handle to the re-logged latent map flushed to the viewer."""
    out = []
    materials = bench.run.dataset.materials
    for k in range(n):
        t0 = time.perf_counter()
        if k % 2 == 0:
            panel.axis_i.value = "z2" if panel.axis_i.value != "z2" else "z0"
        else:
            m = materials[k % len(materials)]
            handle = panel.size[m]
            handle.value = "large" if handle.value != "large" else "small"
        if bench.last_logged_s < t0:
            raise RuntimeError("the GUI change logged nothing")
        out.append(1000 * (bench.last_logged_s - t0))
    return out


WORKDIR_MARKER = "bench_workbench.json"  # what says a --workdir is this benchmark's own


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, str]]:
    if args.workdir is not None:  # a new or empty folder, or this benchmark's own: it writes
        keep_workdir(Path(args.workdir))  # a demo data set, tracks and run there
    with tempfile.TemporaryDirectory(prefix="gmvh-bench-wb-") as tmp:
        root = Path(args.workdir or tmp)
        return _run(args, root)


def keep_workdir(workdir: Path) -> None:
    """Refuse a --workdir that holds other files (a user's study: its run was overwritten and
    clips mixed into its data set), before any work; mark it as this benchmark's own."""
    from gmvh_core.io import atomic_write_json, check_out_folder
    from gmvh_core.provenance import provenance

    check_out_folder(workdir, WORKDIR_MARKER, flag="--workdir")
    atomic_write_json(workdir / WORKDIR_MARKER, {
        "made_by": provenance()["command"],
        "what": "scratch files of `gmvh bench workbench`: a demo data set, tracks, run, "
                "session and recording, made again by each run with this --workdir",
    })  # fmt: skip


def _run(args: argparse.Namespace, root: Path) -> tuple[dict[str, Any], dict[str, str]]:
    import rerun as rr
    import viser

    from workbench import log as L
    from workbench.controller import APP_ID, Workbench
    from workbench.demo_data import write_demo_run
    from workbench.panel import Panel
    from workbench.sources import load_run_data
    from workbench.state import Session, WorkbenchState
    from workbench.viewer import free_port, grpc_factory, start_viewer

    demo = write_demo_run(
        root, clips_per_material=1, n_frames=300, width=640, height=480, rows=49, cols=12
    )
    key = _sim_clip(demo.data, demo.tracks) if args.source == "sim" else demo.keys[0]
    run_data = load_run_data(demo.run, with_model=False)
    state = WorkbenchState(
        Session(run=str(demo.run), clip=key), "bench", root / "sessions", run_data
    )
    bench = Workbench(state, lambda k: rr.RecordingStream("unused"))
    rrd = root / "clip.rrd"
    seconds = [_log_once(bench, key, rrd) for _ in range(args.repeats)]
    clip = run_data.clip(key)
    tracks = run_data.load_tracks(clip)
    viewer = start_viewer("127.0.0.1")
    server = viser.ViserServer(host="127.0.0.1", port=free_port("127.0.0.1"), verbose=False)
    try:
        bench.new_recording = grpc_factory(viewer.grpc_url, L.blueprint(), APP_ID)
        bench.show_clip()
        panel = Panel(server, bench)
        ms = _latency(bench, panel, args.changes)
    finally:
        server.stop()
        if bench.rec is not None:
            bench.rec.flush()
            bench.rec.disconnect()
        viewer.stop()
    shape = "x".join(map(str, tracks.shape)) if tracks is not None else "-"
    numbers = {
        "clip": f"{args.source}: {key}, {clip.meta.n_frames} frames "
        f"{clip.meta.width}x{clip.meta.height}, tracks {shape}",
        "log_clip_s": statistics.median(seconds),
        "rrd_bytes": rrd.stat().st_size,
        "mp4_bytes": clip.video_path.stat().st_size,
        "rrd_minus_mp4_mb": (rrd.stat().st_size - clip.video_path.stat().st_size) / 1e6,
        "gui_to_rerun_ms_median": statistics.median(ms),
        # (inclusive: the default's exclusive method reads past the largest of a few changes)
        "gui_to_rerun_ms_p90": (
            statistics.quantiles(ms, n=10, method="inclusive")[-1] if len(ms) > 1 else ms[0]
        ),
        "gui_to_rerun_ms_max": max(ms),
        "gui_to_rerun_ms_all": [round(v, 1) for v in ms],
    }
    goals = {
        "log_clip_s": "<= 1 s",
        "rrd_minus_mp4_mb": "<= 2 MB",
        "gui_to_rerun_ms_median": "<= 100 ms",
        "gui_to_rerun_ms_p90": "<= 100 ms",
    }
    return numbers, goals
