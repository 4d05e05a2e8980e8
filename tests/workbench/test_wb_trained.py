"""End to end on a really trained (tiny) run: live stream of training, predicted force logged."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from test_wb_log import workbench_args
from wb_helpers import read_rrd

from gmvh_core.analysis.embed import run_embed
from gmvh_core.learn.config import make_config
from gmvh_core.learn.train import train_run
from workbench import log as L
from workbench.demo_data import write_demo_run
from workbench.live import TrainingStreamer


@dataclass
class Trained:
    run: Path
    stream: Path
    epochs: int


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    root = tmp_path_factory.mktemp("trained")
    demo = write_demo_run(root, clips_per_material=4)  # 2 training clips each: a calibration
    cfg = make_config("tiny", data=str(demo.data), tracks=str(demo.tracks), unseen=["macaroni"])
    streamer = TrainingStreamer(save=root / "train.rrd", unseen={"macaroni"})
    run = train_run(cfg, root / "trained", [streamer])
    streamer.close()
    run_embed(run)
    return Trained(run=run, stream=root / "train.rrd", epochs=streamer.epochs)


def test_training_stream_has_every_epoch(trained: Trained) -> None:
    ents = read_rrd(trained.stream)
    assert trained.epochs >= 1
    assert ents[f"{L.LOSS}/train"].instances["Scalars:scalars"] == trained.epochs
    assert ents[f"{L.LOSS}/val"].instances["Scalars:scalars"] == trained.epochs
    assert ents[L.LATENT_CLIPS].rows == trained.epochs
    assert L.EPOCH in ents[L.LATENT_CLIPS].timelines


def test_workbench_logs_the_predicted_force(trained: Trained, tmp_path: Path) -> None:
    out = tmp_path / "trained.rrd"
    args = workbench_args(
        str(trained.run), "--headless", "--save", str(out), "--sessions-dir", str(tmp_path / "s")
    )
    assert args.func(args) == 0
    ents = read_rrd(out)
    n = make_config("tiny").force_samples
    assert ents[L.FIT_PRED].instances["Scalars:scalars"] == n
    assert ents[L.FIT_TRUE].instances["Scalars:scalars"] == n
    assert {L.FRAME, L.TIME} <= ents[L.FIT_PRED].timelines
    # the curves are the model's prediction and the clip's own phase force, not one twice
    from wb_helpers import make_bench

    _, bench, _ = make_bench(trained.run, tmp_path / "s", with_model=True)
    key = bench.current_key()
    fit, why = bench.fit_of(key, bench.tracks_of(key))
    assert fit is not None, why
    true, predicted = fit
    np.testing.assert_allclose(ents[L.FIT_TRUE].scalars(), true, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ents[L.FIT_PRED].scalars(), predicted, rtol=1e-5, atol=1e-6)
    assert np.abs(true - predicted).max() > 1e-3
    # the panel's clip line says its split and this fit's MSE (only the export's report did)
    mse = float(np.mean((true - predicted) ** 2))
    part = next(n for n in ("train", "val", "test", "unseen") if key in bench.run.split[n])
    assert bench.clip_facts[key] == f"split: {part}; force MSE {mse:.4f} (normalized)"
    clips = len((trained.run / "latents.csv").read_text().splitlines()) - 1  # from embed
    assert clips == 16 and ents[L.LATENT_CLIPS].instances["Points2D:positions"] == clips


def test_retracked_with_another_grid_gives_no_prediction(trained: Trained, tmp_path: Path) -> None:
    """Tracks of another shape than the model takes: a logged reason, no predicted curve."""
    from wb_helpers import make_bench

    from gmvh_core.tracking.config import preset
    from gmvh_core.tracking.core import track_clip

    _, bench, _ = make_bench(trained.run, tmp_path / "s", with_model=True)
    key = bench.current_key()
    bench.tracks[key] = track_clip(bench.run.clip(key), preset("tiny").with_(grid_cols=3))
    fit, why = bench.fit_of(key, bench.tracks[key])
    assert fit is None and why is not None and "does not fit this run's model" in why
    bench.show_clip()  # the panel's clip note says so (it was only a log line)
    assert bench.clip_notes[key] == why
    original = bench.run.load_tracks(bench.run.clip(key))
    assert original is not None and bench.fit_of(key, original)[0] is not None


def test_tracks_of_another_step_time_are_said_beside_their_prediction(
    trained: Trained, tmp_path: Path
) -> None:
    """The predicted force of tracks of frame stride 2, for a run trained on stride 1, was
    drawn with no word."""
    from dataclasses import replace

    from wb_helpers import make_bench

    _, bench, _ = make_bench(trained.run, tmp_path / "s", with_model=True)
    key = bench.current_key()
    original = bench.run.load_tracks(bench.run.clip(key))
    assert original is not None
    bench.tracks[key] = original
    bench.show_clip()
    assert "tracked steps span" not in bench.clip_notes.get(key, "")
    assert "(normalized, from the re-tracking shown)" in bench.clip_facts[key]  # (unlabelled)
    from workbench.export import latent_map_figure  # (the live map drew the re-tracked place,
    # the exported PNG did not)

    labels = [str(c.get_label()) for c in latent_map_figure(bench).axes[0].collections]
    assert "re-tracked here" in labels
    first = int(original.frame_index[0])
    stride2 = first + 2 * (original.frame_index - first)
    bench.tracks[key] = replace(original, frame_index=stride2.astype(original.frame_index.dtype))
    assert bench.fit_of(key, bench.tracks[key])[0] is not None  # (the shape fits the model)
    bench.show_clip()
    fps = bench.run.clip(key).meta.fps
    assert (f"its tracked steps span {2e3 / fps:.1f} ms of the drag, the run's training tracks' "
            f"{1e3 / fps:.1f} ms") in bench.clip_notes[key]  # fmt: skip


def test_a_retracked_clip_is_drawn_where_its_new_tracks_put_it(
    trained: Trained, tmp_path: Path
) -> None:
    """A re-tracking left the clip's point where the tracks folder's tracks had put it. Its new
    latent is drawn with an arrow from there: encoded and normalized as `gmvh embed` does, so
    that the tracks folder's own tracks, given as a re-tracking, land on the clip's point."""
    from wb_helpers import make_bench

    from gmvh_core.tracking.core import track_clip

    _, bench, mems = make_bench(trained.run, tmp_path / "s", with_model=True)
    key = bench.current_key()
    ents = mems.read_last(tmp_path / "none.rrd")
    assert "Points2D:positions" not in ents[L.LATENT_MOVED].last  # (none re-tracked: cleared)
    original = bench.run.load_tracks(bench.run.clip(key))
    assert original is not None
    bench.tracks[key] = original  # the same tracks as a re-tracking: the same place
    bench.show_clip()
    ents = mems.read_last(tmp_path / "same.rrd")
    at = np.array(list(ents[L.LATENT_MOVED].last["Points2D:positions"]), dtype=float)
    table = bench.run.latents
    assert table is not None
    i, j = bench.state.axis_pair
    zn = table.z
    row = table.keys.index(key)
    np.testing.assert_allclose(at, [[zn[row, i], -zn[row, j]]], atol=1e-4)
    assert list(ents[L.LATENT_MOVED].last["Points2D:labels"]) == [f"{key} re-tracked"]
    as_tracked = bench._track_config(key, "as tracked")  # (the grid and steps the model takes)
    bench.tracks[key] = track_clip(bench.run.clip(key), as_tracked, roi=(10, 10, 120, 90))
    bench.show_clip()
    ents = mems.read_last(tmp_path / "moved.rrd")
    to = np.array(list(ents[L.LATENT_MOVED].last["Points2D:positions"]), dtype=float)
    origin = np.array(list(ents[L.LATENT_MOVES].last["Arrows2D:origins"]), dtype=float)
    vector = np.array(list(ents[L.LATENT_MOVES].last["Arrows2D:vectors"]), dtype=float)
    np.testing.assert_allclose(origin, at, atol=1e-4)
    np.testing.assert_allclose(origin + vector, to, atol=1e-4)
    assert np.abs(to - at).max() > 1e-3  # (another ROI: another latent)
    bench.tracks.clear()  # back to the tracks folder's: the marker goes
    bench.show_clip()
    assert "Points2D:positions" not in mems.read_last(tmp_path / "back.rrd")[L.LATENT_MOVED].last


def test_an_export_gives_the_clip_shown_estimate(trained: Trained, tmp_path: Path) -> None:
    """An export's report gave no size or density of the clip shown (`gmvh estimate` did): it
    now gives the estimate from the clip's latent, the numbers `estimate_latent` reads from
    latents.csv with the run's calibration, and says when the material is a seen one."""
    import json
    import shutil

    from gmvh_core.analysis.bootstrap import estimate_latent
    from gmvh_core.analysis.calibrate import Calibration
    from workbench.demo_data import DEMO_MATERIALS
    from workbench.sources import read_latents

    run = tmp_path / "run"  # (its data set has no catalog: class marks give the sizes)
    shutil.copytree(trained.run, run)
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({m: {"size": s, "density": d}
                                 for m, (s, d) in DEMO_MATERIALS.items()}))  # fmt: skip
    run_embed(run, marks=marks)
    table = read_latents(run / "latents.csv")
    cal = Calibration.load(run / "calibration.json")
    for key in (next(k for k in table.keys if k.startswith("macaroni/")), table.keys[0]):
        out = tmp_path / key.replace("/", "-")
        args = workbench_args(str(run), "--headless", "--clip", key, "--export",
                              str(out), "--sessions-dir", str(tmp_path / "s"))  # fmt: skip
        assert args.func(args) == 0
        report = (out / "report.md").read_text()
        part = report.split("## Estimate of the clip shown (video alone)\n")[1].split("\n## ")[0]
        want = estimate_latent(cal, table.z[table.keys.index(key)], 200, 0)
        assert want.size is not None
        iv = want.size
        assert f"- size: {iv.value:.3f} (90% {iv.lo:.3f}..{iv.hi:.3f}) {iv.unit}" in part
        assert "- nearest seen materials (calibrated on): " + want.nearest[0][0] in part
        assert "from its latent in latents.csv" in part and "`gmvh estimate RUN" in part
        seen = not key.startswith("macaroni/")
        assert ("is a seen material: the calibration was fit on its clips" in part) == seen


