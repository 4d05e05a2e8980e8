"""`gmvh train` and `gmvh evaluate`: parse, call one core function, say where the output went."""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path
from typing import Any

from gmvh_core.args import MAX_WIDTH, finite_float, int_at_least, latent_sizes
from gmvh_core.args import seed as seed_arg
from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.io import check_writes_into, read_json, writing
from gmvh_core.learn.config import (
    FEATURES,
    FORCE_NORMS,
    FORCE_WINDOWS,
    MODELS,
    MOTION_DESIGNS,
    PRESETS,
    SPLIT_BY,
    make_config,
)
from gmvh_core.recording import CATALOG_NAME

log = logging.getLogger(__name__)
DEFAULT_SWEEP = "2,3,4,5,6,8,10,20"


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="data set folder")
    p.add_argument("--tracks", required=True, help="tracks folder (from `gmvh track`)")
    p.add_argument("--out", required=True, help="run folder to create (or resume)")
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="named config (default: gm15 values; with --resume, the run's own)",
    )
    p.add_argument("--epochs", type=int_at_least(1), help="most epochs")
    p.add_argument("--unseen", action="append", metavar="NAME", help="hold out a material")
    p.add_argument("--seed", type=seed_arg, help="seed of split, weights and batch order")
    p.add_argument("--model", choices=MODELS, help="points (default), if, vf or classifier")
    p.add_argument(
        "--latent-dim",
        type=int_at_least(2, MAX_WIDTH),
        help="latent size l (default 4; at least 2: embed and estimate read pairs of axes)",
    )
    p.add_argument("--force-norm", choices=FORCE_NORMS, help="force scaling (default clip)")
    p.add_argument("--force-window", choices=FORCE_WINDOWS,
                   help="the force target's span: tracked (default: from the first to the last "
                   "tracked frame, the force during the motion the model sees) or phase (the "
                   "whole constant-velocity phase, as runs before 23 Dec 2026)")  # fmt: skip
    p.add_argument("--batch-size", type=int_at_least(1), help="clips per step (default 32)")
    p.add_argument(
        "--lr", type=finite_float(positive=True), help="Adam learning rate (default 1e-3)"
    )
    p.add_argument(
        "--patience",
        type=int_at_least(1),
        help="early stopping: epochs without a better validation loss (default 10)",
    )
    p.add_argument(
        "--channels",
        type=int_at_least(1, MAX_WIDTH),
        help="channels of the encoder convolutions and the decoder (default 32)",
    )
    p.add_argument("--features", choices=FEATURES,
                   help="points input: pos (x, y, visibility; default), pos_disp (+ each "
                   "point's displacement since its first visible step), pos_vel (+ each step's "
                   "displacement) or pos_fill (lost points carried on by their neighbours' "
                   "steps)")  # fmt: skip
    p.add_argument("--motion-path", type=int_at_least(0, MAX_WIDTH), metavar="C",
                   help="points: add a path of C channels from the motion around each step to "
                   "the force at that time (default 0: none, the paper's model)")  # fmt: skip
    p.add_argument("--motion-design", choices=MOTION_DESIGNS,
                   help="how the motion path reads each step: rows (each grid row's mean "
                   "and mean absolute step and alive share; default) or grid (a learned 3 x 3 "
                   "convolution over the grid; its path takes ~14 times as long)")  # fmt: skip
    p.add_argument("--max-clips", type=int_at_least(1), help="bounded mode: clips per material")
    p.add_argument("--split-by", choices=SPLIT_BY,
                   help="val/test take whole settled beds (default; clips whose bed is not "
                        "known are split by clip) or single clips")  # fmt: skip
    p.add_argument("--threads", type=int_at_least(1), help="torch threads")
    p.add_argument("--resume", action="store_true", help="continue from RUN/checkpoints/last.pt")
    p.add_argument("--ddp", action="store_true", help="data-parallel under torchrun (gloo)")
    p.add_argument("--rerun", action="store_true", help="stream training to a Rerun viewer")
    p.add_argument("--rerun-save", metavar="FILE.rrd", help="save the Rerun stream to a file")


