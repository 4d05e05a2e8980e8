"""Screen rectangle -> ROI pixels, for a camera looking straight down at frame 0."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from workbench.roi_scene import SCALE, rect_to_roi, screen_to_pixel


@dataclass
class Camera:
    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)  # 180 deg about x: looks -z
    fov: float = math.radians(60)
    aspect: float = 2.0


def test_centre_and_corners() -> None:
    w, h = 640, 480
    d = 5.0
    cam = Camera((0.0, 0.0, d))
    assert screen_to_pixel(cam, 0.5, 0.5, w, h) == pytest.approx((320, 240))
    half_h = d * math.tan(cam.fov / 2) / SCALE  # pixels from the centre to the screen edge
    x, y = screen_to_pixel(cam, 0.5, 0.0, w, h)  # top of the screen = top of the image
    assert (x, y) == pytest.approx((320, 240 - half_h))
    x, y = screen_to_pixel(cam, 1.0, 0.5, w, h)
    assert (x, y) == pytest.approx((320 + cam.aspect * half_h, 240))


def test_rect_is_clipped_to_the_frame() -> None:
    cam = Camera((0.0, 0.0, 5.0))
    assert rect_to_roi(cam, (0.0, 0.0), (1.0, 1.0), 640, 480) == [0, 0, 640, 480]
    x, y, w, h = rect_to_roi(cam, (0.45, 0.45), (0.55, 0.6), 640, 480)
    assert x < 320 < x + w and y < 240 < y + h and h > w / 2
