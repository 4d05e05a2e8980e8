"""`OUT/REPORT.md` of a whole study: our numbers beside the paper's, stage timings, estimates.

Reads only what the stages wrote (metrics.json, properties.md, estimates.json, pipeline.json);
the paper's numbers come from `paper_reference.toml` (the paper's text, not our results).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    atomic_dir,
    atomic_write_text,
    held_by,
    json_loads,
    output_around,
    read_json,
    short,
)
from gmvh_core.provenance import this_code

PAPER_REFERENCE = Path(__file__).with_name("paper_reference.toml")
MODEL_NAMES = {
    "if": "IF (one frame -> force)",
    "vf": "VF (raw video -> force)",
    "points": "tracked points -> force",
    "points_path": "tracked points + motion path -> force (not the paper's)",
    "points_paper": "tracked points -> force (the paper's model, no motion path)",
    "material_mean": "label oracle: the material's mean training curve",
    "mean_curve": "floor: the mean training curve for every clip",
}
OTHER_POINTS = ("points_path", "points_paper")  # the comparison's other points row (one of)


def has_other_points(rows: Any) -> bool:
    """Whether any of the comparison's `rows` (model -> scores) has the other points row."""
    return any(set(OTHER_POINTS) & set(row) for row in rows)


def shown_as(model: str, row: dict[str, Any]) -> str:
    """What a comparison row is: the main run's points are the path's where the paper's model
    is the other row (MODEL_NAMES' key)."""
    return "points_path" if model == "points" and "points_paper" in row else model


# the paper_reference.toml row of each comparison row the paper has
PAPER_ROWS = {"if": "IF", "vf": "VF", "points": "points", "points_paper": "points"}


def made_by(rec: dict[str, Any]) -> list[str]:
    """The code a report's numbers were made with, from its JSON's provenance (a markdown
    report named none: only its JSON did), as a paragraph; none without a record."""
    prov = rec.get("provenance") or {}
    commit, diff = prov.get("git_commit"), prov.get("git_diff")
    if not commit:
        return []
    changes = f" (its uncommitted changes: `{diff}`)" if diff else ""
    return [f"Made by gmvh at commit `{commit}`{changes}.", ""]


def classifier_epochs(c: dict[str, Any]) -> str:
    """'N epochs (stopped by validation)' or 'N epochs (the cap)'; metrics before these keys."""
    if c.get("epochs") is None:  # (absent before these keys; null: the run's history.json gone)
        return "an unrecorded number of epochs"
    why = "stopped by validation" if c.get("stopped_early") else "the cap"
    return f"{c['epochs']} epochs ({why})"


def classifier_input_text(c: dict[str, Any]) -> str:
    """How the classifier saw the force (metrics before session 29 recorded none: it was
    scaled per clip, without branch norms)."""
    if "force_norm" not in c:
        return "force scaled per clip, no branch norms (its force went unused)"
    norms = "branch norms" if c.get("branch_norm") else "no branch norms"
    return (
        f"force scaled {'per clip' if c['force_norm'] == 'clip' else 'over the data set'}, {norms}"
    )


def classifier_pairs_text(c: dict[str, Any]) -> str:
    """How the classifier's hidden layer orders the seen materials (evaluate's `pairs`)."""
    size = c.get("latent_dim")
    pairs = c.get("pairs")
    if pairs is None:
        return f"its hidden layer (size {size}) was not ranked (metrics written before that)"
    best = pairs.get("best")
    if best is None:
        return f"its hidden layer (size {size}) could not be ranked: {pairs.get('why_none')}"

    def rho(key: str) -> str:
        v = best.get(key)
        return "n/a" if v is None else f"{v:.2f}"

    return (
        f"its hidden layer (size {size}), ranked as the main latent is: the best pair "
        f"z{best['i']},z{best['j']} orders the seen materials by size with Spearman "
        f"{rho('size_rho')} (leave one material out {rho('size_loo')}) and by density "
        f"{rho('density_rho')} ({rho('density_loo')})"
    )


def paper_reference() -> dict[str, Any]:
    return tomllib.loads(PAPER_REFERENCE.read_text())


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _load(path: Path) -> Any:
    """A stage's JSON output (None where missing), or a GmvhError naming the file."""
    return read_json(path) if path.is_file() else None


