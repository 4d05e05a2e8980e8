"""`gmvh demo` and `gmvh reproduce`: the whole job, stage by stage, through the same commands a
user types (so the README's commands are exactly what runs). Every stage is resumable: each
command skips what it already finished, and `OUT/pipeline.json` records stage timings.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from gmvh_core.args import MAX_WIDTH, int_at_least
from gmvh_core.args import seed as seed_arg
from gmvh_core.catalog import shipped_catalog_path
from gmvh_core.errors import TERMINATED, GmvhError, Terminated
from gmvh_core.io import atomic_write_json, check_out_folder, removed_if_unfinished, writing
from gmvh_core.learn.config import FEATURES, MOTION_DESIGNS
from gmvh_core.parallel import DIE_WITH_ENV, EXECUTORS, release_ray
from gmvh_core.presets import (
    MIN_CLIPS,
    PRESETS,
    STUDY_FLAGS,
    PipelineConfig,
    get_preset,
    study_before,
)
from gmvh_core.provenance import code_provenance, command_line, git_state, provenance, stage_env
from gmvh_core.report import publish_study, read_pipeline_state, write_report

log = logging.getLogger(__name__)
Stage = tuple[str, list[list[str]]]


def register(sub: Any) -> None:
    for name, default, help_ in (
        ("demo", "demo", "the whole job on a small data set; opens the workbench"),
        ("reproduce", "gm15", "the paper-scale study on simulated data; writes REPORT.md"),
    ):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--preset", default=default, choices=sorted(PRESETS), help="study preset")
        p.add_argument("--out", type=Path, default=Path(f"{name}_out"), help="output folder")
        p.add_argument(
            "--workers",
            type=int_at_least(1),
            default=2,
            help="local processes (sim, track); 2 or more also runs evaluate beside "
            "embed -> analyze, each with its share of the torch threads (which moves the "
            "last bits of their numbers: their files record the thread count)",
        )
        p.add_argument(
            "--executor",
            default="process",
            choices=EXECUTORS,
            help="simulate and track in local processes or on a Ray cluster (RAY_ADDRESS)",
        )
        p.add_argument(
            "--headless",
            action="store_true",
            help="write the .rrd and report instead of opening the workbench "
            "(also DEMO_HEADLESS=1)",
        )
        p.add_argument("--seed", type=seed_arg, default=0, help="base seed")
        p.add_argument(
            "--clips",
            type=int_at_least(MIN_CLIPS),
            help=f"clips per material, at least {MIN_CLIPS} (default: the preset's)",
        )
        p.add_argument("--frames", type=int_at_least(2),
                       help="video frames per clip (default: the sim preset's)")  # fmt: skip
        p.add_argument("--skip-baselines", action="store_true",
                       help="evaluate without the comparison: no IF, VF, classifier or "
                            "other-force-scaling runs, no floor rows")  # fmt: skip
        p.add_argument("--inits", type=int_at_least(1), metavar="N",
                       help="train IF, VF and the points (both rows) N times each in "
                            "evaluate (`gmvh evaluate --inits`; default: the preset's, "
                            "1)")  # fmt: skip
        p.add_argument("--features", choices=FEATURES,
                       help="the points model's tracks input (`gmvh train --features`; "
                            "default: pos)")  # fmt: skip
        p.add_argument("--motion-path", type=int_at_least(0, MAX_WIDTH), metavar="C",
                       help="the points model's motion path channels (`gmvh train "
                            "--motion-path`; default: 0, none)")  # fmt: skip
        p.add_argument("--motion-design", choices=MOTION_DESIGNS,
                       help="how the motion path reads each step (`gmvh train "
                            "--motion-design`; default: rows)")  # fmt: skip
        p.set_defaults(func=run_demo, open_workbench=name == "demo")
    p = sub.add_parser(
        "publish", help="copy a finished study's report, numbers and figures into a new folder"
    )
    p.add_argument("study", type=Path, help="the study folder (`gmvh reproduce --out`)")
    p.add_argument("dest", type=Path, help="new folder to write (e.g. reports/gm15-100clips)")
    p.set_defaults(func=run_publish)


def run_publish(args: argparse.Namespace) -> int:
    dest = publish_study(args.study, args.dest)
    print(f"published {args.study} -> {dest} (see {dest / 'README.md'})")
    return 0


def _simulate(cfg: PipelineConfig, clips: int, out: Path, materials: tuple[str, ...],
              common: list[str], catalog: str | None = None) -> list[str]:  # fmt: skip
    """The `gmvh simulate` command of one data set of the demo."""
    cmd = ["simulate", "--preset", cfg.sim_preset, "--clips", str(clips), "--out", str(out)]
    if catalog is not None:
        cmd += ["--catalog", str(shipped_catalog_path(catalog))]
    return cmd + [a for m in materials for a in ("--material", m)] + common


def _analyze(cfg: PipelineConfig, run: Path, externals: list[tuple[Path, Path]]) -> list[str]:
    """The `gmvh analyze` command: the run beside its controls, with the external sets."""
    cmd = ["analyze", str(run), "--seeds", str(cfg.analyze_seeds)]
    for data, tracks in externals:
        cmd += ["--external", str(data), str(tracks)]
    if cfg.lomo:
        cmd += ["--lomo", "--lomo-clips", str(cfg.lomo_clips)]
        cmd += ["--lomo-epochs", str(cfg.lomo_epochs)]
    return cmd


def stages(cfg: PipelineConfig, out: Path) -> list[Stage]:
    """The commands of each stage, in order."""
    data, tracks, run = out / "data", out / "tracks", out / "run"
    parallel = ["--workers", str(cfg.workers), "--executor", cfg.executor]
    common = ["--seed", str(cfg.seed), *parallel]
    if cfg.sim_frames:
        common += ["--frames", str(cfg.sim_frames)]
    sims = [_simulate(cfg, cfg.clips, data, cfg.materials, common)]
    externals: list[tuple[Path, Path]] = []  # (data, tracks) of the extra and controlled sets
    if cfg.extra:
        sims.append(_simulate(cfg, cfg.extra_clips, out / "extra_data", cfg.extra, common))
        externals.append((out / "extra_data", out / "extra_tracks"))
    if cfg.controlled:
        ctrl = out / "controlled_data"
        sims.append(_simulate(cfg, cfg.controlled_clips, ctrl, cfg.controlled, common,
                              "controlled"))  # fmt: skip
        externals.append((ctrl, out / "controlled_tracks"))
    track_opts = ["--preset", cfg.track_preset, *parallel]
    tracks_cmds = [["track", str(d), "--out", str(t), *track_opts]
                   for d, t in [(data, tracks), *externals]]  # fmt: skip
    train = ["train", "--data", str(data), "--tracks", str(tracks), "--out", str(run)]
    train += ["--preset", cfg.train_preset, "--seed", str(cfg.seed)]
    if cfg.features != "pos":
        train += ["--features", cfg.features]
    if cfg.motion_path:
        train += ["--motion-path", str(cfg.motion_path), "--motion-design", cfg.motion_design]
    train += [a for m in cfg.unseen for a in ("--unseen", m)]
    if (run / "checkpoints" / "last.pt").is_file():
        train.append("--resume")
    evaluate = ["evaluate", str(run)]
    evaluate += ["--sweep", ",".join(map(str, cfg.sweep))] if cfg.sweep else ["--sweep", ""]
    if not cfg.baselines:
        evaluate.append("--skip-baselines")
    elif cfg.inits > 1:
        evaluate += ["--inits", str(cfg.inits)]
    return [
        ("simulate", sims),
        ("track", tracks_cmds),
        ("train", [train]),
        ("evaluate", [evaluate]),
        ("embed", [["embed", str(run)]]),
        ("analyze", [_analyze(cfg, run, externals)]),
    ]


def estimate_targets(cfg: PipelineConfig, out: Path) -> list[tuple[str, Path, bool]]:
    """(name, clip folder, with force?) for the estimate stage: one unseen clip from video
    alone, the same with its force, and one clip of every extra material (OOD check)."""
    targets: list[tuple[str, Path, bool]] = []
    if cfg.unseen:
        clip = _first_clip(out / "data" / cfg.unseen[0])
        targets += [(f"{cfg.unseen[0]}-video", clip, False), (f"{cfg.unseen[0]}-force", clip, True)]
    for m in cfg.extra:
        targets.append((f"{m}-video", _first_clip(out / "extra_data" / m), False))
    return targets


def _first_clip(material_dir: Path) -> Path:
    clips = sorted(p.parent for p in material_dir.glob("*/meta.json"))
    if not clips:
        raise GmvhError(material_dir, "no clip to estimate (did simulate run?)")
    return clips[0]


def check_beds(cfg: PipelineConfig, out: Path) -> None:
    """The simulate stages' bed check (`check_grain_counts`) before any stage, in the catalog
    each stage reads: a --frames that made a bed too long for a material's grains was refused
    by the first stage, with the study's "stage command failed" line after it."""
    from gmvh_core.catalog import load_catalog
    from gmvh_core.sim.clip import check_grain_counts
    from gmvh_core.sim.config import PRESETS as SIM_PRESETS

    sim = SIM_PRESETS[cfg.sim_preset].with_(frames=cfg.sim_frames)
    sets = [("data", cfg.materials, "gm15"), ("extra_data", cfg.extra, "gm15"),
            ("controlled_data", cfg.controlled, "controlled")]  # fmt: skip
    for folder, names, shipped in sets:
        if not names:
            continue
        own = out / folder / "catalog.toml"  # (the data set's own copy, as `gmvh simulate`
        # reads it without --catalog; the controlled stage names its catalog)
        path = own if shipped == "gm15" and own.is_file() else shipped_catalog_path(shipped)
        catalog = load_catalog(path)
        check_grain_counts([catalog[n] for n in names], sim, path)


