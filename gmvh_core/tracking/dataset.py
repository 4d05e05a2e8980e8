"""`track_dataset`: every clip of a data set -> `TRACKS/<material>/<clip>/`, cached by config."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.errors import FULL, GmvhError
from gmvh_core.io import (
    NPZ_ERRORS,
    atomic_dir,
    atomic_write_json,
    check_out_folder,
    held_by,
    json_loads,
    read_json,
    remove_leftovers,
    removed_if_unfinished,
    writing,
)
from gmvh_core.parallel import map_tasks
from gmvh_core.provenance import code_provenance, provenance
from gmvh_core.recording import (
    FPS_TOLERANCE,
    META_NAME,
    VIDEO_NAME,
    VIEW_TOLERANCE,
    Clip,
    check_roi,
    check_video_of,
    clip_meta_paths,
    load_clip,
    load_dataset,
    same_recordings,
    unfinished_note,
)
from gmvh_core.tracking.config import TrackConfig, checked
from gmvh_core.tracking.core import (
    INPUTS_VERSION,
    cache_key,
    same_inputs,
    track_clip,
    truth_like,
)
from gmvh_core.tracking.grid import check_grid_fits, checked_roi, resolve_roi, tracked_frames
from gmvh_core.tracking.quality import FAIL_COVERAGE, FAIL_LOST_FRACTION, THRESHOLDS_PX, diagnose
from gmvh_core.tracking.result import QUALITY_NAME, TRACKS_NAME, TrackResult, tracks_path

log = logging.getLogger(__name__)
CONFIG_NAME, SUMMARY_NAME = "tracking.json", "summary.json"


@dataclass(frozen=True)
class ClipTask:
    """One clip to track (plain data, so it can travel to a worker process)."""

    clip_path: str  # the clip folder
    out_path: str  # its tracks.npz
    config: dict[str, Any]  # TrackConfig as JSON
    roi: tuple[int, int, int, int] | None  # explicit ROI, or None for the clip's own


def cached_meta(path: Path) -> dict[str, Any] | None:
    """The config a tracks.npz keeps (None: absent or unreadable)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json_loads(str(z["config_json"]))
    except NPZ_ERRORS:
        return None
    return meta if isinstance(meta, dict) else None


def cached_key(path: Path) -> tuple[str | None, str | None]:
    """The cache key and input fingerprint stored in a tracks.npz ((None, None): absent or
    unreadable; an older file has no fingerprint)."""
    meta = cached_meta(path)
    if meta is None:
        return None, None
    return meta.get("key"), meta.get("inputs")


def _cached_quality(out: Path, config: TrackConfig) -> dict[str, Any] | None:
    """The diagnostics of cached tracks whose key matches, or None (tracked again, said) when
    the tracks or their quality.json do not load, or hold another shape than config gives."""
    try:
        result = TrackResult.load(out)
        want = (2, config.steps, config.n_rows, config.grid_cols)
        if result.shape != want:
            raise GmvhError(out, f"holds tracks of shape {result.shape}, not {want}")
        quality = read_json(out.parent / QUALITY_NAME)
        if not isinstance(quality, dict):
            raise GmvhError(out.parent / QUALITY_NAME, "not a JSON object")
    except GmvhError as exc:
        log.warning("%s: tracking it again", exc)
        return None
    return quality


def _changed_since(clip_dir: Path, tracks: Path) -> bool:
    """Whether a clip's meta.json or video is newer than its tracks file (False where one of
    them is not there)."""
    try:
        made = tracks.stat().st_mtime
        return max((clip_dir / n).stat().st_mtime for n in (META_NAME, VIDEO_NAME)) > made
    except OSError:
        return False


def _mark_checked(path: Path, clip: Any) -> None:
    """Tracks found to be of their clip's recording (its fingerprint) but older than its files
    (a data set copied after its tracks) take the time now: `fingerprints_agree` hashed such a
    clip at every check (5-10 s a training on 1,500 clips)."""
    if _changed_since(clip.path, path):
        with contextlib.suppress(OSError):  # (a read-only tracks folder: hashed next time)
            os.utime(path)


