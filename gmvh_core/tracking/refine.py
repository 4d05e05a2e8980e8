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

The fit is compiled (Numba, `_fit`), point by point, with exact bilinear sampling (the edge
pixels replicated) and float64 sums; `tests/tracking/test_refine.py` checks it against a plain
numpy step. It replaced batched numpy and OpenCV's remap (whose bilinear weights are rounded to
1/32 px), which cost a millet clip's tracking about 0.4 s of 1.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from gmvh_core.jit import njit
from gmvh_core.tracking.config import TrackConfig

N_PARAMS = 5  # shift x, shift y, rotation, bias, gain
RIDGE = 1e-3  # added to the Gauss-Newton matrix diagonal (flat patches)
HALF, SIGMA = 3, 1.5  # 7 x 7 samples per window; weights fall to 1/e at ~2 samples from the point
HUBER = 5.0  # gray levels of residual above which a sample's weight falls as 1 / residual
# fast-math flags of the compiled fit, without "nnan" and "ninf": it tests for non-finite values
FAST = {"contract", "arcp", "reassoc", "nsz", "afn"}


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


@njit(nogil=True, inline="always", fastmath=FAST)
def _bilinear(img: np.ndarray, x: float, y: float) -> float:
    """img at (x, y), bilinear, the border replicated (pixel centres at integers)."""
    h, w = img.shape
    xf, yf = math.floor(x), math.floor(y)
    fx, fy = x - xf, y - yf
    x0, y0 = min(max(int(xf), 0), w - 1), min(max(int(yf), 0), h - 1)
    x1, y1 = min(max(int(xf) + 1, 0), w - 1), min(max(int(yf) + 1, 0), h - 1)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


@njit(nogil=True)
def _sample_flat(img: np.ndarray, x: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.size):
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            out[i] = _bilinear(img, x[i], y[i])
        else:
            out[i] = math.nan


def sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at x, y [..., P] (same shape out; NaN where x or y
    is not finite)."""
    out = np.empty(x.size, np.float32)
    _sample_flat(
        np.ascontiguousarray(img, np.float32),
        np.ascontiguousarray(x, np.float64).ravel(),
        np.ascontiguousarray(y, np.float64).ravel(),
        out,
    )
    return out.reshape(x.shape)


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


@njit(nogil=True, fastmath=FAST)
def _fit(
    img: np.ndarray,
    value: np.ndarray,
    sd: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    xy: np.ndarray,
    angle: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    weight: np.ndarray,
    iters: int,
    out_xy: np.ndarray,
    out_angle: np.ndarray,
    out_rms: np.ndarray,
) -> None:
    """`align`'s Gauss-Newton fit, point by point, of the templates value [S, R, N, P] and sd
    [S, R, N, 5, P] at (rows[k], cols[k]) from xy [K, 2] and angle [S, R, N] (float64 sums)."""
    n_s, n_p = value.shape[0], dx.shape[-1]
    resid = np.zeros(n_p)
    h = np.zeros((N_PARAMS, N_PARAMS))
    g = np.zeros(N_PARAMS)
    d = np.zeros(N_PARAMS)
    wt = np.zeros(n_p)
    reach = 1.5 * max(np.abs(dx).max(), np.abs(dy).max()) + 1  # > a turned window's
    for s in range(n_s):
        for k in range(rows.shape[0]):
            r, n = rows[k], cols[k]
            x0, y0, a = float(xy[k, 0]), float(xy[k, 1]), float(angle[s, r, n])
            resid[:] = 0.0
            finite = True
            for _ in range(iters):
                if not (math.isfinite(x0) and math.isfinite(y0) and math.isfinite(a)):
                    finite = False
                    break
                c, sn = math.cos(a), math.sin(a)
                inside = reach <= x0 < img.shape[1] - 1 - reach
                inside &= reach <= y0 < img.shape[0] - 1 - reach
                for p in range(n_p):
                    x = c * dx[s, 0, p] - sn * dy[s, 0, p] + x0
                    y = sn * dx[s, 0, p] + c * dy[s, 0, p] + y0
                    if inside:  # no border to replicate
                        xi, yi = int(x), int(y)
                        fx, fy = x - xi, y - yi
                        top = img[yi, xi] * (1 - fx) + img[yi, xi + 1] * fx
                        bot = img[yi + 1, xi] * (1 - fx) + img[yi + 1, xi + 1] * fx
                        e = top * (1 - fy) + bot * fy - value[s, r, n, p]
                    else:
                        e = _bilinear(img, x, y) - value[s, r, n, p]
                    resid[p] = e
                    wt[p] = weight[s, 0, p] / max(1.0, abs(e) / HUBER)
                for i in range(N_PARAMS):  # g = sd W e, h = sd W sd^T (lower triangle)
                    acc = 0.0
                    for p in range(n_p):
                        acc += wt[p] * resid[p] * sd[s, r, n, i, p]
                    g[i] = acc
                    for j in range(i + 1):
                        acc = 0.0
                        for p in range(n_p):
                            acc += wt[p] * sd[s, r, n, i, p] * sd[s, r, n, j, p]
                        h[i, j] = acc
                for i in range(N_PARAMS):  # Cholesky of h + ridge (h is symmetric, PSD)
                    for j in range(i + 1):
                        acc = h[i, j] + (RIDGE if i == j else 0.0)
                        for m in range(j):
                            acc -= h[i, m] * h[j, m]
                        h[i, j] = math.sqrt(max(acc, 1e-30)) if i == j else acc / h[j, j]
                for i in range(N_PARAMS):  # forward, then back substitution
                    acc = g[i]
                    for m in range(i):
                        acc -= h[i, m] * d[m]
                    d[i] = acc / h[i, i]
                for i in range(N_PARAMS - 1, -1, -1):
                    acc = d[i]
                    for m in range(i + 1, N_PARAMS):
                        acc -= h[m, i] * d[m]
                    d[i] = acc / h[i, i]
                a -= d[2]  # compose the warp with the inverse of the increment
                c2, s2 = math.cos(a), math.sin(a)
                x0 -= c2 * d[0] - s2 * d[1]
                y0 -= s2 * d[0] + c2 * d[1]
            if not finite:
                x0 = y0 = a = math.nan
            rms = 0.0
            for p in range(n_p):
                rms += weight[s, 0, p] * resid[p] ** 2
            out_xy[s, k, 0], out_xy[s, k, 1] = x0, y0
            out_angle[s, k] = a
            out_rms[s, k] = math.sqrt(rms) if finite else math.nan


@njit(nogil=True)
def _choose(
    q: np.ndarray,
    ang: np.ndarray,
    rms: np.ndarray,
    xy: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    angle: np.ndarray,
    contrast: np.ndarray,
    max_px: float,
    out: np.ndarray,
) -> None:
    """Per point, the window fit (q [S, K, 2], ang and rms [S, K]) with the lowest residual
    relative to its template's contrast [S, R, N] among those within max_px of the LK position
    xy [K, 2], into out [K, 2] (xy where none is); each good fit's angle is kept in angle."""
    for k in range(xy.shape[0]):
        r, n = rows[k], cols[k]
        best, best_score = -1, math.inf
        for s in range(q.shape[0]):
            ddx, ddy = q[s, k, 0] - xy[k, 0], q[s, k, 1] - xy[k, 1]
            if not (math.isfinite(ddx) and math.isfinite(ddy)) or ddx * ddx + ddy * ddy > max_px**2:
                continue
            angle[s, r, n] = ang[s, k]
            score = rms[s, k] / contrast[s, r, n]
            if score < best_score:
                best, best_score = s, score
        if best < 0:
            out[k, 0], out[k, 1] = xy[k, 0], xy[k, 1]
        else:
            out[k, 0], out[k, 1] = q[best, k, 0], q[best, k, 1]


def _align_at(
    win: Windows,
    img: np.ndarray,
    tpl: Templates,
    rows: np.ndarray,
    cols: np.ndarray,
    xy: np.ndarray,
    iters: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fit of the templates at (rows, cols) [K] from xy [K, 2]: xy [S, K, 2], angle [S, K],
    weighted RMS residual [S, K] (at the last start; NaN where the fit ran off to infinity)."""
    n_s, k = tpl.value.shape[0], len(rows)
    out_xy = np.empty((n_s, k, 2), np.float32)
    out_angle = np.empty((n_s, k), np.float32)
    out_rms = np.empty((n_s, k), np.float32)
    _fit(
        img if img.dtype == np.uint8 else np.ascontiguousarray(img, np.float32), tpl.value, tpl.sd,
        np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(cols, np.int64),
        np.ascontiguousarray(xy, np.float64), tpl.angle, win.dx, win.dy, win.weight, iters,
        out_xy, out_angle, out_rms,
    )  # fmt: skip
    return out_xy, out_angle, out_rms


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
    k = len(xy)
    tpl = Templates(
        value=np.ascontiguousarray(value[:, None], np.float32),
        sd=np.ascontiguousarray(sd[:, None], np.float32),
        contrast=np.ones((value.shape[0], 1, k), np.float32),
        angle=np.ascontiguousarray(angle[:, None], np.float32),
    )
    return _align_at(win, img, tpl, np.zeros(k, np.int64), np.arange(k), xy, iters)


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
        q, ang, rms = _align_at(self.win, frame, tpl, r, n, xy, self.iters)
        out = np.empty((len(xy), 2), np.float32)
        _choose(q, ang, rms, xy.astype(np.float32), r, n, tpl.angle, tpl.contrast, self.max_px, out)
        return out
