"""Does a dense optical flow keep the strain statistic that orders size on the true motion?

Usage: python docs/experiments/flow_strain.py DATA CLIPS VARIANT[,VARIANT...]

`lk_strain.py` found that no LK setting keeps `motion_cues.py`'s strain kurtosis (the log
kurtosis of the grid edges' strains over 4-step windows), which orders the materials by size on
the simulator's true motion. LK follows a window of texture; a dense flow with a variational
refinement (OpenCV's DIS) or a polynomial expansion (Farneback) follows the motion field, which
may keep a narrow shear band sharper. This tracks the first CLIPS clips of every material of
DATA with each VARIANT (two processes; nothing written): the grid, its rows and the loss rules
are the default config's, and so is the re-alignment of every live point to its seeding patch
after each step; only the step's motion comes from the flow sampled at the points.
Per variant it prints the median tracking error against the true motion, and for three
statistics of the strain (kurtosis; the share of the strain in the top tenth of the edges; the
log ratio of its 95th to its 50th percentile) their Spearman with log size over the materials'
means, all and without the crushed peanut, and the crushed peanut's place from the smallest.
Variants: lk, lk5 (5 px window), dis_fast, dis_medium, dis4 (DIS with 4 px patches),
farneback, truth.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
from scipy.stats import kurtosis

sys.path.insert(0, str(Path(__file__).parent))
from lk_strain import material_clips  # noqa: E402
from motion_cues import window_strains  # noqa: E402

import gmvh_core.tracking.lk as lk  # noqa: E402
from gmvh_core.analysis.motion import grid_edges  # noqa: E402
from gmvh_core.analysis.stats import spearman  # noqa: E402
from gmvh_core.tracking.backend import BackendOutput, Progress, inside_image  # noqa: E402
from gmvh_core.tracking.config import TrackConfig  # noqa: E402
from gmvh_core.tracking.core import track_clip  # noqa: E402
from gmvh_core.tracking.grid import QueryPlan  # noqa: E402
from gmvh_core.tracking.refine import Refiner  # noqa: E402

LK = lk.track_lk
LAG = 4
REACH = 24  # px of margin around the points' box the flow is computed on


def _dis(preset: int, patch: int | None = None) -> cv2.DISOpticalFlow:
    flow = cv2.DISOpticalFlow_create(preset)
    if patch is not None:
        flow.setPatchSize(patch)
        flow.setPatchStride(max(1, patch // 2))
    return flow


def make_flow(variant: str):
    """prev, cur (uint8 crops) -> flow [h, w, 2]."""
    if variant == "farneback":
        return lambda a, b: cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 2, 9, 3, 5, 1.1, 0)
    dis = {
        "dis_fast": lambda: _dis(cv2.DISOPTICAL_FLOW_PRESET_FAST),
        "dis_medium": lambda: _dis(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM),
        "dis4": lambda: _dis(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM, 4),
    }[variant]()
    return lambda a, b: dis.calc(a, b, None)


def _sample(flow: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Bilinear flow [K, 2] at points p [K, 2] (crop pixels)."""
    m = p.reshape(-1, 1, 2).astype(np.float32)
    fx = cv2.remap(flow[..., 0], m[..., 0], m[..., 1], cv2.INTER_LINEAR)
    fy = cv2.remap(flow[..., 1], m[..., 0], m[..., 1], cv2.INTER_LINEAR)
    return np.concatenate([fx, fy], axis=1).reshape(-1, 2)