def test_an_export_says_why_a_property_is_not_estimated(trained: Trained, tmp_path: Path) -> None:
    """Marks with sizes only give no density: the export said "too few seen materials with it
    known" of any cause; it now gives `gmvh estimate`'s reason (how many, and how to give it)."""
    import json
    import shutil

    from workbench.demo_data import DEMO_MATERIALS

    run = tmp_path / "run"
    shutil.copytree(trained.run, run)
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({m: {"size": s} for m, (s, _) in DEMO_MATERIALS.items()}))
    run_embed(run, marks=marks)
    out = tmp_path / "export"
    args = workbench_args(str(run), "--headless", "--export", str(out),
                          "--sessions-dir", str(tmp_path / "s"))  # fmt: skip
    assert args.func(args) == 0
    part = (out / "report.md").read_text().split("## Estimate of the clip shown")[1]
    assert "- size: " in part and "not available" not in part.split("- density")[0]
    assert ("- density (video alone): not available (0 seen material(s) with a known density "
            "in the calibration, at least 2 needed") in part  # fmt: skip


def test_an_export_calls_only_a_calibrated_material_seen(trained: Trained, tmp_path: Path) -> None:
    """The export said "`m` is a seen material: the calibration was fit on its clips" of every
    material the run did not hold out, so also of another data set's material the run never
    saw (`gmvh workbench RUN --data OTHER`); it is said now of the calibration's own materials
    only."""
    import json
    import shutil

    from wb_helpers import make_bench

    from workbench import export
    from workbench.demo_data import DEMO_MATERIALS

    run = tmp_path / "run"
    shutil.copytree(trained.run, run)
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({m: {"size": s, "density": d}
                                 for m, (s, d) in DEMO_MATERIALS.items()}))  # fmt: skip
    run_embed(run, marks=marks)
    _, bench, _ = make_bench(run, tmp_path / "s")
    seen = next(k for k in bench.run.latents.keys if not k.startswith("macaroni/"))
    got = bench.clip_estimate(seen)
    assert got is not None and seen.split("/")[0] in bench.calibration.ref_materials
    said = "is a seen material: the calibration was fit on its clips"
    assert said in "\n".join(export._estimate_lines(bench, seen))
    bench.clip_estimate = lambda key, draws=0: got  # (the same latent, of a new material)
    other = "\n".join(export._estimate_lines(bench, "gravel/c0001"))
    assert "## Estimate of the clip shown" in other and said not in other


