"""Contracts of the benchmark commands: what they measure, the numbers they derive from those
measurements, and what they write to the results file and the README (gmvh_core/bench.py,
gmvh_core/{sim,tracking,learn}/bench.py, workbench/bench.py, workbench/benchcmd.py).

The timings are fake clocks and stand-ins where a test checks arithmetic, so that a loaded
machine cannot move the numbers."""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import logging
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gmvh_core import bench as core_bench
from gmvh_core.bench import BEGIN, END, record
from gmvh_core.catalog import load_catalog, shipped_catalog_path
from gmvh_core.errors import GmvhError


class Clock:
    """A clock that moves only when told to (wall and CPU apart)."""

    def __init__(self) -> None:
        self.wall, self.cpu = 0.0, 0.0

    def advance(self, wall: float, cpu: float | None = None) -> None:
        self.wall += wall
        self.cpu += wall if cpu is None else cpu

    def as_time(self) -> types.SimpleNamespace:
        return types.SimpleNamespace(perf_counter=lambda: self.wall,
                                     process_time=lambda: self.cpu,
                                     thread_time=lambda: self.cpu)  # fmt: skip


# --- gmvh_core/bench.py: the recorder and the matmul rates ----------------------------------


def test_matmul_rates_are_the_best_and_the_median_product(monkeypatch: pytest.MonkeyPatch) -> None:
    """matmul_gflops takes the fastest product, matmul_sample the median; 2 n^3 FLOPs each."""
    times = [4e-6, 1e-6, 2e-6, 8e-6, 5e-6]
    monkeypatch.setattr(core_bench, "_matmul_times", lambda n, repeats, min_seconds=0.0: times)
    assert core_bench.matmul_gflops(n=10) == pytest.approx(2000 / 1e-6 / 1e9)  # 2.0
    assert core_bench.matmul_sample(n=10) == pytest.approx(2000 / 4e-6 / 1e9)  # 0.5


def test_matmul_times_takes_at_least_the_repeats_asked_for() -> None:
    """Without a minimum duration the products timed are still `repeats` of them."""
    got = core_bench._matmul_times(8, 3)
    assert len(got) >= 3 and all(t > 0 for t in got)


def test_a_section_records_the_commit_given_and_todays_date(tmp_path: Path) -> None:
    """The commit the run started at is the one recorded, and the section is dated."""
    results = tmp_path / "results.json"
    entry = record("sim", "gmvh bench sim", {"x": 1.0}, results=results, readme=None,
                   commit="abc123")  # fmt: skip
    saved = json.loads(results.read_text())["sim"]
    assert saved["commit"] == "abc123" == entry["commit"]
    assert saved["date"] == datetime.date.today().isoformat()
    assert saved["command"] == "gmvh bench sim" and saved["goals"] == {}


@pytest.mark.parametrize(
    "content",
    [
        {"sim": {"command": "gmvh bench sim", "commit": "abc"}},  # (no numbers)
        {"sim": {"numbers": {}}},
    ],
)
def test_a_results_file_whose_section_lacks_a_key_is_refused(
    tmp_path: Path, content: dict[str, Any]
) -> None:
    """Every section of a results file holds command, commit and numbers, else it is not one."""
    path = tmp_path / "other.json"
    path.write_text(json.dumps(content))
    with pytest.raises(GmvhError, match="other.json.*not a benchmark results file"):
        core_bench.check_results_file(path)
    with pytest.raises(GmvhError, match="not a benchmark results file"):
        record("train", "gmvh bench train", {"x": 1.0}, results=path, readme=None)
    assert json.loads(path.read_text()) == content


def test_record_with_a_readme_that_is_not_there_writes_only_the_results(tmp_path: Path) -> None:
    """A README path that is no file is left alone: not created, no error."""
    results, readme = tmp_path / "deep" / "er" / "results.json", tmp_path / "README.md"
    record("sim", "gmvh bench sim", {"x": 1.0}, results=results, readme=readme)
    assert "sim" in json.loads(results.read_text()) and not readme.exists()


