"""A real browser (Debian chromium via playwright) opens the viser panel and sees its controls."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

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


def test_panel_in_chromium(demo: DemoRun, tmp_path: Path) -> None:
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
        if os.environ.get("GMVH_UPDATE_DOCS") == "1":  # refresh the README's screenshot
            shutil.copyfile(shot, REPO / "docs" / "workbench-panel.png")
    finally:
        server.stop()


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
