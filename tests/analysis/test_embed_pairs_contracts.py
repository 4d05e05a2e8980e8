"""Contracts of the axis-pair ranking, `gmvh embed`'s files, `gmvh analyze`'s summary and the
study report that the other tests left unchecked (each test names the one it holds)."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from analysis_helpers import CLIPS, MATERIALS, UNSEEN, TinyRun

from gmvh_core.analysis.embed import read_latents
from gmvh_core.analysis.pairs import (
    PairScore,
    check_pair,
    format_ranking,
    rank_axis_pairs,
    unranked_notes,
)
from gmvh_core.errors import GmvhError
from workbench.cli import main


def _one_clip_each(columns: list[list[float]]) -> tuple[np.ndarray, list[str]]:
    """Latents [M, l] with one clip per material m0..m{M-1} (columns: one list per dim)."""
    z = np.array(columns, dtype=float).T
    return z, [f"m{k}" for k in range(len(z))]


def test_a_pair_that_orders_nothing_ranks_after_every_scored_pair() -> None:
    """A pair whose score is undefined (NaN) comes last, never first."""
    sizes = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    # z0 and z1 are the same for every material (no direction orders them); z2 is the size
    z, mats = _one_clip_each([[1.0] * 6, [2.0] * 6, sizes])
    ranking = rank_axis_pairs(z, mats, dict(zip(mats, sizes, strict=True)), {})
    assert [(p.i, p.j) for p in ranking] == [(0, 2), (1, 2), (0, 1)]
    assert ranking[0].score == pytest.approx(1.0) and ranking[1].score == pytest.approx(1.0)
    assert math.isnan(ranking[-1].score)


def test_pairs_that_rank_nothing_stay_in_dimension_order() -> None:
    """With no score to sort by, the pairs are listed (0,1), (0,2), ... as the dims go."""
    rng = np.random.default_rng(3)
    z = rng.normal(size=(4, 4))
    mats = ["a", "a", "b", "b"]  # (two materials: nothing is ranked)
    ranking = rank_axis_pairs(z, mats, {"a": 1.0, "b": 2.0}, {})
    assert [(p.i, p.j) for p in ranking] == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]


def test_a_negative_pair_is_refused() -> None:
    """--pair -1,2 is not a pair of dims (it was taken as the last dim with dim 2)."""
    with pytest.raises(GmvhError, match=r"--pair -1,2 is not a pair of dims in 0\.\.3"):
        check_pair((-1, 2), 4)
    assert check_pair((3, 0), 4) == (0, 3)


def test_density_marks_of_a_material_not_in_the_latents_are_refused() -> None:
    """A density mark naming a material the latents lack is an error, as a size mark is."""
    z, mats = _one_clip_each([[0.0, 1.0, 2.0], [1.0, 0.0, 2.0]])
    with pytest.raises(GmvhError, match="density marks: unknown material.*ghost"):
        rank_axis_pairs(z, mats, {}, {"m0": 1.0, "m1": 2.0, "ghost": 3.0})


def test_four_ranked_materials_are_noted_as_few_and_five_are_not() -> None:
    """The 'few ranked materials' note holds up to FEW_RANKED (4) materials with a value."""
    names = [f"m{k}" for k in range(6)]
    four = unranked_notes(names, {n: float(k) for k, n in enumerate(names[:4])}, {})
    assert four[0].startswith("size: only 4 ranked materials have a size")
    five = unranked_notes(names, {n: float(k) for k, n in enumerate(names[:5])}, {})
    assert not any(n.startswith("size") for n in five)


def test_one_ranked_property_has_no_nothing_ranks_note() -> None:
    """'no property ranks the pairs' is said only when neither size nor density ranks."""
    names = [f"m{k}" for k in range(6)]
    notes = unranked_notes(names, {n: float(k) for k, n in enumerate(names)}, {})
    assert notes == [
        "density: 0 of the 6 ranked materials have a density (at least 3 are needed), "
        "so no pair is ranked by density"
    ]


def test_the_ranking_table_puts_each_value_under_its_column() -> None:
    """format_ranking's columns are size_rho, size_loo, dens_rho, dens_loo, score."""
    p = PairScore(0, 2, 0.1, 0.3, 0.2, math.nan, 0.5, [1.0, 0.0], [0.0, 1.0])
    table = format_ranking([p], p).splitlines()
    assert table[0].split() == ["pair", "size_rho", "size_loo", "dens_rho", "dens_loo", "score"]
    assert table[1].split() == ["*z0,z2", "+0.100", "+0.200", "+0.300", "-", "+0.500"]


def test_latents_and_material_names_of_other_lengths_are_refused() -> None:
    """Five names for six latents is an error that says so, not a ranking of shifted clips."""
    z = np.zeros((6, 3))
    with pytest.raises(GmvhError, match="5 material names for 6 latents"):
        rank_axis_pairs(z, ["a", "b", "c", "d", "e"], {}, {})


