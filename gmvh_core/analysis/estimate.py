"""`gmvh estimate`: relative size and density of one video, with uncertainty and OOD flag.

The video may be a clip folder, a clip's `video.mp4`, or any raw video (ingested into a
temporary clip first: material "unknown" unless `--material`, no force unless `--force`,
entry edge, ROI, depth and the constant-velocity phase from flags; without phase flags or a
force to detect it from, the whole video is the phase, and the report says so). It is
tracked with the tracking config of the run's training tracks, featurized, encoded, and read
through `RUN/calibration.json` (made by `gmvh embed`; made here if missing or older than the
calibrated OOD score).

OOD flag: the calibrated score of ood.py over its threshold, or tracking failed. The score
uses the latent, the tracks' motion statistics (motion.py), how the holes in the bed grow in
the video (appearance.py, where the backdrop above the bed is plain), and the force too when
there is one (the clip's own force recording, or `--force`).
"""

from __future__ import annotations

import logging
import math
import os
import re
import shlex
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.analysis.appearance import track_appearance
from gmvh_core.analysis.bootstrap import PropertyEstimate, estimate_latent
from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration, CalibrationConfig
from gmvh_core.analysis.ood import OodScore
from gmvh_core.errors import GmvhError
from gmvh_core.fields import finite_number, paths_as_given
from gmvh_core.io import check_regular
from gmvh_core.presets import BOOTSTRAP_DRAWS, MIN_BOOTSTRAP
from gmvh_core.recording import (
    DATASET_NAME,
    FPS_TOLERANCE,
    META_NAME,
    VIEW_TOLERANCE,
    Clip,
    ClipMeta,
    Force,
    load_clip,
)
from gmvh_core.tracking.result import TrackResult, tracks_path

log = logging.getLogger(__name__)


@dataclass
class EstimateConfig:
    """One `gmvh estimate` call."""

    video: Path  # clip folder, a clip's video.mp4, or a raw video file
    force: Path | None = None  # force CSV (t_s,fx_n,fy_n) for density from force
    time_unit: str = "s"  # the force CSV's time unit (s or ms)
    force_unit: str = "N"  # the force CSV's force unit (N, mN or kN)
    skip_rows: int = 0  # the force CSV's lines above its header (an instrument's preamble)
    time_col: str = "t_s"  # the force CSV's columns, as gmvh ingest names them (--time-col...)
    fx_col: str = "fx_n"
    fy_col: str = "fy_n"
    force_col: str | None = None  # a resultant-force column instead of fx/fy
    # the force time (s) of the video's frame 0: a raw video's, as gmvh ingest's (None: 0); a
    # clip folder's --force recorded on another clock than its meta.json's (None: the same)
    force_offset_s: float | None = None
    tare_s: float = 0.0  # zero --force on its first tare_s seconds, as gmvh ingest's (0: not)
    video_only: bool = False  # leave a clip folder's own force.csv out of the OOD score too
    roi: list[int] | None = None  # tracking ROI X,Y,W,H (source pixels of a raw video)
    # raw video: where new grains enter the view (None: ingest's default, bottom; a clip folder
    # has its own)
    entry_edge: str | None = None
    depth_m: float | None = None  # probe depth (m) when the clip does not say
    material: str = "unknown"  # raw video: the user's name for its material (a label only)
    phase_start_s: float | None = None  # raw video: constant-velocity phase start (s)
    phase_end_s: float | None = None  # raw video: phase end (s)
    # raw video: longest side of its frames as tracked, scaled down only (None: the training
    # clips' longest side, so that grains of the same view span as many pixels; 0: its own)
    max_side: int | None = None
    n_bootstrap: int = BOOTSTRAP_DRAWS  # bootstrap draws
    seed: int = 0  # seed of the bootstrap
    # a run tracked with CoTracker: where its checkpoint is now (it must hold the same weights),
    # and the torch device to run it on (None: as the run's tracks recorded)
    cotracker_checkpoint: Path | None = None
    cotracker_device: str | None = None

    def __post_init__(self) -> None:  # (the CLI's flags check these too, with its own words)
        paths_as_given(self)
        if self.roi is not None and (
            len(self.roi) != 4
            or not all(
                isinstance(v, int | np.integer) and not isinstance(v, bool) for v in self.roi
            )
        ):
            raise GmvhError(None, f"roi must be 4 integers x, y, w, h, not {self.roi!r}")
        if (
            isinstance(self.n_bootstrap, bool)
            or not isinstance(self.n_bootstrap, int)
            or (self.n_bootstrap < MIN_BOOTSTRAP)
        ):
            raise GmvhError(None, f"n_bootstrap must be an integer >= {MIN_BOOTSTRAP} (fewer "
                            f"give no 5-95% interval), not {self.n_bootstrap!r}")  # fmt: skip
        if not isinstance(self.video, str | os.PathLike):
            raise GmvhError(None, f"video must be a path, not {self.video!r}")
        if self.depth_m is not None and not (finite_number(self.depth_m) and self.depth_m > 0):
            # (0.0 read as "not given" and the clip's own depth taken; inf gave a -inf density)
            raise GmvhError(None, f"depth_m must be a positive number of metres (or None: the "
                            f"clip's own), not {self.depth_m!r}")  # fmt: skip
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise GmvhError(None, f"seed must be an integer, not {self.seed!r}")
        if self.force_offset_s is not None and not finite_number(self.force_offset_s):
            raise GmvhError(None, f"force_offset_s must be a finite number of seconds (or None: "
                            f"the video's own clock), not {self.force_offset_s!r}")  # fmt: skip


PHASE_MIN_FORCE_SAMPLES = 5  # a --force over a clip folder's phase: fewer are no drag's
CALIBRATE_WAIT_S = 600.0  # how long an estimate waits for another command embedding the run


def check_calibration_dim(cal: Calibration, dim: int, path: Path) -> None:
    """A calibration's latent arrays must be of the run's latent size `dim`."""
    for name, ok in (
        ("latent_mean", lambda s: s == (dim,)),
        ("latent_std", lambda s: s == (dim,)),
        ("ref_latents", lambda s: len(s) == 2 and s[1] == dim),
        ("within_cov", lambda s: s == (dim, dim)),
    ):
        a = np.asarray(getattr(cal, name), dtype=float)
        if not ok(a.shape):
            raise GmvhError(
                path, f"{name} has shape {a.shape}, not that of the run's {dim}-D latent: it "
                "belongs to another run (`gmvh embed RUN` makes this run's)",
            )  # fmt: skip


def load_calibration(run_dir: str | Path, data: str | Path | None = None) -> Calibration:
    """RUN/calibration.json, made (by embedding the run's own split) when missing, and made
    again with its own settings when an older gmvh wrote it, or (given the run's `data`) when
    the data set's catalog holds other values of its seen materials than it was made on. One
    calibrated on the user's class marks is not remade (the marks file is not kept): the
    error says how."""
    run_dir, data = Path(run_dir), None if data is None else Path(data)
    path = run_dir / CALIBRATION_NAME
    cfg = CalibrationConfig()

    def stale(cal: Calibration) -> str | None:
        from gmvh_core.analysis.known import data_set_drift

        why = cal.stale(run_dir)
        return why if why is not None or data is None else data_set_drift(cal, data)

    what = "the calibration it lacks"
    if path.is_file():
        cal = Calibration.load(path)
        why = stale(cal)
        if why is None:
            return cal
        what = f"its calibration again (calibration.json {why})"
        if "class" in (cal.size_kind, cal.density_kind):
            again = f"gmvh embed {shlex.quote(str(run_dir))} --marks FILE"
            raise GmvhError(path, f"{why} and was calibrated on class marks: run `{again}` "
                            "again with your marks")  # fmt: skip
        cfg = cal.settings()
        log.info("%s %s: calibrating again with its settings", path, why)
    else:
        log.info("%s missing: embedding the run's clips to calibrate", path)
    from gmvh_core.analysis.embed import run_embed, users_pair
    from gmvh_core.io import check_writes_into, writing

    check_writes_into(run_dir, "gmvh estimate", f"{what}, as `gmvh embed RUN` makes it,")

    # (as `gmvh embed RUN` makes it: with the run's latents and axis pairs beside it, holding
    # the run's "embed" part as that command does; another estimate calibrating it is waited
    # for, and its calibration taken)
    with writing(run_dir, "gmvh estimate (calibrating the run)", ["embed"], CALIBRATE_WAIT_S):
        if path.is_file():
            made = Calibration.load(path)
            if stale(made) is None:  # (made meanwhile)
                return made
        pair = users_pair(run_dir)  # (the pair chosen with `gmvh embed --pair` was reset)
        return Calibration.load(run_embed(run_dir, cfg=cfg, pair=pair).calibration)