def track_one(task: ClipTask) -> dict[str, Any]:
    """Track one clip unless cached; its diagnostics (with truth errors on synthetic clips)."""
    try:
        clip = load_clip(task.clip_path, check_video=False)
        config = TrackConfig.from_json(task.config)
        out = Path(task.out_path)
        row = {"material": clip.material, "clip": clip.clip_id}
        key, inputs = cached_key(out)
        if (
            key == cache_key(config, task.roi)  # (first: the inputs are read only then)
            and inputs is not None
            and same_inputs(inputs, clip)
        ):
            quality = _cached_quality(out, config)
            if quality is not None:
                _mark_checked(out, clip)
                return {**row, "cached": True, "quality": quality}
        check_video_of(clip)  # (its video as meta.json says, before tracking it)
        result = track_clip(clip, config, task.roi)
        truth = None
        if config.backend != "truth" and clip.truth_path.is_file():
            truth = truth_like(clip, result)
        quality = {**diagnose(result, truth), "provenance": code_provenance()}
        with atomic_dir(out.parent) as tmp:
            result.save(tmp / TRACKS_NAME)
            atomic_write_json(tmp / QUALITY_NAME, quality)
        return {**row, "cached": False, "quality": quality}
    except GmvhError as exc:  # GmvhError does not pickle; carry it back as text
        return {"error": [exc.where, exc.problem]}
    except OSError as exc:  # a file system problem: one line under either executor
        if exc.errno in FULL:  # a full disk: every clip after would fail the same, stop now
            raise
        return {"error": [exc.filename, exc.strerror or str(exc)]}


def track_dataset(
    data_root: str | Path,
    tracks_root: str | Path,
    config: TrackConfig,
    workers: int = 1,
    executor: str = "process",
    materials: Iterable[str] | None = None,
    max_clips: int | None = None,
    roi: tuple[int, int, int, int] | None = None,
) -> dict[str, Any]:
    """Track every clip (skipping cached ones); the per-material summary, also in summary.json.
    One command at a time writes a tracks folder (io.writing)."""
    with writing(tracks_root, "gmvh track"):
        return _track_dataset(
            data_root, tracks_root, config, workers, executor, materials, max_clips, roi
        )


