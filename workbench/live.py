"""`gmvh train --rerun`: watch the loss curves and the latent map form, epoch by epoch.

`TrainingStreamer` is an epoch callback for `gmvh_core.learn.train` (it receives an `EpochInfo`:
epoch, train_loss, val_loss, latents [K, l], keys, materials). Everything is logged on an
`epoch` timeline, so scrubbing it replays how the property map formed. `--rerun-save FILE.rrd`
writes the stream to a file when training ends or is stopped (held in memory until then, and
written whole: `viewer.RrdFile`); `--rerun` sends it to a viewer on 127.0.0.1:9876 if one is running
(`rerun`), else starts a web viewer and leaves it running for you to keep watching.
"""

from __future__ import annotations

import atexit
import logging
import os
import socket
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from workbench import log as L
from workbench.viewer import RrdFile

logger = logging.getLogger(__name__)

APP_ID = "gmvh_training"
DEFAULT_VIEWER = ("127.0.0.1", 9876)


def training_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin=L.LOSS, name="loss (train, val)"),
                rrb.Spatial2DView(origin=L.LATENT_PARALLEL, name="latent: parallel coordinates"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="latent/map", name="latent map: z0 right, z1 up"),
                rrb.Spatial3DView(origin=L.LATENT_3D, name="latent 3-D (z0, z1, z2)"),
                row_shares=[2, 1],
            ),
        ),
        collapse_panels=False,
    )


def _listening(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.3)
        return s.connect_ex((host, port)) == 0


class TrainingStreamer:
    """Epoch callback: losses and the latent scatter of every epoch into Rerun."""

    def __init__(
        self,
        save: str | Path | None = None,
        viewer_url: str | None = None,
        classes: dict[str, tuple[str, str]] | None = None,
        unseen: set[str] | None = None,
        recording: rr.RecordingStream | None = None,
    ) -> None:
        self.classes = classes or {}
        self.unseen = unseen or set()
        self.save = Path(save) if save is not None else None
        self.file: RrdFile | None = None  # the stream for --rerun-save, written by close()
        if recording is not None:
            self.rec = recording
        elif self.save is not None:
            _check_save(self.save)
            self.file = RrdFile(self.save, training_blueprint(), APP_ID)
            self.rec = self.file.start()
            atexit.register(self._close_at_exit)  # the file is written even on Ctrl-C
        else:  # (a recording is never freed by the SDK: one made only when it is used)
            self.rec = rr.RecordingStream(APP_ID)
            if viewer_url is not None:
                self.rec.connect_grpc(viewer_url, default_blueprint=training_blueprint())
        for name, color in (("train", (66, 133, 244, 255)), ("val", (234, 67, 53, 255))):
            self.rec.log(
                f"{L.LOSS}/{name}", rr.SeriesLines(names=[name], colors=[color]), static=True
            )
        self.epochs = 0
        self._closed = False
        self.viewer: Any = None  # the viewer process this streamer started, if any

    def __call__(self, info: Any) -> None:
        rec = self.rec
        rec.set_time(L.EPOCH, sequence=int(info.epoch))
        rec.log(f"{L.LOSS}/train", rr.Scalars(float(info.train_loss)))
        if np.isfinite(info.val_loss):
            rec.log(f"{L.LOSS}/val", rr.Scalars(float(info.val_loss)))
        z = np.asarray(info.latents, dtype=np.float64)
        if z.ndim == 2 and len(z) and z.shape[1] >= 2:
            self._log_latents(list(info.keys), list(info.materials), z)
        rec.flush()
        self.epochs += 1

    def _log_latents(self, keys: list[str], materials: list[str], z: np.ndarray) -> None:
        zn = L.normalize_latents(z)
        colors, radii = L.class_style(materials, self.classes)
        labels = [f"{k} ({m})" for k, m in zip(keys, materials, strict=True)]
        self.rec.log(
            L.LATENT_CLIPS,
            rr.Points2D(L.map_xy(zn, (0, 1)), colors=colors, radii=radii, labels=labels),
        )
        mask = np.array([m in self.unseen for m in materials], dtype=bool)
        self.rec.log(
            L.LATENT_UNSEEN,
            rr.Boxes2D(
                centers=np.stack([zn[mask, 0], -zn[mask, 1]], 1).reshape(-1, 2),
                half_sizes=np.full((int(mask.sum()), 2), 0.2),
                colors=[(255, 255, 255, 220)],
            ),
        )
        xyz = np.zeros((len(zn), 3))
        xyz[:, : min(3, zn.shape[1])] = zn[:, :3]
        self.rec.log(L.LATENT_3D, rr.Points3D(xyz, colors=colors, radii=radii, labels=labels))
        strips = np.stack([np.broadcast_to(np.arange(zn.shape[1]), zn.shape), -zn], axis=2)
        self.rec.log(
            L.LATENT_PARALLEL + "/clips", rr.LineStrips2D(strips, colors=colors, radii=[0.01])
        )

    def close(self) -> None:
        """Write the file: FILE.rrd is replaced only by a stream of at least one epoch (a
        training that failed before its first epoch leaves an earlier FILE.rrd as it was).
        A file that cannot be written (a full disk) is an OSError naming it."""
        self.rec.flush()
        if self.file is not None and not self._closed:
            self._closed = True
            if self.epochs == 0:
                self.rec.disconnect()
                logger.warning("%s not written: no epoch was trained (a --resume of a "
                               "finished run trains none)", self.save)  # fmt: skip
                return
            self.file.write()
            logger.info("training stream written to %s", self.save)

    def discard(self) -> None:
        """A training that failed before its first epoch: nothing to write, and nothing to
        say after the command's error line (its "a --resume of a finished run" was wrong)."""
        if not self._closed:
            self._closed = True
            self.rec.disconnect()

    def _close_at_exit(self) -> None:
        try:
            self.close()
        except OSError as exc:  # (after the command's own line: one more, not a traceback)
            from gmvh_core.errors import os_error_line

            logger.error("training stream not written: %s", os_error_line(exc))


