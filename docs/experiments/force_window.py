"""Do the tracks hold a clip's own force fluctuations once the force is taken over the frames
they track? force_residual.py's check with the force over the whole phase (as runs before
force_window "tracked" learnt it, the tracks stretched over it) and over the tracked span.

Usage: python docs/experiments/force_window.py DATA TRACKS

For every clip: its force scaled per clip, minus its material's mean training curve (the label
oracle); a ridge regression on force_residual.py's time-lagged motion series, fit on the
training clips, predicts that residual. Clips c003, c007, ... (every 4th, one settled bed of
4 when the clips take the beds in turn) are the test clips. It prints the tracks' median share
of the phase, and per force span the test MSE of the oracle alone and with the predicted
residual, and the R^2 of the smoothed (15-sample) residual.
Made for docs/RESULTS.md on `gmvh simulate --preset gm15 --clips 8 --seed 7 --material
millet cassia_seed coffee_bean sand inshell_peanut crushed_peanut cat_litter large_macaroni
mung_bean glass_beads` tracked with `gmvh track` (the default preset).
"""

from __future__ import annotations

import sys

import numpy as np
from force_residual import LAGS, SMOOTH, motion_series
from scipy.ndimage import uniform_filter1d

from gmvh_core.learn.data import featurize_tracks, force_span, target_force
from gmvh_core.recording import load_dataset
from gmvh_core.tracking.result import TrackResult, tracks_path

RIDGE = 10.0


def clip_scaled(y: np.ndarray) -> np.ndarray:
    """Each curve [K, S] to [-1, 1] over itself (force_norm "clip")."""
    lo, hi = y.min(1, keepdims=True), y.max(1, keepdims=True)
    return 2 * (y - lo) / np.maximum(hi - lo, 1e-12) - 1


def residual_fit(x: np.ndarray, y: np.ndarray, mats: np.ndarray, test: np.ndarray) -> str:
    """The oracle's test MSE, with the motion-predicted residual, and the smoothed R^2."""
    tr = ~test
    f = motion_series(x, y.shape[1])
    f = (f - f[tr].mean((0, 1))) / (f[tr].std((0, 1)) + 1e-9)
    z = np.concatenate([np.roll(f, lag, axis=1) for lag in LAGS], -1)
    mean = {m: y[tr & (mats == m)].mean(0) for m in set(mats[tr])}
    resid = y - np.stack([mean[m] for m in mats])
    a = z[tr].reshape(-1, z.shape[-1])
    gram = a.T @ a + RIDGE * np.eye(a.shape[1])
    w = np.linalg.solve(gram, a.T @ resid[tr].reshape(-1))
    oracle = float((resid[test] ** 2).mean())
    with_motion = float(((resid[test] - z[test] @ w) ** 2).mean())
    ws = np.linalg.solve(gram, a.T @ uniform_filter1d(resid[tr], SMOOTH, axis=1).reshape(-1))
    smooth = uniform_filter1d(resid[test], SMOOTH, axis=1)
    r2 = 1 - float(((smooth - z[test] @ ws) ** 2).mean()) / float((smooth**2).mean())
    return (f"oracle {oracle:.4f}, + motion {with_motion:.4f} ({with_motion / oracle:.3f} of "
            f"it), smoothed residual R^2 {r2:.3f}")  # fmt: skip


def main(data: str, tracks: str) -> None:
    ds = load_dataset(data)
    xs, spans, mats, test, cover = [], {"phase": [], "tracked": []}, [], [], []
    for clip in ds.clips:
        result = TrackResult.load(tracks_path(tracks, clip.material, clip.clip_id))
        xs.append(featurize_tracks(result, clip.meta, "pos"))
        fi = np.asarray(result.frame_index)
        t0, t1 = force_span(clip, "tracked", fi)
        cover.append((t1 - t0) / (clip.meta.phase_end_s - clip.meta.phase_start_s))
        for window in spans:
            spans[window].append(target_force(clip, 405, window, fi))
        mats.append(clip.material)
        test.append(int(clip.clip_id[1:]) % 4 == 3)
    x, m, t = np.stack(xs).astype(float), np.array(mats), np.array(test)
    print(f"{len(x)} clips ({int(t.sum())} test); the tracks cover {np.median(cover):.2f} of "
          "the phase (median)")  # fmt: skip
    for window, label in (("phase", "the whole phase"), ("tracked", "the tracked span")):
        print(f"force over {label}: {residual_fit(x, clip_scaled(np.stack(spans[window])), m, t)}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__.split("\n\n")[1])
    main(sys.argv[1], sys.argv[2])
