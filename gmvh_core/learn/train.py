"""Training: a run folder with config, split, provenance, history and atomic checkpoints.

`RUN/` holds `config.json`, `split.json`, `provenance.json` (the code, packages, command and
platform of the first run, and of each `--resume` under `resumed`), `history.json` and
`checkpoints/{last,best}.pt`. The batch order of epoch e is a permutation seeded by
`seed + e` (DistributedSampler), so `--resume` from `last.pt` continues bit for bit.
Under torchrun (WORLD_SIZE > 1) the same loop runs data-parallel over gloo; rank 0 writes.
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from torch.utils.data import DistributedSampler
from tqdm import tqdm

from gmvh_core.errors import GmvhError, torch_load_problem
from gmvh_core.io import (
    RUN_PARTS,
    atomic_write_bytes,
    atomic_write_json,
    check_out_folder,
    read_json,
    read_json_object,
    remove_leftovers,
    removed_if_unfinished,
    writing,
)
from gmvh_core.learn.clips import check_clips_of, holds_run_clips, record_clips
from gmvh_core.learn.config import TrainConfig, arch_before
from gmvh_core.learn.data import (
    SPLITS,
    Examples,
    Split,
    load_examples,
    load_frame_examples,
    make_split,
)
from gmvh_core.learn.inputs import INPUTS_NAME, record_inputs
from gmvh_core.learn.model import build_model
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.memory import keep_freed_memory
from gmvh_core.progress import hidden
from gmvh_core.provenance import provenance
from gmvh_core.recording import load_dataset, unfinished_note

log = logging.getLogger(__name__)
CONFIG_NAME, SPLIT_NAME, PROV_NAME, HISTORY_NAME = (
    "config.json",
    "split.json",
    "provenance.json",
    "history.json",
)
LAST, BEST = "checkpoints/last.pt", "checkpoints/best.pt"

ABLATIONS = "ablations"  # RUN/ablations/<name>/: the runs `gmvh evaluate` trains


@dataclass
class EpochInfo:
    """What a callback sees after each epoch (latents of the val, test and unseen clips)."""

    epoch: int  # 1-based number of the finished epoch
    train_loss: float
    val_loss: float
    latents: np.ndarray  # float32 [K, l]
    keys: list[str]
    materials: list[str]


@dataclass
class TrainState:
    """The resumable part of a run."""

    epoch: int = 0  # epochs finished
    best_val: float = float("inf")
    best_epoch: int = 0
    bad_epochs: int = 0  # epochs since the best one
    history: list[dict[str, Any]] = field(default_factory=list)
    finished: bool = False
    diverged: int = 0  # the epoch whose loss was not a number, where training stopped (0: none)


def world() -> tuple[int, int]:
    """(rank, world size) of this process (1 process unless torchrun started it)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def load_split_examples(cfg: TrainConfig, split: Split, cache: Path) -> dict[str, Examples]:
    """The model inputs of every non-empty part of the split (tracks are read in one go, so
    that a clip tracked with another grid is named in whichever part it is)."""
    parts = [(name, getattr(split, name)) for name in SPLITS]
    parts = [(name, keys) for name, keys in parts if keys]
    if cfg.model != "points":
        return {name: examples_for(cfg, keys, cache) for name, keys in parts}
    every = examples_for(cfg, [k for _, keys in parts for k in keys], cache)
    out, start = {}, 0
    for name, keys in parts:
        end = start + len(keys)  # (slices: views of one array, no copy)
        out[name] = Examples(every.x[start:end], every.force[start:end],
                             every.materials[start:end], every.keys[start:end])  # fmt: skip
        start = end
    return out


def examples_for(
    cfg: TrainConfig, keys: list[str], cache: Path, need_force: bool = True
) -> Examples:
    """Inputs of `cfg.model` for `keys` (tracks for points, cached frames otherwise)."""
    if cfg.model == "points":
        shape = tuple(cfg.input_shape) if cfg.input_shape else None
        return load_examples(cfg.data, cfg.tracks, keys, need_force, cfg.force_samples, shape,
                             cfg.features, cfg.force_window)  # fmt: skip
    return load_frame_examples(
        cfg.data,
        keys,
        cfg.frames,
        cfg.image_width,
        cfg.image_height,
        cache,
        need_force,
        cfg.force_samples,
        first_only=cfg.model == "if",
        force_window=cfg.force_window,
        tracks_root=cfg.tracks or None,
    )


def warn_flat_forces(train: Examples, out: Path, rank: int = 0) -> None:
    """Training clips whose force is constant over its window are said (a flat force.csv
    trained without a word: per-clip scaling maps it to 0, and the OOD score's force part and
    the force law lose it)."""
    if rank or not train.force.size:
        return
    flat = [k for k, f in zip(train.keys, train.force, strict=True) if np.ptp(f) <= 0]
    if flat:
        log.warning("%s: %d of the %d training clips have a constant force over their force "
                    "window (first %s): a force.csv that records nothing? Their target is "
                    "flat", out, len(flat), len(train.keys), flat[0])  # fmt: skip