def test_a_latent_of_one_dimension_is_refused() -> None:
    """A pair needs two dims: latents [K, 1] are an error naming the shape."""
    with pytest.raises(GmvhError, match=r"latents must be \[clips, l >= 2\], got shape \(6, 1\)"):
        rank_axis_pairs(np.zeros((6, 1)), list("abcdef"), {}, {})


# --- gmvh embed: latents.csv and its per-material means, read_latents -------------------------


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def embedded(tiny_run: TinyRun, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the tiny run after `gmvh embed` (the shared run is left as it is)."""
    run = tmp_path_factory.mktemp("embedded") / "run"
    shutil.copytree(tiny_run.run, run)
    assert main(["embed", str(run)]) == 0
    return run


def test_by_material_rows_are_the_mean_and_count_of_each_materials_clips(embedded: Path) -> None:
    """latents_by_material.csv: n_clips and z are the count and mean of latents.csv's rows."""
    clips = _rows(embedded / "latents.csv")
    dims = [c for c in clips[0] if c.startswith("z")]
    by_mat = {r["material"]: r for r in _rows(embedded / "latents_by_material.csv")}
    assert set(by_mat) == set(MATERIALS)
    for name, row in by_mat.items():
        mine = np.array([[float(c[d]) for d in dims] for c in clips if c["material"] == name])
        assert int(row["n_clips"]) == len(mine) == CLIPS
        np.testing.assert_allclose([float(row[d]) for d in dims], mine.mean(axis=0),
                                   rtol=1e-4, atol=1e-5)  # fmt: skip
        assert row["kind"] == ("unseen" if name in UNSEEN else "seen")


def test_axis_pairs_json_names_its_projection(embedded: Path) -> None:
    """axis_pairs.json holds chosen, pairs and projection (docs/FORMAT.md)."""
    pairs = json.loads((embedded / "axis_pairs.json").read_text())
    assert {"chosen", "pairs", "projection"} <= set(pairs)
    assert "least-squares direction of value ranks" in pairs["projection"]


def test_out_never_replaces_a_users_file_where_its_means_would_go(
    embedded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--out X.csv refuses an X.by_material.csv that is not a by-material CSV gmvh wrote."""
    mine = tmp_path / "mine.by_material.csv"
    mine.write_text("my own notes\n")
    assert main(["embed", str(embedded), "--out", str(tmp_path / "mine.csv")]) == 2
    err = capsys.readouterr().err
    assert str(mine) in err and "exists and is not a latents CSV gmvh wrote" in err
    assert mine.read_text() == "my own notes\n" and not (tmp_path / "mine.csv").exists()


def _latents_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "latents.csv"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_latents_file_of_one_dimension_is_refused(tmp_path: Path) -> None:
    """read_latents needs two latent columns at least (a pair of axes)."""
    path = _latents_file(tmp_path, "clip,material,split,z0\nfine/c00,fine,train,0.5\n")
    with pytest.raises(GmvhError, match="two z at least") as info:
        read_latents(path)
    assert str(info.value).startswith(f"{path}: ")


def test_a_short_row_is_named_by_its_line_number(tmp_path: Path) -> None:
    """The field-count error gives the file's own line number (the header is line 1)."""
    text = "clip,material,split,z0,z1\nfine/c00,fine,train,0.5,1\nfine/c01,fine,train,0.5\n"
    with pytest.raises(GmvhError, match="line 3 has 4 fields, not the header's 5"):
        read_latents(_latents_file(tmp_path, text))


def test_blank_lines_in_a_latents_file_are_skipped(tmp_path: Path) -> None:
    """A blank line (a hand edit) is no clip: the rows around it are read as they are."""
    text = "clip,material,split,z0,z1\nfine/c00,fine,train,0.5,1\n\nnut/c01,nut,val,-2,3e-1\n\n"
    keys, mats, splits, z = read_latents(_latents_file(tmp_path, text))
    assert keys == ["fine/c00", "nut/c01"] and mats == ["fine", "nut"]
    assert splits == ["train", "val"]
    assert z.tolist() == [[0.5, 1.0], [-2.0, 0.3]]


def test_a_latent_that_is_not_finite_is_refused_naming_the_clip(tmp_path: Path) -> None:
    """read_latents refuses NaN or infinite latents, naming the clip."""
    text = "clip,material,split,z0,z1\nfine/c00,fine,train,0.5,1\nnut/c01,nut,val,inf,0\n"
    with pytest.raises(GmvhError, match="clip nut/c01: latent not finite"):
        read_latents(_latents_file(tmp_path, text))


# --- gmvh analyze: the summary over seeds, the density-only check -----------------------------


def test_summary_is_mean_population_sd_and_count_of_the_finite_seeds() -> None:
    """summarize: [mean, population sd, n] over the seeds whose value is a number."""
    from gmvh_core.analysis.analyze import METRICS, summarize

    def seed_run(v: float) -> dict[str, float]:
        return dict.fromkeys(METRICS, v)

    out = summarize({"trained": [seed_run(1.0), seed_run(math.nan), seed_run(3.0)],
                     "chance": [seed_run(math.nan)]})  # fmt: skip
    assert out["trained"]["all_size_rho"] == [2.0, 1.0, 2]  # sd of 1, 3 (not 1.414)
    assert out["chance"]["all_size_rho"][2] == 0
    assert all(math.isnan(v) for v in out["chance"]["all_size_rho"][:2])


def test_nearest_centroid_accuracy_leaves_each_clip_out_of_its_centroid() -> None:
    """The density-only check scores each clip against centroids made without it (a lone
    clip's material has none)."""
    from gmvh_core.analysis.analyze import _centroid_accuracy

    z = np.array([[0.0], [1.0], [4.0], [10.0], [100.0]])
    mats = np.array(["a", "a", "b", "b", "c"])
    # by hand: 0 -> a (1 | 7 | 100), 1 -> a, 4 -> a (0.5 | 10) wrong, 10 -> b (4), 100 -> b
    # (c has no other clip) wrong
    assert _centroid_accuracy(z, mats) == pytest.approx(3 / 5)


# --- the study report ------------------------------------------------------------------------


def test_classifier_epochs_and_input_say_what_happened() -> None:
    """REPORT.md's classifier line: why training stopped, and how its force was scaled."""
    from gmvh_core.report import classifier_epochs, classifier_input_text

    assert classifier_epochs({"epochs": 7, "stopped_early": True}) == (
        "7 epochs (stopped by validation)"
    )
    assert classifier_epochs({"epochs": 30, "stopped_early": False}) == "30 epochs (the cap)"
    # (null: the run's history.json was gone; it read "None epochs (the cap)")
    assert classifier_epochs({"epochs": None}) == "an unrecorded number of epochs"
    assert classifier_input_text({"force_norm": "dataset", "branch_norm": False}) == (
        "force scaled over the data set, no branch norms"
    )
    assert classifier_input_text({"force_norm": "clip", "branch_norm": True}) == (
        "force scaled per clip, branch norms"
    )


def test_estimates_table_gives_each_interval_low_then_high() -> None:
    """The estimates table writes value [lo, hi] from the estimate's extra [value, lo, hi]."""
    from gmvh_core.report import estimates_section

    estimate = {"extra": {"size_mm": [2.0, 1.5, 2.75], "density_video_kg_m3": [900.0, None, 1e3]},
                "ood": False, "nearest": []}  # fmt: skip
    table = "\n".join(estimates_section({"pea-c00": {"estimate": estimate, "command": "x"}}, None))
    assert "| 2 [1.5, 2.75] |" in table and "| 900 [n/a, 1e+03] |" in table


def test_stage_timings_give_runs_and_interrupted_runs_in_their_columns() -> None:
    """timing_section: runs, then interrupted runs (0 when none were)."""
    from gmvh_core.report import timing_section

    train = {"seconds_total": 9.5, "seconds_last": 2.0, "runs": 3, "interrupted_runs": 1}
    embed = {"seconds_total": 1.0, "seconds_last": 1.0, "runs": 1}
    state = {"stages": {"train": train, "embed": embed}}
    rows = [r for r in timing_section(state) if r.startswith("| train") or r.startswith("| embed")]
    assert rows[0].startswith("| train | 9.5 | 2.0 | 3 | 1 |")
    assert rows[1].startswith("| embed | 1.0 | 1.0 | 1 | 0 |")


def test_a_moved_studys_config_reads_as_the_same_source(tmp_path: Path) -> None:
    """REPORT.md's digest of run/config.json leaves out its folders (a moved study's
    `train --resume` repoints them), not its settings."""
    from gmvh_core.report import _config_less_places

    here, moved, other = (tmp_path / n for n in ("a.json", "b.json", "c.json"))
    here.write_text(json.dumps({"data": "/x/data", "tracks": "/x/t", "lr": 0.001}))
    moved.write_text(json.dumps({"data": "/y/data", "tracks": "/y/t", "lr": 0.001}))
    other.write_text(json.dumps({"data": "/x/data", "tracks": "/x/t", "lr": 0.01}))
    assert _config_less_places(here) == _config_less_places(moved)
    assert _config_less_places(here) != _config_less_places(other)


def test_a_report_names_the_commit_of_its_numbers() -> None:
    """made_by: a paragraph naming the JSON's git commit; nothing without provenance."""
    from gmvh_core.report import made_by

    assert made_by({"provenance": {"git_commit": "abc1234"}}) == [
        "Made by gmvh at commit `abc1234`.",
        "",
    ]
    assert made_by({}) == [] and made_by({"provenance": None}) == []
    dirty = {"git_commit": "abc1234+dirty", "git_diff": "sha256:0123456789abcdef"}
    assert made_by({"provenance": dirty})[0] == (
        "Made by gmvh at commit `abc1234+dirty` "
        "(its uncommitted changes: `sha256:0123456789abcdef`)."
    )
