"""A trained run folder, loaded for use: encode, predict, normalize."""

from __future__ import annotations

import logging
import math
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from gmvh_core.errors import GmvhError
from gmvh_core.fields import of_kind
from gmvh_core.io import read_json, read_json_object
from gmvh_core.learn.clips import check_clips_of
from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.data import Examples, Split, featurize_tracks
from gmvh_core.learn.model import build_model, input_shape
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.learn.train import (
    BEST,
    CONFIG_NAME,
    HISTORY_NAME,
    LAST,
    SPLIT_NAME,
    config_diff,
    frame_cache,
    read_checkpoint,
)
from gmvh_core.learn.train import examples_for as _examples_for
from gmvh_core.recording import META_NAME, ClipMeta
from gmvh_core.tracking.result import TrackResult

log = logging.getLogger(__name__)

__all__ = ["TrainedRun", "build_model", "load_run"]


@dataclass
class TrainedRun:
    """A run's config, split, force scale and model (eval mode, best checkpoint)."""

    path: Path
    cfg: TrainConfig
    split: Split
    model: nn.Module
    norm: ForceNorm
    classes: list[str]  # seen materials (the classifier's class order)
    history: dict[str, Any]

    def _net(self) -> Any:
        return cast(Any, self.model)

    def unfinished(self) -> str | None:
        """Why the run's training has not finished (stopped by a crash, a full disk, Ctrl-C,
        or still running), or None: its best checkpoint so far is what is read."""
        if self.history.get("finished", True):
            return None
        done = len(self.history.get("epochs") or [])
        return (f"its training has not finished ({done} of {self.cfg.epochs} epochs; stopped, "
                "or still running): its best checkpoint so far is read (the same `gmvh train "
                "... --resume` finishes it)")  # fmt: skip

    def featurize(self, result: TrackResult, meta: ClipMeta) -> np.ndarray:
        """One clip's tracks as this run's input [C, T, R, N] (uses the run's features)."""
        return featurize_tracks(result, meta, self.cfg.features)

    def check_input(self, x: np.ndarray, where: str | Path | None = None) -> None:
        """GmvhError unless `x` is a batch of this model's inputs (e.g. tracks of its shape)."""
        want = input_shape(self.cfg)
        if x.ndim == 4 and tuple(x.shape) == want:  # (one clip's: "of shape (24, 10, 5)")
            raise GmvhError(where or self.path, f"input of shape {tuple(x.shape)} has no batch "
                            "axis: give x[None] (a batch of one clip)")  # fmt: skip
        if x.ndim != 5 or tuple(x.shape[1:]) != want:
            raise GmvhError(
                where or self.path,
                f"input of shape {tuple(x.shape[1:])} does not fit this run's model "
                f"(it takes {want}; tracks must be tracked with the same grid and steps)",
            )
        if x.dtype != np.float32:  # (torch's "Input type (double) and bias type (float)")
            raise GmvhError(where or self.path, f"input of dtype {x.dtype}: the model takes "
                            "float32 (featurize gives it)")  # fmt: skip
        # (one NaN made the whole latent and force curve NaN; a float64 sum, which NaN and inf
        # reach, checks without a bool copy of the whole batch: 300 MB for 1100 clips)
        if not np.isfinite(x.sum(dtype=np.float64)):
            bad = int((~np.isfinite(x)).any(axis=tuple(range(1, x.ndim))).sum())
            raise GmvhError(where or self.path, f"input of {bad} of {len(x)} clip(s) holds NaN "
                            "or infinite values: featurize fills lost points with zeros and a "
                            "visibility channel")  # fmt: skip

    @torch.inference_mode()  # (no autograd state at all: 5% faster at batch 1 than no_grad)
    def encode(self, x: np.ndarray, force_raw: np.ndarray | None = None) -> np.ndarray:
        """Inputs [B, C, ...] -> latents [B, l] (the classifier also needs the raw force)."""
        self.check_input(x)
        f = None if force_raw is None else torch.from_numpy(self.normalize_force(force_raw))
        out = [
            self._net()
            .encode(
                torch.from_numpy(np.ascontiguousarray(x[i : i + 64])),
                None if f is None else f[i : i + 64],
            )
            .numpy()
            for i in range(0, len(x), 64)
        ]
        if not out:  # (no clip: "need at least one array to concatenate")
            return np.zeros((0, self.cfg.latent_dim), np.float32)
        return np.concatenate(out).astype(np.float32)

    @torch.inference_mode()
    def predict(self, x: np.ndarray, force_raw: np.ndarray | None = None) -> np.ndarray:
        """Inputs [B, C, ...] -> force [B, S] in normalized units (class logits: classifier)."""
        self.check_input(x)
        f = None if force_raw is None else torch.from_numpy(self.normalize_force(force_raw))
        out = [
            self.model(
                torch.from_numpy(np.ascontiguousarray(x[i : i + 64])),
                None if f is None else f[i : i + 64],
            ).numpy()
            for i in range(0, len(x), 64)
        ]
        if not out:  # (no clip: no row, each of the model's output size)
            classifier = self.cfg.model == "classifier"
            width = max(self.cfg.n_classes, 1) if classifier else self.cfg.force_samples
            return np.zeros((0, width), np.float32)
        return np.concatenate(out).astype(np.float32)

    def untrained(self, seed: int) -> TrainedRun:
        """The same run with freshly initialized weights from `seed` (the untrained control)."""
        cfg = TrainConfig(**self.cfg.to_json())
        cfg.seed = seed
        with torch.random.fork_rng(devices=[]):  # (seeded here, not in the caller's draws)
            model = build_model(cfg).eval()
        return TrainedRun(self.path, cfg, self.split, model, self.norm, self.classes, {})

    def force_targets(self, clips: list[Any], tracks: str | Path | None = None) -> np.ndarray:
        """The raw force targets [K, S] of clips with force, over this run's force window
        (for "tracked", each clip's tracked frames in `tracks`, default the run's own)."""
        from gmvh_core.learn.data import target_force, window_frames

        window, n = self.cfg.force_window, self.cfg.force_samples
        root = tracks or self.cfg.tracks
        rows = [target_force(c, n, window, window_frames(root, c, window)) for c in clips]
        return np.stack(rows) if rows else np.zeros((0, n))

    def normalize_force(self, force_raw: np.ndarray) -> np.ndarray:
        """Raw newtons [B, S] -> the model's normalized units."""
        return self.norm.normalize(force_raw)

    def examples(
        self, keys: list[str], data: str | None = None, tracks: str | None = None
    ) -> Examples:
        """Inputs of this run's model for clip keys (of its own or another data set)."""
        cfg = TrainConfig(**self.cfg.to_json())
        cfg.data, cfg.tracks = data or cfg.data, tracks or cfg.tracks
        need = cfg.model == "classifier" or data is None
        return _examples_for(cfg, keys, Path(cfg.cache_dir), need_force=need)