# a clip with fewer of its grid's entries alive has lost its tracks: `gmvh estimate` calls
# its tracking failed under the same share (CalibrationConfig.min_alive; a clip tracked well
# reads 0.25-0.6 here, rows not yet entered counting as not alive)
LOST = 0.1


def warn_lost_tracks(cfg: TrainConfig, train: Examples, out: Path, rank: int = 0) -> None:
    """Training clips whose tracks are (almost) all lost are said: their input is zeros and a
    mask of zeros, so the model learns nothing of their motion (they trained without a word;
    only each clip's quality.json said it). Lost points are masked, not an error."""
    if rank or cfg.model != "points" or not len(train.keys):
        return
    alive = train.x[:, -1].reshape(len(train.keys), -1).mean(axis=1)  # (the mask channel)
    lost = [k for k, a in zip(train.keys, alive, strict=True) if a < LOST]
    if lost:
        log.warning("%s: %d of the %d training clips have under %.0f%% of their tracked "
                    "points alive (first %s: %.1f%%): their motion is lost (see the clip's "
                    "quality.json in %s; an ROI off the grains, or a video the tracker cannot "
                    "follow?)", out, len(lost), len(train.keys), LOST * 100, lost[0],
                    alive[train.keys.index(lost[0])] * 100, cfg.tracks)  # fmt: skip


def save_checkpoint(
    path: Path,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    st: TrainState,
    cfg: TrainConfig,
    norm: ForceNorm,
    classes: list[str],
) -> None:
    """Atomically write weights, optimizer and loop state (temp file + rename)."""
    buf = io.BytesIO()
    blob = {
        "model": model.state_dict(),
        "optim": opt.state_dict(),
        "state": {k: v for k, v in vars(st).items() if k != "history"},
        "history": st.history,
        "arch": cfg.arch(),
        "config": cfg.to_json(),
        "norm": norm.to_json(),
        "classes": classes,
    }
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())


def read_checkpoint(path: Path, cfg: TrainConfig | None = None) -> dict[str, Any]:
    """Load a checkpoint (weights_only); reject one made with another architecture."""
    if not path.is_file():
        raise GmvhError(path, "checkpoint not found")
    try:
        with warnings.catch_warnings():  # (torch warns of a file it cannot read, then raises)
            warnings.simplefilter("ignore", UserWarning)
            blob: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a bad file
        raise GmvhError(
            path, f"unreadable checkpoint, not one gmvh wrote or cut short "
            f"({torch_load_problem(exc)})",
        ) from None  # fmt: skip
    if not isinstance(blob, dict):
        raise GmvhError(path, f"not a gmvh checkpoint (holds a {type(blob).__name__})")
    wrong = _malformed(blob)
    if wrong:
        raise GmvhError(path, f"not a gmvh checkpoint ({wrong})")
    if cfg is not None and not {"model", "arch"} & set(blob):  # (an empty dict was "made with
        # another config" of every field)
        raise GmvhError(path, "not a gmvh checkpoint (no model weights, no arch)")
    if cfg is not None:
        made = blob.get("arch", {})
        want, got = cfg.arch(), {**arch_before(made), **made}
        diff = [
            f"{k}={got.get(k)!r} (config says {want[k]!r})" for k in want if got.get(k) != want[k]
        ]
        if diff:
            raise GmvhError(path, "checkpoint was made with another config: " + ", ".join(diff))
    return blob


def _malformed(blob: dict[str, Any]) -> str | None:
    """What in a loaded checkpoint is not as `save_checkpoint` writes it (each part that is
    there; which parts a use needs is its own check), or None."""

    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and v >= 0

    kinds = {"model": dict, "optim": dict, "state": dict, "history": list, "arch": dict,
             "config": dict, "norm": dict, "classes": list}  # fmt: skip
    for key, kind in kinds.items():
        if key in blob and not isinstance(blob[key], kind):
            return f"its {key} is a {type(blob[key]).__name__}, not a {kind.__name__}"
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor)
               for k, v in blob.get("model", {}).items()):  # fmt: skip
        return "its model holds other things than named tensors"
    optim = blob.get("optim")
    if optim is not None and not (
        isinstance(optim.get("state"), dict) and isinstance(optim.get("param_groups"), list)
    ):
        return "its optim is no optimizer state"
    state = blob.get("state")
    if state is not None:
        known = {f.name for f in fields(TrainState)} - {"history"}
        if "epoch" not in state or not set(state) <= known:  # (older ones may lack a field)
            return f"its state holds {sorted(map(str, state))}, not {sorted(known)}"
        counts = ("epoch", "best_epoch", "bad_epochs", "diverged")
        if not all(is_int(state[k]) for k in counts if k in state):
            return "its state's epochs are not counts"
        if not isinstance(state.get("finished", False), bool):
            return "its state's finished is not true or false"
        best = state.get("best_val", 0.0)
        if isinstance(best, bool) or not isinstance(best, int | float):
            return "its state's best_val is not a number"
    if not all(isinstance(h, dict) for h in blob.get("history", [])):
        return "its history holds other things than epochs"
    if not all(isinstance(c, str) for c in blob.get("classes", [])):
        return "its classes are not names"
    return None