def test_a_failed_record_leaves_the_results_file_as_it_was(tmp_path: Path) -> None:
    """The results file is replaced whole: a section that cannot be written keeps the old one."""
    results = tmp_path / "results.json"
    record("sim", "gmvh bench sim", {"x": 1.0}, results=results, readme=None)
    before = results.read_text()
    with pytest.raises(TypeError):
        record("track", "gmvh bench track", {"bad": object()}, results=results, readme=None)
    assert results.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def test_the_readme_table_is_sorted_by_section_and_leaves_out_nested_numbers(
    tmp_path: Path,
) -> None:
    """One row per plain number, sections in name order; dicts and lists stay in the JSON."""
    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    readme.write_text(f"# gmvh\n\n{BEGIN}\n{END}\n")
    record("track", "gmvh bench track", {"ratio": 2.0, "accuracy": {"disks": {"n": 1}}},
           results=results, readme=readme)  # fmt: skip
    record("sim", "gmvh bench sim", {"s": 1.5, "parts": [1.0, 2.0]}, {"s": "<= 5"},
           results=results, readme=readme)  # fmt: skip
    rows = [ln for ln in readme.read_text().splitlines() if ln.startswith("| ") and "`" in ln]
    assert rows == ["| sim | s | 1.5 | <= 5 | `gmvh bench sim` |",
                    "| track | ratio | 2.0 |  | `gmvh bench track` |"]  # fmt: skip
    assert json.loads(results.read_text())["track"]["numbers"]["accuracy"] == {"disks": {"n": 1}}


def test_a_readme_without_the_markers_gets_a_numbers_section_once(tmp_path: Path) -> None:
    """The first record appends a "## Numbers" table; the next replaces it, not appends again."""
    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    readme.write_text("# gmvh\n")
    record("sim", "gmvh bench sim", {"s": 1.0}, results=results, readme=readme)
    record("sim", "gmvh bench sim", {"s": 3.0}, results=results, readme=readme)
    text = readme.read_text()
    assert text.startswith("# gmvh\n\n## Numbers\n\n" + BEGIN) and text.endswith(END + "\n")
    assert text.count(BEGIN) == 1 and "| sim | s | 3.0 |" in text and "| 1.0 |" not in text


# --- workbench/benchcmd.py: the command around each benchmark --------------------------------


def _fake_bench() -> types.SimpleNamespace:
    return types.SimpleNamespace(run=lambda args: ({"x": 1.5}, {"x": "<= 2"}))


def test_bench_command_records_its_start_commit_and_command_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The commit is the one the run started at, marked when the tree changed during the run;
    the command is the quoted command line."""
    from workbench import benchcmd

    mine = tmp_path / "my results.json"
    readme = tmp_path / "README.md"  # (never this checkout's, whatever the command does)
    monkeypatch.setattr(benchcmd, "default_destination", lambda: (tmp_path / "r.json", readme))
    monkeypatch.setattr(sys, "argv", ["/x/gmvh", "bench", "fake", "--results", str(mine)])
    commits = iter(["aaa", "aaa", "aaa", "bbb"])
    monkeypatch.setattr(benchcmd, "git_state", lambda: (next(commits), None))
    run = benchcmd._runner("fake", _fake_bench())
    assert run(argparse.Namespace(results=mine)) == 0
    entry = json.loads(mine.read_text())["fake"]
    assert entry["commit"] == "aaa"
    assert entry["command"] == f"gmvh bench fake --results '{mine}'"
    assert run(argparse.Namespace(results=mine)) == 0
    assert json.loads(mine.read_text())["fake"]["commit"] == "aaa (the tree changed during the run)"
    # a tree with uncommitted changes: named by their digest, and changed further is marked
    diffs = iter(["sha256:1", "sha256:1", "sha256:1", "sha256:2"])
    monkeypatch.setattr(benchcmd, "git_state", lambda: ("ccc+dirty", next(diffs)))
    assert run(argparse.Namespace(results=mine)) == 0
    assert json.loads(mine.read_text())["fake"]["commit"] == "ccc+dirty (changes sha256:1)"
    assert run(argparse.Namespace(results=mine)) == 0
    assert json.loads(mine.read_text())["fake"]["commit"] == (
        "ccc+dirty (the tree changed during the run)"
    )


def test_results_of_ones_own_leave_the_default_results_and_readme_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """--results records there only; without it the default results and README are refreshed."""
    from workbench import benchcmd

    default, readme = tmp_path / "bench" / "results.json", tmp_path / "README.md"
    readme.write_text(f"{BEGIN}\n{END}\n")
    monkeypatch.setattr(benchcmd, "default_destination", lambda: (default, readme))
    mine = tmp_path / "mine.json"
    run = benchcmd._runner("fake", _fake_bench())
    assert run(argparse.Namespace(results=mine)) == 0
    assert readme.read_text() == f"{BEGIN}\n{END}\n" and not default.exists()
    assert capsys.readouterr().out.endswith(f"recorded in {mine}\n")
    assert run(argparse.Namespace(results=None)) == 0
    assert "| fake | x | 1.5 | <= 2 |" in readme.read_text() and default.is_file()
    assert capsys.readouterr().out.endswith("and README.md's numbers table\n")


# --- gmvh_core/learn/bench.py ----------------------------------------------------------------


def test_at_fastest_scales_each_block_to_the_fastest_matmul_rate() -> None:
    """Each block's ms x its rate / the fastest rate, then the median of the blocks."""
    from gmvh_core.learn.bench import at_fastest

    # scaled: 2 x 100/100 = 2, 4 x 50/100 = 2, 3 x 60/100 = 1.8, 9 x 100/100 = 9
    assert at_fastest([2.0, 4.0, 3.0, 9.0], [100.0, 50.0, 60.0, 100.0]) == pytest.approx(2.0)


