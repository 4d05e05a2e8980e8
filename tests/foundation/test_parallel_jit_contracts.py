"""Contracts of the task runner, the Numba cache fallback, glibc's thresholds and the bars."""

from __future__ import annotations

import logging
import os
import socket
import time
from pathlib import Path
from typing import Any

import pytest

from gmvh_core import jit, memory, parallel
from gmvh_core.errors import GmvhError
from gmvh_core.parallel import SHARE_ENV, cpu_share, map_tasks
from gmvh_core.progress import hidden


def _pid(_: int) -> int:
    return os.getpid()


def _late_first(i: int) -> int:
    """Task 0 ends well after task 1: completion order is not task order."""
    time.sleep(2.0 if i == 0 else 0.0)
    return 10 * i + 1


def _log_both(i: int) -> int:
    talk = logging.getLogger("gmvh_test.worker")
    talk.setLevel(logging.INFO)
    talk.info("clip %d: an info line", i)
    talk.warning("clip %d: a warning line", i)
    return cpu_share()


def _log_error(i: int) -> int:
    logging.getLogger("gmvh_test.worker").error("clip %d: an error line", i)
    return i


def _blow_up(i: int) -> int:
    raise GmvhError(f"/data/clip{i}", "the simulation blew up")


def test_a_share_of_zero_cores_in_the_environment_is_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """cpu_share is at least 1, whatever GMVH_CPU_SHARE says."""
    monkeypatch.setenv(SHARE_ENV, "0")
    assert cpu_share() == 1
    monkeypatch.setenv(SHARE_ENV, "3")
    assert cpu_share() == 3


def test_a_cpu_quota_below_the_cores_caps_the_share(monkeypatch: pytest.MonkeyPatch) -> None:
    """16 cores in the affinity mask and a quota of 2: the share is 2; a quota of 32: 16."""
    monkeypatch.delenv(SHARE_ENV, raising=False)
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: set(range(16)))
    monkeypatch.setattr(parallel, "_cgroup_cpus", lambda: 2)
    assert cpu_share() == 2
    monkeypatch.setattr(parallel, "_cgroup_cpus", lambda: 32)
    assert cpu_share() == 16
    monkeypatch.setattr(parallel, "_cgroup_cpus", lambda: None)
    assert cpu_share() == 16


def _share(_: int) -> int:
    return cpu_share()


def test_the_cores_are_shared_among_the_workers_in_use(monkeypatch: pytest.MonkeyPatch) -> None:
    """8 cores, 8 workers asked, 2 tasks: 2 workers run, each with 4 cores (not 8 // 8)."""
    monkeypatch.setenv(SHARE_ENV, "8")  # (this process's cores, as cpu_share reads them)
    assert map_tasks(_share, [0, 1], workers=8) == [4, 4]


