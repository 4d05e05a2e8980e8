"""Benchmark results: merged into `bench/results.json` and the README's numbers table."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from gmvh_core.io import atomic_write_json, atomic_write_text, read_json, writing
from gmvh_core.provenance import git_commit

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results.json"
README = REPO / "README.md"
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
RECORD_WAIT_S = 600.0  # how long a benchmark waits for another one recording its numbers


def check_results_file(path: Path) -> None:
    """GmvhError unless `path` can take a benchmark's numbers: a new file in a writable folder,
    or a results JSON (an object of sections) that is replaced with them merged in."""
    from gmvh_core.io import check_not_inside_outputs, check_out_file

    check_out_file(path, "--results", probe=True)
    check_not_inside_outputs(path, "--results")  # (a clip's meta.json, a run's split.json)
    _results_in(path)


SECTION_KEYS = ("command", "commit", "numbers")  # what every section `record` writes holds


def _results_in(path: Path) -> dict[str, Any]:
    """The sections a results file holds ({} when there is none yet). Any other JSON object
    (a config, a clip's meta.json) is refused, not merged into."""
    from gmvh_core.errors import GmvhError

    found = read_json(path) if path.is_file() else {}
    if not isinstance(found, dict) or not all(
        isinstance(v, dict) and all(k in v for k in SECTION_KEYS) for v in found.values()
    ):
        raise GmvhError(path, "not a benchmark results file (not a JSON object of sections "
                        "`gmvh bench` wrote): give a new file for --results")  # fmt: skip
    return found


def default_destination() -> tuple[Path, Path | None]:
    """Where `gmvh bench` records by default: in a source checkout of gmvh its
    `bench/results.json` and README's numbers table; installed from a wheel (no checkout
    around the package) `bench/results.json` in the working folder, and no README (not a file
    inside site-packages, nor the README of another project that holds the package)."""
    try:
        ours = re.search(r'^name\s*=\s*"gmvh"\s*$', (REPO / "pyproject.toml").read_text(), re.M)
    except (OSError, UnicodeDecodeError):
        ours = None
    if ours and README.is_file():
        return RESULTS, README
    return Path("bench") / "results.json", None


def _matmul_times(n: int, repeats: int, min_seconds: float = 0.0) -> list[float]:
    """Seconds of each n x n float32 product with torch at its current thread count, after one
    warm-up: at least `repeats` of them, over at least `min_seconds`."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_seconds:
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return times


def matmul_gflops(n: int = 1024, repeats: int = 5, min_seconds: float = 1.0) -> float:
    """This machine's float32 matmul throughput with torch at its current thread count
    (GFLOP/s, the best of at least `repeats` products, timed for at least `min_seconds`)."""
    return 2 * n**3 / min(_matmul_times(n, repeats, min_seconds)) / 1e9


def matmul_sample(n: int = 1024, repeats: int = 10) -> float:
    """A quick sample of the matmul throughput (GFLOP/s, the median of `repeats` products), to
    pair with another timing made next to it: on this shared machine both move together with
    the neighbours' load (1024 x 1024 at 53-82 GFLOP/s minutes apart on one thread)."""
    times = sorted(_matmul_times(n, repeats))
    return 2 * n**3 / times[len(times) // 2] / 1e9


def record(
    section: str,
    command: str,
    numbers: dict[str, Any],
    goals: dict[str, str] | None = None,
    results: Path = RESULTS,
    readme: Path | None = README,
    commit: str | None = None,
) -> dict[str, Any]:
    """Store one benchmark section (its numbers, goals, command, commit: the one the run
    started at, else the current one) and refresh the README. Two benchmarks finishing at once
    take turns (a lock file beside the results), so neither loses the other's section."""
    entry = {
        "command": command,
        "commit": commit or git_commit(),
        "date": time.strftime("%Y-%m-%d"),
        "numbers": {k: _plain(v) for k, v in numbers.items()},
        "goals": goals or {},
        "machine": _machine(),
    }
    results.parent.mkdir(parents=True, exist_ok=True)
    # (the lock is in gmvh's lock folder, not a file left beside the results)
    with writing(results, "gmvh bench", wait_s=RECORD_WAIT_S):
        all_results = _results_in(results)  # (checked again: a hand edit since the start)
        all_results[section] = entry
        atomic_write_json(results, all_results)
        if readme is not None and readme.is_file():
            _update_readme(readme, all_results)
    return entry


def _machine() -> dict[str, Any]:
    """Where a benchmark ran: the platform, the CPUs, and the versions of the packages timed."""
    import os
    import platform

    from gmvh_core.provenance import code_provenance

    return {"platform": platform.platform(), "processor": platform.processor() or None,
            "cpus": os.cpu_count(), "cpu": cpu_description(),
            "packages": code_provenance()["packages"]}  # fmt: skip


VECTOR_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile")


def cpu_description(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict[str, Any] | None:
    """The first CPU's model, family and the vector instruction sets that oneDNN's kernels
    (training) and OpenCV (tracking) choose between. Two VMs that both said "AMD EPYC" and
    multiplied matrices equally fast trained 2.4 times apart (sessions 20 and 21): what the
    CPU is tells such numbers apart. None where the file is not there (not Linux)."""
    try:
        text = cpuinfo.read_text(errors="replace")
    except OSError:
        return None
    first = text.split("\n\n", 1)[0]
    info = dict(
        (k.strip(), v.strip()) for k, _, v in (ln.partition(":") for ln in first.splitlines())
    )
    flags = set(info.get("flags", "").split())
    vector = [f for f in VECTOR_FLAGS if f in flags]
    return {"model_name": info.get("model name"), "family": info.get("cpu family"),
            "model": info.get("model"), "vector": vector}  # fmt: skip


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float):
        return round(v, 4)
    return v


def _update_readme(readme: Path, all_results: dict[str, Any]) -> None:
    lines = [BEGIN, "| benchmark | number | value | goal | command |", "|---|---|---|---|---|"]
    for section, entry in sorted(all_results.items()):
        for key, value in entry["numbers"].items():
            if isinstance(value, (dict, list)):
                continue
            goal = entry.get("goals", {}).get(key, "")
            lines.append(f"| {section} | {key} | {value} | {goal} | `{entry['command']}` |")
    lines.append(f"\nCommit of each section: see `bench/results.json`. {END}")
    text = readme.read_text()
    block = "\n".join(lines)
    if BEGIN in text and END in text:
        text = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: block, text, flags=re.S)
    else:
        text += "\n## Numbers\n\n" + block + "\n"
    atomic_write_text(readme, text)
