"""Run one function over many tasks: in-process, local processes, or Ray (optional extra)."""

from __future__ import annotations

import atexit
import contextlib
import functools
import logging
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, TypeVar

from tqdm import tqdm

from gmvh_core.errors import GmvhError, Terminated
from gmvh_core.progress import hidden

T = TypeVar("T")
R = TypeVar("R")
EXECUTORS = ("process", "ray")
SHARE_ENV = "GMVH_CPU_SHARE"  # set in map_tasks' workers: the cores each of them may use
log = logging.getLogger(__name__)


def cpu_share() -> int:
    """The cores this process may use: those of its affinity mask, or, in one of `map_tasks`'
    worker processes, its share of them (cores // workers; 1 under Ray, which gives each task
    one CPU), and at most what a container's CPU quota allows. OpenCV's thread pool in
    tracking and a worker's FFmpeg decoder are sized by this, so that N workers on N cores do
    not each start N threads."""
    try:
        return max(1, int(os.environ[SHARE_ENV]))
    except (KeyError, ValueError):
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # (no affinity masks: not Linux)
        cores = os.cpu_count() or 1
    quota = _cgroup_cpus()  # a container's CPU limit (docker --cpus=2 on a 16-core host)
    return max(1, min(cores, quota) if quota else cores)


V1_CPU_FOLDERS = ("cpu", "cpu,cpuacct", "cpuacct,cpu")  # where cgroup v1 mounts cpu


def _cgroup_cpus(root: str = "/sys/fs/cgroup", own: str = "/proc/self/cgroup") -> int | None:
    """The CPUs a cgroup quota allows this process (rounded up), or None where none is set:
    cgroup v2's cpu.max ("200000 100000"), else v1's cpu.cfs_quota_us / cpu.cfs_period_us. The
    quota is the smallest along the process's own cgroup (`own` names it: a systemd slice's
    CPUQuota sits on a nested one) and its parents up to `root` (a container's own)."""
    v2, v1 = _own_cgroups(own)
    v1_files = ("cpu.cfs_quota_us", "cpu.cfs_period_us")
    # (v1's cpu controller is mounted as cpu/, often a link to cpu,cpuacct/; some hosts have
    # only the joint folder)
    v1_top = next((Path(root, d) for d in V1_CPU_FOLDERS if Path(root, d).is_dir()),
                  Path(root, "cpu"))  # fmt: skip
    for top, files, path in ((Path(root), ("cpu.max",), v2), (v1_top, v1_files, v1)):
        # (a path with '..' lies outside this namespace's root, where its name may be
        # another cgroup's: the root's own quota alone then)
        parts = (
            [] if ".." in path.split("/") else [p for p in path.split("/") if p not in ("", ".")]
        )
        # (the process's own cgroup first, then its parents)
        read = [_quota(top.joinpath(*parts[:d]), files) for d in range(len(parts), -1, -1)]
        if any(found for found, _ in read):  # (a file of this cgroup version was there)
            return min((cpus for _, cpus in read if cpus is not None), default=None)
    return None


