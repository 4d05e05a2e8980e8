"""The `gmvh` entry point: `kill` (SIGTERM) unwinds like Ctrl-C, so temporary files go."""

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
