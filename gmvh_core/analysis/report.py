"""RUN/properties.md: the analyze results as markdown tables."""

from __future__ import annotations

import math
from typing import Any

from gmvh_core.analysis.ood import scale_quantile
from gmvh_core.report import made_by

METHOD_NOTES = {
    "trained": "the run's encoder (force-supervised), retrained seeds",
    "pca_tracks": "(a) PCA of the tracks, no force",
    "visibility_pca": "(a') PCA of the tracks' visibility mask alone (which points are alive "
    "when; no positions, no force)",
    "untrained": "(b) the same encoder, untrained (seeded init)",
    "first_frame": "(c) first-frame-only model (IF: one image -> force, same recipe and seeds)",
    "first_step_pca": "(c') the tracks' first step of motion only (PCA, untrained)",
    "chance": "(d) random latents",
}
LOMO_PROPS = ("size_rel", "density_video_rel", "density_force", "density_force_size",
              "density_force_tracks", "density_force_auto")  # fmt: skip
COLUMNS = (
    ("unseen_size_rho", "size rho (unseen)"),
    ("unseen_size_rho_clips", "size rho, each unseen clip (not its material's mean)"),
    ("unseen_density_video_rho", "density rho, video (unseen)"),
    ("unseen_density_force_rho", "density rho, force / latent law (unseen)"),
    ("unseen_density_force_size_rho", "density rho, force / size law (unseen)"),
    ("unseen_density_force_tracks_rho", "density rho, force / tracks law (unseen)"),
    (
        "unseen_density_force_auto_rho",
        "density rho, force / the law of `--force-form` (auto: chosen on seen materials; unseen)",
    ),
    ("unseen_force_level_rho", "rho of F/H^2 alone"),
    ("ood_rate_unseen", "OOD rate unseen (video + force where recorded, or tracking failed)"),
    (
        "ood_rate_seen_heldout_loo",
        "false alarms, seen held-out, each clip against the others (leave-one-out, video alone)",
    ),
    (
        "ood_rate_seen_heldout_loo_force",
        "false alarms, seen held-out, leave-one-out, video + force (the clips with force)",
    ),
)


