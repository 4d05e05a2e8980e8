"""Export for collaborators: one folder with the `.rrd`, PNG figures and a markdown report."""

from __future__ import annotations

import logging
import math
import os
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    check_can_make,
    named_in_final,
    nested,
    output_around,
    read_json_object,
    removed_if_unfinished,
)
from gmvh_core.provenance import code_label, provenance
from workbench import log as L
from workbench.controller import APP_ID, ESTIMATE_DRAWS, Workbench
from workbench.sources import fit_span, fmt
from workbench.state import RETRACKED_DIR

logger = logging.getLogger(__name__)

RRD_NAME, LATENT_PNG, FORCE_PNG = "workbench.rrd", "latent_map.png", "force_fit.png"
REPORT_NAME, SESSION_NAME = "report.md", "session.json"


def write_rrd(bench: Workbench, path: Path) -> Path:
    """The current clip and latent map as a `.rrd` file with the workbench blueprint."""
    from workbench.viewer import RrdFile

    rrd = RrdFile(path, L.blueprint(), APP_ID)
    rec = rrd.start(recording_id=f"export-{bench.current_key()}")
    with bench.lock:  # no GUI event may log into the export meanwhile
        live = bench.rec
        bench.rec = rec
        try:
            bench.log_view(bench.current_key())
        finally:
            bench.rec = live
    return rrd.write()


