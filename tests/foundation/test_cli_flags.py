"""The `gmvh` entry point: flags out of range stop at argparse (exit 2, the flag named),
`kill` (SIGTERM) unwinds like Ctrl-C, so temporary files go, and building the parser (`gmvh
--help`, every command's start) loads none of the heavy libraries."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from workbench import cli


def test_sigterm_becomes_an_interrupt(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """During a command SIGTERM raises an interrupt; after it the process's own handlers are
    back (a script that called main() kept gmvh's SIGTERM handler: found by a review)."""
    from gmvh_core.errors import TERMINATED, new_command_signals

    before = signal.getsignal(signal.SIGTERM)
    during: list[object] = []
    materials = cli.build_parser

    def watched() -> object:
        during.append(signal.getsignal(signal.SIGTERM))
        return materials()

    monkeypatch.setattr(cli, "build_parser", watched)
    try:
        assert cli.main(["materials"]) == 0
        assert during == [cli.terminate]
        assert signal.getsignal(signal.SIGTERM) is before
        new_command_signals()
        with pytest.raises(KeyboardInterrupt):
            cli.terminate(signal.SIGTERM, None)
    finally:
        signal.signal(signal.SIGTERM, before)
        TERMINATED.clear()  # (the handler's flag: of this process's command, not of others)
        new_command_signals()
    assert "materials from" in capsys.readouterr().out


def test_a_sigterm_swallowed_on_its_way_still_stops_the_command(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Found by a walkthrough: a SIGTERM that landed in a weakref callback (tqdm's WeakSet)
    had its Terminated printed and ignored by Python; the study ran on and exited 0. The
    handler's flag now stops the command when it returns, and a study before its next stage."""
    import argparse

    from gmvh_core.errors import TERMINATED, Terminated
    from workbench import demo

    def swallowed(args: argparse.Namespace) -> int:
        try:
            cli.terminate(signal.SIGTERM, None)
        except Terminated:  # (as Python does with an exception raised in a __del__)
            pass
        return 0

    parser = argparse.ArgumentParser()
    parser.add_argument("--verbose", action="store_true")
    parser.set_defaults(func=swallowed, command="stand-in")
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    try:
        assert cli.main([]) == 143
        assert "gmvh: interrupted" in capsys.readouterr().err
        ran: list[list[str]] = []
        with pytest.raises(Terminated):  # the study's next stage is not started
            demo._call(lambda argv: ran.append(argv) or 0, ["train"])
        assert ran == []
    finally:
        TERMINATED.clear()
    parser.set_defaults(func=lambda args: 0)
    TERMINATED.set()  # (an earlier command's, in this process: each starts with it down)
    assert cli.main([]) == 0 and not TERMINATED.is_set()


def test_kill_exits_143_and_ctrl_c_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """As a shell reports a command the signal stopped: 128 + SIGTERM, 128 + SIGINT."""
    import argparse

    from gmvh_core.errors import Terminated

    for stop, code in ((Terminated, 143), (KeyboardInterrupt, 130)):

        def func(args: argparse.Namespace, stop: type[BaseException] = stop) -> int:
            raise stop

        parser = argparse.ArgumentParser()
        parser.add_argument("--verbose", action="store_true")
        parser.set_defaults(func=func, command="stand-in")
        monkeypatch.setattr(cli, "build_parser", lambda parser=parser: parser)
        assert cli.main([]) == code
        assert "gmvh: interrupted; finished results are kept" in capsys.readouterr().err


def test_an_interrupted_stage_command_is_said_once(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A study runs its stage commands through main(): Ctrl-C in one is said by the study."""
    import argparse

    def stage(args: argparse.Namespace) -> int:
        raise KeyboardInterrupt

    def study(args: argparse.Namespace) -> int:
        if cli.main(["stage"]) == 130:  # (as demo._call does)
            raise KeyboardInterrupt
        return 0

    parser = argparse.ArgumentParser()
    parser.add_argument("--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("stage").set_defaults(func=stage)
    sub.add_parser("study").set_defaults(func=study)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main(["study"]) == 130
    assert capsys.readouterr().err.count("gmvh: interrupted") == 1


def test_verbose_holds_for_a_studys_in_process_stage_commands() -> None:
    """`gmvh -v reproduce` runs each stage's command through main() without -v: the first one
    must not turn gmvh's debug lines off again."""
    import logging

    ours = [logging.getLogger(n) for n in ("gmvh_core", "workbench")]
    before = [lg.level for lg in ours]
    try:
        assert cli.main(["-v", "materials"]) == 0
        assert cli.main(["materials"]) == 0  # (a stage command)
        assert [lg.getEffectiveLevel() for lg in ours] == [logging.DEBUG, logging.DEBUG]
    finally:
        for lg, level in zip(ours, before, strict=True):
            lg.setLevel(level)


HEAVY = ("torch", "rerun", "viser", "numba", "pymunk", "scipy", "matplotlib")


def test_parser_loads_no_heavy_library() -> None:
    """They cost seconds (torch and numba most): each is loaded by the command that runs."""
    code = (
        "import sys; from workbench import cli; cli.build_parser(); "
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_lazy_package_names_still_import() -> None:
    from gmvh_core.analysis import rank_axis_pairs
    from gmvh_core.sim import simulate_clip

    assert callable(simulate_clip) and callable(rank_axis_pairs)
    with pytest.raises(ImportError):
        from gmvh_core.sim import no_such_name  # noqa: F401


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["train", "--data", "d", "--tracks", "t", "--out", "r", "--epochs", "0"], "--epochs"),
        (["train", "--data", "d", "--tracks", "t", "--out", "r", "--batch-size", "0"],
         "--batch-size"),
        (["train", "--data", "d", "--tracks", "t", "--out", "r", "--latent-dim", "0"],
         "--latent-dim"),
        (["simulate", "--out", "d", "--clips", "0"], "--clips"),
        (["bench", "train", "--train-clips", "0"], "--train-clips"),  # (it timed inference only)
        (["bench", "train", "--threads", "-1"], "--threads"),
        (["analyze", "r", "--seed-epochs", "-1"], "--seed-epochs"),
        (["bench", "track", "--workers", "0"], "--workers"),
        (["bench", "sim", "--convergence-beds", "-1"], "--convergence-beds"),
        (["simulate", "--out", "d", "--workers", "0"], "--workers"),
        (["track", "d", "--out", "t", "--max-clips", "0"], "--max-clips"),
        (["track", "d", "--out", "t", "--frame-stride", "-1"], "--frame-stride"),
        (["track", "d", "--out", "t", "--frame-stride", "1.5"], "--frame-stride"),
        (["physics", "--beds", "0"], "--beds"),
        (["evaluate", "r", "--sweep", "a,b"], "--sweep"),
        (["evaluate", "r", "--sweep", "2,0"], "--sweep"),  # (a plain error without usage)
        (["evaluate", "r", "--sweep", "1,4"], "--sweep"),  # (a latent of 1: refused at once,
        # not after the baselines trained)
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--force-offset-s", "nan"],
         "--force-offset-s"),
        (["workbench", "r", "--rerun-port", "99999"], "--rerun-port"),
        (["workbench", "r", "--seconds", "-1"], "--seconds"),
        (["reproduce", "--clips", "0"], "--clips"),
        (["estimate", "r", "--video", "v", "--entry-edge", "diagonal"], "--entry-edge"),
        (["reproduce", "--clips", "3"], "--clips"),  # 1 training clip each: no calibration
        (["reproduce", "--frames", "1"], "--frames"),
        (["estimate", "r", "--video", "v", "--depth-m", "0"], "--depth-m"),
        (["estimate", "r", "--video", "v", "--depth-m", "1e308"], "--depth-m"),  # (an inf density)
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--depth-m", "1e-9"],
         "--depth-m"),
        (["estimate", "r", "--video", "v", "--phase-start-s", "nan"], "--phase-start-s"),
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--phase-end-s", "inf"],
         "--phase-end-s"),
        (["analyze", "r", "--lomo-clips", "3"], "--lomo-clips"),
        (["analyze", "r", "--lomo-epochs", "0"], "--lomo-epochs"),
        (["analyze", "r", "--seeds", "0"], "--seeds"),
        (["estimate", "r", "--video", "v", "--bootstrap", "0"], "--bootstrap"),
        (["estimate", "r", "--video", "v", "--bootstrap", "19"], "--bootstrap"),
        (["train", "--data", "d", "--tracks", "t", "--out", "r", "--threads", "0"], "--threads"),
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--row", "-1"], "--row"),
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--first-frame", "-5"],
         "--first-frame"),
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--max-side", "8"],
         "--max-side"),
        (["track", "d", "--out", "t", "--executor", "prcess"], "--executor"),
        (["physics", "--seed", "-1"], "--seed"),
        (["simulate", "--out", "d", "--seed", "-1"], "--seed"),
        (["reproduce", "--seed", str(2**32)], "--seed"),
        (["train", "--data", "d", "--tracks", "t", "--out", "r", "--seed", "x"], "--seed"),
        (["estimate", "r", "--video", "v", "--seed", "-1"], "--seed"),
        (["bench", "train", "--seed", "-2"], "--seed"),
        (["bench", "workbench", "--repeats", "0"], "--repeats"),
        (["bench", "workbench", "--changes", "0"], "--changes"),
        (["simulate", "--out", "d", "--depth-cm", "inf"], "--depth-cm"),
        (["simulate", "--out", "d", "--speed-mps", "-1"], "--speed-mps"),
        (["simulate", "--out", "d", "--sim-speed-mps", "inf"], "--sim-speed-mps"),
        (["simulate", "--out", "d", "--speed-mps", "1e300"], "--speed-mps"),
        (["simulate", "--out", "d", "--depth-cm", "1500"], "--depth-cm"),
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--speed-mps", "1e300"],
         "--speed-mps"),
    ],
)  # fmt: skip
def test_flags_out_of_range(argv: list[str], flag: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}:" in err and "Traceback" not in err


