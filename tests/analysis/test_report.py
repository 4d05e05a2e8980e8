"""The property-estimation report's cells."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gmvh_core.analysis.report import _ms


def test_a_cell_of_one_value_shows_no_spread() -> None:
    """A method with no seed (PCA of the tracks) read "± 0.000", as if its seeds agreed."""
    assert _ms([0.9, 0.0, 1]) == "0.900 (n=1)"
    assert _ms([0.9, 0.05, 3]) == "0.900 ± 0.050 (n=3)"
    assert _ms([math.nan, math.nan, 0]) == "n/a"


def test_a_lomo_cell_without_a_value_reads_n_a_alone() -> None:
    """A leave-one-material-out cell that no seed gave a value printed "n/a ± n/a"."""
    from gmvh_core.analysis.report import LOMO_PROPS, _lomo_table

    props = {p: {"mean": 0.8, "std": 0.05} for p in LOMO_PROPS}
    props["density_force_tracks"] = {"mean": None, "std": None}
    lomo = {"materials": ["a", "b", "c", "d"], "seeds": [0, 1], "methods": {"trained": props}}
    row = _lomo_table(lomo)[-1]
    assert row.startswith("| trained | 0.800 ± 0.050 | 0.800 ± 0.050 |")
    assert "| n/a |" in row and "n/a ±" not in row


def test_the_in_sample_ood_note_is_true_for_few_and_many_clips() -> None:
    """The note said in-sample rates were "near alpha by construction" (0 with 12 clips) and,
    below it, that "with few clips" a clip "cannot flag" itself (1 of 50 was flagged): the
    share the split-conformal threshold flags in its own sample is set by alpha and n."""
    from gmvh_core.analysis.ood import conformal_threshold
    from gmvh_core.analysis.report import properties_markdown

    alpha = 0.05
    for n in (12, 38, 39, 50, 200):
        scores = np.arange(n, dtype=float)
        thr, _ = conformal_threshold(scores, alpha)
        flagged = int((scores > thr).sum())
        assert (flagged == 0) == (n < 2 / alpha - 1), n
        if n >= 200:
            assert abs(flagged / n - alpha) < 0.01
    own = {"flag_rate": {}, "threshold": 1.0, "heldout_loo": {"video": [1, 12]}}
    res = {"run": "R", "seeds": 1, "summary": {}, "density_only": [], "ood_own": own}
    text = properties_markdown(res)
    assert "0 with fewer than 2/alpha - 1 of them and near alpha with many" in text
    assert "set by alpha and their number, not measured): video alone 1 of 12." in text
    assert "cannot flag it" not in text and "near alpha by construction" not in text


def test_a_table_of_estimates_says_what_its_intervals_leave_out() -> None:
    """With 2 seen materials the intervals are latent noise alone (20 times narrower than the
    clips' spread in a review's run): one video's report said so, the table and CSV did not."""
    from gmvh_core.analysis.estimate import SUMMARY_COLUMNS, format_summary, summary_row

    note = "with 2 seen materials the intervals hold the latent noise, not the calibration's"
    iv = {"value": 0.9, "lo": 0.89, "hi": 0.91, "relative": 0.5, "unit": "log_mm"}
    rep = {"video": "v.mp4", "clip": "a/c00", "size": iv, "ood": False, "nearest": [],
           "interval_note": note, "extra": {}}  # fmt: skip
    assert summary_row(rep)["interval_note"] == note and "interval_note" in SUMMARY_COLUMNS
    assert format_summary([rep, {**rep, "clip": "a/c01"}]).endswith(f"\nnote: {note}")
    assert "note:" not in format_summary([{**rep, "interval_note": None}])


def test_no_size_is_said_for_what_it_lacks() -> None:
    """Four seen materials of one size were said to be too few ("4 seen material(s) with a
    known size in the calibration, at least 2 needed")."""
    from gmvh_core.analysis.estimate import unknown_note

    same = unknown_note("size", {m: 1.2 for m in "abcd"}, 2)
    assert same.startswith("the 4 seen materials with a known size all have the same size")
    few = unknown_note("density", {"a": 6.5}, 2)
    assert few.startswith("1 seen material(s) with a known density in the calibration, at least 2")


def test_the_force_law_note_says_which_form_was_asked() -> None:
    """With `--force-form latent` properties.md said every method used the form of the
    smallest error, beside a seed whose listed errors put another first (QA sweep)."""
    from gmvh_core.analysis.report import _force_law_note

    seed = {"force_form": "latent", "force_cv_rmse": {"size": 0.2, "latent": 0.5}}
    res: dict[str, Any] = {"per_seed": {"trained": [seed]}, "calibration": {"force_form": "latent"}}
    text = " ".join(_force_law_note(res))
    assert "is the latent form, as `gmvh analyze --force-form latent` asked" in text
    assert "smallest" not in text and "seed 0: latent (" in text
    res["calibration"]["force_form"] = "auto"
    assert "the one with the smallest leave-one-seen-material-out error" in _force_law_note(res)[0]
