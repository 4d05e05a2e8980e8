"""Training configuration (one dataclass, one comment per field) and named presets."""

from __future__ import annotations

import dataclasses
import numbers
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from gmvh_core.args import MAX_WIDTH
from gmvh_core.errors import GmvhError
from gmvh_core.fields import finite_number

MODELS = ("points", "if", "vf", "classifier")
FORCE_NORMS = ("clip", "dataset")
# the span of the force target: "tracked", from the first to the last tracked frame (the force
# during the motion the model sees), or "phase", the whole constant-velocity phase (runs before
# the field; the gm15 preset's 155 one-frame steps cover 54% of it, and the force of the rest
# was learnt from no motion)
FORCE_WINDOWS = ("tracked", "phase")
# points input: (x, y, visibility), + the displacement since each point's first visible step,
# or + each step's displacement (its velocity)
FEATURES = ("pos", "pos_disp", "pos_vel", "pos_fill")
SPLIT_BY = ("bed", "clip")  # how val/test are drawn: whole settled beds or single clips
MOTION_DESIGNS = ("rows", "grid")  # how the motion path reads each step (motion_design)
# the fields of a model without the motion path: the baselines (IF, VF, the first-frame
# control), which read no tracks, are the paper's whatever the run's points model has
NO_MOTION_PATH: dict[str, Any] = {"motion_path": 0, "motion_design": "rows"}
# how a made split says it was drawn: as asked, or "mixed" (asked by bed, and some materials
# had too few known beds, so they were split by clip; the leave-one-material-out folds' 12 clips
# per material are often so)
SPLIT_MADE = (*SPLIT_BY, "mixed")
# Fields that change the network or the meaning of its outputs: a checkpoint made with other
# values of these cannot be loaded into this config.
ARCH_FIELDS = (
    "model",
    "latent_dim",
    "force_norm",
    "force_samples",
    "features",
    "channels",
    "input_shape",
    "frames",
    "image_width",
    "image_height",
    "n_classes",
    "branch_norm",
    "force_window",
    "motion_path",
    "motion_design",
)
# what a checkpoint or config.json made before one of these fields existed was made with
# (motion_design: arch_before's, which depends on motion_path)
ARCH_BEFORE: dict[str, Any] = {"branch_norm": False, "force_window": "phase", "motion_path": 0}


def arch_before(made: dict[str, Any]) -> dict[str, Any]:
    """ARCH_BEFORE for a config or checkpoint `made` (its fields as stored): a run with a
    motion path made before motion_design read the grid (session 44's path), one without a
    path has none to read and stands as a run made now without one."""
    path = made.get("motion_path", ARCH_BEFORE["motion_path"])
    return {**ARCH_BEFORE, "motion_design": "grid" if path else "rows"}


def check_motion_design(motion_path: int, design: Any, where: Path | str | None) -> None:
    """A GmvhError unless `design` is a motion design, and "rows" where there is no path (two
    runs without one would differ in a field that changes nothing)."""
    if design not in MOTION_DESIGNS:
        raise GmvhError(where, f"motion_design must be one of {', '.join(MOTION_DESIGNS)}, not "
                        f"{design!r}")  # fmt: skip
    if not motion_path and design != "rows":
        raise GmvhError(where, f"motion_design {design!r} needs a motion path (motion_path > 0)")


# the fields every config.json has held since the first: one without them was cut or edited
# (a missing input_shape took the default's and blamed the checkpoint's "another config");
# "data" and "tracks" too, whose absence the run's loader names with the way to put them back
FIRST_FIELDS = ("unseen", "seed", "epochs", "batch_size", "lr", "latent_dim",
                "force_norm", "model", "patience", "force_samples", "channels", "input_shape",
                "frames", "image_width", "image_height", "n_classes", "val_frac", "test_frac",
                "max_clips_per_material", "cache_dir", "threads")  # fmt: skip


def _check_value(key: str, value: Any, default: Any, where: Path | str | None) -> None:
    """A config.json value against the type of its field's default: an int where the default
    is an int (a float where it is a float also takes an int; bool is not a number), a string,
    or a list of them."""

    def same(v: Any, ref: Any) -> bool:
        if isinstance(ref, bool) or isinstance(v, bool):
            return isinstance(v, bool) and isinstance(ref, bool)
        if isinstance(ref, float):
            return isinstance(v, int | float)
        return isinstance(v, type(ref))

    if isinstance(default, list):
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, str) if not default else same(v, default[0]) for v in value
        )
    else:
        ok = same(value, default)
    if not ok:
        want = f"a list like {default}" if isinstance(default, list) else type(default).__name__
        raise GmvhError(where, f"config key {key!r} must be {want}, not {value!r}")


