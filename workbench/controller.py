"""State -> Rerun: what the workbench logs when the user changes something.

A `Workbench` listens to the `WorkbenchState`. Showing a clip starts a new Rerun recording (one
per clip view, so nothing of the previous clip lingers on the timelines); marks and the axis
pair re-log the static latent entities of the current recording at once. Re-tracking runs in a
background thread and streams the new tracks and predicted force when it is done.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import rerun as rr

from gmvh_core.errors import GmvhError
from gmvh_core.learn.data import SPLITS
from gmvh_core.presets import BOOTSTRAP_DRAWS
from gmvh_core.tracking.result import TrackResult, tracks_path
from workbench import log as L
from workbench import state as S
from workbench.sources import PairScore, RunData, fit_span, predict_force, rank_axis_pairs

logger = logging.getLogger(__name__)

APP_ID = "gmvh_workbench"
ESTIMATE_DRAWS = BOOTSTRAP_DRAWS  # bootstrap draws of an export's clip estimate
RecordingFactory = Callable[[str], rr.RecordingStream]


def tracking_failed(tracks: TrackResult) -> str | None:
    """`gmvh track`'s own quality verdict on these tracks, said when it failed (None: it did
    not): what the shown points and the estimate from them rest on."""
    from gmvh_core.tracking.quality import diagnose

    q = diagnose(tracks)
    if not q["failed"]:
        return None
    return (f"tracking failed ({', '.join(q['fail_reasons'])}): the points may not follow the "
            "grains (grains that stick in clumps, an oil film, large grains with grid points in "
            "pores, or blank, dark or blurred frames); watch the lost (yellow) points on the "
            "video, or try another ROI")  # fmt: skip


@dataclass
class Retrack:
    """Progress of the background re-tracking (read by the panel)."""

    key: str | None = None
    fraction: float = 0.0
    running: bool = False
    message: str = ""
    thread: threading.Thread | None = field(default=None, repr=False)


class Workbench:
    def __init__(self, state: S.WorkbenchState, new_recording: RecordingFactory) -> None:
        self.state = state
        self.run: RunData = state.run
        self.new_recording = new_recording
        self.rec: rr.RecordingStream | None = None
        self.tracks: dict[str, TrackResult] = {}  # re-tracked results of this session
        # clip -> (its tracks file's stamp, the folder's "failed"): read again when the file
        # changes, as the tracks are (_folder_tracks)
        self._folder_verdicts: dict[str, tuple[Any, bool]] = {}
        self._retrack_verdicts: dict[str, tuple[TrackResult, str | None]] = {}  # (tracks, note)
        self.track_names: dict[str, str] = {}  # their file names (state.retracked_name), once
        self.retrack_warnings: list[str] = []  # the session's re-trackings that are not read
        self.tracks_problems: dict[str, str] = {}  # clip -> why its tracks file is not shown
        self.ranking: list[PairScore] = []
        self.ranked_by = "run"  # "run": `gmvh embed`'s ranking; "marks": by the session's marks
        self.clip_notes: dict[str, str] = {}  # what a clip's view lacks, and why (the panel's)
        self.video_checks: dict[str, str | None] = {}  # clip -> its video's damage ("": none;
        # None: being checked)
        self._view_notes: dict[str, list[str]] = {}  # clip -> what its tracks and fit lack
        self._moved: dict[str, tuple[Any, Any]] = {}  # clip -> (re-tracking, its latent)
        self._folder_tracks: dict[str, tuple[Any, Any]] = {}  # clip -> (file stamp, tracks)
        self.clip_facts: dict[str, str] = {}  # clip -> its split and force MSE, for the panel
        self.rerank()
        self.load_retracked()
        self.retrack = Retrack()
        self.last_logged_s = 0.0  # wall time of the last log call (for the latency bench)
        # where the CoTracker checkpoint the tracks recorded is now (`--cotracker-checkpoint`)
        self.cotracker_checkpoint: str | None = None
        self.lock = threading.RLock()  # held while logging (GUI, re-tracking, export threads)
        state.listeners.append(self.on_change)

    # ---- listener ------------------------------------------------------------------------
    def on_change(self, what: str) -> None:
        with self.lock:
            if what == S.LOADED:
                self.rerank()
                self.load_retracked()
            if what in (S.CLIP, S.LOADED) or self.rec is None:
                self.show_clip()
            elif what == S.CLASSES:
                self.log_latents()  # recolour first: the ranking below may take longer
                self.rerank()
            elif what == S.AXES:
                self.log_latents()
            elif what == S.ROI:  # the panel edits the shown clip's ROI (current_key)
                key = self.current_key()
                roi = self.state.roi_for(key)
                if roi is not None:
                    L.log_roi(self.rec, roi, self.tracked_roi(key))
                    self.rec.flush()
                self._note(key)

    def current_key(self) -> str:
        key = self.state.session.clip
        if key is not None:
            return key
        keys = self.state.clip_keys()  # the first clip the picker offers
        return keys[0] if keys else self.run.dataset.clips[0].key

    # ---- logging -------------------------------------------------------------------------
    def show_clip(self) -> rr.RecordingStream:
        """A new recording holding the current clip, its tracks, forces and the latent map."""
        key = self.current_key()
        self.run.clip(key)  # an unknown key fails here, before a new recording replaces the old
        if self.rec is not None:
            self.rec.flush()
        # (a re-tracked clip's recording is named so: in the viewer's list it stood beside the
        # same clip's earlier one under the same name)
        rec = self.new_recording(f"{key} (re-tracked)" if key in self.tracks else key)
        self.rec = rec
        self.log_view(key)
        if key not in self.video_checks:  # (decoded once per clip, beside the viewing)
            self.video_checks[key] = None
            threading.Thread(target=self._check_video, args=(key,), name="gmvh-video-check",
                             daemon=True).start()  # fmt: skip
        return rec

    def video_problem(self, key: str) -> str | None:
        """What is wrong with clip `key`'s video, decoded to its end now unless already checked
        (Rerun shows a damaged video garbled, without a word): None when it decodes clean."""
        from gmvh_core.video import video_damage

        if self.video_checks.get(key) is None:
            self.video_checks[key] = video_damage(self.run.clip(key).video_path) or ""
        return self.video_checks[key] or None

    def _check_video(self, key: str) -> None:
        problem = self.video_problem(key)
        if problem is not None:
            logger.warning("%s: %s", self.run.clip(key).video_path, problem)
            with self.lock:
                self._note(key)

    def log_view(self, key: str) -> None:
        """Into the current recording: clip `key`, its session ROI, tracks, forces and the
        latent map (the live view and the export log the same)."""
        assert self.rec is not None
        L.log_clip(self.rec, self.run.clip(key))
        roi = self.state.roi_for(key)
        if roi is not None:
            L.log_roi(self.rec, roi, self.tracked_roi(key))
        self.log_tracks(key)
        self.log_latents()

    def log_tracks(self, key: str) -> None:
        assert self.rec is not None
        clip = self.run.clip(key)
        tracks = self.tracks_of(key)
        failed = None
        if tracks is not None:
            L.log_tracks(self.rec, clip, tracks)
            L.log_quality(self.rec, clip, tracks)
            failed = self._failed_note(key, tracks)
        fit, why = self.fit_of(key, tracks)
        pace = None if tracks is None or fit is None else self.step_note(clip, tracks)
        # (a failed tracking was shown as if fine)
        self._view_notes[key] = [n for n in (failed, why, pace) if n]
        self._note(key)
        self.clip_facts[key] = self._facts(key, fit)
        span = None if fit is None or tracks is None else fit_span(self.run.model, tracks, clip)
        L.log_force(self.rec, clip, fit, span)
        self.rec.flush()

    def step_note(self, clip: Any, tracks: TrackResult) -> str | None:
        """A note when a tracked step of `tracks` spans another time of the drag than the
        run's training tracks' steps (another frame stride or frame rate): the predicted force
        was drawn from tracks of stride 2 for a run of stride 1, and nothing said so."""
        from gmvh_core.analysis.estimate import FPS_TOLERANCE

        train = self._train_step_s
        if train is None or len(tracks.frame_index) < 2 or clip.meta.fps <= 0:
            return None
        step = float(tracks.frame_index[1] - tracks.frame_index[0]) / clip.meta.fps
        if abs(step / train - 1) <= FPS_TOLERANCE:
            return None
        return (f"its tracked steps span {step * 1e3:.1f} ms of the drag, the run's training "
                f"tracks' {train * 1e3:.1f} ms: the predicted force reads the motion at another "
                "speed")  # fmt: skip

    @functools.cached_property
    def _train_step_s(self) -> float | None:
        """The time (s) a step of the run's training tracks spans, or None where unknown."""
        from gmvh_core.analysis.estimate import track_config_of, training_view

        model = self.run.model
        if model is None or not hasattr(model, "split"):
            return None
        try:
            _, stride = track_config_of(model.cfg, model.split.train, model.path)
            view = training_view(model)
        except GmvhError:  # (no training tracks nor inputs.json: nothing to compare with)
            return None
        fps = (view or {}).get("fps")
        return stride / fps if isinstance(fps, int | float) and fps > 0 else None

    def _facts(self, key: str, fit: Any) -> str:
        """Which part of the run's split clip `key` is in, and its force fit's MSE (the live
        view said neither: only an export's report gave the MSE)."""
        part = next((name for name in SPLITS if key in (self.run.split.get(name) or [])), None)
        if self.run.external:  # (its name's clip in the run's split is another recording)
            facts = ["split: external (another data set than the run's)"]
        else:
            facts = [f"split: {part}" if part else "not in the run's split"]
        if fit is not None:
            true, predicted = fit
            mse = float(np.mean((np.asarray(true) - np.asarray(predicted)) ** 2))
            of = ", from the re-tracking shown" if key in self.tracks else ""
            facts.append(f"force MSE {mse:.4f} (normalized{of})")
        return "; ".join(facts)

    def tracking_failed_of(self, key: str) -> bool:
        """Whether the tracks shown for clip `key` failed `gmvh track`'s quality check: this
        session's re-tracking's verdict, else the tracks folder's (its quality.json, read once;
        the clip picker marks these clips)."""
        if key in self.tracks:
            return self._failed_note(key, self.tracks[key]) is not None
        clip = self.run.clip(key)
        stamp = self._tracks_stamp(clip)
        hit = self._folder_verdicts.get(key)
        if hit is None or hit[0] != stamp:
            hit = (stamp, self.run.folder_failed(clip))
            self._folder_verdicts[key] = hit
        return hit[1]

    def _failed_note(self, key: str, tracks: TrackResult) -> str | None:
        """`tracking_failed` of these tracks; a re-tracking's is worked out once (the clip's
        view and the picker both ask)."""
        if key not in self.tracks or self.tracks[key] is not tracks:
            return tracking_failed(tracks)
        hit = self._retrack_verdicts.get(key)
        if hit is None or hit[0] is not tracks:
            hit = (tracks, tracking_failed(tracks))
            self._retrack_verdicts[key] = hit
        return hit[1]

    def tracked_roi(self, key: str) -> list[int] | None:
        """The ROI clip `key`'s shown tracks were made in (None: no tracks shown)."""
        tracks = self.tracks_of(key)
        return None if tracks is None else [int(v) for v in tracks.roi]

    def roi_change(self, key: str) -> str | None:
        """A note when clip `key`'s ROI is not the one its shown tracks were made in."""
        roi, tracked = self.state.roi_for(key), self.tracked_roi(key)
        if roi is None or tracked is None or roi == tracked:
            return None
        return (f"the points shown were tracked in ROI {','.join(map(str, tracked))}, not in its "
                f"ROI {','.join(map(str, roi))} (Re-track clip to track in it)")  # fmt: skip

    def _note(self, key: str) -> None:
        """The panel's note of what clip `key`'s view lacks: its video's damage, its tracks',
        an ROI its tracks were not made in."""
        damage = self.video_checks.get(key)
        changed = self.roi_change(key)
        notes = [*([f"its video: {damage}"] if damage else []), *self._view_notes.get(key, []),
                 *([changed] if changed else [])]  # fmt: skip
        if notes:
            self.clip_notes[key] = "; ".join(notes)
        else:
            self.clip_notes.pop(key, None)

    def tracks_of(self, key: str) -> TrackResult | None:
        """The tracks shown for clip `key`: this session's re-tracking, else the tracks
        folder's. None: none, or a file that cannot be shown (cut, of another clip), which
        `tracks_problems` names: the clip is shown without them and can be re-tracked."""
        if key in self.tracks:
            return self.tracks[key]
        clip = self.run.clip(key)
        stamp = self._tracks_stamp(clip)  # (read once while the file stays as it is: a clip
        hit = self._folder_tracks.get(key)  # shown read it three times, warning each time)
        if hit is not None and hit[0] == stamp:
            return hit[1]
        try:
            found = self.run.load_tracks(clip)
        except GmvhError as exc:
            if self.tracks_problems.get(key) != str(exc):
                logger.warning("%s (the clip is shown without tracks)", exc)
            self.tracks_problems[key] = str(exc)
            found = None
        else:
            self.tracks_problems.pop(key, None)
        self._folder_tracks[key] = (stamp, found)
        return found

    def _tracks_stamp(self, clip: Any) -> tuple[int, int] | None:
        """The tracks folder's file of `clip` as (mtime ns, size), None when there is none."""
        if self.run.tracks is None:
            return None
        try:
            st = tracks_path(self.run.tracks, clip.material, clip.clip_id).stat()
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size

    def fit_of(self, key: str, tracks: TrackResult | None) -> tuple[Any, str | None]:
        """(true, predicted) force of clip `key` from `tracks`, or None; and, without one,
        why not in a user's words."""
        clip = self.run.clip(key)
        if tracks is None and key in self.tracks_problems:
            return None, (f"its tracks cannot be shown ({self.tracks_problems[key]}): re-track "
                          "it here, or run `gmvh track` again")  # fmt: skip
        if tracks is None:
            return None, "no tracks for this clip (run `gmvh track`, or re-track it here)"
        if self.run.model is None:
            return None, "no predicted force: no model in the run"
        if not clip.meta.has_force:
            return None, "no force recorded for this clip"
        try:
            fit = predict_force(self.run.model, tracks, clip)
        except (GmvhError, ValueError, RuntimeError) as exc:
            logger.warning("%s: no predicted force (%s)", key, exc)
            return None, f"no predicted force ({exc})"
        return fit, None if fit is not None else "no predicted force"

    def log_latents(self) -> None:
        if self.rec is None:
            return
        table = self.run.latents
        if table is None:
            logger.warning("%s: no latents.csv; the latent map stays empty", self.run.run)
            return
        L.log_latents(
            self.rec,
            table.keys,
            table.materials,
            table.z,
            self.state.axis_pair,
            self.state.classes(),
            self.run.unseen,
            self.current_key(),
            self.retracked_latents(),
        )
        self.rec.flush()
        self.last_logged_s = time.perf_counter()

    def retracked_latents(self) -> dict[str, np.ndarray]:
        """Each re-tracked clip's latent from its new tracks, in latents.csv's units (the run's
        model, then its calibration's normalization, as `gmvh embed` makes them); {} without
        a points model or a calibration. A re-tracking the model cannot take is left out (its
        clip note says why)."""
        model = self.run.model
        if model is None or not self.tracks or getattr(model.cfg, "model", None) != "points":
            return {}
        cal = self.calibration
        if cal is None:
            return {}
        out = {}
        for key, tracks in self.tracks.items():
            done = self._moved.get(key)
            if done is None or done[0] is not tracks:
                try:
                    x = model.featurize(tracks, self.run.clip(key).meta)[None]
                    model.check_input(x, key)
                    z = cal.normalize(model.encode(x))[0]
                except (GmvhError, ValueError, RuntimeError) as exc:
                    logger.debug("%s: no latent from its re-tracking (%s)", key, exc)
                    z = None
                done = (tracks, z if z is not None and np.isfinite(z).all() else None)
                self._moved[key] = done
            if done[1] is not None:
                out[key] = done[1]
        return out

    def clip_estimate(self, key: str, draws: int = ESTIMATE_DRAWS) -> tuple[Any, str] | None:
        """The size and density estimate of a clip from its latent, video alone, as `gmvh
        estimate` reads a latent (`estimate_latent`: the run's calibration, `draws` bootstrap
        draws, seed 0), and where the latent is from; None without a calibration or a latent
        of the clip. No OOD score: that needs the clip's motion and appearance statistics."""
        cal, table = self.calibration, self.run.latents
        moved = self.retracked_latents().get(key)
        if moved is not None:
            z, source = moved, "its re-tracking in the workbench"
        elif table is not None and key in table.keys:
            z, source = table.z[table.keys.index(key)], "its latent in latents.csv"
        else:
            return None
        if cal is None or len(z) != len(cal.latent_mean):
            return None
        from gmvh_core.analysis.bootstrap import estimate_latent

        try:
            return estimate_latent(cal, np.asarray(z, dtype=float), draws, 0), source
        except (GmvhError, ValueError, np.linalg.LinAlgError) as exc:
            logger.info("%s: no estimate of the clip (%s)", key, exc)
            return None

    @functools.cached_property
    def calibration(self) -> Any:
        """RUN/calibration.json, read once (None: none that can be read)."""
        from gmvh_core.analysis.calibrate import Calibration

        try:
            return Calibration.load(self.run.run / "calibration.json")
        except (GmvhError, OSError, ValueError) as exc:
            logger.info("%s: re-tracked clips stay where they are on the map (%s)", self.run.run,
                        exc)  # fmt: skip
            return None

    def rerank(self) -> None:
        """The run's own axis-pair ranking (`gmvh embed`) while the session's marks change no
        class the ranking reads, else one by the marks (keeps the old one on failure)."""
        if not self.state.marks_differ():  # (none, the catalog's classes again, or no latents:
            self.ranking, self.ranked_by = list(self.run.axis_pairs), "run"  # its own, by values)
            return
        if self.run.latents is None:  # (said by marks_differ; for the type checker)
            return
        try:  # (on the seen materials' clips; marks of other materials are left out)
            self.ranking = rank_axis_pairs(self.run.latents, self.state.classes())
            self.ranked_by = "marks"
        except GmvhError as exc:
            logger.warning("axis pairs not re-ranked: %s", exc)

    # ---- re-tracking ---------------------------------------------------------------------
    def load_retracked(self) -> None:
        """This session's saved re-trackings replace the tracks folder's for their clips. One
        that cannot be read is said in the panel, and its clip shows the folder's tracks."""
        self.tracks, self.track_names, self.retrack_warnings = {}, {}, []
        for key, name in self.state.session.retracked.items():
            path = self.state.retracked_path(name)
            if not path.is_file():  # (`gmvh track`, which TrackResult.load names, makes none)
                message = (f"{path}: the session's re-tracking of {key} is not there (re-track "
                           f"the clip to make it again); {key} is shown with the tracks "
                           "folder's tracks")  # fmt: skip
                logger.warning("%s", message)
                self.retrack_warnings.append(message)
                continue
            try:
                tracks = TrackResult.load(path)
                clip = self.run.clip(key)
                tracks.check_fits(clip.meta, path, clip.path)
            except GmvhError as exc:
                message = f"{exc}; {key} is shown with the tracks folder's tracks"
                logger.warning("%s", message)
                self.retrack_warnings.append(message)
                continue
            self._show_retracking(key, tracks)

    def forget_failed_retrack(self) -> None:
        """A failed re-tracking's message is of the settings it was asked with: another
        preset chosen since takes it away (its own warning, if any, is said instead)."""
        if not self.retrack.running and self.retrack.message.startswith("failed:"):
            self.retrack = Retrack()

    def drop_retracked(self) -> None:
        """Show the current clip with the tracks folder's tracks again (its re-tracking is
        taken out of the session; the file stays, other sessions may name it)."""
        key = self.current_key()
        if key not in self.tracks:
            raise GmvhError(None, f"{key} is shown with the tracks folder's tracks already")
        if self.retrack.running:
            raise GmvhError(None, f"wait for the re-tracking of {self.retrack.key} to end")
        if key in self.state.session.retracked:  # (saved first: a refusal changes nothing)
            self.state.drop_retracked(key)
        with self.lock:
            self.tracks.pop(key, None)
            self.track_names.pop(key, None)
            if self.retrack.key == key:
                self.retrack = Retrack()  # (its message is of the tracks now dropped)
            self.show_clip()

    def kept_retracking(self, key: str) -> str | None:
        """The session's file of the re-tracking shown for `key`, None when the tracks shown
        are not that file's (not saved: the session names an older one, or none)."""
        name = self.state.session.retracked.get(key)
        return name if name is not None and name == self.track_names.get(key) else None

    def _show_retracking(self, key: str, tracks: TrackResult) -> None:
        """Show `tracks` for clip `key`, its file name reckoned once (the panel asks for it
        every poll: a digest of the arrays each time)."""
        self.tracks[key], self.track_names[key] = tracks, S.retracked_name(tracks)

    def save_retracked(self, key: str, tracks: TrackResult) -> str | None:
        """Keep a re-tracking with the session (`tracks/<digest>.npz` beside its file); None
        when saved, else why not (it is still shown, for this session only)."""
        name = self.track_names.get(key) or S.retracked_name(tracks)
        path = self.state.retracked_path(name)
        try:
            if not path.is_file():  # (the same tracks under the same name: written once)
                path.parent.mkdir(parents=True, exist_ok=True)
                tracks.save(path)
            self.state.set_retracked(key, name)
        except OSError as exc:
            return f"not saved with the session ({path}: {exc.strerror or exc})"
        except GmvhError as exc:
            return f"not saved with the session ({exc})"
        return None

    def start_retrack(self, preset: str = "as tracked") -> threading.Thread:
        """Re-track the current clip with its session ROI in a background thread."""
        if self.retrack.running:
            raise GmvhError(None, f"already re-tracking {self.retrack.key}")
        key = self.current_key()
        config = self._track_config(key, preset)
        roi = self.state.roi_for(key)
        self.retrack = Retrack(key=key, running=True, message=f"tracking {key} ...")
        thread = threading.Thread(
            target=self._retrack, args=(key, config, roi), name="gmvh-retrack", daemon=True
        )
        self.retrack.thread = thread
        thread.start()
        return thread

    def roi_warning(self, key: str, preset: str = "as tracked") -> str | None:
        """Why re-tracking the clip (its session ROI) with `preset` would be refused: the
        clip's phase is shorter than the preset's steps, or the grid's cells would be under
        the tracker's smallest spacing (None: it fits)."""
        from gmvh_core.tracking.grid import check_grid_fits, tracked_frames

        try:
            config = self._track_config(key, preset)
        except GmvhError:  # (e.g. a broken inputs.json: re-tracking says so when asked)
            return None
        said = []
        roi = self.state.roi_for(key)
        if roi is not None:
            edge = config.entry_edge or self.run.clip(key).meta.entry_edge
            x, y, w, h = (int(v) for v in roi)
            try:
                check_grid_fits((x, y, w, h), edge, config, key)
            except GmvhError as exc:
                said.append(f"{exc}; re-tracking it with the {preset!r} grid would be refused")
        try:
            tracked_frames(self.run.clip(key), config)
        except GmvhError as exc:
            said.append(f"{exc.problem}; re-tracking it with the {preset!r} preset would be "
                        "refused")  # fmt: skip
        return " Also: ".join(said) or None

    def _track_config(self, key: str, preset: str) -> Any:
        cfg = self._tracker_config(key, preset)
        if cfg.backend == "cotracker" and self.cotracker_checkpoint is not None:
            from gmvh_core.tracking.cotracker import pin_checkpoint

            return pin_checkpoint(cfg, self.cotracker_checkpoint)  # (the same weights)
        return cfg

    def _tracker_config(self, key: str, preset: str) -> Any:
        from gmvh_core.learn.inputs import read_inputs
        from gmvh_core.tracking.config import BACKEND_NAMES, TrackConfig
        from gmvh_core.tracking.config import preset as track_preset

        old = self.tracks_of(key)
        if preset != "as tracked":  # (the preset's grid and steps, by the clip's own tracker,
            # or the run's where the clip has no tracks that can be read)
            rec = read_inputs(self.run.run) if old is None else None
            cfg = old.config if old is not None else rec["track_config"] if rec else {}
            if cfg.get("backend") not in BACKEND_NAMES:
                return track_preset(preset)
            tracker = ("backend", "cotracker_checkpoint", "cotracker_device", "cotracker_weights")
            return track_preset(preset).with_(**{k: cfg.get(k) for k in tracker})
        if old is not None and old.config.get("backend") in BACKEND_NAMES:
            return TrackConfig.from_json(old.config)
        if old is None:  # no tracks (or none readable): the run's own, else the default
            rec = read_inputs(self.run.run)
            return TrackConfig.from_json(rec["track_config"]) if rec is not None else TrackConfig()
        # tracked by something else: keep its grid and its steps, use the default tracker
        names = {f.name for f in fields(TrackConfig)} - {"backend"}
        kept = {k: v for k, v in old.config.items() if k in names}
        kept.setdefault("steps", len(old.frame_index))
        kept.setdefault("frame_stride", old.frame_stride)
        return TrackConfig.from_json(kept)

    def _retrack(self, key: str, config: Any, roi: list[int] | None) -> None:
        from gmvh_core.tracking.core import track_clip

        def progress(fraction: float) -> None:
            self.retrack.fraction = float(fraction)

        try:
            result = track_clip(
                self.run.clip(key),
                config,
                roi=tuple(roi) if roi is not None else None,  # type: ignore[arg-type]
                progress=progress,
            )
        except Exception as exc:  # a worker thread: report any failure in the panel, never hang
            logger.warning("re-tracking %s failed: %s", key, exc)
            self.retrack.message, self.retrack.running = f"failed: {exc}", False
            return
        with self.lock:
            self._show_retracking(key, result)
            self.tracks_problems.pop(key, None)  # (the file's problem no longer shows)
            if self.current_key() == key:
                self.show_clip()  # a fresh recording: the old tracks do not linger
        # (outside self.lock: a change takes the state's lock, then this one)
        unsaved = self.save_retracked(key, result)
        alive = float(result.visible[-1].mean()) if result.visible.size else 0.0
        self.retrack.fraction, self.retrack.running = 1.0, False
        self.retrack.message = f"re-tracked {key}: {alive:.0%} of the grid alive at the end"
        if unsaved is not None:
            logger.warning("re-tracking of %s %s", key, unsaved)
            self.retrack.message += f"; {unsaved}"
        why = self.fit_of(key, result)[1]
        if why is not None and self.run.model is not None:  # (e.g. another preset's grid)
            self.retrack.message += f"; {why}"
        logger.info("%s", self.retrack.message)
