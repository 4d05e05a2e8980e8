"""The Rerun viewer process and where recordings go (viewer, `.rrd` file or memory)."""

from __future__ import annotations

import importlib.util
import logging
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from gmvh_core.errors import GmvhError

log = logging.getLogger(__name__)


def viewer_binary() -> Path:
    """The real viewer binary shipped in the rerun-sdk wheel (`rerun_cli/rerun`)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise GmvhError(None, "rerun_cli is not installed (pip install rerun-sdk==0.41.0)")
    path = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    if not path.is_file():
        raise GmvhError(path, "the Rerun viewer binary is missing from the rerun-sdk wheel")
    return path


def free_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def check_free(host: str, port: int, flag: str) -> None:
    """GmvhError when `port` on `host` is taken: the viewer would fail to start, and viser
    would move to the next port without a word while the printed address named the other
    program."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # (as the servers bind: a
        # port left in TIME_WAIT by the last workbench is free to them)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise GmvhError(None, f"{flag} {port}: {host}:{port} is in use ({exc.strerror}; "
                            "another program or workbench): give another port, or leave "
                            f"{flag} out for a free one") from None  # fmt: skip


def wait_port(host: str, port: int, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.1)
    raise GmvhError(None, f"the Rerun viewer did not open {host}:{port} within {timeout_s:.0f} s")


@dataclass
class Viewer:
    """A running viewer process: its gRPC port (SDK connects) and, for the web, the page URL."""

    process: subprocess.Popen[bytes]
    host: str
    grpc_port: int
    web_port: int | None

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{self.host}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str | None:
        if self.web_port is None:
            return None
        return f"http://{self.host}:{self.web_port}/?url={self.grpc_url}"

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)


def start_viewer(
    host: str = "127.0.0.1", grpc_port: int = 0, web_port: int = 0, native: bool = False
) -> Viewer:
    """Start the viewer binary: a web viewer + gRPC server on `host`, or the native window."""
    binary = viewer_binary()
    grpc_port = grpc_port or free_port(host)
    if native:
        cmd = [str(binary), "--bind", host, "--port", str(grpc_port)]
        web: int | None = None
    else:
        web = web_port or free_port(host)
        cmd = [str(binary), "--serve-web", "--bind", host, "--port", str(grpc_port)]
        cmd += ["--web-viewer-port", str(web)]
    log.info("starting the Rerun viewer: %s", " ".join(cmd))
    # its own process group: Ctrl-C in the terminal reaches gmvh only, which flushes the
    # recording, disconnects and then stops the viewer (a viewer killed first makes the SDK
    # log errors). `gmvh workbench` turns SIGTERM and SIGHUP into the same clean stop.
    process = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, process_group=0
    )
    viewer = Viewer(process, host, grpc_port, web)
    try:
        wait_port(host, grpc_port)
        if web is not None:
            wait_port(host, web)
    except GmvhError:
        viewer.stop()
        raise GmvhError(binary, f"the viewer did not start (try: {' '.join(cmd)})") from None
    return viewer


BLUEPRINT_EVERY = 20  # recordings between two sends of the default blueprint


def grpc_factory(url: str, blueprint: rrb.Blueprint, app_id: str) -> Any:
    """New recordings that stream to a running viewer (a new one for each clip shown).

    The SDK never frees a recording made from Python (rerun-io/rerun#2116): each keeps its
    threads and buffers for the life of the process, and a default blueprint sent with it is
    a second stream of its own. So the blueprint, which the viewer applies to every recording
    of the application, goes with the first recording and then every BLUEPRINT_EVERY-th (it
    stays among what the viewer's server holds for a browser tab opened later, which drops
    its oldest data at its memory limit): 2.1 threads and 0.9 MB a clip shown, not 4 and
    1.35 MB (30 recordings, measured here)."""
    made = [0]

    def new(key: str) -> rr.RecordingStream:
        rec = rr.RecordingStream(app_id, recording_id=f"{key}-{time.time_ns()}")
        if made[0] % BLUEPRINT_EVERY == 0:
            rec.connect_grpc(url, default_blueprint=blueprint)
        else:
            rec.connect_grpc(url)
        made[0] += 1
        rec.send_recording_name(key)
        return rec

    return new


RRD_MAGIC = b"RRF"  # how a Rerun recording file starts (RRF2 in this SDK)


def check_rrd_out(path: Path, flag: str) -> None:
    """Refuse an existing FILE.rrd that is not a Rerun recording (a user's file named so):
    only an earlier recording, or an empty file, is replaced."""
    from gmvh_core.io import check_replaces_own

    check_replaces_own(path, _is_recording, "a Rerun recording", flag)


def _is_recording(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            head = f.read(len(RRD_MAGIC))
    except OSError:
        return False
    return head in (b"", RRD_MAGIC)


class RrdFile:
    """One recording kept in memory, then written to `path` whole by `write()` (a temporary
    file and a rename). Rerun's own file sink writes from a thread of its own: on a full disk
    it hung `flush()` for good, past SIGTERM and Ctrl-C, or raised "File-writer thread shut
    down prematurely", and left its half-written file. Here a full disk is an OSError naming
    the file, and nothing is left."""

    def __init__(self, path: Path, blueprint: rrb.Blueprint | None, app_id: str) -> None:
        self.path, self.blueprint, self.app_id = Path(path), blueprint, app_id
        self.rec: rr.RecordingStream | None = None
        self._memory: Any = None

    def start(self, recording_id: str | None = None, name: str | None = None) -> Any:
        """The recording to log into (one per file)."""
        if self.rec is not None:
            raise RuntimeError(f"{self.path}: one recording per file")
        rec = rr.RecordingStream(self.app_id, recording_id=recording_id)
        self._memory = rec.memory_recording()
        if self.blueprint is not None:  # active too: opened in the web viewer (`rerun
            # --serve-web FILE`), a file whose layout was only the default (as
            # `save(default_blueprint=...)` sends it) showed Rerun's automatic grid instead
            rec.send_blueprint(self.blueprint, make_active=True, make_default=True)
        if name is not None:
            rec.send_recording_name(name)
        self.rec = rec
        return rec

    def factory(self, key: str) -> Any:
        """`start` as a workbench recording factory (headless mode logs a single clip)."""
        return self.start(recording_id=key, name=key)

    def write(self) -> Path:
        """Everything logged, written to the file; the recording is closed."""
        from gmvh_core.io import atomic_write_bytes

        if self.rec is None:
            raise RuntimeError(f"{self.path}: nothing recorded")
        self.rec.flush()
        data = bytes(self._memory.drain_as_bytes())
        self.rec.disconnect()
        return atomic_write_bytes(self.path, data)