def test_another_data_sets_clip_is_estimated_from_its_own_latent(
    trained: Trained, tmp_path: Path
) -> None:
    """`gmvh workbench RUN --data OTHER`, OTHER embedded with the run: every data set names its
    clips material/c000..., and the clip shown was estimated, ringed and called by the run's
    own clip of its name (its split "unseen", its latent) while its force fit was its own
    (found by a QA sweep). Its own row of RUN/latents_OTHER.csv is used now."""
    import json
    import shutil

    from wb_helpers import MemoryRecordings

    from gmvh_core.analysis.bootstrap import estimate_latent
    from workbench.controller import ESTIMATE_DRAWS, Workbench
    from workbench.sources import load_run_data
    from workbench.state import Session, WorkbenchState

    run, phone = tmp_path / "run", tmp_path / "phone"
    shutil.copytree(trained.run, run)
    own = load_run_data(run, with_model=False)
    shutil.copytree(own.dataset.root, phone)
    meta = sorted(phone.glob("macaroni/*/meta.json"))[0]  # another recording of that name
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "seed": 12345}))
    key = f"macaroni/{meta.parent.name}"
    assert own.latents is not None and key in own.latents.keys
    z_own = own.latents.z[own.latents.keys.index(key)]
    z_ext = z_own + 1.5
    dims = ",".join(f"z{k}" for k in range(own.latents.dim))
    (run / "latents_phone.csv").write_text(
        f"clip,material,split,{dims}\n{key},macaroni,external,{','.join(map(str, z_ext))}\n"
    )
    data = load_run_data(run, data=phone, with_model=False)
    state = WorkbenchState(Session(run=str(run), clip=key), "s", tmp_path / "sessions", data)
    bench = Workbench(state, MemoryRecordings())
    bench.show_clip()
    assert bench.current_key() == key
    got = bench.clip_estimate(key)
    assert got is not None and got[1] == "its latent in latents.csv"
    want = estimate_latent(bench.calibration, z_ext, ESTIMATE_DRAWS, 0)
    was = estimate_latent(bench.calibration, z_own, ESTIMATE_DRAWS, 0)
    assert got[0].nearest == want.nearest and got[0].nearest != was.nearest
    assert bench.clip_facts[key] == "split: external (another data set than the run's)"


def test_another_runs_latents_are_not_drawn_as_this_runs_map(
    trained: Trained, tmp_path: Path
) -> None:
    """A latents.csv of another run of the same data and split passed every check of clips
    and splits (found by a QA sweep): its training clips' latents are not those the run's
    calibration.json was made from, so it is said and not drawn; the run's own is."""
    import shutil

    from workbench.sources import load_run_data

    run = tmp_path / "run"
    shutil.copytree(trained.run, run)
    assert load_run_data(run, with_model=False).latents is not None
    lines = (run / "latents.csv").read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.split(",")[2] == "train")
    cells = lines[k].split(",")
    cells[3] = f"{float(cells[3]) + 0.01:.6f}"
    lines[k] = ",".join(cells)
    (run / "latents.csv").write_text("\n".join(lines) + "\n")
    data = load_run_data(run, with_model=False)
    assert data.latents is None
    assert any("are not those calibration.json was made from" in w and "no latent map" in w
               for w in data.warnings)  # fmt: skip