def run_demo(args: argparse.Namespace) -> int:
    from workbench.cli import main as gmvh

    changes: dict[str, Any] = {"clips": args.clips} if args.clips else {}
    if args.frames:
        changes["sim_frames"] = args.frames
    if args.skip_baselines:
        changes["baselines"] = False
    if args.inits:
        if args.skip_baselines and args.inits > 1:
            raise GmvhError(None, f"--inits {args.inits} trains the baselines {args.inits} "
                            "times each: not with --skip-baselines")  # fmt: skip
        changes["inits"] = args.inits
    if args.features:
        changes["features"] = args.features
    if args.motion_path is not None:
        changes["motion_path"] = args.motion_path
    if args.motion_design is not None:
        changes["motion_design"] = args.motion_design
    cfg = get_preset(
        args.preset, workers=args.workers, executor=args.executor, seed=args.seed, **changes
    )
    out: Path = args.out.resolve()
    check_out_folder(out, "pipeline.json", own=STUDY_PARTS)  # not into a data set, tracks or run
    from workbench.export import check_export_folder

    check_export_folder(out / "export", Path("sessions"), out / "run")  # (the last stage's, at
    # once: a user's report.md there would fail the study after every other stage)
    check_beds(cfg, out)
    with writing(out, "gmvh reproduce"), removed_if_unfinished(out, _holds_work):  # (a first
        report = _run_study(gmvh, cfg, out)  # run that failed before any clip leaves nothing)
    print(
        f"\nDone. Open:\n  report:     {report}\n  run:        {out / 'run'}"
        f"\n  figures:    {out / 'run' / 'figures'}\n  workbench:  {out / 'export'}"
        f"\n  live view:  gmvh workbench {shlex.quote(str(out / 'run'))}"
    )
    headless = args.headless or os.environ.get("DEMO_HEADLESS") == "1" or not args.open_workbench
    if not headless:
        print("Opening the workbench (Ctrl-C to stop; everything above is already saved).")
        code = gmvh(["workbench", str(out / "run")])
        return 0 if code in (0, 130) else code  # 130: the user pressed Ctrl-C
    return 0


