"""Do the tracked points beat one frame (IF) once beds differ in how densely they were packed?

Usage: python docs/experiments/packing_jitter.py RUN [RUN ...]
       python docs/experiments/packing_jitter.py --pair DATA_P0 DATA_P

friction_jitter.py varied a clip's friction, which the motion did not show. A real bed is
raked or tapped between drags and packs more or less densely; a denser bed resists more and
its grains heave more ahead of the probe. `gmvh simulate --packing-jitter P` pours each settled
bed with its grains' friction times a factor in [1 - P, 1] (meta.json extra `pour_friction`)
and drags it with the catalog's. For each RUN (`gmvh train`, force scaled per clip) this trains
or reuses the IF and VF ablations on the run's split (as `gmvh evaluate` does, the run's force
scaling only), then prints the seen test MSE of IF, VF, the points and the label oracle, their
ratios to IF, what the pouring factor does to the force within a material, and how well it is
read from the points model's latent and from the tracks' motion (friction_jitter.py's
leave-one-clip-out R^2 within each material). With --pair, two data sets simulated alike but
for --packing-jitter (the same clips on the same beds, otherwise poured): per material, the
range of each clip's mean force over the phase over its twin's. Run it from this folder (it
imports friction_jitter.py and force_residual.py).
"""

from __future__ import annotations

import sys

import numpy as np
from friction_jitter import RIDGE, force_effect, loo_r2, motion_summary
from scipy.stats import spearmanr

from gmvh_core.learn.evaluate import comparison
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset


def pour_factors(data: str, keys: list[str]) -> np.ndarray:
    """Each clip's bed's pouring friction over its material's (1 where none was varied)."""
    ds = load_dataset(data)
    out = []
    for k in keys:
        meta = ds.clip(k).meta
        mu = meta.material_params["friction"]
        out.append(meta.extra.get("pour_friction", mu) / mu)
    return np.array(out)


def pair(plain: str, varied: str) -> None:
    """Per material: the range of the clips' pouring factors and of their mean force over
    their twins' in `plain`, and the Spearman of the two."""
    twins = {c.key: c for c in load_dataset(plain).clips}
    rows: dict[str, list[tuple[float, float]]] = {}
    for c in load_dataset(varied).clips:
        if c.key not in twins:
            continue
        t = twins[c.key]
        mean = [x.load_force().resample(x.meta.phase_start_s, x.meta.phase_end_s, 405).mean()
                for x in (c, t)]  # fmt: skip
        rows.setdefault(c.material, []).append((pour_factors(varied, [c.key])[0],
                                                float(mean[0] / mean[1])))  # fmt: skip
    for m, r in sorted(rows.items()):
        a = np.array(r)
        print(f"{m}: {len(a)} clips, pouring factor {a[:, 0].min():.2f}-{a[:, 0].max():.2f}, "
              f"mean force over the twin's {a[:, 1].min():.2f}-{a[:, 1].max():.2f}, Spearman "
              f"{spearmanr(a[:, 0], a[:, 1])[0]:.2f}")  # fmt: skip


def main(runs: list[str]) -> None:
    for run_dir in runs:
        run = load_run(run_dir)
        row = comparison(run, both_norms=False)[run.cfg.force_norm]
        cells = ", ".join(f"{m} {row[m]['test_mse']:.4f} ({row[m]['test_ratio_to_if']:.3f})"
                          for m in ("if", "vf", "points", "material_mean"))  # fmt: skip
        ex = run.examples(sorted(run.split.part_of()))
        mats = np.array(ex.materials)
        f = pour_factors(run.cfg.data, ex.keys)
        line = f"{run_dir}: seen test MSE (/ IF): {cells}"
        if np.ptp(f) > 0:
            r2 = loo_r2(run.encode(ex.x), f, mats)
            r2_motion = loo_r2(motion_summary(ex.x), f, mats, RIDGE)
            print(f"{run_dir}: pouring {force_effect(ex.force, f, mats)[9:]}")
            line += (f"; pouring factor from the latent, R^2 {r2:.3f}, from the tracks' "
                     f"motion, R^2 {r2_motion:.3f}")  # fmt: skip
        print(f"{line} ({len(ex.keys)} clips)", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2 or (sys.argv[1] == "--pair" and len(sys.argv) != 4):
        sys.exit(__doc__.split("\n\n")[1])
    if sys.argv[1] == "--pair":
        pair(sys.argv[2], sys.argv[3])
    else:
        main(sys.argv[1:])
