"""Where does each held-out material land in a leave-one-material-out (LOMO) run?

Usage: python docs/experiments/lomo_places.py RUN [MATERIAL ...]

Reads the fold results that `gmvh analyze RUN --lomo` wrote (RUN/lomo/<material>/s<seed>/
lomo_result.json). It prints each material's true size and its mean place among its fold's seen
materials (`size_rel` of analysis/lomo.py, 0 = below all of them, 1 = above all) for the trained
latent and the controls. Then it prints the size Spearman per seed and method, as `gmvh analyze`
reports it, and again with each method's place averaged with the first-frame model's (motion
and appearance combined; a check made after the fact, not a method of `gmvh analyze`). Given
MATERIAL names, it prints those Spearmans again without those materials.
True sizes come from the catalog of the run's data set.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from gmvh_core.analysis.stats import spearman
from gmvh_core.catalog import load_catalog
from gmvh_core.io import number
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset

METHODS = ("trained", "untrained", "pca_tracks", "visibility_pca", "first_frame", "chance")


def rhos(res: list[dict], size: dict[str, float], method: str, drop: set[str]) -> list[float]:
    """Size Spearman per seed of `method`'s places ("a+b": the mean of a's and b's places)."""
    out = []
    parts = method.split("+")
    for seed in sorted({r["seed"] for r in res}):
        est = {r["material"]: float(np.mean([number(r["methods"][k]["size_rel"]) for k in parts]))
               for r in res if r["seed"] == seed}  # fmt: skip
        names = [m for m in est if m not in drop]
        out.append(spearman(np.array([est[m] for m in names]), np.array([size[m] for m in names])))
    return out


def main(run_dir: str, drop: list[str]) -> None:
    run = load_run(run_dir)
    catalog = load_catalog(load_dataset(run.cfg.data).catalog_path)
    res = [
        json.loads(p.read_text()) for p in sorted(Path(run_dir).glob("lomo/*/s*/lomo_result.json"))
    ]
    if not res:
        raise SystemExit(f"{run_dir}: no lomo/*/s*/lomo_result.json (run gmvh analyze --lomo)")
    size = {m: float(np.log(catalog.materials[m].size_mm)) for m in {r["material"] for r in res}}
    methods = [k for k in METHODS if all(k in r["methods"] for r in res)]  # (older folds: fewer)
    print(f"{'material':16} size_mm " + " ".join(f"{m[:11]:>11}" for m in methods))
    for m in sorted(size, key=size.get):
        places = [np.mean([number(r["methods"][k]["size_rel"]) for r in res if r["material"] == m])
                  for k in methods]  # fmt: skip
        print(f"{m:16} {np.exp(size[m]):7.1f} " + " ".join(f"{v:11.2f}" for v in places))
    for label, left_out in (("all materials", set()), (f"without {', '.join(drop)}", set(drop))):
        if label != "all materials" and not drop:
            continue
        print(f"\nsize Spearman per seed, {label}:")
        combined = [f"{k}+first_frame" for k in methods if k != "first_frame"]
        if "first_frame" not in methods:
            combined = []
        for k in methods + combined:
            r = rhos(res, size, k, left_out)
            print(f"  {k:26} " + " ".join(f"{v:.3f}" for v in r) + f"  mean {np.mean(r):.3f}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2:])
