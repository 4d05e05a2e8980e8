"""`RUN/report.md` and `RUN/figures/*.png` from an evaluated run (matplotlib, Agg)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.io import atomic_write_bytes, atomic_write_text
from gmvh_core.learn.run import TrainedRun
from gmvh_core.report import (
    PATH_NOTE,
    classifier_epochs,
    classifier_input_text,
    classifier_pairs_text,
    diverged_note,
    has_other_points,
    made_by,
    mean_sd,
)

# how a report names a run's force window (metrics made before the field: the phase)
WINDOW_WORDS = {"tracked": "the tracked frames' span", "phase": "the whole phase"}


def _png(fig: Any) -> bytes:
    """The figure as PNG bytes (a `matplotlib.figure.Figure`: pyplot holds none to close)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def plot_forces(run: TrainedRun, per_part: int = 3) -> bytes:
    """Predicted vs true normalized force of a few test and unseen clips."""
    from matplotlib.figure import Figure  # (no pyplot: a notebook's backend stays its own)

    keys = run.split.test[:: max(1, len(run.split.test) // per_part)][:per_part]
    keys += run.split.unseen[:: max(1, len(run.split.unseen) // per_part)][:per_part]
    ex = run.examples(keys)
    pred, true = run.predict(ex.x), run.normalize_force(ex.force)
    fig = Figure(figsize=(7, 1.6 * len(keys)))
    axes = fig.subplots(len(keys), 1, sharex=True, squeeze=False)
    for ax, k, p, t in zip(axes[:, 0], keys, pred, true, strict=True):
        part = "unseen" if k in run.split.unseen else "test"
        ax.plot(t, color="k", lw=1, label="true")
        ax.plot(p, color="tab:red", lw=1, label="predicted")
        ax.set_title(f"{k} ({part}), MSE {float(((p - t) ** 2).mean()):.4f}", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel(f"force sample over {WINDOW_WORDS[run.cfg.force_window]}")
    return _png(fig)


def plot_errors(main: dict[str, Any]) -> bytes:
    """Per-material MSE (mean +- std over clips), test and unseen."""
    from matplotlib.figure import Figure  # (no pyplot: a notebook's backend stays its own)

    rows = [(m, v, "test") for m, v in main.get("test_per_material", {}).items()]
    rows += [(m, v, "unseen") for m, v in main.get("unseen_per_material", {}).items()]
    fig = Figure(figsize=(max(4, 0.6 * len(rows)), 3))
    ax = fig.subplots()
    colors = ["tab:blue" if p == "test" else "tab:orange" for _, _, p in rows]
    ax.bar(
        range(len(rows)),
        [v["mean"] for _, v, _ in rows],
        yerr=[v["std"] for _, v, _ in rows],
        color=colors,
        capsize=3,
    )
    ax.set_xticks(range(len(rows)), [m for m, _, _ in rows], rotation=45, ha="right")
    ax.set_ylabel("MSE (normalized force)")
    ax.set_title(
        "per-material error, mean ± population sd over clips (blue: test, orange: unseen)",
        fontsize=9,
    )
    return _png(fig)


def plot_latents(run: TrainedRun) -> bytes:
    """Latent codes of test and unseen clips: every pair of the first four dimensions."""
    from matplotlib.figure import Figure  # (no pyplot: a notebook's backend stays its own)

    keys = run.split.test + run.split.unseen
    ex = run.examples(keys)
    z = run.encode(ex.x)
    z = (z - z.mean(0)) / np.where(z.std(0) > 0, z.std(0), 1)
    dims = min(z.shape[1], 4)
    pairs = [(i, j) for i in range(dims) for j in range(i + 1, dims)] or [(0, 0)]
    fig = Figure(figsize=(3 * len(pairs), 3))
    axes = fig.subplots(1, len(pairs), squeeze=False)
    mats = sorted(set(ex.materials))
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    for ax, (i, j) in zip(axes[0], pairs, strict=True):
        for c, m in enumerate(mats):
            sel = [k for k, x in enumerate(ex.materials) if x == m]
            unseen = m in run.split.unseen_materials
            ax.scatter(
                z[sel, i],
                z[sel, j],
                s=10,
                color=cmap(c % 20),
                marker="x" if unseen else "o",
                label=m,
            )
        ax.set_xlabel(f"z{i}")
        ax.set_ylabel(f"z{j}")
    axes[0, -1].legend(fontsize=6, loc="best")
    fig.tight_layout()
    return _png(fig)


def _fmt(v: Any) -> str:
    return "n/a" if v is None else f"{v:.4f}" if isinstance(v, float) else str(v)


_SPLIT_NOTE = {
    "bed": "Seen materials split by settled bed: no test clip shares a bed with a training clip.",
    "clip": "Seen materials split by clip: test clips may share a settled bed with training "
    "clips, which makes the seen test easier than a new recording on a new bed.",
    "mixed": "Seen materials split by settled bed where their beds are known, else by clip.",
}


def _unfinished_lines(metrics: dict[str, Any]) -> list[str]:
    """A warning first where the run's training had not finished when it was evaluated
    (metrics.json said so; the report read as a finished run's: QA sweep)."""
    if metrics.get("training_finished", True):
        return []
    why = metrics.get("training_note") or "its training has not finished"
    return [f"**Not a finished run:** {why}. Every number below is of that checkpoint.", ""]


def report_markdown(metrics: dict[str, Any]) -> str:
    """The report's text from metrics.json."""
    m = metrics["main"]
    lines = [
        f"# Evaluation of `{metrics['run']}`",
        "",
        *made_by(metrics),
        *_unfinished_lines(metrics),
        f"Tracked points, force scaled per {m['force_norm']} over "
        f"{WINDOW_WORDS.get(m.get('force_window', 'phase'), m.get('force_window'))}, latent "
        f"{m['latent_dim']}: "
        f"test MSE {_fmt(m['test_mse'])}, unseen MSE {_fmt(m['unseen_mse'])} (each the mean "
        "over the clips, not over the materials)."
        + (
            f" Model `{metrics['model_id']}` (SHA-1 of the weights in checkpoints/best.pt)."
            if metrics.get("model_id")
            else ""
        ),  # fmt: skip
        "",
        _SPLIT_NOTE.get(metrics.get("split_by", "clip"), ""),
        "",
        "| material | split | MSE mean | sd (population) | clips |",
        "|---|---|---|---|---|",
    ]
    for part in ("test", "unseen"):
        for mat, v in m.get(f"{part}_per_material", {}).items():
            lines.append(f"| {mat} | {part} | {v['mean']:.4f} | {v['std']:.4f} | {v['clips']} |")
    lines += _comparison_lines(metrics)
    if (note := diverged_note(metrics)) is not None:
        lines += ["", note]
    lines += _extra_lines(metrics)
    lines += ["", "Figures: `figures/forces.png`, `figures/errors.png`, `figures/latents.png`.", ""]
    return "\n".join(lines)


def _comparison_lines(metrics: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for norm, row in metrics.get("comparison", {}).items():
        lines += [
            "",
            f"## Comparison on the same split (force scaled per {norm})",
            "",
            "| method | test MSE | unseen MSE | test / IF | unseen / IF | train min | ms/case |",
            "|---|---|---|---|---|---|---|",
        ]
        for model, s in row.items():
            lines.append(
                f"| {model} | {_fmt(s['test_mse'])} | {_fmt(s['unseen_mse'])} | "
                f"{_fmt(s['test_ratio_to_if'])} | {_fmt(s['unseen_ratio_to_if'])} | "
                f"{_fmt(s['train_minutes'])} | {_fmt(s['ms_per_case'])} |"
            )
    if "comparison" in metrics:
        lines += [
            "",
            "`mean_curve` predicts the mean training curve for every clip: the floor a "
            "model must beat. `material_mean` predicts the mean training curve of the clip's "
            "own material (it is given the label): what recognizing the material alone reaches "
            "on seen clips (undefined on unseen ones). MSEs compare within one force "
            "scaling, not across: per-clip scaling removes the force level (mostly "
            "density), data-set scaling keeps it. "
            "ms/case times the model alone on one clip already in memory, on one torch "
            "thread (no video decoding, no tracking); train min is this machine's wall time.",
        ]
        rows = metrics["comparison"].values()
        if has_other_points(rows):
            which = ("`points_path` and `points_paper`: the points with and without the motion "
                     "path, whichever the main run (`points`) is not. ")  # fmt: skip
            lines += ["", which + PATH_NOTE]
    return lines


def _inits_lines(metrics: dict[str, Any]) -> list[str]:
    """`gmvh evaluate --inits N`: each model trained N times on the split."""
    block = metrics.get("comparison_inits")
    if not block:
        return []
    n, norm = block["inits"], block["force_norm"]
    lines = [
        "",
        f"## {n} trainings of each model (force scaled per {norm})",
        "",
        f"Each model trained {n} times on the same split with training seeds "
        f"{', '.join(str(v) for v in block['seeds'])} (initialization and batch order; the "
        "first is the training above): the mean ± sd of their MSEs (population sd, ddof 0), and "
        "the MSE of their mean predicted curve (the ensemble). One training's ratio to IF moves "
        "with its luck.",
        "",
        "| method | test MSE | ensemble test | unseen MSE | ensemble unseen | test / IF (mean, "
        "ensemble) | unseen / IF (mean, ensemble) |",
        "|---|---|---|---|---|---|---|",
    ]
    for model, row in block["models"].items():
        lines.append(
            f"| {model} | {mean_sd(row, 'test')} | {_fmt(row['ensemble_test_mse'])} | "
            f"{mean_sd(row, 'unseen')} | {_fmt(row['ensemble_unseen_mse'])} | "
            f"{_fmt(row['test_mse_mean_ratio_to_if'])}, "
            f"{_fmt(row['ensemble_test_mse_ratio_to_if'])} | "
            f"{_fmt(row['unseen_mse_mean_ratio_to_if'])}, "
            f"{_fmt(row['ensemble_unseen_mse_ratio_to_if'])} |"
        )
    return lines


def _extra_lines(metrics: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "Paper (normalized MSE test / unseen): "
        + ", ".join(f"{k} {v['test_mse']} / {v['unseen_mse']}" for k, v in metrics["paper"].items())
        + "; its ratios to IF: 0.956 test, 0.81 unseen.",
        *_inits_lines(metrics),
    ]
    if "classifier" in metrics:
        c = metrics["classifier"]
        lines += [
            "",
            "## Classifier baseline (video + force -> material)",
            "",
            f"Test accuracy {c['test_accuracy']:.3f} (chance {c['chance']:.3f}) after "
            f"{classifier_epochs(c)}; {classifier_input_text(c)}; {classifier_pairs_text(c)}.",
        ]
    if "latent_sweep" in metrics:
        lines += [
            "",
            "## Latent size sweep (best validation MSE)",
            "",
            "| l | val MSE | epochs |",
            "|---|---|---|",
        ]
        for size, v in metrics["latent_sweep"].items():
            lines.append(f"| {size} | {_fmt(v['val_mse'])} | {_fmt(v['epochs'])} |")
    return lines


def write_report(run: TrainedRun, metrics: dict[str, Any]) -> Path:
    """Figures and `RUN/report.md`; returns the report's path. Every figure and the report
    are made before any is written, so a failure while plotting leaves the old set whole."""
    pngs = {
        "forces.png": plot_forces(run),
        "errors.png": plot_errors(metrics["main"]),
        "latents.png": plot_latents(run),
    }
    text = report_markdown(metrics)
    figs = run.path / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for name, data in pngs.items():
        atomic_write_bytes(figs / name, data)
    return atomic_write_text(run.path / "report.md", text)
