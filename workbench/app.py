"""`gmvh workbench RUN`: the Rerun viewer and the viser panel over a run, its data and tracks.

    gmvh workbench RUN                       # web viewer + panel on 127.0.0.1, prints both URLs
    gmvh workbench RUN --native              # the native Rerun window instead of the web viewer
    gmvh workbench RUN --headless --save x.rrd [--clip KEY]   # the same recording, no servers
    gmvh workbench RUN --headless --export DIR                # rrd + figures + report

Imports of rerun and viser happen when the command runs, not when `gmvh` starts.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import ipaddress
import logging
import re
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gmvh_core.args import finite_float, port
from gmvh_core.errors import GmvhError
from gmvh_core.io import check_can_make, check_not_inside_outputs, check_out_file, output_around

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    p = sub.add_parser("workbench", help="inspect tracks, force and latents in Rerun + viser")
    p.add_argument("run", type=Path, help="a RUN folder written by `gmvh train`")
    p.add_argument("--data", type=Path, default=None, help="data set (default: the run's own)")
    p.add_argument("--tracks", type=Path, default=None, help="tracks (default: the run's own)")
    p.add_argument("--host", default="127.0.0.1", help="address both servers bind to")
    p.add_argument("--rerun-port", type=port, default=0, help="viewer gRPC port (0: a free one)")
    p.add_argument("--web-port", type=port, default=0, help="web viewer port (0: a free one)")
    p.add_argument("--viser-port", type=port, default=0, help="panel port (0: a free one)")
    p.add_argument("--native", action="store_true", help="open the native Rerun viewer")
    p.add_argument("--headless", action="store_true", help="no servers: write --save/--export")
    p.add_argument(
        "--save", type=Path, default=None, help="with --headless: write the recording to FILE.rrd"
    )
    p.add_argument("--session", default=None, help="session name (sessions/NAME.json)")
    p.add_argument("--sessions-dir", type=Path, default=Path("sessions"), help="session folder")
    p.add_argument("--clip", default=None, help="clip to show first, material/clip")
    p.add_argument(
        "--export",
        type=Path,
        default=None,
        help="with --headless: export folder (rrd, PNGs, report)",
    )
    p.add_argument(
        "--seconds",
        type=finite_float(positive=True),
        default=None,
        help="serve this long, then stop",
    )
    p.add_argument(
        "--cotracker-checkpoint", type=Path, default=None,
        help="tracks made by CoTracker: its checkpoint's path here, for re-tracking (default: "
        "the one they recorded; the weights must be the same)",
    )  # fmt: skip
    p.set_defaults(func=run)


def open_state(args: argparse.Namespace) -> Any:
    """Load the session (`--session NAME` if it exists, else a new one) and the run it names.

    `--data`/`--tracks` win over the session's overrides, which win over the run's own paths.
    """
    from workbench import state as S
    from workbench.sources import load_run_data

    given = S.typed_session_name(args.session) if args.session is not None else None  # (as the
    # panel takes it: `s.json` opened a new session s.json.json)
    if given is not None and not given:  # ("" and ".json" took the default one)
        raise GmvhError(None, f"--session {args.session!r}: give a session name, or leave the "
                        "flag out for the run's default session")  # fmt: skip
    name = given or _default_name(args.run, Path(args.sessions_dir))
    path = S.session_path(args.sessions_dir, name)
    run = Path(args.run).resolve()
    session, adopted = None, None
    if path.is_file():
        session = S.load_session(args.sessions_dir, name)
        adopted = S.adopt_run(session, run, path)
    data = args.data or (session.data if session else None)
    tracks = args.tracks or (session.tracks if session else None)
    kept = [(flag, p) for flag, given, p in (("--data", args.data, session and session.data),
            ("--tracks", args.tracks, session and session.tracks)) if p and not given]  # fmt: skip
    if session is not None and session.data and not args.data and not Path(session.data).is_dir():
        raise GmvhError(path, f"names the data set {session.data}, which is not there "
                        "(moved?): give --data DATA (the session is kept as it is)")  # fmt: skip
    try:
        run_data = load_run_data(args.run, data, tracks, tracks_from_session=not args.tracks)
    except GmvhError as exc:  # say which of the paths came from the session, not the user
        if not kept:
            raise
        named = " and ".join(f"{flag} {p}" for flag, p in kept)
        raise GmvhError(exc.where, f"{exc.problem} ({named}: from the session {path}; give "
                        "them on the command line)") from None  # fmt: skip
    if session is not None:
        _check_same_sources(session, args, run_data, path)
    if session is None:
        session = S.Session(run=str(run), data=_str(args.data), tracks=_str(args.tracks))
        chosen = _first_pair(run, run_data)
        if chosen is not None:
            session.axis_pair = [chosen[0], chosen[1]]
    else:  # (checked against the run by WorkbenchState)
        session.data, session.tracks = _str(data), _str(tracks)
    if args.clip is not None:
        run_data.clip(args.clip)
        session.clip = args.clip
        if session.material_filter not in (None, args.clip.split("/")[0]):
            log.info("--clip %s: the clip picker shows every material", args.clip)
            session.material_filter = None
    try:
        state = S.WorkbenchState(session, name, args.sessions_dir, run_data)
    except GmvhError as exc:  # a saved session the data set has outgrown: say the ways out
        if not path.is_file():
            raise
        raise GmvhError(
            exc.where,
            f"{exc.problem} (the session is kept as it is: open the run with another "
            "--session NAME, or edit or remove that file)",
        ) from None
    if adopted:  # (shown in the panel, not only in the log, until another session is loaded)
        state.session_warnings.insert(0, adopted)
    if given is None and not path.is_file() and (orphans := _orphaned(Path(args.sessions_dir))):
        said = (f"a new session {name}; " + ", ".join(orphans[:3])
                + (f" and {len(orphans) - 3} more" if len(orphans) > 3 else "")
                + " in the sessions folder name a run that is not there: if one of them is "
                "this run's, from before it moved, open it with --session NAME (this run takes "
                "it over)")  # fmt: skip
        log.warning("%s", said)
        state.session_warnings.insert(0, said)
    if path.is_file():  # (said once it is checked against the run: a refused one is not)
        log.info("session %s loaded from %s", name, path)
    return state


def _check_same_sources(session: Any, args: argparse.Namespace, run_data: Any, path: Path):
    """A saved session's ROIs and marks were made on its data set's clips: --data of another
    data set, while the session's own is still there, is refused (the session was moved onto
    the other clips of those names, and its file rewritten at the first edit). Its data set
    moved (the session's path gone, or the run's own set moved or copied) is taken: the new
    path is saved. (--tracks of the same clips is taken: they are drawn over the same clips.)"""
    given, saved = args.data, session.data
    if not given:
        return
    if saved:
        other = Path(saved).is_dir() and Path(saved).resolve() != Path(given).resolve()
    else:  # (the run's own data set, unless it is the run's own moved or copied)
        own = run_data.config.get("data")
        other = bool(own) and Path(str(own)).is_dir() and run_data.external
    if other:
        was = saved or "the run's own"
        raise GmvhError(path, f"saved with --data {was}, but --data "
                        f"{given} is given: its ROIs and marks were made on those clips (open "
                        "it without --data, or give another --session NAME; the session is "
                        "kept as it is)")  # fmt: skip


def _str(path: Any) -> str | None:
    """A --data/--tracks path as the session stores it: absolute, so that it names the same
    folder when the workbench is opened again from another directory."""
    return str(Path(path).resolve()) if path else None


def _first_pair(run: Path, run_data: Any) -> tuple[int, int] | None:
    """The pair `gmvh embed` chose, else the best ranked one."""
    from workbench.sources import read_chosen_pair

    chosen = None
    if (run / "axis_pairs.json").is_file():
        dim = run_data.latents.dim if run_data.latents is not None else None
        try:
            chosen = read_chosen_pair(run / "axis_pairs.json", dim)
        except GmvhError as exc:  # the best ranked pair instead, and say so in the panel
            message = f"{exc}; showing the best ranked pair"
            log.warning("%s", message)
            run_data.warnings.append(message)
    if chosen is None and run_data.axis_pairs:
        chosen = (run_data.axis_pairs[0].i, run_data.axis_pairs[0].j)
    return chosen


def _orphaned(sessions_dir: Path) -> list[str]:
    """Sessions (name, then the run they name) of the folder whose run is not there: a moved
    run's default session is another name's (of its path), so it opened a new one without a
    word and the old one looked lost."""
    from workbench import state as S

    found = []
    for path in sorted(sessions_dir.glob("*.json")) if sessions_dir.is_dir() else []:
        try:
            run = S.load_session(sessions_dir, path.stem).run
        except GmvhError:
            continue  # (unreadable: opening it says why)
        if run and not Path(run).is_dir():
            found.append(f"{path.stem} (of {run})")
    return found


def _default_name(run: Path, sessions_dir: Path) -> str:
    """The run folder's name, plus a hash of its full path: two runs both called `run` (every
    `gmvh demo --out DIR` makes DIR/run) get sessions of their own. A session saved under the
    bare name (before the hash) for this very run is still opened under it."""
    from workbench import state as S

    path = Path(run).resolve()
    name = "".join(c if (c.isascii() and c.isalnum()) or c in "_-." else "_" for c in path.name)
    bare = (name or "session")[:64].lstrip("._-") or "session"
    try:
        old = S.session_path(sessions_dir, bare)
    except GmvhError:  # (a folder of that name: not this run's session)
        old = Path(sessions_dir) / f"{bare}.json"
    if old.is_file():
        try:
            if Path(S.load_session(sessions_dir, bare).run).resolve() == path:
                return bare
        except GmvhError:
            pass  # unreadable: not this run's; open_state reports it if it is asked for
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:8]
    return f"{bare[:55]}-{digest}"


def _check_run_tracker(run: Path, checkpoint: Path) -> None:
    """A run whose tracks were made by CoTracker (RUN/inputs.json), and `checkpoint` holding
    the weights they recorded: said before any server starts (it was ignored for an LK run,
    and wrong weights showed only when a re-tracking started)."""
    from gmvh_core.learn.inputs import read_inputs
    from gmvh_core.tracking.config import TrackConfig
    from gmvh_core.tracking.cotracker import relocated

    rec = read_inputs(run)
    if rec is not None:  # (a run of an older gmvh: checked when a re-tracking starts)
        relocated(TrackConfig.from_json(rec["track_config"]), checkpoint, None,
                  "--cotracker-checkpoint")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from workbench import controller, export, viewer
    from workbench import log as L
    from workbench.export import check_export_folder

    if not args.headless and (args.save is not None or args.export is not None):
        raise GmvhError(
            None, "--save and --export are written by a --headless run; add --headless (the "
            "live workbench exports from its panel)",
        )  # fmt: skip
    given = [(flag, n) for flag, n in (("--rerun-port", args.rerun_port),
             ("--web-port", args.web_port), ("--viser-port", args.viser_port)) if n]  # fmt: skip
    for k, (flag, n) in enumerate(given):  # (the viewer started, then "did not start", or
        # "panel port was taken meanwhile: start the workbench again", which could not help)
        if (other := next((f for f, m in given[k + 1 :] if m == n), None)) is not None:
            raise GmvhError(None, f"{flag} and {other} are both {n}: each server needs a port "
                            "of its own")  # fmt: skip
    if args.cotracker_checkpoint is not None:  # (before any server starts)
        from gmvh_core.tracking.cotracker import checkpoint_file

        if args.headless:
            raise GmvhError(None, "--cotracker-checkpoint is for re-tracking in the live "
                            "workbench; a --headless run tracks nothing")  # fmt: skip
        args.cotracker_checkpoint = checkpoint_file(str(args.cotracker_checkpoint))
        _check_run_tracker(args.run, args.cotracker_checkpoint)
    if args.headless:  # the outputs first, before the run and its data are loaded
        if args.save is None and args.export is None:
            raise GmvhError(None, "--headless needs --save FILE.rrd or --export DIR")
        if args.export is not None:
            check_export_folder(Path(args.export), Path(args.sessions_dir), run=Path(args.run))
        if args.save is not None:
            if Path(args.save).suffix != ".rrd":  # never over a session, a run's file, ...
                raise GmvhError(args.save, "--save writes a Rerun recording: give a FILE.rrd")
            check_out_file(args.save, "--save", probe=True)
            check_not_inside_outputs(Path(args.save), "--save")
            viewer.check_rrd_out(Path(args.save), "--save")
    state = open_state(args)
    blueprint = L.blueprint()
    if args.headless:
        if args.save is not None:
            rrd = viewer.RrdFile(Path(args.save), blueprint, controller.APP_ID)
            shown = controller.Workbench(state, rrd.factory)
            export.refuse_damaged(shown, shown.current_key(), "saved")  # (before any file:
            # with --export too, the .rrd was written, then the export refused)
            shown.show_clip()
            rrd.write()
            print(f"wrote {args.save}")
        if args.export is not None:
            bench = controller.Workbench(state, lambda key: _null_recording())
            earlier = export.exported_clip(Path(args.export))  # (the panel said it; this did not)
            done = export.export(bench, args.export)
            print(f"exported to {done}{export.replaced_note(earlier)}")
        return 0
    return serve(args, state, blueprint)


def _null_recording() -> Any:
    import rerun as rr

    rec = rr.RecordingStream("gmvh_workbench_export")
    rec.memory_recording()
    return rec


def _stop_on_signals() -> None:
    """SIGTERM and SIGHUP stop the workbench like Ctrl-C: the viewer is stopped, not orphaned."""
    if threading.current_thread() is not threading.main_thread():
        return

    def stop(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, stop)


def host_warning(host: str) -> str | None:
    """A warning when the servers would be reachable from other machines (they have no login:
    whoever reaches the panel can edit the session); a GmvhError for an address that is not
    this machine's."""
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError as exc:
        raise GmvhError(None, f"--host {host}: not an address here ({exc})") from None
    if all(ipaddress.ip_address(str(info[4][0]).split("%")[0]).is_loopback for info in infos):
        return None
    return (
        f"--host {host}: the viewer and the panel are reachable from other machines and have no "
        "login (anyone who reaches the panel can edit this session"
        + (
            ", and so can a web page at that port on any host their browsers open)"
            if host in WILDCARDS
            else ")"
        )  # fmt: skip
    )


