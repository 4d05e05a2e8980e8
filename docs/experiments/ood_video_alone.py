"""Is a material unlike the seen ones flagged from its video alone? Per-material OOD flag rates
of a run's calibrated score, with and without its appearance part, and with one scale for
every part (the score before version 4) instead of each part's held-out scale.

Usage: python docs/experiments/ood_video_alone.py RUN [DATA TRACKS ...]

RUN must have been embedded (`gmvh embed RUN`: its calibration.json). For the run's own
held-out seen clips (val/test, the threshold's calibration sample) and every clip of each
further DATA/TRACKS pair, it prints per material: the share of clips flagged from video alone
(no force part), the same without the appearance part, the same with every part in its
seen-train unit and one conformal threshold over the held-out clips' largest part (`one
scale`), the median latent, motion and appearance parts, the largest appearance part, the
median hole growth (appearance.py), and the median score and scaled appearance part. The parts
are in seen-train units; the score and the scaled part are in the terms that decide a flag
(each part over its 75th percentile on the held-out clips and the clip: compare them with the
threshold). Tracking failures are not counted as flags here.
"""

from __future__ import annotations

import sys

import numpy as np

from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration
from gmvh_core.analysis.embed import Embedding, embed_external, embed_run
from gmvh_core.analysis.ood import OodScore, conformal_threshold, ood_scores
from gmvh_core.learn.run import load_run


def one_scale_threshold(o: OodScore) -> float:
    """The threshold of the largest part in seen-train units over the held-out clips."""
    return conformal_threshold(np.nanmax(o.heldout_parts(), axis=1), o.alpha)[0]


def rows(emb: Embedding, cal: Calibration, label: str) -> None:
    o = cal.ood_score
    assert o is not None, "the run's calibration has no OOD score (no held-out seen clips)"
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    z = cal.normalize(emb.raw.astype(float))
    full = ood_scores(o, ref, z, inv, None, emb.motion_feats, emb.appearance_feats)
    base = ood_scores(o, ref, z, inv, None, emb.motion_feats, None)
    parts = np.stack([full.latent, full.motion, full.appearance], axis=1)
    one = np.nanmax(parts, axis=1) > one_scale_threshold(o)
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
        scaled_app = full.scaled[s, 2]
        scaled = np.nanmedian(scaled_app) if np.isfinite(scaled_app).any() else np.nan
        print(
            f"{label:9s} {m:16s} clips {int(s.sum()):2d}  flagged {full.flag[s].mean():.2f} "
            f"(without appearance {base.flag[s].mean():.2f}, one scale {one[s].mean():.2f})  "
            f"latent {lat:.2f}  motion {mot:.2f}  appearance {app:.2f} (max {top:.2f})  "
            f"hole growth {np.nanmedian(growth[s]):.2f}  "
            f"score {np.median(full.score[s]):.2f} (scaled appearance {scaled:.2f})"
        )


def main(run_dir: str, pairs: list[str]) -> None:
    run = load_run(run_dir)
    cal = Calibration.load(f"{run_dir}/{CALIBRATION_NAME}")
    o = cal.ood_score
    assert o is not None
    print(
        f"threshold (video alone) {o.threshold_video:.2f} in held-out scales "
        f"(one scale: {one_scale_threshold(o):.2f}), {o.n_heldout_video} held-out seen clips"
    )
    rows(embed_run(run), cal, "held-out")
    for d, t in zip(pairs[::2], pairs[1::2], strict=True):
        rows(embed_external(run, d, t), cal, "external")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
