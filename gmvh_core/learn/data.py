"""The data split and the model inputs: tracked points, cached downsampled frames, forces.

Baseline inputs (CPU memory): VF takes 32 gray frames spaced evenly over the constant-velocity
phase, area-downsampled from 640x480 to 64x48 (10x in each direction): 98 KB per clip as
uint8 on disk, 393 KB as float32 in memory, so 1,500 GM15 clips fit in 0.6 GB. IF takes the
first of them (the phase's first frame). The classifier takes the VF frames plus the force.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gmvh_core.errors import GmvhError
from gmvh_core.fields import of_kind
from gmvh_core.io import NPZ_ERRORS, atomic_save_npz, atomic_write_json, read_json
from gmvh_core.learn.config import FEATURES, FORCE_WINDOWS, SPLIT_BY, SPLIT_MADE
from gmvh_core.progress import hidden
from gmvh_core.recording import Clip, ClipMeta, Dataset, load_clip, load_dataset
from gmvh_core.tracking.result import TrackResult, tracks_path

log = logging.getLogger(__name__)
SPLITS = ("train", "val", "test", "unseen")


@dataclass
class Split:
    """Clip keys (`material/clip`) of each part of a run's data."""

    train: list[str] = field(default_factory=list)
    val: list[str] = field(default_factory=list)
    test: list[str] = field(default_factory=list)
    unseen: list[str] = field(default_factory=list)
    seed: int = 0  # the seed that drew it
    split_by: str = "clip"  # "bed": val/test clips share no settled bed with train (make_split)
    unseen_materials: list[str] = field(default_factory=list)  # the held-out material names

    @property
    def seen_materials(self) -> list[str]:
        return sorted({k.split("/")[0] for k in self.train + self.val + self.test})

    def part_of(self) -> dict[str, str]:
        """Clip key -> split name."""
        return {k: name for name in SPLITS for k in getattr(self, name)}

    def save(self, path: str | Path) -> Path:
        return atomic_write_json(path, asdict(self))

    @classmethod
    def load(cls, path: str | Path) -> Split:
        d = read_json(path)
        if not isinstance(d, dict) or not all(isinstance(d.get(s), list) for s in SPLITS):
            raise GmvhError(path, f"a split must hold the lists {', '.join(SPLITS)}")
        if not d["train"] or not d["val"] or not d["test"]:  # (make_split gives each seen
            # material at least one of each; an empty test was "DATA: no clips to load")
            raise GmvhError(path, "a split needs training, validation and test clips")
        keys = [k for s in SPLITS for k in d[s]]
        if not all(isinstance(k, str) and k.count("/") == 1 for k in keys):
            raise GmvhError(path, "clips must be named MATERIAL/CLIP")
        if len(set(keys)) != len(keys):
            raise GmvhError(path, "a clip is named in more than one place")
        if d.get("split_by", "clip") not in SPLIT_MADE:
            raise GmvhError(path, f"split_by must be 'bed', 'clip' or 'mixed', not "
                            f"{d['split_by']!r}")  # fmt: skip
        if not of_kind(d.get("seed", 0), "int"):
            raise GmvhError(path, f"seed must be a whole number, not {d['seed']!r}")
        if not of_kind(d.get("unseen_materials", []), "list[str]"):
            raise GmvhError(path, "unseen_materials must be a list of material names")
        return cls(**{k: d[k] for k in (*SPLITS, "seed", "split_by", "unseen_materials") if k in d})


def bed_of(clip: Clip) -> str | None:
    """The settled bed a clip was dragged through, where known: meta.json's `extra.bed` (the
    simulator writes it; a user may for recordings made on one bed preparation), or for
    simulated clips written before it, clip c<i> of a data set simulated with B beds per
    material lies on bed i % B. None: not known (the clip is its own bed). For the clips of one
    material together use `beds_of`, which keeps a grown data set's names consistent."""
    extra = clip.meta.extra
    if extra.get("bed") is not None:
        return str(extra["bed"])
    return _index_bed(clip)