WILDCARDS = ("0.0.0.0", "::", "")


def panel_origins(host: str, port: int) -> list[str | re.Pattern[str] | None]:
    """The browser origins whose pages may open the panel's WebSocket: a page on this machine
    (127.0.0.1, localhost or [::1] at any port: an SSH or editor tunnel forwards the panel to
    another local port), its own page at the address it is bound to, and clients that send no
    Origin (not a browser: a local process, which can reach the user's files anyway). A
    wildcard bind takes any host at the panel's port (its collaborators type this machine's
    name or any of its addresses; the warning for such a --host says so)."""
    local = re.compile(r"https?://(127\.0\.0\.1|localhost|\[::1\])(:\d+)?")
    if host in WILDCARDS:
        return [None, local, re.compile(rf"https?://[^/]+:{port}")]
    named = f"[{host}]" if ":" in host and not host.startswith("[") else host
    return [None, local, *(f"{scheme}://{named.lower()}:{port}" for scheme in ("http", "https"))]


_SERVE_LOCK = threading.Lock()  # (one panel server made at a time: the patch is process-wide)


@contextlib.contextmanager
def _origins_checked(origins: list[str | re.Pattern[str] | None]) -> Iterator[list[bool]]:
    """While the viser server is made, its WebSocket server checks the Origin header.

    viser 1.1 checks none, so any web page the user opened could connect to the panel on
    127.0.0.1 (browsers let pages open WebSockets to loopback; the port can be scanned),
    read it and press its buttons: edit the session, export anywhere (cross-site WebSocket
    hijacking). websockets' `serve` refuses other origins with HTTP 403 when given `origins`;
    viser calls it (by its module attribute) only while the server starts, and
    `ViserServer()` returns once it is bound. Yields a list that holds True once `serve` was
    called through the check (a viser that starts its server otherwise is refused)."""
    import websockets.asyncio.server as wss

    called: list[bool] = []
    with _SERVE_LOCK:
        original = wss.serve

        def serve(*args: Any, **kwargs: Any) -> Any:
            kwargs.setdefault("origins", origins)
            called.append(True)
            return original(*args, **kwargs)

        wss.serve = serve  # type: ignore[assignment,misc]
        try:
            yield called
        finally:
            wss.serve = original  # type: ignore[misc]