def read_resumable(path: Path, cfg: TrainConfig) -> dict[str, Any]:
    """`read_checkpoint` of a checkpoint to resume from: it must hold every part of it."""
    blob = read_checkpoint(path, cfg)
    missing = [k for k in ("model", "optim", "state", "history") if k not in blob]
    if missing:
        raise GmvhError(path, f"not a checkpoint to resume from (no {', '.join(missing)})")
    return blob


# config fields a resumed or reused run may differ in: how long and where it trains, not what
RESUME_FREE = ("epochs", "patience", "threads", "input_shape", "n_classes", "cache_dir",
               "split_by")  # fmt: skip


def config_diff(old: TrainConfig, new: TrainConfig) -> list[str]:
    """The config fields (other than RESUME_FREE) in which `new` differs from `old`."""
    a, b = old.to_json(), new.to_json()
    a["unseen"], b["unseen"] = sorted(set(a["unseen"])), sorted(set(b["unseen"]))  # (a set)
    return [k for k in a if k not in RESUME_FREE and a[k] != b.get(k)]


def _prepare(
    cfg: TrainConfig, out: Path, resume: bool, split: Split | None = None
) -> tuple[TrainConfig, Split]:
    """Make (or, on resume, check and reload) the run folder's config and split. A given
    `split` (an ablation's: its main run's) is used instead of drawing one, and a resumed run
    must hold it."""
    cfg.data, cfg.tracks = str(Path(cfg.data).resolve()), str(Path(cfg.tracks).resolve())
    early = (CONFIG_NAME, PROV_NAME, HISTORY_NAME, "cache", "checkpoints")  # before split.json
    check_out_folder(out, SPLIT_NAME, [cfg.data, cfg.tracks], own=early)
    from gmvh_core.tracking.dataset import check_tracks_of

    dataset = load_dataset(cfg.data)  # (a missing or empty one is named as such, not as the
    # tracks'; read once here, for the checks and the split below)
    if (note := unfinished_note(cfg.data)) is not None:
        log.warning("%s", note)
    if cfg.model == "points" and not Path(cfg.tracks).is_dir():  # (it named a clip's file)
        raise GmvhError(cfg.tracks, "tracks folder not found (make it with `gmvh track DATA "
                        "--out TRACKS`)")  # fmt: skip
    check_tracks_of(cfg.tracks, cfg.data)  # (read by clip name: another set's would pass)
    if not cfg.cache_dir:
        cfg.cache_dir = str((out / "cache").resolve())
    if resume:
        if not (out / LAST).is_file():
            why = ("its training stopped before the first epoch ended (run the same `gmvh "
                   "train` again without --resume)" if (out / CONFIG_NAME).is_file()
                   else "no checkpoint")  # fmt: skip
            raise GmvhError(out / LAST, f"nothing to resume: {why}")
        old = TrainConfig.from_json(read_json(out / CONFIG_NAME), out / CONFIG_NAME)
        diff = resume_diff(old, cfg, out)
        if diff:
            what = ", ".join(diff)
            raise GmvhError(out / CONFIG_NAME, f"resume with another config ({what}): without "
                            "--preset and those flags it resumes as it was set up")  # fmt: skip
        for key in ("epochs", "patience"):  # (free to change; a --preset resets them to its
            # own without a flag: said, so that a chosen patience is not lost unseen)
            if getattr(cfg, key) != getattr(old, key):
                log.info("%s: resumed with %s %d (the run was set up with %d)", out, key,
                         getattr(cfg, key), getattr(old, key))  # fmt: skip
        # (allowed: another machine has other cores) the threads the run trained with, as
        # provenance.json records them (the default, 0, is the machine's cores: another machine
        # or OMP_NUM_THREADS changed it without a word), else as its --threads
        was = _threads_used(out / PROV_NAME)
        if was is not None:
            now, then, said = torch.get_num_threads(), was, "{} torch threads now"
        else:
            now, then, said = cfg.threads, old.threads, "--threads {}"
        if now != then:
            log.warning("%s: %s, the run trained with %d: the resumed run is not bit for bit "
                        "an unbroken one (sums in another order)", out, said.format(now),
                        then)  # fmt: skip
        size = _processes_used(out / PROV_NAME)
        if size is not None and size != world()[1]:  # (accepted in silence, as threads were)
            log.warning("%s: %d training process(es) now, the run trained with %d: the resumed "
                        "run is not bit for bit an unbroken one (the batches split otherwise)",
                        out, world()[1], size)  # fmt: skip
        # (the frame cache is the one asked for now: a moved run's old one may be another's)
        cfg.input_shape, cfg.n_classes, cfg.split_by = old.input_shape, old.n_classes, old.split_by
        done = int(read_resumable(out / LAST, cfg)["state"]["epoch"])  # (before any write)
        if cfg.epochs < done:
            raise GmvhError(
                out / LAST,
                f"this run has trained {done} epochs: resume with --epochs {done} or more",
            )
        saved = Split.load(out / SPLIT_NAME)
        _check_moved_inputs(out, old, cfg, saved, {c.key for c in dataset.clips})
        if split is not None and saved != split:
            raise GmvhError(out / SPLIT_NAME, "this run's split differs from the one it must have")
        return cfg, saved
    if (out / LAST).is_file():
        raise GmvhError(out, "folder already holds a run (use --resume, or another --out)")
    _check_no_foreign_files(out)
    if split is None:
        split = make_split(
            dataset, cfg.unseen, cfg.seed, cfg.val_frac, cfg.test_frac,
            cfg.max_clips_per_material, cfg.split_by,
        )  # fmt: skip
    cfg.n_classes = len(split.seen_materials) if cfg.model == "classifier" else 0
    if cfg.model == "points":
        cfg.input_shape = []  # taken from the tracks below
    return cfg, split


