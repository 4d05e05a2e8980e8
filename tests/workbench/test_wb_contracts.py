"""Contracts of the saved session, the controller, the run's sources and the export that the
other workbench tests leave open: each test names the one it checks."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from wb_helpers import make_bench, other_recordings

from gmvh_core.errors import GmvhError
from workbench import state as S
from workbench.demo_data import DemoRun
from workbench.export import export
from workbench.sources import (
    PairScore,
    load_run_data,
    rank_axis_pairs,
    read_axis_pairs,
    read_latents,
)

ROI_MESSAGE = "needs x, y >= 0 and w, h > 0"


def _write(folder: Path, name: str, d: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    path.write_text(json.dumps(d))
    return path


# ---- the session file ----------------------------------------------------------------------
@pytest.mark.parametrize("roi", [[0, -1, 3, 4], [-2, 0, 3, 4], [0, 0, 0, 4], [0, 0, 3, 0]])
def test_a_saved_roi_off_the_frame_or_without_area_is_refused(tmp_path: Path, roi: list) -> None:
    """A session file's ROI needs x, y >= 0 and w, h > 0, each side checked."""
    path = _write(tmp_path, "bad", {"schema_version": 1, "run": "/r", "rois": {"a/b": roi}})
    with pytest.raises(GmvhError, match=ROI_MESSAGE) as err:
        S.load_session(tmp_path, "bad")
    assert str(path) in str(err.value)


def test_a_retracked_name_with_a_trailing_newline_is_refused(tmp_path: Path) -> None:
    """Only the exact `tracks/<16 hex>.npz` name is read as a re-tracking (no trailing newline)."""
    good = "tracks/0123456789abcdef.npz"
    base = {"schema_version": 2, "run": "/r"}
    assert S.Session.from_json({**base, "retracked": {"a/b": good}}, tmp_path).retracked
    with pytest.raises(GmvhError, match="not a file name the workbench writes"):
        S.Session.from_json({**base, "retracked": {"a/b": good + "\n"}}, tmp_path / "s.json")


def test_a_mark_set_back_to_unmarked_is_saved_and_read(demo: DemoRun, tmp_path: Path) -> None:
    """'unmarked' is a class a mark may take (the panel's way to clear one), in file and state."""
    state, _, _ = make_bench(demo.run, tmp_path, "clear")
    state.set_size_class("millet", "unmarked")
    state.set_density_class("millet", "unmarked")
    saved = json.loads((tmp_path / "clear.json").read_text())
    assert saved["size_class"] == {"millet": "unmarked"}
    assert saved["density_class"] == {"millet": "unmarked"}
    again = S.load_session(tmp_path, "clear")
    assert again.size_class == {"millet": "unmarked"}


def test_session_names_are_64_characters_at_most(tmp_path: Path) -> None:
    """A session name of 64 characters is taken, one of 65 is refused (docs: 64 at most)."""
    assert S.session_path(tmp_path, "a" * 64) == tmp_path / f"{'a' * 64}.json"
    with pytest.raises(GmvhError, match="64 at most"):
        S.session_path(tmp_path, "a" * 65)


def test_an_axis_pair_of_three_dims_is_refused(tmp_path: Path) -> None:
    """A session's axis_pair is exactly two dims: [0, 1, 2] is named as wrong."""
    _write(tmp_path, "three", {"schema_version": 1, "run": "/r", "axis_pair": [0, 1, 2]})
    with pytest.raises(GmvhError, match=r"'axis_pair' must be two different dims"):
        S.load_session(tmp_path, "three")


# ---- the state against its run ------------------------------------------------------------
def test_the_filter_keeps_its_material_only_not_one_of_a_longer_name(tmp_path: Path) -> None:
    """Filtering on `sand` shows sand's clips, not those of `sand_fine`."""
    keys = ["sand/clip000", "sand_fine/clip000", "sand/clip001"]
    dataset = SimpleNamespace(
        clips=[SimpleNamespace(key=k) for k in keys], materials=["sand", "sand_fine"], root=tmp_path
    )
    run = SimpleNamespace(dataset=dataset, latents=None)
    state = S.WorkbenchState(S.Session(run="/r"), "f", tmp_path, run, autosave=False)
    state.set_filter("sand")
    assert state.clip_keys() == ["sand/clip000", "sand/clip001"]