def _save_figure(fig: Any, path: Path) -> None:
    """A PNG written whole (matplotlib's own write names no file when the disk is full)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")  # (a `matplotlib.figure.Figure`: pyplot holds none)
    atomic_write_bytes(path, buf.getvalue())


def plot_latent_map(bench: Workbench, path: Path) -> bool:
    fig = latent_map_figure(bench)
    if fig is None:
        return False
    _save_figure(fig, path)
    return True


def latent_map_figure(bench: Workbench) -> Any:
    """The latent map as a matplotlib figure (None: the run has no latents), with the clip
    shown ringed and named, as the live map marks it."""
    table = bench.run.latents
    if table is None:
        return None
    from matplotlib.figure import Figure  # (no pyplot: a notebook's backend stays its own)

    i, j = bench.state.axis_pair
    zn = table.z  # (latents.csv's: normalized by the run's calibration)
    colors, radii = L.class_style(table.materials, bench.state.classes())
    fig = Figure(figsize=(6, 5), dpi=120)
    ax = fig.subplots()
    ax.scatter(zn[:, i], zn[:, j], c=colors[:, :3] / 255.0, s=(radii / 0.05) ** 2 * 18)
    unseen = np.array([m in bench.run.unseen for m in table.materials], dtype=bool)
    ax.scatter(
        zn[unseen, i], zn[unseen, j], s=160, facecolors="none", edgecolors="k", label="unseen"
    )
    for m in sorted(set(table.materials)):
        sel = np.array(table.materials) == m
        ax.annotate(m, (zn[sel, i].mean(), zn[sel, j].mean()), fontsize=8)
    key = bench.current_key()
    if key in table.keys:  # (the export is of this clip: where it sits, for the report)
        k = table.keys.index(key)
        ax.scatter([zn[k, i]], [zn[k, j]], s=320, facecolors="none", edgecolors="red",
                   linewidths=2, label=f"this clip: {key}")  # fmt: skip
    for n, (clip, z) in enumerate(sorted(bench.retracked_latents().items())):  # (the live map
        # drew them; the PNG did not)
        ax.scatter([z[i]], [z[j]], s=90, color=np.asarray(L.RETRACKED_COLOR[:3]) / 255.0,
                   marker="D", label="re-tracked here" if n == 0 else None)  # fmt: skip
        if clip in table.keys:
            k = table.keys.index(clip)
            ax.annotate("", (z[i], z[j]), (zn[k, i], zn[k, j]),
                        arrowprops={"arrowstyle": "->", "color": "tab:orange"})  # fmt: skip
    ax.set_xlabel(f"z{i} (normalized)")
    ax.set_ylabel(f"z{j} (normalized)")
    ax.set_title("latent map: colour = size class, marker size = density class")
    for size, rgba in L.SIZE_COLORS.items():  # (legend entries: one per class)
        ax.scatter([], [], color=np.asarray(rgba[:3]) / 255.0, s=60, label=f"size {size}")
    for density, radius in L.DENSITY_RADII.items():
        ax.scatter([], [], color="0.6", s=(radius / 0.05) ** 2 * 18, label=f"density {density}")
    ax.scatter([], [], color=np.asarray(L.UNMARKED_COLOR[:3]) / 255.0, s=60, label="unmarked")
    ax.legend(loc="best", fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def plot_force_fit(bench: Workbench, path: Path) -> str:
    """True vs predicted force of the current clip (or the measured force alone)."""
    from matplotlib.figure import Figure  # (no pyplot: a notebook's backend stays its own)

    clip = bench.run.clip(bench.current_key())
    tracks = bench.tracks_of(clip.key)
    fit, why = bench.fit_of(clip.key, tracks)
    fig = Figure(figsize=(7, 3.5), dpi=120)
    ax = fig.subplots()
    if fit is not None:
        true, pred = fit
        assert tracks is not None  # (a fit is of tracks)
        t = np.linspace(*fit_span(bench.run.model, tracks, clip), len(true))
        ax.plot(t, true, "k-", label="true")
        ax.plot(t, pred, "r-", label="predicted")
        ax.set_ylabel("force (normalized)")
        what = f"MSE {float(np.mean((true - pred) ** 2)):.4f} (normalized)"
    elif clip.meta.has_force:
        force = clip.load_force()
        ax.plot(force.t_s, force.resultant, "k-", label="measured")
        ax.set_ylabel("resultant force (N)")
        what = f"measured force only: {why}"
    else:
        what = "no force recorded"
    ax.set_xlabel("time (s)")
    ax.set_title(f"{clip.key}: {what}")
    if ax.get_legend_handles_labels()[0]:  # (nothing drawn without a force: no legend)
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    _save_figure(fig, path)
    return what


def check_export_folder(folder: Path, sessions_dir: Path, run: Path) -> None:
    """Refuse an export folder whose files an export would replace: the sessions folder, the
    run, a data set, tracks folder or run (or a folder inside one), or a folder holding a file
    of an export's names that no earlier export wrote (there is no workbench.rrd). Other
    files in the folder are kept."""
    folder = Path(folder).expanduser()  # (typed in the panel, no shell expands `~`: a folder
    # of that name was made in the server's working folder)
    if folder.is_symlink() and not folder.exists():  # (it said "File exists", after the run
        # and its model were loaded)
        raise GmvhError(folder, f"the export folder is a symlink to {os.readlink(folder)}, "
                        "which is not there: make that folder, or give another")  # fmt: skip
    target = folder.resolve()
    for other, what in ((sessions_dir, "the sessions folder"), (run, "the run folder")):
        if nested(target, other):
            raise GmvhError(folder, f"an export folder must lie apart from {what} {other}")
    if target.exists() and not target.is_dir():
        raise GmvhError(folder, "the export folder exists and is not a folder")
    around = output_around(target, itself=True)  # never a data set, tracks or run, nor inside
    if around is not None:
        parent, marker, kind = around
        where = "is" if parent == target else f"lies inside {parent},"
        raise GmvhError(folder, f"the export folder {where} {kind} ({marker}): choose a folder "
                        "outside it")  # fmt: skip
    if target.is_dir() and not (target / RRD_NAME).is_file():
        mine = [
            n for n in (LATENT_PNG, FORCE_PNG, REPORT_NAME, SESSION_NAME) if (target / n).exists()
        ]
        if mine:
            mine_s = ", ".join(mine)
            raise GmvhError(folder, f"an export would replace your {mine_s} (no earlier export "
                            f"is there, no {RRD_NAME}): choose another folder")  # fmt: skip
    check_can_make(target, folder, "the export folder")  # (a read-only one named the hidden
    # temporary folder, after the run, model and estimate were loaded)


def _retracked_shown(bench: Workbench) -> dict[str, str]:
    """The session's re-trackings that the workbench shows (one it could not read when the
    session was opened is said in the panel, and left out)."""
    return {k: n for k in bench.state.session.retracked if (n := bench.kept_retracking(k))}


def _copy_retracked(
    bench: Workbench, retracked: dict[str, str], tmp: Path, folder: Path
) -> list[Path]:
    """Re-trackings the export's session names, under their digests (the session file reads
    them as the workbench did), written into the temporary folder `tmp` for each one not in
    `folder` yet: a copy of the session's file, or the tracks shown where that file has gone
    from the sessions folder since (it failed the export, leaving an empty tracks/ folder)."""
    made = []
    for key, name in retracked.items():
        if (folder / name).is_file():
            continue
        target = tmp / name
        target.parent.mkdir(parents=True, exist_ok=True)
        source = bench.state.retracked_path(name)
        if source.is_file():
            atomic_write_bytes(target, source.read_bytes())
        else:
            bench.tracks[key].save(target)
        target.chmod(0o644)
        made.append(target)
    return made


def exported_clip(folder: Path) -> str | None:
    """The clip an earlier export in `folder` shows (its session.json's), or None: no export
    there ("?" for one whose session cannot be read)."""
    if not (folder / RRD_NAME).is_file():
        return None
    try:
        clip = (read_json_object(folder / SESSION_NAME) or {}).get("clip")
    except OSError:
        return "?"
    return str(clip) if clip else "?"


def replaced_note(earlier: str | None) -> str:
    """What an export says of the earlier one it replaced (`exported_clip`'s), or ""."""
    return "" if earlier is None else f" (replacing the export of `{earlier}` there)"


def refuse_damaged(bench: Any, key: str, what: str) -> None:
    """GmvhError when clip `key`'s video does not decode to its end: its recording would hold
    it garbled, as if fine (`what`: "exported", "saved")."""
    problem = bench.video_problem(key)
    if problem is not None:
        raise GmvhError(bench.run.clip(key).video_path, f"{problem}: {key} not {what} (ingest "
                        "or simulate it again, or choose another clip)")  # fmt: skip


def export(bench: Workbench, folder: str | Path) -> Path:
    """Write rrd, figures, report and session into `folder/` (other files there are kept).

    Everything is built in a hidden temporary folder inside `folder` and then renamed into
    place file by file, so each file appears complete or not at all."""
    folder = Path(folder).expanduser()  # (as check_export_folder takes it)
    key = bench.current_key()
    refuse_damaged(bench, key, "exported")
    # (the lock for the whole export: a re-tracking that ended between the .rrd and the report
    # had them describe two sets of tracks)
    with bench.lock, removed_if_unfinished(folder, lambda d: any(d.iterdir())):
        folder.mkdir(parents=True, exist_ok=True)
        with (
            tempfile.TemporaryDirectory(prefix=".export-", dir=folder) as name,
            named_in_final(name, folder),  # (a full disk: the file named in the export folder)
        ):
            tmp = Path(name)
            write_rrd(bench, tmp / RRD_NAME)
            has_map = plot_latent_map(bench, tmp / LATENT_PNG)
            force_note = plot_force_fit(bench, tmp / FORCE_PNG)
            retracked = _retracked_shown(bench)
            shown = replace(bench.state.session, clip=bench.current_key(), retracked=retracked)
            atomic_write_json(tmp / SESSION_NAME, {**shown.to_json(), "provenance": provenance()})
            atomic_write_text(tmp / REPORT_NAME, report(bench, has_map, force_note))
            # (re-trackings first, before the session that names them; all of it is made
            # before anything is put in the export folder)
            moves = [(f, folder / f.parent.name / f.name)
                     for f in _copy_retracked(bench, retracked, tmp, folder)]  # fmt: skip
            for f in sorted(p for p in tmp.iterdir() if p.is_file()):
                f.chmod(0o644)  # for collaborators: readable like any shared file
                moves.append((f, folder / f.name))
            _replace_together(moves, tmp)
    logger.info("exported to %s", folder)
    return folder


def _replace_together(moves: list[tuple[Path, Path]], spare: Path) -> None:
    """Rename each (made, final) pair into place, all or none: a final name that is not a
    file is refused before any, and a rename that fails (a file made immutable) puts back
    the earlier export's files renamed before it (the report and figures of one clip were
    left beside the .rrd of another). `spare`: a folder on the same file system for them."""
    for _, final in moves:
        if final.is_symlink() or (final.exists() and not final.is_file()):
            raise GmvhError(final, f"is there and is not a file: the export writes its "
                            f"{final.name} there (move it away); nothing was exported")  # fmt: skip
    kept: list[tuple[Path, Path]] = []  # (the earlier file, where it was)
    placed: list[Path] = []
    try:
        for n, (made, final) in enumerate(moves):
            final.parent.mkdir(exist_ok=True)
            if final.exists():
                old = spare / f".earlier-{n}"
                os.replace(final, old)
                kept.append((old, final))
            os.replace(made, final)
            placed.append(final)
    except BaseException:
        for final in placed:
            final.unlink(missing_ok=True)
        for old, final in kept:
            os.replace(old, final)
        raise


def report(bench: Workbench, has_map: bool, force_note: str) -> str:
    """A short markdown report: what the run is, the chosen axes, the marks, the notes."""
    from gmvh_core.provenance import code_provenance

    s = bench.state.session
    i, j = bench.state.axis_pair
    key = bench.current_key()
    roi = bench.state.roi_for(key)
    made = code_provenance()
    versions = made["packages"]
    lacks = [*bench.run.warnings, *bench.state.session_warnings, *bench.retrack_warnings,
             *([bench.clip_notes[key]] if key in bench.clip_notes else [])]  # fmt: skip
    if key in bench.tracks:
        name = bench.kept_retracking(key)
        kept = f"kept as `{name}` with the session" if name else "not saved with the session"
        lacks.append(f"the tracks shown for `{key}` are a re-tracking in the workbench ({kept}), "
                     "not the tracks folder's")  # fmt: skip
    lines = [
        f"# gmvh workbench report: {bench.run.run.name}",
        "",
        f"- made by {code_label(made['git_commit'], versions['gmvh'], made.get('git_diff'))} "
        f"(rerun-sdk "
        f"{versions['rerun-sdk']}, viser {versions['viser']})",
        f"- run: `{bench.run.run.resolve()}`",
        f"- data: `{bench.run.dataset.root.resolve()}` ({len(bench.run.dataset.clips)} clips, "
        f"{len(bench.run.dataset.materials)} materials)",
        f"- clip shown: `{key}`, ROI "
        + (f"x {roi[0]}, y {roi[1]}, w {roi[2]}, h {roi[3]} px" if roi else "none")
        + (f": {changed}" if (changed := bench.roi_change(key)) else ""),
        *([f"- the clip's {facts}"] if (facts := bench.clip_facts.get(key)) else []),
        *([f"- latent axes: z{i} (right) and z{j} (up)"] if has_map else []),
        f"- unseen materials: {', '.join(sorted(bench.run.unseen)) or 'none'}",
        "",
        "## What this export holds",
        "",
        f"- `{RRD_NAME}`: the clip shown (video, tracked points, forces) and the latent map, "
        f"with the workbench's layout: open it with `rerun {RRD_NAME}` (a viewer of "
        f"rerun-sdk {versions['rerun-sdk']})",
        *([f"- `{LATENT_PNG}`: the latent map on the axes above"] if has_map else []),
        f"- `{FORCE_PNG}`: the clip's force, true and predicted",
        f"- `{SESSION_NAME}`: the session (clip, ROIs, axes, marks, notes); to open it, copy it "
        "into a sessions folder as NAME.json"
        + (
            f" (with the `{RETRACKED_DIR}/` folder beside it, which holds its re-trackings)"
            if _retracked_shown(bench)  # (what the exported session names, and tracks/ holds)
            else ""
        )
        + " and run `gmvh workbench RUN --session NAME`",
        "",
        *(
            ["## Missing from this view, and warnings", "", *(f"- {m}" for m in lacks), ""]
            if lacks
            else []
        ),
        "## Latent map",
        "",
        f"![latent map]({LATENT_PNG})" if has_map else "_no latents in this run_",
        "",
        _ranking_table(bench) if has_map else "",
        *_estimate_lines(bench, key),
        "## Force fit",
        "",
        f"![force fit]({FORCE_PNG})",
        "",
        force_note,
        "",
        "(The force is in the model's normalized units: the true curve scaled to [-1, 1] over "
        "its clip, or over the data set, as the run was trained, and the predicted one the "
        "model's output in those units; the MSE is the mean squared difference of the two.)",
        "",
        "## Class marks",
        "",
        "Each class is the session's mark where it has one, else the catalog's. Materials "
        "held out of training (unseen) take no part in the axis-pair ranking.",
        "",
        "| material | size | density | marked in this session |",
        "|---|---|---|---|",
        *(
            f"| {m}{' (held out)' if m in bench.run.unseen else ''} | {c[0]} | {c[1]} | "
            f"{_marked(s, m)} |"
            for m, c in _marks(bench)
        ),
        "",
        "## Notes",
        "",
        s.notes.strip() or "_none_",
        "",
    ]
    return "\n".join(lines)


def _estimate_lines(bench: Workbench, key: str) -> list[str]:
    """The clip shown's size and density estimate, video alone (bench.clip_estimate), as a
    section of the report: what `gmvh estimate` would give from the same latent."""
    got = bench.clip_estimate(key)
    if got is None:
        return []
    est, source = got
    lines = ["## Estimate of the clip shown (video alone)", ""]
    from gmvh_core.analysis.estimate import unknown_notes

    props = {"size": est.size, "density_video": est.density_video}
    why = unknown_notes(bench.calibration, props)  # (one there: clip_estimate gave an estimate)
    for label, prop in (("size", "size"), ("density (video alone)", "density_video")):
        iv = props[prop]
        if iv is None:  # (why, in gmvh estimate's words)
            lines.append(f"- {label}: not available ({why[prop]})")
            continue
        rel = "" if math.isnan(iv.relative) else f", {iv.relative:.2f} of the seen range"
        lines.append(f"- {label}: {iv.value:.3f} (90% {iv.lo:.3f}..{iv.hi:.3f}) {iv.unit}{rel}")
    for name, vals in est.extra.items():
        v, lo, hi = (f"{x:#.4g}".rstrip(".") for x in vals)  # (as gmvh estimate prints them)
        lines.append(f"  - {name}: {v} (90% {lo}..{hi})")
    if est.interval_note:
        lines.append(f"  - note: {est.interval_note}")
    near = ", ".join(f"{n} ({d:.2f})" for n, d, _ in est.nearest)
    lines.append(f"- nearest seen materials (calibrated on): {near}")
    material = key.split("/")[0]
    if material in set(bench.calibration.ref_materials):  # (not "not unseen": another
        # data set's clip of a material the run never saw is not one the calibration took)
        lines.append(f"- `{material}` is a seen material: the calibration was fit on its "
                     "clips, so this estimate is no test of the model (an unseen one's "
                     "is)")  # fmt: skip
    lines += [
        f"- from {source}, with the run's calibration ({ESTIMATE_DRAWS} bootstrap draws over "
        "the seen materials, seed 0); log_mm and log_kg_m3 are natural logs of "
        "mm and kg/m^3, class the classes' ranks 0, 1, 2. No out-of-distribution score here "
        "and no density from a force: `gmvh estimate RUN --video VIDEO [--force F]` gives them",
        "",
    ]
    return lines


def _marks(bench: Workbench) -> list[tuple[str, tuple[str, str]]]:
    """Class marks of the materials in this data set (not the whole catalog)."""
    present = set(bench.run.dataset.materials)
    return [(m, c) for m, c in sorted(bench.state.classes().items()) if m in present]


def _marked(session: Any, material: str) -> str:
    """Which of a material's classes the session marked (the rest are the catalog's)."""
    which = [what for what, marks in (("size", session.size_class),
             ("density", session.density_class)) if material in marks]  # fmt: skip
    return " and ".join(which) or "no"


def _ranking_table(bench: Workbench) -> str:
    if not bench.ranking:
        return ""
    by = "the class marks (the session's over the catalog's)" if bench.ranked_by == "marks" \
        else ("`gmvh embed` (its axis_pairs.json: by the catalog's sizes and densities, or "
              "by the marks it was given)")  # fmt: skip
    rows = [
        f"Axis pairs ranked by {by}:",
        "",
        "| pair | score | size rho (LOO) | density rho (LOO) | size rho (in-sample) | "
        "density rho (in-sample) |",
        "|---|---|---|---|---|---|",
    ]
    rows += [
        f"| z{p.i}/z{p.j} | {fmt(p.score, '.2f')} | {fmt(p.size_loo)} | {fmt(p.density_loo)} | "
        f"{fmt(p.size_rho)} | {fmt(p.density_rho)} |"
        for p in bench.ranking[:6]
    ]
    against = "their classes" if bench.ranked_by == "marks" else (
        "their sizes and densities (or the classes `gmvh embed` was given)")  # fmt: skip
    rows += ["", f"(rho: Spearman's rank correlation of the materials' places along the pair "
             f"with {against}; LOO places each material by a fit on the others, as a new "
             "material meets it; in-sample fits on all; the score is the mean of the LOO "
             "ones.)"]  # fmt: skip
    return "\n".join(rows) + "\n"
