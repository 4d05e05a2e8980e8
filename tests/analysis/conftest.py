"""Session fixture: the tiny tracked data set and trained run of analysis_helpers."""

from __future__ import annotations

import pytest
import torch
from analysis_helpers import CLIPS, MATERIALS, TinyRun, build_data, train_tiny


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> TinyRun:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("analysis")
    data, tracks = root / "data", root / "tracks"
    build_data(data, MATERIALS, CLIPS, tracks)
    run = train_tiny(data, tracks, root / "run")
    return TinyRun(data, tracks, run)