def _track_dataset(
    data_root: str | Path,
    tracks_root: str | Path,
    config: TrackConfig,
    workers: int,
    executor: str,
    materials: Iterable[str] | None,
    max_clips: int | None,
    roi: tuple[int, int, int, int] | None,
) -> dict[str, Any]:
    config, roi = checked(config), checked_roi(roi)
    check_out_folder(tracks_root, CONFIG_NAME, [data_root])  # (--out DATA: before the look,
    # which would find this command's own hold on it)
    if left := remove_leftovers(tracks_root, depth=3):  # (held: none of another command's)
        log.info("%s: removed %d temporary file(s) of a track that was killed", tracks_root, left)
    writer = held_by(data_root)
    if writer is not None:  # (what it has not finished yet is not there to track)
        log.warning("%s: %s is writing this data set now: only its finished clips are "
                    "tracked (track it again when it ends)", data_root, writer)  # fmt: skip
    elif (note := unfinished_note(data_root)) is not None:
        log.warning("%s", note)
    if config.backend == "cotracker":
        from gmvh_core.tracking.cotracker import check_available

        check_available(config)
    ds = load_dataset(data_root, materials=materials)
    clips = ds.clips[:max_clips] if max_clips is not None else ds.clips
    if roi is not None:  # (before any work: each clip's worker said it, one line each)
        _check_roi_fits(roi, clips)
    if config.backend == "truth" and (bare := [c for c in clips if not c.truth_path.is_file()]):
        raise GmvhError(data_root, "--backend truth needs the simulator's ground truth: "
                        f"{len(bare)} of the {len(clips)} clips have no truth.npz (e.g. "
                        f"{bare[0].key}; only synthetic clips have it)")  # fmt: skip
    root = Path(tracks_root)
    record = {
        "format_version": RECORD_VERSION,
        "config": config.to_json(),
        "key": cache_key(config, roi),
        "roi": roi,
        "data": str(Path(data_root).resolve()),
        "provenance": provenance(),
    }
    _check_same_settings(root, record)
    for line in mixed_clips(clips, config):
        log.warning("%s", line)
    # (one whose meta.json was wrong was found as its turn came, the clips before it tracked
    # into a new folder; about 10 ms a clip, from the headers: of the clips with no tracks
    # yet, as a cached clip's video is not read, and one changed since is checked as it comes)
    fresh = [c for c in clips if not tracks_path(root, c.material, c.clip_id).is_file()]
    _check_videos(fresh)
    _check_plans(fresh, config, roi)  # (each clip's worker said it, one ERROR line each)
    tasks = [  # absolute paths: a Ray worker on another node starts in another folder
        ClipTask(
            str(c.path.resolve()),
            str(tracks_path(root.resolve(), c.material, c.clip_id)),
            config.to_json(),
            roi,
        )
        for c in clips
    ]
    reached = {c.material for c in clips}
    before = _summary_of(root)
    kept = {m: e for m, e in before.items() if m not in reached}  # (keep their rows)
    try:
        with removed_if_unfinished(root, lambda d: any(d.rglob(TRACKS_NAME))):  # none tracked
            atomic_write_json(root / CONFIG_NAME, record)
            (root / SUMMARY_NAME).unlink(missing_ok=True)  # rewritten once every clip is done
            rows = map_tasks(track_one, tasks, workers=workers, executor=executor, desc="track")
            kept |= untouched(before, rows, tasks, [c.material for c in clips])  # (if one fails)
            errors = [r["error"] for r in rows if "error" in r]
            for where, problem in errors[1:]:  # the first is the command's own error line
                log.error("%s", problem if where is None else f"{where}: {problem}")
            if errors:
                more = f" (+{len(errors) - 1} more)" * (len(errors) > 1)
                raise GmvhError(errors[0][0], errors[0][1] + more)
    except BaseException:  # the materials this run did not reach are still summed up
        if kept and root.is_dir():
            atomic_write_json(root / SUMMARY_NAME, {"materials": dict(sorted(kept.items())),
                                                    "provenance": provenance()})  # fmt: skip
        raise
    summary = summarize(rows)
    written = {**summary, "materials": dict(sorted({**kept, **summary["materials"]}.items())),
               "provenance": provenance()}  # fmt: skip
    atomic_write_json(root / SUMMARY_NAME, written)  # (the table printed is this run's)
    return summary


def _check_videos(clips: list[Clip]) -> None:
    """Each clip's video as its meta.json says (size, frames, frame rate), before any clip is
    tracked: GmvhError naming the first one that is not (and how many more)."""
    errors = []
    for clip in clips:
        try:
            check_video_of(clip)
        except GmvhError as exc:
            errors.append((clip.key, exc))
    _raise_first(errors)


def _raise_first(errors: list[tuple[str, GmvhError]], named: int = 5) -> None:
    """One GmvhError: the first clip's, then the other clips it holds for too (up to `named`
    of them by name, the rest counted)."""
    if not errors:
        return
    first, others = errors[0][1], [key for key, _ in errors[1:]]
    if others:
        listed = ", ".join(others[:named]) + (
            f" and {len(others) - named} more" if len(others) > named else ""
        )
        more = f" (+{len(others)} more: {listed})"
    else:
        more = ""
    raise GmvhError(first.where, f"{first.problem}{more}")


