"""The `gmvh` command: the one place that sees both packages.

Each area contributes subcommands through a module with `register(subparsers)`; each
`register` adds parsers whose `func` default takes the parsed arguments and returns an exit
code. User errors (GmvhError) and paths the system refuses (OSError: a folder that cannot be
written, a file where a folder should be) become one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import signal
import sys
import threading
from typing import Any, NoReturn

from gmvh_core.errors import (
    INTERRUPTED,
    TERMINATED,
    GmvhError,
    Terminated,
    interrupt,
    new_command_signals,
    os_error_line,
    terminate,
)

COMMAND_MODULES = (
    "gmvh_core.sim.command",  # simulate, materials, physics
    "gmvh_core.ingest",  # ingest
    "gmvh_core.tracking.command",  # track
    "gmvh_core.learn.command",  # train, evaluate
    "gmvh_core.analysis.command",  # embed, pairs, estimate, analyze
    "workbench.demo",  # demo, reproduce, publish
    "workbench.app",  # workbench
    "workbench.benchcmd",  # bench
)


class _HelpFormatter(argparse.HelpFormatter):
    """Help that shows a flag's default when it has one and its text does not already say."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            default is None
            or default is False
            or default == argparse.SUPPRESS
            or (isinstance(default, list | tuple) and not default)  # repeatable, none given
            or "default" in text.lower()
            or f"{default}:" in text  # says what the default means ("0: a free one")
            or not action.option_strings
            or action.nargs == 0
        ):
            return action.help
        return f"{text} (default: %(default)s)"


INGEST_ONLY = ("--layout", "--row")  # (estimate names a CSV's columns as ingest does)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """argparse's error, with the way on for a force CSV's layout flags given where only
        `gmvh ingest` reads them (`estimate --layout wide` was a bare "unrecognized")."""
        words = message.split()
        if message.startswith("unrecognized arguments") and any(
            w.split("=")[0] in INGEST_ONLY for w in words
        ):
            message += ("; a force CSV of other layouts is read by `gmvh "
                        "ingest` (docs/INGEST.md): ingest the recording, then estimate its clip "
                        "folder, with `--force CLIP/force.csv` for a density")  # fmt: skip
        super().error(message)

    def _print_message(self, message: str, file: Any = None) -> None:
        """argparse's, without swallowing a refused write: `gmvh --help > /dev/full` exited 0
        with nothing written (the OSError now becomes the one line about standard output)."""
        target = file or sys.stderr
        if message and target is not None:  # (None: closed at start, as argparse has it)
            target.write(message)


class _Version(argparse.Action):
    """`gmvh --version`: the package version and the commit of its source tree (git is asked
    only when the flag is given)."""

    def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        from importlib.metadata import PackageNotFoundError, version

        from gmvh_core.provenance import git_commit

        try:
            number = version("gmvh")
        except PackageNotFoundError:
            number = "not installed"
        print(f"gmvh {number} (commit {git_commit()})")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gmvh",
        description="gmvh: learn granular-material properties from video and force "
        "(simulate or ingest, track, train, evaluate, estimate; inspect in the workbench).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action=_Version, nargs=0, help="version and git commit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


NEGATIVE_LIST = re.compile(r"-\d[\d.eE+-]*(,[\d.eE+-]*)+")  # "-10,0,50,50"


def joined_lists(argv: list[str]) -> list[str]:
    """`--roi -10,0,50,50` as `--roi=-10,0,50,50`: argparse reads a value that starts with
    "-" and is no plain number as a flag ("expected one argument", where the ROI's own check
    says what is wrong). A flag's parser may still raise GmvhError."""
    out: list[str] = []
    for k, token in enumerate(argv):
        if token == "--":  # (what follows is positional, as argparse has it)
            return out + argv[k:]
        if out and NEGATIVE_LIST.fullmatch(token) and out[-1].startswith("--") \
                and "=" not in out[-1]:  # fmt: skip
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


_DEPTH = threading.local()  # how many main() calls this thread is inside (a study's stages)


