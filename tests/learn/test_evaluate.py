"""`evaluate_run`: metrics, baselines on the same split, sweep, report and figures."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import torch
from conftest import Tiny

from gmvh_core.errors import GmvhError
from gmvh_core.learn.config import make_config
from gmvh_core.learn.data import Examples
from gmvh_core.learn.evaluate import (
    CLASSIFIER,
    CLASSIFIER_CHANGES,
    CLASSIFIER_EPOCHS,
    CLASSIFIER_PATIENCE,
    PATH_CHANNELS,
    TIMING_THREADS,
    ablation,
    classifier_run,
    evaluate_run,
    mean_curve,
    ms_per_case,
    per_clip_mse,
)
from gmvh_core.learn.run import load_run
from gmvh_core.learn.train import train_run


def test_evaluate_writes_everything_and_reuses_ablations(
    tiny: Tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = make_config(
        "tiny",
        data=str(tiny.data),
        tracks=str(tiny.tracks),
        unseen=["litter"],
        epochs=2,
        batch_size=4,
    )
    run = train_run(cfg, tmp_path / "run")
    path = evaluate_run(run, baselines=True, sweep=[2, 4])
    m = json.loads(path.read_text())
    bars = capsys.readouterr().err  # each ablation's progress bar names it
    assert "train latent_2 (points)" in bars and "train if_clip (if)" in bars
    main = m["main"]
    assert set(main["test_per_material"]) == {"millet", "sand", "macaroni"}
    assert set(main["unseen_per_material"]) == {"litter"}
    assert math.isfinite(main["test_mse"]) and math.isfinite(main["unseen_mse"])
    assert main["ms_per_case"] > 0
    assert set(m["comparison"]) == {"clip", "dataset"}
    floors = {"mean_curve", "material_mean"}
    # the points with the motion path beside the paper's model, at the main run's scaling
    assert set(m["comparison"]["clip"]) == {"if", "vf", "points", "points_path", *floors}
    assert set(m["comparison"]["dataset"]) == {"if", "vf", "points", *floors}
    path = load_run(run / "ablations" / "points_path_clip")
    assert (path.cfg.motion_path, path.cfg.motion_design) == (PATH_CHANNELS, "rows")
    assert path.split.test == load_run(run).split.test
    assert math.isfinite(m["comparison"]["clip"]["points_path"]["test_ratio_to_if"])
    for row in m["comparison"].values():
        assert row["mean_curve"]["test_mse"] > 0
        # (knowing each clip's material need not help with a few clips of each: the tiny set's
        # tracked span read 0.1050 against the mean curve's 0.1027)
        assert row["material_mean"]["test_mse"] > 0
        assert row["material_mean"]["test_mse"] != row["mean_curve"]["test_mse"]
        assert row["material_mean"]["unseen_mse"] is None
        assert row["if"]["test_ratio_to_if"] == 1.0
        trained = [row[k] for k in ("if", "vf", "points")]
        assert all(math.isfinite(s["unseen_mse"]) and s["train_minutes"] > 0 for s in trained)
    assert m["comparison"]["clip"]["points"]["test_mse"] == main["test_mse"]
    # one run, one timing: it was timed twice (1.76 and 2.17 ms), the report printing the second
    assert m["comparison"]["clip"]["points"]["ms_per_case"] == main["ms_per_case"]
    assert "test_ratio_to_if" not in main  # (the row's copy takes the ratios, not the main's)
    assert 0.0 <= m["classifier"]["test_accuracy"] <= 1.0
    assert set(m["latent_sweep"]) == {"2", "4"}
    assert m["latent_sweep"]["4"]["val_mse"] == main["best_val_loss"]
    for fig in ("forces", "errors", "latents"):
        assert (run / "figures" / f"{fig}.png").stat().st_size > 1000
    report = (run / "report.md").read_text()
    assert "| if |" in report and "Latent size sweep" in report
    assert "| points_path |" in report and "cannot say when in the clip" in report
    # (the markdown names the code, as metrics.json does: it named none)
    assert f"Made by gmvh at commit `{m['provenance']['git_commit']}`" in report
    # the tiny clips have no settled beds on record: split by clip, and the report says so
    assert m["split_by"] == "clip" and "split by clip: test clips may share" in report
    ablations = sorted(p.name for p in (run / "ablations").iterdir())
    assert ablations == [
        CLASSIFIER,
        "if_clip",
        "if_dataset",
        "latent_2",
        "points_dataset",
        "points_path_clip",
        "vf_clip",
        "vf_dataset",
    ]
    before = (run / "ablations/vf_clip/checkpoints/last.pt").stat().st_mtime_ns
    evaluate_run(run, baselines=True, sweep=[2], figures=False)
    assert (run / "ablations/vf_clip/checkpoints/last.pt").stat().st_mtime_ns == before
    cls = m["classifier"]
    assert cls["max_epochs"] == 2 * CLASSIFIER_EPOCHS and 1 <= cls["epochs"] <= cls["max_epochs"]
    assert f"after {cls['epochs']} epochs (" in report
    # these clips' catalog gives no size or density classes: the hidden layer is not ranked
    assert cls["pairs"] == {
        "best": None, "ranking": [],
        "why_none": "no size or density classes are known for the seen materials",
    }  # fmt: skip
    assert "could not be ranked: no size or density classes" in report
    # docs/FORMAT.md's metrics.json row names each key written at the top and in `main` (it
    # named none of main's once)
    rows = (Path(__file__).parents[2] / "docs" / "FORMAT.md").read_text(encoding="utf-8")
    row = next(line for line in rows.splitlines() if line.startswith("| `metrics.json`"))
    named = set(re.findall(r"`([^`]+)`", row))
    assert set(m) - named == set() and set(main) - named == set()
    assert set(m["comparison"]["clip"]["if"]) - named == set()


def test_a_failed_figure_leaves_the_old_report_and_figures_whole(
    tiny: Tiny, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gmvh_core.learn import report as learn_report

    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), epochs=1)
    run = train_run(cfg, tmp_path / "run")
    evaluate_run(run, baselines=False)
    recorded = json.loads((run / "metrics.json").read_text())["provenance"]
    assert recorded["git_commit"] and "torch" in recorded["packages"]  # the code that scored
    names = ["report.md", "metrics.json"] + [
        f"figures/{f}.png" for f in ("forces", "errors", "latents")
    ]

    def files() -> dict[str, tuple[int, int]]:  # a rewrite (temp file + rename) is a new inode
        return {n: ((run / n).stat().st_ino, (run / n).stat().st_mtime_ns) for n in names}

    before = files()

    def broken(_run: object) -> bytes:
        raise RuntimeError("plot failed")

    monkeypatch.setattr(learn_report, "plot_latents", broken)
    with pytest.raises(RuntimeError, match="plot failed"):
        evaluate_run(run, baselines=False)
    assert files() == before  # the last figure failed, so none was written
    assert not list(run.rglob("*.tmp*"))
    monkeypatch.undo()
    import errno

    from gmvh_core.learn import evaluate

    def full(path: object, obj: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(evaluate, "atomic_write_json", full)  # (after the report and figures)
    with pytest.raises(OSError, match="No space left"):
        evaluate_run(run, baselines=False)
    assert files() == before  # no new report beside the old metrics.json
    assert not list(run.rglob("*.tmp*"))


def test_classifier_pairs_text_for_old_and_unrankable_metrics() -> None:
    from gmvh_core.report import classifier_pairs_text

    assert "was not ranked" in classifier_pairs_text({"latent_dim": 4})
    why = {"latent_dim": 4, "pairs": {"best": None, "ranking": [], "why_none": "2 materials"}}
    assert classifier_pairs_text(why).endswith("could not be ranked: 2 materials")
    best = {"i": 0, "j": 2, "size_rho": 0.5, "size_loo": -0.25, "density_loo": 0.1}
    text = classifier_pairs_text({"latent_dim": 4, "pairs": {"best": best, "ranking": [best]}})
    assert "z0,z2" in text and "Spearman 0.50 (leave one material out -0.25)" in text
    assert "by density n/a (0.10)" in text  # an undefined rho is left out of the JSON


def test_classifier_resumes_a_run_stopped_by_a_smaller_cap(tiny: Tiny, tmp_path: Path) -> None:
    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), epochs=2)
    main = load_run(train_run(cfg, tmp_path / "run"))
    same = {"model": "classifier", **CLASSIFIER_CHANGES}
    capped = ablation(main, CLASSIFIER, epochs=2, **same)  # as before the cap
    assert len(capped.history["epochs"]) == 2 and capped.history["finished"]
    first = capped.history["epochs"][:2]
    again = ablation(main, CLASSIFIER, epochs=2, **same)  # same cap: reused
    assert again.history == capped.history
    run = classifier_run(main)
    assert run.cfg.epochs == 2 * CLASSIFIER_EPOCHS and run.cfg.patience >= CLASSIFIER_PATIENCE
    assert run.cfg.force_norm == "dataset" and run.cfg.branch_norm  # (main: per clip)
    # resumed from its last checkpoint: the first two epochs are the capped run's
    assert len(run.history["epochs"]) > 2 and run.history["epochs"][:2] == first
    assert run.split == main.split and run.classes == sorted(main.split.seen_materials)
    # one trained with other settings is refused, not reused or retrained over
    with pytest.raises(GmvhError, match=rf"ablation {CLASSIFIER} was trained with other "
                       r"settings \(lr\): move .* away") as err:  # fmt: skip
        ablation(main, CLASSIFIER, epochs=2, lr=1e-4, **same)
    assert err.value.where == str(tmp_path / "run" / "ablations" / CLASSIFIER / "config.json")
    assert ablation(main, CLASSIFIER, epochs=2, **same).history == run.history


def test_a_classifier_of_before_its_branch_norms_still_loads(tiny: Tiny, tmp_path: Path) -> None:
    """A run whose config.json and checkpoints predate `branch_norm` was made without the
    norms: it loads as such (the same predictions), and a config that asks for them is told
    the checkpoint is of another config."""
    from gmvh_core.learn.train import LAST, read_checkpoint

    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), epochs=1,
                      model="classifier", branch_norm=False)  # fmt: skip
    out = train_run(cfg, tmp_path / "old")
    before = load_run(out)
    ex = before.examples(before.split.test)
    want = before.predict(ex.x, ex.force)
    conf = json.loads((out / "config.json").read_text())
    del conf["branch_norm"]  # as such a run wrote it
    (out / "config.json").write_text(json.dumps(conf))
    for ck in (out / "checkpoints").glob("*.pt"):
        blob = torch.load(ck, weights_only=True)
        del blob["arch"]["branch_norm"]
        torch.save(blob, ck)
    old = load_run(out)
    assert old.cfg.branch_norm is False
    np.testing.assert_array_equal(old.predict(ex.x, ex.force), want)
    with pytest.raises(GmvhError, match=r"another config: branch_norm=False \(config says True\)"):
        read_checkpoint(out / LAST, replace(old.cfg, branch_norm=True))


def test_the_mean_curve_floor_predicts_the_mean_training_curve_step_by_step() -> None:
    """The floor predicts the training curves' mean at each time step: the mean over all
    steps (one constant) scored another, worse floor (25/36 for 5/12 below)."""
    train = np.array([[0.0, 2.0, 4.0], [2.0, 2.0, 0.0]])  # dataset scale: 0 .. 4 N
    test = np.array([[0.0, 2.0, 4.0]])
    got = mean_curve(train, {"test": test, "unseen": None}, "dataset")
    # normalized: train [-1, 0, 1] and [0, 0, -1], mean [-0.5, 0, 0]; test [-1, 0, 1]
    assert got["test_mse"] == pytest.approx((0.25 + 0 + 1) / 3)
    assert got["unseen_mse"] is None
    assert got["model"] == "mean_curve" and got["force_norm"] == "dataset"
    # per clip: train [-1, 0, 1] and [1, 1, -1], mean [0, 0.5, 0]
    clip = mean_curve(train, {"test": test, "unseen": 2 * test}, "clip")
    assert clip["test_mse"] == pytest.approx((1 + 0.25 + 1) / 3) == clip["unseen_mse"]


def test_a_dataset_scaled_run_scores_with_its_stored_scale(tiny: Tiny, tmp_path: Path) -> None:
    """A run trained with force_norm="dataset" normalizes every force it is given (for the
    MSE, the classifier's input) with the training set's lo and hi it stored, not each curve
    by its own min and max."""
    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), epochs=1,
                      unseen=["litter"], force_norm="dataset")  # fmt: skip
    run = load_run(train_run(cfg, tmp_path / "run"))
    train = run.examples(run.split.train).force
    assert run.norm.mode == "dataset"
    assert (run.norm.lo, run.norm.hi) == (float(train.min()), float(train.max()))
    ex = run.examples(run.split.test + run.split.unseen)
    lo, hi = run.norm.lo, run.norm.hi
    by_hand = 2.0 * (ex.force.astype(np.float64) - lo) / (hi - lo) - 1.0
    got = run.normalize_force(ex.force)
    np.testing.assert_allclose(got, by_hand, rtol=0, atol=1e-5)
    # a curve spans [-1, 1] only on a per-clip scale; the unseen litter pulls harder than
    # any training clip, so on the stored scale it lies above 1
    assert got[len(run.split.test) :].max() > 1.0
    want = ((run.predict(ex.x) - by_hand) ** 2).mean(axis=1)
    np.testing.assert_allclose(per_clip_mse(run, ex), want, rtol=1e-5)


def test_several_trainings_of_each_model_give_means_and_an_ensemble(
    tiny: Tiny, tmp_path: Path
) -> None:
    """--inits 2: IF, VF and points (both points rows) each trained again on the same split
    with another training seed; metrics hold each training's MSE, their mean and sd, the MSE
    of their mean curve, and the ratios of both to IF; the report has their table."""
    cfg = make_config("tiny", data=str(tiny.data), tracks=str(tiny.tracks), unseen=["litter"],
                      epochs=2, batch_size=4)  # fmt: skip
    run = train_run(cfg, tmp_path / "run")
    m = json.loads(evaluate_run(run, sweep=None, both_norms=False, inits=2).read_text())
    block = m["comparison_inits"]
    assert block["inits"] == 2 and block["seeds"] == [cfg.seed, cfg.seed + 1000]
    main = load_run(run)
    assert set(block["models"]) == {"if", "vf", "points", "points_path"}  # (the other row too)
    for model in ("if", "vf", "points", "points_path"):
        first = main if model == "points" else load_run(run / "ablations" / f"{model}_clip")
        again = load_run(run / "ablations" / f"{model}_clip_init1")
        assert again.cfg.seed == cfg.seed + 1000 and again.split == main.split
        assert again.cfg.model == model.split("_")[0]
        assert again.cfg.motion_path == (32 if model == "points_path" else 0)
        row = block["models"][model]
        assert row["test_mse"][0] == pytest.approx(m["comparison"]["clip"][model]["test_mse"])
        for part in ("test", "unseen"):
            keys = getattr(main.split, part)
            ex = first.examples(keys)
            truth = first.normalize_force(ex.force)
            p1, p2 = first.predict(ex.x), again.predict(again.examples(keys).x)
            each = [float(((p - truth) ** 2).mean()) for p in (p1, p2)]
            assert row[f"{part}_mse"] == pytest.approx(each)
            assert row[f"{part}_mse_mean"] == pytest.approx((each[0] + each[1]) / 2)
            assert row[f"{part}_mse_sd"] == pytest.approx(abs(each[0] - each[1]) / 2)
            ens = float((((p1 + p2) / 2 - truth) ** 2).mean())
            assert row[f"ensemble_{part}_mse"] == pytest.approx(ens)
            assert ens <= max(each)  # (the mean curve's error is at most the worse one's)
    points, ref = block["models"]["points"], block["models"]["if"]
    assert points["test_mse_mean_ratio_to_if"] == pytest.approx(
        points["test_mse_mean"] / ref["test_mse_mean"]
    )
    assert ref["ensemble_unseen_mse_ratio_to_if"] == 1.0
    report = (run / "report.md").read_text()
    assert "## 2 trainings of each model (force scaled per clip)" in report
    assert f"| points | {points['test_mse_mean']:.4f} ± {points['test_mse_sd']:.4f} |" in report
    with pytest.raises(GmvhError, match="not with --skip-baselines"):
        evaluate_run(run, baselines=False, inits=2)
    with pytest.raises(GmvhError, match="at least 1, not 0"):
        evaluate_run(run, inits=0)


def test_every_ms_per_case_is_timed_on_one_torch_thread_and_the_count_is_put_back() -> None:
    class Timed:  # a run whose model records the threads each call ran on
        cfg = replace(make_config("tiny"), model="points")
        seen: list[int] = []

        def predict(self, x: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
            self.seen.append(torch.get_num_threads())
            return np.zeros((len(x), 4), dtype=np.float32)

    was = torch.get_num_threads()
    torch.set_num_threads(2)  # (an ablation's training sets its --threads for the process)
    try:
        run = Timed()
        ex = Examples(np.zeros((3, 1), np.float32), np.zeros((3, 0), np.float32), ["a"] * 3,
                      ["a/c0", "a/c1", "a/c2"])  # fmt: skip
        assert ms_per_case(cast(Any, run), ex, cases=4) >= 0
        assert run.seen and set(run.seen) == {TIMING_THREADS} and TIMING_THREADS == 1
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(was)
