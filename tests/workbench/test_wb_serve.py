"""`gmvh workbench RUN`: the real viewer binary and the viser panel on loopback, URLs printed."""

from __future__ import annotations

import re
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from test_wb_log import workbench_args

from workbench.demo_data import DemoRun


def _get(url: str) -> int:
    with urllib.request.urlopen(url, timeout=5) as r:  # noqa: S310 (loopback URL we started)
        return int(r.status)


def test_serve_prints_urls_and_both_answer(
    demo: DemoRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = workbench_args(
        str(demo.run),
        "--seconds",
        "8",
        "--session",
        "served",
        "--sessions-dir",
        str(tmp_path / "sessions"),
    )
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(args.func(args)))
    thread.start()
    urls: list[str] = []
    out = ""
    end = time.monotonic() + 20
    while len(urls) < 2 and time.monotonic() < end:
        out += capsys.readouterr().out
        urls = re.findall(r"(?:Rerun viewer|viser panel): +(http://\S+)", out)
        time.sleep(0.2)
    assert len(urls) == 2, urls
    rerun_url, viser_url = urls
    assert rerun_url.startswith("http://127.0.0.1:") and "url=rerun+http://127.0.0.1:" in rerun_url
    assert viser_url.startswith("http://127.0.0.1:")
    assert _get(rerun_url) == 200
    assert _get(viser_url) == 200
    thread.join(timeout=30)
    assert result == [0]