def flow_backend(variant: str):
    def track(
        frames: Iterable[np.ndarray],
        plan: QueryPlan,
        config: TrackConfig,
        progress: Progress | None = None,
    ) -> BackendOutput:
        flow = make_flow(variant)
        r_n, n_n = plan.query_xy.shape[:2]
        out = BackendOutput.empty(plan.n_steps, r_n, n_n)
        xy = np.full((r_n, n_n, 2), np.nan, dtype=np.float32)
        alive = np.zeros((r_n, n_n), dtype=bool)
        prev = np.zeros((1, 1), dtype=np.uint8)
        refiner = Refiner(config, r_n, n_n)
        for t, frame in enumerate(frames):
            if t > 0 and alive.any():
                h, w = frame.shape
                p0 = xy[alive]
                x0 = int(max(0, np.floor(p0[:, 0].min()) - REACH))
                y0 = int(max(0, np.floor(p0[:, 1].min()) - REACH))
                x1 = int(min(w, np.ceil(p0[:, 0].max()) + REACH))
                y1 = int(min(h, np.ceil(p0[:, 1].max()) + REACH))
                a = np.ascontiguousarray(prev[y0:y1, x0:x1])
                b = np.ascontiguousarray(frame[y0:y1, x0:x1])
                c = np.array([x0, y0], dtype=np.float32)
                p1 = p0 + _sample(flow(a, b), p0 - c)
                back = _sample(flow(b, a), p1 - c)
                fb = np.linalg.norm(p1 + back - p0, axis=1)
                ok = (fb <= config.fb_threshold_px) & inside_image(p1, w, h, config.border_px)
                idx = np.argwhere(alive)
                if ok.any():
                    p1[ok] = refiner.refine(frame, idx[ok], p1[ok])
                    ok &= inside_image(p1, w, h, config.border_px)
                xy[idx[:, 0], idx[:, 1]] = np.where(ok[:, None], p1, np.nan)
                alive[idx[:, 0], idx[:, 1]] = ok
                out.fb_error[t, idx[ok, 0], idx[ok, 1]] = fb[ok]
                out.app_error[t, idx[ok, 0], idx[ok, 1]] = 0.0
            prev = frame
            new = np.broadcast_to((plan.row_start_step == t)[:, None], (r_n, n_n))
            if new.any():
                xy[new] = plan.query_xy[new]
                alive[new] = True
                out.fb_error[t, new] = 0.0
                out.app_error[t, new] = 0.0
                refiner.seed(frame, new, xy[new])
            out.points[:, t] = np.moveaxis(np.where(alive[..., None], xy, np.nan), -1, 0)
            out.visible[t] = alive
        return out

    return track


def stats_of(windows: list[np.ndarray]) -> tuple[float, float, float]:
    if not windows:
        return (float("nan"),) * 3
    kurt = [np.log(kurtosis(s, fisher=False)) for s in windows]
    top = [np.sort(s)[-max(1, len(s) // 10) :].sum() / s.sum() for s in windows]
    ratio = [np.log(np.percentile(s, 95) / max(np.percentile(s, 50), 1e-9)) for s in windows]
    return float(np.median(kurt)), float(np.median(top)), float(np.median(ratio))


def one(task: tuple[str, str]) -> tuple[float, float, float, float]:
    """(median error px against the true motion, three statistics) of one clip."""
    path, variant = task
    config = TrackConfig()
    lk.track_lk = LK  # (a pool's worker ran another variant before)
    if variant.startswith("dis") or variant == "farneback":
        lk.track_lk = flow_backend(variant)  # run_backend imports it from the module by name
        result = track_clip(path, config)
    elif variant == "lk5":
        result = track_clip(path, config.with_(win_size=5))
    else:
        result = track_clip(path, config.with_(backend=variant))
    t, r, n = result.visible.shape
    pts = result.points.astype(np.float64).reshape(2, t, r * n)
    vis = result.visible.reshape(t, r * n)
    truth = track_clip(path, config.with_(backend="truth")) if variant != "truth" else result
    tp = truth.points.astype(np.float64).reshape(2, t, r * n)
    both = vis & truth.visible.reshape(t, r * n)
    err = float(np.median(np.linalg.norm(pts - tp, axis=0)[both])) if both.any() else np.nan
    return (err, *stats_of(window_strains(pts, vis, grid_edges(r, n), LAG)))


def main(data: str, clips_per_material: int, variants: list[str]) -> None:
    names, clips, mats, size, rest = material_clips(data, clips_per_material)
    cp = names.index("crushed_peanut")
    true_place = int((size < size[cp]).sum()) + 1
    print(f"{len(names)} materials x {clips_per_material} clips; the crushed peanut is "
          f"{true_place}. smallest", flush=True)  # fmt: skip
    with ProcessPoolExecutor(2) as pool:
        for variant in variants:
            v = np.array(list(pool.map(one, [(str(c.path), variant) for c in clips])))
            mean = np.array([[np.nanmean(v[mats == m, j]) for j in range(4)] for m in names])
            line = [f"{variant:10} err {np.nanmedian(v[:, 0]):.2f} px"]
            for j, label in ((1, "kurt"), (2, "top10"), (3, "q95/q50")):
                x = mean[:, j]
                place = int((x > x[cp]).sum()) + 1  # from the smallest: a high value is small
                without = spearman(x[rest], size[rest])
                line.append(f"{label} {spearman(x, size):+.3f} ({without:+.3f}, cp {place})")
            print("; ".join(line), flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3].split(","))
