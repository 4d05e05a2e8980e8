"""How `detect_phase` finds the phase of simulated clips, against their true phase.

    python docs/experiments/phase_on_clips.py DATA

For each DATA/<material>/<clip> with a force.csv: the true start and end (meta.json), the
detected ones, and how many video frames the detected phase holds; then the start's error
per material and over all clips. docs/INGEST.md ("Measured accuracy") quotes its output on
the demo's data set.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gmvh_core.ingest.forcecsv import read_columns_csv
from gmvh_core.ingest.phase import detect_phase
from gmvh_core.recording import load_clip


def main(data: Path, need: int = 155) -> None:
    errors: dict[str, list[float]] = defaultdict(list)
    short = 0
    for meta in sorted(data.glob("*/c*/meta.json")):
        clip = load_clip(meta.parent)
        if not clip.meta.has_force:
            continue
        start, end = detect_phase(read_columns_csv(clip.force_path), clip.force_path)
        frames = int((end - start) * clip.meta.fps)
        short += frames < need
        errors[clip.material].append(start - clip.meta.phase_start_s)
        print(f"{clip.key:24s} true {clip.meta.phase_start_s:.2f}..{clip.meta.phase_end_s:.2f} "
              f"detected {start:.2f}..{end:.2f} ({frames} frames)")  # fmt: skip
    for material, errs in errors.items():
        print(f"{material:16s} start error {min(errs):+.2f}..{max(errs):+.2f} s")
    every = np.concatenate([np.asarray(e) for e in errors.values()])
    print(f"{len(every)} clips: start error median {np.median(every):+.2f} s, |error| median "
          f"{np.median(np.abs(every)):.2f} s, within 0.25 s {(np.abs(every) <= 0.25).sum()}, "
          f"worst {every[np.argmax(np.abs(every))]:+.2f} s; {short} hold fewer than {need} "
          "frames")  # fmt: skip


if __name__ == "__main__":
    main(Path(sys.argv[1]))