PLACEHOLDER = {  # (the simulator's fields; its size, density and classes are not known)
    "sim_radius_mm": 1.0, "size_rel_std": 0.1, "shape": "round", "n_vertices": 6,
    "aspect": 1.0, "friction": 0.5, "restitution": 0.0, "cohesion": 0.0,
    "colour": [128, 128, 128], "colour_var": 0.1, "texture": 0.0,
}  # fmt: skip


def material_label(text: str) -> str:
    """A catalog-safe name (snake_case) for the user's material label."""
    from gmvh_core.args import ascii_letters

    name = re.sub(r"[^a-z0-9]+", "_", ascii_letters(text.strip()).lower()).strip("_")
    if not name:
        raise GmvhError(None, f"--material {text!r} has no ASCII letters or digits (it labels "
                        "the estimate's clip and catalog entry): give one that has")  # fmt: skip
    from gmvh_core.catalog import NAME_MAX

    if len(name) > NAME_MAX:  # (the query catalog's refusal named the video, not the flag)
        raise GmvhError(None, f"--material {text[:40]!r}...: a label of {len(name)} characters; "
                        f"at most {NAME_MAX}")  # fmt: skip
    return name


def query_catalog(tmp: Path, name: str) -> Path:
    """A one-material catalog for the ingested query clip: its values are placeholders that
    nothing reads (ingest needs a catalog entry; the estimate uses the video alone)."""
    import json

    lines = [f"[materials.{name}]", f'label = "{name} (unknown material of a raw video)"',
             'note = "placeholder values: gmvh estimate does not read them"']  # fmt: skip
    lines += [f"{k} = {json.dumps(v)}" for k, v in PLACEHOLDER.items()]
    path = tmp / "query_catalog.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


PHASE_MARGIN_S = 0.25  # raw video kept on each side of a given phase (estimate reads the
# phase, and a long recording converted whole took minutes)


def _ingest(cfg: EstimateConfig, tmp: Path, max_side: int | None) -> Clip:
    from gmvh_core.ingest.core import IngestConfig, ingest

    if cfg.force is not None and not cfg.depth_m:  # (a raw video gives none: said before its
        # conversion, minutes for a long one)
        raise GmvhError(cfg.video, "density from force needs the probe depth (--depth-m)")
    name = material_label(cfg.material)
    icfg = IngestConfig(
        video=cfg.video, material=name, out=tmp / "data", force=cfg.force,
        mapping=force_columns(cfg),
        force_offset_s=cfg.force_offset_s or 0.0, tare_s=cfg.tare_s,
        clip_id="query", catalog=query_catalog(tmp, name),
        entry_edge=cfg.entry_edge or IngestConfig.entry_edge, roi=cfg.roi, depth_m=cfg.depth_m,
        phase_start_s=cfg.phase_start_s, phase_end_s=cfg.phase_end_s,
        max_side=IngestConfig.max_side if max_side is None else max_side,
        phase_margin_s=PHASE_MARGIN_S,
    )  # fmt: skip
    try:
        return ingest(icfg)
    except GmvhError as exc:  # (the hint estimate's own read of --force gave, before its
        # ingest alone read a raw video's)
        if cfg.force is not None and exc.where == str(cfg.force):
            raise GmvhError(exc.where, column_hint(exc.problem)) from None
        raise


def phase_note(clip: Clip, cfg: EstimateConfig, ingested: bool) -> dict[str, Any]:
    """Where the constant-velocity phase came from, and its span (s)."""
    if not ingested:
        source = "the clip's meta.json"
    elif cfg.phase_start_s is not None and cfg.phase_end_s is not None:
        source = "--phase-start-s/--phase-end-s"
    elif cfg.phase_start_s is not None or cfg.phase_end_s is not None:
        given = "start" if cfg.phase_start_s is not None else "end"
        other = "end" if given == "start" else "start"
        source = (f"--phase-{given}-s and, for its {other}, the force (detected)" if cfg.force
                  else f"--phase-{given}-s and, for its {other}, the whole video")  # fmt: skip
    elif clip.meta.extra.get("ingest", {}).get("phase_detected"):
        source = "the force (detected)"
    else:
        source = "the whole video (no force and no --phase-start-s/--phase-end-s)"
    return {"start_s": clip.meta.phase_start_s, "end_s": clip.meta.phase_end_s, "source": source}


def resolve_clip(
    cfg: EstimateConfig, tmp: Path, train_side: int | None = None
) -> tuple[Clip, bool]:
    """The clip to estimate, and whether it was ingested from a raw video (its frames scaled
    down to `--max-side`, else down to the training clips' longest side `train_side`)."""
    v = Path(cfg.video)
    if not v.exists():
        raise GmvhError(v, "video not found")
    folder = v if v.is_dir() else v.parent
    if v.is_dir() and (v / DATASET_NAME).is_file():  # (the command gives its clips one by one)
        raise GmvhError(v, "a data set folder: estimate its clips (`gmvh estimate RUN "
                        "--video DATA`; in Python estimate_many(RUN, cfg, "
                        "estimate_inputs([DATA])))")  # fmt: skip
    if v.is_dir():
        check_regular(v / META_NAME)
        if not (v / META_NAME).is_file():
            raise GmvhError(
                v, f"a folder without {META_NAME}: give a clip folder (DATA/<material>/<clip>), "
                "a data set folder (each of its clips) or a video file",
            )  # fmt: skip
    if names_clip(v):
        if cfg.phase_start_s is not None or cfg.phase_end_s is not None:
            raise GmvhError(v, "--phase-start-s/--phase-end-s are for a raw video; this clip's "
                            "meta.json gives its phase")  # fmt: skip
        if cfg.material != "unknown":
            raise GmvhError(v, "--material is for a raw video; this clip's meta.json names it")
        if cfg.entry_edge is not None:
            raise GmvhError(v, "--entry-edge is for a raw video; this clip's meta.json gives it")
        if cfg.max_side is not None:
            raise GmvhError(v, "--max-side is for a raw video; a clip folder is tracked at the "
                            "size it was ingested at")  # fmt: skip
        clip = load_clip(folder)
        if v.is_file() and v.resolve() != clip.video_path.resolve():
            raise GmvhError(
                v, f"a file of the clip {folder}, not its video: give the clip folder or "
                f"{clip.video_path.name}",
            )  # fmt: skip
        return clip, False
    return _ingest(cfg, tmp, train_side if cfg.max_side is None else cfg.max_side), True


def names_clip(video: Path) -> bool:
    """Whether a --video names a clip folder (or a file in one), not a raw video."""
    return video.is_dir() or (video.parent / META_NAME).is_file()


def track_config_of(
    run_cfg: Any, split_keys: list[str], run_dir: Path | None = None
) -> tuple[Any, int]:
    """The tracking config of the run's training tracks (so the input shape matches), less
    their entry edge: stored tracks record the edge of their own clip, and the clip estimated
    here has its own (its meta.json, or `--entry-edge` for a raw video); and the frames a step
    those tracks took (their config's `frame_stride`, or what 0, "auto", chose for them). Read
    from RUN/inputs.json (learn.inputs) when `run_dir` has one, else from the tracks."""
    from gmvh_core.learn.inputs import INPUTS_NAME, read_inputs, tracks_config_of
    from gmvh_core.tracking.config import TrackConfig

    rec = read_inputs(run_dir) if run_dir is not None else None
    if rec is not None:  # (kept in the run: its tracks may be elsewhere, or not sent with it)
        found: tuple[dict[str, Any], int] | None = (rec["track_config"], int(rec["frame_stride"]))
    else:
        found = tracks_config_of(run_cfg.tracks, split_keys)
    if found is None:
        raise GmvhError(run_cfg.tracks, "no training tracks to take the tracking config from"
                        + (f", and the run has no {INPUTS_NAME} (send it with the run)"
                           if run_dir is not None else ""))  # fmt: skip
    config = replace(TrackConfig.from_json(found[0]), entry_edge=None)
    return config, max(found[1], 1)


