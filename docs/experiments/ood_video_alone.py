"""Is a material unlike the seen ones flagged from its video alone? Per-material OOD flag rates
of a run's calibrated score, with and without its appearance part.

Usage: python docs/experiments/ood_video_alone.py RUN [DATA TRACKS ...]

RUN must have been embedded (`gmvh embed RUN`: its calibration.json). For the run's own
held-out seen clips (val/test, the threshold's calibration sample) and every clip of each
further DATA/TRACKS pair, it prints per material: the share of clips flagged from video alone
(no force part), the same without the appearance part, the median latent, motion and
appearance parts, the largest appearance part, and the median hole growth (appearance.py),
with the threshold. Tracking failures are not counted as flags here. Last, the same flags for
a per-part calibration instead: each part divided by its median on the run's val clips, the
threshold a conformal quantile of the test clips' largest scaled part.
"""

from __future__ import annotations

import sys

import numpy as np

from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration
from gmvh_core.analysis.embed import Embedding, embed_external, embed_run
from gmvh_core.analysis.ood import conformal_threshold, ood_scores
from gmvh_core.learn.run import load_run


def rows(emb: Embedding, cal: Calibration, label: str) -> None:
    o = cal.ood_score
    assert o is not None, "the run's calibration has no OOD score (no held-out seen clips)"
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    z = cal.normalize(emb.raw.astype(float))
    full = ood_scores(o, ref, z, inv, None, emb.motion_feats, emb.appearance_feats)
    base = ood_scores(o, ref, z, inv, None, emb.motion_feats, None)
    mats, splits = np.asarray(emb.materials), np.asarray(emb.splits)
    growth = (
        emb.appearance_feats[:, 0] if emb.appearance_feats is not None else np.full(len(z), np.nan)
    )
    for m in sorted(set(mats.tolist())):
        s = (mats == m) & (splits != "train")
        if not s.any():
            continue
        lat, mot = np.median(full.latent[s]), np.nanmedian(full.motion[s])
        app, top = np.nanmedian(full.appearance[s]), np.nanmax(full.appearance[s])
        print(
            f"{label:9s} {m:16s} clips {int(s.sum()):2d}  flagged {full.flag[s].mean():.2f} "
            f"(without appearance {base.flag[s].mean():.2f})  latent {lat:.2f}  motion {mot:.2f}"
            f"  appearance {app:.2f} (max {top:.2f})  hole growth {np.nanmedian(growth[s]):.2f}"
        )


def parts(emb: Embedding, cal: Calibration) -> np.ndarray:
    """Latent, motion and appearance parts [K, 3] (video alone) of an embedding's clips."""
    assert cal.ood_score is not None
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    z = cal.normalize(emb.raw.astype(float))
    r = ood_scores(cal.ood_score, np.asarray(cal.ref_latents), z, inv, None, emb.motion_feats,
                   emb.appearance_feats)  # fmt: skip
    return np.stack([r.latent, r.motion, r.appearance], axis=1)


def per_part(own: Embedding, others: list[Embedding], cal: Calibration) -> None:
    """Flags of the per-part calibration (units from val, threshold from test)."""
    p, split = parts(own, cal), np.asarray(own.splits)
    units = np.nanmedian(p[split == "val"], axis=0)
    thr, bound = conformal_threshold(np.nanmax(p[split == "test"] / units, axis=1), 0.05)
    print(f"per-part calibration: threshold {thr:.2f} (bound {bound:.3f}, "
          f"{int((split == 'test').sum())} test clips)")  # fmt: skip
    for emb in others:
        score, mats = np.nanmax(parts(emb, cal) / units, axis=1), np.asarray(emb.materials)
        for m in sorted(set(mats.tolist())):
            print(f"per-part  {m:16s} flagged {(score[mats == m] > thr).mean():.2f}")


def main(run_dir: str, pairs: list[str]) -> None:
    run = load_run(run_dir)
    cal = Calibration.load(f"{run_dir}/{CALIBRATION_NAME}")
    assert cal.ood_score is not None
    print(
        f"threshold (video alone) {cal.ood_score.threshold_video:.2f}, "
        f"{cal.ood_score.n_heldout_video} held-out seen clips"
    )
    own = embed_run(run)
    rows(own, cal, "held-out")
    others = [embed_external(run, d, t) for d, t in zip(pairs[::2], pairs[1::2], strict=True)]
    for emb in others:
        rows(emb, cal, "external")
    per_part(own, others, cal)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
