"""The Ray executor runs the same per-clip function."""

from __future__ import annotations

from pathlib import Path

import pytest

from gmvh_core.catalog import load_catalog
from gmvh_core.recording import load_dataset
from gmvh_core.sim import PRESETS, simulate_dataset


def test_ray_executor_two_tiny_clips(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a local Ray, whatever the shell says
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    cfg = PRESETS["tiny"].with_(frames=8)
    paths = simulate_dataset(tmp_path / "ray", load_catalog(), ["glass_beads"], 2, 0, cfg, 2, "ray")
    ds = load_dataset(tmp_path / "ray")
    assert [c.path for c in ds.clips] == paths
    local = simulate_dataset(tmp_path / "local", load_catalog(), ["glass_beads"], 2, 0, cfg)
    for a, b in zip(paths, local, strict=True):
        assert (a / "force.csv").read_text() == (b / "force.csv").read_text()
    import sys

    from ray import cloudpickle

    from gmvh_core.parallel import cpu_share, map_tasks

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # (workers cannot import tests)
    shares = map_tasks(_share, [0, 1], workers=2, executor="ray")
    assert shares == [1, 1] and cpu_share() >= 1  # Ray gives each task one CPU


def test_a_tasks_full_disk_under_ray_is_its_own_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ray hands a task's exception back wrapped (errno and file name gone): the command's
    line was Ray's traceback. A tracking worker's full disk now reads as under the pool."""
    import errno
    import sys

    from ray import cloudpickle

    from gmvh_core.errors import os_error_line
    from gmvh_core.parallel import map_tasks

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with pytest.raises(OSError) as caught:
        map_tasks(_full, [0], workers=1, executor="ray")
    assert caught.value.errno == errno.ENOSPC
    assert os_error_line(caught.value) == "/data/x/tracks.npz: No space left on device"


def _full(_: int) -> int:
    import errno

    raise OSError(errno.ENOSPC, "No space left on device", "/data/x/tracks.npz")


def _share(_: int) -> int:
    from gmvh_core.parallel import cpu_share

    return cpu_share()


def test_a_tasks_warnings_and_a_kill_under_ray_are_the_commands(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A worker's warnings were lost (its stderr does not reach the command), and ray.init
    replaced the command's SIGTERM handler with sys.exit(15)."""
    import signal
    import sys

    from ray import cloudpickle

    from gmvh_core.parallel import map_tasks

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])

    def mine(signum: int, frame: object) -> None:
        raise AssertionError("not called")

    before = signal.signal(signal.SIGTERM, mine)
    try:
        import ray

        ray.shutdown()  # (a new Ray's init is what replaced it)
        with caplog.at_level("WARNING"):
            assert map_tasks(_warn, [3], workers=1, executor="ray") == [3]
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, before)
    assert "clip 3: not a JSON object: tracking it again" in caplog.text


def _warn(k: int) -> int:
    import logging

    logging.getLogger("gmvh_core.tracking.dataset").warning("clip %d: not a JSON object: "
                                                             "tracking it again", k)  # fmt: skip
    return k


def test_ray_on_a_cluster_leaves_its_cpus_to_the_cluster() -> None:
    """With RAY_ADDRESS, ray.init connects to that cluster, which refuses num_cpus."""
    from gmvh_core.parallel import ray_init_options

    local = ray_init_options(3, {})
    assert local["num_cpus"] == 3 and local["include_dashboard"] is False
    assert local["address"] == "local"  # (else a cluster found in /tmp/ray, even a stopped
    # one, was joined, and refused num_cpus: "When connecting to an existing cluster...")
    assert ray_init_options(0, {})["num_cpus"] == 1
    cluster = ray_init_options(3, {"RAY_ADDRESS": "ray://head:10001"})
    assert "num_cpus" not in cluster and "include_dashboard" not in cluster


def test_a_dead_ray_address_is_one_line_in_seconds(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ray retried an address nothing listens on for minutes, printing its own lines."""
    import socket
    import time

    import ray

    from gmvh_core.errors import GmvhError
    from gmvh_core.parallel import check_ray_address, map_tasks

    ray.shutdown()  # (an earlier test's local Ray stays up for the process: its command's)
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    t0 = time.monotonic()
    with pytest.raises(GmvhError, match=rf"RAY_ADDRESS 127.0.0.1:{port} does not answer"):
        map_tasks(_share, [0, 1], workers=2, executor="ray")
    assert time.monotonic() - t0 < 10
    with pytest.raises(GmvhError, match="unset RAY_ADDRESS for a local Ray"):
        check_ray_address(f"ray://127.0.0.1:{port}")
    check_ray_address("auto")  # (left to Ray: it says itself that no cluster runs)


def test_one_local_ray_serves_the_command_and_grows_when_asked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A study's stages started and stopped a local Ray per map; one kept for the command
    must still give a later map the CPUs it asks for, and release_ray stops it."""
    import sys

    import ray
    from ray import cloudpickle

    from gmvh_core import parallel
    from gmvh_core.parallel import map_tasks, release_ray

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    release_ray()
    assert map_tasks(_share, [0], workers=1, executor="ray") == [1]
    first = ray.get_runtime_context().get_node_id()
    assert map_tasks(_share, [0], workers=1, executor="ray") == [1]
    assert ray.get_runtime_context().get_node_id() == first  # the same Ray
    assert map_tasks(_share, [0, 1], workers=2, executor="ray") == [1, 1]
    assert ray.cluster_resources()["CPU"] == 2.0 and parallel._OWN_RAY_CPUS == 2
    release_ray()
    assert not ray.is_initialized() and parallel._OWN_RAY_CPUS is None


def test_a_cluster_of_an_older_gmvh_is_one_line() -> None:
    """Workers of an older gmvh have no `_ray_task`: every task failed with Ray's traceback."""
    import types

    from gmvh_core import parallel
    from gmvh_core.errors import GmvhError

    class Cluster:
        def __init__(self, says: tuple) -> None:
            self.says = says

        def remote(self, fn: object) -> types.SimpleNamespace:
            return types.SimpleNamespace(remote=lambda: None)

        def get(self, ref: object, timeout: float | None = None) -> tuple:
            return self.says

    with pytest.raises(GmvhError, match=r"run an older gmvh \(/old/gmvh_core, commit abc\) whose"):
        parallel._check_cluster_code(Cluster(("/old/gmvh_core", "abc")))
    parallel._check_cluster_code(Cluster(parallel._code_of()))  # (the same code: nothing)