def _check_plans(clips: list[Clip], config: TrackConfig, roi: tuple[int, int, int, int] | None):
    """The tracked frames and the grid of each clip, from its meta.json alone, before any clip
    is tracked: GmvhError naming the first one that does not fit (and how many more)."""
    errors = []
    for clip in clips:
        try:
            tracked_frames(clip, config)
            box = resolve_roi(clip, config, roi)
            check_grid_fits(box, config.entry_edge or clip.meta.entry_edge, config, clip.video_path,
                            clip)  # fmt: skip
        except GmvhError as exc:
            errors.append((clip.key, exc))
    _raise_first(errors)


def _check_roi_fits(roi: tuple[int, int, int, int], clips: list[Clip]) -> None:
    """GmvhError naming the first clip whose frame `--roi` does not fit, and how many more."""
    bad = []
    for c in clips:
        try:
            check_roi(roi, c.meta.width, c.meta.height, c.path / META_NAME)
        except GmvhError as exc:
            bad.append(exc)
    if bad:
        more = f" (and {len(bad) - 1} more of the {len(clips)} clips)" if len(bad) > 1 else ""
        raise GmvhError(None, f"--roi: {bad[0]}{more}")


def _summary_of(root: Path) -> dict[str, Any]:
    """The materials of an earlier summary.json of this tracks folder ({} when none)."""
    try:
        old = read_json(root / SUMMARY_NAME) if (root / SUMMARY_NAME).is_file() else {}
    except GmvhError:
        return {}
    mats = old.get("materials") if isinstance(old, dict) else None
    return dict(mats) if isinstance(mats, dict) else {}


def mixed_clips(clips: list[Clip], config: TrackConfig) -> list[str]:
    """Clips unlike the data set's commonest frame rate or frame size: a tracked step of
    `frame_stride` frames spans another time there, and grains another number of pixels, so
    a model trained on these tracks reads them as other motion or another size. One line per
    kind, naming up to 3 of the clips."""
    if not clips:
        return []
    rates = [float(c.meta.fps) for c in clips]
    sides = [float(max(c.meta.width, c.meta.height)) for c in clips]
    lines: list[str] = []
    for values, tol, unit, why in (
        (rates, FPS_TOLERANCE, "fps", f"with --frame-stride {config.frame_stride} a tracked "
         "step spans another time there (re-encode them at the common rate, e.g. `ffmpeg -i IN "
         "-r RATE OUT.mp4`, and ingest them again; at a whole multiple n of it, track them "
         "apart with --frame-stride n)"),
        (sides, VIEW_TOLERANCE, "px longest side", "grains span another number of pixels "
         "there, which a model reads as another size (ingest them with --max-side set to the "
         "common side)"),
    ):  # fmt: skip
        common = max(set(values), key=values.count)
        odd = [(c, v) for c, v in zip(clips, values, strict=True) if abs(v / common - 1) > tol]
        if odd:
            named = ", ".join(f"{c.key} ({v:g} {unit})" for c, v in odd[:3])
            more = f" and {len(odd) - 3} more" if len(odd) > 3 else ""
            lines.append(f"{len(odd)} of {len(clips)} clips are unlike the commonest {common:g} "
                         f"{unit}: {named}{more}; {why}")  # fmt: skip
    return lines


def made_for_verdict(made_for: Any, data: str | Path) -> str:
    """How tracks made for the data set `made_for` (tracking.json's "data") stand to the data
    set `data`: "same" (that folder, or none recorded), "gone" (that folder is not there: the
    pair moved or copied to another machine; taken as `data`'s), "copy" (it holds the same
    recordings) or "other"."""
    if not made_for or Path(str(made_for)).resolve() == Path(data).resolve():
        return "same"
    if not Path(str(made_for)).is_dir():
        return "gone"
    return "copy" if same_recordings(str(made_for), data) else "other"