def _check_moved_inputs(
    out: Path, old: TrainConfig, cfg: TrainConfig, split: Split, there: set[str]
) -> None:
    """A resume at a new data set or tracks folder (taken when the old path is gone) must
    still hold this run's clips (`there`: the data set's clip keys), and tracks of its
    tracking settings (RUN/inputs.json): a data set simulated again under the same clip
    names, or tracks of another preset of the same shape, were taken as the run's own."""
    from gmvh_core.learn.inputs import check_tracked_alike

    check_clips_of(out, cfg.data)  # (at its old path too: other recordings may lie there now)
    if cfg.data != old.data:
        keys = [*split.train, *split.val, *split.test, *split.unseen]
        missing = [k for k in keys if k not in there]
        if missing:
            raise GmvhError(cfg.data, f"lacks {len(missing)} of this run's {len(keys)} clips "
                            f"(e.g. {missing[0]}): not the data set it was trained on")  # fmt: skip
    if cfg.model == "points" and cfg.tracks != old.tracks:
        check_tracked_alike(out, cfg.tracks, split.train, "not its tracks")


def frame_cache(cfg: TrainConfig, run: Path) -> str:
    """Where the run in `run` caches decoded frames (IF, VF, classifier): its recorded
    `cache_dir`, unless that is the default `RUN/cache` of this run or of the run it sits in
    (ablations, seeds, controls and folds share their main run's) at another place, because
    the study was moved or copied since: then that run's cache where it is now, so that a copy
    never writes into the original."""
    if not cfg.cache_dir:
        return str((run / "cache").resolve())
    was = Path(cfg.cache_dir)
    # the main run: the highest run folder up to 4 levels up (the deepest is a fold's control,
    # RUN/lomo/<material>/s0/first_frame; with 3 levels its home was the fold, whose own
    # cache then decoded every clip again in each of a study's 45 folds)
    up = [run.resolve(), *run.resolve().parents][:5]
    homes = [p for p in up if (p / CONFIG_NAME).is_file()]
    home = homes[-1] if homes else run.resolve()
    if was == home / "cache" or was.name != "cache":
        return cfg.cache_dir  # (its own, or one the user chose)
    if (
        was.parent.name == home.name
        or not was.parent.exists()
        or (was.parent / CONFIG_NAME).is_file()
    ):
        return str(home / "cache")  # another run's own cache: this run moved or was copied
    return cfg.cache_dir


def resume_diff(old: TrainConfig, new: TrainConfig, run: Path | None = None) -> list[str]:
    """`config_diff`, less the data set and tracks of a run (or study) moved or copied since
    (`run`: the run folder, whose clips.json tells its own recordings)."""
    moved = _moved(old, new, run)
    return [k for k in config_diff(old, new) if k not in moved]


def relocated(old: TrainConfig, new: TrainConfig) -> TrainConfig:
    """`old` (a finished run's config, reused) with `new`'s data set, tracks and frame cache,
    for a run moved or copied since (call after `resume_diff` found no difference)."""
    return replace(old, data=new.data, tracks=new.tracks, cache_dir=new.cache_dir)


def follow_move(out: Path, cfg: TrainConfig) -> None:
    """A finished run in `out`, reused as it is (an ablation, a seed, a control): when its study
    was moved or copied since, its config.json is made to name `cfg`'s data set, tracks and
    frame cache, so that what reads the run later reads this study's files. Nothing is written
    when another setting differs (the caller's own checks decide then)."""
    path = out / CONFIG_NAME
    if not path.is_file():
        return
    old = TrainConfig.from_json(read_json(path), path)
    if resume_diff(old, cfg, out):
        return
    now = relocated(old, cfg)
    if now != old:
        atomic_write_json(path, now.to_json())