def run_track_config(
    run: Any, cfg: EstimateConfig | None = None, need_file: bool = True
) -> tuple[Any, int]:
    """`track_config_of` the run, with `cfg`'s CoTracker checkpoint and device over the ones
    its tracks recorded (a run sent to a collaborator, or a checkpoint moved); with
    `need_file`, the checkpoint must be there (tracking is to come)."""
    from gmvh_core.tracking.cotracker import relocated

    tcfg, stride = track_config_of(run.cfg, run.split.train, run.path)
    if cfg is not None and (cfg.cotracker_checkpoint or cfg.cotracker_device) is not None:
        unpinned = tcfg.cotracker_weights is None
        tcfg = relocated(tcfg, cfg.cotracker_checkpoint, cfg.cotracker_device,
                         "--cotracker-checkpoint and --cotracker-device")  # fmt: skip
        if need_file and unpinned and cfg.cotracker_checkpoint is not None:  # (once a video)
            log.warning("%s: the run's tracks recorded no SHA-1 of their CoTracker checkpoint, "
                        "so this one cannot be checked to hold the weights they were made "
                        "with", cfg.cotracker_checkpoint)  # fmt: skip
    moved = cfg is not None and cfg.cotracker_checkpoint is not None  # (checked by relocated)
    if (
        tcfg.backend == "cotracker"
        and need_file
        and not moved
        and not Path(tcfg.cotracker_checkpoint or "").is_file()
    ):
        raise GmvhError(tcfg.cotracker_checkpoint, "the CoTracker checkpoint this run's "
                        "tracks were made with is not there: give it with "
                        "--cotracker-checkpoint PATH")  # fmt: skip
    return tcfg, stride


def matched_stride(fps: float, train_fps: Any, train_stride: int) -> int | None:
    """Frames per tracked step that make a step span the training clips' time: the training
    stride times fps / train_fps when that is a whole number of at least 2 (a 60 fps video
    against 30 fps training: every 2nd frame); None when it is not (or nothing to match)."""
    if not isinstance(train_fps, (int, float)) or train_fps <= 0 or train_stride < 1:
        return None
    k = fps / train_fps * train_stride
    whole = round(k)
    if whole < 2 * train_stride or abs(k / whole - 1) > FPS_TOLERANCE:
        return None
    return int(whole)


