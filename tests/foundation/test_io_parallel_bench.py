"""Atomic writes, the task runner and the benchmark recorder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gmvh_core.bench import BEGIN, END, record
from gmvh_core.errors import GmvhError
from gmvh_core.io import atomic_dir, atomic_write_json, read_json
from gmvh_core.parallel import map_tasks


def _square(x: int) -> int:
    return x * x


def test_atomic_dir_failure_keeps_old(tmp_path: Path) -> None:
    final = tmp_path / "run"
    with atomic_dir(final) as d:
        (d / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(final) as d:
        (d / "a.txt").write_text("new")
        raise RuntimeError("crash")
    assert (final / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_read_json_errors(tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="not found"):
        read_json(tmp_path / "x.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(GmvhError, match="not valid JSON"):
        read_json(tmp_path / "bad.json")
    atomic_write_json(tmp_path / "ok.json", {"a": 1})
    assert read_json(tmp_path / "ok.json") == {"a": 1}


@pytest.mark.parametrize("workers", [1, 2])
def test_map_tasks_order(workers: int) -> None:
    seen: list[int] = []
    out = map_tasks(_square, list(range(7)), workers=workers, on_result=lambda t, r: seen.append(t))
    assert out == [i * i for i in range(7)]
    assert sorted(seen) == list(range(7))


def test_map_tasks_unknown_executor() -> None:
    with pytest.raises(GmvhError, match="unknown executor"):
        map_tasks(_square, [1], executor="mpi")


def test_record_updates_results_and_readme(tmp_path: Path) -> None:
    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    readme.write_text(f"# x\n\n{BEGIN}\nold\n{END}\nafter\n")
    record(
        "sim",
        "gmvh bench sim",
        {"s_per_clip": 1.23456},
        {"s_per_clip": "<= 5"},
        results=results,
        readme=readme,
    )
    record("track", "gmvh bench track", {"ratio": 2.0}, results=results, readme=readme)
    data = json.loads(results.read_text())
    assert data["sim"]["numbers"]["s_per_clip"] == 1.2346 and "track" in data
    text = readme.read_text()
    assert "| sim | s_per_clip | 1.2346 | <= 5 | `gmvh bench sim` |" in text
    assert "old" not in text and text.endswith("after\n")