def main(argv: list[str] | None = None) -> int:
    _DEPTH.n = getattr(_DEPTH, "n", 0) + 1
    outer = _DEPTH.n == 1 and threading.current_thread() is threading.main_thread()
    stdout = sys.stdout
    if outer and stdout is not None and not isinstance(stdout, NamedStdout):  # (None: closed
        # at start, `gmvh ... >&-`, where print does nothing)
        sys.stdout = NamedStdout(stdout)
    sigint = None  # (Python's own handler, put back after: a script's process goes on)
    sigterm = signal.getsignal(signal.SIGTERM) if outer else None  # (_main sets it: put back)
    if outer and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        sigint = signal.signal(signal.SIGINT, interrupt)  # (a second one let pass: see there)
    try:
        code = _main(argv)
        if outer and sys.stdout is not None:  # (what is still buffered: else a refusal at
            sys.stdout.flush()  # exit is said by no one)
        return code
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except OSError as exc:  # the flush above
        print(f"gmvh: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    finally:
        _DEPTH.n -= 1
        if outer:
            sys.stdout = stdout
        if sigint is not None:
            signal.signal(signal.SIGINT, sigint)
        if sigterm is not None:
            signal.signal(signal.SIGTERM, sigterm)
        if _DEPTH.n == 0:
            for handler, once in _ONCE:
                handler.removeFilter(once)
            _ONCE.clear()


class NamedStdout:
    """sys.stdout whose refused writes name it: `gmvh materials > /dev/full` said "No space
    left on device" and no file (a print's OSError has none)."""

    NAME = "standard output"

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def _named(self, method: str, *args: Any) -> Any:
        try:
            return getattr(self._inner, method)(*args)
        except OSError as exc:
            exc.filename = exc.filename if exc.filename is not None else self.NAME
            raise

    def write(self, text: str) -> Any:
        return self._named("write", text)  # (a script's tee may return None)

    def flush(self) -> None:
        self._named("flush")

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class SaidOnce(logging.Filter):
    """Drops a warning whose text this command already said: a warning about the data (the
    spread within a material resting on few degrees of freedom) was said at every calibration
    an analyze makes, 20 times for its seeds and controls."""

    def __init__(self) -> None:
        super().__init__()
        self.said: set[tuple[str, int, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.name, record.levelno, record.getMessage())
        if key in self.said:
            return False
        self.said.add(key)
        return True


_ONCE: list[tuple[logging.Handler, SaidOnce]] = []  # the filters the running command added


def _main(argv: list[str] | None) -> int:
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, terminate)  # `kill` cleans up as Ctrl-C does
    if _DEPTH.n == 1:
        new_command_signals()  # (a command's own; a study's stages keep the study's)
        if parent := os.environ.pop("GMVH_DIE_WITH", None):  # a study's stage command
            from gmvh_core.parallel import die_with_parent  # (parallel.DIE_WITH_ENV)

            die_with_parent(int(parent))
    try:
        parser = build_parser()  # (light: no torch, rerun or viser; test_cli_flags.py checks)
        args = parser.parse_args(joined_lists(sys.argv[1:] if argv is None else argv))
        logging.basicConfig(  # other libraries' warnings; gmvh's own lines from INFO on
            level=logging.DEBUG if args.verbose else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        if _DEPTH.n == 1:  # each warning once a command (a study's stages: once a study)
            for handler in logging.getLogger().handlers:
                _ONCE.append((handler, SaidOnce()))  # (each handler its own: they see the
                handler.addFilter(_ONCE[-1][1])  # same record one after the other)
        # (torch logs cache stats at INFO on exit); a study's stage commands run in-process
        # and keep its -v: a level once set is changed only by -v
        for ours in ("gmvh_core", "workbench"):
            mine = logging.getLogger(ours)
            if args.verbose or mine.level == logging.NOTSET:
                mine.setLevel(logging.DEBUG if args.verbose else logging.INFO)
        if args.command == "train" and (
            getattr(args, "rerun", False) or getattr(args, "rerun_save", None)
        ):
            import workbench.live

            streamer = workbench.live.streamer_from_args(args)
            args.epoch_callbacks = [streamer]
            try:
                code = int(args.func(args) or 0)
            except BaseException:  # a viewer started for a training that never streamed
                if streamer.epochs == 0:
                    if streamer.viewer is not None:
                        streamer.viewer.stop()
                    streamer.discard()  # (an earlier FILE.rrd stays as it was)
                raise  # (else --rerun-save's file is written at exit)
            try:
                streamer.close()  # --rerun-save's file now (else at exit)
            except OSError as exc:  # (a full disk): one line, saying the run is not affected
                raise GmvhError(None, f"{os_error_line(exc)}: the training stream is not "
                                f"written (the run in {args.out} is)") from None  # fmt: skip
            return code
        code = int(args.func(args) or 0)
        if TERMINATED.is_set():  # (its Terminated was swallowed: errors.TERMINATED)
            raise Terminated
        return code
    except GmvhError as exc:
        if _DEPTH.n > 1:  # a study's stage command: the study says it, once, naming the stage
            raise  # (it printed its line here, and the study a second one after it)
        print(f"gmvh: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `gmvh materials | head`: the reader has gone, nothing to say
        _silence_stdout()
        return 141  # 128 + SIGPIPE, as a shell tool killed by the signal reports
    except OSError as exc:  # a path the system refuses (not writable, a file for a folder, ...)
        if _DEPTH.n > 1:
            raise GmvhError(None, os_error_line(exc)) from None
        print(f"gmvh: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # FFmpeg's own errors (PyAV's) that are not OSErrors: one line
        if type(exc).__module__.split(".")[0] != "av":
            raise
        name = getattr(exc, "filename", None)
        text = getattr(exc, "strerror", None) or str(exc)
        if _DEPTH.n > 1:
            raise GmvhError(name, f"{text} (FFmpeg)") from None
        print(f"gmvh: error: {f'{name}: ' if name else ''}{text} (FFmpeg)", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        if _DEPTH.n == 1:  # (a study's stage command leaves it to the study to say, once)
            print(INTERRUPTED, file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130  # 128 + SIGTERM / SIGINT, as shells


if __name__ == "__main__":
    sys.exit(main())
