"""RUN/inputs.json: what `gmvh estimate` needs of the run's training data set and tracks (the
training clips' view and the tracking config their tracks were made with), kept in the run so
that a run sent on alone, without its data set and tracks, still estimates a new video.

    {"view": {"frame": [W, H], "roi_px": [x, y, w, h], "entry_edge": "right", "fps": 30.0,
              "clips": 180, "of": 180},
     "track_config": {... TrackConfig.to_json() of the first training clip's tracks ...},
     "frame_stride": 1}

A run trained before this file existed is read from its data set and tracks as before.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.fields import check_fields, of_kind
from gmvh_core.io import atomic_write_json, read_json
from gmvh_core.recording import EDGES, META_NAME
from gmvh_core.tracking.config import TrackConfig
from gmvh_core.tracking.result import TrackResult, tracks_path

log = logging.getLogger(__name__)
INPUTS_NAME = "inputs.json"


def views_of(data: str | Path, keys: list[str], limit: int = 200) -> dict[str, Any] | None:
    """The commonest view (frame size, ROI, entry edge, fps, drag speed and image scale where
    their meta.json records them) of the clips `keys` of the data
    set `data`: the first `limit` of them, read from their meta.json; None when none can be
    read."""
    seen: Counter[str] = Counter()  # each view as its JSON text
    drag: dict[str, list[float]] = {"speed_mps": [], "px_per_m": []}
    for key in keys[:limit]:
        try:
            m = read_json(Path(data) / key / META_NAME)
        except (GmvhError, OSError):
            continue
        v = {"frame": [m.get("width"), m.get("height")], "roi_px": m.get("roi_px"),
             "entry_edge": m.get("entry_edge"), "fps": m.get("fps")}  # fmt: skip
        seen[json.dumps(v, sort_keys=True)] += 1
        for name, values in drag.items():  # (measured per recording, 0.0148, 0.0152, ...: their
            if isinstance(m.get(name), int | float):  # median, not a view of each value)
                values.append(float(m[name]))
    if not seen:
        return None
    k, n = seen.most_common(1)[0]
    medians = {name: float(np.median(v)) if v else None for name, v in drag.items()}
    return {**json.loads(k), **medians, "clips": n, "of": sum(seen.values())}


def tracks_config_of(tracks: str | Path, keys: list[str]) -> tuple[dict[str, Any], int] | None:
    """The tracking config (as stored with the tracks) and frames a step of the first of
    `keys` with tracks in `tracks`; None when none has."""
    for key in keys:
        mat, cid = key.split("/", 1)
        path = tracks_path(tracks, mat, cid)
        if path.is_file():
            result = TrackResult.load(path)
            return dict(result.config), max(result.frame_stride, 1)
    return None


OWN_SETTINGS = {"entry_edge", "cotracker_checkpoint", "cotracker_device"}  # (a clip's own; where
# the weights lie, and on what they ran: their SHA-1, cotracker_weights, is compared)


SETTINGS = {f.name for f in fields(TrackConfig)} - OWN_SETTINGS


def settings_diff(ours: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """The tracking settings (TrackConfig's fields both records hold) in which `theirs`
    differs from `ours`; not what a clip's tracks record of the clip itself (its key, inputs,
    measured drift), which differ between any two clips."""
    return sorted(k for k in ours if k in theirs and k in SETTINGS and ours[k] != theirs[k])


def check_tracked_alike(run_dir: Path, tracks: str | Path, keys: list[str], fix: str) -> None:
    """GmvhError (naming `tracks`) when the first of `keys` with tracks there was tracked with
    other settings (backend, grid, key, ...) than the run's own training tracks, as
    RUN/inputs.json records them: the model would read another kind of input (truth tracks
    of the same shape read as LK ones, without a word). Nothing to check for a run trained
    before inputs.json was written. `fix` ends the message."""
    rec = read_inputs(run_dir)
    found = tracks_config_of(tracks, keys) if rec is not None else None
    if rec is None or found is None:
        return
    diff = settings_diff(rec["track_config"], found[0])
    if diff:
        raise GmvhError(tracks, f"tracked with other settings than this run's tracks "
                        f"({', '.join(diff)}; see {run_dir / INPUTS_NAME}): {fix}")  # fmt: skip


def record_inputs(out: Path, data: str, tracks: str, train_keys: list[str]) -> None:
    """Write RUN/inputs.json from the training clips (nothing when their tracks hold none)."""
    found = tracks_config_of(tracks, train_keys)
    if found is None:
        return
    config, stride = found
    atomic_write_json(
        out / INPUTS_NAME,
        {"view": views_of(data, train_keys), "track_config": config, "frame_stride": stride},
    )


def read_inputs(run_dir: Path) -> dict[str, Any] | None:
    """RUN/inputs.json, or None for a run trained before it was written."""
    path = run_dir / INPUTS_NAME
    if not path.is_file():
        return None
    rec = read_json(path)
    if not isinstance(rec, dict) or not isinstance(rec.get("track_config"), dict):
        raise GmvhError(path, "not a run's inputs record (no track_config)")
    fix = "remove the file (estimate then reads the run's data set and tracks) or train again"
    check_fields(TrackConfig, rec["track_config"], path, "a run's inputs record", fix,
                 prefix="track_config.", unknown_ok=True)  # fmt: skip
    stride: Any = rec.get("frame_stride")
    view = rec.get("view")
    if not (of_kind(stride, "int") and stride >= 1):
        raise GmvhError(path, f"frame_stride must be a whole number of frames >= 1; {fix}")
    if view is not None and not _view_ok(view):
        raise GmvhError(path, "view must hold frame [width, height], roi_px [x, y, w, h] inside "
                        f"it (or null), entry_edge (one of {', '.join(EDGES)}) and a positive "
                        f"fps; {fix}")  # fmt: skip
    return rec


def _view_ok(view: Any) -> bool:
    if not isinstance(view, dict):
        return False
    frame: Any = view.get("frame")
    roi, fps, edge = (view.get(k) for k in ("roi_px", "fps", "entry_edge"))
    return (
        of_kind(frame, "list[int]") and len(frame) == 2 and min(frame) > 0
        and (roi is None or (of_kind(roi, "list[float]") and len(roi) == 4 and min(roi) >= 0
                             and min(roi[2:]) > 0 and roi[0] + roi[2] <= frame[0]
                             and roi[1] + roi[3] <= frame[1]))
        and (fps is None or (of_kind(fps, "float") and fps > 0))
        and (edge is None or edge in EDGES)  # (a 'diagonal' edge was told to be given)
    )  # fmt: skip
