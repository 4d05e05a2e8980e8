"""CLI: `gmvh embed`, `gmvh pairs`, `gmvh estimate`, `gmvh analyze`."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gmvh_core.args import finite_float, int_at_least, max_side_arg, parse_roi
from gmvh_core.args import seed as seed_arg
from gmvh_core.errors import GmvhError
from gmvh_core.ingest.forcecsv import FORCE_UNITS, TIME_UNITS
from gmvh_core.io import (
    check_replaces_own,
    check_writes_into,
    json_loads,
    json_text,
    read_json_object,
    writing,
)
from gmvh_core.presets import BOOTSTRAP_DRAWS, MIN_BOOTSTRAP, MIN_CLIPS
from gmvh_core.recording import DATASET_NAME, EDGES, MAX_DEPTH_M, MAX_TIME_S, MIN_DEPTH_M

if TYPE_CHECKING:
    from gmvh_core.analysis.calibrate import ForceLaw

log = logging.getLogger(__name__)


def _pair(text: str) -> tuple[int, int]:
    from gmvh_core.analysis.pairs import parse_pair  # (scipy: imported when a command runs)

    return parse_pair(text)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "embed", help="latents of every clip, calibration and axis-pair ranking of a run"
    )
    p.add_argument("run", type=Path, help="training run folder RUN")
    p.add_argument(
        "--data", type=Path,
        help="embed another data set with the same model, through the run's calibration as it "
        "is (made if it has none); latents to --out, else RUN/latents_<DATA>.csv",
    )  # fmt: skip
    p.add_argument("--tracks", type=Path, help="tracks folder of --data")
    p.add_argument(
        "--out",
        type=Path,
        help="a latents CSV outside any data set, tracks folder or run (default RUN/latents.csv; "
        "with --data RUN/latents_<DATA>.csv); the run's own clips go to RUN/latents.csv too, "
        "beside the calibration made from them; per-material means go beside each file",
    )
    p.add_argument("--marks", type=Path, help="class marks JSON instead of the catalog")
    p.add_argument("--pair", type=_pair, help="latent pair I,J to use instead of the best")
    _force_form_arg(p)
    p.set_defaults(func=run_embed_cmd)
    p = subparsers.add_parser(
        "pairs", help="re-rank latent axis pairs from RUN/latents.csv (catalog or class marks)"
    )
    p.add_argument("run", type=Path, help="training run folder RUN (with latents.csv)")
    p.add_argument("--marks", type=Path, help="class marks JSON instead of the catalog")
    p.add_argument("--pair", type=_pair, help="latent pair I,J to use instead of the best")
    p.set_defaults(func=run_pairs_cmd)
    _register_estimate(subparsers)
    _register_analyze(subparsers)


FORCE_FORMS = ("auto", "size", "latent", "tracks")


def _force_form_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--force-form",
        choices=FORCE_FORMS,
        default="auto",
        help="density from force: the force law's form (auto: the smallest "
        "leave-one-seen-material-out error; size: F ~ rho d^beta H^2; latent / tracks: the "
        "per-unit-density force from the latent / the tracks' principal components)",
    )


def run_pairs_cmd(args: argparse.Namespace) -> int:
    from gmvh_core.analysis.embed import rank_from_file
    from gmvh_core.analysis.pairs import format_ranking

    run = Path(args.run)
    if not run.is_dir():  # (was "RUN/latents.csv: latents not found (run gmvh embed RUN first)")
        raise GmvhError(run, "run folder not found" if not run.exists() else "not a run folder")
    ranking, chosen, notes = rank_from_file(args.run, args.marks, args.pair)
    print(format_ranking(ranking, chosen))
    for note in notes:
        print(f"note: {note}")
    print(f"pair z{chosen.i},z{chosen.j}")
    return 0


def run_embed_cmd(args: argparse.Namespace) -> int:
    from gmvh_core.analysis.calibrate import Calibration, CalibrationConfig
    from gmvh_core.analysis.embed import run_embed
    from gmvh_core.analysis.pairs import format_ranking

    cal_cfg = CalibrationConfig(force_form=args.force_form)
    with writing(args.run, "gmvh embed", ["embed"]):  # (its latents, calibration and ranking)
        res = run_embed(args.run, args.data, args.tracks, args.out, args.marks, args.pair, cal_cfg)
    if res.chosen is not None:
        print(format_ranking(res.ranking, res.chosen))
        for note in res.notes:
            print(f"note: {note}")
        print(f"pair z{res.chosen.i},z{res.chosen.j}; ranking in {res.pairs}")
    elif res.pairs is not None:  # --data with a calibration made again: the run's own too
        own = Path(args.run) / "latents.csv"
        print(f"calibrated again: the run's own latents in {own}, their ranking in {res.pairs}")
    print(
        f"latents: {res.latents}\nper material: {res.by_material}\ncalibration: {res.calibration}"
    )
    cal = Calibration.load(res.calibration)
    o, law = cal.ood_score, cal.force_law
    if o is not None:
        samples = [("video alone", o.n_heldout_video, o.n_heldout_beds)]
        if o.n_heldout_force:
            samples.append(("video + force", o.n_heldout_force, o.n_heldout_beds_force))
        for inputs, n, beds in samples:
            on = "" if beds is None else f" on {beds} settled beds"
            print(f"OOD threshold ({inputs}): {n} held-out seen clips{on}")
    if law is not None:
        print(f"density from force: {force_law_line(law)}")
    model = (read_json_object(Path(args.run) / "config.json") or {}).get("model", "points")
    if model != "points":  # (estimate then refused it, naming the model, after this said
        # "calibration: ..." as of any run)
        print(f"note: a {model!r} run: its latents and calibration are for comparing with a "
              "tracked-points run's; gmvh estimate reads tracked-points runs only")  # fmt: skip
    return 0


def force_law_line(law: ForceLaw) -> str:
    """Which form of the force law is used, and each form's cross-validated error."""
    cv = ", ".join(f"{k} {v:.3f}" for k, v in (law.cv_rmse or {}).items())
    why = f" (leave-one-seen-material-out RMSE of log density: {cv})" if cv else ""
    return f"{law.form} form{why}"


