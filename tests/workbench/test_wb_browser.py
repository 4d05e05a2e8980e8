"""A real browser (Debian chromium via playwright) opens the viser panel and sees its controls."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
from playwright.sync_api import sync_playwright
from wb_helpers import make_bench

from workbench.demo_data import DemoRun
from workbench.panel import Panel
from workbench.viewer import free_port

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]
CONTROLS = (
    "Clip",
    "ROI and re-tracking",
    "Re-track clip",
    "Latent axes",
    "Class marks",
    "Notes and session",
    "Save session",
    "Export for collaborators",
)


def _marked_frame(h: int = 120, w: int = 160) -> np.ndarray:
    """Frame 0 as the canvas must show it: top half red, bottom half blue, a green left
    quarter (upside down or mirrored, the colours move)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = (255, 0, 0)
    img[h // 2 :] = (0, 0, 255)
    img[:, : w // 4] = (0, 255, 0)
    return img


def test_panel_in_chromium(demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import workbench.roi_scene as roi_scene

    monkeypatch.setattr(roi_scene, "iter_frames", lambda *a, **k: iter([_marked_frame()]))
    state, bench, _ = make_bench(demo.run, tmp_path / "sessions", "browser")
    port = free_port("127.0.0.1")
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        Panel(server, bench)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"http://127.0.0.1:{port}", wait_until="domcontentloaded")
            page.get_by_text("Re-track clip").first.wait_for(timeout=30_000)
            text = page.inner_text("body")
            shot = tmp_path / "panel.png"
            page.wait_for_timeout(1500)  # let the canvas draw frame 0
            page.screenshot(path=str(shot))
            colours = _canvas_colours(page, shot)
            roi_before = state.roi_for(bench.current_key())
            dragged = _shift_drag(page)
            end = time.monotonic() + 30  # the drag reaches the state through the websocket
            while state.roi_for(bench.current_key()) == roi_before and time.monotonic() < end:
                page.wait_for_timeout(100)
            browser.close()
        for label in CONTROLS:
            assert label in text, f"{label!r} not on the page"
        assert "ranking by gmvh embed" in text  # (no class marks in this session)
        assert shot.stat().st_size > 10_000
        roi = state.roi_for(bench.current_key())
        assert roi != roi_before, "the shift-drag did not set an ROI"
        _check_dragged_roi(roi, dragged)
        # frame 0 upright and not mirrored: its top above, its left quarter on the left; its
        # right edge not under the panel (docked beside the canvas: it floated over it)
        assert colours == {"top": "red", "bottom": "blue", "left": "green", "right": "red",
                           "right edge": "red"}  # fmt: skip
        if os.environ.get("GMVH_UPDATE_DOCS") == "1":  # refresh the README's screenshot
            shutil.copyfile(shot, REPO / "docs" / "workbench-panel.png")
    finally:
        server.stop()


def _canvas_colours(page: Any, shot: Path) -> dict[str, str]:
    """The colour at five points of the canvas where frame 0 (160 x 120) is drawn: image
    pixels (60, 20) above the centre, (60, 100) below, (20, 20) left, (140, 20) right (off the
    session's ROI lines, x 80 and 133, y 30 and 90) and (157, 20) at its right edge. The
    camera shows 0.7 x 120 = 84 image pixels from the centre to the canvas's top."""
    import cv2

    box = page.locator("canvas").first.bounding_box()
    img = cv2.imread(str(shot))  # BGR
    px = box["height"] / 2 / 84  # screen pixels per image pixel
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    def colour(x: float, y: float) -> str:
        b, g, r = (int(v) for v in img[int(cy + (y - 60) * px), int(cx + (x - 80) * px)])
        return {0: "blue", 1: "green", 2: "red"}[int(np.argmax([b, g, r]))]

    return {"top": colour(60, 20), "bottom": colour(60, 100), "left": colour(20, 20),
            "right": colour(140, 20), "right edge": colour(157, 20)}  # fmt: skip


def _shift_drag(page: Any) -> tuple[float, float]:
    """Shift-drag a rectangle around the canvas centre; returns its size over the canvas size."""
    page.locator("canvas").first.wait_for(timeout=30_000)
    box = page.locator("canvas").first.bounding_box()
    assert box is not None
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    dx, dy = box["width"] * 0.1, box["height"] * 0.1
    page.keyboard.down("Shift")
    page.mouse.move(cx - dx, cy - dy)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(cx - dx + 2 * dx * k / 10, cy - dy + 2 * dy * k / 10)
    page.mouse.up()
    page.keyboard.up("Shift")
    return 2 * dx, 2 * dy


def _check_dragged_roi(roi: list[int], dragged: tuple[float, float]) -> None:
    """The rectangle was centred on the canvas, where frame 0's centre (80, 60) is drawn."""
    x, y, w, h = roi
    assert abs(x + w / 2 - 80) < 6 and abs(y + h / 2 - 60) < 6, roi
    assert 0 < w < 160 and 0 < h < 120, roi
    # one pixel is square on screen: the ROI keeps the dragged rectangle's aspect
    assert w / h == pytest.approx(dragged[0] / dragged[1], rel=0.15), roi