def _moved(old: TrainConfig, new: TrainConfig, run: Path | None = None) -> list[str]:
    """Of `data` and `tracks`, those that a resume of a moved or copied run (or study) may take
    at their new place: the old path is gone, or holds the same recordings (data) or the same
    tracks of them (see `recording.same_recordings`, `tracking.dataset.same_tracks`), or
    (other data lying at the old path now) the new data set holds every clip the run
    records as the same recording (`RUN/clips.json`) and the new tracks were made from them
    (`tracking.dataset.tracks_verdict`)."""
    from gmvh_core.recording import same_recordings
    from gmvh_core.tracking.dataset import CONFIG_NAME as TRACKING_NAME
    from gmvh_core.tracking.dataset import same_tracks, tracks_verdict

    @functools.cache
    def ours() -> bool:  # (asked only where the paths alone do not decide: it reads each
        return run is not None and holds_run_clips(run, new.data)  # clip's force.csv)

    def tracks_of_ours(was: str, now: str) -> bool:
        try:
            made_for = read_json(Path(now) / TRACKING_NAME).get("data")
        except (GmvhError, AttributeError):
            return False
        return ours() and tracks_verdict(now, made_for, new.data)[0] in ("same", "copy")

    same = {
        "data": lambda was, now: same_recordings(was, now) or ours(),
        "tracks": lambda was, now: same_tracks(was, now) or tracks_of_ours(was, now),
    }
    out = []
    for key, check in same.items():
        was, now = getattr(old, key), getattr(new, key)
        if was != now and (not Path(was).exists() or check(was, now)):
            log.info("resumed with %s %s in place of %s (moved or copied)", key, now, was)
            out.append(key)
    return out


def _cached_frames(path: Path) -> bool:
    """A file that `learn.data.clip_frames` writes: frames_*.npz, or its hidden partial."""
    return path.name.lstrip(".").startswith("frames_")


def _check_no_foreign_files(out: Path) -> None:
    """A new run may start over a run of its own that stopped before its first checkpoint
    (its config.json is a training config), never over a user's other files of those names."""
    present = [n for n in (CONFIG_NAME, SPLIT_NAME, PROV_NAME, HISTORY_NAME) if (out / n).exists()]
    if (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir()):
        present.append("checkpoints")
    if any(p.is_file() and not _cached_frames(p) for p in (out / "cache").rglob("*")):
        present.append("cache")  # (decoded frames are a run's own: kept for its rerun)
    if not present:
        return
    try:
        TrainConfig.from_json(read_json(out / CONFIG_NAME), out / CONFIG_NAME)
    except GmvhError as exc:
        raise GmvhError(
            out,
            f"holds {', '.join(present)} but no gmvh run's config.json ({exc.problem}): "
            "training would replace them; choose another --out (or remove them)",
        ) from None


def train_run(
    cfg: TrainConfig,
    out: str | Path,
    callbacks: Sequence[Callable[[EpochInfo], None]] = (),
    resume: bool = False,
    split: Split | None = None,
) -> Path:
    """Train `cfg` into the run folder `out`; returns `out`. See the module docstring. A given
    `split` is used instead of drawing one from `cfg` (evaluate's ablations: the main run's)."""
    out = Path(out)
    cfg = TrainConfig.from_json(cfg.to_json())  # a copy: the caller's config is not changed
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    hold = (
        writing(out, "gmvh train", ("", *RUN_PARTS))
        if world()[0] == 0
        else contextlib.nullcontext()
    )
    from gmvh_core.learn.run import check_not_being_written

    check_not_being_written(cfg.data, cfg.tracks if cfg.model == "points" else None)
    with hold, removed_if_unfinished(out, _holds_work):  # (a new run stopped before it saved)
        if world()[0] == 0 and out.is_dir():  # (held whole: no other command's are there)
            if left := remove_leftovers(out, depth=RUN_DEPTH):
                log.info("%s: removed %d temporary file(s) a killed command left", out, left)
        with torch.random.fork_rng(devices=[]):  # (its seeding stays inside: a script's own
            return _train(cfg, out, callbacks, resume, split)  # draws go on as before it)


# how deep a run's temporary files lie: RUN/lomo/<material>/s0/checkpoints/.last.pt.x.tmp,
# RUN/cache/<material>/<clip>/.frames_*.npz.x.tmp
RUN_DEPTH = 5


def _holds_work(out: Path) -> bool:
    """A checkpoint, or decoded frames in the run's cache (minutes of decoding, for vf). Only
    rank 0 (the one that writes) may remove the folder: another rank's check could come just
    before its first checkpoint."""
    if world()[0] != 0:
        return True
    return (out / LAST).is_file() or any(p.is_file() for p in (out / "cache").rglob("*"))