@dataclass
class TrainConfig:
    """Everything one training run depends on; saved as `RUN/config.json`."""

    data: str = ""  # data set folder (absolute path once a run is made)
    tracks: str = ""  # tracks folder (absolute path once a run is made); if/vf read only the
    # tracked frames there, for force_window "tracked"
    unseen: list[str] = field(default_factory=list)  # materials held out of training
    seed: int = 0  # seed of the split, the initial weights and the batch order
    epochs: int = 60  # most epochs to train
    batch_size: int = 32  # clips per optimizer step
    lr: float = 1e-3  # Adam learning rate
    latent_dim: int = 4  # size l of the latent code
    force_norm: str = "clip"  # "clip": each curve to [-1, 1]; "dataset": train-set min/max
    model: str = "points"  # "points" (tracks), "if" (one frame), "vf" (video), "classifier"
    patience: int = 10  # early stopping: epochs without a better validation loss
    force_samples: int = 405  # force samples per clip over its force window
    force_window: str = "tracked"  # the force target's span: FORCE_WINDOWS
    channels: int = 32  # channels of both encoder convolutions and of the decoder
    features: str = "pos"  # points input: "pos" (x, y, mask), "pos_disp", "pos_vel", "pos_fill"
    input_shape: list[int] = field(default_factory=lambda: [3, 155, 49, 12])  # points C,T,R,N
    frames: int = 32  # vf/classifier: frames sampled evenly over the phase
    image_width: int = 64  # if/vf/classifier: frame width after downsampling (gray)
    image_height: int = 48  # if/vf/classifier: frame height after downsampling
    n_classes: int = 0  # classifier: number of seen materials (set from the split)
    val_frac: float = 0.1  # fraction of each seen material's clips for validation
    test_frac: float = 0.1  # fraction of each seen material's clips for test
    max_clips_per_material: int = 0  # bounded mode: use at most this many clips (0: all)
    split_by: str = "bed"  # val/test take whole settled beds ("bed") or single clips ("clip")
    cache_dir: str = ""  # where downsampled frames are cached ("" -> RUN/cache)
    threads: int = 0  # torch threads (0: torch's default)
    # classifier: a LayerNorm on its video and on its force features before they join (runs
    # before this field: none; their force branch went unused, docs/RESULTS.md)
    branch_norm: bool = True
    # points: channels of a time-aligned path from each step's motion to the force at that
    # time, added to the decoder's curve (0: none, the paper's model, whose 4-D latent cannot
    # carry when in a clip its force rises and falls; docs/RESULTS.md)
    motion_path: int = 0
    # how the motion path reads each step: "rows" (each grid row's mean step, mean absolute
    # step and alive share: the path ~0.5 ms a clip here) or "grid" (a learned 3 x 3
    # convolution over the grid, session 44's design: the path ~7 ms; docs/RESULTS.md)
    motion_design: str = "rows"

    def validate(self, where: Path | str | None = None) -> None:
        if self.model not in MODELS:
            raise GmvhError(where, f"model must be one of {', '.join(MODELS)}, not {self.model!r}")
        if self.force_norm not in FORCE_NORMS:
            raise GmvhError(
                where,
                f"force_norm must be one of {', '.join(FORCE_NORMS)}, not {self.force_norm!r}",
            )
        # (a latent of 1 trained, then no calibration could take it: an axis pair needs 2;
        # the widths at most args.MAX_WIDTH, for memory)
        for key, least, most in (
            ("latent_dim", 2, MAX_WIDTH),
            ("batch_size", 1, None),
            ("patience", 1, None),
            ("epochs", 0, None),
            ("channels", 1, MAX_WIDTH),
            ("motion_path", 0, MAX_WIDTH),
            # (a force_samples of 0 was a numpy "zero-size array" traceback in train_run)
            ("force_samples", 2, None),
            ("frames", 1, None),
            ("image_width", 8, None),
            ("image_height", 8, None),
            ("threads", 0, None),
            ("max_clips_per_material", 0, None),
            ("n_classes", 0, None),
        ):
            if getattr(self, key) < least:
                raise GmvhError(where, f"{key} must be >= {least}, not {getattr(self, key)}")
            if most is not None and getattr(self, key) > most:
                raise GmvhError(where, f"{key} must be <= {most}, not {getattr(self, key)}")
        if not (finite_number(self.lr) and self.lr >= 0):  # (nan was a torch traceback)
            raise GmvhError(where, f"lr must be a finite number >= 0, not {self.lr!r}")
        if not 0 <= self.seed < 2**32:  # numpy's seed range
            raise GmvhError(where, f"seed must be an integer from 0 to 2**32 - 1, not {self.seed}")
        if self.force_window not in FORCE_WINDOWS:
            raise GmvhError(where, f"force_window must be one of {', '.join(FORCE_WINDOWS)}, "
                            f"not {self.force_window!r}")  # fmt: skip
        if self.features not in FEATURES:
            raise GmvhError(where, f"features must be one of {', '.join(FEATURES)}, not "
                            f"{self.features!r}")  # fmt: skip
        if self.split_by not in SPLIT_BY:
            raise GmvhError(where, f"split_by must be 'bed' or 'clip', not {self.split_by!r}")
        fracs = (self.val_frac, self.test_frac)
        if not (all(finite_number(f) and f >= 0 for f in fracs) and sum(fracs) < 1):
            got = f"{self.val_frac!r} and {self.test_frac!r}"
            raise GmvhError(where, "val_frac and test_frac must be >= 0 with a sum below 1 (the "
                            f"rest trains), not {got}")  # fmt: skip
        check_motion_design(self.motion_path, self.motion_design, where)
        if self.motion_path and (self.model != "points" or self.force_window != "tracked"):
            raise GmvhError(where, "motion_path needs the points model and force_window "
                            f"'tracked' (its force at the tracked steps), not model "
                            f"{self.model!r} with force_window {self.force_window!r}")  # fmt: skip
        if len(self.input_shape) != 4:
            raise GmvhError(where, f"input_shape must be [C, T, R, N], not {self.input_shape}")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: Any, where: Path | str | None = None) -> TrainConfig:
        if not isinstance(d, dict):
            raise GmvhError(where, "config must be a JSON object")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise GmvhError(where, f"unknown config keys: {', '.join(unknown)}")
        missing = [k for k in FIRST_FIELDS if k not in d]
        if missing:
            raise GmvhError(where, f"missing config keys: {', '.join(missing)} (gmvh train "
                            "writes every one: the file was cut or edited)")  # fmt: skip
        d = {"split_by": "clip", **arch_before(d), **d}  # runs made before split_by were
        # split by clip; before an architecture field, they were made as arch_before says
        defaults = cls()
        for f in dataclasses.fields(cls):
            if f.name in d:
                _check_value(f.name, d[f.name], getattr(defaults, f.name), where)
        cfg = cls(**d)
        cfg.validate(where)
        return cfg

    def arch(self) -> dict[str, Any]:
        """The fields a checkpoint must agree on."""
        d = asdict(self)
        return {k: d[k] for k in ARCH_FIELDS}


