"""A full disk while a Rerun recording is written (found by a walkthrough on a small tmpfs):
Rerun's own file sink hung `flush()` for good, past SIGTERM, or raised from its writer
thread, and left its half-written file. Now one line naming the file, exit 2, nothing left."""

from __future__ import annotations

import errno
import fnmatch
import os
import subprocess
import sys
from pathlib import Path

import pytest

from workbench.cli import main
from workbench.demo_data import DemoRun, write_demo_run


def full_disk_for(monkeypatch: pytest.MonkeyPatch, pattern: str) -> None:
    """fsync of a file whose name matches `pattern` fails as on a full disk (ENOSPC, and no
    file name: the system's error names none)."""
    real = os.fsync

    def fsync(fd: int) -> None:
        if fnmatch.fnmatch(os.path.basename(os.readlink(f"/proc/self/fd/{fd}")), pattern):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def test_headless_save_and_export_on_a_full_disk(
    demo: DemoRun,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "x.rrd").write_bytes(b"RRF2 an earlier recording")
    full_disk_for(monkeypatch, ".x.rrd.*.tmp")
    base = ["workbench", str(demo.run), "--headless", "--sessions-dir", str(tmp_path / "s")]
    assert main([*base, "--save", str(out / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"gmvh: error: {out / 'x.rrd'}: No space left on device"]
    assert sorted(p.name for p in out.iterdir()) == ["x.rrd"]  # no partial file
    assert (out / "x.rrd").read_bytes() == b"RRF2 an earlier recording"

    monkeypatch.undo()
    full_disk_for(monkeypatch, ".workbench.rrd.*.tmp")
    assert main([*base, "--export", str(tmp_path / "export")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"gmvh: error: {tmp_path / 'export' / 'workbench.rrd'}: No space left on device"]
    assert not (tmp_path / "export").exists() or not any((tmp_path / "export").iterdir())

    monkeypatch.undo()
    full_disk_for(monkeypatch, ".latent_map.png.*.tmp")  # (matplotlib's write named no file)
    assert main([*base, "--export", str(tmp_path / "export")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"gmvh: error: {tmp_path / 'export' / 'latent_map.png'}: No space left on device"
    ]


def test_a_training_stream_on_a_full_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    demo = write_demo_run(tmp_path / "demo", clips_per_material=3)
    full_disk_for(monkeypatch, ".t.rrd.*.tmp")
    run, out = tmp_path / "run", tmp_path / "out"
    argv = ["train", "--data", str(demo.data), "--tracks", str(demo.tracks), "--out", str(run),
            "--preset", "tiny", "--epochs", "2", "--rerun-save", str(out / "t.rrd")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"gmvh: error: {out / 't.rrd'}: No space left on device: the training "
                       f"stream is not written (the run in {run} is)")  # fmt: skip
    assert not any("Traceback" in line for line in err)
    assert list(out.iterdir()) == []  # no partial file
    assert (run / "checkpoints" / "last.pt").is_file()  # the run itself is whole


def test_a_resumed_finished_run_says_its_stream_is_not_written(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    demo = write_demo_run(tmp_path / "demo", clips_per_material=3)
    run = tmp_path / "run"
    argv = ["train", "--data", str(demo.data), "--tracks", str(demo.tracks), "--out", str(run),
            "--preset", "tiny", "--epochs", "1"]  # fmt: skip
    assert main(argv) == 0
    with caplog.at_level("WARNING"):
        assert main([*argv, "--resume", "--rerun-save", str(tmp_path / "t.rrd")]) == 0
    assert not (tmp_path / "t.rrd").exists()
    assert f"{tmp_path / 't.rrd'} not written: no epoch was trained" in caplog.text


def test_a_training_that_fails_first_says_only_its_error(tmp_path: Path) -> None:
    """A train that failed before its first epoch with --rerun-save said at exit, after its
    error, "not written: ... (a --resume of a finished run trains none)": no resume was asked
    for. An earlier FILE.rrd stays as it was. (A process of its own: the stream closes at
    exit.)"""
    old = tmp_path / "t.rrd"
    old.write_bytes(b"RRF2 an earlier recording")
    argv = ["train", "--data", str(tmp_path / "no_data"), "--tracks", str(tmp_path / "t"), "--out",
            str(tmp_path / "run"), "--preset", "tiny", "--rerun-save", str(old)]  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "workbench.cli", *argv], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"gmvh: error: {tmp_path / 'no_data'}: "), err
    assert old.read_bytes() == b"RRF2 an earlier recording"
