"""Does another LK setting keep the strain statistic that orders size on the true motion?

Usage: python docs/experiments/lk_strain.py DATA CLIPS VARIANT[,VARIANT...]

`motion_cues.py` found that the log kurtosis of the grid edges' strains over 4-step windows
orders session 45's 15 materials by size at -0.903 on the simulator's true motion, the crushed
peanut among the small ones, and at -0.054 on the LK tracks. This tracks the first CLIPS clips
of every material of DATA again with each VARIANT of the default tracking config (two
processes; nothing written) and prints the statistic's Spearman with log size over the
materials' means, without the crushed peanut, and how many materials read above the crushed
peanut (14 of 14: it reads as the largest). Variants: default, norefine (no re-alignment to
the seeding patch), win5 and win15 (the LK window side; default 9), lvl0 (no pyramid), truth.
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from motion_cues import strain_kurtosis  # noqa: E402

from gmvh_core.analysis.motion import grid_edges  # noqa: E402
from gmvh_core.analysis.stats import spearman  # noqa: E402
from gmvh_core.catalog import load_catalog  # noqa: E402
from gmvh_core.recording import load_dataset  # noqa: E402
from gmvh_core.tracking.config import TrackConfig  # noqa: E402
from gmvh_core.tracking.core import track_clip  # noqa: E402

VARIANTS = {
    "default": {},
    "norefine": {"refine_iters": 0},
    "win5": {"win_size": 5},
    "win15": {"win_size": 15},
    "lvl0": {"levels": 0},
    "truth": {"backend": "truth"},
}


def cue(task: tuple[str, str]) -> float:
    """The statistic of one clip folder tracked with one variant."""
    path, variant = task
    result = track_clip(path, replace(TrackConfig(), **VARIANTS[variant]))
    t, r, n = result.visible.shape
    points = result.points.astype(np.float64).reshape(2, t, r * n)
    return strain_kurtosis(points, result.visible.reshape(t, r * n), grid_edges(r, n), 4)


Materials = tuple[list[str], list, np.ndarray, np.ndarray, np.ndarray]


def material_clips(data: str, clips_per_material: int) -> Materials:
    """DATA's material names (sorted), the first clips of each, the clips' materials, the
    materials' log sizes and which are not the crushed peanut."""
    dataset = load_dataset(data)
    catalog = load_catalog(dataset.catalog_path)
    names = sorted({c.meta.material for c in dataset.clips})
    clips = [c for m in names for c in [x for x in dataset.clips if x.meta.material == m]
             [:clips_per_material]]  # fmt: skip
    mats = np.array([c.meta.material for c in clips])
    size = np.array([np.log(catalog.materials[m].size_mm) for m in names])
    rest = np.array([m != "crushed_peanut" for m in names])
    return names, clips, mats, size, rest


def main(data: str, clips_per_material: int, variants: list[str]) -> None:
    names, clips, mats, size, rest = material_clips(data, clips_per_material)
    with ProcessPoolExecutor(2) as pool:
        for variant in variants:
            v = np.array(list(pool.map(cue, [(str(c.path), variant) for c in clips])))
            mean = np.array([np.nanmean(v[mats == m]) for m in names])
            above = int((mean > mean[names.index("crushed_peanut")]).sum())
            print(f"{variant:9} materials {spearman(mean, size):+.3f}, without the crushed "
                  f"peanut {spearman(mean[rest], size[rest]):+.3f}; above it {above} of "
                  f"{len(names) - 1}", flush=True)  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3].split(","))