def _register_estimate(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "estimate", help="relative size and density of one video, with uncertainty and OOD flag"
    )
    p.add_argument("run", type=Path, help="training run folder RUN")
    p.add_argument(
        "--video", type=Path, required=True, action="append",
        help="clip folder, video.mp4 or raw video; repeat it, or give a data set folder (each "
        "of its clips), to estimate several: a table, and one row each in --out",
    )  # fmt: skip
    p.add_argument("--force", type=Path, help="force CSV t_s,fx_n,fy_n: density from force")
    p.add_argument(
        "--time-unit", choices=sorted(TIME_UNITS), default="s", help="--force's time unit"
    )
    p.add_argument(
        "--force-unit", choices=list(FORCE_UNITS), default="N", help="--force's force unit"
    )
    p.add_argument(
        "--skip-rows", type=int_at_least(0), default=0,
        help="--force's lines above its header (an instrument's preamble)",
    )  # fmt: skip
    p.add_argument("--time-col", default="t_s", help="--force's time column (as gmvh ingest)")
    p.add_argument("--fx-col", default="fx_n", help="--force's horizontal force column")
    p.add_argument("--fy-col", default="fy_n", help="--force's vertical force column")
    p.add_argument("--force-col", help="--force's resultant-force column instead of fx/fy")
    p.add_argument(
        "--force-offset-s", type=finite_float(-MAX_TIME_S, high=MAX_TIME_S), default=None,
        help="the force time of the video's frame 0: a raw video's (as gmvh ingest; default "
        "0), or, for a clip folder's --force recorded on another clock, of the video it was "
        "ingested from (the T gmvh ingest was given; default: the clip's own clock)",
    )  # fmt: skip
    p.add_argument(
        "--tare-s", type=finite_float(0.0), default=0.0,
        help="zero --force on its first T s, before the probe touches the grains (as gmvh "
        "ingest; default: 0, not tared)",
    )  # fmt: skip
    p.add_argument(
        "--video-only",
        action="store_true",
        help="score the OOD flag from the video alone, also where the clip folder holds a "
        "force.csv (which otherwise feeds the flag: as for a phone video)",
    )
    p.add_argument("--roi", type=parse_roi, help="tracking ROI X,Y,W,H: in a raw video's own "
                   "pixels, in a clip folder's stored ones")  # fmt: skip
    p.add_argument(
        "--entry-edge", choices=EDGES, default=None, help="raw video: edge where grains enter"
    )
    p.add_argument(
        "--depth-m",
        type=finite_float(MIN_DEPTH_M, high=MAX_DEPTH_M),
        help="probe depth (m); over the clip's own depth_m where it has one",
    )
    p.add_argument(
        "--material", default="unknown", help="raw video: your label for its material (a name only)"
    )
    p.add_argument(
        "--phase-start-s",
        type=finite_float(),
        help="raw video: constant-velocity phase start",
    )
    p.add_argument(
        "--phase-end-s",
        type=finite_float(),
        help="raw video: constant-velocity phase end",
    )
    p.add_argument(
        "--max-side",
        type=max_side_arg,
        default=None,
        help="raw video: longest side of the frames as tracked (default: the training clips'; "
        "0: the video's own)",
    )
    p.add_argument(
        "--bootstrap", type=int_at_least(MIN_BOOTSTRAP), default=BOOTSTRAP_DRAWS,
        help=f"bootstrap draws (at least {MIN_BOOTSTRAP}: the interval is their 5-95%% quantiles)",
    )  # fmt: skip
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the bootstrap")
    p.add_argument(
        "--cotracker-checkpoint", type=Path, default=None,
        help="a run tracked with CoTracker: its checkpoint's path here (default: the one its "
        "tracks recorded; the weights must be the same)",
    )  # fmt: skip
    p.add_argument("--cotracker-device", default=None,
                   help="a run tracked with CoTracker: the torch device to run it on")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--out", type=Path, default=None,
        help="also write the estimates to this file: .csv (a row per video: size, densities, "
        "OOD, nearest, error) or .json (the full reports)",
    )  # fmt: skip
    p.set_defaults(func=run_estimate_cmd)


