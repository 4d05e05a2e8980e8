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

Beside each count, the count with the appearance part's other side rule: `two-sided` for a
calibration of version 5 (the appearance part counts only hole growth above that of the clip's
latent neighbours; a residual below them scores 0), `one-sided` for one of version 4 and
before. The variant is applied to the held-out clips and the scored clip alike, so its
conformal threshold and bound are its own.
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration
from gmvh_core.analysis.embed import Embedding, embed_external, embed_run
from gmvh_core.analysis.ood import (
    OodResult,
    OodScore,
    appearance_part,
    conformal_threshold,
    ood_scores,
    scaled_scores,
)
from gmvh_core.learn.run import load_run


def one_scale_threshold(o: OodScore) -> float:
    """The threshold of the largest part in seen-train units over the held-out clips."""
    return conformal_threshold(np.nanmax(o.heldout_parts(), axis=1), o.alpha)[0]


def flipped_parts(cal: Calibration, z: np.ndarray, a: np.ndarray | None, full: OodResult
                  ) -> np.ndarray:  # fmt: skip
    """[Q, 3] latent and motion parts of clips with latents z [Q, l] (those of their scores
    `full`) and their appearance part from statistics a [Q, A] under the other side rule
    (two-sided for a one-sided calibration, and the reverse)."""
    o = cal.ood_score
    assert o is not None
    flipped = replace(o, appearance_one_sided=not o.appearance_one_sided)
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    app = np.full(len(z), np.nan) if a is None else appearance_part(flipped, ref, z, a, inv)
    return np.stack([full.latent, full.motion, app], axis=1)


def scores(emb: Embedding, cal: Calibration) -> tuple[np.ndarray, OodResult]:
    """Normalized latents [Q, l] of an embedding's clips and their video-alone scores."""
    o = cal.ood_score
    assert o is not None, "the run's calibration has no OOD score (no held-out seen clips)"
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    z = cal.normalize(emb.raw.astype(float))
    full = ood_scores(o, np.asarray(cal.ref_latents), z, inv, None, emb.motion_feats,
                      emb.appearance_feats)  # fmt: skip
    return z, full


def heldout_flipped(emb: Embedding, cal: Calibration) -> np.ndarray:
    """The run's held-out seen clips' flipped parts [n, 3], checked against the parts the
    calibration keeps (same clips: the same latent parts up to order)."""
    o = cal.ood_score
    assert o is not None
    held = np.isin(np.asarray(emb.splits), ("val", "test"))
    z, full = scores(emb, cal)
    parts = flipped_parts(cal, z, emb.appearance_feats, full)[held]
    kept = o.heldout_parts()
    assert len(kept) == len(parts), (len(kept), len(parts))
    assert np.allclose(np.sort(kept[:, 0]), np.sort(parts[:, 0])), "held-out latents differ"
    return parts


def rows(emb: Embedding, cal: Calibration, label: str, held_flip: np.ndarray) -> None:
    o = cal.ood_score
    assert o is not None, "the run's calibration has no OOD score (no held-out seen clips)"
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    ref = np.asarray(cal.ref_latents)
    z, full = scores(emb, cal)
    flip = flipped_parts(cal, z, emb.appearance_feats, full)
    s1, t1, _, _ = scaled_scores(held_flip, flip, o.scale_quantile, o.alpha)
    flag1 = s1 > t1
    other = "two-sided" if o.appearance_one_sided else "one-sided"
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
            f"[{int(full.flag[s].sum())}; {other} {int(flag1[s].sum())}] "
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
    own = embed_run(run)
    held_flip = heldout_flipped(own, cal)
    _, t1, _, _ = scaled_scores(held_flip, held_flip[:1], o.scale_quantile, o.alpha)
    other = "two-sided" if o.appearance_one_sided else "one-sided"
    print(f"{other} appearance: threshold about {t1[0]:.2f} (with a held-out clip's scales)")
    rows(own, cal, "held-out", held_flip)
    for d, t in zip(pairs[::2], pairs[1::2], strict=True):
        rows(embed_external(run, d, t), cal, "external", held_flip)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