def _check_save(save: Path) -> None:
    """FILE.rrd checked before training: a Rerun recording's name, not a folder, not inside
    a data set or run, its folder writable (and made)."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.io import check_not_inside_outputs, check_out_file

    if save.suffix != ".rrd":  # never over a run's config.json, a session, ...
        raise GmvhError(save, "--rerun-save writes a Rerun recording: give a FILE.rrd")
    check_out_file(save, "--rerun-save", probe=True)
    check_not_inside_outputs(save, "--rerun-save")  # (as the workbench's --save)
    from workbench.viewer import check_rrd_out

    check_rrd_out(save, "--rerun-save")
    save.parent.mkdir(parents=True, exist_ok=True)


def streamer_from_args(args: Any) -> TrainingStreamer:
    """The streamer `gmvh train --rerun / --rerun-save FILE` asks for (called by the CLI)."""
    classes, unseen = (
        _classes_of(getattr(args, "data", None)),
        set(getattr(args, "unseen", None) or []),
    )
    if int(os.environ.get("RANK", "0")) > 0:  # torchrun: only rank 0 trains the callbacks
        return TrainingStreamer(recording=rr.RecordingStream(APP_ID, default_enabled=False))
    save = getattr(args, "rerun_save", None)
    if save and getattr(args, "resume", False) and Path(save).is_file():
        from gmvh_core.errors import GmvhError

        raise GmvhError(
            save, "holds the stream of the epochs before this --resume, which would be "
            "replaced by the resumed ones: give another --rerun-save FILE.rrd",
        )  # fmt: skip
    if save:
        return TrainingStreamer(save=save, classes=classes, unseen=unseen)
    host, port = DEFAULT_VIEWER
    viewer = None
    if not _listening(host, port):
        from workbench.viewer import start_viewer

        viewer = start_viewer(host, port, 0, native=False)
        print(f"Rerun viewer: {viewer.web_url}")
        print(f"(left running after training: stop it with `kill {viewer.process.pid}`)")
    else:
        logger.info("streaming to the Rerun viewer on %s:%d", host, port)
    url = f"rerun+http://{host}:{port}/proxy"
    streamer = TrainingStreamer(viewer_url=url, classes=classes, unseen=unseen)
    streamer.viewer = viewer
    return streamer


def _classes_of(data: str | None) -> dict[str, tuple[str, str]]:
    if not data:
        return {}
    from gmvh_core.errors import GmvhError
    from gmvh_core.recording import load_dataset
    from workbench.sources import catalog_classes

    try:
        dataset = load_dataset(data)
    except GmvhError:  # (the training says it next, once: a warning said it before it)
        return {}
    try:
        return catalog_classes(dataset, [])
    except GmvhError as exc:
        logger.warning("latent colours without classes: %s", exc)
        return {}