def _index_bed(clip: Clip) -> str | None:
    """'index-<i % B>' for simulated clip c<i> of a data set with B beds per material."""
    beds = (clip.meta.extra.get("sim_config") or {}).get("beds_per_material")
    cid = clip.meta.clip_id
    if clip.meta.source == "synthetic" and isinstance(beds, int) and beds > 0:
        if cid.startswith("c") and cid[1:].isdigit():
            return f"index-{int(cid[1:]) % beds}"
    return None


def beds_of(clips: list[Clip]) -> dict[str, str | None]:
    """bed_of of one material's clips, by key. A data set simulated before `extra.bed` was
    written and grown after it (`gmvh simulate --clips` more) names the same settled bed in two
    ways: 'index-<i % B>' for its old clips, the bed's seed for its new ones. Then every clip
    is named by its index, if that is known for all of them, so that a split by bed cannot hold
    out one of a bed's names and train on the other."""
    recorded = [c.meta.extra.get("bed") is not None for c in clips]
    if any(recorded) and not all(recorded):
        index = {c.key: _index_bed(c) for c in clips}
        if all(index.values()):
            return index
    return {c.key: bed_of(c) for c in clips}


def dataset_beds(dataset: Dataset) -> dict[str, str | None]:
    """beds_of over each material's clips of a whole data set, by key (so that each material's
    names agree with its split's)."""
    out: dict[str, str | None] = {}
    for group in dataset.by_material().values():
        out |= beds_of(group)
    return out


def _held_out_beds(
    keys: list[str], beds: dict[str, str], n_held: int, rng: np.random.Generator
) -> list[str] | None:
    """Clips (in `keys` order) of whole beds, drawn in random order until at least n_held
    clips are held out; None when the clips' beds are not all known, or that leaves no bed to
    train on or holds out more than twice n_held."""
    if not all(beds.get(k) for k in keys):
        return None
    names = sorted({beds[k] for k in keys})
    held: set[str] = set()
    for j in rng.permutation(len(names)):
        if sum(beds[k] in held for k in keys) >= n_held:
            break
        held.add(names[j])
    out = [k for k in keys if beds[k] in held]
    if len(held) == len(names) or len(out) > 2 * n_held:
        return None
    return out


def make_split(
    dataset: Dataset,
    unseen: list[str],
    seed: int,
    val_frac: float = 0.1,
    test_frac: float = 0.1,
    max_clips_per_material: int = 0,
    split_by: str = "clip",
) -> Split:
    """Hold out `unseen` materials; split every other material 80/10/10 with `seed`.

    split_by "bed": val and test take whole settled beds (beds_of), so no held-out clip shares
    a bed with a training clip, as a new recording on a new bed would not; they then hold at
    least the asked share (one of 4 beds: 25%), divided between them in the asked ratio. A
    material whose beds are not known, or has too few of them, is split by clip."""
    if split_by not in SPLIT_BY:
        raise GmvhError(None, f"unknown split_by {split_by!r} (choose from {SPLIT_BY})")
    by_mat = dataset.by_material()
    _check_materials(dataset.root, sorted(by_mat), unseen)
    split = Split(seed=seed, unseen_materials=sorted(unseen))
    how: set[str] = set()  # how each seen material was split
    for i, mat in enumerate(sorted(by_mat)):
        keys = sorted(c.key for c in by_mat[mat] if c.meta.has_force)
        if len(keys) < len(by_mat[mat]):
            log.info("%s: %d video-only clips left out", mat, len(by_mat[mat]) - len(keys))
        rng = np.random.default_rng([seed, i])
        keys = [keys[j] for j in rng.permutation(len(keys))]
        if max_clips_per_material > 0:
            keys = keys[:max_clips_per_material]
        if mat in unseen:
            split.unseen.extend(sorted(keys))
            continue
        n_val = max(1, round(val_frac * len(keys)))
        n_test = max(1, round(test_frac * len(keys)))
        if len(keys) - n_val - n_test < 1:
            raise GmvhError(
                dataset.root / mat,
                f"{len(keys)} clips with force are too few for a train/val/test split: "
                f"{n_val} val and {n_test} test clips (val_frac {val_frac:g}, test_frac "
                f"{test_frac:g}, at least one each) leave none to train on",
            )
        if split_by == "bed":
            beds = {k: b or "" for k, b in beds_of(by_mat[mat]).items()}
            held = _held_out_beds(keys, beds, n_val + n_test, rng)
            if held is not None and len(held) >= 2:
                share = val_frac / (val_frac + test_frac) if val_frac + test_frac > 0 else 0.5
                n_held_val = min(max(1, round(len(held) * share)), len(held) - 1)
                _extend(split, held[:n_held_val], held[n_held_val:], sorted(set(keys) - set(held)))
                how.add("bed")
                continue
            log.info("%s: beds not known or too few to split by bed; split by clip", mat)
        how.add("clip")
        _extend(split, keys[:n_val], keys[n_val : n_val + n_test], keys[n_val + n_test :])
    split.split_by = "mixed" if len(how) > 1 else (how.pop() if how else split_by)
    return split


