"""The encoder-decoder (tracked points -> force) and the paper's baselines (IF, VF, classifier).

Encoder (paper: Conv3d 2->32, Conv3d 32->32, FC -> l). Kernel sizes and strides are not
published; we chose them for CPU speed. Tracked points [3, T=155, R=49, N=12] (x, y, mask):
  conv1 kernel (5, 3, 3), stride (4, 2, 2) -> 32 x 39 x 25 x 6 (the force has 405 samples for 155
        steps, so a stride of 4 over time keeps ~10 force samples per output step; the grid
        is halved in both directions as neighbouring points move together)
  conv2 kernel (3, 3, 3), stride (2, 2, 2) -> 32 x 20 x 13 x 3
  FC 24,960 -> l.
This is ~47 M multiply-adds per clip forward: an epoch of 800 clips takes seconds on 2 cores.
VF frames [1, F=32, 48, 64]: conv1 (3, 5, 5) stride (2, 4, 4), conv2 (3, 3, 3) stride 2.
IF frame [1, 1, 48, 64]: the same as 2-D convolutions (time kernel 1).
Decoder (paper: FC -> 32 channels, four ConvTranspose1d -> 405): FC l -> 32 x 25, then
ConvTranspose1d kernel 4 stride 2 (x2 length) three times (25 -> 200) and kernel 8 stride 2
(200 -> 406, cropped to 405). Every kernel is a multiple of its stride, so each output sample
gets the same number of contributions (no checkerboard ripple, which a kernel of 7 showed).
Motion path (`motion_path` C > 0, not the paper's): each step's displacement of every point
alive at both ends (x VEL_SCALE) and that mask; `motion_design` "rows": per grid row, the mean
step (x, y), mean absolute step (x, y) and alive share (5 x 49 series); "grid": Conv3d kernel
(1, 3, 3) stride (1, 2, 2) to C channels, averaged over the grid's columns (C x 25 series);
then two Conv1d over time (kernel 5: +-4 steps, C channels) -> one value per step,
interpolated to the force samples and added to the decoder's curve.
It sees only the motion around each moment, so the latent still carries the whole curve.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.data import VEL_SCALE

Kernel = tuple[int, int, int]
# model -> (conv1 kernel, conv1 stride, conv2 kernel, conv2 stride)
KERNELS: dict[str, tuple[Kernel, Kernel, Kernel, Kernel]] = {
    "points": ((5, 3, 3), (4, 2, 2), (3, 3, 3), (2, 2, 2)),
    "vf": ((3, 5, 5), (2, 4, 4), (3, 3, 3), (2, 2, 2)),
    "classifier": ((3, 5, 5), (2, 4, 4), (3, 3, 3), (2, 2, 2)),
    "if": ((1, 5, 5), (1, 4, 4), (1, 3, 3), (1, 2, 2)),
}


def input_shape(cfg: TrainConfig) -> tuple[int, int, int, int]:
    """The per-clip input of `cfg.model`: C, D, H, W."""
    if cfg.model == "points":
        c, t, r, n = cfg.input_shape
        return (c, t, r, n)
    depth = 1 if cfg.model == "if" else cfg.frames
    return (1, depth, cfg.image_height, cfg.image_width)


def _half(k: Kernel) -> Kernel:
    return (k[0] // 2, k[1] // 2, k[2] // 2)


class Encoder(nn.Module):
    """Two strided Conv3d + FC: [B, C, D, H, W] -> latent [B, out]."""

    def __init__(self, in_shape: tuple[int, int, int, int], kind: str, ch: int, out: int) -> None:
        super().__init__()
        k1, s1, k2, s2 = KERNELS[kind]
        self.convs = nn.Sequential(
            nn.Conv3d(in_shape[0], ch, k1, s1, padding=_half(k1)),
            nn.ReLU(),
            nn.Conv3d(ch, ch, k2, s2, padding=_half(k2)),
            nn.ReLU(),
        )
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, *in_shape)).numel()
        self.fc = nn.Linear(flat, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(x).flatten(1))  # B out


class Decoder(nn.Module):
    """FC -> [ch, L0], four ConvTranspose1d -> force [B, n]."""

    def __init__(self, latent: int, ch: int, n: int) -> None:
        super().__init__()
        self.n, self.ch = n, ch
        self.l0 = max(1, math.ceil((n - 6) / 16))  # 16 * l0 + 6 >= n
        self.fc = nn.Linear(latent, ch * self.l0)
        half = max(ch // 2, 1)
        self.deconvs = nn.Sequential(
            nn.ReLU(),
            nn.ConvTranspose1d(ch, ch, 4, 2, 1),
            nn.ReLU(),
            nn.ConvTranspose1d(ch, ch, 4, 2, 1),
            nn.ReLU(),
            nn.ConvTranspose1d(ch, half, 4, 2, 1),
            nn.ReLU(),
            nn.ConvTranspose1d(half, 1, 8, 2, 0),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).view(-1, self.ch, self.l0)  # B ch L0
        return self.deconvs(h)[:, 0, : self.n]  # B n


class MotionPath(nn.Module):
    """Tracked points [B, C, T, R, N] (x, y first, the mask last) -> a force term [B, n] from
    the motion around each step (`design` "grid": a learned 3 x 3 convolution over the grid
    first; "rows": each row's mean step, mean absolute step and alive share)."""

    def __init__(self, in_shape: tuple[int, int, int, int], ch: int, n: int, design: str) -> None:
        super().__init__()
        self.n = n
        self.grid: nn.Module | None = None
        rows, per_row = in_shape[2], 5
        if design == "grid":
            self.grid = nn.Sequential(nn.Conv3d(3, ch, (1, 3, 3), (1, 2, 2), (0, 1, 1)), nn.ReLU())
            with torch.no_grad():
                rows = self.grid(torch.zeros(1, 3, 2, in_shape[2], in_shape[3])).shape[3]
            per_row = ch
        self.time = nn.Sequential(
            nn.Conv1d(per_row * rows, ch, 5, 1, 2), nn.ReLU(), nn.Conv1d(ch, 1, 5, 1, 2)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        alive = x[:, -1:]
        both = alive[:, :, 1:] * alive[:, :, :-1]  # B 1 T-1 R N
        # (in place where it can be, VEL_SCALE after the rows' sums: fewer clip-sized
        # temporaries, about 0.035 ms of the path's 0.5 at batch 1, docs/experiments/
        # path_inplace_ab.py)
        step = torch.diff(x[:, :2], dim=2).mul_(both)  # B 2 T-1 R N
        if self.grid is not None:
            h = self.grid(torch.cat([step.mul_(VEL_SCALE), both], 1)).mean(-1)  # B ch T-1 R'
        else:  # (lost points' steps are zeros: a row's means count them as still)
            k = VEL_SCALE / x.shape[-1]
            mean, size = step.sum(-1).mul_(k), step.abs_().sum(-1).mul_(k)
            h = torch.cat([mean, size, both.mean(-1)], 1)  # B 5 T-1 R
        h = self.time(h.transpose(2, 3).flatten(1, 2))  # B 1 T-1
        return nn.functional.interpolate(h, self.n, mode="linear", align_corners=True)[:, 0]


class ForceModel(nn.Module):
    """Input -> latent -> force curve (points, if, vf), plus the motion path where asked."""

    def __init__(self, cfg: TrainConfig) -> None:
        super().__init__()
        self.encoder = Encoder(input_shape(cfg), cfg.model, cfg.channels, cfg.latent_dim)
        self.decoder = Decoder(cfg.latent_dim, cfg.channels, cfg.force_samples)
        self.motion: nn.Module | None = None
        if cfg.motion_path:
            self.motion = MotionPath(
                input_shape(cfg), cfg.motion_path, cfg.force_samples, cfg.motion_design
            )

    def encode(self, x: torch.Tensor, force: torch.Tensor | None = None) -> torch.Tensor:
        return self.encoder(x)  # B l

    def forward(self, x: torch.Tensor, force: torch.Tensor | None = None) -> torch.Tensor:
        y = self.decoder(self.encoder(x))  # B S
        return y if self.motion is None else y + self.motion(x)


class Classifier(nn.Module):
    """Video + force -> material class; its hidden layer (size l, tanh) is the latent."""

    def __init__(self, cfg: TrainConfig) -> None:
        super().__init__()
        feat = 64
        self.video = Encoder(input_shape(cfg), "classifier", cfg.channels, feat)
        self.force = nn.Sequential(
            nn.Conv1d(1, 16, 8, 4, 2),
            nn.ReLU(),
            nn.Conv1d(16, 16, 8, 4, 2),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.force(torch.zeros(1, 1, cfg.force_samples)).shape[1]
        self.force_fc = nn.Linear(flat, feat)
        # (without the norms the force features, much smaller than the video's, went unused:
        # holding the force flat left the test accuracy as it was)
        self.video_ln: nn.Module = nn.LayerNorm(feat) if cfg.branch_norm else nn.Identity()
        self.force_ln: nn.Module = nn.LayerNorm(feat) if cfg.branch_norm else nn.Identity()
        self.hidden = nn.Linear(2 * feat, cfg.latent_dim)
        self.head = nn.Linear(cfg.latent_dim, max(cfg.n_classes, 1))

    def encode(self, x: torch.Tensor, force: torch.Tensor | None = None) -> torch.Tensor:
        if force is None:
            raise ValueError("the classifier needs the (normalized) force as well as the video")
        v = torch.relu(self.video_ln(self.video(x)))
        f = torch.relu(self.force_ln(self.force_fc(self.force(force[:, None, :]))))
        return torch.tanh(self.hidden(torch.cat([v, f], dim=1)))  # B l

    def forward(self, x: torch.Tensor, force: torch.Tensor | None = None) -> torch.Tensor:
        return self.head(self.encode(x, force))  # B classes


def build_model(cfg: TrainConfig) -> nn.Module:
    """The network of `cfg.model`, freshly initialized from `cfg.seed` (untrained)."""
    cfg.validate()
    torch.manual_seed(cfg.seed)
    if cfg.model == "classifier":
        return Classifier(cfg)
    return ForceModel(cfg)