def panel_server(host: str, port: int) -> Any:
    """The viser server of the panel on `host`:`port`, taking WebSockets from its own pages
    only (`panel_origins`)."""
    import viser

    with _origins_checked(panel_origins(host, port)) as called:
        server = viser.ViserServer(host=host, port=port, verbose=False)
    if not called:  # (the check would be off without a word: the panel open to any page)
        server.stop()
        raise GmvhError(None, f"viser {_version('viser')} starts its server in a way gmvh "
                        "cannot check the Origin of: install the viser that constraints.txt "
                        "names")  # fmt: skip
    if server.get_port() != port:  # (viser tries the next port when one is taken)
        server.stop()
        raise GmvhError(None, f"panel port {port} was taken meanwhile: start the workbench again")
    return server


def _version(package: str) -> str:
    from importlib.metadata import version

    return version(package)


def serve(args: argparse.Namespace, state: Any, blueprint: Any) -> int:
    from workbench import controller, export, viewer
    from workbench.export import check_export_folder
    from workbench.panel import Panel

    warning = host_warning(args.host)  # (an address this machine has, before any server)
    if warning:
        log.warning("%s", warning)
    for flag, asked in (("--rerun-port", args.rerun_port), ("--web-port", args.web_port),
                        ("--viser-port", args.viser_port)):  # fmt: skip
        if asked:
            viewer.check_free(args.host, asked, flag)
    # (a read-only working folder: every change would be refused, as its session is not saved)
    sessions = state.sessions_dir.absolute()
    check_can_make(sessions, sessions, "--sessions-dir (the session is saved on every change)")
    around = output_around(sessions, itself=True)  # (a sessions/ folder in a data set reads as
    if around is not None:  # a material; in a run, as a file `gmvh train --resume` refuses)
        folder, marker, kind = around
        raise GmvhError(sessions, f"--sessions-dir lies inside {kind} {folder} ({marker}): "
                        "give a folder outside it, or start the workbench elsewhere")  # fmt: skip
    _stop_on_signals()
    rerun_viewer = viewer.start_viewer(args.host, args.rerun_port, args.web_port, args.native)
    server, bench = None, None
    try:
        factory = viewer.grpc_factory(rerun_viewer.grpc_url, blueprint, controller.APP_ID)
        bench = controller.Workbench(state, factory)
        if args.cotracker_checkpoint is not None:
            bench.cotracker_checkpoint = str(args.cotracker_checkpoint)
        bench.show_clip()
        port = args.viser_port or viewer.free_port(args.host)
        server = panel_server(args.host, port)

        def checked_export(folder: str) -> Path:
            check_export_folder(Path(folder), Path(args.sessions_dir), Path(args.run))
            return export.export(bench, folder)

        where = (rerun_viewer.web_url if rerun_viewer.web_url
                 else f"native window (gRPC {rerun_viewer.grpc_url})")  # fmt: skip
        panel = Panel(server, bench, export=checked_export, viewer=where)
        print(f"Rerun viewer: {where}")
        print(f"viser panel:  http://{args.host}:{server.get_port()}")
        print(
            f"session:      {state.sessions_dir / (state.name + '.json')} (saved on every change)"
        )
        end = time.monotonic() + args.seconds if args.seconds else None
        while end is None or time.monotonic() < end:
            panel.poll()
            time.sleep(0.2)
        log.info("--seconds %g over: stopping the workbench; %s", args.seconds,
                 _session_said(state))  # fmt: skip
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM or SIGHUP, whenever it comes
        log.info("stopping the workbench; %s", _session_said(state))
    finally:
        if server is not None:
            server.stop()
        if bench is not None and bench.rec is not None:
            try:
                bench.rec.flush(timeout_sec=2.0)
                bench.rec.disconnect()
            except RuntimeError as exc:  # Ctrl-C reaches the viewer process first
                log.info("Rerun viewer already closed (%s)", exc)
        rerun_viewer.stop()
    return 0


def _session_said(state: Any) -> str:
    """What the stop line says of the session: saved (on every change), or that nothing was
    changed, so no file was written (it said "saved" of a file that was not there)."""
    path = state.sessions_dir / (state.name + ".json")
    if path.is_file():
        return f"the session is saved in {path}"
    return f"nothing was changed, so no session file was written ({path})"
