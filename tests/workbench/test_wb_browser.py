"""A real browser (Debian chromium via playwright) opens the viser panel and sees its controls."""

from __future__ import annotations

import shutil
from pathlib import Path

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
            page.screenshot(path=str(shot))
            browser.close()
        for label in CONTROLS:
            assert label in text, f"{label!r} not on the page"
        assert "ranking by the marks" in text
        assert shot.stat().st_size > 10_000
        (REPO / "docs").mkdir(exist_ok=True)
        shutil.copyfile(shot, REPO / "docs" / "workbench-panel.png")
    finally:
        server.stop()
