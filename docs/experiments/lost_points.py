"""Which of the tracker's lost points were really lost? Split `lost_fraction` by the truth.

Usage: python docs/experiments/lost_points.py TRACKS TRUTH_TRACKS
  TRACKS: `gmvh track DATA --out TRACKS` (any backend); TRUTH_TRACKS: `gmvh track DATA
  --backend truth --out TRUTH_TRACKS` of the same synthetic data set (the same query points).

A track counts as lost (`gmvh_core.tracking.quality.lost_fraction`) when it ends before the
last step away from the image border. For every clip this prints that share of the tracks and
splits it three ways by the true track of the same query point:
- `no grain`: the truth has no grain under the point at seeding (it fell in a pore, on the
  backdrop between grains), so there was nothing to follow;
- `truth ends`: the true track ends within one step of the tracker's (the point was covered
  by the probe or left the view);
- `lost`: the rest, a point on a grain that the tracker let go while the grain stayed in view.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from gmvh_core.tracking.quality import lost_fraction
from gmvh_core.tracking.result import TRACKS_NAME, TrackResult


def last_step(visible: np.ndarray) -> np.ndarray:
    """[R, N] last step at which each track is alive (0 for one never alive)."""
    return visible.shape[0] - 1 - np.argmax(visible[::-1], axis=0)


def split(res: TrackResult, truth: TrackResult) -> dict[str, float]:
    width, height = res.config["image_size"]
    vis, t_n = res.visible, res.visible.shape[0]
    last = last_step(vis)
    rows, cols = np.indices(last.shape)
    xy = res.points[:, last, rows, cols]  # [2, R, N] last positions
    margin = float(res.config.get("border_px", 2.0)) + 3.0
    inside = (
        (xy[0] > margin) & (xy[1] > margin) & (xy[0] < width - 1 - margin)
        & (xy[1] < height - 1 - margin)
    )  # fmt: skip
    ended = vis.any(0) & (last < t_n - 1) & inside
    no_grain = ~truth.visible.any(0)
    truth_ends = truth.visible.any(0) & (last_step(truth.visible) <= last + 1)
    n = max(int(vis.any(0).sum()), 1)
    return {
        "lost_fraction": lost_fraction(res, width, height),
        "no grain": float((ended & no_grain).sum() / n),
        "truth ends": float((ended & truth_ends).sum() / n),
        "lost": float((ended & ~no_grain & ~truth_ends).sum() / n),
    }


def main(tracks: Path, truth_tracks: Path) -> None:
    print("clip                         lost_fraction   no grain  truth ends   lost")
    for path in sorted(tracks.glob(f"*/*/{TRACKS_NAME}")):
        key = path.parent.relative_to(tracks)
        other = truth_tracks / key / TRACKS_NAME
        if not other.is_file():
            continue
        s = split(TrackResult.load(path), TrackResult.load(other))
        print(f"{str(key):28s} {s['lost_fraction']:13.3f} {s['no grain']:10.3f} "
              f"{s['truth ends']:11.3f} {s['lost']:6.3f}")  # fmt: skip


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), Path(sys.argv[2]))