def tracks_verdict(
    tracks_root: str | Path, made_for: Any, data: str | Path
) -> tuple[str, str | None]:
    """`made_for_verdict`, corrected by the clips' own fingerprints where the tracks keep
    them. Tracks whose recorded data set is gone are a "mismatch" (with the first clip that
    is not) when one of the first 5 clips' tracks, or a clip's changed since its tracks, was
    made from another recording (another seed's tracks were taken for a moved data set's),
    and a "copy" when those agree; tracks of `data` itself, or of a folder of the same
    recordings, are a "mismatch" so too (the folder made again in place). Tracks whose
    recorded data set is another folder, holding other recordings, are a "copy" only when
    every tracked clip's fingerprint is `data`'s (a correct copy was refused once other data
    lay at the old path): each video is read then, in this case alone."""
    return corrected_verdict(made_for_verdict(made_for, data), tracks_root, data)


def corrected_verdict(
    verdict: str, tracks_root: str | Path, data: str | Path
) -> tuple[str, str | None]:
    """`tracks_verdict` of the path's `verdict` (`made_for_verdict`) already made. Tracks of
    the folder given, or of one holding the same recordings, are a "mismatch" too where a
    sampled or changed clip's fingerprint is not theirs (the folder made again in place)."""
    agree = fingerprints_agree(tracks_root, data, sample=None if verdict == "other" else 5)
    if isinstance(agree, str) and verdict != "other":
        return "mismatch", agree
    if agree is True and verdict in ("gone", "other"):
        return "copy", None
    return verdict, None


def other_recordings(data: str | Path, clip: str | None) -> str:
    return (f"these tracks were made from other recordings than {Path(data)}'s (e.g. {clip}: "
            "its meta.json or video differ from what was tracked): give the tracks of that data "
            "set (gmvh track DATA --out TRACKS; into this tracks folder, it tracks again only "
            "the clips that changed)")  # fmt: skip


def fingerprints_agree(
    tracks_root: str | Path, data_root: str | Path, sample: int | None = 5
) -> bool | str | None:
    """Whether the tracks of the first `sample` clips of `data_root` that have tracks, and of
    every clip whose meta.json or video is newer than its tracks file (None: of every one,
    each of which must keep a fingerprint), were made from those clips' recordings, by the
    fingerprint each tracks file keeps of its clip's meta.json and video (`clip_inputs`):
    True, the first clip whose tracks were not, or None where none of them has tracks with a
    fingerprint (older tracks), or with `sample` None one has none. Only those clips are
    hashed (about 7 ms a 2.4 MB video here; training asks once a fold): the changed ones
    catch a data set made again in place or a clip ingested again with --overwrite."""
    checked = 0
    for meta_path in clip_meta_paths(Path(data_root)):
        clip_dir = meta_path.parent
        key = clip_dir.relative_to(data_root).as_posix()
        path = tracks_path(tracks_root, *key.split("/", 1))
        if sample is not None and checked >= sample and not _changed_since(clip_dir, path):
            continue
        if not path.is_file():
            continue
        meta = cached_meta(path) or {}
        kept = meta.get("inputs")
        if not isinstance(kept, str) or not kept:  # (older tracks, or a crafted entry)
            if sample is None:
                return None
            continue
        try:
            same = same_inputs(kept, load_clip(clip_dir, check_video=False))
        except (GmvhError, OSError):
            continue  # (an unreadable clip is the loader's to name)
        if not same and sample is not None and meta.get("inputs_version") != INPUTS_VERSION:
            return None  # (its fingerprint holds the clip's provenance: a data set made again
            # by a newer gmvh, the same recordings, reads as another: the path decides)
        if not same:
            return key
        checked += 1
    return True if checked else None


RECORD_VERSION = 1  # tracking.json's format_version


