"""Screen rectangle -> ROI pixels, for the camera RoiScene aims at frame 0."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from workbench.roi_scene import SCALE, dragged_roi, rect_to_roi, screen_to_pixel


@dataclass
class Camera:
    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # OpenCV's: looks +z, -y up
    fov: float = math.radians(60)
    aspect: float = 2.0


def _look_at_wxyz(position: Any, look_at: Any, up: Any) -> np.ndarray:
    """The camera rotation (OpenCV frame: x right, y down, z forward) of a look-at camera, as
    the viser client builds it from position, look_at and up."""
    forward = np.asarray(look_at, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    down = -np.asarray(up, float)
    down -= forward * (down @ forward)
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    r = np.stack([right, down, forward], axis=1)
    w = math.sqrt(max(1.0 + np.trace(r), 1e-12)) / 2
    return np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                     (r[1, 0] - r[0, 1]) / (4 * w)])  # fmt: skip


def test_a_narrow_canvas_sees_the_whole_frame() -> None:
    """A 960 px window's canvas (about 0.95:1) cropped frame 0's left and right columns."""
    from types import SimpleNamespace

    from workbench.roi_scene import RoiScene

    scene = RoiScene.__new__(RoiScene)
    scene.size = (640, 480)
    for aspect in (0.6, 0.95, 4 / 3, 2.0):
        cam = SimpleNamespace(fov=0.0, position=(0.0, 0.0, 0.0), look_at=(0, 0, 0),
                              up=(0, 0, 0), aspect=aspect)  # fmt: skip
        scene._aim(cam)
        dist = -cam.position[2]
        half_w = dist * math.tan(cam.fov / 2) * aspect  # what the canvas shows either side
        half_h = dist * math.tan(cam.fov / 2)
        assert half_w >= 320 * SCALE and half_h >= 240 * SCALE


def test_the_aimed_camera_sees_the_image_upright() -> None:
    """RoiScene's camera: the screen's top is the image's top and its left the image's left,
    with frame 0 drawn as viser draws an image (turned by pi about x: top row at -y)."""
    from types import SimpleNamespace

    from workbench.roi_scene import RoiScene

    scene = RoiScene.__new__(RoiScene)
    scene.size = (640, 480)
    cam = SimpleNamespace(fov=0.0, position=(0.0, 0.0, 0.0), look_at=(0, 0, 0), up=(0, 0, 0))
    scene._aim(cam)
    wxyz = _look_at_wxyz(cam.position, cam.look_at, cam.up)
    aimed = Camera(cam.position, tuple(wxyz), cam.fov, 4 / 3)  # type: ignore[arg-type]
    x, y = screen_to_pixel(aimed, 0.5, 0.5, 640, 480)
    assert (x, y) == pytest.approx((320, 240))
    x, y = screen_to_pixel(aimed, 0.3, 0.2, 640, 480)  # upper left on the screen
    assert x < 320 and y < 240
    # the drawn ROI lies where viser draws those pixels (row 0 at -y, column 0 at -x), on the
    # camera's side of the image
    drawn: list[Any] = []
    scene.server = SimpleNamespace(scene=SimpleNamespace(
        add_line_segments=lambda name, segs, **kw: drawn.append(segs)))  # fmt: skip
    scene.roi_handle = None
    scene.show_roi([0, 0, 64, 48])
    corners = drawn[0][:, 0]
    assert corners[0] == pytest.approx((-320 * SCALE, -240 * SCALE, -0.001))
    assert corners[2] == pytest.approx(((64 - 320) * SCALE, (48 - 240) * SCALE, -0.001))
    assert corners[0][2] * cam.position[2] > 0


def test_viser_still_turns_its_images_by_pi_about_x() -> None:
    """What the frame's orientation rests on, in the installed viser's own client source."""
    import viser

    src = Path(viser.__file__).parent / "client" / "src" / "ThreeAssets.tsx"
    text = src.read_text(encoding="utf-8")
    image = text[text.index("export const ViserImage") :]
    assert "rotation={new THREE.Euler(Math.PI, 0.0, 0.0)}" in image[:3000]


def test_centre_and_corners() -> None:
    w, h = 640, 480
    d = 5.0
    cam = Camera((0.0, 0.0, -d))
    assert screen_to_pixel(cam, 0.5, 0.5, w, h) == pytest.approx((320, 240))
    half_h = d * math.tan(cam.fov / 2) / SCALE  # pixels from the centre to the screen edge
    x, y = screen_to_pixel(cam, 0.5, 0.0, w, h)  # top of the screen = top of the image
    assert (x, y) == pytest.approx((320, 240 - half_h))
    x, y = screen_to_pixel(cam, 1.0, 0.5, w, h)
    assert (x, y) == pytest.approx((320 + cam.aspect * half_h, 240))


def test_rect_is_clipped_to_the_frame() -> None:
    cam = Camera((0.0, 0.0, -5.0))
    assert rect_to_roi(cam, (0.0, 0.0), (1.0, 1.0), 640, 480) == [0, 0, 640, 480]
    x, y, w, h = rect_to_roi(cam, (0.45, 0.45), (0.55, 0.6), 640, 480)
    assert x < 320 < x + w and y < 240 < y + h and h > w / 2
    assert dragged_roi(cam, (0.0, 0.0), (1.0, 1.0), 640, 480)[1] is True  # (said: clipped)
    assert dragged_roi(cam, (0.45, 0.45), (0.55, 0.6), 640, 480)[1] is False
