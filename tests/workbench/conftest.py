"""Fixtures: a small DATA + TRACKS + RUN written with the real formats, and .rrd readers."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from workbench.demo_data import DemoRun, write_demo_run


@pytest.fixture(scope="session")
def demo_master(tmp_path_factory: pytest.TempPathFactory) -> DemoRun:
    return write_demo_run(tmp_path_factory.mktemp("demo"))


@pytest.fixture
def demo(demo_master: DemoRun, tmp_path: Path) -> DemoRun:
    """A private copy of the demo run (tests may change it); the data set is shared."""
    run = tmp_path / "run"
    shutil.copytree(demo_master.run, run)
    return DemoRun(data=demo_master.data, tracks=demo_master.tracks, run=run, keys=demo_master.keys)