def read_record(path: Path) -> dict[str, Any]:
    """A tracks folder's tracking.json: a JSON object of this format version (one of version
    99 was read as this gmvh's, and tracked into)."""
    rec = read_json(path)
    if not isinstance(rec, dict):
        raise GmvhError(path, "not a tracks folder's tracking.json (not a JSON object)")
    version = rec.get("format_version", RECORD_VERSION)  # (hand-made ones may lack it)
    if version != RECORD_VERSION:
        raise GmvhError(path, f"format version {version!r} is not supported (this gmvh reads "
                        f"version {RECORD_VERSION})")  # fmt: skip
    return rec


def check_tracks_of(tracks_root: str | Path, data_root: str | Path) -> None:
    """Tracks are read by clip name: a tracks folder made for another data set (its
    tracking.json names the data set it tracked, and that folder is still there) would give
    another clip's motion. One whose data set has gone from that path (the pair moved or
    copied to another machine) is taken, with a warning."""
    path = Path(tracks_root) / CONFIG_NAME
    if not path.is_file():
        return  # (an older or hand-made tracks folder: nothing to check against)
    rec = read_record(path)
    made_for = rec.get("data")
    verdict, clip = tracks_verdict(tracks_root, made_for, data_root)
    if verdict == "mismatch":
        raise GmvhError(tracks_root, other_recordings(data_root, clip))
    if verdict == "gone":
        log.warning("%s: made for the data set %s, which is not there; read as the tracks "
                    "of %s (matched by clip name)", tracks_root, made_for, data_root)  # fmt: skip
    elif verdict == "copy":
        log.info("%s: made for the data set %s, of the same recordings as %s (a copy): read "
                 "as its tracks", tracks_root, made_for, data_root)  # fmt: skip
    if verdict != "other":
        return
    raise GmvhError(
        tracks_root, f"these tracks are of the data set {made_for}, not {Path(data_root)}: "
        "give the tracks of that data set (gmvh track DATA --out TRACKS)",
    )  # fmt: skip


def same_tracks(a: str | Path, b: str | Path) -> bool:
    """Whether tracks folders `a` and `b` are one copied from the other: made with the same
    settings (tracking.json's key) of data sets that hold the same recordings, or of the same
    data set."""
    try:
        rec_a, rec_b = read_json(Path(a) / CONFIG_NAME), read_json(Path(b) / CONFIG_NAME)
    except GmvhError:
        return False
    if not (isinstance(rec_a, dict) and isinstance(rec_b, dict)):
        return False
    if rec_a.get("key") is None or rec_a.get("key") != rec_b.get("key"):
        return False
    data_a, data_b = rec_a.get("data"), rec_b.get("data")
    if not (isinstance(data_a, str) and isinstance(data_b, str)):
        return False
    return data_a == data_b or (
        Path(data_a).is_dir() and Path(data_b).is_dir() and same_recordings(data_a, data_b)
    )


def _check_same_settings(root: Path, record: dict[str, Any]) -> None:
    """A TRACKS folder holds the tracks of one data set under one setting (config and --roi):
    another setting or data set would leave clips it does not reach (--material, --max-clips)
    with the old tracks under a tracking.json that names the new."""
    path = root / CONFIG_NAME
    if not path.is_file():
        return
    old = read_record(path)
    if old.get("key") != record["key"]:
        was: dict[str, Any] = old["config"] if isinstance(old.get("config"), dict) else {}
        why = ("; CoTracker tracks made before gmvh recorded the checkpoint's SHA-1 are other "
               "settings" if was.get("backend") == "cotracker"
               and was.get("cotracker_weights") is None else "")  # fmt: skip
        raise GmvhError(
            path, f"these tracks were made with other settings (config or --roi){why}: give "
            "another --out, or remove the folder to track it again",
        )  # fmt: skip
    made_for = old.get("data")
    by_path = made_for_verdict(made_for, record["data"])
    verdict, _ = corrected_verdict(by_path, root, record["data"])  # (a copy: taken)
    if verdict == "mismatch":  # (it tracks the changed clips it reaches again: the recorded
        verdict = by_path  # path decides, as before)
    if verdict == "gone":
        log.warning("%s: made for the data set %s, which is not there (moved?): the tracks "
                    "are taken as %s's, matched by clip name", path, made_for,
                    record["data"])  # fmt: skip
    elif verdict == "copy":
        log.info("%s: made for the data set %s, of the same recordings as %s (a copy): the "
                 "tracks are taken as the copy's", path, made_for, record["data"])  # fmt: skip
    elif verdict == "other":
        raise GmvhError(
            path, f"these tracks are of the data set {old['data']}, not {record['data']}: give "
            "another --out",
        )  # fmt: skip


