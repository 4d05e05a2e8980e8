"""Force normalization to [-1, 1]: per clip, or with the training set's min and max."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError


@dataclass
class ForceNorm:
    """How raw forces (N) map to the model's units; stored in every checkpoint."""

    mode: str  # "clip" (each curve's own min/max) or "dataset" (lo/hi below)
    lo: float = 0.0  # dataset mode: training-set minimum (N)
    hi: float = 1.0  # dataset mode: training-set maximum (N)

    @classmethod
    def fit(cls, mode: str, train_force: np.ndarray) -> ForceNorm:
        """Fit on the training forces [B, S] (raw newtons)."""
        if mode == "clip":
            return cls(mode="clip")
        lo, hi = float(train_force.min()), float(train_force.max())
        if not hi > lo:
            raise GmvhError(None, f"training forces are constant ({lo:g} N): cannot normalize")
        return cls(mode="dataset", lo=lo, hi=hi)

    def normalize(self, force: np.ndarray) -> np.ndarray:
        """Raw newtons [B, S] (or [S]) -> normalized units, float32."""
        f = np.asarray(force, dtype=np.float64)
        if self.mode == "clip":
            lo = f.min(axis=-1, keepdims=True)
            span = f.max(axis=-1, keepdims=True) - lo
            out = np.where(span > 0, 2.0 * (f - lo) / np.where(span > 0, span, 1.0) - 1.0, 0.0)
        else:
            out = 2.0 * (f - self.lo) / (self.hi - self.lo) - 1.0
        return out.astype(np.float32)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: Any, where: Path | str | None = None) -> ForceNorm:
        """The stored scale; a GmvhError naming `where` for one that is not (a dataset scale
        must span a range: hi > lo)."""
        try:
            norm = cls(mode=str(d["mode"]), lo=float(d["lo"]), hi=float(d["hi"]))
        except (KeyError, TypeError, ValueError):
            raise GmvhError(where, f"force scale must be {{mode, lo, hi}}, got {d!r}") from None
        if norm.mode not in ("clip", "dataset") or (
            norm.mode == "dataset"
            and not (math.isfinite(norm.lo) and math.isfinite(norm.hi) and norm.hi > norm.lo)
        ):
            raise GmvhError(where, f"force scale {d!r} is not one gmvh fits")
        return norm