def _train(
    cfg: TrainConfig,
    out: Path,
    callbacks: Sequence[Callable[[EpochInfo], None]],
    resume: bool,
    split: Split | None,
) -> Path:
    size = world()[1]
    if size > 1 and cfg.batch_size % size:  # (each rank took ceil(B / size): another batch)
        raise GmvhError(None, f"the batch size {cfg.batch_size} (--batch-size) does not split "
                        f"over {size} processes: give a multiple of {size}")  # fmt: skip
    cfg, split = _prepare(cfg, out, resume, split)
    data = load_split_examples(cfg, split, Path(cfg.cache_dir))
    if "val" not in data or "train" not in data:
        raise GmvhError(out, "the split has no training or validation clips")
    if cfg.model == "points":
        cfg.input_shape = list(data["train"].x.shape[1:])
    rank, _ = world()
    saved: Callable[[], None] | None = None
    if rank == 0:
        done = resume and _stays_finished(cfg, out)
        if done:  # nothing to train: config.json keeps the epochs it trained to (a moved run's
            follow_move(out, cfg)  # paths are followed)
        elif not resume:
            atomic_write_json(out / CONFIG_NAME, cfg.to_json())
        if cfg.model == "points" and (not resume or not (out / INPUTS_NAME).is_file()):
            record_inputs(out, cfg.data, cfg.tracks, split.train)  # (estimate needs them)
        if not resume:
            split.save(out / SPLIT_NAME)
            record_clips(out, cfg.data, [*split.train, *split.val, *split.test, *split.unseen])
            atomic_write_json(out / PROV_NAME, {**provenance(), **world_note()})
        elif not done:  # each resume that trains records its own config, code and command
            # beside the first run's, once it has saved an epoch: one that failed before (a
            # full disk) said `epochs` 6 and "resumed" of a run still finished after 3
            now = {**provenance(), **world_note()}

            def saved() -> None:
                atomic_write_json(out / CONFIG_NAME, cfg.to_json())
                atomic_write_json(out / PROV_NAME, _with_resume(out / PROV_NAME, now))

    fit(cfg, data, out, callbacks, resume, saved)
    if rank == 0 and resume:
        from gmvh_core.learn.evaluate import stale_results

        for line in stale_results(out):
            log.warning("%s", line)
    return out


def _with_resume(path: Path, now: dict[str, Any]) -> dict[str, Any]:
    """provenance.json with `now` appended to its `resumed` list (a run folder from before
    provenance.json existed, or with an unreadable one, starts a new record)."""
    first = read_json_object(path)
    if first is None:
        return {"first_run": "not recorded", "resumed": [now]}
    resumed: list[Any] = first["resumed"] if isinstance(first.get("resumed"), list) else []
    return {**first, "resumed": [*resumed, now]}


def _targets(cfg: TrainConfig, ex: Examples, norm: ForceNorm, classes: list[str]) -> torch.Tensor:
    if cfg.model == "classifier":
        # unseen materials have no class: -100 is cross_entropy's ignore index
        labels = [classes.index(m) if m in classes else -100 for m in ex.materials]
        return torch.tensor(labels, dtype=torch.long)
    return torch.from_numpy(norm.normalize(ex.force))


def _stays_finished(cfg: TrainConfig, out: Path) -> bool:
    """Whether a resumed run has nothing left to train (as _restore decides it)."""
    st = read_resumable(out / LAST, cfg)["state"]
    more = st["epoch"] >= cfg.epochs or st["bad_epochs"] >= cfg.patience
    return bool(st["finished"]) and (more or bool(st.get("diverged")))


def _restore(
    cfg: TrainConfig, out: Path, model: nn.Module, opt: torch.optim.Optimizer
) -> TrainState:
    blob = read_resumable(out / LAST, cfg)
    try:
        model.load_state_dict(blob["model"])
        opt.load_state_dict(blob["optim"])
    except (RuntimeError, ValueError, KeyError) as exc:  # (its first lines say what)
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        raise GmvhError(out / LAST, "weights or optimizer state do not fit the model "
                        f"({' '.join(lines[:2])[:300]})") from None  # fmt: skip
    st = TrainState(**blob["state"])
    st.history = list(blob["history"])
    # finished stays finished unless the config now allows more (more epochs or patience); a
    # diverged run stays so (its next epoch is the same one again: the batch order is seeded)
    more = st.epoch >= cfg.epochs or st.bad_epochs >= cfg.patience
    st.finished = st.finished and (more or bool(st.diverged))
    return st


