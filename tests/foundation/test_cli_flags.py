"""The `gmvh` entry point: flags out of range stop at argparse (exit 2, the flag named), and
`kill` (SIGTERM) unwinds like Ctrl-C, so temporary files go."""

from __future__ import annotations

import signal

import pytest

from workbench import cli


def test_sigterm_becomes_an_interrupt(capsys: pytest.CaptureFixture[str]) -> None:
    before = signal.getsignal(signal.SIGTERM)
    try:
        assert cli.main(["materials"]) == 0
        assert signal.getsignal(signal.SIGTERM) is cli._interrupt
        with pytest.raises(KeyboardInterrupt):
            cli._interrupt(signal.SIGTERM, None)
    finally:
        signal.signal(signal.SIGTERM, before)
    assert "materials from" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["train", "--data", "d", "--tracks", "t", "--out", "r", "--epochs", "0"], "--epochs"),
        (["simulate", "--out", "d", "--clips", "0"], "--clips"),
        (["simulate", "--out", "d", "--workers", "0"], "--workers"),
        (["track", "d", "--out", "t", "--max-clips", "0"], "--max-clips"),
        (["physics", "--beds", "0"], "--beds"),
        (["evaluate", "r", "--sweep", "a,b"], "--sweep"),
        (["ingest", "--video", "v", "--material", "m", "--out", "d", "--force-offset-s", "nan"],
         "--force-offset-s"),
        (["workbench", "r", "--rerun-port", "99999"], "--rerun-port"),
        (["workbench", "r", "--seconds", "-1"], "--seconds"),
        (["reproduce", "--clips", "0"], "--clips"),
        (["estimate", "r", "--video", "v", "--entry-edge", "diagonal"], "--entry-edge"),
    ],
)  # fmt: skip
def test_flags_out_of_range(argv: list[str], flag: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}:" in err and "Traceback" not in err
