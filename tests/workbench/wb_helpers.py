"""Reading `.rrd` files back in tests (RrdReader: entities, timelines, counts, last values);
another data set of the demo's clip names made of other recordings."""

from __future__ import annotations

import shutil
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader


@dataclass
class Entity:
    rows: int = 0
    static: bool = False
    timelines: set[str] = field(default_factory=set)
    instances: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    last: dict[str, Any] = field(default_factory=dict)  # component -> last row's values
    # component -> (frame of the row or -1 where it has none, the row's values), every row
    rows_of: dict[str, list[tuple[int, list[Any]]]] = field(
        default_factory=lambda: defaultdict(list)
    )

    def series(self, name: str) -> list[list[Any]]:
        """Every row's values of a component, in frame order (rows logged in one frame: in
        the order logged)."""
        return [v for _, v in sorted(self.rows_of[name], key=lambda r: r[0])]

    def scalars(self) -> np.ndarray:
        """A scalar series (one value per row), in frame order."""
        return np.array([v for row in self.series("Scalars:scalars") for v in row], dtype=float)


def read_rrd(path: Path) -> dict[str, Entity]:
    """Entity path (no leading '/') -> rows, timelines, instance counts and last values."""
    out: dict[str, Entity] = defaultdict(Entity)
    for chunk in RrdReader(path).stream():
        e = out[chunk.entity_path.lstrip("/")]
        e.rows += chunk.num_rows
        e.static |= chunk.is_static
        e.timelines |= set(chunk.timeline_names)
        batch = chunk.to_record_batch()
        names = batch.schema.names
        frames = batch.column(names.index("frame")).to_pylist() if "frame" in names else None
        for name, column in zip(names, batch.columns, strict=True):
            meta = batch.schema.field(name).metadata or {}
            if meta.get(b"rerun:kind") != b"data":
                continue
            if isinstance(column, (pa.ListArray, pa.LargeListArray)):
                e.instances[name] += len(column.flatten())
                last = column[len(column) - 1].values
                e.last[name] = np.asarray(last.to_pylist(), dtype=object)
                for i, row in enumerate(column.to_pylist()):
                    e.rows_of[name].append((-1 if frames is None else frames[i], row or []))
    return dict(out)


def rrd_from_memory(mem: Any, path: Path) -> dict[str, Entity]:
    path.write_bytes(mem.drain_as_bytes())
    return read_rrd(path)


class MemoryRecordings:
    """A recording factory for the Workbench: each new recording goes to a memory sink."""

    def __init__(self) -> None:
        self.recordings: list[tuple[str, Any, Any]] = []  # (clip key, stream, memory sink)

    def __call__(self, key: str) -> Any:
        import rerun as rr

        rec = rr.RecordingStream("gmvh_test", recording_id=f"{key}-{len(self.recordings)}")
        mem = rec.memory_recording()
        self.recordings.append((key, rec, mem))
        return rec

    def read_last(self, path: Path) -> dict[str, Entity]:
        """Everything logged to the latest recording so far (drained: call once per check)."""
        _, rec, mem = self.recordings[-1]
        rec.flush()
        return rrd_from_memory(mem, path)


def make_bench(
    run: Path, sessions: Path, name: str = "test", with_model: bool = False
) -> tuple[Any, Any, MemoryRecordings]:
    from workbench.controller import Workbench
    from workbench.sources import load_run_data
    from workbench.state import Session, WorkbenchState

    data = load_run_data(run, with_model=with_model)
    state = WorkbenchState(Session(run=str(run)), name, sessions, data)
    mems = MemoryRecordings()
    bench = Workbench(state, mems)
    bench.show_clip()
    return state, bench, mems


def alter_a_force(data: Path) -> None:
    """Make the first clip of data set `data` another recording (its force changed), so that
    a data set of the same clip names is not taken as the same recordings."""
    force = sorted(data.glob("*/*/force.csv"))[0]
    force.write_text(force.read_text().replace("0", "1", 3))


def other_recordings(data: Path, dest: Path) -> Path:
    """A copy of data set `data` at `dest` whose first clip is another recording: another data
    set under the same clip names (a phone's, a colleague's)."""
    shutil.copytree(data, dest)
    alter_a_force(dest)
    return dest