def config_from_args(args: argparse.Namespace) -> Any:
    """The config the flags ask for. With --resume and no --preset, a flag not given keeps
    the run's own value (config.json's), not the gm15 default: `gmvh train --data NEW --tracks
    NEW --out RUN --resume` points a finished run at its moved data set, and resumes the rest
    of it as it was set up."""
    import dataclasses

    from gmvh_core.learn.config import TrainConfig
    from gmvh_core.learn.train import CONFIG_NAME

    asked = _asked(args)
    own = Path(args.out) / CONFIG_NAME
    if args.resume and args.preset is None and own.is_file():
        old = TrainConfig.from_json(read_json(own), own)
        # (its frame cache is the one of the run where it is now: a moved or copied run
        # wrote into the original's)
        old = dataclasses.replace(old, cache_dir="")
        cfg = dataclasses.replace(old, **{k: v for k, v in asked.items() if v is not None})
        cfg.validate()
        return cfg
    cfg = make_config(args.preset, **asked)
    if args.resume and own.is_file():  # (a run made before a field of ARCH_BEFORE keeps what
        # it was made with, unless a flag asks: a study's `--preset X --resume` of a run from
        # before force_window was refused as "another config (force_window)")
        from gmvh_core.learn.config import arch_before

        made = read_json(own)
        made = made if isinstance(made, dict) else {}
        for key, before in arch_before(made).items():
            if asked.get(key) is None and key not in made:
                setattr(cfg, key, before)
        cfg.validate()
    return cfg