def test_synthetic_training_arrays_are_seeded_and_mostly_visible() -> None:
    """The same seed gives the same arrays, another seed others; ~90% of points visible."""
    from gmvh_core.learn.bench import SHAPE, synthetic

    a, b, c = synthetic(3, 5), synthetic(3, 5), synthetic(3, 6)
    assert a.x.shape == (3, *SHAPE) and a.force.shape == (3, 405)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.force, b.force)
    assert not np.array_equal(a.x, c.x)
    mask = a.x[:, 2]
    assert set(np.unique(mask)) <= {0.0, 1.0} and 0.85 < mask.mean() < 0.95
    assert a.keys == ["m0/c0000", "m1/c0001", "m2/c0002"]


def test_step_flops_are_per_clip_and_a_training_step_costs_more() -> None:
    """FLOPs per clip do not depend on the batch; forward + backward is 2-4 forwards."""
    from gmvh_core.learn.bench import SHAPE, step_flops
    from gmvh_core.learn.config import make_config

    cfg = make_config("tiny", input_shape=list(SHAPE))
    train1, infer1 = step_flops(cfg, 1)
    train2, infer2 = step_flops(cfg, 2)
    assert train1 == pytest.approx(train2) and infer1 == pytest.approx(infer2)
    assert 2 * infer1 <= train1 <= 4 * infer1