def run_estimate_cmd(args: argparse.Namespace) -> int:
    from gmvh_core.analysis.estimate import (
        ONE_VIDEO_FLAGS,
        EstimateConfig,
        check_force_flags,
        estimate,
        estimate_inputs,
        estimate_many,
        format_report,
        format_summary,
        names_clip,
    )
    from gmvh_core.io import check_not_inside_outputs, check_out_file

    if args.out is not None:  # (before any work)
        if args.out.suffix.lower() not in (".csv", ".json"):
            raise GmvhError(args.out, "--out must end in .csv or .json")
        check_out_file(args.out, probe=True)
        check_not_inside_outputs(args.out, "--out")
        check_replaces_own(args.out, _is_estimates_file, "an estimates file gmvh wrote", "--out")
    videos = estimate_inputs(args.video)
    cfg = EstimateConfig(
        video=videos[0] if videos else args.video[0],
        force=args.force,
        time_unit=args.time_unit,
        force_unit=args.force_unit,
        skip_rows=args.skip_rows,
        time_col=args.time_col,
        fx_col=args.fx_col,
        fy_col=args.fy_col,
        force_col=args.force_col,
        force_offset_s=args.force_offset_s,
        tare_s=args.tare_s,
        video_only=args.video_only,
        roi=args.roi,
        entry_edge=args.entry_edge,
        depth_m=args.depth_m,
        material=args.material,
        phase_start_s=args.phase_start_s,
        phase_end_s=args.phase_end_s,
        max_side=args.max_side,
        n_bootstrap=args.bootstrap,
        seed=args.seed,
        cotracker_checkpoint=args.cotracker_checkpoint,
        cotracker_device=args.cotracker_device,
    )
    check_force_flags(cfg)  # (a flag mistake is one refusal, not one failure per video)
    if not videos:
        raise GmvhError(args.video[0], "a data set without clips: nothing to estimate")
    sets = [v for v in args.video if (Path(v) / DATASET_NAME).is_file()]
    if len(videos) == 1 and not sets:  # (one video, given once or more)
        if not Path(videos[0]).exists():  # (before the run's reference clips are read)
            raise GmvhError(videos[0], "video not found")
        reports = [estimate(args.run, cfg)]  # (one video: its report, as ever)
        settings = _settings(args.run, cfg)
        if args.json:  # (with what it was made with, as --out FILE.json's)
            from gmvh_core.provenance import provenance

            full = {**reports[0], "settings": settings, "provenance": provenance()}
            print(json_text(full))
        else:
            print(format_report(reports[0]))
        if args.out is not None:
            _write_estimates(args.out, reports, settings)
            print(f"estimate written to {args.out}", file=sys.stderr)
        return 0
    given = [f"--{f.replace('_', '-')}" for f in ONE_VIDEO_FLAGS
             if getattr(cfg, f) != getattr(EstimateConfig(video=cfg.video), f)]  # fmt: skip
    if given:
        verb = "describes" if len(given) == 1 else "describe"
        many = f"{len(videos)} videos" if len(videos) > 1 else "a data set's clips"
        raise GmvhError(None, f"{' and '.join(given)} {verb} one video, not {many}: "
                        "ingest each raw video with its own (`gmvh ingest --video V ... --out "
                        "DATA`), then estimate the data set (`--video DATA`)")  # fmt: skip
    raw_only = [f"--{f.replace('_', '-')}" for f in ("entry_edge", "max_side")
                if getattr(cfg, f) is not None]  # fmt: skip
    folders = [v for v in videos if names_clip(v)]
    if raw_only and folders:  # (each clip folder's estimate failed on it, one by one)
        verb = "is" if len(raw_only) == 1 else "are"
        raise GmvhError(None, f"{' and '.join(raw_only)} {verb} for raw videos, and "
                        f"{len(folders)} of the {len(videos)} videos are clip folders, whose "
                        f"meta.json gives it (e.g. {folders[0]}): estimate the raw videos "
                        "apart")  # fmt: skip
    try:
        reports = estimate_many(args.run, cfg, videos)
    except KeyboardInterrupt as stop:  # the estimates finished are kept, the rest said
        done: list[dict[str, Any]] = getattr(stop, "done", [])
        if args.out is not None:
            left = [{"video": str(v), "clip": None, "error": "not estimated: interrupted"}
                    for v in videos[len(done):]]  # fmt: skip
            _write_estimates(args.out, [*done, *left], _settings(args.run, cfg))
            print(
                f"interrupted after {len(done)} of {len(videos)} videos: their estimates, and "
                f"the rest marked not estimated, are in {args.out}",
                file=sys.stderr,
            )
        raise  # (as it came: a kill stays a kill, exit 143)
    settings = _settings(args.run, cfg)
    print(json_text(_estimates_json(reports, settings)) if args.json
          else format_summary(reports))  # fmt: skip
    if args.out is not None:
        _write_estimates(args.out, reports, settings)
        print(f"estimates written to {args.out}", file=sys.stderr)
    failed = [r for r in reports if "error" in r]
    if failed:
        good = len(reports) - len(failed)
        kept = f"; the other {good} estimates are in {args.out}" if args.out and good else ""
        raise GmvhError(None, f"{len(failed)} of {len(reports)} videos failed (first: "
                        f"{failed[0]['error']}){kept}")  # fmt: skip
    return 0


