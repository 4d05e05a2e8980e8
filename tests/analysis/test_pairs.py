"""rank_axis_pairs on constructed latents with a known best pair."""

import math

import numpy as np
import pytest

from gmvh_core.analysis.pairs import (
    choose_pair,
    class_values,
    format_ranking,
    parse_pair,
    rank_axis_pairs,
    unranked_notes,
)
from gmvh_core.errors import GmvhError


def _latents(seed: int = 0) -> tuple[np.ndarray, list[str], dict, dict]:
    """6 materials; size lies along z1 + z3, density along z1 - z3; z0, z2 are noise."""
    rng = np.random.default_rng(seed)
    sizes = {f"m{k}": float(k) for k in range(6)}
    dens = {f"m{k}": float(v) for k, v in enumerate([3, 0, 4, 1, 5, 2])}
    rows, mats = [], []
    for name in sizes:
        s, d = sizes[name], dens[name]
        for _ in range(10):
            z = rng.normal(0, 0.05, 4) + np.array([0, (s + d) / 2, 0, (s - d) / 2])
            z[[0, 2]] = rng.normal(0, 1, 2)
            rows.append(z)
            mats.append(name)
    return np.array(rows), mats, sizes, dens


def test_best_pair_is_the_constructed_one() -> None:
    z, mats, sizes, dens = _latents()
    ranking = rank_axis_pairs(z, mats, sizes, dens)
    assert len(ranking) == 6  # all pairs of 4 dims
    best = ranking[0]
    assert (best.i, best.j) == (1, 3)
    assert best.size_rho == pytest.approx(1.0)
    assert best.density_rho == pytest.approx(1.0)
    # the size direction in the (1, 3) plane is the diagonal (1, 1) / sqrt 2
    assert np.allclose(best.size_dir, [math.sqrt(0.5), math.sqrt(0.5)], atol=0.05)
    assert all(ranking[k].score >= ranking[k + 1].score for k in range(5))
    assert ranking[-1].score < 0.9


def test_override_and_table() -> None:
    z, mats, sizes, dens = _latents()
    ranking = rank_axis_pairs(z, mats, sizes, dens)
    chosen = choose_pair(ranking, parse_pair("2,0"), 4)
    assert (chosen.i, chosen.j) == (0, 2)
    assert "*z0,z2" in format_ranking(ranking, chosen)
    with pytest.raises(GmvhError, match="not a pair"):
        choose_pair(ranking, (1, 4), 4)
    with pytest.raises(GmvhError, match="I,J"):
        parse_pair("1;2")


def test_size_only_marks_and_json_leaves_out_nan() -> None:
    z, mats, sizes, _ = _latents()
    ranking = rank_axis_pairs(z, mats, sizes, {})
    assert math.isnan(ranking[0].density_rho)
    assert ranking[0].score == ranking[0].size_loo
    assert "density_rho" not in ranking[0].to_json()


def test_bad_marks() -> None:
    z, mats, sizes, dens = _latents()
    with pytest.raises(GmvhError, match="unknown material.*ghost"):
        rank_axis_pairs(z, mats, {**sizes, "ghost": 1.0}, dens)
    # two materials (a run with two seen ones) rank no pair, and the notes say why
    two = {m: sizes[m] for m in ("m0", "m1")}
    ranking = rank_axis_pairs(z[:20], mats[:20], two, {m: dens[m] for m in two})
    assert len(ranking) == 6 and all(math.isnan(p.score) for p in ranking)
    assert [(p.i, p.j) for p in ranking][0] == (0, 1)
    notes = unranked_notes(mats[:20], two, {})
    assert notes[0].startswith("size: 2 of the 2 ranked materials") and len(notes) == 3
    three = {m: sizes[m] for m in ("m0", "m1", "m2")}  # (ranked, but every rho is +-1 or 0.5)
    notes = unranked_notes(mats[:30], three, {m: dens[m] for m in mats[:30]})
    assert notes[0].startswith("size: only 3 ranked materials have a size") and "tie" in notes[0]
    assert len(notes) == 2 and not any("no property ranks" in n for n in notes)  # (both rank)
    with pytest.raises(GmvhError, match="not one of"):
        class_values({"m0": "huge"}, "size")
    assert class_values({"a": "small", "b": "large"}, "size") == {"a": 0.0, "b": 2.0}


def test_leave_one_out_rho_of_chance_latents_is_not_pulled_negative() -> None:
    """Each fold ranks the other materials only: ranks among all would leak the held-out
    material's rank through the others' mean (about -0.26 on average here)."""
    from gmvh_core.analysis.pairs import _loo_rho

    rng = np.random.default_rng(0)
    rhos = [_loo_rho(rng.normal(size=(15, 2)), rng.permutation(15).astype(float))
            for _ in range(400)]  # fmt: skip
    assert np.mean(rhos) > -0.13  # what is left is the small bias of any leave-one-out fit


def test_leave_one_out_rho_of_chance_latents_is_not_pulled_positive() -> None:
    """Each fold fits on the other materials only: a fold that also fits on the held-out one
    predicts it in-sample, and chance latents then sort their materials (about +0.33 on
    average here, where the real leave-one-out gives about -0.06)."""
    from gmvh_core.analysis.pairs import _loo_rho

    rng = np.random.default_rng(0)
    rhos = [_loo_rho(rng.normal(size=(15, 2)), rng.permutation(15).astype(float))
            for _ in range(400)]  # fmt: skip
    assert abs(np.mean(rhos)) < 0.13


def test_a_pair_whose_held_out_predictions_run_backwards_ranks_last() -> None:
    """The score is the signed mean of the leave-one-out rhos: a pair whose held-out
    predictions anti-correlate with the truth (rho -1) ranked first when the score took their
    absolute values."""
    sizes = {f"m{k}": float(k) for k in range(6)}
    # (z0, z1): each material's rank, fit on the other five, comes out in reverse order
    anti = [[-1, 0], [0, 1], [0, 0], [1, 0], [-2, -1], [-2, 2]]
    # (z2, z3): size along z2 with a wobble on z3 (an order leave-one-out keeps, nearly)
    good = [[0, 0], [2, 1], [1, -1], [3, 0], [4, 1], [5, -1]]
    z = np.hstack([np.array(anti, float), np.array(good, float)])  # one clip per material
    ranking = rank_axis_pairs(z, list(sizes), sizes, {})
    assert [(p.i, p.j) for p in ranking][0] == (2, 3)
    last = ranking[-1]
    assert (last.i, last.j) == (0, 1)
    assert last.size_loo == pytest.approx(-1.0) and last.score == pytest.approx(-1.0)
    assert all(p.score == p.size_loo for p in ranking)  # (size only: the score is its rho)
