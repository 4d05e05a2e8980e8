"""What every tracking backend returns, and helpers they share."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Progress = Callable[[float], None]


@dataclass
class BackendOutput:
    """Raw tracks of a plan. T steps, R rows, N points per row."""

    points: np.ndarray  # float32 [2, T, R, N] x, y pixels; NaN where not alive
    visible: np.ndarray  # bool [T, R, N]
    fb_error: np.ndarray  # float32 [T, R, N] forward-backward error px; NaN where not alive
    app_error: np.ndarray  # float32 [T, R, N] appearance error 0..1; NaN where not alive

    @classmethod
    def empty(cls, t: int, r: int, n: int) -> BackendOutput:
        return cls(
            points=np.full((2, t, r, n), np.nan, dtype=np.float32),
            visible=np.zeros((t, r, n), dtype=bool),
            fb_error=np.full((t, r, n), np.nan, dtype=np.float32),
            app_error=np.full((t, r, n), np.nan, dtype=np.float32),
        )


def inside_image(xy: np.ndarray, width: int, height: int, border: float) -> np.ndarray:
    """[K] bool: points [K, 2] at least `border` px inside the image."""
    x, y = xy[..., 0], xy[..., 1]
    return (x >= border) & (y >= border) & (x <= width - 1 - border) & (y <= height - 1 - border)