def fit(
    cfg: TrainConfig,
    data: dict[str, Examples],
    out: Path,
    callbacks: Sequence[Callable[[EpochInfo], None]] = (),
    resume: bool = False,
    saved: Callable[[], None] | None = None,
) -> TrainState:
    """The epoch loop: Adam, MSE (cross-entropy for the classifier), early stopping. `saved`
    is called once, after the first epoch this call writes (rank 0)."""
    keep_freed_memory()  # each step's activations reuse the last step's pages
    rank, size = world()
    classes = sorted(set(data["train"].materials))
    norm = ForceNorm.fit(cfg.force_norm, data["train"].force)
    warn_flat_forces(data["train"], out, rank)
    warn_lost_tracks(cfg, data["train"], out, rank)
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    st = _restore(cfg, out, model, opt) if resume else TrainState()
    if st.finished:
        log.info("%s: already finished after %d epochs", out, st.epoch)
        return st
    net: nn.Module = model
    if size > 1:
        net = nn.parallel.DistributedDataParallel(model)
    tensors = {k: (torch.from_numpy(v.x), _targets(cfg, v, norm, classes)) for k, v in data.items()}
    forces = {k: torch.from_numpy(norm.normalize(v.force)) for k, v in data.items()}
    # an ablation's bar names it (evaluate trains a dozen: IF, VF, the latent sweep, ...)
    name = f"{out.name} ({cfg.model})" if out.parent.name == ABLATIONS else cfg.model
    bar = tqdm(
        desc=f"train {name}",
        unit="epoch",
        disable=hidden(rank != 0),
        initial=st.epoch,
        total=cfg.epochs,
    )
    with bar:  # counts finished epochs (an iterating bar stops one short when the loop breaks)
        for epoch in range(st.epoch, cfg.epochs):
            t0 = time.perf_counter()
            train_loss = _train_epoch(cfg, net, opt, tensors["train"], forces["train"], epoch)
            val_loss = evaluate_loss(cfg, model, *tensors["val"], forces["val"])
            if bad := _not_finite(train_loss, val_loss):
                _stop_diverged(out, epoch, bad, cfg, st)  # (raises where no epoch is finite)
                bar.set_postfix_str(f"diverged at epoch {epoch + 1}: best epoch {st.best_epoch}")
                if rank == 0:  # last.pt, the last finite epoch, marked finished and diverged
                    _restore(cfg, out, model, opt)
                    _write_epoch(out, model, opt, st, cfg, norm, classes, False)
                    if saved is not None:
                        saved()
                break
            _update(st, epoch, train_loss, val_loss, time.perf_counter() - t0, cfg)
            bar.update(1)
            bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}")
            if rank == 0:
                _write_epoch(out, model, opt, st, cfg, norm, classes, st.best_epoch == st.epoch)
                if saved is not None:
                    saved()
                    saved = None
                if callbacks:
                    info = _epoch_info(cfg, model, data, forces, epoch, train_loss, val_loss)
                    for cb in callbacks:
                        cb(info)
            if st.finished:
                if epoch + 1 < cfg.epochs:
                    bar.set_postfix_str(f"stopped early: best epoch {st.best_epoch}")
                break
    return st


def _not_finite(tr: float, va: float) -> str:
    """What of an epoch's losses is not a number ("" where both are)."""
    bad = [f"the {n} loss is {v}" for n, v in (("training", tr), ("validation", va))
           if not np.isfinite(v)]  # fmt: skip
    return " and ".join(bad)


def _stop_diverged(out: Path, epoch: int, bad: str, cfg: TrainConfig, st: TrainState) -> None:
    """A loss that is not a number ends training, as early stopping does, at the epoch before
    it (early stopping counted NaN epochs as merely not better, trained on to the patience
    and called the run finished; NaN weights then made every estimate NaN): best.pt keeps the
    best finite epoch, and the run is finished with `diverged` set, so that a resume does not
    train the same epoch again. Where no epoch is finite there is nothing to keep: an error."""
    what = f"epoch {epoch + 1}: {bad}: training diverged at lr {cfg.lr:g}"
    if st.epoch == 0:
        raise GmvhError(out, f"{what} (config.json's lr: lower it, or look at the tracks' and "
                        "forces' values); no epoch was saved")  # fmt: skip
    st.diverged, st.finished = epoch + 1, True
    log.warning("%s: %s; stopped there, as early stopping: best.pt holds epoch %d (the best "
                "finite one) and last.pt epoch %d", out, what, st.best_epoch, st.epoch)  # fmt: skip


def _update(
    st: TrainState, epoch: int, tr: float, va: float, secs: float, cfg: TrainConfig
) -> None:
    st.epoch = epoch + 1
    st.history.append({"epoch": epoch + 1, "train_loss": tr, "val_loss": va, "seconds": secs})
    if va < st.best_val:
        st.best_val, st.best_epoch, st.bad_epochs = va, epoch + 1, 0
    else:
        st.bad_epochs += 1
    st.finished = st.bad_epochs >= cfg.patience or st.epoch >= cfg.epochs


def _write_epoch(
    out: Path,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    st: TrainState,
    cfg: TrainConfig,
    norm: ForceNorm,
    classes: list[str],
    best: bool,
) -> None:
    # last.pt is the commit point of an epoch: written last, so that a run stopped in between
    # resumes this epoch again (deterministically) and rewrites best.pt and history.json
    if best:
        save_checkpoint(out / BEST, model, opt, st, cfg, norm, classes)
    atomic_write_json(
        out / HISTORY_NAME,
        {
            "epochs": st.history,
            "best_epoch": st.best_epoch,
            "best_val_loss": st.best_val,
            "finished": st.finished,
            "stopped_early": st.finished and st.epoch < cfg.epochs,
            "diverged_at_epoch": st.diverged or None,  # (a loss not a number: it stopped there)
            "train_seconds": float(sum(h["seconds"] for h in st.history)),
        },
    )
    save_checkpoint(out / LAST, model, opt, st, cfg, norm, classes)