def _check_materials(root: Path, materials: list[str], unseen: list[str]) -> None:
    """A split needs two or more materials, unseen ones among them, and two seen ones."""
    if not materials:
        raise GmvhError(root, "data set holds no clips")
    if len(materials) < 2:
        raise GmvhError(root, f"data set holds a single material ({materials[0]}); need >= 2")
    unknown = sorted(set(unseen) - set(materials))
    if unknown:
        raise GmvhError(
            root,
            f"unseen material(s) {', '.join(unknown)} not in the data set "
            f"(it holds {', '.join(materials)})",
        )
    seen = sorted(set(materials) - set(unseen))
    if not seen:
        raise GmvhError(root, "every material is held out as unseen: nothing to train on")
    if len(seen) < 2:  # (the calibration places materials against each other)
        raise GmvhError(root, f"one seen material ({seen[0]}) is left: a run needs >= 2 seen "
                        "materials to calibrate sizes and densities; hold out fewer")  # fmt: skip


def _extend(split: Split, val: list[str], test: list[str], train: list[str]) -> None:
    """Add one material's val, test and train clips to the split, each sorted."""
    split.val.extend(sorted(val))
    split.test.extend(sorted(test))
    split.train.extend(sorted(train))


def featurize_tracks(result: TrackResult, meta: ClipMeta, features: str = "pos") -> np.ndarray:
    """Tracked points as model input: float32 [C, T, R, N], never NaN.

    "pos" (the paper's input, C = 3): x and y relative to the tracking ROI, scaled to [-1, 1]
    over the ROI, and a visibility mask (1 where the point is alive, visible and finite).
    "pos_disp" (C = 5) adds each point's displacement since its first alive step, in the same
    units, before the mask. "pos_vel" (C = 5) adds instead each step's displacement (from the
    step before, where the point is alive at both; else 0) times VEL_SCALE. Entries of points
    that are not alive are 0; the mask says so. "pos_fill" (C = 3) is "pos" with each point,
    once seeded, carried on after it is lost by the mean step of its alive grid neighbours
    (`fill_lost`), so only the mask says which points the tracker holds.
    """
    pts = result.points.astype(np.float32)  # 2 T R N
    alive = result.visible & np.isfinite(pts).all(axis=0)  # T R N
    x, y, w, h = (float(v) for v in result.roi)
    if w <= 0 or h <= 0:
        w, h = float(meta.width), float(meta.height)
        x = y = 0.0
    xn = (pts[0] - x) / w * 2.0 - 1.0
    yn = (pts[1] - y) / h * 2.0 - 1.0
    chans = [xn, yn]
    keep = alive
    if features == "pos_fill":
        xn, yn = fill_lost(np.stack([xn, yn]), alive)
        chans, keep = [xn, yn], np.isfinite(xn)
    elif features == "pos_disp":
        chans += list(_displacement(np.stack([xn, yn]), alive))
    elif features == "pos_vel":
        chans += list(_velocity(np.stack([xn, yn]), alive))
    elif features != "pos":
        raise GmvhError(None, f"unknown track features {features!r} (choose from {FEATURES})")
    out = np.stack([*chans, alive.astype(np.float32)])
    out[:-1][:, ~keep] = 0.0
    return out.astype(np.float32)