def check_history(history: Any, path: Path) -> None:
    """GmvhError unless history.json is what `gmvh train` writes (a hand edit gave tracebacks
    where evaluate reads its times)."""
    if not isinstance(history, dict):
        raise GmvhError(path, "not a run's history (not a JSON object)")
    for key, kind, finite, said in (
        ("best_val_loss", "float | None", False, "number"),  # (inf when no loss was finite)
        ("train_seconds", "float", True, "float"),
        ("epochs", "list[Any]", True, "list"),
        ("best_epoch", "int | None", True, "int | None"),
    ):
        if key in history and not of_kind(history[key], kind, finite):
            raise GmvhError(path, f"{key} is not a {said} (a hand edit?)")
    # (-1e9 seconds went into metrics.json as -16666666.67 minutes; NaN as a best loss)
    if "train_seconds" in history and history["train_seconds"] < 0:
        raise GmvhError(path, f"train_seconds is negative ({history['train_seconds']:g}; a hand "
                        "edit?)")  # fmt: skip
    if isinstance(history.get("best_val_loss"), float) and math.isnan(history["best_val_loss"]):
        raise GmvhError(path, "best_val_loss is NaN (a hand edit? a run whose losses were never "
                        "finite records inf)")  # fmt: skip
    for i, epoch in enumerate(history.get("epochs", [])):
        if not isinstance(epoch, dict) or not all(
            of_kind(epoch[k], "float | None", False)
            for k in ("train_loss", "val_loss")
            if k in epoch
        ):
            raise GmvhError(path, f"epoch {i + 1} of epochs is not a record of numbers (a hand "
                            "edit?)")  # fmt: skip


