"""Data-parallel training with two gloo processes under torch.distributed.run."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import Tiny

from gmvh_core.learn.config import make_config
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import train_run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_ddp_two_processes_match_one(
    tiny: Tiny, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Two ranks with half batches each see the same samples per step as one process."""
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        str(_free_port()),
        "-m",
        "gmvh_core.learn.ddp",
        "--data",
        str(tiny.data),
        "--tracks",
        str(tiny.tracks),
        "--out",
        str(out),
        "--preset",
        "tiny",
        "--unseen",
        "litter",
        "--threads",
        "1",
        "--epochs",
        "2",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    hist = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in hist["epochs"]] == [1, 2]
    # the run says it was data-parallel (nothing did: its command line was ddp.py's argv)
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["ddp"] == {"world_size": 2, "backend": "gloo"}
    # its command is the torchrun line (ddp.py's own argv, run again, trained in one process)
    assert prov["command"] == ["torchrun", "--nproc_per_node", "2", "-m", "gmvh_core.learn.ddp",
                               *cmd[cmd.index("gmvh_core.learn.ddp") + 1:]]  # fmt: skip
    assert prov["called_by"][0].endswith("ddp.py")
    # a batch that does not split over the processes is refused (each took ceil(B / 2))
    odd = [*cmd[:-1], "1", "--batch-size", "5"]
    odd[odd.index(str(out))] = str(tmp_path / "odd")
    refused = subprocess.run(odd, capture_output=True, text=True, timeout=120)
    assert refused.returncode != 0
    said = "the batch size 5 (--batch-size) does not split over 2 processes: give a multiple of 2"
    assert said in refused.stderr
    assert not (tmp_path / "odd").exists()
    single = train_run(
        make_config(
            "tiny",
            data=str(tiny.data),
            tracks=str(tiny.tracks),
            unseen=["litter"],
            epochs=2,
            threads=1,
        ),
        tmp_path / "single",
    )
    a = load_run(out, "last").model.state_dict()
    b = load_run(single, "last").model.state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)
    hs = json.loads((single / "history.json").read_text())["epochs"]
    for x, y in zip(hist["epochs"], hs, strict=True):
        assert abs(x["train_loss"] - y["train_loss"]) < 1e-4
    # resumed by one process: said (it was accepted in silence; the batches split otherwise)
    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), unseen=["litter"],
                      epochs=3, threads=1)  # fmt: skip
    with caplog.at_level("WARNING"):
        train_run(cfg, out, resume=True)
    assert "1 training process(es) now, the run trained with 2" in caplog.text


def test_ddp_refuses_the_live_view_and_names_a_path_it_cannot_write(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gmvh_core.learn.ddp import main

    base = ["--data", str(tiny.data), "--tracks", str(tiny.tracks), "--preset", "tiny"]
    assert main([*base, "--out", str(tmp_path / "run"), "--rerun"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("gmvh: error: --rerun / --rerun-save stream from `gmvh train`; under "
                   "torchrun they are not supported")  # fmt: skip
    assert not (tmp_path / "run").exists()
    (tmp_path / "file").write_text("x")
    assert main([*base, "--out", str(tmp_path / "file" / "run"), "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("gmvh: error: ") and str(tmp_path / "file") in err


def test_world_size_without_torchrun_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """WORLD_SIZE=2 set by hand gave torch's "environment variable RANK expected" traceback."""
    from gmvh_core.errors import GmvhError
    from gmvh_core.learn.train import distributed_setup

    monkeypatch.setenv("WORLD_SIZE", "2")
    for name in ("RANK", "MASTER_ADDR", "MASTER_PORT", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(
        GmvhError,
        match=r"WORLD_SIZE=2 without a process group \(.*RANK.*\): start it with `torchrun",
    ):
        distributed_setup()


def test_a_killed_ddp_rank_cleans_up_as_gmvh_train_does(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """torchrun stops the other ranks with SIGTERM when one dies: rank 0 died at once,
    leaving a new run folder with its config and no checkpoint. The signal is now the
    interrupt `gmvh train` makes of it (its cleanup runs), and the process's own handler and
    log level come back after."""
    import logging
    import os
    import signal
    import time

    import gmvh_core.learn.ddp as ddp

    def killed(args: object) -> int:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        raise AssertionError("SIGTERM did not interrupt")

    monkeypatch.setattr(ddp, "train", killed)
    before, level = signal.getsignal(signal.SIGTERM), logging.getLogger("gmvh_core").level
    monkeypatch.setenv("RANK", "1")
    assert ddp.main(["--data", "d", "--tracks", "t", "--out", "r"]) == 143
    assert capsys.readouterr().err == ""  # (rank 0 says it)
    assert signal.getsignal(signal.SIGTERM) is before
    assert logging.getLogger("gmvh_core").level == level


def test_ctrl_c_of_a_ddp_rank_is_one_line_from_rank_0(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each rank printed its KeyboardInterrupt traceback; rank 0 now says it once."""
    import gmvh_core.learn.ddp as ddp

    def interrupted(args: object) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(ddp, "train", interrupted)
    argv = ["--data", "d", "--tracks", "t", "--out", "r"]
    for rank, said in (("0", True), ("1", False)):
        monkeypatch.setenv("RANK", rank)
        assert ddp.main(argv) == 130
        err = capsys.readouterr().err
        assert (err == "gmvh: interrupted; finished results are kept, nothing half-written "
                "(resume with --resume)\n") is said, err  # fmt: skip
        assert said or err == ""


def test_the_recorded_torchrun_line_names_the_nodes_where_there_are_several() -> None:
    from gmvh_core.learn.ddp import torchrun_command

    env = {"LOCAL_WORLD_SIZE": "4", "GROUP_WORLD_SIZE": "2", "WORLD_SIZE": "8"}
    assert torchrun_command(["--out", "R"], env) == [
        "torchrun", "--nproc_per_node", "4", "--nnodes", "2", "-m", "gmvh_core.learn.ddp",
        "--out", "R"]  # fmt: skip
