"""The viser control panel: each callback turns one GUI event into one call on the state.

Handles are grouped in folders (clip, ROI and re-tracking, latent axes, class marks, notes,
session, export). When the state changes from elsewhere (a loaded session), `sync()` writes the
state back into the handles with the callbacks muted.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import viser

from gmvh_core.errors import GmvhError, os_error_line
from gmvh_core.tracking.result import TrackResult
from workbench import state as S
from workbench.controller import Workbench
from workbench.roi_scene import RoiScene
from workbench.sources import DENSITY_CLASSES, SIZE_CLASSES, UNMARKED

log = logging.getLogger(__name__)

ALL = "(all materials)"
PRESETS = ("as tracked", "tiny", "default")
ERROR = "error:"  # (the panel message of a refused change starts **error:**)
WARNING = "warning:"  # (a change kept, with what it will not do)
FAILED_MARK = "  (tracking failed)"  # after a clip key in the picker


def parse_roi(text: str) -> list[int]:
    """'x, y, w, h' (commas or spaces) -> four integers, or a GmvhError saying what is wrong."""
    parts = text.replace(",", " ").split()
    try:
        values = [int(round(float(p))) for p in parts]
    except (ValueError, OverflowError):  # (nan; inf, 1e400: no integer)
        raise GmvhError(None, f"ROI {text!r}: type four numbers x, y, w, h") from None
    if len(values) != 4:
        raise GmvhError(None, f"ROI {text!r}: type four numbers x, y, w, h, not {len(values)}")
    return values


class Panel:
    def __init__(
        self,
        server: viser.ViserServer,
        bench: Workbench,
        export: Callable[[str], Path] | None = None,
        viewer: str | None = None,
    ) -> None:
        self.server = server
        self.bench = bench
        self.state = bench.state
        self.export = export
        self._refused = False  # the chosen preset cannot re-track the shown clip as it is
        # the thread writing state into the handles: viser calls a handle's callbacks in the
        # thread that sets its value, and those are muted; a browser's events come on viser's
        # thread pool and are never dropped (a shared flag dropped another tab's mark)
        self._muting = threading.local()
        gui = server.gui
        # docked beside the canvas, not floating over its right part (frame 0's right ~12%
        # was under the panel, where no ROI could be dragged)
        gui.main_panel.dock_right()
        self.title = gui.add_markdown(
            "**gmvh workbench** — drives the Rerun viewer"
            + (f" ([{viewer}]({viewer}))" if viewer and viewer.startswith("http") else
               f" ({viewer})" if viewer else "")
        )  # fmt: skip
        self.status = gui.add_markdown(self._warnings())
        self._clip_folder(gui)
        self._roi_folder(gui)
        self._latent_folder(gui)
        self._class_folder(gui)
        self._session_folder(gui)
        self.roi_scene = RoiScene(
            server, lambda roi, clipped: self._guard(
                lambda _: self._dragged_roi(roi, clipped), self.roi_msg)(None)
        )  # fmt: skip
        self.roi_scene.show(self.bench.run.clip(self.bench.current_key()), self._roi())
        self._was_running = False  # (a re-tracking's end recomputes what "as tracked" means)
        self._say_roi_fit()  # (a session reopened with an ROI that cannot be re-tracked)
        self.state.listeners.append(self._on_state)

    # ---- building ------------------------------------------------------------------------
    def _clip_folder(self, gui: Any) -> None:
        with gui.add_folder("Clip"):
            self.material = gui.add_dropdown(
                "material",
                [ALL, *self.bench.run.dataset.materials],
                initial_value=self.state.session.material_filter or ALL,
            )
            labels = self._clip_labels(self.state.clip_keys())
            current = self._clip_label(self.bench.current_key())
            self.clip = gui.add_dropdown("clip", labels, initial_value=current)
            self.clip_msg = gui.add_markdown(self._clip_note())  # what its view lacks
        self.material.on_update(self._guard(lambda _: self._set_filter()))
        self.clip.on_update(self._guard(lambda _: self.state.set_clip(_key_of(self.clip.value))))

    def _roi_folder(self, gui: Any) -> None:
        with gui.add_folder("ROI and re-tracking"):
            gui.add_markdown("Shift-drag a rectangle on frame 0 (the canvas), or type it:")
            self.roi = gui.add_text("ROI x,y,w,h", self._roi_text(), hint="pixels of frame 0")
            self.apply_roi = gui.add_button("Apply ROI")
            self.preset = gui.add_dropdown("tracking preset", PRESETS, initial_value=PRESETS[0])
            self.retrack = gui.add_button("Re-track clip")
            self.drop = gui.add_button("Show the tracks folder's tracks", disabled=True)
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.retrack_msg = gui.add_markdown("")
            self.roi_msg = gui.add_markdown("")  # (ROI errors beside the ROI, not far below)
        roi = self.roi_msg
        self.apply_roi.on_click(
            self._guard(lambda _: self._dragged_roi(parse_roi(self.roi.value)), roi)
        )
        self.retrack.on_click(self._guard(lambda _: self._start_retrack(), roi))
        self.drop.on_click(self._guard(lambda _: self._drop(), roi))
        self.preset.on_update(self._guard(lambda _: self._preset_changed(), roi))

    def _latent_folder(self, gui: Any) -> None:
        dim = self.bench.run.latents.dim if self.bench.run.latents is not None else 0
        dims = [f"z{d}" for d in range(dim)] or ["(no latents)"]
        i, j = self.state.axis_pair
        with gui.add_folder("Latent axes"):
            off = dim == 0
            first, second = dims[min(i, len(dims) - 1)], dims[min(j, len(dims) - 1)]
            self.axis_i = gui.add_dropdown("x axis", dims, initial_value=first, disabled=off)
            self.axis_j = gui.add_dropdown("y axis", dims, initial_value=second, disabled=off)
            self.ranking = gui.add_markdown(self._ranking_text())
        self.axis_i.on_update(self._guard(lambda _: self._set_axes()))
        self.axis_j.on_update(self._guard(lambda _: self._set_axes()))

    def _class_folder(self, gui: Any) -> None:
        self.size: dict[str, Any] = {}
        self.density: dict[str, Any] = {}
        classes = self.state.classes()
        with gui.add_folder("Class marks", expand_by_default=False):
            unseen = self.state.held_out()
            if unseen & set(self.bench.run.dataset.materials):
                gui.add_markdown("_held out_: unseen in training, their marks rank no axis pair")
            for m in self.bench.run.dataset.materials:
                size, density = classes.get(m, (UNMARKED, UNMARKED))
                name = f"{m} (held out)" if m in unseen else m
                self.size[m] = gui.add_dropdown(
                    f"{name} size",
                    [UNMARKED, *SIZE_CLASSES],
                    initial_value=_opt(size, SIZE_CLASSES),
                )
                self.density[m] = gui.add_dropdown(
                    f"{name} density",
                    [UNMARKED, *DENSITY_CLASSES],
                    initial_value=_opt(density, DENSITY_CLASSES),
                )
                self.size[m].on_update(self._guard(self._size_cb(m)))
                self.density[m].on_update(self._guard(self._density_cb(m)))

    def _session_folder(self, gui: Any) -> None:
        with gui.add_folder("Notes and session"):
            self.notes = gui.add_text("notes", self.state.session.notes, multiline=True)
            self.session_name = gui.add_text("session name", self.state.name)
            self.save = gui.add_button("Save session")
            self.load = gui.add_button("Load session")
            self._export_default = self._default_export()  # (the default last shown)
            self.export_dir = gui.add_text("export folder", self._export_default)
            self.export_button = gui.add_button("Export for collaborators")
            self.session_msg = gui.add_markdown("")
        self.notes.on_update(self._guard(lambda _: self.state.set_notes(self.notes.value)))
        self.save.on_click(self._guard(lambda _: self._save_as()))
        self.load.on_click(self._guard(lambda _: self._load()))
        self.export_button.on_click(self._guard(lambda _: self._export()))

    # ---- callbacks -----------------------------------------------------------------------
    def _guard(self, fn: Callable[[Any], None], where: Any = None) -> Callable[[Any], None]:
        """Ignore events caused by `sync()`; show a GmvhError (or a refused path, an OSError)
        in the panel instead of raising, in `where` (the markdown beside the control; the
        session folder's by default), with the choices put back to what the state holds (a
        refused change shows nowhere); an error shown before is cleared by the next change
        that works."""

        def cb(event: Any) -> None:
            if getattr(self._muting, "on", False):
                return
            msg = where if where is not None else self.session_msg
            shown = msg.content
            try:
                fn(event)
            except (GmvhError, OSError) as exc:
                text = str(exc) if isinstance(exc, GmvhError) else os_error_line(exc)
                log.warning("%s", text)
                self._sync_choices()
                msg.content = f"**{ERROR}** {text}"
                return
            if shown.startswith(f"**{ERROR}**") and msg.content == shown:
                msg.content = ""

        return cb

    def _size_cb(self, material: str) -> Callable[[Any], None]:
        return lambda _: self.state.set_size_class(material, self.size[material].value)

    def _density_cb(self, material: str) -> Callable[[Any], None]:
        return lambda _: self.state.set_density_class(material, self.density[material].value)

    def _set_filter(self) -> None:
        value = self.material.value
        self.state.set_filter(None if value == ALL else value)

    def _dragged_roi(self, roi: list[int] | None, clipped: bool = False) -> None:
        """A typed ROI, or one dragged on the canvas (`clipped`: it reached past the frame;
        None: it lay beside the frame)."""
        if roi is None:
            raise GmvhError(None, "the dragged rectangle lies outside frame 0: drag it over the "
                            "frame (the ROI is as it was)")  # fmt: skip
        self.state.set_roi(self.bench.current_key(), roi)
        self.roi_msg.content = f"note: the dragged rectangle was cut to frame 0: {roi}" * clipped
        self._say_roi_fit()

    def _drop(self) -> None:
        self.bench.drop_retracked()
        self._say_roi_fit()  # ("as tracked" is the tracks folder's again)
        self._mark_clips()

    def _preset_changed(self) -> None:
        self.bench.forget_failed_retrack()
        self.poll()
        self._say_roi_fit()

    def _clip_label(self, key: str) -> str:
        """A clip as the picker names it: marked when its shown tracks failed the quality
        check (the clips to inspect: an oil film, grains that stick)."""
        return key + FAILED_MARK if self.bench.tracking_failed_of(key) else key

    def _clip_labels(self, keys: list[str]) -> list[str]:
        return [self._clip_label(k) for k in keys]

    def _mark_clips(self) -> None:
        """The picker's marks again (a re-tracking, or its undoing, changed one)."""
        with self._mute(), self.server.atomic():
            self.clip.options = self._clip_labels(self.state.clip_keys())
            self.clip.value = self._clip_label(self.bench.current_key())

    def _say_roi_fit(self) -> None:
        """Whether the shown clip's ROI fits the chosen preset's grid: a warning (the ROI is
        kept: another preset's grid may fit), or none, clearing one shown before."""
        key = self.bench.current_key()
        warning = self.bench.roi_warning(key, self.preset.value)
        self._refused = warning is not None  # (Re-track is disabled: it would only fail)
        self.retrack.disabled = self._refused or self.bench.retrack.running
        if warning is not None:
            fit = [p for p in PRESETS if p != self.preset.value
                   and self.bench.roi_warning(key, p) is None]  # fmt: skip
            other = (f" Presets that fit this clip as it is: {', '.join(fit)}." if fit
                     else " No preset fits it as it is.")  # fmt: skip
            self.roi_msg.content = f"**{WARNING}** {warning}.{other}"
        elif self.roi_msg.content.startswith(f"**{WARNING}**"):
            self.roi_msg.content = ""

    def _set_axes(self) -> None:
        """The pair the dropdowns show; one set to the other's dim swaps the two (a swap
        needed a step through a third dim: the same dim twice is no pair)."""
        run = self.bench.run
        choices = [f"z{k}" for k in range(run.latents.dim if run.latents is not None else 0)]
        for handle in (self.axis_i, self.axis_j):  # (a browser offers only these; a crafted
            if handle.value not in choices:  # client's value raised out of the callback)
                raise GmvhError(None, f"latent axis {handle.value!r} is not one of "
                                f"{', '.join(choices)}")  # fmt: skip
        i, j = int(self.axis_i.value[1:]), int(self.axis_j.value[1:])
        old_i, old_j = self.state.axis_pair
        if i == j:
            i, j = (i, old_i) if i != old_i else (old_j, j)
        self.state.set_axis_pair(i, j)
        self._sync_choices()

    def _start_retrack(self) -> None:
        typed = self.roi.value.strip()  # (an ROI typed and not applied was left out in
        if typed and parse_roi(typed) != self._roi():  # silence: re-tracked in the old one)
            self._dragged_roi(parse_roi(typed))
        self.bench.start_retrack(self.preset.value)
        self.retrack.disabled = True
        self.progress.value = 0.0

    def poll(self) -> None:
        """Mirror the background re-tracking into the progress bar (called by the app loop)."""
        r = self.bench.retrack
        if self._was_running and not r.running:
            self._say_roi_fit()
            self._mark_clips()  # (the re-tracked clip's verdict is its new tracks')
        self._was_running = r.running
        shown = r.running or r.key in (None, self.bench.current_key())  # (not another clip's)
        self.progress.value = round(100 * r.fraction, 1) if shown else 0.0
        message = r.message if shown else ""
        if self.retrack_msg.content != message:
            self.retrack_msg.content = message
        self.retrack.disabled = r.running or self._refused
        self.drop.disabled = r.running or self.bench.current_key() not in self.bench.tracks
        note = self._clip_note()  # (a re-tracking may change it)
        if self.clip_msg.content != note:
            self.clip_msg.content = note

    def _typed_name(self) -> str:
        """The session name typed (a file name typed whole, `walk.json`, is taken as `walk`)."""
        return S.typed_session_name(self.session_name.value)

    def _save_as(self) -> None:
        path = self.state.save_as(self._typed_name())
        self._follow_name()
        self._say(f"saved `{path}`; later changes go there")

    def _load(self) -> None:
        if self.bench.retrack.running:  # (its result would be shown, and saved, in the other)
            raise GmvhError(None, f"wait for the re-tracking of {self.bench.retrack.key} to "
                            "end, then load")  # fmt: skip
        self.state.load(self._typed_name())
        self._follow_name()
        self._say(f"loaded `{self.state.sessions_dir / (self.state.name + '.json')}`")

    def _default_export(self) -> str:
        """exports/SESSION/MATERIAL-CLIP: one folder per clip shown (a second clip's export
        replaced the first's, in exports/SESSION, without a word)."""
        return f"exports/{self.state.name}/{self.bench.current_key().replace('/', '-')}"

    def _follow_default(self) -> None:
        """The export folder's default follows the session's name and the clip shown (a folder
        typed stays)."""
        new = self._default_export()
        with self._mute():
            if self.export_dir.value.strip() == self._export_default:
                self.export_dir.value = new
        self._export_default = new

    def _follow_name(self) -> None:
        with self._mute():
            self.session_name.value = self.state.name
        self._follow_default()

    def _export(self) -> None:
        if self.export is None:
            raise GmvhError(None, "export is not available in this mode")
        folder = self.export_dir.value.strip()
        if not folder:  # (it exported into the server's working folder)
            raise GmvhError(None, "give an export folder (a new one)")
        from workbench.export import exported_clip, replaced_note

        earlier = exported_clip(Path(folder))
        key = self.bench.current_key()
        done = Path(self.export(folder)).resolve()
        replaced = replaced_note(earlier)
        # (the clip named: the line stays up while other clips are shown)
        self._say(f"exported `{key}` to `{done}`{replaced}")

    def _say(self, text: str) -> None:
        self.session_msg.content = text

    # ---- state -> handles ----------------------------------------------------------------
    def _on_state(self, what: str) -> None:
        if what in (S.FILTER, S.LOADED):
            keys = self.state.clip_keys()
            with self._mute():
                self.clip.options = labels = self._clip_labels(keys)
                if self.clip.value not in labels and labels:
                    self.clip.value = labels[0]
            if keys and self.state.session.clip not in keys:
                self.state.set_clip(keys[0])
        if what in (S.CLASSES, S.LOADED):
            self.ranking.content = self._ranking_text()
        if what in (S.CLASSES, S.AXES):  # (another tab's change may have rewritten them from
            self._sync_choices()  # the state before this one: they show what was saved)
        if what == S.LOADED:
            self.status.content = self._warnings()  # (the loaded session's re-trackings')
        if what in (S.LOADED, S.CLIP):
            self._follow_default()
            self.sync()
            self.clip_msg.content = self._clip_note()
            self.roi_scene.show(self.bench.run.clip(self.bench.current_key()), self._roi())
            self.roi_msg.content = ""  # (another clip's ROI error or warning)
            self._say_roi_fit()
        if what == S.ROI:
            with self._mute():
                self.roi.value = self._roi_text()
            self.roi_scene.show_roi(self._roi())

    @contextlib.contextmanager
    def _mute(self) -> Iterator[None]:
        before = getattr(self._muting, "on", False)  # (nested: the outer one stays muted)
        self._muting.on = True
        try:
            yield
        finally:
            self._muting.on = before

    def sync(self) -> None:
        """Write the whole state into the handles (no callbacks fire)."""
        s = self.state.session
        self._sync_choices()
        with self._mute(), self.server.atomic():
            self.roi.value = self._roi_text()
            self.notes.value = s.notes
            self.session_name.value = self.state.name
            self.ranking.content = self._ranking_text()

    def _sync_choices(self) -> None:
        """Write the state into the dropdowns (not the text fields: what the user typed stays
        there to be corrected)."""
        s = self.state.session
        with self._mute(), self.server.atomic():
            self.material.value = s.material_filter or ALL
            self.clip.value = self._clip_label(self.bench.current_key())
            self.axis_i.value, self.axis_j.value = (f"z{d}" for d in self.state.axis_pair)
            for m, (size, density) in self.state.classes().items():
                if m in self.size:
                    self.size[m].value = _opt(size, SIZE_CLASSES)
                    self.density[m].value = _opt(density, DENSITY_CLASSES)

    def _roi(self) -> list[int] | None:
        return self.state.roi_for(self.bench.current_key())

    def _roi_text(self) -> str:
        roi = self._roi()
        return ", ".join(str(v) for v in roi) if roi is not None else ""

    def _ranking_text(self) -> str:
        if not self.bench.ranking:
            return "_no axis-pair ranking (no latents or too few marked materials)_"
        lines = [f"{n + 1}. {p.label()}" for n, p in enumerate(self.bench.ranking[:6])]
        if self.bench.ranked_by == "marks":
            how = (
                "**ranking by the class marks** (by class, ties and all, on the seen "
                "materials; `gmvh embed` ranks by the catalog's values, or by its --marks):"
            )
        else:
            how = (
                "**ranking by `gmvh embed`** (its axis_pairs.json: the catalog's sizes and "
                "densities, or the marks it was given):"
            )
        return how + "\n\n" + "\n".join(lines)

    def _clip_note(self) -> str:
        key = self.bench.current_key()
        note = self.bench.clip_notes.get(key)
        facts = self.bench.clip_facts.get(key)
        lines = ([facts] if facts else []) + ([f"⚠ {note}"] if note else [])
        if key in self.bench.tracks:
            kept = self.bench.kept_retracking(key)
            where = f"kept with the session as `{kept}`" if kept else "this session only"
            lines.append(
                f"shown with its re-tracking ({where}): {_made_with(self.bench.tracks[key])}"
            )
        return "\n\n".join(lines)

    def _warnings(self) -> str:
        w = [*self.bench.run.warnings, *self.state.session_warnings, *self.bench.retrack_warnings]
        return "\n".join(f"- ⚠ {m}" for m in w) if w else "_run, data and tracks loaded_"


def _made_with(tracks: TrackResult) -> str:
    """What a re-tracking was made with, from its own arrays (after a restart the preset chosen
    is not known: its grid, steps, ROI and backend are)."""
    steps, rows, per_row = tracks.visible.shape
    roi = ",".join(str(int(v)) for v in tracks.roi)
    backend = tracks.config.get("backend", "lk")
    return (f"{backend}, {rows} rows of {per_row} points, {steps} steps of "
            f"{tracks.frame_stride} frame(s), ROI {roi}")  # fmt: skip


def _key_of(label: str) -> str:
    """The clip key of a picker label (`Panel._clip_label`)."""
    return label.removesuffix(FAILED_MARK)


def _opt(value: str, allowed: tuple[str, ...]) -> str:
    return value if value in allowed else UNMARKED