def check_data_there(run: TrainedRun) -> None:
    """GmvhError naming the run's data set and tracks where config.json says they are when
    they are not there (moved without the run), with the command that points the run at
    their new place."""
    follow = f"gmvh train --data DATA --tracks TRACKS --out {shlex.quote(str(run.path))} --resume"
    needed = [("data set", run.cfg.data)]
    if run.cfg.model == "points":  # (if, vf and the classifier read frames, not tracks)
        needed.append(("tracks", run.cfg.tracks))
    for what, path in needed:
        if not Path(path).is_dir():
            raise GmvhError(path, f"the run's {what} folder is not there (moved?): point the "
                            f"run at where its data set and tracks are now with `{follow}` (a "
                            "finished run trains nothing; its settings stay)")  # fmt: skip
    check_not_being_written(run.cfg.data, run.cfg.tracks if run.cfg.model == "points" else None)
    check_clips_of(run.path, run.cfg.data)  # (another data set put at its path: read as its own)
    split = run.split  # (after: another data set at the path is named as such first)
    named = [*split.train, *split.val, *split.test, *split.unseen]
    missing = [k for k in named if not (Path(run.cfg.data) / k / META_NAME).is_file()]
    if missing:  # (was "DATA: no clip 'sand/c999' in this data set", as if the data set erred)
        raise GmvhError(run.path / SPLIT_NAME, f"names {len(missing)} clip(s) the data set "
                        f"{run.cfg.data} does not hold (e.g. {missing[0]}): clips removed since "
                        "the training, or split.json edited")  # fmt: skip


def check_not_being_written(data: str | Path, tracks: str | Path | None) -> None:
    """GmvhError naming the command that is writing the data set or tracks folder now (a
    `gmvh track` still running): their clips would be read half made, and a missing tracks
    file was said to need `gmvh track`, while it was running."""
    from gmvh_core.io import held_by

    for what, path in (("data set", data), ("tracks folder", tracks)):
        if path is None or not Path(path).is_dir():
            continue
        writer = held_by(path)
        if writer is not None:
            raise GmvhError(path, f"{writer} is writing this {what} now: wait for it to "
                            "finish, then run this again")  # fmt: skip


def _trained_epochs(path: Path) -> int:
    """How many epochs history.json records (0: none, or no readable file)."""
    rec = read_json_object(path)
    epochs = rec.get("epochs") if rec is not None else None
    return len(epochs) if isinstance(epochs, list) else 0


def _check_own_checkpoint(blob: dict[str, Any], cfg: TrainConfig, path: Path) -> None:
    """GmvhError when the checkpoint's own config differs from the run's config.json in more
    than the data set's and tracks' paths (a moved run) and what a resume may change: a
    checkpoint of the same architecture copied from another run (another seed, other unseen
    materials) would be scored on this run's split, whose test clips it may have trained on.
    A checkpoint without a config (none gmvh writes) is left to the architecture check."""
    made = blob.get("config")
    if not isinstance(made, dict) or not made:
        return
    theirs = TrainConfig.from_json(made, path)
    diff = [k for k in config_diff(theirs, cfg) if k not in ("data", "tracks")]
    if diff:
        shown = ", ".join(f"{k}={getattr(theirs, k)!r}" for k in diff[:3])
        raise GmvhError(path, f"a checkpoint of another run ({shown}; config.json says "
                        f"otherwise): copied from another run? Put back this run's own, or "
                        "train again")  # fmt: skip