def comparison_section(
    metrics: dict[str, Any], paper: dict[str, Any], side_by_side: bool = True
) -> list[str]:
    lines = ["## Force prediction: ours beside the paper", ""]
    comp = metrics.get("comparison")
    if not comp:
        main = metrics.get("main", {})
        return lines + [
            f"Baselines not run. Tracked points: test MSE {_fmt(main.get('test_mse'))}"
            f", unseen MSE {_fmt(main.get('unseen_mse'))}.",
            "",
        ]
    pm = paper["mse"]
    for norm, row in comp.items():
        lines += [
            f"Force scaled to [-1, 1] **per {'clip' if norm == 'clip' else 'data set'}**:",
            "",
            "| method | test MSE | unseen MSE | test / IF | unseen / IF | train min | "
            "ms/case | paper test | paper unseen | paper test / IF | paper unseen / IF |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        ref = pm["IF"]
        for model in ("if", "vf", "points", *OTHER_POINTS):
            if model in OTHER_POINTS and model not in row:  # (studies evaluated before
                continue  # the other points row have none)
            s = row[model]
            shown = shown_as(model, row)  # (the path has no paper numbers)
            cols = " | n/a | n/a | n/a | n/a |"
            if shown in PAPER_ROWS:
                p = pm[PAPER_ROWS[shown]]
                cols = (f" | {p['test']} | {p['unseen']} | {p['test'] / ref['test']:.3f}"
                        f" | {p['unseen'] / ref['unseen']:.3f} |")  # fmt: skip
            lines.append(
                f"| {MODEL_NAMES[shown]} | {_fmt(s.get('test_mse'))} | {_fmt(s.get('unseen_mse'))}"
                f" | {_fmt(s.get('test_ratio_to_if'), 3)} | {_fmt(s.get('unseen_ratio_to_if'), 3)}"
                f" | {_fmt(s.get('train_minutes'), 2)} | {_fmt(s.get('ms_per_case'), 2)}" + cols
            )
        floor = row.get("mean_curve")
        if floor:
            lines.append(
                f"| {MODEL_NAMES['mean_curve']} | {_fmt(floor.get('test_mse'))}"
                f" | {_fmt(floor.get('unseen_mse'))} | {_fmt(floor.get('test_ratio_to_if'), 3)}"
                f" | {_fmt(floor.get('unseen_ratio_to_if'), 3)} | 0 | 0 | n/a | n/a | n/a | n/a |"
            )
        oracle = row.get("material_mean")  # absent in studies evaluated before it existed
        if oracle:
            lines.append(
                f"| {MODEL_NAMES['material_mean']} | {_fmt(oracle.get('test_mse'))} | n/a"
                f" | {_fmt(oracle.get('test_ratio_to_if'), 3)} | n/a | 0 | 0"
                " | n/a | n/a | n/a | n/a |"
            )
        lines.append("")
    lines += [
        "MSE in units of the scaled force, the mean over the clips; compare rows within one "
        "scaling only. Train min: "
        "the epoch loop's wall time (frame decoding, caching and tracking not included). The "
        "main points run trains in the study's train stage; every other row trains inside "
        + (
            "`gmvh evaluate`, which the study ran beside embed and analyze with half the torch "
            "threads each: those minutes and ms/case are measured under more load. "
            if side_by_side
            else "`gmvh evaluate`, which the study ran on its own. "
        )
        + "ms/case: the model alone on one clip (no decoding or tracking).",
        "",
    ]
    if has_other_points(comp.values()):
        lines += [PATH_NOTE, ""]
    return lines


PATH_NOTE = (
    "The motion path (not the paper's; `gmvh train --motion-path C`) adds to the decoder's "
    "curve a term read from the tracked motion around each step: the paper's decoder sees only "
    "the 4-D latent, a code of the whole clip, which cannot say when in the clip the force "
    "rises and falls. The comparison trains the points both with it and without it on the same "
    "split; the study's latent analysis reads the main run's latent (docs/RESULTS.md)."
)


def mean_sd(row: dict[str, Any], part: str) -> str:
    """'mean ± sd' of a `comparison_inits` row's MSEs on `part` (test, unseen); n/a without."""
    mean, sd = row.get(f"{part}_mse_mean"), row.get(f"{part}_mse_sd")
    return "n/a" if mean is None else f"{mean:.4f} ± {sd:.4f}"


def diverged_trainings(metrics: dict[str, Any]) -> list[str]:
    """Each training of metrics.json that diverged (a loss not a number: it stopped there and
    is scored at its best finite epoch), named as `what at epoch N`. Metrics made before the
    field name none."""

    def at(entry: Any) -> Any:
        return entry.get("diverged_at_epoch") if isinstance(entry, dict) else None

    found = []
    main = metrics.get("main") or {}
    if main_at := at(main):  # (its own comparison row and sweep size are the same training)
        found.append(f"the tracked points model at epoch {main_at}")
    for norm, row in (metrics.get("comparison") or {}).items():
        for model, entry in row.items():
            if at(entry) and not (main_at and model == "points"
                                  and norm == main.get("force_norm")):  # fmt: skip
                found.append(f"{model} (force scaled per {norm}) at epoch {at(entry)}")
    block = metrics.get("comparison_inits") or {}
    for model, row in (block.get("models") or {}).items():
        for j, epoch in enumerate(row.get("diverged_at_epoch") or []):
            if epoch and j > 0:  # (the first is the comparison's training, named above)
                found.append(f"{model} training {j + 1} of {block.get('inits')} at epoch {epoch}")
    if at(metrics.get("classifier")):
        found.append(f"the classifier at epoch {at(metrics['classifier'])}")
    for size, entry in (metrics.get("latent_sweep") or {}).items():
        if at(entry) and not (main_at and str(main.get("latent_dim")) == size):
            found.append(f"latent size {size} at epoch {at(entry)}")
    return found


def diverged_note(metrics: dict[str, Any]) -> str | None:
    """A warning paragraph naming `diverged_trainings` (None: none diverged)."""
    found = diverged_trainings(metrics)
    if not found:
        return None
    return (
        "**Diverged** (a loss not a number; each stopped there and is scored at its best "
        f"finite epoch, so its numbers are of a model trained less): {'; '.join(found)}."
    )


def inits_section(metrics: dict[str, Any]) -> list[str]:
    """`--inits N`: each model trained N times; one training's ratio is part luck."""
    block = metrics.get("comparison_inits")
    if not block:
        return []
    n, rows = block["inits"], block["models"]
    lines = [
        f"### {n} trainings of each model (force scaled per "
        f"{'clip' if block['force_norm'] == 'clip' else 'data set'})",
        "",
        f"IF, VF and the points (both points rows where there are two) trained {n} times each "
        "on the same split (training seeds "
        f"{', '.join(str(v) for v in block['seeds'])}): the mean ± sd of their MSEs (population "
        "sd), and the ratios to IF's of the means and of the MSE of their mean predicted curve "
        "(the ensemble; its MSEs are in `run/report.md`).",
        "",
        "| method | test MSE (mean ± sd) | unseen MSE (mean ± sd) | test / IF, mean | "
        "test / IF, ensemble | unseen / IF, mean | unseen / IF, ensemble |",
        "|---|---|---|---|---|---|---|",
    ]
    for model in ("if", "vf", "points", *OTHER_POINTS):
        if model not in rows:  # (the other points row: trained as often since 24 Dec)
            continue
        r = rows[model]
        lines.append(
            f"| {MODEL_NAMES[shown_as(model, rows)]} | {mean_sd(r, 'test')}"
            f" | {mean_sd(r, 'unseen')}"
            f" | {_fmt(r.get('test_mse_mean_ratio_to_if'), 3)}"
            f" | {_fmt(r.get('ensemble_test_mse_ratio_to_if'), 3)}"
            f" | {_fmt(r.get('unseen_mse_mean_ratio_to_if'), 3)}"
            f" | {_fmt(r.get('ensemble_unseen_mse_ratio_to_if'), 3)} |"
        )
    return [*lines, ""]


def sweep_section(metrics: dict[str, Any], paper: dict[str, Any]) -> list[str]:
    sweep = metrics.get("latent_sweep")
    if not sweep:
        return []
    lines = [
        "## Latent size sweep (validation MSE)",
        "",
        "| latent size | ours | paper |",
        "|---|---|---|",
    ]
    for size, entry in sweep.items():
        lines.append(
            f"| {size} | {_fmt(entry.get('val_mse'))} | {_fmt(paper['latent_sweep'].get(size))} |"
        )
    return lines + [""]


def _ood_cell(e: dict[str, Any]) -> str:
    """score / threshold and its inputs (older estimates: latent distance / threshold)."""
    sc = e.get("ood_score")
    if not sc:
        return f"{_fmt(e.get('ood_distance'), 2)} / {_fmt(e.get('ood_threshold'), 2)}"
    return f"{_fmt(sc['score'], 2)} / {_fmt(sc['threshold'], 2)}, {sc['inputs']}"


def estimates_section(estimates: dict[str, Any] | None, catalog: Any) -> list[str]:
    if not estimates:
        return []
    lines = [
        "## Estimates from single clips",
        "",
        "| case | true size mm | size mm [90%] | true density | density, video [90%] | "
        "density, force [90%] | OOD (score / threshold, inputs; too few live tracks) "
        "| nearest seen |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, entry in estimates.items():
        e = entry["estimate"]
        extra = e.get("extra", {})

        def iv(key: str, extra: dict[str, Any] = extra) -> str:
            v = extra.get(key)
            if not v:
                return "n/a"
            lo, hi = ("n/a" if b is None else f"{b:.3g}" for b in v[1:3])  # (no finite draw)
            return "n/a" if v[0] is None else f"{v[0]:.3g} [{lo}, {hi}]"

        material = name.rsplit("-", 1)[0]
        m = catalog.materials.get(material) if catalog is not None else None
        near = ", ".join(f"{n[0]} ({n[2]})" for n in e.get("nearest", [])[:3])
        lines.append(
            f"| {name} | {_fmt(m.size_mm if m else None, 2)} | {iv('size_mm')} | "
            f"{_fmt(m.density_kg_m3 if m else None, 0)} | {iv('density_video_kg_m3')} | "
            f"{iv('density_force_kg_m3')} | {'**yes**' if e.get('ood') else 'no'} "
            f"({_ood_cell(e)}; "
            f"{'yes' if e.get('tracking_failed') else 'no'}) | {near} |"
        )
    lines += [
        "",
        "Each clip's score and threshold are in scales made with the clip itself: every part "
        "of the score is divided by a quantile of it over the held-out seen clips and this "
        "clip (full conformal), so the threshold differs a little from clip to clip and from "
        "the one in the calibration's own summary (docs/FORMAT.md, `ood_score`).",
        "",
        "Commands: " + "; ".join(f"`{v['command']}`" for v in estimates.values()),
        "",
    ]
    return lines


def stage_commits(s: dict[str, Any]) -> str:
    """The code a stage's runs were: each commit with the seconds its runs took, the most
    first (`a1b2c3d` 2100.4 s, `e4f5a6b` 3.1 s), so that a resumed study's quick check of
    finished outputs is not read as the code that made them. A pipeline.json from before
    the runs were listed names its last run's commit alone."""
    seconds: dict[str, float] = {}
    for run in s.get("history") or []:
        c = f"`{run.get('commit') or 'n/a'}`"
        if run.get("git_diff"):  # (two changed trees of one commit are two codes)
            c += f" (changes `{run['git_diff']}`)"
        if run.get("commit") == "unknown" and run.get("gmvh"):  # (no checkout: its version)
            c = f"gmvh {run['gmvh']} (commit unknown)"
        seconds[c] = seconds.get(c, 0.0) + float(run.get("seconds") or 0.0)
    if not seconds:
        return f"`{s.get('commit', 'n/a')}` (last run)"
    ranked = sorted(seconds.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{c} {v:.1f} s" for c, v in ranked)


def timing_section(state: dict[str, Any]) -> list[str]:
    lines = [
        "## Stage timings (this machine)",
        "",
        "A stage run again after it finished only checks its outputs (seconds of the last run); "
        "the total is the work done, including runs that were interrupted (killed runs, which "
        "could not record their time, are not in it).",
        "",
        "| stage | seconds (all runs) | seconds (last run) | runs | interrupted runs | "
        "code (commit, seconds of its runs) |",
        "|---|---|---|---|---|---|",
    ]
    for name, s in state.get("stages", {}).items():
        lines.append(
            f"| {name} | {s.get('seconds_total')} | {s.get('seconds_last')} | {s.get('runs')} | "
            f"{s.get('interrupted_runs', 0)} | {stage_commits(s)} |"
        )
    side = state.get("side_by_side")
    if side:
        lines += [
            "",
            "These branches ran side by side, each in its own process sharing the cores (their "
            "seconds overlap in wall time): "
            + "; ".join(" -> ".join(b) for b in side)
            + " (their output: `logs/<stage>.log`).",
        ]
    return lines + [""]


def _catalog(data: Path) -> Any:
    from gmvh_core.catalog import load_catalog

    path = data / "catalog.toml"
    return load_catalog(path) if path.is_file() else None


def study_command(state: dict[str, Any], out: Path) -> str:
    """The `gmvh reproduce` command line of the study in `state` (options that differ from the
    preset's defaults are spelled out)."""
    from gmvh_core.presets import PRESETS, STUDY_FLAGS, study_before

    preset = str(state.get("preset"))
    cfg = state.get("config", {})
    argv = ["gmvh", "reproduce", "--preset", preset]
    default = PRESETS.get(preset)
    for key in ("clips", "seed", "workers", "executor"):
        if key in cfg and (default is None or cfg[key] != getattr(default, key)):
            argv += [f"--{key}", str(cfg[key])]
    frames = cfg.get("sim_frames")
    if frames is not None and (default is None or frames != default.sim_frames):
        argv += ["--frames", str(frames)]
    if cfg.get("baselines") is False and (default is None or default.baselines):
        argv.append("--skip-baselines")
    for key, before in study_before(cfg).items():  # (absent in studies from before the
        value = cfg.get(key, before)  # setting)
        if value != (getattr(default, key) if default is not None else before):
            argv += [STUDY_FLAGS[key], str(value)]
    # (`gmvh publish .` names the folder, not ''; a symlink to the study keeps its own name)
    return shlex.join([*argv, "--out", Path(os.path.abspath(out)).name])


def write_report(out: Path, state: dict[str, Any]) -> Path:
    """Write `out/REPORT.md` from the stage outputs under `out` (a GmvhError naming the study
    when one of them lacks what the report reads: a file from another tool or version)."""
    try:
        return _write_report(out, state)
    except (KeyError, TypeError, AttributeError, IndexError) as exc:
        raise GmvhError(out, f"a stage's output lacks what REPORT.md reads ({exc!r}): run "
                        "the stage again") from None  # fmt: skip


def _write_report(out: Path, state: dict[str, Any]) -> Path:
    paper = paper_reference()
    run = out / "run"
    metrics = _load(run / "metrics.json") or {}
    cfg = state.get("config", {})
    lines = [
        f"# gmvh study `{state.get('preset')}`",
        "",
        f"Written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by {this_code()}; "
        f"made again by `{study_command(state, out)}`. Data: simulated "
        "(pymunk 2-D probe drag), "
        f"{len(cfg.get('seen', []))} seen + {len(cfg.get('unseen', []))} unseen materials "
        f"x {cfg.get('clips')} clips; extra (estimate only): "
        f"{', '.join(cfg.get('extra', [])) or 'none'}.",
        "",
        "Every number below is what the code printed in this run; the paper's columns are "
        "from its text (`gmvh_core/paper_reference.toml`).",
        "",
    ]
    lines += timing_section(state)
    lines += comparison_section(metrics, paper, bool(state.get("side_by_side")))
    if (note := diverged_note(metrics)) is not None:
        lines += [note, ""]
    lines += inits_section(metrics)
    if "classifier" in metrics:
        c = metrics["classifier"]
        lines += [
            "## Classifier baseline (video + force -> material)",
            "",
            f"Test accuracy {_fmt(c.get('test_accuracy'), 3)} (chance "
            f"{_fmt(c.get('chance'), 3)}) after {classifier_epochs(c)}; "
            f"{classifier_input_text(c)}; {classifier_pairs_text(c)}.",
            "",
        ]
    lines += sweep_section(metrics, paper)
    props = run / "properties.md"
    if props.is_file():
        lines += [
            "## Property estimation (from `gmvh analyze`)",
            "",
            props.read_text().replace("\n# ", "\n### "),
            "",
        ]
    lines += estimates_section(_load(out / "estimates.json"), _catalog(out / "data"))
    lines += ["Details: `run/report.md`, `run/properties.md`, `run/figures/`, `export/`.", ""]
    lines += [SOURCES_MARK + json.dumps(_source_digests(out), sort_keys=True) + " -->", ""]
    return atomic_write_text(out / "REPORT.md", "\n".join(lines))


# the last line of REPORT.md (a comment, not shown): the files it describes, by content, so
# that `gmvh publish` of a copy (`cp -r` gives every file a new time) is not refused as stale
SOURCES_MARK = "<!-- gmvh report sources: "


def _report_sources(out: Path) -> list[str]:
    """What REPORT.md describes: the files published beside it, and the run's checkpoints."""
    pairs = [src for src, _ in PUBLISHED_FILES]
    for folder, pattern, _ in PUBLISHED_GLOBS:
        pairs += [f"{folder}/{p.name}" for p in sorted((out / folder).glob(pattern))]
    skip = ("REPORT.md", "pipeline.json")  # (the stages' record comes after it)
    return [n for n in [*pairs, "run/checkpoints/best.pt", "run/checkpoints/last.pt"]
            if n not in skip]  # fmt: skip


def _source_digests(out: Path) -> dict[str, str]:
    import hashlib

    from gmvh_core.io import feed_file

    digests = {}
    for name in _report_sources(out):
        if (out / name).is_file():
            h = hashlib.sha1(usedforsecurity=False)
            if name == "run/config.json":  # (less where its folders lie: a moved study's
                h.update(_config_less_places(out / name))  # `train --resume` repoints it)
            else:
                feed_file(h, out / name)
            digests[name] = h.hexdigest()
    return digests


PLACES = ("data", "tracks", "cache_dir")  # a run config's folders, repointed when it moves


def _config_less_places(path: Path) -> bytes:
    try:
        cfg = json_loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return path.read_bytes() if path.is_file() else b""
    if isinstance(cfg, dict):
        cfg = {k: v for k, v in cfg.items() if k not in PLACES}
    return json.dumps(cfg, sort_keys=True).encode()


def _recorded_sources(report: Path) -> dict[str, str] | None:
    """The digests REPORT.md's last line records, or None (a report from before they were)."""
    try:
        lines = report.read_text(encoding="utf-8").splitlines()[-3:]
    except UnicodeDecodeError:
        return None  # (not a report gmvh wrote: the times decide)
    for line in reversed(lines):
        if line.startswith(SOURCES_MARK) and line.endswith(" -->"):
            try:
                rec = json_loads(line[len(SOURCES_MARK) : -len(" -->")])
            except ValueError:
                return None
            return rec if isinstance(rec, dict) else None
    return None


# what `publish_study` copies: (path under the study folder, path in the published folder)
PUBLISHED_FILES = (
    ("REPORT.md", "REPORT.md"),
    ("pipeline.json", "pipeline.json"),
    ("estimates.json", "estimates.json"),
    ("run/metrics.json", "metrics.json"),
    ("run/properties.json", "properties.json"),
    ("run/properties.md", "properties.md"),
    ("run/report.md", "run-report.md"),
    ("run/axis_pairs.json", "axis_pairs.json"),
    ("run/calibration.json", "calibration.json"),
    ("run/split.json", "split.json"),
    ("run/config.json", "config.json"),
    ("run/provenance.json", "provenance.json"),
)
PUBLISHED_GLOBS = (
    ("run/figures", "*.png", "figures"),
    ("export", "*.png", "export"),
    ("export", "report.md", "export"),
    ("export", "session.json", "export"),
    ("export/tracks", "*.npz", "export/tracks"),  # (the re-trackings its session names)
)
# the export's Rerun recording is not published (it holds the video frames: megabytes), so the
# export report's line that opens it names where it stays
RRD_LINE = re.compile(  # the export report's line on its recording (and an older export's)
    r"^(?:- `workbench\.rrd`: .*: open it with|Open `workbench\.rrd` with) `rerun "
    r"workbench\.rrd`(.*)$",
    re.M,
)


def _check_report_is_newest(out: Path) -> None:
    """REPORT.md is the study's last file: one of the files published beside it, or the run's
    checkpoint, written after it (`gmvh train --resume`, `gmvh embed RUN --pair`, ... run on
    the study since) would be published with a report that does not describe it."""
    recorded = _recorded_sources(out / "REPORT.md")
    names = [n for n in _report_sources(out) if (out / n).is_file()]
    if recorded is not None:  # (by content: a copy's files all have new times)
        now = _source_digests(out)
        later = [n for n in names if now.get(n) != recorded.get(n)]
        # a file it describes removed since: its numbers would be published without the file
        # they are from (not the checkpoints, which are not published: removed to save room,
        # they change no number)
        gone = [n for n in recorded if n not in now and not n.startswith("run/checkpoints/")]
        if gone:
            raise GmvhError(out / "REPORT.md", f"describes {', '.join(sorted(gone)[:3])}"
                            f"{f' (+{len(gone) - 3} more)' if len(gone) > 3 else ''}, removed "
                            "since it was written: run `gmvh reproduce` again with the study's "
                            "flags to write them and the report anew, then publish")  # fmt: skip
    else:
        report_time = (out / "REPORT.md").stat().st_mtime
        later = [n for n in names if (out / n).stat().st_mtime > report_time]
    if later:  # (a corrupt metrics.json was "a command ran on the study after it")
        raise GmvhError(out / "REPORT.md", f"older than {', '.join(later[:3])}"
                        f"{f' (+{len(later) - 3} more)' if len(later) > 3 else ''} (written or "
                        "changed after it: a command ran on the study, or the file was edited): "
                        "run `gmvh reproduce` again with the study's flags to write it anew, then "
                        "publish")  # fmt: skip


# every stage of `gmvh reproduce` / `gmvh demo` (workbench/demo.py), in order
STUDY_STAGES = ("simulate", "track", "train", "evaluate", "embed", "analyze", "estimate",
                "workbench-export")  # fmt: skip


def read_pipeline_state(path: Path) -> dict[str, Any]:
    """A study's `pipeline.json`: an object whose 'config' and 'stages' (of objects) are
    objects, or a GmvhError naming the file."""
    state = read_json(path)
    stages = state.get("stages", {}) if isinstance(state, dict) else None
    if (
        not isinstance(state, dict)
        or not isinstance(state.get("config", {}), dict)
        or not isinstance(stages, dict)
        or not all(isinstance(v, dict) for v in stages.values())
    ):
        raise GmvhError(path, "not a gmvh pipeline record (an object with 'config' and 'stages')")
    for name, entry in stages.items():  # (a hand-edited "runs": "x" read as finished, and a
        # later stage's `+= 1` a traceback after the stage had run)
        for key, (kinds, word) in STAGE_FIELDS.items():
            value = entry.get(key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, kinds)):
                raise GmvhError(path, f"stages.{name}.{key} is {short(repr(value))}, not "
                                f"{word} (a gmvh pipeline record: do not edit it by "
                                "hand)")  # fmt: skip
        if not all(isinstance(h, dict) for h in entry.get("history") or []):
            raise GmvhError(path, f"stages.{name}.history holds a non-object (a gmvh pipeline "
                            "record: do not edit it by hand)")  # fmt: skip
    return state


# a stage entry's fields `_run_stage` adds to: (their types, what the error calls them)
STAGE_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "runs": ((int,), "a count"), "interrupted_runs": ((int,), "a count"),
    "seconds_total": ((int, float), "seconds"), "seconds_last": ((int, float), "seconds"),
    "history": ((list,), "a list"), "last_run": ((str,), "a word"),
}  # fmt: skip


def publish_study(out: Path, dest: Path) -> Path:
    """Copy a finished study's report, numbers and figures from `out` into a new folder `dest`
    (for committing beside the code), with a README naming the command and each stage's
    commit. The folder appears complete or not at all; an existing `dest` is never touched."""
    out, dest = Path(out), Path(dest)
    if not out.is_dir():
        raise GmvhError(
            out,
            "a file, not a study folder: publish the folder that `gmvh reproduce --out` wrote"
            if out.exists()
            else "study folder not found",
        )
    if not (out / "pipeline.json").is_file():
        what = "a training run" if (out / "config.json").is_file() else "a folder"
        raise GmvhError(out, f"{what}, not a study (no pipeline.json): publish the folder that "
                        "`gmvh reproduce --out` (or `gmvh demo --out`) wrote")  # fmt: skip
    if dest.is_symlink() and not dest.exists():
        raise GmvhError(dest, "a symlink to a place that is not there: publish into a new folder")
    if (dest.exists() and not dest.is_dir()) or any(
        p.exists() and not p.is_dir() for p in dest.resolve().parents
    ):  # (it said "File exists")
        raise GmvhError(dest, "already exists, or lies under a file: publish into a new folder")
    if out.resolve() in dest.resolve().parents or dest.resolve() == out.resolve():
        raise GmvhError(dest, f"publish outside the study {out}, into a new folder")
    for parent in dest.resolve().parents:  # (a study, or a publication: both hold it)
        if (parent / "pipeline.json").is_file():
            raise GmvhError(dest, f"lies inside {parent}, a study or a published one: publish "
                            "into a folder of its own")  # fmt: skip
    around = output_around(dest.resolve())  # (it was written into a run, a data set, one of
    # its clips or a tracks folder, whose next command then skipped or mixed it)
    if around is not None:
        raise GmvhError(dest, f"lies inside {around[0]}, {around[2]} ({around[1]}): publish "
                        "into a folder of its own")  # fmt: skip
    if (writer := held_by(out)) is not None:  # (published while a stage rewrote its files)
        raise GmvhError(out, f"{writer} is writing this study now: publish it when that ends")
    state = read_pipeline_state(out / "pipeline.json")
    if not (out / "REPORT.md").is_file():
        raise GmvhError(out / "REPORT.md", "file not found (run `gmvh reproduce` to the end)")
    stages = state.get("stages", {})
    unfinished = [n for n in STUDY_STAGES if not stages.get(n, {}).get("runs")]
    unfinished += [n for n, e in stages.items() if e.get("last_run") == "failed"]
    if unfinished:
        raise GmvhError(
            out / "pipeline.json", f"stages not finished (or failed last): "
            f"{', '.join(sorted(set(unfinished)))}; run `gmvh reproduce` to the end",
        )  # fmt: skip
    pairs = list(PUBLISHED_FILES)
    for folder, pattern, to in PUBLISHED_GLOBS:
        pairs += [(f"{folder}/{p.name}", f"{to}/{p.name}") for p in (out / folder).glob(pattern)]
    _check_report_is_newest(out)
    for src, _ in pairs:  # (a broken one was published as it was)
        if src.endswith(".json") and (out / src).is_file():
            read_json(out / src)
    if dest.exists():
        raise GmvhError(dest, "already exists; publish into a new folder")
    copied: list[tuple[str, str]] = []
    missing: list[str] = []
    made = [p for p in (dest.parent, *dest.parent.parents) if not p.exists()]  # (a failed
    # publish into x/y/pub, a full disk, left x/y)
    with _removed_on_failure(made), atomic_dir(dest) as tmp:
        for src, to in sorted(pairs, key=lambda p: p[1]):
            if not (out / src).is_file():
                missing.append(src)
                continue
            (tmp / to).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(out / src, tmp / to)
            copied.append((src, to))
        if (tmp / "REPORT.md").is_file():  # its links name the files where they are now
            report = (tmp / "REPORT.md").read_text(encoding="utf-8")
            for src, to in copied + [(f"{f}/", f"{t}/") for f, _, t in PUBLISHED_GLOBS]:
                report = report.replace(f"`{src}`", f"`{to}`")
            (tmp / "REPORT.md").write_text(report, encoding="utf-8")
        if (tmp / "export" / "report.md").is_file():
            _point_at_the_recording(tmp / "export" / "report.md")
        text = _published_readme(out, state, copied, missing)
        (tmp / "README.md").write_text(text, encoding="utf-8")
    return dest


@contextlib.contextmanager
def _removed_on_failure(made: list[Path]) -> Iterator[None]:
    """The folders `made` (innermost first) that are empty when the block fails are removed."""
    try:
        yield
    except BaseException:
        for folder in made:
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise


def _point_at_the_recording(report: Path) -> None:
    """(in words that hold wherever the published folder goes: not the study's own path)"""
    text = report.read_text(encoding="utf-8")
    line = (
        "- The Rerun recording `workbench.rrd` is not published (its video frames make it "
        "large); the command in ../README.md writes it into the study's export/ folder"
    )
    report.write_text(RRD_LINE.sub(lambda m: line + m.group(1), text), encoding="utf-8")


def _published_readme(
    out: Path, state: dict[str, Any], copied: list[tuple[str, str]], missing: list[str]
) -> str:
    cfg = state.get("config", {})
    lines = [
        f"# Study `{state.get('preset')}` at {cfg.get('clips')} clips per material",
        "",
        "Produced by",
        "",
        f"    {study_command(state, out)}",
        "",
        f"and published by `gmvh publish` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
        f"({this_code()}). Each stage's code is the commits its runs were, with the "
        "seconds each took (a stage run again after it finished only checks its outputs):",
        "",
        "| stage | code (commit, seconds of its runs) | seconds (all runs) | runs | "
        "interrupted runs |",
        "|---|---|---|---|---|",
    ]
    for name, s in state.get("stages", {}).items():
        lines.append(
            f"| {name} | {stage_commits(s)} | {s.get('seconds_total')} | "
            f"{s.get('runs')} | {s.get('interrupted_runs', 0)} |"
        )
    lines += ["", "Files (copies of what the run wrote; path in the study folder -> here):", ""]
    lines += [f"- `{src}` -> `{to}`" for src, to in copied]
    if missing:
        lines += ["", "Not written by this run: " + ", ".join(f"`{m}`" for m in missing) + "."]
    return "\n".join(lines) + "\n"