FILL_REACH = 2  # "pos_fill": a lost point follows the alive points within 2 rows and columns


def fill_lost(pos: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """pos [2, T, R, N] with each point from its first alive step on: where it is alive its own
    position; after, the step before's plus the mean step of the points within FILL_REACH grid
    rows and columns alive at both steps (of all alive points where none is near; held where
    none is alive). NaN before a point's first alive step."""
    t_n = pos.shape[1]
    out = np.full_like(pos, np.nan)
    seen = np.zeros(alive.shape[1:], dtype=bool)
    k = 2 * FILL_REACH + 1
    for t in range(t_n):
        cur = np.where(alive[t][None], pos[:, t], np.nan)
        if t > 0:
            both = alive[t] & alive[t - 1]
            step = np.where(both[None], pos[:, t] - pos[:, t - 1], 0.0)
            near_n = _box_sum(both.astype(np.float64), k)
            near = np.stack([_box_sum(step[c], k) for c in range(2)])
            overall = step.sum(axis=(1, 2)) / max(int(both.sum()), 1)  # 2
            mean = np.where(near_n[None] > 0, near / np.maximum(near_n, 1)[None],
                            overall[:, None, None])  # fmt: skip
            carried = out[:, t - 1] + mean
            cur = np.where(alive[t][None] | ~seen[None], cur, carried)
        seen |= alive[t]
        out[:, t] = cur
    return out


def _box_sum(a: np.ndarray, k: int) -> np.ndarray:
    """a [R, N] summed over the k x k window around each entry (zero beyond the edges)."""
    h = k // 2
    c = np.pad(a, h).cumsum(0).cumsum(1)
    c = np.pad(c, ((1, 0), (1, 0)))
    r, n = a.shape
    return c[k:k + r, k:k + n] - c[:r, k:k + n] - c[k:k + r, :n] + c[:r, :n]  # fmt: skip


# "pos_vel"'s factor on a step's displacement: an LK point of the 20-clip study moves 0.006 ROI
# units a step (sd over its test clips' alive steps; the ROI is 2 wide), its position's sd is
# 0.5: x100 brings the two to one order for the first convolution
VEL_SCALE = 100.0


def _velocity(pos: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """pos [2, T, R, N]: each step's displacement from the step before, times VEL_SCALE, where
    the point is alive at both steps (0 elsewhere, and at the first step)."""
    both = alive[1:] & alive[:-1]  # T-1 R N
    out = np.zeros_like(pos)
    out[:, 1:] = np.where(both[None], (pos[:, 1:] - pos[:, :-1]) * VEL_SCALE, 0.0)
    return out


def _displacement(pos: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """pos [2, T, R, N] minus each point's position at its first alive step."""
    first = np.argmax(alive, axis=0)  # R N (0 where never alive: masked anyway)
    start = np.take_along_axis(pos, first[None, None], axis=1)  # 2 1 R N
    return np.where(alive[None], pos - start, 0.0)


@dataclass
class Examples:
    """Model inputs of a list of clips (the same order everywhere)."""

    x: np.ndarray  # float32 [B, C, ...]: points [B, 3, T, R, N] or frames [B, 1, F, H, W]
    force: np.ndarray  # float32 [B, S] raw newtons (empty [B, 0] if not needed)
    materials: list[str]
    keys: list[str]

    def __len__(self) -> int:
        return len(self.keys)

    def subset(self, idx: np.ndarray | list[int]) -> Examples:
        idx = np.asarray(idx, dtype=int)
        return Examples(
            x=self.x[idx],
            force=self.force[idx],
            materials=[self.materials[i] for i in idx],
            keys=[self.keys[i] for i in idx],
        )


def force_span(clip: Clip, window: str, frame_index: np.ndarray | None) -> tuple[float, float]:
    """The force target's span on the force's clock (s): the phase, or ("tracked") from the
    first to the last tracked frame (`frame_index`, the tracks' video frames)."""
    m = clip.meta
    if window not in FORCE_WINDOWS:  # (any other word was read as "tracked")
        raise GmvhError(None, f"force window must be one of {', '.join(FORCE_WINDOWS)}, not "
                        f"{window!r}")  # fmt: skip
    if window == "phase":
        return m.phase_start_s, m.phase_end_s
    if frame_index is None or len(frame_index) < 2:
        raise GmvhError(clip.path, "the force window 'tracked' needs the clip's tracked frames")
    first, last = (float(frame_index[0]), float(frame_index[-1]))
    if not (math.isfinite(first) and math.isfinite(last) and last > first):
        raise GmvhError(clip.path, f"tracked frames must rise from the first to the last, not "
                        f"{first:g} .. {last:g}")  # fmt: skip
    t0 = m.video_start_s + float(frame_index[0]) / m.fps
    t1 = m.video_start_s + float(frame_index[-1]) / m.fps
    # (`gmvh track` keeps its steps inside the phase; tracks made otherwise, as a workbench
    # re-tracking of another stride, are read within it, where the force is recorded)
    return max(t0, m.phase_start_s), min(t1, m.phase_end_s)


def target_force(
    clip: Clip, n: int, window: str = "phase", frame_index: np.ndarray | None = None
) -> np.ndarray:
    """The clip's resultant force over its force window (`force_span`), `n` samples (N).
    `clip`: a loaded clip or its folder."""
    if not isinstance(clip, Clip):
        clip = load_clip(clip)
    t0, t1 = force_span(clip, window, frame_index)
    try:
        return clip.load_force().resample(t0, t1, n)
    except GmvhError as exc:
        raise GmvhError(clip.force_path, exc.problem) from None


def tracked_frame_index(tracks_root: str | Path, clip: Clip) -> np.ndarray:
    """The video frames a clip's tracks were tracked at (their `frame_index`), read alone."""
    path = tracks_path(tracks_root, clip.material, clip.clip_id)
    try:
        with np.load(path, allow_pickle=False) as z:
            return np.asarray(z["frame_index"])
    except FileNotFoundError:
        raise GmvhError(
            path,
            "no tracks of this clip: the force window 'tracked' reads its "
            "tracked frames (track it, or train with force_window 'phase')",
        ) from None
    except NPZ_ERRORS as exc:  # (a cut file: zipfile.BadZipFile)
        raise GmvhError(path, f"unreadable tracks ({exc})") from None


def window_frames(tracks_root: str | Path | None, clip: Clip, window: str) -> np.ndarray | None:
    """The tracked frames a force window needs (None for the phase): the clip's tracks'
    `frame_index` in `tracks_root`, which "tracked" needs."""
    if window == "phase":
        return None
    if not tracks_root:
        raise GmvhError(clip.path, "the force window 'tracked' reads the clip's tracked frames: "
                        "give the run's tracks folder")  # fmt: skip
    return tracked_frame_index(tracks_root, clip)


def _clip_force(
    clip: Clip, n: int, window: str = "phase", frame_index: np.ndarray | None = None
) -> np.ndarray:
    if not clip.meta.has_force:
        raise GmvhError(clip.path, "clip has no force recording; it cannot be trained on")
    f = target_force(clip, n, window, frame_index)
    if not np.isfinite(f).all():
        raise GmvhError(clip.force_path, "force has NaN or infinite values in the phase")
    return f


def load_track_input(tracks_root: str | Path, clip: Clip, features: str = "pos") -> np.ndarray:
    """One clip's featurized tracks [C, T, R, N]."""
    return _track_input(tracks_root, clip, features)[0]


def _track_input(
    tracks_root: str | Path, clip: Clip, features: str
) -> tuple[np.ndarray, np.ndarray]:
    """One clip's featurized tracks [C, T, R, N] and their video frames [T]."""
    path = tracks_path(tracks_root, clip.material, clip.clip_id)
    result = TrackResult.load(path)
    result.check_fits(clip.meta, path, clip.path)
    return featurize_tracks(result, clip.meta, features), np.asarray(result.frame_index)


def load_examples(
    data_root: str | Path,
    tracks_root: str | Path,
    keys: list[str],
    need_force: bool = True,
    force_samples: int = 405,
    expect_shape: tuple[int, ...] | None = None,
    features: str = "pos",
    force_window: str = "phase",
) -> Examples:
    """Featurized tracks of `keys` (+ raw forces over `force_window`): x [B, 3, T, R, N],
    force [B, S]."""
    if not keys:
        raise GmvhError(data_root, "no clips to load (an empty part of the split)")
    dataset = load_dataset(data_root)
    xs: list[np.ndarray] = []
    forces: list[np.ndarray] = []
    where: list[Path] = []
    for key in tqdm(keys, desc="tracks", unit="clip", disable=hidden(len(keys) < 50)):
        clip = dataset.clip(key)
        x, frame_index = _track_input(tracks_root, clip, features)
        xs.append(x)
        where.append(tracks_path(tracks_root, clip.material, clip.clip_id))
        if expect_shape is not None and xs[-1].shape != tuple(expect_shape):
            raise GmvhError(where[-1], f"tracks have shape {xs[-1].shape[1:]} (T, R, N), the "
                            f"model's {tuple(expect_shape)[1:]}")  # fmt: skip
        forces.append(_clip_force(clip, force_samples, force_window, frame_index)
                      if need_force else np.zeros(0, np.float32))  # fmt: skip
    _check_one_shape(xs, where)
    return _stack(xs, forces, keys)


def _check_one_shape(xs: list[np.ndarray], where: list[Path]) -> None:
    """GmvhError naming the first clip whose tracks are not of the most common shape (the odd
    one out, whichever order the clips were read in)."""
    shapes = Counter(x.shape for x in xs)
    if len(shapes) < 2:
        return
    common = shapes.most_common(1)[0][0]
    odd = [i for i, x in enumerate(xs) if x.shape != common]
    more = f" (and {len(odd) - 1} more clips)" if len(odd) > 1 else ""
    raise GmvhError(where[odd[0]], f"tracks have shape {xs[odd[0]].shape[1:]} (T, R, N), the "
                    f"other {len(xs) - len(odd)} clips {common[1:]}{more}: track the data set "
                    "with one grid and steps")  # fmt: skip


def _stack(xs: list[np.ndarray], forces: list[np.ndarray], keys: list[str]) -> Examples:
    if not xs:
        raise GmvhError(None, "no clips to load")
    return Examples(
        x=np.stack(xs).astype(np.float32),
        force=np.stack(forces).astype(np.float32),
        materials=[k.split("/")[0] for k in keys],
        keys=list(keys),
    )


_DIGESTS: dict[tuple[str, int, int], str] = {}  # (path, size, mtime) -> SHA-1, per process


DIGEST_BLOCK = 1 << 20  # bytes read at each of the start, middle and end of a video


def _file_digest(path: Path) -> str:
    """SHA-1 of a file's size and of its first, middle and last MiB (once per process while
    its size and time stay): what tells two encodings apart, without reading gigabytes of
    video on every process that finds its frames cached."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _DIGESTS:
        h = hashlib.sha1(str(st.st_size).encode())
        with open(path, "rb") as f:
            for at in sorted({0, max(0, st.st_size // 2 - DIGEST_BLOCK // 2),
                              max(0, st.st_size - DIGEST_BLOCK)}):  # fmt: skip
                f.seek(at)
                h.update(f.read(DIGEST_BLOCK))
        _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]


def clip_frames(
    clip: Clip, frames: int, width: int, height: int, cache_dir: str | Path
) -> np.ndarray:
    """`frames` gray frames evenly spaced over the phase, area-downsampled: uint8 [F, H, W].

    The first is the phase's first frame (the IF input). Cached atomically per clip under
    `cache_dir/<material>/<clip>/frames_<F>x<W>x<H>_<tag>.npz` so a video is decoded once;
    the tag hashes the phase frames and the video file (`_file_digest`), so two data sets'
    clips of one name, or a clip ingested again, never share frames, while a copied study's
    clips do (the tag used to hash the data set's path and the file's time, which a copy
    changes).
    """
    import cv2

    from gmvh_core.video import iter_frames

    first, stop = clip.meta.phase_frames()
    digest = _file_digest(clip.video_path) if clip.video_path.is_file() else ""
    tag = hashlib.sha1(f"{first}-{stop}-{digest}".encode()).hexdigest()[:12]
    name = f"frames_{frames}x{width}x{height}_{tag}.npz"
    cache = Path(cache_dir) / clip.material / clip.clip_id / name
    if cache.is_file():
        try:  # a cache cut short (an interrupted run before writes were atomic) is remade
            with np.load(cache, allow_pickle=False) as z:
                arr: np.ndarray = z["frames"]
            if arr.shape == (frames, height, width):
                return arr
        except NPZ_ERRORS:
            pass
    if stop <= first:
        raise GmvhError(clip.path / "meta.json", "the constant-velocity phase holds no frames")
    want = np.unique(np.linspace(first, stop - 1, frames).round().astype(int))
    wanted = set(want.tolist())
    got: dict[int, np.ndarray] = {}
    for i, fr in enumerate(iter_frames(clip.video_path, first, stop, gray=True), start=first):
        if i in wanted:
            got[i] = cv2.resize(fr, (width, height), interpolation=cv2.INTER_AREA)
    if not got:
        raise GmvhError(clip.video_path, "no frames decoded in the phase")
    idx = np.linspace(first, stop - 1, frames).round().astype(int)
    last = got[max(got)]
    arr = np.stack([got.get(int(i), last) for i in idx]).astype(np.uint8)
    atomic_save_npz(cache, frames=arr)
    return arr


def load_frame_examples(
    data_root: str | Path,
    keys: list[str],
    frames: int,
    width: int,
    height: int,
    cache_dir: str | Path,
    need_force: bool = True,
    force_samples: int = 405,
    first_only: bool = False,
    force_window: str = "phase",
    tracks_root: str | Path | None = None,
) -> Examples:
    """Downsampled video of `keys`: x [B, 1, F, H, W] in [-1, 1] (F = 1 if `first_only`);
    the force over `force_window` (for "tracked", the tracked frames of `tracks_root`'s tracks:
    the same target as the points model's)."""
    dataset = load_dataset(data_root)
    xs: list[np.ndarray] = []
    forces: list[np.ndarray] = []
    for key in tqdm(keys, desc="frames", unit="clip", disable=hidden(len(keys) < 20)):
        clip = dataset.clip(key)
        arr = clip_frames(clip, frames, width, height, cache_dir)
        arr = arr[:1] if first_only else arr
        xs.append((arr.astype(np.float32) / 127.5 - 1.0)[None])
        if not need_force:
            forces.append(np.zeros(0, np.float32))
            continue
        frames_at = window_frames(tracks_root, clip, force_window)
        forces.append(_clip_force(clip, force_samples, force_window, frames_at))
    return _stack(xs, forces, keys)
