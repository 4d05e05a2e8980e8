"""RUN/properties.md: the analyze results as markdown tables."""

from __future__ import annotations

import math
from typing import Any

METHOD_NOTES = {
    "trained": "the run's encoder (force-supervised), retrained seeds",
    "pca_tracks": "(a) PCA of the tracks, no force",
    "untrained": "(b) the same encoder, untrained (seeded init)",
    "first_step_pca": "(c) first time step of the tracks only (PCA)",
    "chance": "(d) random latents",
}
LOMO_PROPS = ("size_rel", "density_video_rel", "density_force", "density_force_size")
COLUMNS = (
    ("unseen_size_rho", "size rho (unseen)"),
    ("unseen_density_video_rho", "density rho, video (unseen)"),
    ("unseen_density_force_rho", "density rho, force / latent law (unseen)"),
    ("unseen_density_force_size_rho", "density rho, force / size law (unseen)"),
    ("unseen_force_level_rho", "rho of F/H^2 alone"),
    ("ood_rate_unseen", "OOD rate unseen"),
    ("ood_rate_seen_heldout", "OOD rate seen held-out"),
)


def _f(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _ms(cell: list[float]) -> str:
    mean, std, n = cell
    return "n/a" if n == 0 else f"{_f(mean)} ± {_f(std)} (n={int(n)})"


def _summary_table(summary: dict[str, Any]) -> list[str]:
    lines = ["| method | " + " | ".join(c[1] for c in COLUMNS) + " |",
             "|---" * (len(COLUMNS) + 1) + "|"]  # fmt: skip
    for method, cells in summary.items():
        row = [_ms(cells[k]) for k, _ in COLUMNS]
        lines.append(f"| {method}: {METHOD_NOTES.get(method, '')} | " + " | ".join(row) + " |")
    return lines


def _lomo_table(lomo: dict[str, Any]) -> list[str]:
    lines = [
        f"Leave-one-material-out over {len(lomo['materials'])} materials, seeds {lomo['seeds']}, "
        f"{lomo.get('clips_per_material')} clips per material, "
        f"{lomo.get('epochs')} epochs per run.",
        "",
        "Video estimates scored by their place among the fold's seen materials (lomo.py).",
        "",
        "| method | size rho | density rho, video | density rho, force (latent law) "
        "| density rho, force (size law) |",
        "|---|---|---|---|---|",
    ]
    for method, props in lomo["methods"].items():
        cells = [f"{_f(props[p]['mean'])} ± {_f(props[p]['std'])}" for p in LOMO_PROPS]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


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


def properties_markdown(res: dict[str, Any]) -> str:
    out = [f"# Property estimation: {res['run']}", "",
           "Calibration on the seen-train clips only; rhos are Spearman over the unseen "
           f"materials; mean ± std over seeds (up to {res['seeds']}).", "",
           *_summary_table(res["summary"]), "", "## Materials that differ only in density", "",
           *_density_only(res["density_only"]), ""]  # fmt: skip
    for ext in res.get("external") or []:
        out += [f"## Another data set: {ext['data']}", "", "OOD flag (threshold "
                f"{_f(ext['threshold'])}; OOD = latent distance over it, or tracking failed):", "",
                "| material | OOD rate | latent OOD | tracking failed | median distance |",
                "|---|---|---|---|---|"]  # fmt: skip
        out += [f"| {n} | {_f(r)} | {_f(ext['flag_rate_latent'][n])} | "
                f"{_f(ext['tracking_failed_rate'][n])} | {_f(ext['median_distance'][n])} |"
                for n, r in ext["flag_rate"].items()]  # fmt: skip
        out += ["", "Materials that differ only in density:", "",
                *_density_only(ext["density_only"]), ""]  # fmt: skip
    if res.get("lomo"):
        out += ["## Leave-one-material-out", "", *_lomo_table(res["lomo"]), ""]
    return "\n".join(out)