def _is_estimates_file(path: Path) -> bool:
    """Whether `path` holds estimates `gmvh estimate --out` wrote (so replacing it loses no
    file of the user's): the CSV's header, or the JSON's `estimates` list."""

    try:
        if path.stat().st_size == 0:  # (an empty file: `mktemp`'s, say)
            return True
        if path.suffix.lower() == ".csv":
            with path.open("rb") as f:
                return f.read(64).removeprefix(b"\xef\xbb\xbf").startswith(b"video,clip,material,")
        d = json_loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(d, dict) and isinstance(d.get("estimates"), list)


# the CSV's last columns, each row's: a CSV holds no provenance block (the JSON's)
SETTINGS_COLUMNS = ("model_id", "seed", "bootstrap", "gmvh_commit")


def _settings(run: Path, cfg: Any) -> dict[str, Any]:
    """What the estimates were made with, beside each output: the run and its model (the
    SHA-1 of its weights, as metrics.json's), and the bootstrap's seed and draws (its
    intervals depend on them; given by default, they were recorded nowhere), and the gmvh
    commit that made them (a CSV has no other place for it)."""
    from gmvh_core.analysis.calibrate import model_id
    from gmvh_core.provenance import code_provenance

    return {"run": str(run.resolve()), "model_id": model_id(run), "seed": cfg.seed,
            "bootstrap": cfg.n_bootstrap,
            "gmvh_commit": code_provenance()["git_commit"]}  # fmt: skip


def _estimates_json(reports: list[dict[str, Any]], settings: dict[str, Any]) -> dict[str, Any]:
    from gmvh_core.provenance import provenance

    return {"estimates": reports, "settings": settings, "provenance": provenance()}