def test_a_filter_of_a_material_not_in_the_data_set_is_refused(
    demo: DemoRun, tmp_path: Path
) -> None:
    """set_filter names a material the data set lacks, and the saved filter stays as it was."""
    state, _, _ = make_bench(demo.run, tmp_path, "flt")
    with pytest.raises(GmvhError, match="no material 'gravel' in the data set"):
        state.set_filter("gravel")
    assert state.session.material_filter is None
    assert (
        not (tmp_path / "flt.json").exists()
        or S.load_session(tmp_path, "flt").material_filter is None
    )


@pytest.mark.parametrize("pair", [(1, 1), (4, 0), (0, -1)])
def test_an_axis_pair_outside_the_latent_or_of_one_dim_is_refused(
    demo: DemoRun, tmp_path: Path, pair: tuple[int, int]
) -> None:
    """set_axis_pair takes two different dims below the latent's 4, either place checked."""
    state, _, _ = make_bench(demo.run, tmp_path)
    with pytest.raises(GmvhError, match="must be two different dims below 4"):
        state.set_axis_pair(*pair)
    assert state.axis_pair == (0, 1)


def test_rois_and_density_marks_of_several_clips_are_all_kept(
    demo: DemoRun, tmp_path: Path
) -> None:
    """An ROI or density mark of one clip/material keeps the others' in the saved file."""
    state, _, _ = make_bench(demo.run, tmp_path, "many")
    a, b = demo.keys[0], demo.keys[-1]
    state.set_roi(a, [10, 10, 40, 30])
    state.set_roi(b, [0, 0, 20, 20])
    state.set_density_class("millet", "heavy")
    state.set_density_class("macaroni", "medium")
    saved = json.loads((tmp_path / "many.json").read_text())
    assert saved["rois"] == {a: [10, 10, 40, 30], b: [0, 0, 20, 20]}
    assert saved["density_class"] == {"millet": "heavy", "macaroni": "medium"}


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"axis_pair": [0, 4]}, "axis_pair [0, 4] is outside the run's 4-D latent"),
        (
            {"schema_version": 2, "retracked": {"gravel/clip000": "tracks/0123456789abcdef.npz"}},
            "re-trackings of clips not in the data set: gravel/clip000",
        ),
    ],
)
def test_a_session_that_does_not_fit_the_run_is_refused_on_load(
    demo: DemoRun, tmp_path: Path, values: dict, message: str
) -> None:
    """Load names an axis pair just past the latent and a re-tracking of a clip it lacks."""
    state, _, _ = make_bench(demo.run, tmp_path)
    path = _write(tmp_path, "bad", {"schema_version": 1, "run": str(demo.run), **values})
    with pytest.raises(GmvhError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
        state.load("bad")
    assert str(path) in str(err.value) and state.name == "test"


def test_a_density_mark_alone_reranks_by_the_marks(demo: DemoRun, tmp_path: Path) -> None:
    """A seen material's density mark unlike the catalog's ranks the axis pairs by the marks."""
    state, bench, _ = make_bench(demo.run, tmp_path)
    assert bench.ranked_by == "run"
    state.set_density_class("millet", "heavy")  # (the catalog: medium)
    assert state.marks_differ() and bench.ranked_by == "marks"


# ---- the run's sources ---------------------------------------------------------------------
def test_pair_scores_round_trip_through_axis_pairs_json(tmp_path: Path) -> None:
    """PairScore.to_json writes every score and read_axis_pairs reads each back in its place."""
    pair = PairScore(1, 3, 0.5, -0.25, 0.125, 0.75, -0.5)
    path = tmp_path / "axis_pairs.json"
    path.write_text(json.dumps({"pairs": [pair.to_json()]}))
    written = json.loads(path.read_text())["pairs"][0]
    assert written == {"i": 1, "j": 3, "size_rho": 0.5, "density_rho": -0.25, "score": 0.125,
                       "size_loo": 0.75, "density_loo": -0.5}  # fmt: skip
    assert read_axis_pairs(path) == [pair]


def test_held_out_clips_latents_do_not_move_the_ranking(demo: DemoRun) -> None:
    """rank_axis_pairs reads the seen rows only: the unseen clips' latents change no score."""
    from workbench.demo_data import DEMO_MATERIALS

    table = read_latents(demo.run / "latents.csv")
    before = rank_axis_pairs(table, DEMO_MATERIALS)
    unseen = [k for k, part in enumerate(table.splits) if part == "unseen"]
    assert unseen
    table.z[unseen] = np.random.default_rng(1).normal(0, 50, (len(unseen), table.dim))
    assert rank_axis_pairs(table, DEMO_MATERIALS) == before


def test_embedded_latents_of_another_dimension_are_left_out(demo: DemoRun, tmp_path: Path) -> None:
    """RUN/latents_<DATA>.csv of 3-D latents beside a 4-D run is left out, with a warning."""

    phone = other_recordings(demo.data, tmp_path / "phone")
    keys = json.loads((demo.run / "split.json").read_text())["train"][:2]
    rows = [f"{k},{k.split('/')[0]},external,0.5,0.5,0.5" for k in keys]
    path = demo.run / "latents_phone.csv"
    path.write_text("clip,material,split,z0,z1,z2\n" + "\n".join(rows) + "\n")
    shown = load_run_data(demo.run, data=phone, with_model=False)
    assert shown.latents is not None and "external" not in shown.latents.splits
    assert f"{path}: 3-D latents, not the run's 4-D: left out" in shown.warnings


# ---- the controller ------------------------------------------------------------------------
def test_the_clip_facts_give_the_force_fits_mean_squared_error(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The panel's clip facts say the fit's MSE: mean of squared differences (5/3 here)."""
    _, bench, _ = make_bench(demo.run, tmp_path)
    key = bench.current_key()
    fit = (np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.0, 0.0]))
    monkeypatch.setattr(bench, "fit_of", lambda *_: (fit, None))
    bench.log_tracks(key)
    assert "force MSE 1.6667 (normalized)" in bench.clip_facts[key]


# ---- the export ----------------------------------------------------------------------------
def test_an_export_never_replaces_a_users_session_json(demo: DemoRun, tmp_path: Path) -> None:
    """A folder holding the user's own session.json (no earlier export) is refused, kept."""
    _, bench, _ = make_bench(demo.run, tmp_path / "s")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "session.json").write_text("my session")
    from workbench.export import check_export_folder

    with pytest.raises(GmvhError, match="would replace your session.json"):
        check_export_folder(mine, tmp_path / "s", demo.run)
    assert (mine / "session.json").read_text() == "my session"
    del bench


def test_export_folders_that_fail_late_are_refused_first(
    demo: DemoRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A dangling link ("File exists") and a folder that takes no file (its hidden temporary
    folder named) failed after the run and model were loaded; `~` typed in the panel made a
    folder named `~` (found by a QA sweep)."""
    import gmvh_core.io as gio
    from workbench.export import check_export_folder, export

    sessions = tmp_path / "s"
    link = tmp_path / "dangl"
    link.symlink_to(tmp_path / "nowhere")
    with pytest.raises(GmvhError, match=f"is a symlink to {tmp_path / 'nowhere'}, which is not"):
        check_export_folder(link, sessions, demo.run)
    shut = tmp_path / "shut"
    shut.mkdir()
    real = gio._probe
    monkeypatch.setattr(gio, "_probe", lambda d: PermissionError(1, "Operation not permitted")
                        if Path(d) == shut else real(d))  # fmt: skip
    with pytest.raises(GmvhError, match=f"cannot write in {shut} \\(Operation not permitted"):
        check_export_folder(shut, sessions, demo.run)
    with pytest.raises(GmvhError, match="cannot write in"):  # (not there yet: its parent's)
        check_export_folder(shut / "new", sessions, demo.run)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    _, bench, _ = make_bench(demo.run, sessions)
    check_export_folder(Path("~/exports/x"), sessions, demo.run)
    assert export(bench, "~/exports/x") == tmp_path / "home" / "exports" / "x"
    assert (tmp_path / "home" / "exports" / "x" / "report.md").is_file()
    assert not (tmp_path / "~").exists()


def test_the_report_lists_the_data_sets_materials_and_says_the_marks_ranking(
    demo: DemoRun, tmp_path: Path
) -> None:
    """The report's class table holds the data set's materials only (a mark of an absent one is
    said among the warnings) and names the marks as what ranked the axis pairs."""
    sessions = tmp_path / "s"
    state, bench, _ = make_bench(demo.run, sessions)
    S.save_session(sessions, "absent", S.Session(run=str(demo.run), size_class={"gravel": "small"}))
    state.load("absent")
    state.set_size_class("millet", "large")  # (the catalog: small)
    assert bench.ranked_by == "marks"
    report = (export(bench, tmp_path / "out") / "report.md").read_text()
    table = report.split("## Class marks")[1].split("## Notes")[0]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert [r.split(" | ")[0].strip("| ").split(" ")[0] for r in rows[1:]] == sorted(
        ["millet", "coffee_bean", "cat_litter", "macaroni"]
    )
    assert "class marks for materials not in the data set: gravel" in report
    assert "Axis pairs ranked by the class marks (the session's over the catalog's)" in report
