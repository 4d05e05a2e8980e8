"""The tracking result of one clip and its on-disk form `TRACKS/<material>/<clip>/tracks.npz`."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import GmvhError
from gmvh_core.io import (
    NPZ_ERRORS,
    TRACKS_MARKER,
    atomic_save_npz,
    json_loads,
    npz_problem,
    read_json_object,
)

TRACKS_NAME, QUALITY_NAME = "tracks.npz", "quality.json"
MAX_SIDE_PX = 1 << 16  # no video frame is larger: an ROI past it is no ROI


@dataclass
class TrackResult:
    """Tracked ROI grid of one clip. T time steps, R rows (m + dm), N points per row."""

    points: np.ndarray  # float32 [2, T, R, N] pixels (x, y); NaN where not alive
    visible: np.ndarray  # bool [T, R, N]
    frame_index: np.ndarray  # int32 [T] video frame of each step
    row_start_step: np.ndarray  # int32 [R] step at which each row was seeded
    fb_error: np.ndarray  # float32 [T, R, N] forward-backward error (px), NaN where not alive
    app_error: np.ndarray  # float32 [T, R, N] appearance error (0..1), NaN where not alive
    roi: np.ndarray  # int32 [4] x, y, w, h
    config: dict[str, Any]  # tracking config (backend, grid, schedule, ...)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        p = self.points.shape
        return (p[0], p[1], p[2], p[3])

    @property
    def frame_stride(self) -> int:
        """Video frames per tracked step: the gap between its first two steps (1 for one)."""
        idx = self.frame_index
        return int(idx[1] - idx[0]) if len(idx) > 1 else 1

    def validate(self, where: Path | str = "tracks") -> None:
        if self.points.ndim != 4 or self.points.shape[0] != 2:
            raise GmvhError(where, f"points have shape {self.points.shape}, expected (2, T, R, N)")
        _, t, r, n = self.points.shape
        if t == 0:  # (was "the force window 'tracked' needs the clip's tracked frames")
            raise GmvhError(where, "holds 0 time steps (tracks of a clip cut short? run `gmvh "
                            "track` again)")  # fmt: skip
        expect = {
            "visible": (t, r, n),
            "frame_index": (t,),
            "row_start_step": (r,),
            "fb_error": (t, r, n),
            "app_error": (t, r, n),
            "roi": (4,),
        }
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise GmvhError(where, f"{name} has shape {getattr(self, name).shape}, expected "
                                f"{shape} (points hold {t} steps of {r} x {n})")  # fmt: skip
        if np.isinf(self.points).any():  # (NaN is a lost point; infinity is no position)
            raise GmvhError(where, "points hold infinite values")
        bad = (
            self.visible & np.isnan(self.points).any(axis=0) if self.visible.dtype == bool else None
        )  # T R N: visible, no position (a non-bool visible is named by load)
        if bad is not None and bad.any():
            n = int(bad.any(axis=0).sum())  # (grid points, not point-steps)
            raise GmvhError(
                where, f"{n} points marked visible have no position (NaN): a visible point "
                "needs one, a lost point is NaN and not visible",
            )  # fmt: skip
        frames = np.asarray(self.frame_index)
        if frames.size and (
            frames.min() < 0
            or frames.max() > np.iinfo(np.int32).max  # (as saved; a uint64 past it wrapped)
            or (np.diff(frames.astype(np.int64)) <= 0).any()
        ):
            raise GmvhError(where, "frame_index is not a rising run of video frames from 0 on")
        starts = np.asarray(self.row_start_step)
        if starts.size and t and (starts.min() < 0 or starts.max() >= t):
            raise GmvhError(where, f"row_start_step holds steps outside the tracks' 0 to {t - 1}")
        x, y, w, h = (int(v) for v in np.asarray(self.roi))
        if min(x, y) < 0 or min(w, h) <= 0 or max(x + w, y + h) > MAX_SIDE_PX:
            raise GmvhError(where, f"roi {[x, y, w, h]} is no box in a video frame")
        self._check_config_shape(where, t, r, n)

    def _check_config_shape(self, where: Path | str, t: int, r: int, n: int) -> None:
        """The tracking config's steps and grid against the points' shape: an edited `steps`
        was taken, and the data read as if tracked so."""
        cfg = self.config if isinstance(self.config, dict) else {}

        def count(key: str) -> int | None:
            v = cfg.get(key)
            return v if isinstance(v, int) and not isinstance(v, bool) else None

        seeded, added = count("grid_rows"), count("extra_rows")
        rows = None if seeded is None or added is None else seeded + added
        said = {"steps": (count("steps"), t), "grid_cols": (count("grid_cols"), n),
                "grid_rows + extra_rows": (rows, r)}  # fmt: skip
        for key, (want, have) in said.items():
            if want is not None and want != have:
                raise GmvhError(where, f"its config says {key} {want} where the points hold "
                                f"{have} (the config or the points edited?)")  # fmt: skip

    def check_fits(self, meta: Any, where: Path | str = "tracks",
                   clip_dir: Path | None = None) -> None:  # fmt: skip
        """GmvhError unless the tracks can be of a clip of `meta`'s (a ClipMeta) frames: steps
        within its video, the ROI inside its frame, visible points within a frame's size of it
        (points at -5000 px trained without a word; a ROI at 5000,5000 in a 640x480 clip), and
        of this clip where they name theirs (one clip's tracks.npz copied over another's, of
        the same size and frames, trained as the other's), and, given the clip's folder, of its
        meta.json where they keep its fingerprint (`meta_inputs`: another data set's tracks
        of the same clip name copied in, newer than the clip, passed the sampled check)."""
        made_of, key = self.config.get("clip"), f"{meta.material}/{meta.clip_id}"
        if isinstance(made_of, str) and made_of and made_of != key:
            raise GmvhError(where, f"these are the tracks of clip {made_of}, not of {key}: "
                            "another clip's tracks put in its place? (run `gmvh track` "
                            "again)")  # fmt: skip
        kept = self.config.get("meta_inputs")
        if clip_dir is not None and isinstance(kept, str) and kept \
                and kept != meta_inputs(clip_dir):  # fmt: skip
            raise GmvhError(where, f"these tracks were made from another recording of {key} "
                            f"than the one in {clip_dir} (its meta.json differs from the one "
                            "tracked: another data set's tracks?): track this data set "
                            "(`gmvh track DATA --out TRACKS`; into this folder it tracks again "
                            "only the clips that changed)")  # fmt: skip
        self.check_frames_of(meta.n_frames, where)
        x, y, w, h = (int(v) for v in np.asarray(self.roi))
        if x + w > meta.width or y + h > meta.height:
            raise GmvhError(where, f"roi {x},{y},{w},{h} is not inside the clip's {meta.width}x"
                            f"{meta.height} frame: tracks of another clip? (run `gmvh track` "
                            "again)")  # fmt: skip
        pts = self.points[:, self.visible]  # [2, K] (lost points are NaN)
        size = np.array([[meta.width], [meta.height]], dtype=np.float64)
        out = (pts < -size) | (pts > 2 * size)
        if out.any():
            k = int(np.flatnonzero(out.any(axis=0))[0])
            raise GmvhError(where, f"points lie far outside the clip's {meta.width}x{meta.height}"
                            f" frame (e.g. {pts[0, k]:g}, {pts[1, k]:g}): tracks of another clip? "
                            "(run `gmvh track` again)")  # fmt: skip
        self._check_seeds_near_roi(where)

    def _check_seeds_near_roi(self, where: Path | str) -> None:
        """GmvhError when a point starts (its first visible step) more than the ROI's own size
        away from it: the grid is seeded inside the ROI, and the model reads positions
        relative to it (a roi edited to 0,0,10,10 put the points 20-45 ROI units out)."""
        if not self.visible.any():
            return
        first = self.visible.argmax(axis=0)  # [R, N]: each point's first visible step
        seeded = self.visible.any(axis=0)
        start = np.take_along_axis(self.points, first[None, None], axis=1)[:, 0][:, seeded]
        x, y, w, h = (float(v) for v in np.asarray(self.roi))
        lo = np.array([[x - max(w, 1.0)], [y - max(h, 1.0)]])
        hi = np.array([[x + 2 * max(w, 1.0)], [y + 2 * max(h, 1.0)]])
        away = ((start < lo) | (start > hi)).any(axis=0)
        if away.any():
            k = int(np.flatnonzero(away)[0])
            raise GmvhError(where, f"points start far from their roi {x:g},{y:g},{w:g},{h:g} "
                            f"(e.g. at {start[0, k]:g}, {start[1, k]:g}), where the grid is "
                            "seeded: the roi or the points edited? (run `gmvh track` "
                            "again)")  # fmt: skip

    def check_frames_of(self, n_frames: int, where: Path | str = "tracks") -> None:
        """GmvhError when a step is past the clip's last video frame (tracks of another,
        longer clip put in its place)."""
        if self.frame_index.size and int(self.frame_index.max()) >= n_frames:
            raise GmvhError(
                where, f"its steps run to video frame {int(self.frame_index.max())}, past the "
                f"clip's last ({n_frames - 1}): tracks of another clip? (run `gmvh track` again)",
            )  # fmt: skip

    def digest(self) -> str:
        """sha256 (hex) of the arrays and config as `save` writes them: the same tracks give
        the same name (the workbench keeps re-trackings under it)."""
        h = hashlib.sha256()
        for name, dtype in (("points", np.float32), ("visible", bool), ("frame_index", np.int32),
                            ("row_start_step", np.int32), ("fb_error", np.float32),
                            ("app_error", np.float32), ("roi", np.int32)):  # fmt: skip
            a = np.ascontiguousarray(np.asarray(getattr(self, name), dtype=dtype))
            h.update(f"{name}{a.shape}".encode())
            h.update(a.tobytes())
        h.update(json.dumps(self.config, sort_keys=True).encode())
        return h.hexdigest()

    def save(self, path: str | Path) -> Path:
        self.validate(path)
        return atomic_save_npz(
            path,
            points=self.points.astype(np.float32),
            visible=self.visible.astype(bool),
            frame_index=self.frame_index.astype(np.int32),
            row_start_step=self.row_start_step.astype(np.int32),
            fb_error=self.fb_error.astype(np.float32),
            app_error=self.app_error.astype(np.float32),
            roi=np.asarray(self.roi, dtype=np.int32),
            config_json=np.array(json.dumps(self.config, sort_keys=True)),
        )

    @classmethod
    def load(cls, path: str | Path) -> TrackResult:
        path = Path(path)
        if path.is_dir():
            raise GmvhError(path, "a folder, not a tracks file (remove it and run `gmvh track` "
                            "again)")  # fmt: skip
        if not path.is_file():
            raise GmvhError(path, "tracks file not found (run `gmvh track` first)")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except NPZ_ERRORS as exc:
            raise GmvhError(path, f"unreadable tracks file ({npz_problem(exc)})") from None
        missing = [
            k
            for k in (
                "points",
                "visible",
                "frame_index",
                "row_start_step",
                "fb_error",
                "app_error",
                "roi",
                "config_json",
            )
            if k not in arrays
        ]
        if missing:
            raise GmvhError(path, f"missing arrays: {', '.join(missing)}")
        try:
            config = json_loads(str(arrays["config_json"]))
        except ValueError:
            config = None
        if not isinstance(config, dict):
            raise GmvhError(path, "config_json is not a JSON object")
        result = cls(
            points=arrays["points"],
            visible=arrays["visible"],
            frame_index=arrays["frame_index"],
            row_start_step=arrays["row_start_step"],
            fb_error=arrays["fb_error"],
            app_error=arrays["app_error"],
            roi=arrays["roi"],
            config=config,
        )
        kinds = {"points": "f", "fb_error": "f", "app_error": "f", "visible": "b",
                 "frame_index": "iu", "row_start_step": "iu", "roi": "iu"}  # fmt: skip
        for name, kind in kinds.items():  # (first: validate's checks need numbers)
            if arrays[name].dtype.kind not in kind:
                want = {"b": "bool", "f": "float"}.get(kind, "integer")
                raise GmvhError(path, f"{name} is of type {arrays[name].dtype}, not the {want} "
                                "type gmvh writes")  # fmt: skip
        result.validate(path)
        return result


def recording_meta_bytes(clip_dir: Path, skip: tuple[str, ...] | None = None) -> bytes:
    """A clip's meta.json as its fingerprints read it: without `skip` (default MAKING_KEYS, the
    times and code of its making), keys sorted."""
    from gmvh_core.io import read_json
    from gmvh_core.recording import MAKING_KEYS, META_NAME, meta_of_recording

    meta = meta_of_recording(read_json(clip_dir / META_NAME), MAKING_KEYS if skip is None else skip)
    return json.dumps(meta, sort_keys=True).encode()


def meta_inputs(clip_dir: Path) -> str:
    """Fingerprint of a clip's meta.json alone, as `clip_inputs` reads it: kept with the tracks
    as "meta_inputs", and cheap enough to check wherever a clip's tracks are read (the whole
    fingerprint hashes the video too)."""
    return hashlib.sha256(recording_meta_bytes(clip_dir)).hexdigest()[:16]


def tracks_path(tracks_root: str | Path, material: str, clip_id: str) -> Path:
    """Where the tracks of `DATA/<material>/<clip_id>` live under a tracks folder."""
    return Path(tracks_root) / material / clip_id / TRACKS_NAME


def failed_clips(
    tracks_root: str | Path, keys: list[str], unknown: list[Path] | None = None
) -> list[str]:
    """The clips (`material/clip` keys) whose quality.json in the tracks folder says `gmvh
    track`'s quality check failed them (none where there is no readable verdict; a quality.json
    that is there but holds none, or is missing beside tracks `gmvh track` made (a failed
    clip's deleted quality.json dropped it from the count), is added to `unknown`, when
    given)."""
    out = []
    made_by_track = (Path(tracks_root) / TRACKS_MARKER).is_file()
    for key in keys:
        material, _, clip = key.partition("/")
        path = tracks_path(tracks_root, material, clip).parent / QUALITY_NAME
        rec = read_json_object(path)
        if rec is not None and rec.get("failed") is True:
            out.append(key)
        elif unknown is None:
            continue
        elif path.is_file() and not isinstance((rec or {}).get("failed"), bool):
            unknown.append(path)
        elif made_by_track and not path.exists() and (path.parent / TRACKS_NAME).is_file():
            unknown.append(path)
    return out
