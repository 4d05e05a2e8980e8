"""Drift correction for the lk backend: re-align every live point against its seeding patch.

Chained frame-to-frame LK drifts (its small errors add up with a track's age), and on small
round grains its translation-only window follows the grain's outline more than its rotation,
while the truth is the material point, which turns with the grain. So after each LK step every
live point is re-aligned against the patch it had when its row was seeded: a Euclidean warp
(shift + rotation about the point) with a gain and a bias (the lamp brightness drifts), fitted
by inverse-compositional Gauss-Newton with Gaussian window weights and Huber weights on the
residual (pixels of a neighbouring grain that moved differently count less). The warp's angle
is kept from step to step, so the patch turns with the grain.

Two windows of 7 x 7 samples are fitted: a fine one (samples 1 px apart) for small grains and a
coarse one (samples `refine_coarse` px apart) for large ones; per point and step the fit with
the lower residual, relative to its template's contrast, wins. A fit that moves the point more
than `refine_max_px` from the LK position is refused (the LK position stays). Which points are
lost is still decided by LK's forward-backward check alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gmvh_core.tracking.config import TrackConfig

N_PARAMS = 5  # shift x, shift y, rotation, bias, gain
RIDGE = 1e-3  # added to the Gauss-Newton matrix diagonal (flat patches)
HALF, SIGMA = 3, 1.5  # 7 x 7 samples per window; weights fall to 1/e at ~2 samples from the point
HUBER = 5.0  # gray levels of residual above which a sample's weight falls as 1 / residual


@dataclass(frozen=True)
class Windows:
    """S square windows of P samples around a point, one per sample spacing."""

    dx: np.ndarray  # float32 [S, 1, P] x offsets, px
    dy: np.ndarray  # float32 [S, 1, P] y offsets, px
    weight: np.ndarray  # float32 [S, 1, P] Gaussian weights (sum 1 per window)

    @classmethod
    def square(cls, spacings: list[float], half: int = HALF, sigma: float = SIGMA) -> Windows:
        """(2 half + 1)^2 samples `spacing` px apart per window, weights of sigma samples."""
        yy, xx = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float32)
        w = np.exp(-(xx**2 + yy**2) / (2 * sigma**2)).ravel()
        sp = np.asarray(spacings, np.float32)[:, None, None]
        weight = np.broadcast_to(w / w.sum(), (len(spacings), 1, w.size))
        return cls(xx.ravel() * sp, yy.ravel() * sp, weight.astype(np.float32))

    @property
    def reach(self) -> float:
        return float(np.abs(self.dx).max())


@dataclass
class Templates:
    """Seeding patches of all R x N points at S windows (P samples)."""

    value: np.ndarray  # float32 [S, R, N, P] gray levels at seeding
    sd: (
        np.ndarray
    )  # float32 [S, R, N, 5, P] steepest-descent images (shift x, y, rotation, bias, gain)
    contrast: np.ndarray  # float32 [S, R, N] weighted std of the patch (at least 1 gray level)
    angle: np.ndarray  # float32 [S, R, N] current rotation of the warp, rad

    @classmethod
    def empty(cls, s: int, r: int, n: int, p: int) -> Templates:
        return cls(
            value=np.zeros((s, r, n, p), np.float32),
            sd=np.zeros((s, r, n, N_PARAMS, p), np.float32),
            contrast=np.ones((s, r, n), np.float32),
            angle=np.zeros((s, r, n), np.float32),
        )


def sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at x, y [..., P] (same shape out)."""
    p = x.shape[-1]
    out = cv2.remap(
        img,
        np.ascontiguousarray(x.reshape(-1, p), np.float32),
        np.ascontiguousarray(y.reshape(-1, p), np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return np.asarray(out).reshape(x.shape)


def crop(img: np.ndarray, xy: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """The part of img holding everything within `reach` px of points xy [K, 2] (plus a
    gradient border), and its top-left corner (x, y)."""
    h, w = img.shape[:2]
    x0 = int(np.clip(np.floor(xy[:, 0].min() - reach) - 2, 0, w - 1))
    y0 = int(np.clip(np.floor(xy[:, 1].min() - reach) - 2, 0, h - 1))
    x1 = int(np.clip(np.ceil(xy[:, 0].max() + reach) + 3, x0 + 1, w))
    y1 = int(np.clip(np.ceil(xy[:, 1].max() + reach) + 3, y0 + 1, h))
    return img[y0:y1, x0:x1].astype(np.float32), np.array([x0, y0], np.float32)


def seed(tpl: Templates, win: Windows, frame: np.ndarray, mask: np.ndarray, xy: np.ndarray) -> None:
    """Store the patches in gray frame [H, W] of the points `mask` [R, N] at xy [K, 2]."""
    img, corner = crop(frame, xy, win.reach)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    x = (xy[:, 0] - corner[0])[None, :, None] + win.dx  # S K P
    y = (xy[:, 1] - corner[1])[None, :, None] + win.dy
    v, ix, iy = sample(img, x, y), sample(gx, x, y), sample(gy, x, y)
    rot = win.dx * iy - win.dy * ix  # d/d(angle) of a rotation about the point
    tpl.value[:, mask] = v
    tpl.sd[:, mask] = np.stack([ix, iy, rot, np.ones_like(v), v], axis=2)
    mean = (v * win.weight).sum(axis=-1, keepdims=True)
    tpl.contrast[:, mask] = np.maximum(np.sqrt((win.weight * (v - mean) ** 2).sum(axis=-1)), 1.0)
    tpl.angle[:, mask] = 0.0


def align(
    win: Windows,
    img: np.ndarray,
    value: np.ndarray,
    sd: np.ndarray,
    xy: np.ndarray,
    angle: np.ndarray,
    iters: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton fit in float32 img of S x K patches (value [S, K, P], sd [S, K, 5, P]) from
    xy [K, 2] and angle [S, K]: the fitted xy [S, K, 2], angle [S, K], weighted RMS residual
    [S, K] (at the last start)."""
    x0 = np.broadcast_to(xy[:, 0].astype(np.float32), angle.shape)
    y0 = np.broadcast_to(xy[:, 1].astype(np.float32), angle.shape)
    ridge = RIDGE * np.eye(N_PARAMS, dtype=np.float32)
    resid = np.zeros_like(value)
    for _ in range(iters):
        c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
        x = c * win.dx - s * win.dy + x0[..., None]
        y = s * win.dx + c * win.dy + y0[..., None]
        resid = sample(img, x, y) - value  # S K P
        w = win.weight / np.maximum(1.0, np.abs(resid) * (1 / HUBER))
        sdw = sd * w[..., None, :]
        h = sdw @ np.swapaxes(sd, -1, -2) + ridge  # S K 5 5
        d = np.linalg.solve(h, sdw @ resid[..., None])[..., 0]  # S K 5
        angle = angle - d[..., 2]  # compose the warp with the inverse of the increment
        c2, s2 = np.cos(angle), np.sin(angle)
        x0 = x0 - (c2 * d[..., 0] - s2 * d[..., 1])
        y0 = y0 - (s2 * d[..., 0] + c2 * d[..., 1])
    rms = np.sqrt((win.weight * resid**2).sum(axis=-1))
    return np.stack([x0, y0], axis=-1), angle, rms


class Refiner:
    """The seeding patches of a plan's R x N points, and their re-alignment step by step."""

    def __init__(self, config: TrackConfig, r: int, n: int) -> None:
        spacings = [1.0] + ([config.refine_coarse] if config.refine_coarse > 0 else [])
        self.win = Windows.square(spacings)
        self.tpl = Templates.empty(len(spacings), r, n, self.win.dx.shape[-1])
        self.iters, self.max_px = config.refine_iters, config.refine_max_px

    def seed(self, frame: np.ndarray, mask: np.ndarray, xy: np.ndarray) -> None:
        """Remember the patches in gray frame [H, W] of the points `mask` [R, N] at xy [K, 2]."""
        seed(self.tpl, self.win, frame, mask, xy)

    def refine(self, frame: np.ndarray, idx: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Re-aligned positions [K, 2] in gray frame [H, W] of the points idx [K, 2] (row, col)
        that LK put at xy [K, 2]."""
        r, n, tpl = idx[:, 0], idx[:, 1], self.tpl
        img, corner = crop(frame, xy, self.win.reach + self.max_px + 2)
        q, ang, rms = align(
            self.win, img, tpl.value[:, r, n], tpl.sd[:, r, n], xy - corner, tpl.angle[:, r, n],
            self.iters,
        )  # fmt: skip
        q += corner
        good = np.isfinite(q).all(axis=-1) & (np.linalg.norm(q - xy, axis=-1) <= self.max_px)
        tpl.angle[:, r, n] = np.where(good, ang, tpl.angle[:, r, n])
        best = np.argmin(np.where(good, rms / tpl.contrast[:, r, n], np.inf), axis=0)  # K
        k = np.arange(len(xy))
        return np.where(good[best, k][:, None], q[best, k], xy).astype(np.float32)