def test_cgroup_v2_quota_is_read_before_v1(tmp_path: Path) -> None:
    """Where both cgroup files exist, cpu.max (v2) is the one read."""
    (tmp_path / "cpu.max").write_text("300000 100000\n")
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("100000\n")
    (tmp_path / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert parallel._cgroup_cpus(str(tmp_path)) == 3


def test_a_quota_on_the_process_own_nested_cgroup_is_read(tmp_path: Path) -> None:
    """A systemd slice's CPUQuota sits on the process's own cgroup (/proc/self/cgroup names
    it), below a root without one: the smallest quota along that path up to the root counts."""
    own = tmp_path / "self_cgroup"
    own.write_text("0::/user.slice/job.scope\n")
    root = tmp_path / "fs"
    scope = root / "user.slice" / "job.scope"
    scope.mkdir(parents=True)
    (scope / "cpu.max").write_text("150000 100000\n")
    (root / "user.slice" / "cpu.max").write_text("max 100000\n")
    assert parallel._cgroup_cpus(str(root), str(own)) == 2
    (root / "user.slice" / "cpu.max").write_text("100000 100000\n")  # a tighter parent
    assert parallel._cgroup_cpus(str(root), str(own)) == 1
    (scope / "cpu.max").write_text("max 100000\n")
    (root / "user.slice" / "cpu.max").write_text("max 100000\n")
    assert parallel._cgroup_cpus(str(root), str(own)) is None
    # cgroup v1: the cpu controller's own path under cpu/
    own.write_text("4:cpu,cpuacct:/docker/abc\n3:memory:/docker/abc\n")
    v1 = tmp_path / "v1"
    (v1 / "cpu" / "docker" / "abc").mkdir(parents=True)
    (v1 / "cpu" / "docker" / "abc" / "cpu.cfs_quota_us").write_text("300000\n")
    (v1 / "cpu" / "docker" / "abc" / "cpu.cfs_period_us").write_text("100000\n")
    assert parallel._cgroup_cpus(str(v1), str(own)) == 3
    assert parallel._cgroup_cpus(str(v1), str(tmp_path / "no_such_file")) is None
    (v1 / "cpu").rename(v1 / "cpu,cpuacct")  # (a host with only the joint folder, no cpu/)
    assert parallel._cgroup_cpus(str(v1), str(own)) == 3
    # a cgroup outside this namespace's root ("/../other.scope"): not one of the same name
    # below the root, whose quota is another's; the root's own counts
    (root / "other.scope").mkdir()
    (root / "other.scope" / "cpu.max").write_text("100000 100000\n")
    (root / "cpu.max").write_text("400000 100000\n")
    own.write_text("0::/../other.scope\n")
    assert parallel._cgroup_cpus(str(root), str(own)) == 4


def test_one_worker_runs_the_tasks_in_this_process() -> None:
    """`workers <= 1` runs in this process; more workers run in other processes."""
    assert map_tasks(_pid, [0, 1], workers=1) == [os.getpid()] * 2
    assert os.getpid() not in map_tasks(_pid, [0, 1], workers=2)


def test_results_are_in_task_order_when_tasks_end_out_of_order() -> None:
    """Task 1 ends before task 0: the results and the on_result pairs still match the tasks."""
    pairs: list[tuple[int, int]] = []
    out = map_tasks(_late_first, [0, 1], workers=2, on_result=lambda t, r: pairs.append((t, r)))
    assert out == [1, 11]
    assert pairs == [(1, 11), (0, 1)]


def test_on_result_gets_each_task_with_its_own_result() -> None:
    """In this process too, on_result is called with (task, its result)."""
    pairs: list[tuple[int, int]] = []
    assert map_tasks(abs, [-2, -3], on_result=lambda t, r: pairs.append((t, r))) == [2, 3]
    assert pairs == [(-2, 2), (-3, 3)]


def test_an_empty_ray_address_means_a_local_ray() -> None:
    """RAY_ADDRESS set but empty is no cluster; no Ray sends its workers' logs to the command."""
    local = parallel.ray_init_options(2, {"RAY_ADDRESS": ""})
    assert local["address"] == "local" and local["num_cpus"] == 2
    assert local["log_to_driver"] is False
    assert parallel.ray_init_options(2, {"RAY_ADDRESS": "ray://head:10001"}) == {
        "log_to_driver": False
    }


def test_a_ray_task_keeps_only_its_warnings_and_leaves_no_handler(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """_ray_task hands back WARNING and above (not INFO), runs on one core, and removes its
    log handler."""
    monkeypatch.setenv(SHARE_ENV, "7")  # (restored after: _ray_task sets it to 1)
    before = list(logging.getLogger().handlers)
    result, said = parallel._ray_task(_log_both, 4)
    assert result == 1
    assert said == [("gmvh_test.worker", logging.WARNING, "clip 4: a warning line")]
    assert logging.getLogger().handlers == before


def test_ray_hands_back_a_tasks_gmvh_error_and_its_log_levels(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """Under Ray, a task's GmvhError is raised as itself (one line), and its ERROR record is
    logged as ERROR in the command."""
    import sys

    from ray import cloudpickle

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        with caplog.at_level("WARNING"):
            assert map_tasks(_log_error, [5], workers=1, executor="ray") == [5]
        said = [(r.name, r.levelno, r.getMessage()) for r in caplog.records]
        assert ("gmvh_test.worker", logging.ERROR, "clip 5: an error line") in said
        with pytest.raises(GmvhError) as caught:
            map_tasks(_blow_up, [0], workers=1, executor="ray")
        assert str(caught.value) == "/data/clip0: the simulation blew up"
    finally:
        parallel.release_ray()


def test_an_ipv6_ray_address_that_answers_passes() -> None:
    """RAY_ADDRESS [::1]:PORT with something listening there is not refused."""
    with socket.socket(socket.AF_INET6) as s:
        s.bind(("::1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        parallel.check_ray_address(f"[::1]:{port}")
        parallel.check_ray_address(f"ray://[::1]:{port}")


class _Cluster:
    """A stand-in for the ray module: its workers say `says`, or raise it."""

    def __init__(self, says: Any) -> None:
        self.says = says

    def remote(self, fn: object) -> Any:
        import types

        return types.SimpleNamespace(remote=lambda: None)

    def get(self, ref: object, timeout: float | None = None) -> Any:
        if isinstance(self.says, Exception):
            raise self.says
        return self.says


def test_a_cluster_of_another_commit_or_silent_is_warned_of(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """Another commit on the workers, or workers that cannot say, is a warning; the same commit
    in another folder is not."""
    proto = parallel.TASK_PROTOCOL
    monkeypatch.setattr(parallel, "_code_of", lambda: ("/here/gmvh_core", "abc123", proto))
    with caplog.at_level("WARNING"):
        parallel._check_cluster_code(_Cluster(("/there/gmvh_core", "abc123", proto)))
    assert caplog.records == []
    with caplog.at_level("WARNING"):
        parallel._check_cluster_code(_Cluster(("/there/gmvh_core", "def456", proto)))
    assert "workers run gmvh /there/gmvh_core (commit def456)" in caplog.text
    assert "this command /here/gmvh_core (commit abc123)" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        parallel._check_cluster_code(_Cluster(TimeoutError("no answer\nmore")))
    assert "could not say which gmvh they run (no answer)" in caplog.text


def test_release_ray_forgets_the_local_rays_cpus(monkeypatch: pytest.MonkeyPatch) -> None:
    """After release_ray no local Ray is counted as this command's, even with none running."""
    monkeypatch.setattr(parallel, "_OWN_RAY_CPUS", 4)
    parallel.release_ray()
    assert parallel._OWN_RAY_CPUS is None


def test_ray_is_stopped_at_exit_deaf_to_ctrl_c(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C during Ray's shutdown as the command ended printed a KeyboardInterrupt
    traceback from the atexit callback after the command's last line (QA sweep)."""
    import signal
    import sys
    import types

    during: list[Any] = []

    def shutdown() -> None:
        during.append(signal.getsignal(signal.SIGINT))

    fake = types.SimpleNamespace(is_initialized=lambda: True, shutdown=shutdown)
    monkeypatch.setitem(sys.modules, "ray", fake)
    was = signal.getsignal(signal.SIGINT)
    try:
        parallel.release_ray_at_exit()
    finally:
        signal.signal(signal.SIGINT, was)
    assert during == [signal.SIG_IGN]


def test_a_cache_folder_of_another_user_or_writable_by_others_is_not_taken(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """TMP/gmvh-numba-UID owned by another user, or writable by its group or by others, or a
    file at that name: no folder (None), not an error."""
    monkeypatch.setattr(jit.tempfile, "gettempdir", lambda: str(tmp_path))
    own = tmp_path / f"gmvh-numba-{os.getuid()}"
    own.mkdir(mode=0o700)
    for mode in (0o770, 0o720, 0o702):
        own.chmod(mode)
        assert jit.own_temp_cache() is None, oct(mode)
    own.chmod(0o700)
    assert jit.own_temp_cache() == own
    own.rmdir()
    own.write_text("not a folder")
    assert jit.own_temp_cache() is None
    other = os.getuid() + 4242  # (the folder at that uid's name is this user's, not its own)
    (tmp_path / f"gmvh-numba-{other}").mkdir(mode=0o700)
    monkeypatch.setattr(jit.os, "getuid", lambda: other)
    assert jit.own_temp_cache() is None


def test_leave_default_after_thresholds_that_could_not_be_raised(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """leave_default refuses only after the thresholds were raised: not twice, nor after
    keep_freed_memory found nothing to raise (another C library)."""
    monkeypatch.setattr(memory, "_DONE", [])
    memory.leave_default()
    memory.leave_default()
    assert memory.keep_freed_memory() is False
    monkeypatch.setattr(memory, "_DONE", [False])
    memory.leave_default()
    assert memory.keep_freed_memory() is False


@pytest.mark.parametrize("value", ["on", "ON", "On"])
def test_tqdm_disable_on_hides_the_bars(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """TQDM_DISABLE=on (any case) hides every bar; unset, a bar shows by its own rule."""
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    assert hidden() is False and hidden(True) is True
    monkeypatch.setenv("TQDM_DISABLE", value)
    assert hidden() is True