def _loss(cfg: TrainConfig, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    if cfg.model == "classifier":
        return nn.functional.cross_entropy(pred, target)
    return nn.functional.mse_loss(pred, target)


def _train_epoch(
    cfg: TrainConfig,
    net: nn.Module,
    opt: torch.optim.Optimizer,
    xy: tuple[torch.Tensor, torch.Tensor],
    force: torch.Tensor,
    epoch: int,
) -> float:
    """One pass over this rank's shard; returns the mean training loss."""
    rank, size = world()
    x, y = xy
    sampler: DistributedSampler[int] = DistributedSampler(
        cast(Any, range(len(x))), num_replicas=size, rank=rank, seed=cfg.seed
    )
    sampler.set_epoch(epoch)
    order = torch.tensor(list(sampler), dtype=torch.long)
    per_rank = max(1, cfg.batch_size // size)  # (a multiple of size: _train checks)
    net.train()
    total, count = 0.0, 0
    for i in range(0, len(order), per_rank):
        idx = order[i : i + per_rank]
        opt.zero_grad()
        loss = _loss(cfg, net(x[idx], force[idx]), y[idx])
        loss.backward()
        opt.step()
        total += float(loss.detach()) * len(idx)
        count += len(idx)
    if size > 1:  # the mean over all ranks' samples
        sums = torch.tensor([total, float(count)], dtype=torch.float64)
        torch.distributed.all_reduce(sums)
        total, count = float(sums[0]), int(sums[1])
    return total / max(count, 1)


@torch.no_grad()
def evaluate_loss(
    cfg: TrainConfig,
    model: nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    force: torch.Tensor,
    batch: int = 64,
) -> float:
    """Mean loss over a whole set (the same on every rank)."""
    model.eval()
    total = 0.0
    for i in range(0, len(x), batch):
        sl = slice(i, i + batch)
        total += float(_loss(cfg, model(x[sl], force[sl]), y[sl])) * len(x[sl])
    return total / max(len(x), 1)


@torch.no_grad()
def _epoch_info(
    cfg: TrainConfig,
    model: nn.Module,
    data: dict[str, Examples],
    forces: dict[str, torch.Tensor],
    epoch: int,
    tr: float,
    va: float,
) -> EpochInfo:
    model.eval()
    lat, keys, mats = [], [], []
    for name in ("val", "test", "unseen"):
        if name in data:
            encode = cast(Any, model).encode
            lat.append(encode(torch.from_numpy(data[name].x), forces[name]).numpy())
            keys += data[name].keys
            mats += data[name].materials
    return EpochInfo(epoch + 1, tr, va, np.concatenate(lat).astype(np.float32), keys, mats)


def distributed_setup() -> bool:
    """Join the torchrun process group (gloo) when WORLD_SIZE > 1; True if it did."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    if not torch.distributed.is_initialized():
        try:
            torch.distributed.init_process_group("gloo")
        except ValueError as exc:  # (WORLD_SIZE set by hand, without torchrun's others)
            raise GmvhError(None, f"WORLD_SIZE={os.environ['WORLD_SIZE']} without a process "
                            f"group ({str(exc).splitlines()[0]}): start it with `torchrun "
                            "--nproc_per_node N -m gmvh_core.learn.ddp ...`, or unset "
                            "WORLD_SIZE") from None  # fmt: skip
    return True


def world_note() -> dict[str, Any]:
    """What provenance.json says of how the run computed: the torch threads of each process
    (the sums' order, so the last bits of the weights, depends on them), and of a
    data-parallel run its processes and backend."""
    size = world()[1]
    note: dict[str, Any] = {"torch_threads": torch.get_num_threads()}
    return {**note, "ddp": {"world_size": size, "backend": "gloo"}} if size > 1 else note


def _last_training(path: Path) -> dict[str, Any] | None:
    """provenance.json's record of the run's last training (its first run or latest resume)."""
    rec = read_json_object(path)
    if rec is None:
        return None
    last = rec["resumed"][-1] if isinstance(rec.get("resumed"), list) and rec["resumed"] else rec
    return last if isinstance(last, dict) else None


def _count(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _threads_used(path: Path) -> int | None:
    """The torch threads the run's last training used, as provenance.json records them; None
    where it does not (a run from before they were)."""
    last = _last_training(path)
    return None if last is None else _count(last.get("torch_threads"))


def _processes_used(path: Path) -> int | None:
    """The processes (torchrun's world size) the run's last training used; None where
    provenance.json does not say (a run from before it recorded the threads)."""
    last = _last_training(path)
    if last is None or "torch_threads" not in last:
        return None
    ddp = last.get("ddp")
    return _count(ddp.get("world_size")) if isinstance(ddp, dict) else 1