PRESETS: dict[str, dict[str, Any]] = {
    # a few seconds: tests and smoke runs
    "tiny": {
        "epochs": 3,
        "batch_size": 8,
        "patience": 3,
        "frames": 8,
        "image_width": 32,
        "image_height": 24,
    },
    # minutes: the demo data set
    "demo": {"epochs": 30, "patience": 8},
    # GM15 size (10 seen x 100 clips, 5 unseen): the paper's setting
    "gm15": {"epochs": 60, "patience": 10},
}


def _plain(value: Any) -> Any:
    """A numpy number as Python's (np.int64 -> int, np.float32 -> float), in a list too; the
    rest as it is."""
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, numbers.Integral) and type(value) not in (bool, int):
        return int(value)
    if isinstance(value, numbers.Real) and type(value) not in (bool, int, float):
        return float(value)  # (np.float64 too: a float subclass, printed as np.float64(...))
    return value


def make_config(preset: str | None = None, **overrides: Any) -> TrainConfig:
    """A TrainConfig from a preset name plus overrides (None values are ignored)."""
    values: dict[str, Any] = {}
    if preset is not None:
        if preset not in PRESETS:
            raise GmvhError(
                None, f"unknown preset {preset!r} (choose from {', '.join(sorted(PRESETS))})"
            )
        values.update(PRESETS[preset])
    values.update({k: v for k, v in overrides.items() if v is not None})
    for key in ("data", "tracks", "cache_dir"):  # (a script's Path, stored as the CLI's str)
        if isinstance(values.get(key), os.PathLike):
            values[key] = os.fspath(values[key])
    if isinstance(values.get("unseen"), str):  # (one name, not its letters)
        values["unseen"] = [values["unseen"]]
    odd = sorted(set(values) - {f.name for f in fields(TrainConfig)})
    if odd:  # (a TypeError of the dataclass's)
        raise GmvhError(None, f"unknown training setting(s): {', '.join(odd)}")
    values = {k: _plain(v) for k, v in values.items()}  # (a script's np.int64 seed)
    defaults = TrainConfig()
    for key, value in values.items():  # (a string for epochs was a TypeError in validate)
        _check_value(key, value, getattr(defaults, key), None)
    if isinstance(values.get("unseen"), list):  # (--unseen X twice was recorded twice, and the
        values["unseen"] = list(dict.fromkeys(values["unseen"]))  # run's resume with X refused)
    cfg = TrainConfig(**values)
    cfg.validate()
    return cfg