def _asked(args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig fields the flags set (None: not given)."""
    return dict(
        data=args.data,
        tracks=args.tracks,
        epochs=args.epochs,
        unseen=args.unseen,
        seed=args.seed,
        model=args.model,
        latent_dim=args.latent_dim,
        force_norm=args.force_norm,
        force_window=args.force_window,
        batch_size=args.batch_size,
        lr=args.lr,
        patience=args.patience,
        channels=args.channels,
        features=args.features,
        motion_path=args.motion_path,
        motion_design=args.motion_design,
        max_clips_per_material=args.max_clips,
        split_by=args.split_by,
        threads=args.threads,
    )


def train(args: argparse.Namespace) -> int:
    import torch.distributed as dist

    from gmvh_core.learn.train import distributed_setup, train_run, world

    if args.resume and args.split_by is not None:
        _check_resumed_split_by(Path(args.out), args.split_by)
    if args.ddp and int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        log.warning(
            "--ddp without torchrun (WORLD_SIZE unset or 1): training in one process; start "
            "it as `torchrun --nproc_per_node N -m gmvh_core.learn.ddp ...`"
        )
    started = (args.ddp or int(os.environ.get("WORLD_SIZE", "1")) > 1) and distributed_setup()
    rank = world()[0]  # (before the process group is gone: every rank reads 0 after it)
    try:
        cfg = config_from_args(args)
        if (own := Path(cfg.data) / CATALOG_NAME).is_file():  # (a corrupt one was found by
            load_catalog(own)  # `gmvh embed`, after the training; the run's sizes come from it)
        out = train_run(cfg, Path(args.out), getattr(args, "epoch_callbacks", []), args.resume)
    finally:
        if started and dist.is_initialized():
            dist.destroy_process_group()
    if rank == 0:
        if cfg.model == "points":
            warn_failed_tracks(cfg, out)
        print(f"run written to {out}")
    return 0


def warn_failed_tracks(cfg: Any, out: Path) -> None:
    """Training clips whose tracking `gmvh track` judged failed are said, once for the
    command (the tiny demo trained on 14 such clips of 20 with no word; inside `_train` it was
    said again for every ablation, seed and fold). The simulator's true motion (`--backend
    truth`) follows the grains whatever the check says of its coverage."""
    from gmvh_core.learn.data import Split
    from gmvh_core.learn.inputs import read_inputs
    from gmvh_core.learn.train import SPLIT_NAME
    from gmvh_core.tracking.result import failed_clips

    made = read_inputs(out) or {}  # (the run's own record of its tracks' config)
    if (made.get("track_config") or {}).get("backend") == "truth":
        return
    train = Split.load(out / SPLIT_NAME).train
    unknown: list[Path] = []
    failed = failed_clips(cfg.tracks, train, unknown)
    if unknown:  # (counted as passed without a word)
        more = f" (and {len(unknown) - 1} more)" * (len(unknown) > 1)
        log.warning("%s: no verdict of gmvh track's quality check (the file unreadable, "
                    "edited or missing)%s: its clip is not counted as failed; `gmvh track` "
                    "into the folder makes it again", unknown[0], more)  # fmt: skip
    if failed:
        mats = sorted({k.split("/", 1)[0] for k in failed})
        log.warning("%d of the %d training clips failed gmvh track's quality check (%s): the "
                    "model learned from tracks that may not follow the grains; inspect them "
                    "with `gmvh workbench`, or leave them out", len(failed), len(train),
                    ", ".join(mats[:8]) + (" ..." if len(mats) > 8 else ""))  # fmt: skip


def _check_resumed_split_by(out: Path, split_by: str) -> None:
    """`--resume --split-by X` on a run split another way: refused (the split is the run's)."""
    from gmvh_core.learn.train import CONFIG_NAME

    path = out / CONFIG_NAME
    if not path.is_file():
        return  # (train_run says there is nothing to resume)
    old = read_json(path)
    made = old.get("split_by") if isinstance(old, dict) else None
    if made is not None and made != split_by:
        raise GmvhError(path, f"this run is split by {made}: resume without --split-by {split_by}")


def evaluate(args: argparse.Namespace) -> int:
    from gmvh_core.learn.evaluate import evaluate_run

    sweep = list(args.sweep)  # (sizes of at least 2: latent_sizes)
    check_writes_into(args.run, "gmvh evaluate", "its metrics, report, figures and baseline runs")
    with writing(args.run, "gmvh evaluate", ["evaluate"]):  # (its baselines, metrics and report)
        metrics = evaluate_run(
            Path(args.run), baselines=not args.skip_baselines, sweep=sweep, figures=True,
            inits=args.inits,
        )  # fmt: skip
    for line in evaluate_summary(read_json(metrics)):  # (it printed no result at all)
        print(line)
    print(f"metrics written to {metrics}, the report to {metrics.parent / 'report.md'}")
    return 0


def evaluate_summary(m: dict[str, Any]) -> list[str]:
    """A few lines of `metrics.json`: the force MSE of test and unseen clips (normalized
    force), beside IF and VF on the same split where they were trained, and the classifier."""

    def f(v: Any) -> str:
        return "n/a" if not isinstance(v, int | float) else f"{v:.4f}"

    main = m.get("main") or {}
    lines = [f"force MSE (normalized units), tracked points: test {f(main.get('test_mse'))}, "
             f"unseen {f(main.get('unseen_mse'))}"]  # fmt: skip
    row = (m.get("comparison") or {}).get(str(main.get("force_norm")), {})
    for model, name in (("if", "IF (one frame)"), ("vf", "VF (video)")):
        r = row.get(model)
        if r:
            lines.append(f"  {name}: test {f(r.get('test_mse'))}, unseen {f(r.get('unseen_mse'))}")
    points = row.get("points") or {}
    if points:
        test, unseen = f(points.get("test_ratio_to_if")), f(points.get("unseen_ratio_to_if"))
        lines.append(f"  points / IF: test {test}, unseen {unseen} (below 1: points do better)")
    for model, name in (("points_path", "with the motion path"), ("points_paper", "the paper's")):
        r = row.get(model)
        if r:
            test, unseen = f(r.get("test_ratio_to_if")), f(r.get("unseen_ratio_to_if"))
            lines.append(f"  points ({name}) / IF: test {test}, unseen {unseen}")
    inits = m.get("comparison_inits") or {}
    if inits.get("models"):
        p = inits["models"]["points"]
        lines.append(
            f"  points / IF over {inits['inits']} trainings each: mean MSE test "
            f"{f(p.get('test_mse_mean_ratio_to_if'))}, unseen "
            f"{f(p.get('unseen_mse_mean_ratio_to_if'))}; ensembles test "
            f"{f(p.get('ensemble_test_mse_ratio_to_if'))}, unseen "
            f"{f(p.get('ensemble_unseen_mse_ratio_to_if'))}"
        )
    cls = m.get("classifier") or {}
    if "test_accuracy" in cls:
        lines.append(f"classifier (video + force -> material): test accuracy "
                     f"{f(cls['test_accuracy'])}")  # fmt: skip
    from gmvh_core.report import diverged_trainings

    if found := diverged_trainings(m):
        lines.append(f"diverged (scored at the best finite epoch): {'; '.join(found)}")
    return lines


def register(sub: Any) -> None:
    p = sub.add_parser("train", help="train the visuo-haptic model (or a baseline) into a run")
    add_train_arguments(p)
    p.set_defaults(func=train)
    e = sub.add_parser("evaluate", help="test/unseen MSE, baselines, latent sweep, report")
    e.add_argument("run", help="run folder from `gmvh train`")
    e.add_argument("--skip-baselines", action="store_true", help="no IF/VF/classifier/norm runs")
    e.add_argument(
        "--sweep", type=latent_sizes, default=DEFAULT_SWEEP, help="latent sizes ('' for none)"
    )
    e.add_argument(
        "--inits", type=int_at_least(1), default=1, metavar="N",
        help="train IF, VF and the points (both points rows) N times each on the split (other "
        "training seeds): their mean MSE and their ensemble's, beside the first training's",
    )  # fmt: skip
    e.set_defaults(func=evaluate)