# what a study folder holds besides pipeline.json (a study killed before it wrote that file is
# resumed, not refused as a folder of the user's files). Not REPORT.md or estimates.json: they
# come after pipeline.json, so without it those names are the user's own files.
STUDY_PARTS = ("data", "extra_data", "tracks", "extra_tracks", "run", "logs", "export")


def _holds_work(out: Path) -> bool:
    return any(any((out / d).glob("*/*/meta.json")) for d in ("data", "extra_data"))


def _run_study(gmvh: Callable[[list[str]], int], cfg: PipelineConfig, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    state = _load_state(out, cfg)
    atomic_write_json(out / "pipeline.json", state)  # before any stage: a study killed (kill
    # -9, out of memory) in its first stage is resumed with its settings
    plan = stages(cfg, out)
    side = SIDE_BY_SIDE if cfg.workers >= 2 else ()
    for name, commands in plan:
        if name not in {n for branch in side for n in branch}:
            _run_stage(state, out, name, _each(gmvh, commands))
        if name == "track":  # (the last stage that maps clips: its Ray workers go now)
            release_ray()
    if side:
        _run_side_by_side(state, out, dict(plan), side, cfg.workers)
    _run_stage(state, out, ESTIMATE, lambda: _estimate_all(gmvh, cfg, out))
    export = out / "export"
    export.mkdir(exist_ok=True)
    wb = [
        "workbench",
        str(out / "run"),
        "--export",
        str(export),
        "--headless",
    ]  # (the export holds workbench.rrd)
    _run_stage(state, out, EXPORT, lambda: _call(gmvh, wb))
    return write_report(out, state)


# After training, evaluate (the baselines and the latent sweep) and embed -> analyze (controls,
# seeds, leave-one-material-out) read the trained run and none of each other's output: with 2
# or more workers they run side by side, each in its own process with an equal share of the
# torch threads, so that the two do not oversubscribe the cores.
# the stages run after those of `stages` (report.STUDY_STAGES lists all of them, in order)
ESTIMATE, EXPORT = "estimate", "workbench-export"
SIDE_BY_SIDE: tuple[tuple[str, ...], ...] = (("evaluate",), ("embed", "analyze"))
_STATE_LOCK = threading.Lock()


def _run_side_by_side(
    state: dict[str, Any],
    out: Path,
    plan: dict[str, list[list[str]]],
    branches: tuple[tuple[str, ...], ...],
    workers: int,
) -> None:
    """Each branch's stages in order, the branches at once; each stage's command in a child
    process (`python -m workbench.cli`) logging to OUT/logs/<stage>.log."""
    threads = max(1, workers // len(branches))
    with _STATE_LOCK:
        state["side_by_side"] = [list(b) for b in branches]
    logs = out / "logs"
    logs.mkdir(exist_ok=True)

    children = _Children()

    def branch(names: tuple[str, ...]) -> None:
        for name in names:
            commands = plan.get(name, [])
            child = functools.partial(_child, name, commands, logs, threads, children)
            _run_stage(state, out, name, child)

    log.info("side by side (%d torch threads each): %s; logs in %s", threads,
             " | ".join(" -> ".join(b) for b in branches), logs)  # fmt: skip
    pool = ThreadPoolExecutor(max_workers=len(branches))
    try:
        futures = [pool.submit(branch, b) for b in branches]
        errors = [f.exception() for f in futures]
    except Terminated:  # `kill` reached only this process: stop the children too
        children.stop(terminate=True)
        pool.shutdown(wait=True)
        raise
    except BaseException:  # Ctrl-C (which the children got too: they clean up and end)
        children.stop(terminate=False)
        pool.shutdown(wait=True)
        raise
    pool.shutdown(wait=True)
    for err in errors:  # (an interrupted child's stage re-raises KeyboardInterrupt: exit 130)
        if err is not None:
            raise err


INTERRUPTED = (130, 143, -signal.SIGTERM, -signal.SIGINT)  # exit codes of a stopped command


class _Children:
    """The stage commands running side by side: stopped together, and none started after."""

    def __init__(self) -> None:
        self.live: list[subprocess.Popen[bytes]] = []
        self.stopped = False

    def start(self, cmd: list[str], log_file: Any, env: dict[str, str]) -> subprocess.Popen[bytes]:
        with _STATE_LOCK:
            if self.stopped:
                raise KeyboardInterrupt  # the study was stopped: no next stage
            proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, env=env)
            self.live.append(proc)
            return proc

    def stop(self, terminate: bool) -> None:
        """No child starts from now on; with `terminate`, SIGTERM to every live one (gmvh's
        CLI cleans up on it as on Ctrl-C, which they got already when `terminate` is False)."""
        with _STATE_LOCK:
            self.stopped = True
            live = [p for p in self.live if p.poll() is None]
        if terminate:
            for proc in live:
                proc.terminate()


def _child(
    name: str, commands: list[list[str]], logs: Path, threads: int, children: _Children
) -> None:
    env = {**os.environ, DIE_WITH_ENV: str(os.getpid())}  # (a `kill -9` of the study stops
    # them too; each command's stage_env gives its torch threads)
    path = logs / f"{name}.log"
    with open(path, "a", encoding="utf-8") as f:
        for argv in commands:
            env.update(stage_env(["gmvh", *argv], threads))
            log.info("$ gmvh %s  (log: %s)", shlex.join(argv), path)
            f.write(f"$ gmvh {shlex.join(argv)}\n")
            f.flush()
            cmd = [sys.executable, "-m", "workbench.cli", *argv]
            code = children.start(cmd, f, env).wait()
            if code in (143, -signal.SIGTERM) and not children.stopped:
                raise Terminated  # the command alone was killed: so the study says
            if code != 0 and (code in INTERRUPTED or children.stopped):
                raise KeyboardInterrupt  # interrupted, not failed
            if code != 0:
                last = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
                why = last[-1] if last else "no output"
                raise GmvhError(
                    path, f"stage command failed (exit {code}): gmvh {shlex.join(argv)}: {why}"
                )


def _each(gmvh: Callable[[list[str]], int], commands: list[list[str]]) -> Callable[[], None]:
    def run() -> None:
        for argv in commands:
            _call(gmvh, argv)

    return run


def _call(gmvh: Callable[[list[str]], int], argv: list[str]) -> int:
    if TERMINATED.is_set():  # (a SIGTERM Python swallowed in a __del__ or weakref callback)
        raise Terminated
    log.info("$ gmvh %s", shlex.join(argv))
    with command_line(["gmvh", *argv]):  # (what the stage's outputs record as their command)
        try:
            code = gmvh(argv)
        except GmvhError as exc:  # (the stage's own error, raised past its CLI: one line)
            raise GmvhError(exc.where, f"{exc.problem} (stage: gmvh {shlex.join(argv)})") from None
    if code == 143:  # the command was stopped (kill): so is the study
        raise Terminated
    if code == 130:  # the command was interrupted (Ctrl-C): so is the study
        raise KeyboardInterrupt
    if code != 0:
        raise GmvhError(None, f"stage command failed (exit {code}): gmvh {shlex.join(argv)}")
    return code


def _estimate_all(gmvh: Callable[[list[str]], int], cfg: PipelineConfig, out: Path) -> None:
    results = {}
    for name, clip, with_force in estimate_targets(cfg, out):
        argv = [
            "estimate",
            str(out / "run"),
            "--video",
            str(clip / "video.mp4"),
            "--json",
            "--seed",
            str(cfg.seed),
        ]
        # a "-video" case is the video alone, its OOD flag too (as for a phone video)
        argv += ["--force", str(clip / "force.csv")] if with_force else ["--video-only"]
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            _call(gmvh, argv)
        results[name] = {
            "clip": str(clip),
            "command": "gmvh " + shlex.join(argv),
            "estimate": json.loads(buf.getvalue()),
            "provenance": provenance(),
        }
    atomic_write_json(out / "estimates.json", results)


RESUME_FREE = ("workers", "executor")  # how a study runs, not what it makes


def _setting(key: str, made: Any, now: Any) -> str:
    """A study setting that differs, in the flag a user gives."""
    if key == "baselines":
        return "made without --skip-baselines" if made else "made with --skip-baselines"
    if key in STUDY_FLAGS:
        return f"made with {STUDY_FLAGS[key]} {'(its default)' if made is None else made}, not " + (
            "its default" if now is None else f"{now}"
        )
    return f"{key} {made!r}, not {now!r} (set by --preset)"


def _load_state(out: Path, cfg: PipelineConfig) -> dict[str, Any]:
    """The study's pipeline.json, or a new one. A study is resumed only with its own settings:
    its stages reuse what is on disk (clips, tracks, a trained run to --resume), so other
    settings would mix with the old outputs under a report naming the new ones."""
    path = out / "pipeline.json"
    state: dict[str, Any] = {"preset": cfg.name, "config": cfg.__dict__, "stages": {}}
    if path.is_file():
        old = read_pipeline_state(path)
        new = json.loads(json.dumps(cfg.__dict__))  # (tuples as lists, as stored)
        cfg_old = old.get("config")
        made: dict[str, Any] = cfg_old if isinstance(cfg_old, dict) else {}
        if made:  # (a study from before a setting: as it was made)
            made = {**study_before(made), **made}
        diff = [_setting(k, made[k], new[k]) for k in new
                if k in made and k not in RESUME_FREE and made[k] != new[k]]  # fmt: skip
        stages_old = old.get("stages", {})
        made_any = any(e.get("runs") for e in stages_old.values())  # (else nothing was made
        # with those settings but clips, which simulate checks itself: the new ones stand)
        if made_any and (old.get("preset") != cfg.name or diff):
            what = ("; ".join(diff) if old.get("preset") == cfg.name
                    else f"--preset {old.get('preset')}, not {cfg.name}")  # fmt: skip
            raise GmvhError(
                path, f"this study was made with other settings ({what}): resume it with its "
                "own flags, or give another --out",
            )  # fmt: skip
        state["stages"] = old.get("stages", {})
    return state


def _run_stage(state: dict[str, Any], out: Path, name: str, fn: Callable[[], Any]) -> None:
    commit, diff = git_state()  # of the code this stage runs (it is imported now)
    t0 = time.perf_counter()
    with _STATE_LOCK:
        entry = state["stages"].setdefault(name, {"seconds_total": 0.0, "runs": 0})
    try:
        fn()
    except BaseException:  # Ctrl-C or a failed command: its time is work done too
        with _STATE_LOCK:  # (another stage may be writing pipeline.json meanwhile)
            entry["interrupted_runs"] = entry.get("interrupted_runs", 0) + 1
            entry["last_run"] = "failed"
        raise
    else:
        with _STATE_LOCK:
            entry["runs"] += 1
            entry["seconds_last"] = round(time.perf_counter() - t0, 1)
            entry["commit"] = commit
            entry["packages"] = code_provenance()["packages"]
            entry["last_run"] = "finished"
    finally:
        with _STATE_LOCK:
            took = time.perf_counter() - t0
            entry["seconds_total"] = round(entry["seconds_total"] + took, 1)
            # each run's commit with its seconds: a resumed study's stage that only checks its
            # outputs takes seconds, and must not read as the code that did its hours of work
            entry.setdefault("history", []).append(
                {
                    "commit": commit,
                    **({"git_diff": diff} if diff else {}),  # (which changes of a +dirty one)
                    "gmvh": code_provenance()["packages"]["gmvh"],  # (a wheel has no commit)
                    "seconds": round(took, 1),
                    "run": entry.get("last_run"),
                }
            )
            atomic_write_json(out / "pipeline.json", state)