def check_phase_holds(clip: Clip, tcfg: Any, source: str) -> None:
    """A raw video's phase must hold the run's tracked steps: said with where the phase came
    from (`source`, phase_note's) and the flags that set it."""
    first, stop = clip.meta.phase_frames()
    n = stop - first
    stride = tcfg.frame_stride or max(n // tcfg.steps, 1)
    need = tcfg.steps * stride
    if n < need:
        m = clip.meta
        runs = f"the run tracks {tcfg.steps} steps of {stride} frame(s)"
        # (the source's frames: estimate converts only a given phase's part of a raw video)
        total = int(m.extra.get("ingest", {}).get("video", {}).get("frames") or m.n_frames)
        if total < need:  # no phase flags can help: the whole video is too short
            raise GmvhError(
                clip.video_path,
                f"the video holds {total} frames ({total / m.fps:.2f} s), and {runs}: "
                f"{need} frames, {need / m.fps:.2f} s of the drag at constant velocity; film a "
                "longer drag",
            )
        clock = " (on the force's clock)" if m.has_force else ""
        raise GmvhError(
            clip.video_path,
            f"its constant-velocity phase {m.phase_start_s:.2f}..{m.phase_end_s:.2f} s (from "
            f"{source}) holds {n} frames, and {runs}: give --phase-start-s/--phase-end-s"
            f"{clock} to span at least {need} frames, {need / m.fps:.2f} s",
        )


def clip_tracks(
    clip: Clip,
    run: Any,
    ingested: bool,
    roi: list[int] | None,
    train: dict[str, Any] | None,
    phase_source: str | None = None,
    cfg: EstimateConfig | None = None,
) -> TrackResult:
    """Stored tracks of a run's own clip, else track it with the run's tracking config (with
    `matched_stride` frames per step where the video's frame rate is a whole multiple of the
    training clips' in `train`, training_view's). A raw video's phase (from `phase_source`) is
    checked to hold the steps first."""
    from gmvh_core.tracking.core import track_clip

    stored = tracks_path(run.cfg.tracks, clip.material, clip.clip_id)
    own = Path(run.cfg.data).resolve() == clip.path.parent.parent.resolve()
    if own and not ingested and roi is None and stored.is_file():
        result = TrackResult.load(stored)
        result.check_fits(clip.meta, stored, clip.path)  # (as training reads them)
        return result
    tcfg, train_stride = run_track_config(run, cfg)
    stride = matched_stride(clip.meta.fps, (train or {}).get("fps"), train_stride)
    if stride is not None:
        log.info("%g fps: tracking every %d frames, as the training clips' %g fps", clip.meta.fps,
                 stride, (train or {})["fps"])  # fmt: skip
        tcfg = tcfg.with_(frame_stride=stride)
    if phase_source is not None:
        check_phase_holds(clip, tcfg, phase_source)
    log.info("tracking %s (%s backend)", clip.path, tcfg.backend)
    use_roi = None if ingested or roi is None else (roi[0], roi[1], roi[2], roi[3])
    return track_clip(clip, tcfg, use_roi)


def phase_force_curve(
    clip: Clip, cfg: EstimateConfig, ingested: bool, n: int, force: Force | None,
    shift: float = 0.0,
) -> tuple[np.ndarray | None, str | None]:  # fmt: skip
    """The clip's force over its phase [n] (N) and where it came from: `--force` (`force`, as
    read_force read it; its clock `shift` s behind the clip's, `clock_shift`), else the clip's
    own force recording (then it feeds the OOD score only), else (None, None). Errors name
    the log's own times."""
    if cfg.force is None:
        if ingested or not clip.meta.has_force or cfg.video_only:
            return None, None
        try:  # (as --force is checked: one with no samples in the phase fed the OOD score a
            # straight line bridged over it, without a word)
            _check_phase_sampling(clip.load_force(), clip.force_path, clip.meta)
        except GmvhError as exc:
            log.warning("%s; it is left out of the OOD score (video alone)", exc)
            return None, None
        return clip.phase_force(n), "the clip's force.csv, used for the OOD score only"
    if ingested:
        return clip.phase_force(n), "--force"
    assert force is not None  # (read from cfg.force before tracking)
    from gmvh_core.ingest.core import check_tare  # (as ingest checks it)

    meta = clip.meta  # (its phase on the log's clock)
    if shift:
        meta = replace(meta, phase_start_s=meta.phase_start_s - shift,
                       phase_end_s=meta.phase_end_s - shift)  # fmt: skip
    check_tare(force, cfg.tare_s, meta.phase_start_s, cfg.force)
    try:
        f = force.resample(meta.phase_start_s, meta.phase_end_s, n)
    except GmvhError as exc:
        hint = (f" (its times read as {cfg.time_unit}: check --time-unit, and --force-offset-s "
                "T where it was recorded on another clock, T the force time of frame 0 of the "
                "video the clip was ingested from)")  # fmt: skip
        raise GmvhError(cfg.force, exc.problem + hint) from None
    _check_phase_sampling(force, cfg.force, meta, cfg.time_unit)
    return f, "--force"


def clock_shift(clip: Clip, offset_s: float | None) -> float:
    """How far a clip folder's --force clock runs behind the clip's own (its meta.json's
    times): a time t of the clip is t - shift of the log. `offset_s` is the force time of the
    source video's frame 0, as `gmvh ingest --force-offset-s` took it: the clip's video.mp4
    starts `source_frames[0]` frames into that video (ingest keeps the phase and a margin),
    and meta.json puts its frame 0 at `video_start_s`. So a clip ingested with the same log
    and offset reads it unmoved. None: the same clock (0)."""
    if offset_s is None:
        return 0.0
    first = source_first_frame(clip.meta)
    return clip.meta.video_start_s - (offset_s + first / clip.meta.fps)


def source_first_frame(meta: Any) -> int:
    """The source video's frame that an ingested clip's video.mp4 starts at (meta.json's
    extra.ingest.source_frames[0]); 0 for a clip made whole (the simulator's) or a hand edit
    that does not say."""
    ingest = meta.extra.get("ingest") if isinstance(meta.extra, dict) else None
    frames = ingest.get("source_frames") if isinstance(ingest, dict) else None
    first = frames[0] if isinstance(frames, list) and frames else None
    if isinstance(first, int) and not isinstance(first, bool) and first >= 0:
        return first
    return 0


def _check_phase_sampling(force: Force, where: Path, meta: Any, time_unit: str = "s") -> None:
    """ingest's check_sampling over the clip's phase, which is what is read (a few samples
    give its mean, but a clock in ms read as seconds leaves one or two)."""
    from gmvh_core.ingest.core import check_sampling

    check_sampling(force, where, meta.phase_start_s, meta.phase_end_s, 1 / meta.fps, {},
                   time_unit, span="the clip's phase", fix="give a force recording without it",
                   min_samples=PHASE_MIN_FORCE_SAMPLES)  # fmt: skip


def window_curve(
    run: Any, clip: Clip, result: TrackResult, curve: np.ndarray | None, given: Force | None,
    cfg: EstimateConfig, shift: float = 0.0,
) -> np.ndarray | None:  # fmt: skip
    """The force over the run's force window (what its model predicts, for the OOD score's
    force part): the phase curve itself, or for "tracked" the same force over the tracked
    frames' span. (The density from force reads the phase's mean, as its law was fit on.)"""
    window = getattr(run.cfg, "force_window", "phase")
    if curve is None or window == "phase":
        return curve
    from gmvh_core.learn.data import force_span

    src = given if cfg.force is not None and given is not None else clip.load_force()
    t0, t1 = force_span(clip, window, np.asarray(result.frame_index))
    if src is given:  # (on the log's clock)
        t0, t1 = t0 - shift, t1 - shift
    try:
        return src.resample(t0, t1, len(curve))
    except GmvhError as exc:  # (the message named no file)
        raise GmvhError(cfg.force if given is not None else clip.force_path, exc.problem) from None


def force_columns(cfg: EstimateConfig) -> Any:
    """The `ColumnMapping` of cfg's --force (its columns, units and preamble)."""
    from gmvh_core.ingest.forcecsv import ColumnMapping

    return ColumnMapping(time_col=cfg.time_col, fx_col=cfg.fx_col, fy_col=cfg.fy_col,
                         force_col=cfg.force_col, time_unit=cfg.time_unit,
                         force_unit=cfg.force_unit, skip_rows=cfg.skip_rows)  # fmt: skip


def read_force(path: Path, mapping: Any = None) -> Force:
    """A `--force` CSV, read as `gmvh ingest --force` reads it (BOM, ; and #; `mapping`: its
    columns, default t_s, fx_n, fy_n in s and N)."""
    from gmvh_core.ingest.forcecsv import ColumnMapping, read_columns_csv

    mapping = mapping or ColumnMapping()
    try:
        return read_columns_csv(path, mapping)
    except GmvhError as exc:
        raise GmvhError(exc.where, column_hint(exc.problem)) from None


def column_hint(problem: str) -> str:
    """A --force's missing-column problem with estimate's flags for it (a preamble's hint
    says what to do already); any other problem as it is."""
    if not problem.startswith("missing column") or "--skip-rows" in problem:
        return problem
    return problem + (" (name the columns with --time-col, --fx-col and --fy-col, or "
                      "--force-col, as `gmvh ingest` takes them)")  # fmt: skip


def clip_force(
    clip: Clip, cfg: EstimateConfig, curve: np.ndarray | None
) -> tuple[float, float] | None:
    """(mean phase force N, depth m) for density from force (only with --force), or None."""
    if cfg.force is None or curve is None:
        return None
    depth = cfg.depth_m or clip.meta.depth_m
    if not depth:
        raise GmvhError(clip.path, "density from force needs the probe depth (--depth-m)")
    return float(curve.mean()), float(depth)


def _sample(sc: dict[str, Any]) -> str:
    """'150 held-out seen clips on 10 settled beds' (older estimates: 'held-out seen clips')."""
    n, beds = sc.get("heldout_clips"), sc.get("heldout_beds")
    if n is None:
        return "held-out seen clips"
    if beds is None or beds >= n:
        return f"{n} held-out seen clips"
    return f"{n} held-out seen clips on {beds} settled beds (a new bed may be flagged more often)"


def _heldout_beds(o: OodScore, force: bool) -> int | None:
    """The settled beds of the held-out sample that calibrated the score used (None: not
    counted). A calibration older than the count for the force sample has it only where every
    held-out clip has force."""
    if not force:
        return o.n_heldout_beds
    if o.n_heldout_beds_force is not None or o.n_heldout_force != o.n_heldout_video:
        return o.n_heldout_beds_force
    return o.n_heldout_beds


def ood_report(
    run: Any, cal: Calibration, x: np.ndarray, z: np.ndarray, curve: np.ndarray | None,
    source: str | None, appear: np.ndarray | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The calibrated OOD score of one clip (inputs x [1, ...], latent z [l], force [S],
    appearance statistics [1, A] or None)."""
    from gmvh_core.analysis.motion import motion_features
    from gmvh_core.analysis.ood import force_features, ood_scores

    assert cal.ood_score is not None  # load_calibration makes it
    feats = None
    if curve is not None:
        raw = np.asarray(curve, dtype=np.float32)[None]
        feats = force_features(raw, run.predict(x), run.normalize_force(raw))
    inv = np.linalg.inv(np.asarray(cal.within_cov))
    motion = motion_features(x[0])[None]
    ref = np.asarray(cal.ref_latents)
    o = cal.ood_score
    res = ood_scores(o, ref, z[None], inv, feats, motion, appear)
    has_force = bool(np.isfinite(res.force[0]))
    has_motion = bool(np.isfinite(res.motion[0]))
    has_appear = bool(np.isfinite(res.appearance[0]))
    return {
        "score": float(res.score[0]),
        "threshold": float(res.threshold[0]),
        "false_alarm_bound": float(res.bound[0]),
        "heldout_clips": o.n_heldout_force if has_force else o.n_heldout_video,
        "heldout_beds": _heldout_beds(o, has_force),
        "latent_part": float(res.latent[0]),
        "motion_part": float(res.motion[0]) if has_motion else None,
        "appearance_part": float(res.appearance[0]) if has_appear else None,
        "force_part": float(res.force[0]) if has_force else None,
        "part_scales": {
            n: float(v) if np.isfinite(v) else None
            for n, v in zip(("latent", "motion", "appearance", "force"), res.scales[0], strict=True)
        },
        "inputs": "video + force" if has_force else "video alone",
        "force_source": source if has_force else None,
        # (a force was read but the score could not use it: said, not dropped without a word)
        "force_note": None if has_force or curve is None else _unused_force(o, curve),
        "flag": bool(res.flag[0]),
    }


def _unused_force(o: Any, curve: np.ndarray) -> str:
    """Why the OOD score left out the force part of a clip whose force it had (the order of
    `ood.ood_scores`' and `force_features`' own conditions; the curve is the resultant, so a
    mean of 0 N is a constant 0)."""
    f = np.asarray(curve, dtype=float)
    video = "the score is the video's alone"
    if not (o.force_ref and o.force_unit and o.force_scale):
        return (f"the calibration has no force part (too few of its seen clips had a force to "
                f"scale one by): {video}")  # fmt: skip
    if not np.isfinite(f).all():
        return f"the force over the tracked span has gaps (NaN): {video}"
    if np.ptp(f) <= 0:
        return (f"the force is constant ({f[0]:.4g} N) over the tracked span: a sensor that "
                "recorded nothing? Its fluctuation, a statistic of the force part, is "
                f"undefined, so {video}")  # fmt: skip
    return (
        f"the model's force prediction for this clip is not finite, so the force part "
        f"(how well the model predicts the force) is undefined: {video}"
    )


NO_FORCE_NOTE = "needs the drag's force: --force F.csv"
OWN_FORCE_NOTE = ("this clip folder's force.csv feeds the OOD score only: give it as --force "
                  "for the density")  # fmt: skip


def check_force_flags(cfg: EstimateConfig) -> None:
    """The flags that go with --force, checked before any work."""
    if cfg.video_only and cfg.force is not None:
        raise GmvhError(cfg.force, "--force and --video-only exclude each other")
    columns = (cfg.time_col, cfg.fx_col, cfg.fy_col, cfg.force_col)
    if cfg.force_col is not None and (cfg.fx_col, cfg.fy_col) != ("fx_n", "fy_n"):
        raise GmvhError(None, "--force-col replaces --fx-col and --fy-col: give one or the other")
    if cfg.force is None and (cfg.time_unit != "s" or cfg.force_unit != "N" or cfg.skip_rows
                              or cfg.tare_s or cfg.force_offset_s is not None
                              or columns != ("t_s", "fx_n", "fy_n", None)):  # fmt: skip
        # (--force-offset-s alone moved the video's clock that the phase flags are read on,
        # as `gmvh ingest` refuses it)
        raise GmvhError(
            None, "--time-unit, --force-unit, --skip-rows, --tare-s, --force-offset-s and the "
            "column flags describe --force; give --force too (a clip folder's force.csv is "
            "t_s, fx_n, fy_n in seconds and newtons, with no preamble, tared where ingest was "
            "given --tare-s)",
        )  # fmt: skip


def load_estimator(run_dir: str | Path) -> tuple[Any, Calibration]:
    """The run's model and calibration, as `estimate` reads them (once for many videos)."""
    from gmvh_core.learn.run import load_run

    run_dir = Path(run_dir)
    run = load_run(run_dir)
    if run.cfg.model not in ("points",):
        raise GmvhError(
            run_dir, f"estimate needs a tracked-points run, not model {run.cfg.model!r}"
        )
    cal = load_calibration(run_dir, Path(run.cfg.data))
    check_calibration_dim(cal, run.cfg.latent_dim, run_dir / CALIBRATION_NAME)
    return run, cal


def estimate(
    run_dir: str | Path, cfg: EstimateConfig, loaded: tuple[Any, Calibration] | None = None
) -> dict[str, Any]:
    """Track, featurize, encode and read one video; returns the JSON-ready report. `loaded`:
    the run's `load_estimator`, read before (else it is read now)."""
    run_dir = Path(run_dir)
    if not isinstance(cfg, EstimateConfig):  # (a dict: "no attribute 'video_only'")
        raise GmvhError(None, f"cfg must be an EstimateConfig, not {type(cfg).__name__}")
    if loaded is not None and not (isinstance(loaded, tuple) and len(loaded) == 2):
        raise GmvhError(None, "loaded must be load_estimator(RUN)'s (run, calibration) pair")
    run, cal = loaded if loaded is not None else load_estimator(run_dir)
    if Path(run.path).resolve() != run_dir.resolve():  # (another run's estimate, reported
        # under this run's path)
        raise GmvhError(run_dir, f"the estimator given was loaded from another run "
                        f"({run.path}): load_estimator(RUN) of this one")  # fmt: skip
    check_force_flags(cfg)
    if cfg.cotracker_checkpoint is not None or cfg.cotracker_device is not None:
        run_track_config(run, cfg, need_file=False)  # (also where stored tracks are taken)
    # a clip folder's --force is read before tracking, so a bad file fails at once; a raw
    # video's by its ingest, which checks it and the depth before converting (read twice, a
    # 5-million-row log took 39 s for 26, and a missing --depth-m was said after it)
    given = cfg.force if names_clip(Path(cfg.video)) else None
    force_csv = None if given is None else read_force(given, force_columns(cfg))
    if force_csv is not None:
        from gmvh_core.ingest.core import tare_force

        force_csv = tare_force(force_csv, cfg.tare_s, cfg.force, {})
    from gmvh_core.io import scratch_dir

    with scratch_dir("estimate") as tmp:
        train_view = training_view(run)
        try:
            side = max(train_view["frame"]) if train_view and all(train_view["frame"]) else None
            clip, ingested = resolve_clip(cfg, Path(tmp), side)
            shift = 0.0 if ingested else clock_shift(clip, cfg.force_offset_s)
            if cfg.force is not None and ingested:  # (as its ingest stored it, on the
                # force's clock; the scratch folder is gone when the force window is read)
                force_csv = clip.load_force()
            phase = phase_note(clip, cfg, ingested)
            # (before tracking: a --force on another clock or without --depth-m fails at once)
            curve, source = phase_force_curve(clip, cfg, ingested, run.cfg.force_samples,
                                              force_csv, shift)  # fmt: skip
            force = clip_force(clip, cfg, curve)
            result = clip_tracks(clip, run, ingested, cfg.roi, train_view,
                                 phase["source"] if ingested else None, cfg)  # fmt: skip
            x = run.featurize(result, clip.meta)[None]
            # a second read of the video: only when the calibration can use it
            appear = None
            if cal.ood_score is not None and cal.ood_score.appearance_ref is not None:
                appear = track_appearance(clip.video_path, result, clip.meta.entry_edge)[None]
        except GmvhError as exc:  # name the user's video, not its ingested copy
            if exc.where is not None and exc.where.startswith(tmp):
                raise GmvhError(cfg.video, exc.problem) from None
            raise
    run.check_input(x, cfg.video)
    train_stride = track_config_of(run.cfg, run.split.train, run.path)[1]
    view = view_report(clip, result, train_view, cfg.roi is not None, train_stride, ingested)
    z = cal.normalize(run.encode(x)[0].astype(float))
    pcs = None
    if cal.ref_track_pcs is not None:
        from gmvh_core.analysis.embed import load_track_basis

        pcs = load_track_basis(run).project(x, cfg.video)[0]
    est = estimate_latent(cal, z, cfg.n_bootstrap, cfg.seed, force, pcs)
    rep = report(est, cal, z, clip, ingested, force)
    alive = float(x[0, -1].mean())  # the mask channel
    failed = alive < float(cal.config.get("min_alive", 0.1))
    score = ood_report(
        run,
        cal,
        x,
        z,
        window_curve(run, clip, result, curve, force_csv, cfg, shift),
        source,
        appear,
    )
    rep.update(
        video=str(cfg.video) if ingested else rep["video"], ingested=ingested, phase=phase,
        material=clip.material if ingested else None, alive_fraction=alive,
        tracking_failed=failed, tracking_check=tracking_check(result),
        ood_latent=est.ood, ood_score=score, view=view,
        # a view (ROI, entry edge, frame rate, frame size) unlike every training clip's is out
        # of the distribution the model knows, whatever the score: the demo run scored a seen
        # material's clip in the default view in distribution with a wrong size
        view_unlike_training=bool(
            view.get("note") or view.get("fps_note") or view.get("scale_note")
            or view.get("speed_note") or view.get("zoom_note") or view.get("slow_motion_note")
        ),
    )  # fmt: skip
    rep["ood"] = bool(score["flag"] or failed or est.force_level_out
                      or rep["view_unlike_training"])  # fmt: skip
    if force is None and not rep.get("density_force_note"):  # (the JSON says why, as the text)
        own = (rep.get("ood_score") or {}).get("force_source", "") or ""
        rep["density_force_note"] = OWN_FORCE_NOTE if "OOD score only" in own else NO_FORCE_NOTE
    for key, note in unknown_notes(cal, rep).items():  # (why: the JSON says it, as the text)
        rep[f"{key}_note"] = note
    return rep


def unknown_notes(cal: Calibration, got: dict[str, Any]) -> dict[str, str]:
    """`unknown_note` of each of "size" and "density_video" that `got` holds as None: why the
    calibration gives no estimate of it (gmvh estimate's JSON and the workbench's export)."""
    least = int(cal.config.get("min_materials", 2))
    known = {"size": ("size", cal.size_known), "density_video": ("density", cal.density_known)}
    return {key: unknown_note(what, values, least)
            for key, (what, values) in known.items() if got.get(key) is None}  # fmt: skip


def unknown_note(what: str, known: dict[str, float], least: int) -> str:
    """Why a calibration gives no `what` (size or density): too few seen materials with it
    known, or all of one value ("4 seen material(s) with a known size, at least 2 needed" was
    said of 4 materials of one size)."""
    if len(known) >= least and len(set(known.values())) < 2:
        return (f"the {len(known)} seen materials with a known {what} all have the same {what}: "
                f"nothing to order the latent by (give materials of other {what}s, or class "
                "marks: `gmvh embed RUN --marks FILE`)")  # fmt: skip
    return (f"{len(known)} seen material(s) with a known {what} in the calibration, at least "
            f"{least} needed (the catalog's values, or class marks: `gmvh embed RUN --marks "
            "FILE`)")  # fmt: skip


# flags that describe one video (or its one force recording): refused with several inputs
ONE_VIDEO_FLAGS = ("force", "roi", "phase_start_s", "phase_end_s", "force_offset_s", "material")


def _listed(videos: Any) -> list[Path]:
    """One path given for a list of them, as a list of one (a str was split into its letters,
    a Path was "not iterable")."""
    return [Path(videos)] if isinstance(videos, str | os.PathLike) else list(videos)


def estimate_inputs(videos: list[Path]) -> list[Path]:
    """The `--video` values as the inputs to estimate: a data set folder (its dataset.json)
    stands for each of its clips, in the data set's order."""
    from gmvh_core.recording import load_dataset

    out: list[Path] = []
    for v in _listed(videos):
        if Path(v).is_dir() and (Path(v) / DATASET_NAME).is_file():
            clips = load_dataset(v).clips if _has_clips(Path(v)) else []
            if not clips:
                log.warning("%s: a data set without clips: nothing of it to estimate", v)
            out += [c.path for c in clips]
        else:
            out.append(Path(v))
    seen: dict[Path, Path] = {}
    for v in out:  # (the same recording given twice, by a folder and its video: once)
        same = _recording_of(v)
        if same in seen:
            log.warning("%s: the recording of %s again: estimated once", v, seen[same])
        else:
            seen[same] = v
    return list(seen.values())


def _has_clips(root: Path) -> bool:
    from gmvh_core.recording import clip_meta_paths

    return bool(clip_meta_paths(root))


def _recording_of(v: Path) -> Path:
    """What a --video names, to tell the same one given twice: a clip folder (given as the
    folder or as its video), else the file itself (another file of a clip folder stays apart:
    its own error is said)."""
    if v.is_dir():
        return v.resolve()
    if (v.parent / META_NAME).is_file():
        try:
            if v.resolve() == load_clip(v.parent).video_path.resolve():
                return v.parent.resolve()
        except GmvhError:
            pass
    return v.resolve()


def estimate_many(
    run_dir: str | Path, cfg: EstimateConfig, videos: list[Path]
) -> list[dict[str, Any]]:
    """`estimate` of each video with the same settings, the run read once. A video that
    fails gives a report holding its `video` and `error` line (logged), and the others go on;
    Ctrl-C stops them all (the KeyboardInterrupt holds the reports finished)."""
    videos = _listed(videos)
    loaded = load_estimator(run_dir)
    run_track_config(loaded[0], cfg, need_file=False)  # (a flag wrong: once, not per video)
    out: list[dict[str, Any]] = []
    try:
        for n, video in enumerate(videos, 1):
            log.info("estimate %d of %d: %s", n, len(videos), video)
            try:
                out.append(estimate(run_dir, replace(cfg, video=video), loaded))
            except GmvhError as exc:
                log.error("%s", exc)
                folder = video if video.is_dir() else video.parent
                key = (f"{folder.parent.name}/{folder.name}" if (folder / META_NAME).is_file()
                       else None)  # fmt: skip
                out.append({"video": str(video), "clip": key, "error": str(exc)})
    except KeyboardInterrupt as stop:  # (Ctrl-C, or a kill: Terminated is one too)
        stop.done = out  # type: ignore[attr-defined]  # the estimates finished, for the caller
        raise
    return out


EXTRA = ("size_mm", "density_video_kg_m3", "density_force_kg_m3")  # the report's `extra`
EXTRA_COLUMNS = tuple(f"{k}{end}" for k in EXTRA for end in ("", "_lo", "_hi"))  # (the CSV
# held log units only, which the text report gives in mm and kg/m^3)
SUMMARY_COLUMNS = (
    "video", "clip", "material", "size", "size_lo", "size_hi", "size_unit", "size_relative",
    "density_video", "density_video_lo", "density_video_hi", "density_force",
    "density_force_lo", "density_force_hi", "density_unit", *EXTRA_COLUMNS, "ood", "ood_score",
    "ood_threshold", "tracking_failed", "view_unlike_training", "nearest", "interval_note",
    "error",
)  # fmt: skip


def summary_row(rep: dict[str, Any]) -> dict[str, Any]:
    """One estimate report as a row of `SUMMARY_COLUMNS` (empty where it has no value)."""
    row: dict[str, Any] = {k: "" for k in SUMMARY_COLUMNS}
    row["video"], row["error"] = rep["video"], rep.get("error", "")
    row["clip"] = rep.get("clip") or ""
    row["material"] = rep.get("material") or (rep["clip"].split("/")[0] if rep.get("clip") else "")
    if "error" in rep:
        return row
    for key in ("size", "density_video", "density_force"):
        iv = rep.get(key)
        if iv is None:
            continue
        row[key], row[f"{key}_lo"], row[f"{key}_hi"] = iv["value"], iv["lo"], iv["hi"]
        row["size_unit" if key == "size" else "density_unit"] = iv["unit"]
        if key == "size":
            row["size_relative"] = iv["relative"]
    for key, vals in (rep.get("extra") or {}).items():
        if key in EXTRA and isinstance(vals, list) and len(vals) == 3:
            row[key], row[f"{key}_lo"], row[f"{key}_hi"] = vals
    sc = rep.get("ood_score") or {}
    row["ood"], row["tracking_failed"] = bool(rep["ood"]), bool(rep.get("tracking_failed"))
    row["view_unlike_training"] = bool(rep.get("view_unlike_training"))
    row["ood_score"], row["ood_threshold"] = sc.get("score", ""), sc.get("threshold", "")
    row["nearest"] = ";".join(str(n[0]) for n in rep.get("nearest", []))
    row["interval_note"] = rep.get("interval_note") or ""  # (2 seen materials: latent noise only)
    return row


def format_summary(reports: list[dict[str, Any]]) -> str:
    """A table of several estimates: one line per video."""
    lines = ["| video | size [90%] | density, video | density, force | OOD | nearest |",
             "|---|---|---|---|---|---|"]  # fmt: skip

    def iv(d: dict[str, Any] | None) -> str:
        return "-" if d is None else f"{d['value']:.3g} [{d['lo']:.3g}, {d['hi']:.3g}]"

    names = [rep.get("clip") or rep["video"] for rep in reports]
    twice = {n for n in names if names.count(n) > 1}  # (same clips of two data sets)
    for rep, name in zip(reports, names, strict=True):
        name = rep["video"] if name in twice else name
        if "error" in rep:
            lines.append(f"| {name} | failed: {rep['error']} | | | | |")
            continue
        why = [w for w, on in (("tracking failed", rep.get("tracking_failed")),
               ("view unlike training", rep.get("view_unlike_training")),
               ("force level", rep.get("force_level_out")),
               ("score", (rep.get("ood_score") or {}).get("flag"))) if on]  # fmt: skip
        flag = "OUT" + (f" ({', '.join(why)})" if why else "")
        lines.append(
            f"| {name} | {iv(rep.get('size'))} | {iv(rep.get('density_video'))} | "
            f"{iv(rep.get('density_force'))} | {flag if rep['ood'] else 'in'} | "
            f"{', '.join(str(n[0]) for n in rep.get('nearest', [])[:3])} |"
        )
    units = [next((r[k]["unit"] for r in reports if r.get(k)), None)
             for k in ("size", "density_video", "density_force")]  # fmt: skip
    said = [f"{what} in {u}" for what, u in (("size", units[0]), ("density", units[1] or units[2]))
            if u]  # fmt: skip
    if said:
        full = "`gmvh estimate RUN --video V` for one video's full report (why it is OUT)"
        lines.append(f"\n{', '.join(said)}; {full}")
    notes = sorted({r["interval_note"] for r in reports if r.get("interval_note")})
    lines += [f"note: {n}" for n in notes]  # (a table of intervals of latent noise alone, 20
    return "\n".join(lines)  # times narrower than the clips' spread, said nothing)


def tracking_check(result: TrackResult) -> dict[str, Any]:
    """`gmvh track`'s own quality verdict on the tracks (tracking/quality.py): lost fraction,
    coverage, failed and why. Reported beside the estimate, not part of the OOD flag: it also
    fails on large seeds whose grid points fall in pores (docs/RESULTS.md, Crushed peanut)."""
    from gmvh_core.tracking.quality import diagnose

    q = diagnose(result)
    keep = ("lost_fraction", "coverage", "failed", "fail_reasons")
    return {k: q[k] for k in keep}


def training_view(run: Any, limit: int = 200) -> dict[str, Any] | None:
    """The commonest view (frame size, ROI, entry edge, fps) of the run's training clips: kept
    in RUN/inputs.json, else read from the first `limit` clips' meta.json; None when none can
    be read."""
    from gmvh_core.learn.inputs import read_inputs, views_of

    rec = read_inputs(run.path)
    if rec is not None and rec.get("view") is not None:
        return dict(rec["view"])
    return views_of(run.cfg.data, run.split.train, limit)


def view_report(
    clip: Clip, result: TrackResult, train: dict[str, Any] | None, roi_given: bool,
    train_stride: int = 1, raw: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """The view this estimate tracked (ROI, entry edge, frame, the time a tracked step spans)
    beside the training clips' (tracked `train_stride` frames a step); a note when they
    differ. A view unlike training (another ROI or entry edge) moves the latent and the
    motion statistics by itself, so the OOD score then measures the view too. For a `raw`
    video (ingested here) the note gives the ROI in the video's own pixels, as --roi takes it."""
    m = clip.meta
    edge = result.config.get("entry_edge") or m.entry_edge
    roi = [int(v) for v in result.roi]
    source = "--roi" if roi_given else "the clip's meta.json" if m.roi_px is not None else (
        f"default: the {edge} half of the frame")  # fmt: skip
    view: dict[str, Any] = {"frame": [m.width, m.height], "roi_px": roi, "entry_edge": edge,
                            "roi_source": source, "training": train, "note": None}  # fmt: skip
    shown, (fw, fh) = roi, (m.width, m.height)  # the ROI as --roi takes it
    ingested_video = (m.extra.get("ingest") or {}).get("video") or {}
    src_size = ingested_video.get("size")
    if raw and src_size and all(src_size):
        sx = sy = 1.0  # as ingest's scale_roi: an odd last row or column is only cropped
        if (m.width, m.height) != (src_size[0] - src_size[0] % 2, src_size[1] - src_size[1] % 2):
            sx, sy = src_size[0] / m.width, src_size[1] / m.height
        shown = [round(roi[0] * sx), round(roi[1] * sy), round(roi[2] * sx), round(roi[3] * sy)]
        fw, fh = src_size
        view["roi_video_px"] = shown
    dev = ingested_video.get("time_dev_s")
    vfr = isinstance(dev, (int, float)) and m.fps > 0 and dev > 0.5 / m.fps
    if vfr:  # (ingest warned too; a scripted user reads only this)
        view["timing_note"] = (
            f"the video's frame times deviate up to {dev:.3f} s from a constant {m.fps:g} fps "
            "(a variable frame rate, as phones record in low light): its tracked steps span "
            "unequal times of the drag, which the latent reads as other motion unless the "
            "training clips were recorded so too (re-encode the video at a constant frame "
            "rate to compare)"
        )  # (a note, not a flag: the training clips' own timing is not recorded)
    cap, played = ingested_video.get("capture_fps"), ingested_video.get("fps")
    if isinstance(cap, (int, float)) and isinstance(played, (int, float)):
        from gmvh_core.ingest.videoin import slow_motion_note

        if slow := slow_motion_note(float(cap), float(played)):  # (ingest's warning was all:
            # a 240 fps slow-motion clip was estimated as in distribution, exit 0)
            view["slow_motion_note"] = slow
    if train is None:
        return view
    fps = train.get("fps")
    stride = view["frame_stride"] = result.frame_stride
    if isinstance(fps, (int, float)) and fps > 0:
        step, train_step = stride / m.fps, max(train_stride, 1) / fps
        if abs(step / train_step - 1) > FPS_TOLERANCE:
            rate = f"{m.fps:g} fps on average" if vfr else f"{m.fps:g} fps"
            view["fps_note"] = (
                f"this video is {rate}, the run's training clips {fps:g} fps: a tracked "
                f"step spans {step * 1e3:.1f} ms of the drag against {train_step * 1e3:.1f} ms, "
                "so the motion the latent and the OOD score read is another one too (gmvh "
                f"matches a whole multiple of {fps:g} fps by tracking every n-th frame; "
                f"re-encode the video at {fps:g} fps, or a whole multiple of it, to compare)"
            )
        elif stride != max(train_stride, 1):
            view["fps_matched"] = (
                f"{m.fps:g} fps: every {stride} frames tracked, so a step spans the "
                f"{train_step * 1e3:.1f} ms of the training clips' {fps:g} fps"
            )
    view.update(_drag_notes(m, train))
    tw, th = train["frame"]
    ratio = max(m.width, m.height) / max(tw, th) if tw and th else 1.0
    if abs(ratio - 1) > VIEW_TOLERANCE:
        if ratio < 1:  # frames are only ever scaled down (ingest's and estimate's --max-side)
            fix = (
                "gmvh does not scale frames up: film the view at the training clips' size "
                f"or larger, or rescale the video to a longest side of {max(tw, th)}"
            )
        elif raw:
            fix = f"leave out --max-side, or give --max-side {max(tw, th)}"
        else:
            fix = (f"ingest the video with --max-side {max(tw, th)}, or give estimate the raw "
                   "video")  # fmt: skip
        view["scale_note"] = (
            f"the frames are {m.width}x{m.height}, the run's training clips' {tw}x{th}: in the "
            f"same view the grains span {ratio:.2g} times the pixels, which the latent reads as "
            f"another size ({fix}, to match)"
        )
        if tw and th and abs(m.width / m.height - tw / th) > VIEW_TOLERANCE * tw / th:
            view["scale_note"] += (  # (a 16:9 video of the training view: "1.3 times")
                "; the frames are of another shape, compared by their longest sides: if the "
                "view is only wider, not nearer, its grains are not larger"
            )
    if train["roi_px"] is None:
        return view
    rel = np.array(roi, float) / [m.width, m.height, m.width, m.height]
    trel = np.array(train["roi_px"], float) / [tw, th, tw, th]
    if tw and th and abs(m.width / m.height - tw / th) > VIEW_TOLERANCE * tw / th:
        # another frame shape: the ROI cannot sit at the same fractions of both frames, so
        # compare its size in the pixels of the same scale (the longest sides match)
        rel = np.array(roi[2:], float) / max(m.width, m.height)
        trel = np.array(train["roi_px"][2:], float) / max(tw, th)
        view["shape_note"] = (
            f"the frames are {m.width}x{m.height}, the training clips' {tw}x{th} (another "
            "shape): the ROI is compared by its size in pixels, not its place in the frame"
        )
    # (its place within 10% of the frame, and its width and height within 10% of their own:
    # a half-wide ROI is 0.09 of the frame off, and its grid reads other motion)
    resized = np.abs(rel[-2:] / np.maximum(trel[-2:], 1e-9) - 1).max() > VIEW_TOLERANCE
    if edge != train["entry_edge"] or np.abs(rel - trel).max() > VIEW_TOLERANCE or resized:
        t_roi = ",".join(str(int(v)) for v in train["roi_px"])
        fix = "pass --roi and --entry-edge to match"
        if "shape_note" in view and edge == train["entry_edge"]:  # (the same ROI printed
            # twice, and --roi given: the frame's scaling had shrunk it)
            fix += (f"; or, as the frames are of another shape and their longest side is "
                    f"scaled to the training clips' {max(tw, th)} px with the ROI, where the "
                    "grains are as large in pixels as in the training clips give --max-side "
                    "of the video's own longest side")  # fmt: skip
        view["note"] = (
            f"this view (ROI {','.join(map(str, shown))} of {fw}x{fh}, {source}; entry "
            f"edge {edge}) is unlike the run's training clips' (ROI {t_roi} of {tw}x{th}, entry "
            f"edge {train['entry_edge']}): the latent and the OOD score then see the view as "
            f"well as the material; {fix}"
        )
    return view


def _drag_notes(m: ClipMeta, train: dict[str, Any]) -> dict[str, str]:
    """A `speed_note` when the clip's drag speed, and a `zoom_note` when its image scale
    (px per m), differ from the training clips' where both are recorded (simulated clips, or
    recordings ingested with --speed-mps): the grains then move other distances a step, or
    span other pixels, whatever the frame's size (a clip dragged twice as fast read a size
    of 2.3 mm against 1.5 with no word, a 2x zoom 17 mm against 6.3)."""
    out = {}
    for key, name, what, unit, fix in (
        ("speed_mps", "speed_note", "drag speed", "m/s",
         "the same grains move {r:.2g} times as far a tracked step"),
        ("px_per_m", "zoom_note", "image scale", "px/m",
         "the same grains span {r:.2g} times the pixels"),
    ):  # fmt: skip
        mine, theirs = getattr(m, key, None), train.get(key)
        if not (isinstance(mine, (int, float)) and isinstance(theirs, (int, float))):
            continue
        if mine > 0 and theirs > 0 and abs(mine / theirs - 1) > VIEW_TOLERANCE:
            out[name] = (f"this clip's {what} is {mine:g} {unit}, the run's training clips' "
                         f"{theirs:g} {unit}: {fix.format(r=mine / theirs)}, which the latent "
                         "reads as another material (compare clips of the training clips' "
                         f"{what})")  # fmt: skip
    return out


def report(
    est: PropertyEstimate, cal: Calibration, z: np.ndarray, clip: Clip, ingested: bool,
    force: tuple[float, float] | None,
) -> dict[str, Any]:  # fmt: skip
    d = asdict(est)
    d.update(
        video=str(clip.path) if not ingested else "ingested raw video",
        clip=None if ingested else clip.key,
        latent=z.tolist(),
        force_mean_n=None if force is None else force[0],
        depth_m=None if force is None else force[1],
        calibration={"size": cal.size_kind, "density": cal.density_kind,
                     "seen_materials": sorted(set(cal.ref_materials))},
    )  # fmt: skip
    return d


def format_report(d: dict[str, Any]) -> str:
    """Human-readable summary of an estimate report."""
    lines = [f"video: {d['video']}"]
    if d.get("ingested"):
        lines[0] += (f" (raw video, ingested; material label {d['material']!r}: a name only, "
                     "no catalog's values are read for it)")  # fmt: skip
    ph = d.get("phase")
    if ph:
        lines.append(f"phase: {ph['start_s']:.2f}..{ph['end_s']:.2f} s from {ph['source']}")
        if ph["source"].startswith("the whole video"):
            lines.append("  (the model saw only constant-velocity phases: give the phase if the "
                         "video holds more)")  # fmt: skip
    for key, label in (("size", "size"), ("density_video", "density (video alone)"),
                       ("density_force", "density (force)")):  # fmt: skip
        iv = d.get(key)
        note = d.get(f"{key}_note")
        if key == "density_force" and d.get("force_mean_n") is None and not note:
            note = NO_FORCE_NOTE
        if iv is None:
            lines.append(f"{label}: not available" + (f" ({note})" if note else ""))
            continue
        rel = "" if math.isnan(iv["relative"]) else f", relative {iv['relative']:.2f} of seen range"
        lines.append(
            f"{label}: {iv['value']:.3f} [{iv['lo']:.3f}, {iv['hi']:.3f}] {iv['unit']}{rel}"
        )
        if key == "density_force" and d.get("density_force_form"):
            lines[-1] += f" (force law: {d['density_force_form']} form)"
        if key == "density_force" and d.get("depth_note"):
            lines.append(f"  warning: {d['depth_note']}")
        if note:
            lines.append(f"  warning: {note}")
    for name, vals in d["extra"].items():
        lines.append(f"  {name}: {_g4(vals[0])} (90% {_g4(vals[1])}..{_g4(vals[2])})")
    if d.get("interval_note"):
        lines.append(f"  note: {d['interval_note']}")
    near = ", ".join(f"{n} ({dist:.2f})" for n, dist, _ in d["nearest"])
    lines.append(f"nearest seen materials (calibrated on): {near}")
    if d.get("nearest_heldout"):
        held = ", ".join(f"{n} ({dist:.2f}, {kind})" for n, dist, kind in d["nearest_heldout"])
        lines.append(f"nearest held-out materials (NOT calibrated on, labels for checking): {held}")
    lines.append(_ood_line(d))
    check = d.get("tracking_check")
    if check and check["failed"]:
        lines.append(
            f"warning: the tracking quality check fails ({'; '.join(check['fail_reasons'])}): "
            "the tracks may not follow the grains (grains that stick, an oil film, large "
            "grains with grid points in pores, or blank, dark or blurred frames in the phase: "
            "a phase that leaves them out, --phase-start-s/--phase-end-s for a raw video, "
            "`gmvh ingest` again with them for a clip folder); inspect them with `gmvh "
            "workbench`"
        )
    view = d.get("view") or {}
    if view.get("note"):
        lines.append(f"note: {view['note']}")
    for key in (
        "fps_note",
        "scale_note",
        "speed_note",
        "zoom_note",
        "timing_note",
        "slow_motion_note",
    ):
        if view.get(key):
            lines.append(f"note: {view[key]}")
    if view.get("fps_matched"):
        lines.append(f"frame rate: {view['fps_matched']}")
    if view.get("shape_note"):
        lines.append(f"frame shape: {view['shape_note']}")
    lines.append(READING)
    return "\n".join(lines)


def _g4(v: float) -> str:
    """4 significant digits with their zeros (1.800, not 1.8; 1437, not "1437.")."""
    return f"{v:#.4g}".rstrip(".")


READING = (  # (a new user could not read the numbers above)
    "(how to read it: log_mm and log_kg_m3 are natural logs of mm and kg/m^3, class the "
    "classes' ranks 0, 1, 2 (small/medium/large, light/medium/heavy); [lo, hi] is the "
    "90% bootstrap interval; relative places the estimate on the seen materials' range, 0 the "
    "smallest and 1 the largest, beyond 0..1 outside it; a material's distance is the "
    "Mahalanobis distance of the latent, in spreads of the clips within one material)"
)


def _ood_line(d: dict[str, Any]) -> str:
    flag = "OUT OF DISTRIBUTION" if d["ood"] else "in distribution"
    if d.get("force_level_out"):
        flag += " (the force's level: see the warning above)"
    if d.get("view_unlike_training"):
        flag += (" (the view, frame rate, frame timing, scale or drag speed is unlike the "
                 "training clips': see the note below)")  # fmt: skip
    sc = d.get("ood_score")
    track = (
        f"track entries alive {d['alive_fraction']:.2f}, over every row and step, "
        "rows not yet entered too"
    )  # (`gmvh track`'s alive counts seeded points only)
    if d.get("tracking_failed"):
        track += " (too few: tracking FAILED, flagged)"
    if not sc:
        return f"OOD: {flag} (distance {d['ood_distance']:.2f}, threshold " \
               f"{d['ood_threshold']:.2f}; {track})"  # fmt: skip
    scales = sc.get("part_scales") or {}
    names = {"latent": "latent", "motion": "motion", "appearance": "appearance",
             "force": "force consistency"}  # fmt: skip
    shown = []
    for key, label in names.items():
        v, s = sc.get(f"{key}_part"), scales.get(key, 1.0)
        if v is not None and s is not None:
            shown.append(f"{label} {v:.2f}/{s:.2f}")
    parts = ", ".join(shown)
    if sc["force_part"] is not None:
        parts += f" [force: {sc['force_source']}]"
    line = (
        f"OOD: {flag}: score {sc['score']:.2f} vs threshold {sc['threshold']:.2f} "
        f"({sc['inputs']}; false-alarm bound {sc['false_alarm_bound']:.3f} on {_sample(sc)}; "
        f"score = the largest part over its held-out scale: {parts}); {track}"
    )
    return line + (f"\n  warning: {sc['force_note']}" if sc.get("force_note") else "")