def test_inference_ms_is_per_clip_of_the_batch_with_a_rate_around_each_block(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A batch's time is divided by its size; each block's rate is the mean of the matmul
    samples before and after it."""
    from gmvh_core.learn import bench
    from gmvh_core.learn import model as model_mod

    clock = Clock()

    class Model:
        def eval(self) -> Model:
            return self

        def __call__(self, x: Any) -> None:
            clock.advance(0.004 * x.shape[0])  # 4 ms per clip

    monkeypatch.setattr(bench, "time", clock.as_time())
    monkeypatch.setattr(model_mod, "build_model", lambda cfg: Model())
    samples = iter([10.0, 30.0, 50.0, 70.0])
    monkeypatch.setattr(core_bench, "matmul_sample", lambda: next(samples))
    rates: list[float] = []
    got = bench.inference_ms(None, cases=3, blocks=2, batch=4, rates=rates)
    assert got == pytest.approx([4.0, 4.0]) and rates == pytest.approx([20.0, 60.0])


def _train_args(**kw: Any) -> argparse.Namespace:
    base = {"preset": "tiny", "train_clips": 10, "val_clips": 5, "epochs": 2, "seed": 0,
            "threads": 0, "default_malloc": False, "motion_path": 0,
            "motion_design": "rows"}  # fmt: skip
    return argparse.Namespace(**{**base, **kw})


@pytest.fixture
def fake_training(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """`gmvh bench train` with fake timings: 60 s per epoch, 3e9 FLOPs per training clip and
    1e9 per inference, matmul peaks 100 then 200 GFLOP/s, inference blocks 4, 2, 3 ms at rates
    50, 100, 100. Returns the configs fit() was given."""
    from gmvh_core.learn import bench
    from gmvh_core.learn import train as train_mod

    clock, fitted = Clock(), []

    def fit(cfg: Any, data: Any, out: Path) -> types.SimpleNamespace:
        fitted.append(cfg)
        clock.advance(60.0 * cfg.epochs)
        return types.SimpleNamespace(epoch=cfg.epochs)

    def inference_ms(cfg: Any, cases: int = 40, blocks: int = 5, batch: int = 1,
                     rates: list[float] | None = None) -> list[float]:  # fmt: skip
        if rates is not None:
            rates.extend([50.0, 100.0, 100.0])
            return [4.0, 2.0, 3.0]
        return [1.0] * blocks if batch > 1 else [5.0] * blocks

    peaks = iter([100.0, 200.0])
    monkeypatch.setattr(bench, "time", clock.as_time())
    monkeypatch.setattr(bench, "synthetic", lambda n, seed: n)
    monkeypatch.setattr(train_mod, "fit", fit)
    monkeypatch.setattr(core_bench, "matmul_gflops", lambda: next(peaks))
    monkeypatch.setattr(bench, "step_flops", lambda cfg, batch: (3e9, 1e9))
    monkeypatch.setattr(bench, "inference_ms", inference_ms)
    return fitted


def test_bench_train_numbers_follow_from_its_timings(
    fake_training: list[Any], caplog: pytest.LogCaptureFixture
) -> None:
    """Training FLOP/s over the peak of the matmul samples around it, ms per case the median
    block, every epoch timed; a rate above the peak is warned about."""
    from gmvh_core.learn import bench

    with caplog.at_level(logging.WARNING, logger="gmvh_core.learn.bench"):
        numbers, goals = bench.run(_train_args())
    assert fake_training[0].patience > fake_training[0].epochs  # (no early stop)
    # 2 epochs x (3e9 x 10 train + 1e9 x 5 val clips) = 7e10 FLOPs in 120 s
    expected = {"epochs": 2, "train_minutes": 2.0, "seconds_per_epoch": 60.0,
                "train_gflops_per_s": 7e10 / 120 / 1e9, "matmul_gflops_per_s": 200.0,
                "matmul_gflops_per_s_before": 100.0, "matmul_gflops_per_s_after": 200.0,
                "flops_fraction": 7e10 / 120 / 1e9 / 200, "ms_per_case": 3.0,
                "ms_per_case_blocks_min": 2.0, "ms_per_case_blocks_max": 4.0,
                "ms_per_case_at_fastest_matmul": 2.0,  # median of 2, 2, 3
                "matmul_gflops_per_s_around_blocks_min": 50.0,
                "matmul_gflops_per_s_around_blocks_max": 100.0,
                "ms_per_case_batched": 1.0, "ms_per_case_estimate_threads": 3.0,
                "inference_fraction": 1e9 / 3e-3 / 1e9 / 200}  # fmt: skip
    assert {k: numbers[k] for k in expected} == pytest.approx(expected)
    assert "train_minutes" not in goals and set(goals) <= set(numbers)
    assert "exceeds the matmul peak" in caplog.text  # (inference at 1.67 x the peak)


def test_bench_train_sets_the_ten_minute_goal_only_for_the_gm15_run(
    fake_training: list[Any],
) -> None:
    """800 train + 100 validation clips over the preset's epochs is the GM15 run."""
    from gmvh_core.learn import bench
    from gmvh_core.learn.config import make_config

    _, goals = bench.run(_train_args(train_clips=800, val_clips=100, epochs=None))
    assert fake_training[0].epochs == make_config("tiny").epochs
    assert goals["train_minutes"] == "<= 10"


# --- gmvh_core/sim/bench.py ------------------------------------------------------------------


def test_clip_cost_splits_a_clips_time_and_leaves_the_bed_out(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Settling the bed is timed apart; a clip's time is physics + render + encode."""
    from gmvh_core import video
    from gmvh_core.sim import bed as bed_mod
    from gmvh_core.sim import bench, drag, raster, render
    from gmvh_core.sim.config import get_preset

    cfg = get_preset("tiny")
    clock = Clock()

    def takes(wall: float, cpu: float, value: Any = None) -> Any:
        def f(*a: Any, **k: Any) -> Any:
            clock.advance(wall, cpu)
            return value

        return f

    visible = np.zeros((cfg.frames, 10), bool)
    visible[:, :4] = True
    monkeypatch.setattr(bench, "time", clock.as_time())
    monkeypatch.setattr(raster, "warm_up", takes(0.3, 0.3))
    monkeypatch.setattr(bed_mod, "pour_and_settle",
                        takes(1.0, 1.0, types.SimpleNamespace(radius=np.ones(10))))  # fmt: skip
    monkeypatch.setattr(drag, "run_drag", takes(2.0, 1.5))
    monkeypatch.setattr(render, "make_camera", takes(0.0, 0.0))
    monkeypatch.setattr(render, "make_truth", takes(0.0, 0.0, {"grain_visible": visible}))
    monkeypatch.setattr(render, "make_look", takes(0.0, 0.0))
    monkeypatch.setattr(render, "render_frame", takes(0.1, 0.05))
    monkeypatch.setattr(video, "write_video", takes(0.5, 1.0))
    got = bench._clip_cost(load_catalog()["coffee_bean"], cfg, 0)
    render_s = 0.1 * cfg.frames
    assert got["jit_load_s"] == 0.3 and got["settle_s_per_bed"] == 1.0
    assert (got["physics_s_per_clip"], got["encode_s_per_clip"]) == (2.0, 0.5)
    assert got["render_s_per_clip"] == pytest.approx(render_s)
    assert got["s_per_clip"] == pytest.approx(2.5 + render_s)
    assert got["cpu_physics_render_encode_s"] == pytest.approx([1.5, 0.05 * cfg.frames, 1.0])
    assert got["cpu_s_per_clip"] == pytest.approx(2.5 + 0.05 * cfg.frames)
    assert got["realtime_factor"] == pytest.approx(cfg.duration_s / (2.5 + render_s), abs=1e-3)
    assert got["grains"] == 10 and got["grains_visible_mean"] == 4.0


@pytest.mark.parametrize(
    ("x_mm", "expected"),
    [
        (np.arange(10) * 10.0, (3 + 4 + 5 + 6 + 7 + 8 + 9 + 10) / 8),  # beyond H = 20 mm
        (np.arange(7) * 5.0, (4 + 5 + 6 + 7) / 4),  # shorter than 2H: its second half, 15 mm on
    ],
)
def test_mean_force_is_the_drag_force_beyond_one_depth(
    monkeypatch: pytest.MonkeyPatch, x_mm: np.ndarray, expected: float
) -> None:
    """The force on the probe (against its motion, so positive) averaged past x = H."""
    from gmvh_core.sim import bench, drag
    from gmvh_core.sim.config import get_preset

    cfg = get_preset("tiny")
    assert cfg.depth_mm == 20.0
    n = len(x_mm)
    force = np.stack([-(np.arange(n) + 1.0), np.full(n, 1000.0)], axis=1)  # N, x and z
    fake = types.SimpleNamespace(probe_x=40.0 + x_mm, frame_t_s=np.arange(n) / cfg.fps,
                                 force_n=lambda t, dt: force)  # fmt: skip
    monkeypatch.setattr(drag, "run_drag", lambda bed, mat, c, start: fake)
    _, mean = bench.mean_force_n(load_catalog()["coffee_bean"], cfg, None)
    assert mean == pytest.approx(expected)


def test_bench_sim_numbers_of_further_materials_are_prefixed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The first material's numbers are plain, the others' prefixed with their name, each with
    its own goals; no convergence check with 0 beds."""
    from gmvh_core.sim import bench

    converged: list[str] = []
    monkeypatch.setattr(
        bench, "_clip_cost", lambda mat, cfg, seed: {"grains": len(mat.name), "cpu_s_per_clip": 1.0}
    )

    def convergence(mat: Any, cfg: Any, beds: int, seed: int) -> dict[str, Any]:
        converged.append(mat.name)
        return {"default_force_vs_reference_pct": float(beds)}

    monkeypatch.setattr(bench, "convergence", convergence)
    args = argparse.Namespace(material=["coffee_bean", "millet"], preset="tiny", seed=0,
                              convergence_beds=0, all_cores=True)  # fmt: skip
    numbers, goals = bench.run(args)
    assert converged == [] and numbers["one_core"] is False
    assert numbers["material"] == "coffee_bean"
    assert (numbers["grains"], numbers["millet.grains"]) == (len("coffee_bean"), len("millet"))
    assert "millet.cpu_s_per_clip" in goals and "coffee_bean.cpu_s_per_clip" not in goals
    numbers, _ = bench.run(argparse.Namespace(**{**vars(args), "convergence_beds": 2}))
    assert converged == ["coffee_bean", "millet"]
    assert numbers["millet.default_force_vs_reference_pct"] == 2.0


def test_bench_sim_refuses_an_unknown_material_before_timing_any(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A misspelt second material is an error before the first one's minutes of work."""
    from gmvh_core.sim import bench

    timed: list[str] = []

    def clip_cost(mat: Any, cfg: Any, seed: int) -> dict[str, Any]:
        timed.append(mat.name)
        return {}

    monkeypatch.setattr(bench, "_clip_cost", clip_cost)
    args = argparse.Namespace(material=["coffee_bean", "milet"], preset="tiny", seed=0,
                              convergence_beds=0, all_cores=True)  # fmt: skip
    with pytest.raises(GmvhError, match="unknown material 'milet'"):
        bench.run(args)
    assert timed == []


# --- gmvh_core/tracking/bench.py -------------------------------------------------------------


def test_bench_track_refuses_simulation_flags_with_a_data_set(tmp_path: Path) -> None:
    """--materials, --clips, --sim-preset, --seed and --workers choose or make the clips the
    bench simulates: with --data they were ignored and still recorded in the result's command
    line."""
    from gmvh_core.tracking import bench

    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    for extra in (["--materials", "millet"], ["--clips", "1"], ["--sim-preset", "nosuch"],
                  ["--seed", "5"], ["--workers", "7"]):  # fmt: skip
        args = p.parse_args(["--data", str(tmp_path), *extra])
        with pytest.raises(GmvhError, match=f"^{extra[0]} choose the clips the bench simulates: "
                           f"not with --data {tmp_path}, whose clips it benches$"):  # fmt: skip
            bench.run(args)
    args = p.parse_args([])
    assert (args.materials, args.clips, args.sim_preset, args.seed, args.workers) == (None,) * 5


def test_bench_track_ratios_are_per_clip_against_each_decode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tracking time over RGB and over gray decoding, in wall and in CPU seconds, per clip;
    only the free-flowing materials' accuracy has a goal."""
    from gmvh_core.tracking import bench
    from gmvh_core.tracking.synthetic import SynthConfig, write_synthetic_clip

    for i in range(2):
        write_synthetic_clip(tmp_path, f"c{i}", seed=10 + i, cfg=SynthConfig())
    clock, stops = Clock(), []
    real = bench.track_clip

    def track(*a: Any, **k: Any) -> Any:
        result = real(*a, **k)
        clock.advance(0.25, 0.6)
        stops.append(int(result.frame_index[-1]) + 1)
        return result

    monkeypatch.setattr(bench, "time", clock.as_time())
    monkeypatch.setattr(bench, "track_clip", track)
    monkeypatch.setattr(bench, "_decode_s",
                        lambda clip, stop, gray: (0.05, 0.04) if gray else (0.1, 0.08))  # fmt: skip
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    numbers, goals = bench.run(p.parse_args(["--data", str(tmp_path), "--preset", "tiny"]))
    assert numbers["ratio_to_decode"] == pytest.approx(0.25 / 0.1)
    assert numbers["ratio_to_gray_decode"] == pytest.approx(0.25 / 0.05)
    assert numbers["cpu_ratio_to_decode"] == pytest.approx(0.6 / 0.08)
    measured = stops[1:]  # (the first tracking is the untimed startup one)
    assert numbers["decode_s_per_300_frames"] == pytest.approx(
        np.mean([0.1 * 300 / s for s in measured])
    )
    assert goals["disks.median_error_px"] == "<= 1 (textured free-flowing)"  # (no catalog)
    monkeypatch.setattr(bench, "_free_flowing", lambda dataset: set())  # (as if cohesive)
    numbers, goals = bench.run(p.parse_args(["--data", str(tmp_path), "--preset", "tiny"]))
    assert "disks.median_error_px" in numbers and "disks.median_error_px" not in goals


def test_the_accuracy_goal_is_for_free_flowing_materials_only() -> None:
    """Materials with cohesion or an oil film have no accuracy goal; unknown ones do."""
    from gmvh_core.tracking.bench import _free_flowing

    catalog = load_catalog()
    assert catalog["beach_middle"].cohesion > 0 and catalog["beach_middle"].oil_film == 0
    assert catalog["millet"].cohesion == 0 and catalog["millet"].oil_film == 0
    dataset = types.SimpleNamespace(catalog_path=shipped_catalog_path(),
                                    materials=["millet", "crushed_peanut", "beach_middle",
                                               "disks"])  # fmt: skip
    assert _free_flowing(dataset) == {"millet", "disks"}


# --- workbench/bench.py ----------------------------------------------------------------------


def test_gui_latency_is_from_the_change_to_its_logging() -> None:
    """Each change is timed to the moment its re-logging finished; one that logs nothing is an
    error, not a latency."""
    import time

    from workbench import bench

    owner = types.SimpleNamespace(last_logged_s=0.0, run=types.SimpleNamespace(
        dataset=types.SimpleNamespace(materials=["a", "b"])))  # fmt: skip

    class Handle:
        def __init__(self, value: str) -> None:
            self._value, self.logs = value, True

        @property
        def value(self) -> str:
            return self._value

        @value.setter
        def value(self, v: str) -> None:
            self._value = v
            if self.logs:
                owner.last_logged_s = time.perf_counter() + 0.5  # (logged 500 ms on)

    panel = types.SimpleNamespace(axis_i=Handle("z0"), size={"a": Handle("small"),
                                                             "b": Handle("small")})  # fmt: skip
    ms = bench._latency(owner, panel, 4)
    assert len(ms) == 4 and all(499 < v < 1000 for v in ms)
    assert panel.axis_i.value == "z0" and panel.size["b"].value == "small"  # (set twice each)
    panel.axis_i.logs, owner.last_logged_s = False, 0.0
    with pytest.raises(RuntimeError, match="logged nothing"):
        bench._latency(owner, panel, 1)


def test_bench_workbench_summarizes_its_own_timings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """log_clip_s is the median of the runs; the latency's median, 90th percentile and maximum
    are of the changes timed."""
    from workbench import bench

    real, seconds = bench._log_once, itertools.cycle([3.0, 1.0, 2.0])

    def log_once(*a: Any) -> float:
        real(*a)
        return next(seconds)

    ms = [10.0 * k for k in range(1, 11)]
    monkeypatch.setattr(bench, "_log_once", log_once)
    monkeypatch.setattr(bench, "_latency", lambda b, panel, n: ms)
    numbers, _ = bench.run(argparse.Namespace(source="demo", repeats=3, changes=10,
                                              workdir=tmp_path / "wb"))  # fmt: skip
    assert numbers["log_clip_s"] == 2.0
    assert numbers["gui_to_rerun_ms_median"] == 55.0 and numbers["gui_to_rerun_ms_max"] == 100.0
    # 90th percentile of 10..100 (inclusive method): rank 1 + 0.9 x 9 = 9.1, 90 + 0.1 x 10
    assert numbers["gui_to_rerun_ms_p90"] == pytest.approx(91.0)
    rrd, mp4 = numbers["rrd_bytes"], numbers["mp4_bytes"]
    assert numbers["rrd_minus_mp4_mb"] == pytest.approx((rrd - mp4) / 1e6)


def test_the_latency_p90_of_a_few_changes_is_not_past_their_largest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`--changes 4` of 20, 25, 30 and 80 ms: a 90th percentile of 65 ms (rank 1 + 0.9 x 3 =
    3.7, between 30 and 80), not the 105 ms that reads past the slowest change and fails the
    100 ms goal."""
    from workbench import bench

    monkeypatch.setattr(bench, "_latency", lambda b, panel, n: [20.0, 25.0, 30.0, 80.0])
    numbers, _ = bench.run(argparse.Namespace(source="demo", repeats=1, changes=4,
                                              workdir=tmp_path / "wb"))  # fmt: skip
    assert numbers["gui_to_rerun_ms_p90"] == pytest.approx(65.0)
    assert numbers["gui_to_rerun_ms_max"] == 80.0


def test_bench_train_times_a_motion_path_in_a_section_of_its_own(
    fake_training: list[Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gmvh bench train --motion-path C` trains that model and records it beside the paper's
    model's section, not over it."""
    from gmvh_core.learn import bench
    from workbench import benchcmd

    args = _train_args(motion_path=4, motion_design="grid", results=tmp_path / "r.json")
    goals = {"preset": "gm15", "train_clips": 800, "val_clips": 100, "epochs": None,
             "threads": 1}  # fmt: skip
    assert bench.section(_train_args(**goals, motion_path=4)) == "train_motion_path"
    assert bench.section(_train_args(**goals)) == "train"
    monkeypatch.setattr(sys, "argv", ["gmvh", "bench", "train", "--motion-path", "4"])
    assert benchcmd._runner("train", bench)(args) == 0
    assert (fake_training[0].motion_path, fake_training[0].motion_design) == (4, "grid")
    got = json.loads((tmp_path / "r.json").read_text())
    name = "train_motion_path_tiny_10+5clips_2epochs_grid_defaultthreads"
    assert list(got) == [name]
    assert got[name]["numbers"]["motion_path"] == "4 (grid)"


def test_a_bench_of_another_setup_records_beside_the_goals_numbers() -> None:
    """A tiny `gmvh bench train` or a `gmvh bench track` of another preset or of a user's own
    clips replaced the README's GM15 numbers: each records in a section named by what
    differs from the goals' setup (the preset's own epoch count is the default's)."""
    from gmvh_core.learn import bench
    from gmvh_core.tracking import bench as track_bench

    goals = {"preset": "gm15", "train_clips": 800, "val_clips": 100, "epochs": None,
             "threads": 1}  # fmt: skip
    assert bench.section(_train_args(**{**goals, "epochs": 60})) == "train"
    assert bench.section(_train_args(**{**goals, "threads": 0})) == "train_defaultthreads"
    assert bench.section(_train_args(**{**goals, "default_malloc": True})) == \
        "train_defaultmalloc"  # fmt: skip
    assert bench.section(_train_args(**{**goals, "epochs": 5})) == "train_5epochs"
    assert bench.section(_train_args(**{**goals, "preset": "demo"})) == "train_demo"
    assert bench.section(_train_args(**{**goals, "train_clips": 80})) == "train_80+100clips"
    sim = dict(track_bench.SIM_FLAGS)
    plain = argparse.Namespace(preset="default", data=None, **sim)
    assert track_bench.section(plain) == "track"
    assert track_bench.section(argparse.Namespace(**{**vars(plain), "data": "D"})) == "track_data"
    other = argparse.Namespace(**{**vars(plain), "preset": "tiny", "clips": 1,
                                  "materials": "millet,sand"})  # fmt: skip
    assert track_bench.section(other) == "track_tiny_materials_millet+sand_clips_1"
    from gmvh_core.sim import bench as sim_bench

    sim_goals = {"preset": "gm15", "material": None, "convergence_beds": 3}
    assert sim_bench.section(argparse.Namespace(**sim_goals)) == "sim"
    tiny = {**sim_goals, "preset": "tiny", "material": ["sand"], "convergence_beds": 0}
    assert sim_bench.section(argparse.Namespace(**tiny)) == "sim_tiny_sand_0beds"
    swapped = {**sim_goals, "material": ["cassia_seed", "millet"]}  # (the default pair)
    assert sim_bench.section(argparse.Namespace(**swapped)) == "sim"
    assert sim_bench.section(argparse.Namespace(**sim_goals, all_cores=True)) == "sim_allcores"


def test_the_row_design_of_the_motion_path_costs_less_than_the_grid() -> None:
    """Its FLOPs per clip at inference: the row summaries take no convolution over the grid."""
    from gmvh_core.learn.bench import SHAPE, step_flops
    from gmvh_core.learn.config import make_config

    cost = {d: step_flops(make_config("gm15", input_shape=list(SHAPE), motion_path=32,
                                      motion_design=d), 1)[1]
            for d in ("rows", "grid")}  # fmt: skip
    plain = step_flops(make_config("gm15", input_shape=list(SHAPE)), 1)[1]
    assert plain < cost["rows"] < plain + (cost["grid"] - plain) / 4