def _f(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _ms(cell: list[float]) -> str:
    """mean ± sd (n): one value (a method with no seed, as PCA) has no spread to show."""
    mean, std, n = cell
    if n == 0:
        return "n/a"
    return f"{_f(mean)} (n=1)" if n == 1 else f"{_f(mean)} ± {_f(std)} (n={int(n)})"


def _summary_table(summary: dict[str, Any]) -> list[str]:
    lines = ["| method | " + " | ".join(c[1] for c in COLUMNS) + " |",
             "|---" * (len(COLUMNS) + 1) + "|"]  # fmt: skip
    for method, cells in summary.items():
        row = [_ms(cells.get(k, [math.nan, math.nan, 0])) for k, _ in COLUMNS]  # (older files)
        lines.append(f"| {method}: {METHOD_NOTES.get(method, '')} | " + " | ".join(row) + " |")
    return [*lines, "", "A control's OOD rates are not the control's alone: its latents give the "
            "latent part and the latent neighbours of the force and appearance parts, but the "
            "force features (the trained model's prediction errors) and the motion and "
            "appearance statistics are the run's for every method."]  # fmt: skip


def _lomo_table(lomo: dict[str, Any]) -> list[str]:
    lines = [
        f"Leave-one-material-out over {len(lomo['materials'])} materials, seeds {lomo['seeds']}, "
        f"{lomo.get('clips_per_material')} clips per material, "
        f"{lomo.get('epochs')} epochs per run.",
        "",
        "Video estimates scored by their place among the fold's seen materials (lomo.py); "
        "mean ± the population sd over seeds.",
        "",
        "| method | size rho | density rho, video | density rho, force (latent law) "
        "| density rho, force (size law) | density rho, force (tracks law) "
        "| density rho, force (the law of `--force-form`; auto: chosen on the fold's seen) "
        "| size rho, the materials not flagged |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, props in lomo["methods"].items():
        cells = [_mean_sd(props.get(p, {})) for p in (*LOMO_PROPS, "size_rel_unflagged")]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    flags = _lomo_flags(lomo)
    return [*lines, "", *flags] if flags else lines


def _lomo_flags(lomo: dict[str, Any]) -> list[str]:
    """Which held-out materials each seed's trained folds flag out of distribution."""
    rates = {k: v for k, v in lomo.get("ood_rate_video", {}).items() if v is not None}
    if not rates:  # (folds scored before the flag rates were kept)
        return []
    flagged = lomo.get("flagged_video", {})
    each = "; ".join(f"seed {s}: {', '.join(names) or 'none'}" for s, names in flagged.items())
    listed = ", ".join(f"{k} {_f(v)}" for k, v in sorted(rates.items(), key=lambda kv: -kv[1]))
    return [
        "Each held-out material's share of clips its fold's trained model flags out of "
        "distribution from video alone (`gmvh estimate --video`'s flag, its threshold "
        "calibrated on the fold's seen clips), the mean over seeds: " + listed + ".",
        "",
        "A material flagged on most of its clips is one `gmvh estimate` would call unlike "
        "every material it was trained on; the last column scores every method over the "
        f"others (flagged, by seed: {each}). It is a reading beside the size rho over all "
        "materials, not in place of it.",
    ]


def _mean_sd(cell: dict[str, Any]) -> str:
    """A LOMO cell's mean ± sd, or n/a alone where no seed gave a value ("n/a ± n/a")."""
    mean, sd = cell.get("mean"), cell.get("std")
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    return f"{_f(mean)} ± {_f(sd)}"


def _density_only(groups: list[dict[str, Any]]) -> list[str]:
    if not groups:
        return ["No materials in this data set differ only in density (use the controlled "
                "catalog for this check)."]  # fmt: skip
    lines = ["| materials | video latent: nearest-centroid acc. (chance) | force: assignment acc."
             " | force density estimate vs true (kg/m^3) |", "|---|---|---|---|"]  # fmt: skip
    for g in groups:
        est = ", ".join(
            f"{n} {_f(g['force_density_estimate_kg_m3'].get(n))} vs "
            f"{_f(float(g['true_density_kg_m3'][n]))}"
            for n in g["materials"]
        )
        lines.append(f"| {', '.join(g['materials'])} | {_f(g['video_nearest_centroid_accuracy'])}"
                     f" ({_f(g['chance_accuracy'])}) | {_f(g['force_assignment_accuracy'])} "
                     f"| {est} |")  # fmt: skip
    return lines


def _scale_q(sc: dict[str, Any], n_key: str) -> float | None:
    return scale_quantile(sc[n_key], sc["scale_quantile"]) if sc.get(n_key) else None


def _ood_table(o: dict[str, Any]) -> list[str]:
    """The OOD flag rates of one set of clips (analyze.ood_summary)."""
    sc = o.get("score")
    if sc is None:
        t = _f(o["threshold"])
        head = [f"OOD flag (latent distance over {t}, or too few live tracks):", ""]
        rows = ["| material | OOD rate | too few live tracks | median distance |",
                "|---|---|---|---|"]  # fmt: skip
        return head + rows + [
            f"| {n} | {_f(r)} | {_f(o['tracking_failed_rate'][n])} | "
            f"{_f(o['median_distance'][n])} |" for n, r in o["flag_rate"].items()
        ]  # fmt: skip
    head = [
        "OOD flag = calibrated score over its threshold, or too few live tracks (alive share "
        "under the calibration's min_alive; gmvh track's own quality check is apart). Score = "
        "max of the "
        "latent kNN distance, the kNN distance of the tracks' motion statistics (strain "
        "localization, coherent motion, moving extent), "
        + (f"the growth of holes in the video's bed "
           f"{'above' if sc.get('appearance_one_sided') else 'against'} that of the clips "
           "nearest in latent (where the backdrop is plain)" if sc.get("appearance_unit")
           else "(not the growth of holes in the bed: no seen-train clip's bed opens one, so "
           "that part has no unit and is left out)")
        + " and (clips "
        "with force) the video-force consistency, each part divided by a quantile of it over "
        f"the held-out seen clips ({_f(_scale_q(sc, 'n_heldout_video'))} video alone, "
        f"{_f(_scale_q(sc, 'n_heldout_force'))} with force; the parts in the table are in units "
        "of their typical seen-train value); threshold = conformal quantile of held-out seen "
        f"clips at alpha {_f(sc['alpha'])}: {_f(sc['threshold_force'])} with force (bound "
        f"{_f(sc['bound_force'])}, n={sc['n_heldout_force']}), {_f(sc['threshold_video'])} "
        f"video alone (bound {_f(sc['bound_video'])}, n={sc['n_heldout_video']}). "
        f"Old latent rule: distance over {_f(o['threshold'])}.", "",
        "| material | kind | OOD rate | video alone | old latent rule | too few live tracks "
        "| median score | median motion part | median appearance part | median force part "
        "| clips with force |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    kind = o.get("kind", {})
    return head + [
        f"| {n} | {kind.get(n, 'external')} | {_f(r)} | {_f(o['flag_rate_video'][n])} | "
        f"{_f(o['flag_rate_latent'][n])} | {_f(o['tracking_failed_rate'][n])} | "
        f"{_f(o['median_score'][n])} | {_f(o.get('median_motion_part', {}).get(n))} | "
        f"{_f(o.get('median_appearance_part', {}).get(n))} | {_f(o['median_force_part'][n])} | "
        f"{_f(o['with_force'][n])} |" for n, r in o["flag_rate"].items()
    ]  # fmt: skip


def _loo_note(loo: dict[str, Any] | None) -> list[str]:
    """The held-out seen clips' false alarms, each scored against the other held-out clips."""
    if not loo:
        return []
    parts = [f"{'video alone' if k == 'video' else 'video + force'} {a} of {n}"
             for k, (a, n) in loo.items()]  # fmt: skip
    return ["False alarms on the held-out seen clips, each scored with the scales and the "
            "threshold of the other held-out clips (leave-one-out; the rates above count each "
            "clip in its own threshold's sample, so their share flagged is set by alpha and "
            "their number, not measured): "
            f"{', '.join(parts)}.", ""]  # fmt: skip


def _force_law_note(res: dict[str, Any]) -> list[str]:
    """Which form of the force law each seed of the trained run chose, and why."""
    runs = (res.get("per_seed") or {}).get("trained") or []
    rows = []
    for k, r in enumerate(runs):
        cv = r.get("force_cv_rmse") or {}
        errs = ", ".join(f"{f} {_f(v)}" for f, v in cv.items())
        rows.append(f"- seed {k}: {r.get('force_form') or 'n/a'}"
                    + (f" (leave-one-seen-material-out RMSE of log density: {errs})" if errs
                       else ""))  # fmt: skip
    if not rows:
        return []
    form = (res.get("calibration") or {}).get("force_form", "auto")
    chosen = (
        "Density from force: the force law's form is the one with the smallest "
        "leave-one-seen-material-out error (unseen materials play no part in the choice), as "
        "`gmvh estimate` chooses it with a calibration of `gmvh embed`'s default. "
        if form == "auto"  # (another form was written up as the chosen one: QA sweep)
        else f'Density from force: every method\'s "law of `--force-form`" is the {form} '
        f"form, as `gmvh analyze --force-form {form}` asked, whatever its error below; `gmvh "
        "estimate` uses the form of RUN/calibration.json (`gmvh embed --force-form`). "
    )
    tracks = ("The tracks law reads the principal components of the clip's tracks, not the "
              "method's latents: its column is the same for every control of one run whose "
              "clips have tracks (the first-frame model's do not), while each seed of the "
              "trained run fits its own tracks basis and law, and may read another.")  # fmt: skip
    return [chosen + tracks, "", *rows]


def _clip_table(comparison: dict[str, Any] | None, seeds: list[int]) -> list[str]:
    """The trained latent against each control, clip by clip (analyze.clip_comparison)."""
    if not comparison:  # (older files)
        return []
    lines = ["## The trained latent against each control, clip by clip", "",
             "Spearman of every unseen clip's size estimate (not its material's mean) with its "
             "material's size, the trained latent's minus the control's, for each trained seed "
             "(against the control's same seed, or its one value), with the 2.5-97.5 percentiles "
             "of a bootstrap that resamples the unseen clips within each material, the same "
             "clips for both, and the share of resamples where the trained latent ranks higher.",
             "", "| control | trained seed | clips | trained - control | 95% interval | share "
             "of resamples above |", "|---|---|---|---|---|---|"]  # fmt: skip
    for method, rows in comparison.items():
        for i, r in enumerate(rows):
            lo, hi = _f(r["lo"]), _f(r["hi"])
            interval = "n/a" if "n/a" in (lo, hi) else f"{lo} to {hi}"
            seed = seeds[i] if i < len(seeds) else i
            lines.append(f"| {method} | {seed} | {r['clips']} | {_f(r['diff'])} | {interval} | "
                         f"{_f(r['share_above'])} |")  # fmt: skip
    return [*lines, ""]


def properties_markdown(res: dict[str, Any]) -> str:
    out = [f"# Property estimation: {res['run']}", "", *made_by(res),
           "Calibration on the seen-train clips only; rhos are Spearman over the unseen "
           f"materials; mean ± sd over seeds (up to {res['seeds']}; the population sd, "
           "ddof 0: over 3 seeds the sample sd is 1.22 times it).", "",
           *(f"Note: {n}." for n in res.get("notes") or []),
           *([""] if res.get("notes") else []),
           *_summary_table(res["summary"]), "", *_force_law_note(res), "",
           *_clip_table(res.get("clip_comparison"), res.get("seed_values") or []),
           "## Materials that differ only in density", "",
           *_density_only(res["density_only"]), ""]  # fmt: skip
    if res.get("ood_own"):
        out += ["## Out-of-distribution flag on the run's own clips", "",
                "The analyzed run itself only, not the seeds trained beside it: the summary's "
                "OOD columns above are means over the seeds. Seen materials: their val/test "
                "clips (the sample the threshold is a quantile "
                "of: their rates are in-sample, set by alpha and their number, 0 with fewer "
                "than 2/alpha - 1 of them and near alpha with many; the leave-one-out line below "
                "is the false-alarm rate); unseen materials: all clips.",
                ""]  # fmt: skip
        out += [*_ood_table(res["ood_own"]), "", *_loo_note(res["ood_own"].get("heldout_loo"))]
    for ext in res.get("external") or []:
        out += [f"## Another data set: {ext['data']}", "", *_ood_table(ext), "",
                "Materials that differ only in density:", "",
                *_density_only(ext["density_only"]), ""]  # fmt: skip
    if res.get("lomo"):
        out += ["## Leave-one-material-out", "", *_lomo_table(res["lomo"]), ""]
    return "\n".join(out)
