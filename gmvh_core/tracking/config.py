"""The tracking configuration, its cache key and named presets."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from gmvh_core.errors import GmvhError
from gmvh_core.fields import of_kind
from gmvh_core.recording import EDGES

BACKEND_NAMES = ("lk", "cotracker", "truth")
SPACINGS = ("drift", "roi")


@dataclass(frozen=True)
class TrackConfig:
    """How one clip is tracked. Defaults give the paper's 2 x 155 x 49 x 12."""

    backend: str = "lk"  # "lk" (OpenCV pyramidal LK), "cotracker" (user's install) or "truth"
    grid_rows: int = 11  # m: rows of the initial ROI grid (lines parallel to the entry edge)
    grid_cols: int = 12  # n: points per row
    extra_rows: int = 38  # dm: rows added at the entry edge during tracking
    reseed_every: int = 4  # k: steps between two added rows
    steps: int = 155  # T_p: tracked time steps from the start of the constant-velocity phase
    frame_stride: int = 1  # video frames per time step; 0 = largest stride fitting the phase
    entry_edge: str | None = None  # edge where new grains enter; None = the clip's meta
    row_spacing: str = "roi"  # "roi": ROI depth / m (paper); "drift": k x measured inflow per step
    min_cell_px: float = 4.0  # smallest grid spacing (px) an ROI must allow (else bad input)
    fb_threshold_px: float = 1.0  # forward-backward error above which a point is lost
    win_size: int = 9  # LK window side (px, odd): small, so it stays on one grain
    levels: int = 2  # LK pyramid levels above the base image
    lk_iters: int = 30  # LK iterations per level
    refine_iters: int = 1  # Gauss-Newton steps a step re-aligning to the seeding patch; 0 = off
    refine_coarse: float = 2.0  # sample spacing (px) of the coarse re-alignment window; 0: none
    refine_max_px: float = 2.0  # largest move (px) from the LK position a re-alignment may make
    border_px: float = 2.0  # a point closer than this to the image border has left the view
    cotracker_checkpoint: str | None = None  # path of the user's CoTracker checkpoint
    cotracker_device: str = "cpu"  # torch device for CoTracker
    cotracker_weights: str | None = None  # SHA-1 of the checkpoint file (cotracker.pin_checkpoint)

    def validate(self) -> None:
        for f in fields(self):  # (a script's "24" for steps, 4.0 for rows: TypeErrors deep in)
            if not of_kind(getattr(self, f.name), str(f.type)):
                kind = "a finite number" if f.type == "float" else f"of type {f.type}"
                raise GmvhError(None, f"tracking option {f.name} must be {kind}, not "
                                f"{getattr(self, f.name)!r}")  # fmt: skip
        if self.backend not in BACKEND_NAMES:
            raise GmvhError(
                None, f"unknown backend {self.backend!r} (choose from {', '.join(BACKEND_NAMES)})"
            )
        if self.row_spacing not in SPACINGS:
            raise GmvhError(
                None, f"row_spacing must be one of {SPACINGS}, not {self.row_spacing!r}"
            )
        low = [f"{name} {v}" for name, v in (("grid rows (--grid R,N)", self.grid_rows),
               ("grid columns (--grid R,N)", self.grid_cols), ("steps", self.steps),
               ("reseed_every", self.reseed_every)) if v < 1]  # fmt: skip
        if low:
            raise GmvhError(None, f"{', '.join(low)}: must be at least 1")
        if self.extra_rows < 0 or self.frame_stride < 0:
            raise GmvhError(None, "extra_rows and frame_stride must not be negative")
        if self.extra_rows * self.reseed_every >= self.steps:
            raise GmvhError(
                None,
                f"{self.extra_rows} extra rows every {self.reseed_every} steps do not fit "
                f"in {self.steps} steps",
            )
        if self.refine_iters < 0 or self.refine_coarse < 0 or self.refine_max_px <= 0:
            raise GmvhError(
                None, "refine_iters and refine_coarse must not be negative, refine_max_px positive"
            )
        if self.win_size < 3 or self.win_size % 2 == 0:
            raise GmvhError(None, f"win_size must be odd and at least 3, not {self.win_size}")
        self._check_ranges()

    def _check_ranges(self) -> None:
        """The LK and grid numbers that OpenCV refused with an assertion, or took and lost
        every point with (a negative forward-backward threshold), or took as no check at all."""
        bad = [f"{name} {value:g} (must be {want})" for name, value, ok, want in (
            ("levels", self.levels, self.levels >= 0, "0 or more"),
            ("lk_iters", self.lk_iters, self.lk_iters >= 1, "at least 1"),
            ("fb_threshold_px", self.fb_threshold_px, self.fb_threshold_px > 0, "positive"),
            ("min_cell_px", self.min_cell_px, self.min_cell_px > 0, "positive"),
            ("border_px", self.border_px, self.border_px >= 0, "0 or more"),
        ) if not ok]  # fmt: skip
        if bad:
            raise GmvhError(None, f"tracking option {', '.join(bad)}")
        if self.entry_edge is not None and self.entry_edge not in EDGES:
            raise GmvhError(None, f"entry_edge must be one of {', '.join(EDGES)} (or None: the "
                            f"clip's own), not {self.entry_edge!r}")  # fmt: skip

    @property
    def n_rows(self) -> int:
        """R = m + dm."""
        return self.grid_rows + self.extra_rows

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def key(self) -> str:
        """Stable hash of everything that changes the result (the cache key)."""
        d = self.to_json()
        if d["cotracker_weights"] is None:  # (a field added later: the cache keys made before)
            del d["cotracker_weights"]
        text = json.dumps(d, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def with_(self, **changes: Any) -> TrackConfig:
        """A copy with some fields changed (None values are ignored)."""
        known = {f.name for f in fields(self)}
        bad = sorted(set(changes) - known)
        if bad:
            raise GmvhError(None, f"unknown tracking option(s): {', '.join(bad)}")
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrackConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def checked(config: Any) -> TrackConfig:
    """`config` validated, or a GmvhError where it is no TrackConfig (a preset's name)."""
    if not isinstance(config, TrackConfig):
        raise GmvhError(None, "config must be a TrackConfig (tracking.PRESETS[name], or a "
                        f"run's: docs/PYTHON.md), not {type(config).__name__}")  # fmt: skip
    config.validate()
    return config


PRESETS: dict[str, TrackConfig] = {
    # a few rows over a short phase: for tests and the tiny demo
    "tiny": TrackConfig(grid_rows=4, grid_cols=5, extra_rows=6, reseed_every=3, steps=24),
    # the paper's shape: 2 x 155 x 49 x 12 from a 300-frame clip
    "default": TrackConfig(),
}


def preset(name: str) -> TrackConfig:
    if name not in PRESETS:
        names = ", ".join(PRESETS)
        raise GmvhError(None, f"unknown tracking preset {name!r} (choose from {names})")
    return PRESETS[name]
