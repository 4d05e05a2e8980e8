"""The first frame of the clip in the viser scene, for picking the ROI with a dragged rectangle.

Frame 0 lies in the world plane z = 0 (one world unit = `1 / SCALE` pixels) as viser draws an
image: a plane turned by pi about x (its client's `ViserImage`), so the image's top row lies
towards -y and its face towards -z, as an OpenCV camera sees it. The camera looks at it from
-z with -y up (image top up, left on the left). A shift-drag on the canvas is a rect-select;
its two screen corners are turned into rays with the client's camera (viser cameras: OpenCV
frame, +x right, +y down, +z forward; `fov` vertical) and intersected with the image plane.
(Drawn with the top towards +y, as before, the frame showed upside down and a dragged ROI
landed in the mirrored part of it.)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from gmvh_core.recording import Clip
from gmvh_core.video import iter_frames

log = logging.getLogger(__name__)

SCALE = 0.01  # world units per pixel
ROI_COLOR = (255, 220, 0)


def quat_matrix(wxyz: Any) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def screen_to_pixel(
    camera: Any, u: float, v: float, width: int, height: int
) -> tuple[float, float]:
    """A screen point (0..1, OpenCV) -> image pixel (x, y) where its ray meets frame 0's
    plane; (nan, nan) where it does not (a ray along the plane, or one that meets it only
    behind the camera: a view turned away from the frame)."""
    t = math.tan(float(camera.fov) / 2)
    d_cam = np.array([(2 * u - 1) * t * float(camera.aspect), (2 * v - 1) * t, 1.0])
    d = quat_matrix(camera.wxyz) @ d_cam
    p = np.asarray(camera.position, dtype=float)
    if abs(d[2]) < 1e-9:
        return (math.nan, math.nan)
    s = -p[2] / d[2]
    if not s > 0:
        return (math.nan, math.nan)
    wx, wy = p[0] + s * d[0], p[1] + s * d[1]
    return (wx / SCALE + width / 2, wy / SCALE + height / 2)


def rect_to_roi(
    camera: Any, lo: tuple[float, float], hi: tuple[float, float], width: int, height: int
) -> list[int]:
    """Two screen corners -> x, y, w, h in pixels, clipped to the frame."""
    return dragged_roi(camera, lo, hi, width, height)[0]


def dragged_roi(
    camera: Any, lo: tuple[float, float], hi: tuple[float, float], width: int, height: int
) -> tuple[list[int], bool]:
    """Two screen corners -> (x, y, w, h in pixels clipped to the frame, whether the
    rectangle reached past the frame and was clipped). A corner whose ray misses the frame's
    plane gives no area, clipped: beside the frame."""
    (x0, y0), (x1, y1) = (screen_to_pixel(camera, *c, width, height) for c in (lo, hi))
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        return [0, 0, 0, 0], True
    xa, xb = sorted((min(max(x0, 0), width), min(max(x1, 0), width)))
    ya, yb = sorted((min(max(y0, 0), height), min(max(y1, 0), height)))
    roi = [int(round(xa)), int(round(ya)), int(round(xb - xa)), int(round(yb - ya))]
    inside = all(0 <= v <= width for v in (x0, x1)) and all(0 <= v <= height for v in (y0, y1))
    return roi, not inside


class RoiScene:
    """Frame 0 + the current ROI in the 3-D canvas; shift-drag calls `on_roi([x, y, w, h])`."""

    def __init__(
        self, server: viser.ViserServer, on_roi: Callable[[list[int] | None, bool], None]
    ) -> None:
        self.server = server
        self.on_roi = on_roi
        self.size = (1, 1)
        self.roi_handle: Any = None  # the drawn "/roi" lines, None while none is drawn
        server.scene.on_rect_select(modifier="shift")(self._on_rect)
        server.on_client_connect(lambda client: self._aim(client.camera))

    def show(self, clip: Clip, roi: list[int] | None) -> None:
        frame = next(iter_frames(clip.video_path, 0, 1))
        h, w = frame.shape[:2]
        self.size = (w, h)
        self.server.scene.add_image(
            "/frame0", frame, render_width=w * SCALE, render_height=h * SCALE, position=(0, 0, 0)
        )
        self.show_roi(roi)
        self._aim(self.server.initial_camera)
        for client in self.server.get_clients().values():
            self._aim(client.camera)

    def show_roi(self, roi: list[int] | None) -> None:
        """Draw `roi` over frame 0; None takes an earlier clip's rectangle away."""
        if roi is None:
            if self.roi_handle is not None:
                self.roi_handle.remove()
                self.roi_handle = None
            return
        w, h = self.size
        x, y, rw, rh = roi
        corners = [(x, y), (x + rw, y), (x + rw, y + rh), (x, y + rh)]
        pts = [((cx - w / 2) * SCALE, (cy - h / 2) * SCALE, -0.001) for cx, cy in corners]
        segs = np.array([[pts[k], pts[(k + 1) % 4]] for k in range(4)], dtype=np.float32)
        self.roi_handle = self.server.scene.add_line_segments(
            "/roi", segs, colors=ROI_COLOR, thickness=3.0, thickness_units="screen"
        )

    def _aim(self, camera: Any) -> None:
        """Look straight at frame 0's face (from -z), image top up on the screen (-y up)."""
        w, h = self.size
        fov = math.radians(50.0)
        aspect = getattr(camera, "aspect", None)  # (the canvas's width / height: a narrow one
        # cropped a 640 x 480 frame, its left and right columns out of the drag's reach)
        wide = w / aspect if isinstance(aspect, int | float) and aspect > 0 else w * 0.75
        dist = 0.7 * max(h, wide, w * 0.75) * SCALE / math.tan(fov / 2)
        camera.fov = fov
        camera.position = (0.0, 0.0, -dist)
        camera.look_at = (0.0, 0.0, 0.0)
        if hasattr(camera, "up_direction"):
            camera.up_direction = (0.0, -1.0, 0.0)
        else:
            camera.up = (0.0, -1.0, 0.0)

    def _on_rect(self, event: Any) -> None:
        """`on_roi(roi, clipped)`; `on_roi(None, True)` for a rectangle beside the frame."""
        w, h = self.size
        roi, clipped = dragged_roi(event.client.camera, event.screen_min, event.screen_max, w, h)
        if roi[2] > 0 and roi[3] > 0:  # (logged only so: one beside the frame read as dragged)
            log.info("ROI dragged on frame 0: %s%s", roi, " (clipped to the frame)" * clipped)
            self.on_roi(roi, clipped)
        elif clipped:  # (beside the frame; a click on it, with no area, is no ROI: ignored)
            self.on_roi(None, True)