def load_run(run_dir: str | Path, checkpoint: str = "best") -> TrainedRun:
    """Load `RUN/` with its best (or `last`) checkpoint; errors name the file at fault."""
    run_dir = Path(run_dir)
    if checkpoint not in ("best", "last"):
        raise GmvhError(run_dir, f"checkpoint must be 'best' or 'last', not {checkpoint!r}")
    if not run_dir.is_dir():
        raise GmvhError(run_dir, "run folder not found")
    if not (run_dir / CONFIG_NAME).is_file():
        raise GmvhError(run_dir, "not a training run (no config.json)")
    cfg = TrainConfig.from_json(read_json(run_dir / CONFIG_NAME), run_dir / CONFIG_NAME)
    # (an empty path is this process's folder: it was read as the data set or tracks there)
    for key, needed in (("data", True), ("tracks", cfg.model == "points")):
        if needed and not getattr(cfg, key):
            raise GmvhError(run_dir / CONFIG_NAME, f"no {key} folder recorded (a hand edit?): "
                            f"put back its \"{key}\" path, or train again")  # fmt: skip
    cfg.cache_dir = frame_cache(cfg, run_dir)  # (a moved or copied run's own)
    split = Split.load(run_dir / SPLIT_NAME)
    path = run_dir / (BEST if checkpoint == "best" else LAST)
    if checkpoint == "best" and not path.is_file():
        if (run_dir / LAST).is_file():
            log.warning("%s: not there; read %s instead (the last epoch's weights, not the "
                        "best on validation)", path, LAST)  # fmt: skip
        path = run_dir / LAST
    if not path.is_file() and (trained := _trained_epochs(run_dir / HISTORY_NAME)):
        raise GmvhError(path, f"not there, though the run trained {trained} epochs "
                        f"({HISTORY_NAME}): its checkpoints were removed or not sent with it "
                        "(copy RUN/checkpoints/ too)")  # fmt: skip
    if not path.is_file() and not (run_dir / "checkpoints").is_dir():
        raise GmvhError(path, "not there: its training stopped before the first epoch ended "
                        "(run the same `gmvh train` again; no --resume needed)")  # fmt: skip
    blob = read_checkpoint(path, cfg)
    missing = [k for k in ("model", "norm") if k not in blob]
    if missing or not isinstance(blob["model"], dict):
        raise GmvhError(path, f"not a gmvh checkpoint (no {' or '.join(missing) or 'weights'})")
    _check_own_checkpoint(blob, cfg, path)
    with torch.random.fork_rng(devices=[]):  # (its seeding stays here: a script's own draws
        model = build_model(cfg)  # go on as they would have without loading a run)
    try:
        model.load_state_dict(blob["model"])
    except RuntimeError as exc:  # (torch's first line only names the model: add the next)
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        raise GmvhError(path, f"weights do not fit the model ({' '.join(lines[:2])[:300]})") \
            from None  # fmt: skip
    bad = [k for k, v in blob["model"].items() if v.is_floating_point() and not v.isfinite().all()]
    if bad:  # (`gmvh evaluate` wrote a metrics.json of nulls over the run's own, exit 0)
        raise GmvhError(path, f"weights are not finite (NaN or infinite, first {bad[0]}): "
                        "a training diverged or the file was edited: train again")  # fmt: skip
    model.eval()
    norm = ForceNorm.from_json(blob["norm"], path)
    history = read_json(run_dir / HISTORY_NAME) if (run_dir / HISTORY_NAME).is_file() else {}
    check_history(history, run_dir / HISTORY_NAME)
    run = TrainedRun(
        path=run_dir,
        cfg=cfg,
        split=split,
        model=model,
        norm=norm,
        classes=list(blob.get("classes", [])),
        history=history,
    )
    if (note := run.unfinished()) is not None:  # (said where it is read: a notebook's too)
        log.warning("%s: %s", run_dir, note)
    return run