def _write_estimates(path: Path, reports: list[dict[str, Any]], settings: dict[str, Any]) -> None:
    """The estimates as CSV rows (`estimate.SUMMARY_COLUMNS` and `SETTINGS_COLUMNS`) or the
    full JSON reports."""
    import csv
    import io

    from gmvh_core.analysis.estimate import SUMMARY_COLUMNS, summary_row
    from gmvh_core.io import atomic_write_json, atomic_write_text

    if path.suffix.lower() == ".json":
        atomic_write_json(path, _estimates_json(reports, settings))
        return
    buf = io.StringIO()
    columns = (*SUMMARY_COLUMNS, *SETTINGS_COLUMNS)
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for rep in reports:
        writer.writerow({**summary_row(rep), **{k: settings[k] for k in SETTINGS_COLUMNS}})
    atomic_write_text(path, buf.getvalue())


def _register_analyze(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "analyze", help="property estimation beside controls (PCA, untrained, first step, chance)"
    )
    p.add_argument("run", type=Path, help="training run folder RUN")
    p.add_argument("--seeds", type=int_at_least(1), default=3, help="seeds of every seeded method")
    p.add_argument(
        "--seed-epochs", type=int_at_least(0), default=0, help="epochs of retrained seeds"
    )
    p.add_argument("--lomo", action="store_true", help="leave-one-material-out evaluation")
    p.add_argument(
        "--lomo-clips",
        type=int_at_least(MIN_CLIPS),
        default=10,
        help=f"clips per material in LOMO (at least {MIN_CLIPS})",
    )
    p.add_argument("--lomo-epochs", type=int_at_least(1), default=10, help="epochs per LOMO run")
    p.add_argument(
        "--external",
        nargs=2,
        action="append",
        default=[],
        metavar=("DATA", "TRACKS"),
        help="another data set and its tracks: OOD flag rates and density-only check",
    )
    p.add_argument(
        "--ood-mode",
        default="materials",
        choices=("materials", "clips"),
        help="threshold of the old latent-distance rule only (its column in the OOD tables); "
        "the OOD flag itself is the calibrated score, whose threshold is conformal",
    )
    _force_form_arg(p)
    p.set_defaults(func=run_analyze_cmd)


def check_external_tracks(data: Path, clips: list[Any], tracks: Path) -> None:
    """--external's tracks hold every clip's file (`clips`, as loaded; that they are of its
    data set, check_external says): refused after the controls had trained, it cost minutes
    (found by a walkthrough)."""
    from gmvh_core.tracking.result import tracks_path

    for clip in clips:
        path = tracks_path(tracks, clip.material, clip.clip_id)
        if not path.is_file():
            raise GmvhError(path, f"tracks file not found, of {data}'s clip {clip.key} (run "
                            f"`gmvh track {data} --out {tracks}`)")  # fmt: skip


def run_analyze_cmd(args: argparse.Namespace) -> int:
    from gmvh_core.analysis.analyze import PROPERTIES_JSON, PROPERTIES_MD, AnalyzeConfig, analyze
    from gmvh_core.analysis.calibrate import CalibrationConfig
    from gmvh_core.analysis.embed import check_external

    for data, tracks in args.external:  # before the controls train for minutes
        clips = check_external(args.run, data, tracks, "--external").clips
        if not Path(tracks).is_dir():
            raise GmvhError(tracks, "tracks folder not found (run `gmvh track`)")
        check_external_tracks(Path(data), clips, Path(tracks))
    cfg = AnalyzeConfig(
        seeds=args.seeds,
        seed_epochs=args.seed_epochs,
        lomo=args.lomo,
        lomo_clips=args.lomo_clips,
        lomo_epochs=args.lomo_epochs,
        external=[(str(d), str(t)) for d, t in args.external],
        calibration=CalibrationConfig(ood_mode=args.ood_mode, force_form=args.force_form),
    )
    check_writes_into(args.run, "gmvh analyze", "its controls, folds and properties")
    with writing(args.run, "gmvh analyze", ["analyze"]):  # (its controls, folds and properties)
        analyze(args.run, cfg)
    print((args.run / PROPERTIES_MD).read_text(encoding="utf-8"))
    print(f"wrote {args.run / PROPERTIES_JSON} and {args.run / PROPERTIES_MD}")
    return 0
