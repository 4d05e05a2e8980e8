"""Helpers for the ingest tests: small real videos and drag force curves."""

from __future__ import annotations

import struct
from pathlib import Path

import av
import numpy as np


def frames(n: int, h: int, w: int) -> list[np.ndarray]:
    """Textured frames with a moving bright bar, so each frame differs."""
    rng = np.random.default_rng(0)
    base = (rng.random((h, w, 3)) * 200).astype(np.uint8)
    out = []
    for i in range(n):
        img = base.copy()
        img[:, (3 * i) % w, :] = 255
        out.append(img)
    return out


def write_avi(path: Path, n: int, h: int, w: int, fps: int = 25) -> Path:
    """A non-H.264 video: MPEG-4 part 2 in AVI."""
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for img in frames(n, h, w):
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def drag_force(t: np.ndarray, ramp_end: float, stop: float, level: float = 4.0) -> np.ndarray:
    """A drag: linear ramp from 0 to `level` until `ramp_end`, plateau, drop to 0 at `stop`."""
    rise = np.clip(t / ramp_end, 0.0, 1.0) * level
    fall = np.clip((stop + 0.1 - t) / 0.1, 0.0, 1.0)
    return rise * fall


def write_columns(path: Path, t: np.ndarray, fx: np.ndarray, fy: np.ndarray, head: str) -> Path:
    lines = [head] + [f"{a:.6f},{b:.6f},{c:.6f}" for a, b, c in zip(t, fx, fy, strict=True)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def tag_rotate_clockwise(src: Path, dest: Path) -> Path:
    """Copy an MP4 with its track matrix set to "display turned 90 degrees clockwise"

    (the tag a phone writes for a portrait video; FFmpeg reports rotation -90).
    """
    return tag_matrix(src, dest, (0, 65536, -65536, 0))


def tag_matrix(src: Path, dest: Path, abcd: tuple[int, int, int, int]) -> Path:
    """Copy an MP4 with its track matrix's 2 x 2 part set to abcd (16.16 fixed point): (0, 1,
    -1, 0) turns the display 90 degrees clockwise, (-1, 0, 0, 1) mirrors it."""
    data = bytearray(src.read_bytes())
    i = data.find(b"tkhd")
    assert i > 0 and data[i + 4] == 0, "expects a version-0 tkhd box"
    off = i + 4 + 4 + 12 + 4 + 4 + 8 + 8  # type, version/flags, times, track id, ..., volume
    a, b, c, d = abcd
    struct.pack_into(">9i", data, off, a, b, 0, c, d, 0, 0, 0, 1 << 30)
    dest.write_bytes(bytes(data))
    return dest