def test_a_force_csvs_column_flags_where_only_ingest_reads_them(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`estimate --layout wide` was a bare "unrecognized arguments" (its column flags are
    estimate's own since session 48)."""
    with pytest.raises(SystemExit) as exc:
        cli.main(["estimate", "r", "--video", "v.mp4", "--layout", "wide", "--row=2"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments: --layout wide --row=2; a force CSV of other layouts is " \
        "read by `gmvh ingest`" in err  # fmt: skip
    assert "estimate its clip folder, with `--force CLIP/force.csv` for a density" in err
    with pytest.raises(SystemExit):
        cli.main(["estimate", "r", "--video", "v.mp4", "--colour", "red"])
    assert "gmvh ingest" not in capsys.readouterr().err  # (another unknown flag: as argparse)


def test_a_closed_pipe_ends_quietly() -> None:
    """`gmvh materials | head`: the reader goes early; no error line, the SIGPIPE status."""
    code = "import sys; from workbench import cli; sys.exit(cli.main(['materials', '--json']))"
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before gmvh writes a byte
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert err == ""


def test_help_shows_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    """A flag's default is in its help (the servers' address above all); not twice."""
    with pytest.raises(SystemExit):
        cli.main(["workbench", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "address both servers bind to (default: 127.0.0.1)" in out
    assert "data set (default: the run's own)" in out and "own) (default" not in out
    assert "--headless no servers" in out  # a switch shows no default
    assert "viewer gRPC port (0: a free one) --web-port" in out  # its text says it already
    with pytest.raises(SystemExit):
        cli.main(["analyze", "--help"])
    assert "(default: [])" not in capsys.readouterr().out  # a repeatable flag given none


def test_version_names_the_package_and_commit(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    from gmvh_core.provenance import git_commit

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"gmvh {version('gmvh')} (commit {git_commit()})\n"


def test_max_side_zero_keeps_the_full_size(capsys: pytest.CaptureFixture[str]) -> None:
    """0 or a side >= 16, for ingest and estimate alike (ingest's full size: test_ingest_cli)."""
    from gmvh_core.args import max_side_arg

    assert (max_side_arg("0"), max_side_arg("16"), max_side_arg("1280")) == (0, 16, 1280)
    ingest = ["ingest", "--video", "v.mp4", "--material", "m", "--out", "d"]
    for command in (ingest, ["estimate", "run", "--video", "v.mp4"]):
        with pytest.raises(SystemExit) as exc:
            cli.main([*command, "--max-side", "8"])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "argument --max-side: must be 0 (full size) or >= 16, not 8" in err


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this system")
def test_a_full_standard_output_is_named() -> None:
    """`gmvh materials > /dev/full` said "No space left on device", naming no file."""
    code = "import sys; from workbench import cli; sys.exit(cli.main(['materials']))"
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-c", code], stdout=full, stderr=subprocess.PIPE,
                              text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr == "gmvh: error: standard output: No space left on device\n"
    code = "import sys; from workbench import cli; sys.exit(cli.main(['--help']))"  # (argparse
    with open("/dev/full", "w") as full:  # swallowed the refused write: exit 0, no word)
        proc = subprocess.run([sys.executable, "-c", code], stdout=full, stderr=subprocess.PIPE,
                              text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr == "gmvh: error: standard output: No space left on device\n"


def test_grid_and_roi_values_must_be_whole_numbers() -> None:
    """2.5 used to round to 2 (half to even) without a word, where the error says integers."""
    from gmvh_core.args import parse_ints, parse_roi
    from gmvh_core.errors import GmvhError

    assert parse_ints("11,12", 2, "--grid R,N") == (11, 12)
    assert parse_roi("100,150,1e2,80.0") == [100, 150, 100, 80]
    for text in ("2.5,3.5", "11,12.4"):
        with pytest.raises(GmvhError, match="--grid R,N must be 2 integers"):
            parse_ints(text, 2, "--grid R,N")
    with pytest.raises(GmvhError, match="--roi X,Y,W,H must be 4 integers"):
        parse_roi("100.4,150.6,40,40")


def test_material_takes_several_names_as_track_does() -> None:
    """`simulate --material millet coffee_bean` said "unrecognized arguments: coffee_bean"."""
    parser = cli.build_parser()
    for argv in (["simulate", "--out", "d"], ["track", "d", "--out", "t"],
                 ["bench", "sim"]):  # fmt: skip
        args = parser.parse_args([*argv, "--material", "millet", "coffee_bean"])
        assert args.material == ["millet", "coffee_bean"]
        again = parser.parse_args([*argv, "--material", "millet", "--material", "rice"])
        assert again.material == ["millet", "rice"]


def test_a_command_says_each_warning_once(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A warning about the data was said at every calibration an analyze makes (20 times over
    its seeds and controls): a command says each warning's text once, other warnings and
    INFO lines as often as they come, and the next command says it again."""
    import logging

    from gmvh_core.sim import command as sim_command

    log = logging.getLogger("gmvh_core.analysis.calibrate")

    def noisy(args: object) -> int:
        for text in ("few degrees of freedom", "few degrees of freedom", "another one"):
            log.warning("%s", text)
        log.info("a step")
        log.info("a step")
        return 0

    monkeypatch.setattr(sim_command, "cmd_materials", noisy)
    with caplog.at_level(logging.INFO):
        assert cli.main(["materials"]) == 0
        assert cli.main(["materials"]) == 0
    said = [r.getMessage() for r in caplog.records]
    once = ["few degrees of freedom", "another one", "a step", "a step"]
    assert said == once + once
    assert not any(isinstance(f, cli.SaidOnce) for h in logging.getLogger().handlers
                   for f in h.filters)  # (taken off when the command ends)  # fmt: skip


def test_a_negative_roi_reaches_the_rois_own_check() -> None:
    """`--roi -10,0,50,50` was argparse's "expected one argument", the ROI read as a flag."""
    parser = cli.build_parser()
    argv = ["track", "d", "--out", "t", "--roi", "-10,0,50,50", "--frame-stride", "2"]
    assert cli.joined_lists(argv)[4] == "--roi=-10,0,50,50"
    assert parser.parse_args(cli.joined_lists(argv)).roi == "-10,0,50,50"
    args = parser.parse_args(cli.joined_lists(["estimate", "r", "--video", "v", "--roi",
                                               "-1,-2,30,40"]))  # fmt: skip
    assert args.roi == [-1, -2, 30, 40]
    plain = ["simulate", "--out", "d", "--seed", "-1", "-v"]  # (no list: argparse's own way)
    assert cli.joined_lists(plain) == plain
    after = ["pairs", "--", "-1,2"]  # (positional after "--": as it is)
    assert cli.joined_lists(after) == after


def test_a_closed_or_odd_standard_output_is_left_as_it_is(monkeypatch: pytest.MonkeyPatch) -> None:
    """stdout closed at start (`gmvh ... >&-`: sys.stdout is None, print does nothing) was
    wrapped, then every print failed with a traceback; a script's stdout whose write returns
    None (a tee) failed at every print."""
    monkeypatch.setattr(sys, "stdout", None)
    assert cli.main(["materials"]) == 0
    assert sys.stdout is None

    class Tee:
        def __init__(self) -> None:
            self.text: list[str] = []

        def write(self, text: str) -> None:
            self.text.append(text)

        def flush(self) -> None:
            pass

    tee = Tee()
    monkeypatch.setattr(sys, "stdout", tee)
    assert cli.main(["materials"]) == 0
    assert sys.stdout is tee and "millet" in "".join(tee.text)


SECOND_SIGNAL = """
import argparse, os, signal, sys, time
from pathlib import Path
from workbench import cli

tmp = Path(sys.argv[1])

def command(args):
    tmp.write_text("half")
    try:
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C ...
        time.sleep(5)
    except KeyboardInterrupt:
        os.kill(os.getpid(), signal.SIGTERM)  # ... and `timeout`'s SIGTERM on top of it
        time.sleep(0.2)  # (the handler runs here: it raised inside this cleanup)
        tmp.unlink()
        raise
    return 0

parser = argparse.ArgumentParser()
parser.add_argument("--verbose", action="store_true")
parser.set_defaults(func=command, command="stand-in")
cli.build_parser = lambda: parser
before = signal.getsignal(signal.SIGINT)
code = cli.main([])
assert signal.getsignal(signal.SIGINT) is before  # (Python's own again after the command)
sys.exit(code)
"""


def test_a_second_signal_during_the_cleanup_of_the_first_is_let_pass(tmp_path: Path) -> None:
    """Found by a QA sweep: under `timeout` or torchrun a command gets two signals (the
    command's and its group's); the second raised inside the first one's cleanup, which left
    a temporary file (`.history.json.*.tmp`) and printed a traceback. Now the cleanup ends,
    and the command says its one line and exits 130."""
    tmp = tmp_path / ".x.tmp"
    proc = subprocess.run([sys.executable, "-c", SECOND_SIGNAL, str(tmp)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 130, proc.stderr
    from gmvh_core.errors import INTERRUPTED

    assert proc.stderr.strip().splitlines() == [INTERRUPTED], proc.stderr
    assert not tmp.exists()


def test_a_stop_signal_long_after_the_first_raises_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """A first KeyboardInterrupt may be swallowed (in a __del__): one REPEAT_S later Ctrl-C
    stops the command again, and each command starts with none had."""
    from gmvh_core import errors

    now = [100.0]
    monkeypatch.setattr("time.monotonic", lambda: now[0])
    errors.new_command_signals()
    try:
        with pytest.raises(KeyboardInterrupt):
            errors.interrupt(signal.SIGINT, None)
        now[0] += errors.REPEAT_S / 2
        errors.terminate(signal.SIGTERM, None)  # (let pass: the first one's cleanup runs)
        assert errors.TERMINATED.is_set()
        now[0] += errors.REPEAT_S
        with pytest.raises(KeyboardInterrupt):
            errors.interrupt(signal.SIGINT, None)
        errors.new_command_signals()
        assert not errors.TERMINATED.is_set()
        with pytest.raises(errors.Terminated):
            errors.terminate(signal.SIGTERM, None)
    finally:
        errors.new_command_signals()
