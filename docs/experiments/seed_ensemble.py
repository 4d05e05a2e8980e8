"""Does averaging the seeds' estimates order the unseen clips by size better than one seed?

Usage: python docs/experiments/seed_ensemble.py RUN [RUN ...]

Reads RUN/properties.json (`gmvh analyze RUN --seeds N`): each method's per-seed estimate of
every unseen clip (`per_seed.<method>[k].unseen_size_by_clip`). It prints, per method, the
clip-level size Spearman of each seed (as `gmvh analyze` reports it, `unseen_size_rho_clips`)
and of the mean of the seeds' estimates of each clip (an ensemble; methods with one seed, the
PCAs, print the same number). True sizes come from the catalog of the run's data set. A check
made after the fact on runs already analyzed, not a method of `gmvh analyze` or `gmvh estimate`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from gmvh_core.analysis.stats import spearman
from gmvh_core.catalog import load_catalog
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset


def main(runs: list[str]) -> None:
    for run_dir in runs:
        props = json.loads((Path(run_dir) / "properties.json").read_text())
        data = load_dataset(load_run(run_dir).cfg.data)
        size = {n: m.size_mm for n, m in load_catalog(data.catalog_path).materials.items()}
        print(run_dir)
        for method, seeds in props["per_seed"].items():
            ests = [s["unseen_size_by_clip"] for s in seeds if s.get("unseen_size_by_clip")]
            if not ests:
                continue
            keys = sorted(set.intersection(*(set(e) for e in ests)))
            truth = np.array([size[k.split("/")[0]] for k in keys])
            each = [spearman(np.array([e[k] for k in keys]), truth) for e in ests]
            mean = np.mean([[e[k] for k in keys] for e in ests], axis=0)
            print(f"  {method:15s} {len(keys)} clips, seeds {', '.join(f'{r:.3f}' for r in each)}"
                  f"; mean of {len(ests)}: {spearman(mean, truth):.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