def _mean(values: list[Any]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def untouched(
    before: dict[str, Any], rows: list[dict[str, Any]], tasks: list[ClipTask], materials: list[str]
) -> dict[str, Any]:
    """The summary rows `before` of the materials this run changed no tracks of: each of their
    clips cached, or failed with its earlier tracks still there (a resume that stopped on one
    clip's missing video dropped the summary of tracks it had not touched)."""
    changed = {
        m
        for r, task, m in zip(rows, tasks, materials, strict=True)
        if ("error" in r and not Path(task.out_path).is_file())
        or ("error" not in r and not r["cached"])
    }
    return {m: e for m, e in before.items() if m not in changed}


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-material table of the clip diagnostics (means over clips; median of clip medians)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["material"], []).append(r["quality"])
    table: dict[str, Any] = {}
    for mat, qs in sorted(by.items()):
        entry: dict[str, Any] = {
            "clips": len(qs),
            "failed": sum(bool(q["failed"]) for q in qs),
            "mean_alive": _mean([q["mean_alive"] for q in qs]),
            "lost_fraction": _mean([q["lost_fraction"] for q in qs]),
            "coverage": _mean([q["coverage"] for q in qs]),
            "median_fb_error_px": _mean([q["median_fb_error_px"] for q in qs]),
        }
        truths = [q["truth"] for q in qs if "truth" in q]
        if truths:
            meds = [t["median_error_px"] for t in truths if t["median_error_px"] is not None]
            entry["median_error_px"] = float(np.median(meds)) if meds else None
            entry["tracked_share"] = _mean([t["tracked_share"] for t in truths])
            for thr in THRESHOLDS_PX:
                entry[f"within_{thr}px"] = _mean([t[f"within_{thr}px"] for t in truths])
        table[mat] = entry
    return {
        "materials": table,
        "tracked": sum(not r["cached"] for r in rows),
        "cached": sum(bool(r["cached"]) for r in rows),
    }


def legend() -> str:
    """What the columns of `format_table` mean (printed under it)."""
    return (
        "alive: mean share of the seeded points alive; lost: share of the tracks that ended "
        f"away from the image border (over {FAIL_LOST_FRACTION}: failed); cover: mean share "
        f"of the ROI grid's cells holding a live point (under {FAIL_COVERAGE}: failed); fb_px: "
        "median forward-backward error; err_px, <Npx: median error and share within N px of "
        "the simulator's true tracks (synthetic clips only)"
    )


def format_table(summary: dict[str, Any]) -> str:
    """The per-material summary as a fixed-width text table."""
    cols = ["clips", "failed", "mean_alive", "lost_fraction", "coverage", "median_fb_error_px"]
    cols += ["median_error_px", "within_1px", "within_2px", "within_4px", "within_8px"]
    short = ["clips", "failed", "alive", "lost", "cover", "fb_px", "err_px", "<1px", "<2px"]
    short += ["<4px", "<8px"]
    mats = summary["materials"]
    width = max([len("material")] + [len(m) for m in mats])
    lines = ["material".ljust(width) + "".join(s.rjust(9) for s in short)]
    for mat, e in mats.items():
        cells = []
        for c in cols:
            v = e.get(c)
            cells.append("-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v))
        lines.append(mat.ljust(width) + "".join(c.rjust(9) for c in cells))
    return "\n".join(lines)