def _quota(folder: Path, files: tuple[str, ...]) -> tuple[bool, int | None]:
    """(its files are there, one cgroup's CPU quota in whole CPUs rounded up: None for none,
    "max" or "-1")."""
    try:
        words = [w for f in files for w in (folder / f).read_text().split()]
        quota, period = words[0], words[1]
        return True, None if quota in ("max", "-1") else max(1, -(-int(quota) // int(period)))
    except (OSError, ValueError, IndexError):
        return False, None


def _own_cgroups(own: str) -> tuple[str, str]:
    """This process's cgroup v2 path and v1 cpu controller's path, from /proc/self/cgroup
    ("0::/user.slice/x.scope", "4:cpu,cpuacct:/docker/abc"); "/" where it names none."""
    v2 = v1 = "/"
    try:
        lines = Path(own).read_text().splitlines()
    except OSError:
        return v2, v1
    for line in lines:
        hier, _, rest = line.partition(":")
        controllers, _, path = rest.partition(":")
        if hier == "0" and not controllers:
            v2 = path or "/"
        elif "cpu" in controllers.split(","):
            v1 = path or "/"
    return v2, v1


_BUSY = False  # a pool worker: inside a task (set by _in_share)
_STOPPING = 0  # a pool worker: the signal that stops it (0: none yet)


def _stop(signum: int, frame: object) -> None:
    """A pool worker's SIGTERM or SIGINT. Inside a task it is raised as Terminated or
    KeyboardInterrupt (the task's temporary files are removed on the way out, then the worker
    exits); between tasks the worker exits at once. One is enough: a second, such as its
    parent's death after a `kill` or Ctrl-C of the group, is let pass, so as not to cut that
    cleanup short (kept as this handler, not SIG_IGN: a signal that came in while the handler
    was swapped reads as "OSError: Signal 15 ignored due to race condition" in the cleanup)."""
    global _STOPPING
    if _STOPPING:
        return
    _STOPPING = signum
    if not _BUSY:  # (waiting for a task, or starting: nothing of its own to clean up)
        os._exit(128 + signum)
    raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent dies


def _worker_init(parent: int) -> None:
    """In each pool worker: SIGTERM (a `kill` of the command's process group) cleans up as
    Ctrl-C does (`_stop`), and on Linux the worker gets SIGTERM when its parent dies (`kill -9`
    of the command), so that it does not go on writing into a folder whose lock died with it."""
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    die_with_parent(parent)


DIE_WITH_ENV = "GMVH_DIE_WITH"  # a study's stage command: the pid of the study that started it


def die_with_parent(parent: int) -> None:
    """On Linux, SIGTERM to this process when `parent` dies (a `kill -9` of the command that
    started it), so that it does not go on writing into a folder whose lock died with it;
    exit at once if `parent` is gone already. Elsewhere, nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
    except (OSError, AttributeError):  # (no prctl in this libc: the process lives on)
        return
    if os.getppid() != parent:  # (the parent died before the request was made)
        os._exit(128 + signal.SIGTERM)


def _in_share(fn: Callable[[T], R], share: int, task: T) -> R:
    global _BUSY
    os.environ[SHARE_ENV] = str(share)
    in_pool = signal.getsignal(signal.SIGTERM) is _stop  # (not in a Ray worker: Ray's own)
    _BUSY = True
    try:
        return fn(task)
    except BaseException:
        if not (in_pool and _STOPPING):
            raise
        # Ctrl-C or SIGTERM, the task's temporary files removed on the way out: take no other
        # task (the pool would hand this worker those queued for it)
        os._exit(128 + _STOPPING)
    finally:
        _BUSY = False


def map_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int = 1,
    executor: str = "process",
    desc: str = "tasks",
    on_result: Callable[[T, R], None] | None = None,
) -> list[R]:
    """Apply `fn` (a top-level, picklable function) to every task; results in task order.

    `workers <= 1` runs in this process. `executor="ray"` hands the same function to Ray
    (`pip install gmvh[ray]`; connects to `RAY_ADDRESS` or starts a local cluster).
    `on_result` is called in this process as each task finishes (e.g. to log progress).
    """
    if executor not in EXECUTORS:
        raise GmvhError(None, f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
    if executor == "ray":
        return _map_ray(fn, tasks, workers, desc, on_result)
    results: list[Any] = [None] * len(tasks)
    bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=hidden(len(tasks) == 0))
    if workers <= 1 or len(tasks) <= 1:
        try:
            for i, task in enumerate(tasks):
                results[i] = fn(task)
                if on_result:
                    on_result(task, results[i])
                bar.update()
        except BaseException:
            bar.close()  # (ends its line: the command's error line is not glued onto the bar)
            raise
    else:
        # spawn, not fork: a forked child of a process whose threads (torch, FFmpeg) hold locks
        # can hang forever in its first decode.
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
        )
        job = functools.partial(_in_share, fn, max(1, cpu_share() // min(workers, len(tasks))))
        try:
            futures = {pool.submit(job, task): i for i, task in enumerate(tasks)}
            for fut in as_completed(futures):
                i = futures[fut]
                results[i] = fut.result()
                if on_result:
                    on_result(tasks[i], results[i])
                bar.update()
        except BrokenProcessPool:  # a worker killed on its own (or by the kernel: memory)
            pool.shutdown(wait=True, cancel_futures=True)
            bar.close()
            raise GmvhError(None, f"a {desc} worker process died (killed, or out of memory): "
                            "what finished is kept; run the command again to go on") \
                from None  # fmt: skip
        except BaseException as exc:
            # a failed task, Ctrl-C or kill: the tasks in progress end, no queued one starts
            if isinstance(exc, KeyboardInterrupt):  # (`kill` of this process alone, too): the
                for proc in list(getattr(pool, "_processes", {}).values()):  # workers stop now,
                    with contextlib.suppress(OSError):  # cleaning up, not at their task's end
                        proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            bar.close()
            raise
        pool.shutdown(wait=True)
    bar.close()
    return results


def ray_init_options(workers: int, env: Mapping[str, str]) -> dict[str, Any]:
    """ray.init's options: a local Ray of `workers` CPUs, or, with RAY_ADDRESS set, the
    cluster it names (whose CPUs Ray schedules on: a cluster refuses num_cpus)."""
    if env.get("RAY_ADDRESS"):
        return {"log_to_driver": False}
    # (address "local": a new Ray of its own; without it ray.init joined any cluster running
    # on the machine, found through /tmp/ray/ray_current_cluster, even one stopped since,
    # and refused num_cpus there)
    return {"address": "local", "num_cpus": max(workers, 1), "include_dashboard": False,
            "log_to_driver": False}  # fmt: skip


def _ray_task(fn: Callable[[T], R], task: T) -> tuple[R, list[tuple[str, int, str]]]:
    """`fn(task)` in a Ray worker, with the log records of WARNING and above it made (name,
    level, message), for the command to log: a worker's stderr does not reach it
    (log_to_driver is off: its progress bars would interleave with the command's)."""
    said: list[tuple[str, int, str]] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            said.append((record.name, record.levelno, record.getMessage()))

    keep = Keep(logging.WARNING)
    root = logging.getLogger()
    root.addHandler(keep)
    try:
        return _in_share(fn, 1, task), said
    finally:
        root.removeHandler(keep)


def _map_ray(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int,
    desc: str,
    on_result: Callable[[T, R], None] | None,
) -> list[R]:
    try:
        import ray
    except ImportError:
        raise GmvhError(None, "executor 'ray' needs Ray: pip install 'gmvh[ray]'") from None
    global _OWN_RAY_CPUS
    if ray.is_initialized() and _OWN_RAY_CPUS is not None and workers > _OWN_RAY_CPUS:
        release_ray()  # (the local Ray an earlier map started has fewer CPUs than asked)
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:
            check_ray_address(address)
        where = address or "a local Ray"
        term = signal.getsignal(signal.SIGTERM)  # (ray.init puts sys.exit(15) there: a
        # `kill` then exited 15 with Ray's dump, not the command's one line and 143)
        try:
            ray.init(**ray_init_options(workers, os.environ))
            if term is not None and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, term)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise GmvhError(
                None, f"executor 'ray': cannot start or reach {where}: {first}"
            ) from None
        # one Ray for the command's every map (a study's stages started and stopped a local
        # one 6 times, 120 s against 81 s), stopped by release_ray or when the command ends
        _OWN_RAY_CPUS = None if address else max(workers, 1)
        atexit.unregister(release_ray_at_exit)  # (once, however many Rays the command starts)
        atexit.register(release_ray_at_exit)
        if address:
            _check_cluster_code(ray)
    pending: list[Any] = []
    try:
        remote: Any = ray.remote(_ray_task)  # (Ray takes functions, not partials)
        refs = [remote.remote(fn, task) for task in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(tasks)
        pending = list(refs)
        with tqdm(total=len(tasks), desc=desc, unit="task") as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                i = index[done[0]]
                try:
                    results[i], said = ray.get(done[0])
                except ray.exceptions.RayTaskError as exc:  # (its own error, not Ray's
                    cause = getattr(exc, "cause", None)  # traceback of it: one line, as
                    if isinstance(cause, OSError | GmvhError):  # under the process pool)
                        raise cause from None
                    raise
                for name, level, message in said:  # (as the process pool's workers say them)
                    logging.getLogger(name).log(level, "%s", message)
                if on_result:
                    on_result(tasks[i], results[i])
                bar.update()
        return results
    except BaseException:  # Ctrl-C, a failed task: the others are told to stop, so that their
        # temporary folders go (Ray's shutdown killed them inside one: a .partial was left)
        for ref in pending:
            ray.cancel(ref)
        with contextlib.suppress(Exception):
            ray.wait(pending, num_returns=len(pending), timeout=RAY_CANCEL_WAIT_S)
        raise


_OWN_RAY_CPUS: int | None = None  # the CPUs of the local Ray this process started, if any


def release_ray() -> None:
    """Stop the Ray this process started or connected to for `map_tasks` (its idle workers
    hold memory: about 200 MB each with the simulator and tracker imported)."""
    global _OWN_RAY_CPUS
    _OWN_RAY_CPUS = None
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


def release_ray_at_exit() -> None:
    """release_ray as the command ends, deaf to Ctrl-C: its work is done and said, and a
    Ctrl-C during Ray's shutdown printed a KeyboardInterrupt traceback ("Exception ignored in
    atexit callback") after the command's own last line (QA sweep)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    release_ray()


RAY_CANCEL_WAIT_S = 10.0  # how long cancelled Ray tasks are given to clean up
RAY_CONNECT_S = 5.0  # how long a RAY_ADDRESS is given to answer


def check_ray_address(address: str) -> None:
    """GmvhError unless RAY_ADDRESS's host answers on its port within RAY_CONNECT_S (Ray
    itself retried a dead address for minutes). `auto` and a bare host are left to Ray."""
    import socket

    rest = address.split("://", 1)[-1]
    host, _, port = rest.rpartition(":")
    if address == "auto" or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_S).close()
    except OSError as exc:
        raise GmvhError(None, f"executor 'ray': RAY_ADDRESS {address} does not answer "
                        f"({exc.strerror or exc}): start the cluster there (`ray start "
                        "--head`), or unset RAY_ADDRESS for a local Ray") from None  # fmt: skip


TASK_PROTOCOL = 2  # how map_tasks calls a Ray worker: 2, `_ray_task` (its result and its log
# records); a worker whose `_code_of` says none is of an older gmvh, which has no `_ray_task`


def _code_of() -> tuple[str, str, int]:
    """(the folder gmvh_core is imported from, its git commit, TASK_PROTOCOL), where this runs."""
    import gmvh_core
    from gmvh_core.provenance import git_commit

    return str(Path(gmvh_core.__file__).resolve().parent), git_commit(), TASK_PROTOCOL


def _check_cluster_code(ray: Any) -> None:
    """A warning when the cluster's workers import another gmvh than this command (a head
    started without the same code writes clips whose meta.json names another commit)."""
    ours = _code_of()
    try:
        theirs = ray.get(ray.remote(_code_of).remote(), timeout=RAY_CONNECT_S * 6)
    except Exception as exc:  # noqa: BLE001 - any failure there is what this warns of
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        log.warning("the Ray cluster's workers could not say which gmvh they run (%s): they "
                    "need this gmvh (e.g. its PYTHONPATH) and a shared file system",
                    first[:200])  # fmt: skip
        return
    if len(theirs) < 3 or theirs[2] != TASK_PROTOCOL:  # (every task failed with Ray's
        # deserialization traceback)
        raise GmvhError(None, f"the Ray cluster's workers run an older gmvh ({theirs[0]}, commit "
                        f"{theirs[1]}) whose tasks this command cannot call: start the "
                        "cluster with this gmvh's code (e.g. its PYTHONPATH)")  # fmt: skip
    if theirs != ours and (theirs[1] != ours[1] or "unknown" in ours[1]):
        log.warning("the Ray cluster's workers run gmvh %s (commit %s), this command %s (commit "
                    "%s): start the cluster with the same code (e.g. its PYTHONPATH) and a "
                    "shared file system", theirs[0], theirs[1], ours[0], ours[1])  # fmt: skip
