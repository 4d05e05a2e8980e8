"""The analysis commands on a tiny tracked data set and a tiny trained run."""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from analysis_helpers import MATERIALS, UNSEEN, TinyRun

from gmvh_core.analysis.embed import read_latents
from gmvh_core.analysis.estimate import READING, format_report
from gmvh_core.analysis.lomo import FOLD_METHODS
from gmvh_core.analysis.trackpca import TrackBasis
from gmvh_core.errors import GmvhError
from gmvh_core.tracking.quality import diagnose
from gmvh_core.tracking.result import TrackResult, tracks_path
from gmvh_core.video import read_frames, write_video
from workbench.cli import main


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_embed_writes_normalized_latents_pairs_and_calibration(tiny_run: TinyRun, capsys) -> None:
    assert main(["embed", str(tiny_run.run)]) == 0
    out = capsys.readouterr().out
    assert "size_rho" in out
    keys, mats, splits, z = read_latents(tiny_run.run / "latents.csv")
    split = json.loads((tiny_run.run / "split.json").read_text())
    assert sorted(keys) == sorted(split["train"] + split["val"] + split["test"] + split["unseen"])
    assert {s for s, m in zip(splits, mats, strict=True) if m in UNSEEN} == {"unseen"}
    train = z[np.asarray(splits) == "train"]
    assert np.allclose(train.mean(axis=0), 0, atol=1e-4)
    assert np.allclose(train.std(axis=0), 1, atol=1e-3)
    by_mat = _rows(tiny_run.run / "latents_by_material.csv")
    assert {r["material"] for r in by_mat} == set(MATERIALS)
    pairs = json.loads((tiny_run.run / "axis_pairs.json").read_text())
    assert len(pairs["pairs"]) == 6 and pairs["chosen"] == [pairs["pairs"][0]["i"],
                                                           pairs["pairs"][0]["j"]]  # fmt: skip
    assert pairs["provenance"]["git_commit"] and pairs["provenance"]["command"]
    cal = json.loads((tiny_run.run / "calibration.json").read_text())
    assert set(cal["size_known"]) == set(MATERIALS) - set(UNSEEN)
    assert cal["provenance"]["git_commit"] and "torch" in cal["provenance"]["packages"]
    # the force law: every form cross-validated on the seen materials, the best one chosen
    law = cal["force_law"]
    assert set(law["cv_rmse"]) == {"size", "latent", "tracks"}
    assert law["form"] == min(law["cv_rmse"], key=law["cv_rmse"].get)
    assert f"density from force: {law['form']} form" in out
    o = cal["ood_score"]  # both samples of the threshold, and the beds they lie on
    video = f"OOD threshold (video alone): {o['n_heldout_video']} held-out seen clips on "
    assert video + f"{o['n_heldout_beds']} settled beds" in out
    force = f"OOD threshold (video + force): {o['n_heldout_force']} held-out seen clips on "
    assert force + f"{o['n_heldout_beds_force']} settled beds" in out
    basis = TrackBasis.load(tiny_run.run / "track_basis.npz")
    assert len(cal["ref_track_pcs"]) == len(split["train"]) == len(train)
    assert len(cal["ref_track_pcs"][0]) == basis.dim
    assert main(["embed", str(tiny_run.run), "--force-form", "latent"]) == 0
    assert json.loads((tiny_run.run / "calibration.json").read_text())["force_law"]["form"] == (
        "latent"
    )
    assert main(["embed", str(tiny_run.run), "--pair", "1,3"]) == 0
    assert json.loads((tiny_run.run / "axis_pairs.json").read_text())["chosen"] == [1, 3]
    assert main(["embed", str(tiny_run.run)]) == 0  # the shared run back as embed leaves it


def test_embed_out_keeps_the_run_whole(
    tiny_run: TinyRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """The run's own clips go to RUN/latents.csv beside the calibration made from them, also
    with --out (else `gmvh pairs RUN` read older latents, or none); a calibration that fails
    leaves the run's tracks basis as it was."""
    own = tmp_path / "own.csv"
    for name in ("latents.csv", "latents_by_material.csv"):  # (an earlier test wrote them)
        (tiny_run.run / name).unlink(missing_ok=True)
    assert main(["embed", str(tiny_run.run), "--out", str(own)]) == 0
    assert own.read_text() == (tiny_run.run / "latents.csv").read_text()
    assert (tmp_path / "own.by_material.csv").read_text() == (
        tiny_run.run / "latents_by_material.csv"
    ).read_text()
    assert main(["pairs", str(tiny_run.run)]) == 0
    # another data set through a run calibrated again: its own latents and pairs come anew too
    for name in ("latents.csv", "calibration.json", "axis_pairs.json"):
        (tiny_run.run / name).unlink()
    ext, ext_data = tmp_path / "ext.csv", tmp_path / "ext_data"
    shutil.copytree(tiny_run.data, ext_data)  # (the run's own is refused as --data)
    argv = ["embed", str(tiny_run.run), "--data", str(ext_data), "--tracks",
            str(tiny_run.tracks), "--out", str(ext)]  # fmt: skip
    assert main(argv) == 0
    assert "calibrated again: the run's own latents in" in capsys.readouterr().out
    assert (tiny_run.run / "latents.csv").read_text() == own.read_text()
    assert (tiny_run.run / "axis_pairs.json").is_file() and ext.is_file()
    # the run's own latents file named as --out is where they go anyway
    assert main(["embed", str(tiny_run.run), "--out", str(tiny_run.run / "latents.csv")]) == 0
    basis = tiny_run.run / "track_basis.npz"
    before = basis.read_bytes(), basis.stat().st_mtime_ns
    import gmvh_core.analysis.embed as E

    def refuse(*_: object) -> None:
        raise GmvhError(None, "need at least 2 seen materials to calibrate")

    monkeypatch.setattr(E, "calibrate", refuse)
    assert main(["embed", str(tiny_run.run)]) == 2
    assert "need at least 2 seen materials" in capsys.readouterr().err
    assert (basis.read_bytes(), basis.stat().st_mtime_ns) == before


def test_pairs_of_a_run_sent_without_its_data_set(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """A run sent alone re-ranks its pairs on the catalog values of its calibration, or on
    the marks alone (it failed naming the data set, with --marks too)."""
    assert main(["embed", str(tiny_run.run)]) == 0
    capsys.readouterr()
    assert main(["pairs", str(tiny_run.run)]) == 0
    here = capsys.readouterr().out
    sent = tmp_path / "sent"
    shutil.copytree(tiny_run.run, sent)
    cfg = json.loads((sent / "config.json").read_text())
    cfg["data"] = str(tmp_path / "gone")  # (the sender's path, not on this machine)
    (sent / "config.json").write_text(json.dumps(cfg))
    assert main(["pairs", str(sent)]) == 0
    out = capsys.readouterr().out
    assert f"note: the run's data set {tmp_path / 'gone'} is not here: the catalog values" in out
    assert [s for s in out.splitlines() if not s.startswith("note")] == [
        s for s in here.splitlines() if not s.startswith("note")
    ]
    marks = tmp_path / "marks.json"
    seen = [m for m in MATERIALS if m not in UNSEEN]
    marks.write_text(json.dumps({seen[0]: {"size": "small"}, seen[1]: {"size": "large"}}))
    assert main(["pairs", str(sent), "--marks", str(marks)]) == 0
    assert "is not here: the marks alone rank the pairs" in capsys.readouterr().out
    marks.write_text(json.dumps({"ghost": {"size": "small"}}))
    assert main(["pairs", str(sent), "--marks", str(marks)]) == 2
    assert "unknown material(s) in class marks: ghost" in capsys.readouterr().err
    cal = json.loads((sent / "calibration.json").read_text())
    (sent / "calibration.json").write_text(json.dumps({**cal, "size_kind": "class"}))
    assert main(["pairs", str(sent)]) == 2
    assert "calibration.json: was made on class marks and the run's data set" in (
        capsys.readouterr().err
    )
    (sent / "calibration.json").unlink()
    assert main(["pairs", str(sent)]) == 2
    assert "is not here, nor a calibration of the run" in capsys.readouterr().err


def test_a_collapsed_run_is_refused_by_embed_and_analyze(
    tiny_run: TinyRun, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """Every clip at one latent read "in distribution" at distance 0 of a threshold 0; the
    refusal is the run's own (a control's constant latent scores n/a)."""
    import gmvh_core.analysis.analyze as A
    import gmvh_core.analysis.embed as E

    real = E.embed_run

    def collapsed(*args: Any, **kwargs: Any) -> Any:
        emb = real(*args, **kwargs)
        return emb.with_raw(np.ones_like(emb.raw))

    monkeypatch.setattr(E, "embed_run", collapsed)
    monkeypatch.setattr(A, "embed_run", collapsed)
    for argv in (["embed", str(tiny_run.run)], ["analyze", str(tiny_run.run), "--seeds", "1"]):
        assert main(argv) == 2
        assert "the latent is the same for all" in capsys.readouterr().err


def test_embed_external_and_bad_input(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    assert main(["embed", str(tiny_run.run)]) == 0  # `pairs` below reads its latents.csv
    run_files = ["calibration.json", "track_basis.npz", "latents.csv", "axis_pairs.json"]
    before = {n: (tiny_run.run / n).stat().st_mtime_ns for n in run_files}
    out, ext_data = tmp_path / "ext.csv", tmp_path / "ext_data"
    shutil.copytree(tiny_run.data, ext_data)  # (the run's own is refused as --data)
    args = ["embed", str(tiny_run.run), "--data", str(ext_data), "--tracks",
            str(tiny_run.tracks), "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    # another data set goes through the run as it is calibrated: the run's files stay
    assert {n: (tiny_run.run / n).stat().st_mtime_ns for n in run_files} == before
    rows = _rows(out)
    assert len(rows) == 6 * len(MATERIALS) and {r["split"] for r in rows} == {"external"}
    cal = tiny_run.run / "calibration.json"
    stamp = cal.stat().st_mtime_ns if cal.exists() else None
    with pytest.MonkeyPatch.context() as mp:  # checked before the clips are embedded
        mp.setattr("gmvh_core.analysis.embed.embed_run", None)
        assert main(["embed", str(tiny_run.run), "--pair", "0,7"]) == 2
    assert "not a pair of dims" in capsys.readouterr().err
    assert (cal.stat().st_mtime_ns if cal.exists() else None) == stamp  # checked first
    assert main(["embed", str(tiny_run.run), "--tracks", str(tiny_run.tracks)]) == 2
    assert "--tracks needs --data" in capsys.readouterr().err  # (it was ignored)
    for extra, message in ((["--pair", "0,1"], "with --data no ranking is made"),
                           ([], "--data needs --tracks")):  # fmt: skip
        argv = ["embed", str(tiny_run.run), "--data", str(tiny_run.data), *extra]
        assert main(argv + ([] if not extra else ["--tracks", str(tiny_run.tracks)])) == 2
        assert message in capsys.readouterr().err
        assert (cal.stat().st_mtime_ns if cal.exists() else None) == stamp
    missing = tmp_path / "no_such_data"  # found only after the run's own clips are embedded
    argv = ["embed", str(tiny_run.run), "--data", str(missing), "--tracks", str(tiny_run.tracks)]
    assert main(argv) == 2 and str(missing) in capsys.readouterr().err
    assert (cal.stat().st_mtime_ns if cal.exists() else None) == stamp  # nothing written
    assert main(["embed", str(tiny_run.run), "--pair", "1"]) == 2  # a flag's parser fails
    err = capsys.readouterr().err
    assert err.startswith("gmvh: error: --pair must be I,J") and "Traceback" not in err
    assert main(["embed", str(tiny_run.run), "--out", str(tmp_path)]) == 2
    assert "is a folder; give a file path" in capsys.readouterr().err
    # --out never replaces a checkpoint, a clip's tracks or a file gmvh did not write
    weights = tiny_run.run / "checkpoints" / "best.pt"
    mine = tmp_path / "mine.csv"
    mine.write_text("my own table\n")
    (tmp_path / "tracks").mkdir()  # (as `gmvh track` writes one)
    (tmp_path / "tracks" / "tracking.json").write_text("{}")
    kept = {p: p.read_bytes() for p in (weights, mine)}
    for target, message in (
        (weights, "--out lies inside a training run"),
        (tmp_path / "tracks" / "new.csv", "--out lies inside a tracks folder"),
        (tiny_run.data / "new.csv", "--out lies inside a data set"),
        (mine, "exists and is not a latents CSV gmvh wrote"),
    ):
        assert main(["embed", str(tiny_run.run), "--out", str(target)]) == 2
        assert message in capsys.readouterr().err
    assert {p: p.read_bytes() for p in kept} == kept and not (tiny_run.data / "new.csv").exists()
    assert main(args) == 0  # (an earlier latents CSV is replaced)
    assert main(["embed", str(tmp_path)]) == 2
    assert "not a training run" in capsys.readouterr().err
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({"ghost": {"size": "small"}}))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 2
    assert "unknown material(s) in class marks: ghost" in capsys.readouterr().err
    marks.write_text(json.dumps({f"ghost{i}" + "x" * 1000: {"size": "small"} for i in range(12)}))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 2
    said = capsys.readouterr().err  # (each name cut short, and 10 of them)
    assert "characters) and 2 more" in said and len(said) < 1500
    for marks_json, message in (
        ({"fine": {"sise": "small"}}, "unknown key(s) sise"),
        ({}, "no material has a size or density mark"),
    ):
        marks.write_text(json.dumps(marks_json))
        assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(GmvhError, match="latents not found"):
        read_latents(tmp_path / "latents.csv")


def test_pairs_with_class_marks(
    tiny_run: TinyRun, tmp_path: Path, capsys, caplog: pytest.LogCaptureFixture
) -> None:
    assert main(["embed", str(tiny_run.run)]) == 0
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({"fine": {"size": "small"}, "bean": {"size": "medium"},
                                 "pebble": {"size": "large"}}))  # fmt: skip
    capsys.readouterr()
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks), "--pair", "0,1"]) == 0
    out = capsys.readouterr().out
    assert "*z0,z1" in out and out.count("\n") == 10  # header, 6 pairs, 2 notes, chosen line
    assert "size: only 3 ranked materials have a size" in out  # (their rhos tie)
    assert "note: density: 0 of the " in out  # no density marks: no pair ranked by density
    # "unmarked" is no mark: the same table
    unmarked = {"fine": {"size": "small", "density": "unmarked"}, "bean": {"size": "medium"},
                "pebble": {"size": "large"}}  # fmt: skip
    marks.write_text(json.dumps(unmarked))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks), "--pair", "0,1"]) == 0
    assert capsys.readouterr().out == out
    # a saved workbench session: the catalog's classes with the session's marks over them, as
    # the workbench ranks by
    session = tmp_path / "session.json"
    session.write_text(json.dumps({
        "schema_version": 1, "run": str(tiny_run.run),
        "size_class": {"fine": "large"}, "density_class": {"pebble": "unmarked"},
    }))  # fmt: skip
    assert main(["pairs", str(tiny_run.run), "--marks", str(session)]) == 0
    from_session = capsys.readouterr().out
    # marks of a material the data set lacks (kept by the workbench) rank nothing: said, left out
    with_gone = json.loads(session.read_text())
    with_gone["size_class"]["gone"] = "small"
    session.write_text(json.dumps(with_gone))
    assert main(["pairs", str(tiny_run.run), "--marks", str(session)]) == 0
    assert capsys.readouterr().out == from_session
    assert "not in the data set are left out: gone" in caplog.text
    # a session of another run that is still there is refused, as the workbench refuses it
    other = tmp_path / "other_run"
    other.mkdir()
    session.write_text(json.dumps({**with_gone, "run": str(other)}))
    assert main(["pairs", str(tiny_run.run), "--marks", str(session)]) == 2
    err = capsys.readouterr().err
    assert f"a session saved for the run {other}, not" in err and str(session) in err
    other.rmdir()  # its run gone: read for this run, with a warning
    assert main(["pairs", str(tiny_run.run), "--marks", str(session)]) == 0
    assert capsys.readouterr().out == from_session and "which is gone" in caplog.text
    # a session of a schema this gmvh does not read is refused, as the workbench refuses it
    session.write_text(json.dumps({**with_gone, "schema_version": 99}))
    for argv in (["pairs", str(tiny_run.run)], ["embed", str(tiny_run.run)]):
        assert main([*argv, "--marks", str(session)]) == 2
        err = capsys.readouterr().err
        assert f"{session}: schema version 99 is not supported (this gmvh reads versions" in err
    session.write_text(json.dumps(with_gone))
    spelled = {m: {"size": s, "density": d} for m, (_, _, s, d) in MATERIALS.items()}
    spelled["fine"]["size"] = "large"
    spelled["pebble"]["density"] = "unmarked"
    marks.write_text(json.dumps(spelled))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 0
    assert capsys.readouterr().out == from_session
    del spelled["fine"]  # a marks file is not read over the catalog: fine unmarked, another table
    marks.write_text(json.dumps(spelled))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 0
    assert capsys.readouterr().out != from_session


def test_pairs_says_why_its_ranking_is_empty(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    assert main(["embed", str(tiny_run.run)]) == 0
    capsys.readouterr()
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({"fine": {"size": "small", "density": "light"}}))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 0
    out = capsys.readouterr().out
    assert "note: size: 1 of the " in out and "note: density: 1 of the " in out
    assert "no property ranks the pairs: the first pair is shown" in out
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks), "--pair", "1,2"]) == 0
    assert "no property ranks the pairs: the pair --pair 1,2 is shown" in capsys.readouterr().out
    same = {m: {"size": "small"} for m in MATERIALS}
    marks.write_text(json.dumps(same))
    assert main(["pairs", str(tiny_run.run), "--marks", str(marks)]) == 0
    assert "every ranked material has the same size (class or value)" in capsys.readouterr().out


def test_a_run_sent_alone_estimates(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    """RUN/inputs.json keeps the training clips' view and tracking config: a run copied
    without its data set and tracks (a collaborator's) estimates as the original does."""
    clip = tiny_run.data / "nut" / "c00"
    args = ["--video", str(clip), "--bootstrap", "60", "--json", "--seed", "0"]
    orig = tmp_path / "orig"
    shutil.copytree(tiny_run.run, orig)  # (the session's run stays as it is)
    assert main(["embed", str(orig)]) == 0
    capsys.readouterr()
    assert main(["estimate", str(orig), *args]) == 0
    there = json.loads(capsys.readouterr().out)
    alone = tmp_path / "run"
    shutil.copytree(orig, alone)
    config = json.loads((alone / "config.json").read_text())
    gone = {"data": str(tmp_path / "gone" / "data"), "tracks": str(tmp_path / "gone" / "tracks")}
    (alone / "config.json").write_text(json.dumps({**config, **gone}))
    assert main(["estimate", str(alone), *args]) == 0
    here = json.loads(capsys.readouterr().out)
    assert here["size"] == there["size"] and here["view"] == there["view"]
    assert here["view"]["training"] is not None and (alone / "inputs.json").is_file()


FORMAT_MD = Path(__file__).parents[2] / "docs" / "FORMAT.md"


def _format_keys(heading: str) -> set[str]:
    """The keys docs/FORMAT.md's table under `heading` names (first column, in backticks)."""
    part = FORMAT_MD.read_text(encoding="utf-8").split(heading, 1)[1].split("\n#", 1)[0]
    rows = [line.split("|")[1] for line in part.splitlines() if line.startswith("| `")]
    return {key for row in rows for key in re.findall(r"`([^`]+)`", row)}


def test_every_key_of_calibration_json_is_in_format_md(tiny_run: TinyRun, tmp_path: Path) -> None:
    """docs/FORMAT.md's calibration.json row names each key `gmvh embed` writes to it (ten of
    them were missing once)."""
    row = next(line for line in FORMAT_MD.read_text(encoding="utf-8").splitlines()
               if line.startswith("| `calibration.json`"))  # fmt: skip
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    assert main(["embed", str(run)]) == 0
    written = json.loads((run / "calibration.json").read_text())
    assert set(written) - set(re.findall(r"`([^`]+)`", row)) == set()


def test_every_key_of_the_estimate_json_is_in_format_md(tiny_run: TinyRun, capsys) -> None:
    """docs/FORMAT.md's estimate report table names each top-level key `gmvh estimate --json`
    writes, with a force and from video alone (two keys were missing from it once)."""
    documented = _format_keys("## The estimate report")
    clip = tiny_run.data / "nut" / "c00"
    base = ["estimate", str(tiny_run.run), "--video", str(clip), "--bootstrap", "20", "--json"]
    for extra in (["--force", str(clip / "force.csv")], ["--video-only"]):
        assert main([*base, *extra]) == 0
        rep = json.loads(capsys.readouterr().out)
        assert set(rep) - documented == set(), extra
        assert {"size", "ood", "ood_score", "tracking_check"} <= set(rep)


def test_estimate_clip_with_force(tiny_run: TinyRun, capsys) -> None:
    clip = tiny_run.data / "nut" / "c00"
    args = ["estimate", str(tiny_run.run), "--video", str(clip), "--force",
            str(clip / "force.csv"), "--bootstrap", "60", "--json"]  # fmt: skip
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    size = rep["size"]
    assert size["lo"] <= size["value"] <= size["hi"] and size["unit"] == "log_mm"
    dens = rep["extra"]["density_force_kg_m3"]
    assert dens[0] == pytest.approx(MATERIALS["nut"][1], rel=0.15)
    cal = json.loads((tiny_run.run / "calibration.json").read_text())
    assert rep["density_force_form"] == cal["force_law"]["form"]
    assert isinstance(rep["ood"], bool) and rep["ood_threshold"] > 0
    assert 0.0 < rep["alive_fraction"] <= 1.0
    sc = rep["ood_score"]
    assert sc["inputs"] == "video + force" and sc["force_source"] == "--force"
    assert sc["appearance_part"] is None  # these clips are texture to the top: no backdrop
    assert sc["part_scales"]["appearance"] is None and sc["part_scales"]["force"] > 0
    scales = sc["part_scales"]
    assert {n for n, s in scales.items() if s is not None} == {
        n for n in scales if sc[f"{n}_part"] is not None
    }  # a known part has a scale; the score is the largest scaled part
    scaled = [sc[f"{n}_part"] / s for n, s in scales.items() if s is not None]
    assert sc["score"] == pytest.approx(max(scaled))
    assert rep["ood"] == (sc["score"] > sc["threshold"] or rep["tracking_failed"])
    # gmvh track's own quality verdict on these tracks, reported beside the flag
    stored = TrackResult.load(tracks_path(tiny_run.tracks, "nut", "c00"))
    want = diagnose(stored)
    assert rep["tracking_check"] == {k: want[k] for k in rep["tracking_check"]}
    assert set(rep["tracking_check"]) == {"lost_fraction", "coverage", "failed", "fail_reasons"}
    assert "tracking quality check fails" not in format_report(rep)
    text = format_report(rep)  # (its numbers read for a new user, mm with their zeros)
    assert text.endswith(READING) and "log_mm and log_kg_m3 are natural logs" in text
    mm = rep["extra"]["size_mm"]
    assert f"size_mm: {mm[0]:#.4g} (90% {mm[1]:#.4g}..{mm[2]:#.4g})" in text
    dense = {**rep, "extra": {"density_video_kg_m3": [1437.2, 1102.3, 1893.1]}}
    assert "density_video_kg_m3: 1437 (90% 1102..1893)" in format_report(dense)  # ("1437.")
    bad = {**rep, "tracking_check": {**rep["tracking_check"], "failed": True,
                                     "fail_reasons": ["lost_fraction 0.41 > 0.35"]}}  # fmt: skip
    assert "tracking quality check fails (lost_fraction 0.41 > 0.35)" in format_report(bad)
    o = cal["ood_score"]
    assert sc["heldout_clips"] == o["n_heldout_force"] > 0  # the video + force sample
    # no clip here records a settled bed: each held-out clip counts as its own
    assert sc["heldout_beds"] == o["n_heldout_beds_force"] == o["n_heldout_video"]
    seen = {"fine", "bean", "pebble"}
    assert [n[2] for n in rep["nearest"]] == ["seen"] * 3 and {n[0] for n in rep["nearest"]} == seen
    assert {n[0] for n in rep["nearest_heldout"]} == set(UNSEEN)
    assert {n[2] for n in rep["nearest_heldout"]} == {"unseen"}
    # the same force in mN (a units mistake): flagged, with a warning naming the likely cause
    milli = tiny_run.run.parent / "force_mN.csv"
    rows = (clip / "force.csv").read_text().splitlines()
    milli.write_text("\n".join([rows[0]] + [
        ",".join([r.split(",")[0]] + [str(1000 * float(v)) for v in r.split(",")[1:]])
        for r in rows[1:]
    ]) + "\n")  # fmt: skip
    assert main(args[:5] + [str(milli), "--bootstrap", "20"]) == 0
    out = capsys.readouterr().out
    assert "warning: the force implies a density" in out and "in newtons" in out
    # a dropout in a --force of a clip folder is refused, as ingest refuses it (a straight line)
    gap = tiny_run.run.parent / "force_gap.csv"
    t = np.array([float(r.split(",")[0]) for r in rows[1:]])
    mid = (clip_meta := json.loads((clip / "meta.json").read_text()))["phase_start_s"]
    mid = (mid + clip_meta["phase_end_s"]) / 2
    hole = (t > mid - 0.2) & (t < mid + 0.2)
    gap.write_text("\n".join([rows[0]] + [r for r, h in zip(rows[1:], hole, strict=True)
                                          if not h]) + "\n")  # fmt: skip
    assert main(args[:5] + [str(gap), "--bootstrap", "20"]) == 2
    err = capsys.readouterr().err
    assert "inside the clip's phase (" in err and "a dropout, which would be stored" in err
    assert "OUT OF DISTRIBUTION (the force's level" in out
    assert re.search(r"largest part over its held-out scale: latent \d+\.\d\d/\d+\.\d\d", out)
    args[3] = str(clip / "video.mp4")  # the clip's video: the same clip, the same seeded report
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["size"] == size
    # without --force the clip's own force recording feeds the OOD score (not the density)
    assert main(args[:4] + ["--bootstrap", "20", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["density_force"] is None and rep["ood_score"]["inputs"] == "video + force"
    assert rep["density_force_note"] == ("this clip folder's force.csv feeds the OOD score "
                                         "only: give it as --force for the density")  # fmt: skip
    assert "force.csv" in rep["ood_score"]["force_source"]
    # --video-only leaves it out: the flag from the video alone, as for a phone video
    assert main(args[:4] + ["--bootstrap", "20", "--json", "--video-only"]) == 0
    alone = json.loads(capsys.readouterr().out)
    sc = alone["ood_score"]
    assert sc["inputs"] == "video alone" and sc["force_part"] is None
    assert sc["heldout_clips"] == o["n_heldout_video"]
    assert alone["size"] == rep["size"]  # the estimate itself does not use the force
    assert sc["force_note"] is None  # (no force was given: nothing left out)
    # a force that records a constant: the score is the video's alone, and it says why (it
    # dropped the force part without a word)
    flat = tiny_run.run.parent / "force_flat.csv"
    flat.write_text("\n".join([rows[0]] + [f"{r.split(',')[0]},0.5,0" for r in rows[1:]]) + "\n")
    assert main(args[:5] + [str(flat), "--bootstrap", "20", "--json"]) == 0
    sc = json.loads(capsys.readouterr().out)["ood_score"]
    assert sc["inputs"] == "video alone" and sc["force_part"] is None
    assert sc["force_note"].startswith("the force is constant (0.5 N) over the tracked span")
    assert main(args[:5] + [str(flat), "--bootstrap", "20"]) == 0
    assert "\n  warning: the force is constant (0.5 N)" in capsys.readouterr().out
    assert main(args + ["--video-only"]) == 2
    assert "--force and --video-only exclude each other" in capsys.readouterr().err
    assert main(args[:4] + ["--phase-start-s", "0.1"]) == 2
    assert "are for a raw video" in capsys.readouterr().err
    assert main(args[:4] + ["--material", "sand"]) == 2
    assert "--material is for a raw video" in capsys.readouterr().err
    assert main(args[:4] + ["--entry-edge", "left"]) == 2
    assert "--entry-edge is for a raw video" in capsys.readouterr().err


def test_estimate_raw_video(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    raw = tmp_path / "phone.mp4"
    shutil.copyfile(tiny_run.data / "pebble" / "c01" / "video.mp4", raw)
    args = ["estimate", str(tiny_run.run), "--video", str(raw), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "30"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "raw video, ingested; material label 'unknown'" in out
    assert "density (force): not available (needs the drag's force: --force F.csv)" in out
    assert "phase: 0.00..0.97 s from the whole video" in out
    assert "video alone" in out and "nearest seen materials" in out
    assert "unlike the run's training clips" not in out  # the training clips' ROI and edge
    # the default view (bottom half, entry edge bottom) is not the training view: said so
    assert main(args[:4] + ["--bootstrap", "30", "--json"]) == 0
    other = json.loads(capsys.readouterr().out)
    view = other["view"]
    assert view["entry_edge"] == "bottom" and view["roi_source"].startswith("default")
    assert other["view_unlike_training"] is True and other["ood"] is True  # whatever the score
    train = view["training"]
    assert train["entry_edge"] == "right" and train["roi_px"] == [33, 8, 67, 67]
    assert "pass --roi and --entry-edge to match" in view["note"]
    assert main([*args, "--material", "Wet sand!", "--phase-start-s", "0.02", "--phase-end-s",
                 "0.95", "--json"]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rep["material"] == "wet_sand" and rep["ingested"] is True
    assert rep["view_unlike_training"] is False  # the training clips' ROI and entry edge
    assert rep["ood"] == (rep["ood_score"]["flag"] or rep["tracking_failed"])
    assert rep["phase"] == {"start_s": 0.02, "end_s": 0.95,
                            "source": "--phase-start-s/--phase-end-s"}  # fmt: skip
    assert rep["ood_score"]["force_part"] is None and rep["video"] == str(raw)
    tiny = tmp_path / "tiny.mp4"  # a video too small for the grid: the error names it
    write_video(tiny, [np.zeros((8, 8, 3), np.uint8)] * 12, 30.0)
    assert main(["estimate", str(tiny_run.run), "--video", str(tiny)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gmvh: error: {tiny}: ") and "gmvh-estimate" not in err
    assert main([*args, "--material", "?!"]) == 2
    assert "has no ASCII letters or digits" in capsys.readouterr().err
    assert main([*args, "--material", "a" * 150]) == 2  # (the video was named: a QA sweep)
    assert f"gmvh: error: --material '{'a' * 40}'...: a label of 150 characters; at most 100" \
        in capsys.readouterr().err  # fmt: skip
    assert main(["estimate", str(tiny_run.run), "--video", str(tmp_path / "none.mp4")]) == 2
    out = capsys.readouterr()  # (before the run's reference clips: an appearance pass ran)
    assert out.err == f"gmvh: error: {tmp_path / 'none.mp4'}: video not found\n"
    assert main(["estimate", str(tiny_run.run), "--video", str(tiny_run.data / "nut")]) == 2
    assert "a folder without meta.json: give a clip folder" in capsys.readouterr().err


def test_estimate_notes_another_drag_speed_or_image_scale(
    tiny_run: TinyRun, tmp_path: Path
) -> None:
    """A clip dragged twice as fast, or filmed at twice the zoom, as the training clips was
    estimated in distribution without a word, though both meta.json record it (a review:
    2.3 mm against 1.5, 17 mm against 6.3)."""
    from gmvh_core.analysis.estimate import view_report
    from gmvh_core.learn.inputs import views_of
    from gmvh_core.recording import load_clip
    from gmvh_core.tracking.result import TrackResult, tracks_path

    data = tmp_path / "data"
    shutil.copytree(tiny_run.data, data)
    keys = []
    for path in sorted(data.glob("*/*/meta.json")):
        meta = json.loads(path.read_text())
        path.write_text(json.dumps({**meta, "speed_mps": 0.015, "px_per_m": 4000.0}))
        keys.append(f"{path.parent.parent.name}/{path.parent.name}")
    train = views_of(data, keys)
    assert train is not None and train["speed_mps"] == 0.015 and train["px_per_m"] == 4000.0
    clip = load_clip(data / keys[0])
    result = TrackResult.load(tracks_path(tiny_run.tracks, *keys[0].split("/")))
    same = view_report(clip, result, train, False)
    assert "speed_note" not in same and "zoom_note" not in same
    for key, note, value in (("speed_mps", "speed_note", 0.03), ("px_per_m", "zoom_note", 8000.0)):
        meta = json.loads((clip.path / "meta.json").read_text())
        (clip.path / "meta.json").write_text(json.dumps({**meta, key: value}))
        got = view_report(load_clip(clip.path), result, train, False)
        assert got[note].startswith("this clip's ") and "2 times" in got[note], got[note]
        (clip.path / "meta.json").write_text(json.dumps(meta))
    old = {k: v for k, v in train.items() if k not in ("speed_mps", "px_per_m")}  # (runs
    assert "speed_note" not in view_report(clip, result, old, False)  # trained before: none)


def test_estimate_matches_or_notes_another_frame_rate(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    from gmvh_core.recording import load_clip

    clip = load_clip(tiny_run.data / "pebble" / "c01")
    frames = list(read_frames(clip.video_path))
    args = ["estimate", str(tiny_run.run), "--video", "", "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20"]  # fmt: skip

    def estimate(frames: list, fps: float, name: str) -> dict:
        path = tmp_path / name
        write_video(path, frames, fps)
        args[3] = str(path)
        assert main([*args, "--json"]) == 0
        return json.loads(capsys.readouterr().out)

    same = estimate(frames, clip.meta.fps, "same.mp4")
    assert "fps_note" not in same["view"] and same["view"]["frame_stride"] == 1
    # a 60 fps phone of the same drag (each frame twice): every 2nd frame is tracked
    double = estimate([f for f in frames for _ in range(2)], 2 * clip.meta.fps, "double.mp4")
    assert double["view"]["frame_stride"] == 2 and "fps_note" not in double["view"]
    assert "every 2 frames tracked" in double["view"]["fps_matched"]
    assert not double["view_unlike_training"]
    # the same frames tracked (re-encoded: 0.05 here, of latents up to 0.7 in size)
    assert np.abs(np.subtract(double["latent"], same["latent"])).max() < 0.15
    # 1.5 times the rate is no whole number of frames a step: noted, and out of distribution
    fast = estimate(frames, 1.5 * clip.meta.fps, "fast.mp4")
    note = fast["view"]["fps_note"]
    assert f"{1.5 * clip.meta.fps:g} fps, the run's training clips {clip.meta.fps:g} fps" in note
    assert "spans 22.2 ms of the drag against 33.3 ms" in note
    assert fast["view_unlike_training"] and fast["ood"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "see the note below" in out and "note: this video is" in out
    assert out.index("see the note below") < out.index("note: this video is")


def test_estimate_flags_a_variable_frame_rate_in_the_report(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """Ingest warns on stderr; the report (and its JSON) must say it too. A note, not a flag:
    the training clips' own frame timing is not recorded to compare with."""
    from fractions import Fraction

    import av

    from gmvh_core.recording import load_clip

    clip = load_clip(tiny_run.data / "pebble" / "c01")
    path = tmp_path / "vfr.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        h, w = clip.meta.height, clip.meta.width
        s.width, s.height, s.pix_fmt, s.options = w, h, "yuv420p", {"bf": "0"}
        s.codec_context.time_base = Fraction(1, 90000)
        for i, img in enumerate(read_frames(clip.video_path)):  # every other frame 20 ms late
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts, frame.time_base = (
                round((i / clip.meta.fps + 0.02 * (i % 2)) * 90000),
                (Fraction(1, 90000)),
            )
            for packet in s.encode(frame):
                c.mux(packet)
        for packet in s.encode():
            c.mux(packet)
    args = ["estimate", str(tiny_run.run), "--video", str(path), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20"]  # fmt: skip
    assert main([*args, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    note = rep["view"]["timing_note"]
    assert re.search(r"deviate up to 0\.0[12]\d s from a constant", note), note
    assert "variable frame rate" in note
    assert "on average" in rep["view"].get("fps_note", "on average")  # (if its mean is off)
    assert main(args) == 0
    assert "note: the video's frame times deviate" in capsys.readouterr().out


def test_a_force_log_that_starts_with_the_drag_needs_no_force_before_it(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """A phone video started 1 s before the force logger: estimate stores the phase and 0.25 s
    on each side, and a log that starts 0.02 s before the phase was refused for the margin's
    missing force, its error naming a span that was not the user's video (found by a QA
    sweep). The margin now ends where the log does; a log short of the phase itself is still
    refused, naming the part of the video to be stored."""
    clip = tiny_run.data / "pebble" / "c01"
    frames = list(read_frames(clip / "video.mp4"))
    rng = np.random.default_rng(0)
    junk = [rng.integers(0, 255, frames[0].shape, dtype=np.uint8) for _ in range(30)]
    raw = tmp_path / "late_logger.mp4"
    write_video(raw, junk + frames, 30.0)
    base = ["estimate", str(tiny_run.run), "--video", str(raw), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20", "--depth-m", "0.03", "--json",
            "--force", str(clip / "force.csv"), "--force-offset-s", "-1"]  # fmt: skip
    assert main([*base, "--phase-start-s", "0.02", "--phase-end-s", "0.95"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["phase"]["start_s"] == pytest.approx(0.02, abs=0.04)
    assert main([*base, "--phase-start-s", "-0.3", "--phase-end-s", "0.95"]) == 2
    err = capsys.readouterr().err
    assert "not the part of the video to be stored" in err, err


def test_estimate_flags_a_slow_motion_video(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    """A phone's slow-motion file (filmed at 240 fps, played at 30) was estimated in
    distribution, exit 0: only ingest's warning on stderr said it, and of an ingested clip
    nothing did (found by a QA sweep). Its report and JSON note it, and it is out of what the
    model knows, as a video of another frame rate is."""
    import av

    from gmvh_core.recording import load_clip

    clip = load_clip(tiny_run.data / "pebble" / "c01")
    slow = tmp_path / "slow.mp4"
    with (
        av.open(str(clip.video_path)) as src,
        av.open(str(slow), "w", options={"movflags": "use_metadata_tags"}) as dst,
    ):  # (the same frames, tagged as Android tags its slow motion)
        dst.metadata["com.android.capture.fps"] = f"{8 * clip.meta.fps:f}"
        out_s = dst.add_stream_from_template(src.streams.video[0])
        for pk in src.demux(src.streams.video[0]):
            if pk.dts is not None:
                pk.stream = out_s
                dst.mux(pk)
    args = ["estimate", str(tiny_run.run), "--entry-edge", "right", "--roi", "33,8,67,67",
            "--bootstrap", "20"]  # fmt: skip
    same = tmp_path / "plain.mp4"  # (a video in a clip folder is read as that clip)
    same.write_bytes(clip.video_path.read_bytes())
    assert main([*args, "--video", str(same), "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert "slow_motion_note" not in plain["view"] and not plain["view_unlike_training"]
    assert main([*args, "--video", str(slow), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    note = rep["view"]["slow_motion_note"]
    assert "filmed at 240 fps, and it plays at 30: a slow-motion video" in note
    assert rep["view_unlike_training"] and rep["ood"]
    assert main([*args, "--video", str(slow)]) == 0
    assert "note: its com.android.capture.fps tag says it was filmed at 240 fps" in (
        capsys.readouterr().out)  # fmt: skip


def test_matched_stride_takes_whole_multiples_of_the_training_rate_only() -> None:
    from gmvh_core.analysis.estimate import matched_stride

    assert matched_stride(60.0, 30.0, 1) == 2
    assert matched_stride(59.94, 30.0, 1) == 2  # an NTSC phone rate is within the tolerance
    assert matched_stride(120.0, 30.0, 2) == 8  # 4 times the rate at 2 frames a step
    assert matched_stride(30.0, 30.0, 1) is None  # the same rate: nothing to match
    assert matched_stride(45.0, 30.0, 2) is None  # 3 frames a step would do, 45/30 is not whole
    assert matched_stride(45.0, 30.0, 1) is None
    assert matched_stride(15.0, 30.0, 1) is None  # below the training rate
    assert matched_stride(60.0, None, 1) is None and matched_stride(60.0, 30.0, 0) is None


def test_estimate_reads_the_stride_auto_chose_for_the_training_tracks(
    tiny_run: TinyRun, tmp_path: Path
) -> None:
    """Training tracks made with frame_stride 0 ("auto") took what auto chose (2 here, a phase
    of twice the steps): that is the training step, not 1 frame."""
    from types import SimpleNamespace

    from gmvh_core.analysis.estimate import track_config_of

    src = TrackResult.load(tracks_path(tiny_run.tracks, "nut", "c00"))
    assert track_config_of(SimpleNamespace(tracks=tiny_run.tracks), ["nut/c00"])[1] == 1
    auto = replace(src, frame_index=src.frame_index[0] + 2 * np.arange(len(src.frame_index)),
                   config={**src.config, "frame_stride": 0})  # fmt: skip
    auto.save(tracks_path(tmp_path, "nut", "c00"))
    config, stride = track_config_of(SimpleNamespace(tracks=tmp_path), ["nut/c00"])
    assert stride == 2 and config.frame_stride == 0 and config.entry_edge is None


def test_estimate_scales_a_larger_raw_video_to_the_training_size_or_flags_it(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    import cv2

    from gmvh_core.recording import load_clip

    clip = load_clip(tiny_run.data / "pebble" / "c01")
    w, h = clip.meta.width, clip.meta.height
    big = tmp_path / "big.mp4"  # the same view filmed at twice the resolution
    frames = [cv2.resize(f, (2 * w, 2 * h), interpolation=cv2.INTER_CUBIC)
              for f in read_frames(clip.video_path)]  # fmt: skip
    write_video(big, frames, clip.meta.fps)
    args = ["estimate", str(tiny_run.run), "--video", str(big), "--entry-edge", "right",
            "--roi", "66,16,134,134", "--bootstrap", "20", "--json"]  # fmt: skip
    assert main(args) == 0  # scaled to the training clips' longest side
    rep = json.loads(capsys.readouterr().out)
    assert rep["view"]["frame"] == [w, h] and "scale_note" not in rep["view"]
    assert main([*args, "--max-side", "0"]) == 0  # kept at its own size: noted and flagged
    rep = json.loads(capsys.readouterr().out)
    assert rep["view"]["frame"] == [2 * w, 2 * h]
    assert f"the frames are {2 * w}x{2 * h}, the run's training clips' {w}x{h}" in (
        rep["view"]["scale_note"])  # fmt: skip
    assert f"leave out --max-side, or give --max-side {max(w, h)}" in rep["view"]["scale_note"]
    assert rep["view_unlike_training"] and rep["ood"]
    # a view note names the ROI in the raw video's own pixels, as --roi takes them
    args[args.index("--roi") + 1] = "0,0,100,100"
    assert main(args) == 0
    view = json.loads(capsys.readouterr().out)["view"]
    assert view["roi_video_px"] == [0, 0, 100, 100] and view["roi_px"] == [0, 0, 50, 50]
    assert f"ROI 0,0,100,100 of {2 * w}x{2 * h}" in view["note"]
    # a smaller video is not scaled up: flagged, and the note says what would match
    small = tmp_path / "small.mp4"
    half = ((w // 4) * 2, (h // 4) * 2)  # even sides
    write_video(small, [cv2.resize(f, half, interpolation=cv2.INTER_AREA)
                        for f in read_frames(clip.video_path)], clip.meta.fps)  # fmt: skip
    args[args.index("--video") + 1] = str(small)
    args[args.index("--roi") + 1] = "16,4,34,34"
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["view"]["frame"] == list(half) and rep["ood"]
    assert "gmvh does not scale frames up" in rep["view"]["scale_note"]
    folder = ["estimate", str(tiny_run.run), "--video", str(clip.path), "--max-side", "64"]
    assert main(folder) == 2
    assert "--max-side is for a raw video" in capsys.readouterr().err


def test_view_note_gives_the_roi_of_an_odd_sized_video_as_roi_takes_it() -> None:
    """A 641 x 481 video is stored 640 x 480, cropped, not scaled: its ROI is the same."""
    from types import SimpleNamespace

    from gmvh_core.analysis.estimate import view_report

    def roi_of(size: list[int], stored: tuple[int, int]) -> list[int]:
        meta = SimpleNamespace(width=stored[0], height=stored[1], entry_edge="right",
                               roi_px=None, fps=30.0,
                               extra={"ingest": {"video": {"size": size}}})  # fmt: skip
        result = SimpleNamespace(
            config={}, roi=[321, 161, 319, 319], frame_index=[0, 1], frame_stride=1
        )
        view = view_report(SimpleNamespace(meta=meta), result, None, True, 1, raw=True)
        return view["roi_video_px"]

    assert roi_of([641, 481], (640, 480)) == [321, 161, 319, 319]
    assert roi_of([1280, 960], (640, 480)) == [642, 322, 638, 638]


def test_a_frame_of_another_shape_compares_the_roi_by_its_size_in_pixels() -> None:
    """640 x 360 against training's 640 x 480: the same pixel ROI cannot sit at the same
    fractions of both frames, so its size is compared (no advice to pass another --roi)."""
    from types import SimpleNamespace

    from gmvh_core.analysis.estimate import view_report

    train = {"frame": [640, 480], "roi_px": [112, 160, 120, 180], "entry_edge": "right",
             "fps": 30.0}  # fmt: skip

    def view_of(roi: list[int]) -> dict:
        meta = SimpleNamespace(width=640, height=360, entry_edge="right", roi_px=roi, fps=30.0,
                               extra={})  # fmt: skip
        result = SimpleNamespace(config={}, roi=roi, frame_index=[0, 1], frame_stride=1)
        return view_report(SimpleNamespace(meta=meta), result, train, True, 1)

    same = view_of([112, 90, 120, 180])
    assert same["note"] is None and "another shape" in same["shape_note"]
    half = view_of([112, 90, 60, 90])["note"]  # half the size: its ROI, or the frame's scale
    assert "pass --roi and --entry-edge" in half and "give --max-side of the video's own" in half
    assert view_of([112, 90, 90, 135])["note"] is not None  # three quarters (missed before)
    wide = SimpleNamespace(
        width=854, height=480, entry_edge="right", roi_px=None, fps=30.0, extra={}
    )  # (a 16:9 video of the training view: "1.3 times")
    result = SimpleNamespace(config={}, roi=[112, 160, 120, 180], frame_index=[0, 1],
                             frame_stride=1)  # fmt: skip
    note = view_report(SimpleNamespace(meta=wide), result, train, True, 1)["scale_note"]
    assert "span 1.3 times the pixels" in note and "if the view is only wider" in note


def test_an_roi_of_another_size_in_the_same_frame_is_unlike_training() -> None:
    """Half the training ROI's width is 0.09 of the frame off, under the 10% the corners are
    compared by (found by a walkthrough): its sides are compared with their own."""
    from types import SimpleNamespace

    from gmvh_core.analysis.estimate import view_report

    train = {"frame": [640, 480], "roi_px": [112, 160, 120, 180], "entry_edge": "right",
             "fps": 30.0}  # fmt: skip

    def note_of(roi: list[int]) -> str | None:
        meta = SimpleNamespace(width=640, height=480, entry_edge="right", roi_px=roi, fps=30.0,
                               extra={})  # fmt: skip
        result = SimpleNamespace(config={}, roi=roi, frame_index=[0, 1], frame_stride=1)
        return view_report(SimpleNamespace(meta=meta), result, train, True, 1)["note"]

    assert note_of([112, 160, 120, 180]) is None
    assert note_of([114, 158, 126, 175]) is None  # within 10% of each side
    assert "is unlike the run's training clips'" in (note_of([112, 160, 60, 180]) or "")
    assert note_of([112, 160, 120, 150]) is not None  # 17% shorter


def test_estimate_raw_video_with_a_shifted_force_in_ms(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """A force log that starts 1.25 s before the video and counts milliseconds and mN reads,
    with --force-offset-s, --time-unit and --force-unit, as the same log on the video's own
    clock in N."""
    clip = tiny_run.data / "pebble" / "c01"
    raw = tmp_path / "phone.mp4"
    shutil.copyfile(clip / "video.mp4", raw)
    rows = (clip / "force.csv").read_text().strip().splitlines()[1:]
    shifted = ["t_s,fx_n,fy_n"]  # (the columns' names stay; their time unit is ms)
    for row in rows:
        t, fx, fy = row.split(",")
        shifted.append(f"{(float(t) + 1.25) * 1000:.6f},{float(fx) * 1e3!r},{float(fy) * 1e3!r}")
    (tmp_path / "shifted.csv").write_text("\n".join(shifted) + "\n")  # in ms and mN
    base = ["estimate", str(tiny_run.run), "--video", str(raw), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20", "--depth-m", "0.03", "--json"]  # fmt: skip
    phase = ["--phase-start-s", "0.02", "--phase-end-s", "0.95"]  # (on the force's clock)
    assert main([*base, "--force", str(clip / "force.csv"), *phase]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*base, "--force", str(tmp_path / "shifted.csv"), "--time-unit", "ms",
                 "--force-unit", "mN", "--force-offset-s", "1.25", "--phase-start-s", "1.27",
                 "--phase-end-s", "2.2"]) == 0  # fmt: skip
    moved = json.loads(capsys.readouterr().out)
    assert moved["phase"]["start_s"] == pytest.approx(plain["phase"]["start_s"] + 1.25, abs=1e-3)
    # a depth the seen clips (6 cm) were not dragged at: the law's depth squared, untested
    assert plain["depth_note"].startswith(
        "the probe depth, 0.03 m, is outside the seen clips' 0.06 m"
    )
    at_its_depth = [*base[:-2], "0.06", "--force", str(clip / "force.csv"), *phase]
    assert main([*at_its_depth, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["depth_note"] is None
    assert main(at_its_depth) == 0
    assert "warning: the probe depth" not in capsys.readouterr().out
    assert main([*base[:-1], "--force", str(clip / "force.csv"), *phase]) == 0
    assert "  warning: the probe depth, 0.03 m, is outside" in capsys.readouterr().out
    assert moved["force_mean_n"] == pytest.approx(plain["force_mean_n"], rel=1e-3)
    assert moved["density_force"]["value"] == pytest.approx(plain["density_force"]["value"])
    # without the offset the log does not line up with the video, and the error says how
    assert main([*base, "--force", str(tmp_path / "shifted.csv"), "--time-unit", "ms",
                 "--force-unit", "mN", *phase]) == 2  # fmt: skip
    assert "check --force-offset-s and --time-unit" in capsys.readouterr().err
    # a logger's own column names, as gmvh ingest takes them (estimate read t_s, fx_n, fy_n
    # only, whatever --time-unit said; found by a QA sweep)
    named = ["time_ms,Fx,Fy", *(tmp_path / "shifted.csv").read_text().splitlines()[1:]]
    (tmp_path / "named.csv").write_text("\n".join(named) + "\n")
    cols = ["--time-unit", "ms", "--force-unit", "mN", "--force-offset-s", "1.25",
            "--phase-start-s", "1.27", "--phase-end-s", "2.2"]  # fmt: skip
    assert main([*base, "--force", str(tmp_path / "named.csv"), *cols]) == 2
    err = capsys.readouterr().err  # (with the flags that name them: a QA sweep found the hint
    # lost when estimate's ingest alone read a raw video's --force)
    assert "missing column(s) t_s" in err and "name the columns with --time-col" in err
    assert main([*base, "--force", str(tmp_path / "named.csv"), *cols, "--time-col", "time_ms",
                 "--fx-col", "Fx", "--fy-col", "Fy"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["force_mean_n"] == pytest.approx(
        moved["force_mean_n"])  # fmt: skip
    assert main([*base, "--time-col", "time_ms", *phase]) == 2  # (no --force to describe)
    assert "the column flags describe --force; give --force too" in capsys.readouterr().err
    # a clip folder's --force on another clock (the log 1.25 s ahead): --force-offset-s puts
    # it on the clip's own (it was refused: the sweep's "only --time-unit is suggested")
    folder = [*base[:3], str(clip), "--bootstrap", "20", "--depth-m", "0.03", "--json"]
    assert main([*folder, "--force", str(clip / "force.csv")]) == 0
    own = json.loads(capsys.readouterr().out)
    ahead = [*folder, "--force", str(tmp_path / "shifted.csv"), "--time-unit", "ms",
             "--force-unit", "mN"]  # fmt: skip
    assert main(ahead) == 2
    err = capsys.readouterr().err
    assert "check --time-unit, and --force-offset-s T where it was recorded on another" in err
    assert main([*ahead, "--force-offset-s", "0.5"]) == 2  # a wrong T: said in the log's
    # own times (they were quoted moved by the T guessed, 0.750.. for 1.250..)
    assert "force covers 1.250.." in capsys.readouterr().err
    assert main([*ahead, "--force-offset-s", "1.25"]) == 0
    assert json.loads(capsys.readouterr().out)["force_mean_n"] == pytest.approx(
        own["force_mean_n"], rel=1e-3)  # fmt: skip
    for given in ("0", "1.0"):  # (0 too: with several videos it was "given", alone not)
        assert main([*base, "--force-offset-s", given, *phase]) == 2
        assert "give --force too" in capsys.readouterr().err
    assert main([*base, "--force-offset-s", "1.0", *phase]) == 2  # (it moved the phase's
    # clock, with no force to line up: as ingest refuses it; found by a QA sweep)
    assert "--force-offset-s and the column flags describe --force; give --force too" in (
        capsys.readouterr().err)  # fmt: skip
    # an untared log (a sensor offset, at rest for 1.25 s before the video): --tare-s zeroes it
    off = ["t_s,fx_n,fy_n"] + [f"{t / 100:.2f},0.05,-0.02" for t in range(125)]
    for row in rows:
        t, fx, fy = (float(v) for v in row.split(","))
        off.append(f"{t + 1.25:.6f},{fx + 0.05!r},{fy - 0.02!r}")
    (tmp_path / "untared.csv").write_text("\n".join(off) + "\n")
    late = ["--force-offset-s", "1.25", "--phase-start-s", "1.27", "--phase-end-s", "2.2"]
    assert main([*base, "--force", str(tmp_path / "untared.csv"), *late, "--tare-s", "1"]) == 0
    tared = json.loads(capsys.readouterr().out)
    assert tared["force_mean_n"] == pytest.approx(plain["force_mean_n"], rel=1e-3)
    assert main([*base, "--force", str(tmp_path / "untared.csv"), *late]) == 0
    assert json.loads(capsys.readouterr().out)["force_mean_n"] != pytest.approx(
        plain["force_mean_n"], rel=1e-3
    )


def test_analyze_refuses_external_tracks_of_another_data_set_before_any_work(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """It trained IF and the controls first (minutes on a full run), then refused (found by a
    walkthrough). Tracks of another data set, or missing a clip's file, are refused at once."""
    other = tmp_path / "other_data"  # another data set: its first clip another recording
    shutil.copytree(tiny_run.data, other)
    meta = sorted(other.glob("*/*/meta.json"))[0]
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "seed": 12345}))
    tracks = tmp_path / "tracks"  # (as `gmvh track` makes them: naming their data set)
    shutil.copytree(tiny_run.tracks, tracks)
    (tracks / "tracking.json").write_text(json.dumps({"data": str(tiny_run.data)}))
    before = _listing(tiny_run.run)
    argv = ["analyze", str(tiny_run.run), "--seeds", "1", "--external", str(other), str(tracks)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{tracks}: these tracks are of the data set {tiny_run.data}, not {other}" in err
    copy = tmp_path / "copy_data"  # the same recordings, but a clip's tracks file is gone
    shutil.copytree(tiny_run.data, copy)
    gone = next(tracks.glob("*/*/tracks.npz"))
    gone.unlink()
    argv = ["analyze", str(tiny_run.run), "--seeds", "1", "--external", str(copy), str(tracks)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{gone}: tracks file not found, of {copy}'s clip" in err
    assert _listing(tiny_run.run) == before


def test_analyze_controls_and_resumable_lomo(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    import shutil

    own = ["analyze", str(tiny_run.run), "--external", str(tiny_run.data), str(tiny_run.tracks)]
    assert main(own) == 2  # the run's own clips are no external set
    assert "--external: this is the run's own data set" in capsys.readouterr().err
    other = tmp_path / "other_data"  # (the same clips in another folder: an external set)
    shutil.copytree(tiny_run.data, other)
    args = ["analyze", str(tiny_run.run), "--seeds", "2", "--seed-epochs", "1", "--lomo",
            "--lomo-clips", "4", "--lomo-epochs", "1", "--external", str(other),
            str(tiny_run.tracks)]  # fmt: skip
    assert main(args) == 0
    res = json.loads((tiny_run.run / "properties.json").read_text())
    assert res["provenance"]["git_commit"] and "torch" in res["provenance"]["packages"]
    assert set(res["summary"]) == {"trained", "pca_tracks", "visibility_pca", "first_frame",
                                   "first_step_pca", "untrained", "chance"}  # fmt: skip
    assert res["summary"]["trained"]["unseen_size_rho"][2] == 2  # two seeds scored
    assert res["summary"]["trained"]["unseen_size_rho_clips"][2] == 2  # (and of every clip)
    md = (tiny_run.run / "properties.md").read_text()
    assert "size rho, each unseen clip" in md and "against each control, clip by clip" in md
    # the trained latent against each control on the same unseen clips, for each trained seed
    unseen_clips = res["per_seed"]["trained"][0]["unseen_size_by_clip"]
    assert unseen_clips and all(k.split("/")[0] in res["per_seed"]["trained"][0]
                                ["unseen_materials"] for k in unseen_clips)  # fmt: skip
    assert set(res["clip_comparison"]) == set(res["summary"]) - {"trained"}
    assert all(len(rows) == 2 for rows in res["clip_comparison"].values())
    # (c') reads the first step of motion (the first step itself, the seeding grid, read n/a)
    assert res["summary"]["first_step_pca"]["unseen_size_rho"][2] == 1
    # (c) is a trained first-frame (IF) model per seed, with the trained seeds' splits
    assert len(res["per_seed"]["first_frame"]) == 2
    for s in (0, 1):
        ff = tiny_run.run / "controls" / "first_frame" / f"s{s}"
        cfg = json.loads((ff / "config.json").read_text())
        assert cfg["model"] == "if" and cfg["seed"] == s and cfg["latent_dim"] == 4
    assert json.loads((ff / "split.json").read_text()) == json.loads(
        (tiny_run.run / "seeds" / "s1" / "split.json").read_text())  # fmt: skip
    assert all(not r["tracking_failed_by_material"] for r in res["per_seed"]["first_frame"])
    assert len(res["per_seed"]["untrained"]) == 2 and len(res["per_seed"]["pca_tracks"]) == 1
    rho = res["summary"]["chance"]["unseen_size_rho"][0]
    assert rho is None or -1.0 <= rho <= 1.0
    lomo = res["lomo"]
    assert lomo["materials"] == sorted(MATERIALS) and lomo["seeds"] == [0, 1]
    # force density is what the force path measures: all materials ordered from F/H^2
    assert lomo["methods"]["trained"]["density_force"]["mean"] > 0.8
    done = sorted((tiny_run.run / "lomo").glob("*/s*/lomo_result.json"))
    assert len(done) == 2 * len(MATERIALS)
    # each fold keeps each method's OOD flag rate of the held-out material's clips
    for path in done:
        for est in json.loads(path.read_text())["methods"].values():
            assert 0.0 <= est["ood_rate_video"] <= 1.0 and 0.0 <= est["ood_rate_force"] <= 1.0
    assert set(lomo["flagged_video"]) == {"0", "1"} and set(lomo["ood_rate_video"]) == set(
        MATERIALS
    )
    assert "size rho, the materials not flagged" in md and "flagged, by seed: seed 0: " in md
    assert all(json.loads(p.read_text())["provenance"]["git_commit"] for p in done)
    stamps = [p.stat().st_mtime_ns for p in done]
    assert main(args) == 0  # resumes: nothing retrained
    assert [p.stat().st_mtime_ns for p in done] == stamps
    # a fold result from before the force law's tracks form is estimated again from the
    # fold's trained model (not retrained)
    old = json.loads(done[0].read_text())
    for m in old["methods"].values():
        for key in ("density_force_tracks", "density_force_auto"):
            m.pop(key, None)
    done[0].write_text(json.dumps(old))
    older = json.loads(done[1].read_text())  # and one from before the visibility control
    del older["methods"]["visibility_pca"]
    done[1].write_text(json.dumps(older))
    oldest = json.loads(done[2].read_text())  # and one of the first time step's control
    del oldest["methods_version"]
    oldest["methods"]["first_step_pca"] = {"stale": True}
    done[2].write_text(json.dumps(oldest))
    ckpt = done[0].parent / "checkpoints" / "best.pt"
    ckpt_stamp = ckpt.stat().st_mtime_ns
    assert main(args) == 0
    again = json.loads(done[0].read_text())
    assert "density_force_auto" in again["methods"]["trained"]
    assert "visibility_pca" in json.loads(done[1].read_text())["methods"]
    redone = json.loads(done[2].read_text())
    assert redone["methods_version"] == 3 and "stale" not in redone["methods"]["first_step_pca"]
    assert set(lomo["methods"]) == set(FOLD_METHODS)
    assert ckpt.stat().st_mtime_ns == ckpt_stamp
    # other LOMO settings never reuse these folds silently
    other = [*args[:8], "5", *args[9:]]  # --lomo-clips 5
    assert main(other) == 2
    err = capsys.readouterr().err
    assert "made with 4 clips per material and 1 epochs, not 5 and 1" in err
    assert "lomo_result.json" in err
    # nor retrained seeds of other epochs; other calibration settings re-score the folds
    assert main([*args[:5], "2", *args[6:]]) == 2  # --seed-epochs 2
    err = capsys.readouterr().err
    assert "seeds/s1/done.json: made with epochs 1, not 2" in err
    assert main([*args, "--force-form", "latent"]) == 0
    assert json.loads(done[0].read_text())["calibration"]["force_form"] == "latent"
    assert ckpt.stat().st_mtime_ns == ckpt_stamp  # estimated again, not retrained
    ext = res["external"][0]
    assert set(ext["flag_rate"]) == set(MATERIALS)
    assert all(0.0 <= r <= 1.0 for r in ext["flag_rate"].values())
    assert all(ext["flag_rate"][n] >= ext["tracking_failed_rate"][n] for n in MATERIALS)
    assert ext["score"]["alpha"] == 0.05 and ext["with_force"] == dict.fromkeys(MATERIALS, 1.0)
    own = res["ood_own"]
    assert set(own["flag_rate"]) == set(MATERIALS) and own["kind"]["grit"] == "unseen"
    assert own["kind"]["fine"] == "seen"
    flagged, n = own["heldout_loo"]["video"]  # each held-out clip against the others
    assert n == own["score"]["n_heldout_video"] and 0 <= flagged <= n
    assert res["summary"]["trained"]["ood_rate_seen_heldout_loo"][0] == pytest.approx(
        np.mean([r["ood_rate_seen_heldout_loo"] for r in res["per_seed"]["trained"]]))  # fmt: skip
    for r in res["per_seed"]["trained"]:  # (against their own threshold the held-out clips
        # read its alpha quantile, 0.045 of 200 for every method: no such rate is reported)
        assert "ood_rate_seen_heldout" not in r and 0 <= r["ood_rate_seen_heldout_loo_force"] <= 1
    md = (tiny_run.run / "properties.md").read_text()
    assert "Leave-one-material-out" in md and "pca_tracks" in md
    assert f"Made by gmvh at commit `{res['provenance']['git_commit']}`" in md
    assert "Out-of-distribution flag on the run's own clips" in md and "conformal" in md
    assert "(leave-one-out; the rates above" in md and f"video alone {flagged} of {n}" in md
    assert "heldout_video" not in ext["score"]  # the held-out parts stay in calibration.json
    n_held = own["score"]["n_heldout_video"]  # few clips: each part over a lower quantile
    q = min(0.75, max(0.5, 1 - 6 / n_held))
    assert f"quantile of it over the held-out seen clips ({q:.3f} video alone" in md
    assert not math.isnan(lomo["methods"]["trained"]["density_force"]["mean"])
    assert "first_frame" in lomo["methods"] and "first-frame-only model" in md
    # every force-law form is scored, and the one gmvh estimate uses is the seen-CV choice
    for r in res["per_seed"]["trained"]:
        cv = r["force_cv_rmse"]
        assert r["force_form"] == min(cv, key=cv.get)
        assert -1.0 <= r["unseen_density_force_auto_rho"] <= 1.0
    assert {"density_force_tracks", "density_force_auto"} <= set(lomo["methods"]["trained"])
    assert "density rho, force / tracks law" in md and "seed 0: " in md
    assert len(list((tiny_run.run / "lomo").glob("*/s*/first_frame/done.json"))) == 12


def test_lomo_places_the_held_out_material_among_the_seen_ones() -> None:
    """`size_rel` is the fraction of the seen materials whose mean prediction lies below the
    held-out one's (ties count half): counting those above it turned the smallest into 1 and
    the largest into 0."""
    from gmvh_core.analysis.lomo import _place

    pred = np.array([1.0, 1.2, 2.0, 3.0, 3.0, 5.0, 2.0, math.nan])  # clips' predictions
    mats = ["a", "a", "b", "c", "c", "d", "x", "x"]  # the held-out x's mean: 2.0 (NaN left out)
    seen = ["a", "b", "c", "d"]  # means 1.1, 2.0, 3.0, 5.0
    assert _place(pred, mats, "x", seen) == 0.375  # a below, b tied (half), c and d above
    assert _place(pred, mats, "a", ["b", "c", "d"]) == 0.0  # the smallest
    assert _place(pred, mats, "d", ["a", "b", "c"]) == 1.0  # the largest
    assert _place(pred, mats, "c", ["a", "d"]) == 0.5
    assert _place(pred, mats, "b", ["x"]) == 0.5  # all tied
    assert math.isnan(_place(pred, mats, "x", []))
    assert math.isnan(_place(np.full(8, math.nan), mats, "x", seen))


def test_ood_sample_counts_settled_beds(tiny_run: TinyRun) -> None:
    from gmvh_core.analysis.calibrate import CalibrationConfig
    from gmvh_core.analysis.embed import calibrate, embed_run
    from gmvh_core.analysis.estimate import _sample
    from gmvh_core.analysis.known import from_dataset
    from gmvh_core.learn.run import load_run
    from gmvh_core.recording import load_dataset

    run = load_run(tiny_run.run)
    emb = embed_run(run)
    known = from_dataset(load_dataset(tiny_run.data))
    held = [i for i, s in enumerate(emb.splits) if s in ("val", "test")]
    own = calibrate(emb, known, CalibrationConfig()).ood_score
    assert own is not None and own.n_heldout_beds == own.n_heldout_video == len(held)
    # every clip of a material dragged through one bed: one bed per seen material held out
    one_bed = replace(emb, beds=list(emb.materials))
    o = calibrate(one_bed, known, CalibrationConfig()).ood_score
    assert o is not None and o.n_heldout_beds == len({emb.materials[i] for i in held}) < len(held)
    n, beds = o.n_heldout_video, o.n_heldout_beds
    text = _sample({"heldout_clips": n, "heldout_beds": beds})
    assert (
        text
        == f"{n} held-out seen clips on {beds} settled beds (a new bed may be flagged more often)"
    )
    assert _sample({"heldout_clips": n, "heldout_beds": n}) == f"{n} held-out seen clips"
    assert _sample({}) == "held-out seen clips"  # an estimate written before the counts


def test_ood_force_sample_counts_its_own_beds(tiny_run: TinyRun) -> None:
    from gmvh_core.analysis.calibrate import CalibrationConfig
    from gmvh_core.analysis.embed import calibrate, embed_run
    from gmvh_core.analysis.estimate import _heldout_beds
    from gmvh_core.analysis.known import from_dataset
    from gmvh_core.learn.run import load_run
    from gmvh_core.recording import load_dataset

    emb = embed_run(load_run(tiny_run.run))
    known = from_dataset(load_dataset(tiny_run.data))
    held = [i for i, s in enumerate(emb.splits) if s in ("val", "test")]
    assert emb.force_feats is not None
    # one bed per clip, and the force of every held-out clip of the first seen material lost
    lost = [i for i in held if emb.materials[i] == emb.materials[held[0]]]
    feats = emb.force_feats.copy()
    feats[lost] = np.nan
    part = replace(emb, beds=[f"bed{i}" for i in range(len(emb.keys))], force_feats=feats)
    o = calibrate(part, known, CalibrationConfig()).ood_score
    assert o is not None and o.n_heldout_beds == o.n_heldout_video == len(held)
    assert o.n_heldout_force == o.n_heldout_beds_force == len(held) - len(lost) > 0
    assert _heldout_beds(o, force=False) == len(held)
    assert _heldout_beds(o, force=True) == len(held) - len(lost)
    # a calibration written before the force sample's count: known only if all clips had force
    old = replace(o, n_heldout_beds_force=None)
    assert _heldout_beds(old, force=True) is None
    full = calibrate(replace(part, force_feats=emb.force_feats), known, CalibrationConfig())
    assert full.ood_score is not None
    assert _heldout_beds(replace(full.ood_score, n_heldout_beds_force=None), force=True) == len(
        held
    )


def test_classifier_hidden_layer_ranked_like_the_main_latent(tiny_run: TinyRun, tmp_path) -> None:
    from gmvh_core.learn.evaluate import ablation, classifier_pairs
    from gmvh_core.learn.run import load_run

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)  # the session's run stays as it is
    cls = ablation(load_run(run_dir), "classifier", model="classifier", epochs=2)
    pairs = classifier_pairs(cls)
    ranking = pairs["ranking"]
    assert len(ranking) == 6 and pairs["best"] == ranking[0]  # 4 dims: 6 pairs, best first
    assert all(-1 <= p["size_rho"] <= 1 and -1 <= p["density_rho"] <= 1 for p in ranking)
    scores = [p["score"] for p in ranking]
    assert scores == sorted(scores, reverse=True)


def test_stale_calibration_is_made_again_with_its_own_settings(
    tiny_run: TinyRun, tmp_path: Path
) -> None:
    """A calibration.json of an older OOD score is remade when a run is estimated, with the
    settings it was made with; one made on class marks is not remade without them."""
    from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration
    from gmvh_core.analysis.estimate import load_calibration
    from gmvh_core.analysis.ood import OOD_SCORE_VERSION

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)  # the session's run stays as it is
    path = run_dir / CALIBRATION_NAME

    def make_stale() -> None:
        d = json.loads(path.read_text())
        d["ood_score"]["version"] = OOD_SCORE_VERSION - 1
        d["config"]["an_old_setting"] = 1  # settings this gmvh no longer has are left out
        path.write_text(json.dumps(d))

    assert main(["embed", str(run_dir), "--force-form", "size", "--pair", "1,3"]) == 0
    make_stale()
    cal = load_calibration(run_dir)
    assert cal.ood_score is not None and cal.ood_score.version == OOD_SCORE_VERSION
    assert cal.config["force_form"] == "size" and "an_old_setting" not in cal.config
    pairs = json.loads((run_dir / "axis_pairs.json").read_text())  # (it was reset: QA sweep)
    assert pairs["chosen"] == [1, 3] and pairs["chosen_by"] == "--pair"
    assert Calibration.load(path).config == cal.config  # written back
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({"fine": {"size": "small"}, "bean": {"size": "medium"},
                                 "pebble": {"size": "large"}}))  # fmt: skip
    assert main(["embed", str(run_dir), "--marks", str(marks)]) == 0
    make_stale()
    before = path.read_text()
    with pytest.raises(GmvhError, match=r"class marks: run `gmvh embed .* --marks FILE`"):
        load_calibration(run_dir)
    assert path.read_text() == before  # the user's calibration is left as it was


def test_a_run_trained_since_its_calibration_is_calibrated_again(
    tiny_run: TinyRun, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """`gmvh train --resume` changes the model: the calibration (made from the older
    checkpoint, which it records) is remade by estimate, and the workbench says the latent
    map is an older model's until `gmvh embed` runs."""
    from gmvh_core.analysis.calibrate import CALIBRATION_NAME, Calibration, model_id
    from gmvh_core.analysis.estimate import load_calibration
    from workbench.sources import load_run_data

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    assert main(["embed", str(run_dir)]) == 0
    first = Calibration.load(run_dir / CALIBRATION_NAME).model
    assert first == model_id(run_dir)
    argv = [
        "train",
        "--data",
        str(tiny_run.data),
        "--tracks",
        str(tiny_run.tracks),
        "--out",
        str(run_dir),
        "--preset",
        "tiny",
        "--resume",
        "--epochs",
        "4",
        "--threads",
        "1",
    ]
    assert main([*argv, *[f for u in UNSEEN for f in ("--unseen", u)]]) == 0
    assert model_id(run_dir) != first
    with caplog.at_level("WARNING"):
        assert any("earlier checkpoint" in w for w in load_run_data(run_dir).warnings)
    assert "made from an earlier checkpoint of this run" in caplog.text
    with caplog.at_level("INFO"):
        cal = load_calibration(run_dir)
    assert "was made from an earlier checkpoint of this run" in caplog.text
    assert cal.model == model_id(run_dir) == Calibration.load(run_dir / CALIBRATION_NAME).model


def test_estimate_refuses_foreign_inputs(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    """A calibration of another latent size, a clip folder's non-video file as --video: one
    line naming the file. A --force CSV with a BOM, semicolons and comments reads as ingest
    reads it, giving the same estimate as the clean file."""
    clip = tiny_run.data / "nut" / "c00"
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    cal_path = run_dir / "calibration.json"
    if not cal_path.is_file():  # (run alone: no earlier test embedded the run)
        assert main(["embed", str(run_dir)]) == 0
        capsys.readouterr()
    d = json.loads(cal_path.read_text())
    d["latent_mean"], d["latent_std"] = d["latent_mean"][:-1], d["latent_std"][:-1]
    cal_path.write_text(json.dumps(d))
    assert main(["estimate", str(run_dir), "--video", str(clip), "--bootstrap", "20"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"gmvh: error: {cal_path}: not a calibration of this shape")
    assert "run `gmvh embed RUN` to make it again" in err
    # (the cut fields named, of the size the other fields agree on: not the others, as when
    # latent_mean's length was taken for the truth)
    dim = len(d["ref_latents"][0])
    assert f"(latent_mean must be {dim} numbers; latent_std must be {dim} numbers)" in err
    args = ["estimate", str(tiny_run.run), "--video", str(clip / "force.csv")]
    assert main(args) == 2
    assert f"{clip / 'force.csv'}: a file of the clip {clip}, not its video" in (
        capsys.readouterr().err
    )
    rows = (clip / "force.csv").read_text().splitlines()
    odd = tmp_path / "force_excel.csv"
    odd.write_text("\ufeff# exported\n" + "\n".join(r.replace(",", ";") for r in rows) + "\n")
    base = ["estimate", str(tiny_run.run), "--video", str(clip), "--bootstrap", "20", "--json"]
    assert main([*base, "--force", str(clip / "force.csv")]) == 0
    clean = json.loads(capsys.readouterr().out)
    assert main([*base, "--force", str(odd)]) == 0
    assert json.loads(capsys.readouterr().out)["density_force"] == clean["density_force"]
    logger = tmp_path / "force_logger.csv"  # (an instrument's preamble, without #)
    logger.write_text("Instrument: ATI Nano17, s/n 1\nRate: 1 kHz\n" + "\n".join(rows) + "\n")
    assert main([*base, "--force", str(logger), "--skip-rows", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["density_force"] == clean["density_force"]


def test_estimate_bad_inputs_are_one_line_errors(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    """A missing, NaN, infinite or cut-off --force, an ROI outside a raw video's frame and a
    file that is no video: exit 2 and one line naming the file and the problem."""
    clip = tiny_run.data / "nut" / "c00"
    lines = (clip / "force.csv").read_text().splitlines()
    assert lines[0] == "t_s,fx_n,fy_n"

    def force(name: str, body: list[str]) -> Path:
        p = tmp_path / name
        p.write_text("\n".join(body) + "\n")
        return p

    row = lines[5].split(",")
    bad = {
        tmp_path / "none.csv": "not found",
        force("nan.csv", [*lines[:5], f"{row[0]},nan,{row[2]}", *lines[6:]]): "line 6",
        force("inf.csv", [*lines[:5], f"{row[0]},{row[1]},-inf", *lines[6:]]): "line 6",
        force("cut.csv", [*lines[:-1], lines[-1].split(",")[0] + ","]): f"line {len(lines)}",
    }
    for path, why in bad.items():
        args = ["estimate", str(tiny_run.run), "--video", str(clip), "--force", str(path)]
        assert main(args) == 2, path
        err = capsys.readouterr().err.strip()  # (read before the calibration is made)
        assert err.startswith(f"gmvh: error: {path}: ") and why in err, err
        assert len(err.splitlines()) == 1, err
    ms = force("ms.csv", [lines[0]] + [  # a log in ms (from 0.5 s) read as seconds
        ",".join([str(1000 * (float(r.split(",")[0]) + 0.5))] + r.split(",")[1:])
        for r in lines[1:]
    ])  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:  # said before any tracking
        mp.setattr("gmvh_core.analysis.estimate.clip_tracks", _no_tracking)
        assert main(["estimate", str(tiny_run.run), "--video", str(clip), "--force", str(ms)]) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith(f"gmvh: error: {ms}: force covers") and "check --time-unit" in err
    named = force("named.csv", ["time_ms,Fx_mN,Fy_mN", *lines[1:]])  # a logger's own names
    assert main(["estimate", str(tiny_run.run), "--video", str(clip), "--force", str(named)]) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith(f"gmvh: error: {named}: missing column(s) t_s, fx_n, fy_n"), err
    assert "(name the columns with --time-col, --fx-col and --fy-col, or --force-col" in err
    for unit in (["--time-unit", "ms"], ["--force-unit", "mN"], ["--skip-rows", "3"]):
        assert main(["estimate", str(tiny_run.run), "--video", str(clip), *unit]) == 2
        assert "describe --force; give --force too" in _error_line(capsys.readouterr().err)
    lines_of = (clip / "force.csv").read_text().splitlines()
    preamble = force("preamble.csv", ["Instrument: ATI Nano17", "Rate: 1 kHz", *lines_of])
    assert (
        main(["estimate", str(tiny_run.run), "--video", str(clip), "--force", str(preamble)]) == 2
    )
    err = _error_line(capsys.readouterr().err)
    assert "line 3 holds the columns: give --skip-rows 2" in err, err
    raw = tmp_path / "phone.mp4"
    shutil.copyfile(clip / "video.mp4", raw)
    assert main(["estimate", str(tiny_run.run), "--video", str(raw), "--roi", "0,0,5000,40"]) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith(f"gmvh: error: {raw}: ") and "not inside the" in err, err
    short = ["--phase-start-s", "0.1", "--phase-end-s", "0.3"]  # fewer frames than the steps
    assert main(["estimate", str(tiny_run.run), "--video", str(raw), *short]) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith(f"gmvh: error: {raw}: its constant-velocity phase 0.10..0.30 s (from "
                          "--phase-start-s/--phase-end-s) holds "), err  # fmt: skip
    assert "give --phase-start-s/--phase-end-s to span" in err, err  # (no force: no clock)
    frames = list(read_frames(raw))
    cut = tmp_path / "cut.mp4"  # the whole video is shorter than the steps: no flag can help
    write_video(cut, frames[:10], 30.0)
    assert main(["estimate", str(tiny_run.run), "--video", str(cut)]) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith(f"gmvh: error: {cut}: the video holds 10 frames (0.33 s), and the run "
                          "tracks "), err  # fmt: skip
    assert err.endswith("film a longer drag") and "--phase" not in err, err
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    assert main(["estimate", str(tiny_run.run), "--video", str(junk)]) == 2
    err = _error_line(capsys.readouterr().err)
    assert err.startswith(f"gmvh: error: {junk}: "), err


def _no_tracking(*args: object, **kwargs: object) -> None:
    raise AssertionError("tracked before the inputs were checked")


def _error_line(err: str) -> str:
    """The error line of a command's stderr, which may start with progress bars (a
    calibration made on the way): the one line after them, and no traceback."""
    assert "Traceback" not in err, err
    lines = [x for x in re.split(r"[\r\n]", err) if x.strip()]
    assert lines[-1].startswith("gmvh: error: "), err
    assert sum(x.startswith("gmvh: error: ") for x in lines) == 1, err
    return lines[-1]


def test_only_embed_refits_the_tracks_basis_its_calibration_uses(tiny_run: TinyRun) -> None:
    """calibration.json's track weights belong to RUN/track_basis.npz: readers of the run
    (analyze, evaluate) project on the saved basis and never replace it; `gmvh embed` (what
    writes the calibration) fits it again."""
    from gmvh_core.analysis.calibrate import CalibrationConfig
    from gmvh_core.analysis.embed import embed_run, own_embedding, save_calibration
    from gmvh_core.learn.run import load_run

    assert main(["embed", str(tiny_run.run)]) == 0
    path = tiny_run.run / "track_basis.npz"
    fitted = TrackBasis.load(path)
    other = replace(fitted, comps=-fitted.comps)  # as if fit on other tracks
    other.save(path)
    emb = embed_run(load_run(tiny_run.run), keep_x=True)
    assert emb.x is not None and emb.track_pcs is not None
    np.testing.assert_array_equal(TrackBasis.load(path).comps, other.comps)  # kept
    np.testing.assert_allclose(emb.track_pcs, other.project(emb.x), rtol=1e-5, atol=1e-6)
    _, emb, _, cal = own_embedding(tiny_run.run, None, CalibrationConfig())
    np.testing.assert_array_equal(TrackBasis.load(path).comps, other.comps)  # not yet saved
    save_calibration(tiny_run.run, emb, cal)  # (with the calibration made on it)
    np.testing.assert_allclose(TrackBasis.load(path).comps, fitted.comps, rtol=1e-5, atol=1e-6)


def test_a_model_that_encodes_nan_is_one_error_naming_the_run(tiny_run: TinyRun) -> None:
    from gmvh_core.analysis.embed import embed_run
    from gmvh_core.learn.run import load_run

    run = load_run(tiny_run.run)
    encode = run.encode

    def diverged(x, force=None):
        z = encode(x, force)
        z[1] = np.nan
        return z

    run.encode = diverged  # type: ignore[method-assign]
    keys = sorted(run.split.part_of())
    with pytest.raises(GmvhError, match=f"to a non-finite latent, first {keys[1]}") as err:
        embed_run(run)
    assert err.value.where == str(tiny_run.run)


def test_a_checkpoint_of_another_config_is_one_line_in_every_command(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """A run folder whose best.pt was trained with another latent size (its config.json says
    6): embed, evaluate, analyze and estimate each refuse it with exit 2 and one line naming
    the checkpoint."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run, ignore=shutil.ignore_patterns("seeds", "controls", "lomo"))
    cfg = json.loads((run / "config.json").read_text())
    cfg["latent_dim"] = 6
    (run / "config.json").write_text(json.dumps(cfg))
    clip = tiny_run.data / "nut" / "c00"
    for argv in (["embed", str(run)], ["evaluate", str(run)], ["analyze", str(run)],
                 ["estimate", str(run), "--video", str(clip)]):  # fmt: skip
        assert main(argv) == 2, argv
        err = _error_line(capsys.readouterr().err)
        assert err.startswith(f"gmvh: error: {run / 'checkpoints' / 'best.pt'}: "), err
        assert "latent_dim=4" in err, err


def test_a_run_with_two_seen_materials_is_embedded_without_a_ranking(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """Two seen materials calibrate, but order nothing: embed writes its files and says why no
    pair is ranked, the workbench shows the scores as n/a (not 0.00), and evaluate's
    classifier check names the reason (not 'no classes are known')."""
    from gmvh_core.learn.config import make_config
    from gmvh_core.learn.evaluate import classifier_pairs
    from gmvh_core.learn.run import load_run
    from gmvh_core.learn.train import train_run
    from workbench.sources import read_axis_pairs

    unseen = sorted(set(MATERIALS) - {"fine", "bean"})
    cfg = make_config("tiny", data=str(tiny_run.data), tracks=str(tiny_run.tracks),
                      unseen=unseen, epochs=2, threads=1)  # fmt: skip
    run = train_run(cfg, tmp_path / "two")
    capsys.readouterr()
    assert main(["embed", str(run)]) == 0
    out = capsys.readouterr().out
    assert "note: size: 2 of the 2 ranked materials have a size (at least 3 are needed)" in out
    pairs = read_axis_pairs(run / "axis_pairs.json")
    assert len(pairs) == 6 and all(math.isnan(p.score) for p in pairs)
    assert pairs[0].label() == "z0/z1: score n/a (leave-one-material-out: size n/a, density n/a)"
    why = classifier_pairs(load_run(run))["why_none"]
    assert why.startswith("size: 2 of the 2 ranked materials") and "density: 2 of the 2" in why
    # one material marked: no size can be read, and the estimate says why
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({"fine": {"size": "small"}, "bean": {"density": "light"}}))
    assert main(["embed", str(run), "--marks", str(marks)]) == 0
    capsys.readouterr()
    clip = tiny_run.data / "fine" / "c00"
    assert main(["estimate", str(run), "--video", str(clip), "--bootstrap", "20", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["size"] is None and rep["size_note"].startswith(
        "1 seen material(s) with a known size in the calibration, at least 2 needed"
    )
    assert main(["estimate", str(run), "--video", str(clip), "--bootstrap", "20"]) == 0
    assert "size: not available (1 seen material(s) with a known size" in capsys.readouterr().out


def test_a_data_set_named_by_material_never_takes_the_runs_own_file_name(tmp_path: Path) -> None:
    from gmvh_core.analysis.embed import by_material_path, external_latents_path

    run = tmp_path / "run"
    for name in ("by_material", "by_material_x"):
        path = external_latents_path(run, tmp_path / name)
        assert path.name == f"latents_data_{name}.csv"
        assert by_material_path(path).name != "latents_by_material.csv"
    assert external_latents_path(run, tmp_path / "phone").name == "latents_phone.csv"


def test_two_data_sets_of_one_folder_name_keep_their_own_latents(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """Embedding a/data and then b/data into one run wrote both to RUN/latents_data.csv: the
    second replaced the first's, and the workbench placed them as the first's clips (found in
    session 48). RUN/external_latents.json records which data set each file holds."""
    from gmvh_core.analysis.embed import external_latents_path, read_external_index

    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    made = []
    for side in ("a", "b"):
        data, tracks = tmp_path / side / "data", tmp_path / side / "tracks"
        shutil.copytree(tiny_run.data, data)
        shutil.copytree(tiny_run.tracks, tracks)  # (its tracks: no record names a data set)
        assert main(["embed", str(run), "--data", str(data), "--tracks", str(tracks)]) == 0
        capsys.readouterr()
        made.append(external_latents_path(run, data))
    assert made[0].name == "latents_data.csv" and made[1].name.startswith("latents_data-")
    assert made[0].is_file() and made[1].is_file()
    assert read_external_index(run) == {
        made[0].name: str((tmp_path / "a" / "data").resolve()),
        made[1].name: str((tmp_path / "b" / "data").resolve()),
    }
    # embedding a/data again goes to its own file, not to the name's next free one
    assert main(["embed", str(run), "--data", str(tmp_path / "a" / "data"), "--tracks",
                 str(tmp_path / "a" / "tracks")]) == 0  # fmt: skip
    assert sorted(p.name for p in run.glob("latents*data*.csv")) == sorted(
        [made[0].name, made[1].name, made[0].name.replace("latents", "latents_by_material"),
         made[1].name.replace("latents", "latents_by_material")])  # fmt: skip


def test_analyze_checks_its_materials_before_any_training(
    tiny_run: TinyRun, monkeypatch: pytest.MonkeyPatch, capsys, caplog
) -> None:
    """Too few materials for --lomo was found after the seeds and controls had trained; too
    few unseen materials for a rank correlation was never said (n/a columns)."""
    import gmvh_core.analysis.analyze as A
    import gmvh_core.analysis.lomo as lomo
    import gmvh_core.learn.run as R

    monkeypatch.setattr(lomo, "LOMO_MIN_MATERIALS", len(MATERIALS) + 1)
    monkeypatch.setattr(A, "embed_run", None)  # nothing may be embedded or trained first
    assert main(["analyze", str(tiny_run.run), "--lomo", "--lomo-clips", "4"]) == 2
    assert f"--lomo needs at least {len(MATERIALS) + 1} materials" in capsys.readouterr().err
    run = R.load_run(tiny_run.run)
    three = list(run.split.unseen_materials)
    run.split.unseen_materials = run.split.unseen_materials[:2]
    monkeypatch.setattr(R, "load_run", lambda _: run)
    with caplog.at_level("WARNING"), pytest.raises(TypeError):  # (past the checks: embed_run)
        A.analyze(tiny_run.run, A.AnalyzeConfig(seeds=1))
    assert "2 unseen material(s)" in caplog.text
    assert "the unseen rank correlations need at least 3 and read n/a" in caplog.text
    run.split.unseen_materials = three  # (3 of them:
    caplog.clear()  # a 1.000 over 3 was printed as if it meant much)
    assert len(run.split.unseen_materials) == 3
    with caplog.at_level("WARNING"), pytest.raises(TypeError):
        A.analyze(tiny_run.run, A.AnalyzeConfig(seeds=1))
    assert (
        "3 unseen materials (grit, nut, pea): a rank correlation over so few takes" in caplog.text
    )
    from gmvh_core.analysis.report import properties_markdown  # (and properties.md says so)

    note = "2 unseen material(s) (a, b): ... read n/a"
    text = properties_markdown(
        {"run": "R", "seeds": 1, "summary": {}, "density_only": {}, "notes": [note]}
    )
    assert "Note: 2 unseen material(s) (a, b): ... read n/a." in text


def test_a_hand_edited_calibration_is_one_line_naming_the_field(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """Wrong types, NaN or zero scales, cut arrays and missing keys gave tracebacks in
    estimate, or (NaN, 0 std) an OOD score that silently lost its latent part."""
    from gmvh_core.analysis.calibrate import Calibration

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    assert main(["embed", str(run_dir)]) == 0
    capsys.readouterr()
    cal_path = run_dir / "calibration.json"
    good = json.loads(cal_path.read_text())
    some = sorted(good["size_known"])[0]
    edits = {  # edit -> what the one line says
        "latent_mean": (lambda d: d.update(latent_mean="abc"), "latent_mean is not a list[float]"),
        "nan": (lambda d: d["latent_std"].__setitem__(0, math.nan), "latent_std is not a list"),
        "zero": (lambda d: d["latent_std"].__setitem__(0, 0.0), "latent_std must be positive"),
        "class": (lambda d: d["size_known"].update({some: "big"}), "size_known is not a dict"),
        "cut": (lambda d: d.update(ref_materials=d["ref_materials"][:2]), "ref_latents must be"),
        "gone": (lambda d: d.pop("latent_mean"), "not a calibration file (no latent_mean)"),
        "extra": (lambda d: d.update(surprise=1), "unknown key surprise"),
        "law": (lambda d: d["force_law"].update(beta="x") if d.get("force_law") else
                d.update(force_law={"beta": "x"}), "force_law."),
    }  # fmt: skip
    for name, (edit, message) in edits.items():
        d = json.loads(json.dumps(good))
        edit(d)
        cal_path.write_text(json.dumps(d))
        with pytest.raises(GmvhError, match=re.escape(message)):
            Calibration.load(cal_path)
        clip = tiny_run.data / "nut" / "c00"
        assert main(["estimate", str(run_dir), "--video", str(clip), "--bootstrap", "20"]) == 2, (
            name
        )
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith(f"gmvh: error: {cal_path}: "), err
    dim = len(good["latent_mean"])  # a whole calibration of another latent size
    other = json.loads(json.dumps(good))
    for key in ("latent_mean", "latent_std"):
        other[key] = other[key][:-1]
    other["ref_latents"] = [r[:-1] for r in other["ref_latents"]]
    other["within_cov"] = [r[:-1] for r in other["within_cov"][:-1]]
    other["material_means"] = {m: v[:-1] for m, v in other["material_means"].items()}
    for key in ("size_weights", "density_weights"):
        other[key] = other[key][:-2] + other[key][-1:] if other[key] else other[key]
    cal_path.write_text(json.dumps(other))
    assert len(Calibration.load(cal_path).latent_mean) == dim - 1  # consistent in itself
    clip = tiny_run.data / "nut" / "c00"
    assert main(["estimate", str(run_dir), "--video", str(clip), "--bootstrap", "20"]) == 2
    assert "belongs to another run" in capsys.readouterr().err


def test_pairs_refuses_a_latents_file_that_is_not_the_runs(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """Another run's 2-D latents, an extra column, relabelled splits or materials, an
    unknown or twice-listed clip, a file cut short, were all ranked as they stood."""
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    if not (run_dir / "latents.csv").is_file():
        assert main(["embed", str(run_dir)]) == 0
    assert main(["pairs", str(run_dir)]) == 0
    capsys.readouterr()
    path = run_dir / "latents.csv"
    good = path.read_text().splitlines()
    head, rows = good[0], [r.split(",") for r in good[1:]]
    unseen = next(k for k, r in enumerate(rows) if r[2] == "unseen")
    train = next(k for k, r in enumerate(rows) if r[2] == "train")

    def relabel(k: int, col: int, value: str) -> list[str]:
        return [head] + [",".join(r[:col] + [value] + r[col + 1:]) if i == k else ",".join(r)
                         for i, r in enumerate(rows)]  # fmt: skip

    cases = {
        "cut": ([",".join(c.split(",")[:5]) for c in good], "2 latent columns, the run's"),
        "extra": ([good[0] + ",z4"] + [c + ",0" for c in good[1:]], "5 latent columns"),
        "split": (relabel(unseen, 2, "train"), "is unseen in the split"),
        "material": (relabel(0, 1, "unobtainium"), "this is not the run's own latents file"),
        "unknown": (good + ["nut/c99," + ",".join(rows[0][1:])], "is not in the run's split"),
        "twice": (good + [good[1]], "a clip is listed twice"),
        "rows cut": (good[:-3], f"no row for 3 of the run's {len(rows)} clips (e.g. "),  # (QA)
        # another run's of the same data, split and seed passed all the above (QA): its
        # training clips' latents are not those the calibration was made from
        "another run's": (
            relabel(train, 3, f"{float(rows[train][3]) + 0.01:.6f}"),
            "its training clips' latents (" + rows[train][1] + ") are not those",
        ),
    }
    for name, (lines, message) in cases.items():
        path.write_text("\n".join(lines) + "\n")
        assert main(["pairs", str(run_dir)]) == 2, name
        err = capsys.readouterr().err
        assert message in err and err.startswith(f"gmvh: error: {path}: "), (name, err)


def test_estimate_calibrating_a_run_holds_its_embed_part(
    tiny_run: TinyRun, tmp_path: Path, capsys, caplog, monkeypatch
) -> None:
    """It writes what `gmvh embed` writes (found by a review): not beside one. It waits for
    one (a second estimate on an uncalibrated run was refused), and takes what it made."""
    import threading

    from gmvh_core.analysis import estimate
    from gmvh_core.io import writing

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    made = tmp_path / "made.json"
    if not (run_dir / "calibration.json").is_file():
        assert main(["embed", str(run_dir)]) == 0
    shutil.move(run_dir / "calibration.json", made)
    clip = tiny_run.data / "nut" / "c00"
    argv = ["estimate", str(run_dir), "--video", str(clip), "--bootstrap", "20"]
    monkeypatch.setattr(estimate, "CALIBRATE_WAIT_S", 0.5)
    caplog.set_level("INFO")
    with writing(run_dir, "gmvh embed", ["embed"]):
        assert main(argv) == 2
    assert "`gmvh embed` (process" in capsys.readouterr().err
    assert "is writing it now; waiting up to 0.5 s" in caplog.text
    assert not (run_dir / "calibration.json").exists()

    monkeypatch.setattr(estimate, "CALIBRATE_WAIT_S", 60.0)
    held, go = threading.Event(), threading.Event()
    stamps: list[int] = []

    def other_estimate() -> None:  # calibrates the run while this one waits
        with writing(run_dir, "gmvh estimate (calibrating the run)", ["embed"]):
            held.set()
            go.wait(30)
            shutil.copy(made, run_dir / "calibration.json")
            stamps.append((run_dir / "calibration.json").stat().st_mtime_ns)

    first = threading.Thread(target=other_estimate)
    first.start()
    held.wait(30)
    threading.Timer(1.0, go.set).start()
    assert main(argv) == 0
    first.join()
    assert (run_dir / "calibration.json").stat().st_mtime_ns == stamps[0]  # taken, not remade


def test_an_embed_cut_short_leaves_the_runs_files_as_they_were(
    tiny_run: TinyRun, tmp_path: Path, monkeypatch
) -> None:
    """calibration.json names the model the results are of (`stale_results` reads it): written
    first, an embed cut short after it left the older latents.csv and axis_pairs.json looking
    current (found by a walkthrough with an injected Ctrl-C). Written last, the cut left new
    latents and a new axis ranking beside the older calibration. Now they appear together
    (`atomic_group`): a Ctrl-C just before the calibration leaves every file as it was."""
    from gmvh_core.analysis import embed
    from gmvh_core.learn.evaluate import stale_results

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    cal = run_dir / "calibration.json"
    if not cal.is_file():
        assert main(["embed", str(run_dir)]) == 0
    cal.write_text(cal.read_text().replace('"model": "', '"model": "older-', 1))
    assert stale_results(run_dir)  # (as after `gmvh train --resume`)
    names = ("latents.csv", "latents_by_material.csv", "axis_pairs.json", "calibration.json")
    before = {n: (run_dir / n).read_bytes() for n in names}
    listing = sorted(p.name for p in run_dir.iterdir())
    real = embed.save_calibration

    def cut_short(*args: Any) -> None:  # an interrupt just after the calibration's own write
        real(*args)
        raise KeyboardInterrupt

    monkeypatch.setattr(embed, "save_calibration", cut_short)
    with pytest.raises(KeyboardInterrupt):
        embed.run_embed(run_dir)
    assert {n: (run_dir / n).read_bytes() for n in names} == before
    assert sorted(p.name for p in run_dir.iterdir()) == listing  # (no temporary file left)
    assert any("latents.csv and calibration.json are of an earlier" in s
               for s in stale_results(run_dir))  # fmt: skip
    monkeypatch.setattr(embed, "save_calibration", real)
    embed.run_embed(run_dir)  # not cut short: the calibration is of the run's model again
    assert "older-" not in cal.read_text()
    assert not any("calibration.json are of an earlier" in s for s in stale_results(run_dir))


def test_a_run_stopped_before_its_first_checkpoint_says_so(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """It said only "checkpoints/last.pt: checkpoint not found" (found by a walkthrough)."""
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    shutil.rmtree(run_dir / "checkpoints")  # (as `gmvh train` killed in its first epoch,
    (run_dir / "history.json").unlink()  # which writes both after the epoch)
    assert main(["embed", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert (
        f"{run_dir / 'checkpoints' / 'last.pt'}: not there: its training stopped before the " in err
    )
    assert "run the same `gmvh train` again" in err


def test_analyze_ood_mode_picks_the_threshold_it_reports(tiny_run: TinyRun, tmp_path: Path) -> None:
    """--ood-mode clips: the latent-distance rule's threshold is the one calibrated on the
    held-out clips of seen materials, not on leaving a material out (the default)."""
    import shutil

    from gmvh_core.analysis.calibrate import CalibrationConfig
    from gmvh_core.analysis.embed import calibrate, embed_run, load_known
    from gmvh_core.learn.run import load_run

    run = tmp_path / "run"  # (the trained run alone: other tests' analyze folders left out)
    shutil.copytree(tiny_run.run, run, ignore=shutil.ignore_patterns("controls", "seeds", "lomo"))
    got = {}
    for mode in ("materials", "clips"):
        argv = ["analyze", str(run), "--seeds", "1", "--seed-epochs", "1", "--ood-mode", mode]
        assert main(argv if mode == "clips" else argv[:-2]) == 0
        res = json.loads((run / "properties.json").read_text())
        assert res["calibration"]["ood_mode"] == mode
        got[mode] = res["ood_own"]["threshold"]
    trained = load_run(run)
    emb = embed_run(trained, keep_x=True)
    cal = calibrate(emb, load_known(trained.cfg.data, None), CalibrationConfig())
    assert got == pytest.approx(cal.ood_thresholds)
    assert got["clips"] != got["materials"]


def test_estimate_converts_only_the_given_phase_of_a_long_video(
    tiny_run: TinyRun, tmp_path: Path, capsys, caplog, monkeypatch
) -> None:
    """A long recording with the drag in its middle: with both phase flags, estimate converts
    the phase and a margin (it converted the whole video, minutes for a long one), and the
    frames it tracks are those of the given phase, as with the whole video converted (the
    estimates themselves differ by the encodings' noise on these tiny clips); --force without
    --depth-m fails before any conversion."""
    import gmvh_core.analysis.estimate as E
    import gmvh_core.ingest.core as C

    clip = tiny_run.data / "pebble" / "c01"
    meta = json.loads((clip / "meta.json").read_text())
    fps, frames = meta["fps"], read_frames(clip / "video.mp4")
    pad = int(3 * fps)  # 3 s of a still bed before and after the drag
    long = tmp_path / "long.mp4"
    write_video(long, [frames[0]] * pad + list(frames) + [frames[-1]] * pad, fps)
    source = read_frames(long).astype(int)
    start = meta["phase_start_s"] - meta["video_start_s"] + pad / fps
    end = meta["phase_end_s"] - meta["video_start_s"] + pad / fps
    argv = ["estimate", str(tiny_run.run), "--video", str(long), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20", "--json",
            "--phase-start-s", f"{start:.4f}", "--phase-end-s", f"{end:.4f}"]  # fmt: skip
    spans: list[tuple[int, int | None]] = []
    offsets: list[list[float]] = []  # per run: the tracked frames' error at source shifts
    convert, track = C.convert_video, E.clip_tracks

    def converting(src, out, w, h, span):  # type: ignore[no-untyped-def]
        spans.append(span)
        return convert(src, out, w, h, span)

    def tracking(c, *args, **kwargs):  # type: ignore[no-untyped-def]
        first, stop = c.meta.phase_frames()
        got = read_frames(c.video_path)[first:stop].astype(int)
        at = c.meta.extra["ingest"]["source_frames"][0] + first  # its source frame
        offsets.append([float(np.abs(got - source[at + k : at + k + len(got)]).mean())
                        for k in (-1, 0, 1)])  # fmt: skip
        return track(c, *args, **kwargs)

    monkeypatch.setattr(C, "convert_video", converting)
    monkeypatch.setattr(E, "clip_tracks", tracking)
    with caplog.at_level("INFO"):
        assert main(argv) == 0
    cut = json.loads(capsys.readouterr().out)
    margin = max(2, math.ceil(E.PHASE_MARGIN_S * fps))
    first = math.floor(start * fps) - margin
    assert spans == [(first, math.ceil(end * fps) + margin + 1)]  # (frames first..stop-1)
    assert spans[0][1] - first < len(frames) + 2 * margin + 2 < 2 * pad + len(frames)
    assert "the given phase and 0.25 s on each side" in caplog.text
    assert cut["phase"]["start_s"] == pytest.approx(start, abs=1e-3)
    monkeypatch.setattr(E, "PHASE_MARGIN_S", None)  # the whole video
    assert main(argv) == 0
    whole = json.loads(capsys.readouterr().out)
    assert spans[-1] == (0, None) and whole["phase"] == cut["phase"]
    for before, same, after in offsets:  # the source's own frames, not one beside them
        assert same < 6 and same < min(before, after) / 2
    # --force without --depth-m: refused before any conversion
    spans.clear()
    assert main([*argv, "--force", str(clip / "force.csv")]) == 2
    assert "density from force needs the probe depth (--depth-m)" in capsys.readouterr().err
    assert spans == []
    # a phase past the video's end is said against the video's whole span, not the cut's
    monkeypatch.setattr(E, "PHASE_MARGIN_S", 0.25)
    n = len(source)
    past = [*argv[:-4], "--phase-start-s", f"{start:.4f}", "--phase-end-s", f"{n / fps + 2:.4f}"]
    assert main(past) == 2
    assert f"is outside the video (0.0000..{n / fps:.4f} s" in capsys.readouterr().err


def test_estimate_converts_only_the_detected_phase_of_a_long_video(
    tiny_run: TinyRun, tmp_path: Path, capsys, caplog, monkeypatch
) -> None:
    """With --force and no phase flags, the phase detected from the force is converted with
    its margin, as a given one is (the whole 1800-frame video was converted for 511), and
    the report's phase is the one detected on the whole video."""
    import gmvh_core.analysis.estimate as E
    import gmvh_core.ingest.core as C

    clip = tiny_run.data / "pebble" / "c01"
    fps, frames = (
        json.loads((clip / "meta.json").read_text())["fps"],
        read_frames(clip / "video.mp4"),
    )
    pad = int(3 * fps)  # 3 s of a still bed before and after the drag
    long = tmp_path / "long.mp4"
    write_video(long, [frames[0]] * pad + list(frames) + [frames[-1]] * pad, fps)
    n = 2 * pad + len(frames)
    t = np.arange(0, n / fps, 0.01)
    on, off = pad / fps, (pad + len(frames)) / fps  # the drag's plateau, after its ramp
    f = 0.1 + 2.0 * np.clip((t - on + 0.3) / 0.3, 0, 1) * np.clip((off + 0.1 - t) / 0.1, 0, 1)
    force = tmp_path / "long.csv"
    rows = "".join(f"{a:.4f},{b:.5f},0\n" for a, b in zip(t, f, strict=True))
    force.write_text("t_s,fx_n,fy_n\n" + rows)
    argv = ["estimate", str(tiny_run.run), "--video", str(long), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20", "--json", "--force", str(force),
            "--depth-m", "0.05"]  # fmt: skip
    spans: list[tuple[int, int | None]] = []
    convert = C.convert_video

    def converting(src, out, w, h, span):  # type: ignore[no-untyped-def]
        spans.append(span)
        return convert(src, out, w, h, span)

    monkeypatch.setattr(C, "convert_video", converting)
    with caplog.at_level("INFO"):
        assert main(argv) == 0
    cut = json.loads(capsys.readouterr().out)
    assert cut["phase"]["source"] == "the force (detected)"
    start, end = cut["phase"]["start_s"], cut["phase"]["end_s"]
    assert on - 0.2 <= start <= on + 0.2 and off - 0.2 <= end <= off + 0.1
    margin = max(2, math.ceil(E.PHASE_MARGIN_S * fps))
    assert spans == [(math.floor(start * fps) - margin, math.ceil(end * fps) + margin + 1)]
    assert "the detected phase and 0.25 s on each side" in caplog.text
    monkeypatch.setattr(E, "PHASE_MARGIN_S", None)  # the whole video
    assert main(argv) == 0
    whole = json.loads(capsys.readouterr().out)
    assert spans[-1] == (0, None) and whole["phase"] == cut["phase"]
    monkeypatch.setattr(E, "PHASE_MARGIN_S", 0.25)
    with caplog.at_level("INFO"):
        assert main([*argv, "--phase-start-s", f"{start:.4f}"]) == 0
    half = json.loads(capsys.readouterr().out)["phase"]  # (it read "from --phase-start-s/
    # --phase-end-s", the end detected)
    assert half["source"] == "--phase-start-s and, for its end, the force (detected)"
    assert "the given and detected phase and 0.25 s on each side" in caplog.text


def test_estimate_several_videos_a_row_each(tiny_run: TinyRun, tmp_path: Path, capsys) -> None:
    """A data set folder (each of its clips) and more --video: the run read once, a table, a
    CSV row per video; one that fails is its row's error, and the command says so."""
    import csv

    data = tmp_path / "new"
    shutil.copytree(tiny_run.data, data)
    for m in MATERIALS:
        if m not in ("nut", "fine"):
            shutil.rmtree(data / m)
    for c in sorted((data / "fine").iterdir())[2:]:
        shutil.rmtree(c)
    for c in sorted((data / "nut").iterdir())[1:]:
        shutil.rmtree(c)
    broken = data / "fine" / "c01" / "video.mp4"
    broken.write_bytes(b"not a video")
    one = tiny_run.data / "pebble" / "c00"
    out = tmp_path / "est.csv"
    base = ["estimate", str(tiny_run.run), "--bootstrap", "40", "--seed", "3"]
    assert main([*base, "--video", str(data), "--video", str(one), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert "| fine/c00 |" in captured.out and "| pebble/c00 |" in captured.out
    assert f"| fine/c01 | failed: {broken}: unreadable or corrupt video" in captured.out
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith("gmvh: error: 1 of 4 videos failed (first: ") and str(out) in last
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert [r["clip"] for r in rows] == ["fine/c00", "fine/c01", "nut/c00", "pebble/c00"]
    assert rows[1]["error"].startswith(str(broken)) and rows[1]["size"] == ""
    assert all(r["error"] == "" and r["size"] != "" for r in rows[::2])
    assert [r["material"] for r in rows] == ["fine", "fine", "nut", "pebble"]
    from gmvh_core.analysis.calibrate import model_id
    from gmvh_core.provenance import code_provenance

    commit = code_provenance()["git_commit"]  # (the CSV's provenance: it has no other place)
    made_with = {"model_id": model_id(tiny_run.run), "seed": "3", "bootstrap": "40",
                 "gmvh_commit": commit}  # fmt: skip
    assert made_with["model_id"] and all({k: r[k] for k in made_with} == made_with for r in rows)
    assert main([*base, "--video", str(one), "--json"]) == 0  # the same as estimated alone
    alone = json.loads(capsys.readouterr().out)
    assert alone["settings"] == {"run": str(tiny_run.run.resolve()), **made_with, "seed": 3,
                                 "bootstrap": 40}  # fmt: skip
    assert alone["provenance"]["git_commit"] == commit and commit
    assert float(rows[3]["size"]) == pytest.approx(alone["size"]["value"], rel=1e-6)
    mm = [float(rows[3][k]) for k in ("size_mm", "size_mm_lo", "size_mm_hi")]  # (log units only)
    assert mm == pytest.approx([math.exp(alone["size"][k]) for k in ("value", "lo", "hi")])
    assert rows[3]["ood"] == str(alone["ood"]) and rows[3]["nearest"].split(";")[0] == \
        alone["nearest"][0][0]  # fmt: skip
    # the full reports as JSON; a flag of one video with several is refused before any work
    two = tiny_run.data / "nut" / "c00"
    assert main([*base, "--video", str(one), "--video", str(two), "--out",
                 str(tmp_path / "e.json")]) == 0  # fmt: skip
    written = json.loads((tmp_path / "e.json").read_text())
    assert len(written["estimates"]) == 2 and written["provenance"]["git_commit"]
    assert written["settings"] == alone["settings"]
    assert written["estimates"][0]["size"] == alone["size"]
    capsys.readouterr()
    force = str(one / "force.csv")
    assert main([*base, "--video", str(one), "--video", str(two), "--force", force]) == 2
    err = capsys.readouterr().err
    assert "--force describes one video, not 2 videos: ingest each raw video with its own" in err
    # a flag mistake is one refusal, not a failure per video
    assert main([*base, "--video", str(data), "--time-unit", "ms"]) == 2
    err = capsys.readouterr().err
    assert (
        "--time-unit, --force-unit, --skip-rows, --tare-s, --force-offset-s and the column" in err
    )
    assert "videos failed" not in err
    assert main([*base, "--video", str(data), "--entry-edge", "left"]) == 2  # (raw videos')
    err = capsys.readouterr().err
    assert "--entry-edge is for raw videos, and 3 of the 3 videos are clip folders" in err
    # the same recording twice (its folder, its video): estimated once
    args = [*base, "--video", str(one), "--video", str(one / "video.mp4"), "--out", str(out)]
    assert main(args) == 0
    assert len(out.read_text().splitlines()) == 2  # (header and one row)
    assert main([*base, "--video", str(one), "--out", str(tmp_path / "e.txt")]) == 2
    assert "--out must end in .csv or .json" in capsys.readouterr().err
    assert not (tmp_path / "e.txt").exists()


def test_an_interrupted_estimate_of_several_keeps_the_finished(
    tiny_run: TinyRun, tmp_path: Path, capsys, monkeypatch
) -> None:
    """Ctrl-C after the first video: said "finished results are kept", but it wrote
    nothing (and an earlier --out file stood as if it were the result)."""
    import csv

    from gmvh_core.analysis import estimate as E

    real, calls = E.estimate, []

    def stopped(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(E, "estimate", stopped)
    out = tmp_path / "est.csv"
    out.write_text("video,clip,material,size\nan earlier run's,,,\n")
    clips = [tiny_run.data / "nut" / "c00", tiny_run.data / "pea" / "c01", tiny_run.data / "bean"
             / "c02"]  # fmt: skip
    argv = ["estimate", str(tiny_run.run), "--bootstrap", "30", "--out", str(out)]
    assert main([*argv, *[a for c in clips for a in ("--video", str(c))]]) == 130
    assert "interrupted after 1 of 3 videos" in capsys.readouterr().err
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert [r["error"] for r in rows] == ["", *["not estimated: interrupted"] * 2]
    assert rows[0]["clip"] == "nut/c00" and rows[0]["size"] != ""


def test_estimate_out_replaces_only_an_earlier_estimates_file(
    tiny_run: TinyRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clip = str(tiny_run.data / "nut" / "c00")
    for name, text in (("notes.json", '{"earlier": 1}'), ("table.csv", "a,b\n1,2\n")):
        mine = tmp_path / name
        mine.write_text(text)
        argv = ["estimate", str(tiny_run.run), "--video", clip, "--out", str(mine)]
        assert main(argv) == 2
        assert capsys.readouterr().err.strip() == (
            f"gmvh: error: {mine}: exists and is not an estimates file gmvh wrote: give a new "
            "file for --out"
        )
        assert mine.read_text() == text
    out = tmp_path / "e.json"
    out.touch()  # (an empty file, as `mktemp` makes, is taken)
    argv = ["estimate", str(tiny_run.run), "--bootstrap", "20", "--video", clip, "--out", str(out)]
    assert main(argv) == 0 and main(argv) == 0  # (its own earlier file is replaced)
    assert json.loads(out.read_text())["estimates"][0]["clip"] == "nut/c00"


def test_the_batch_table_tells_same_named_clips_of_two_data_sets_apart() -> None:
    """Two data sets' fine/c00 are named by their videos' paths; a unique clip keeps its name."""
    from gmvh_core.analysis.estimate import format_summary

    def rep(video: str, clip: str) -> dict[str, Any]:
        return {"video": video, "clip": clip, "error": "unreadable"}

    table = format_summary([rep("/a/fine/c00", "fine/c00"), rep("/b/fine/c00", "fine/c00"),
                            rep("/a/nut/c00", "nut/c00")])  # fmt: skip
    assert "| /a/fine/c00 | failed" in table and "| /b/fine/c00 | failed" in table
    assert "| nut/c00 | failed" in table and "| fine/c00 |" not in table


def test_a_run_tracked_with_cotracker_estimates_with_its_checkpoint_where_it_is_now(
    tiny_run: TinyRun, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run whose tracks were made by CoTracker tracks a new clip with the checkpoint they
    recorded; moved (or sent with the run), `--cotracker-checkpoint` says where it is now,
    and must hold the same weights. The flag is refused for a run of LK tracks."""
    import sys
    import types

    import torch

    import gmvh_core.tracking.cotracker as cot
    from gmvh_core.io import atomic_write_json

    class Predictor:  # the user's install: every point stays where it was asked for
        step = 4

        def __init__(self, checkpoint: str) -> None:
            self.q: Any = None

        def to(self, device: str) -> Any:
            return self

        def __call__(self, video_chunk: Any, is_first_step: bool = False, queries: Any = None):
            if is_first_step:
                self.q, self.seen = queries, 0
                return None, None
            self.seen = (
                video_chunk.shape[1] if self.seen == 0 else self.seen + video_chunk.shape[1] - 4
            )
            xy = self.q[:, None, :, 1:].expand(1, self.seen, -1, -1)
            return xy, torch.ones(xy.shape[:3], dtype=torch.bool)

    module = types.ModuleType("cotracker.predictor")
    module.CoTrackerOnlinePredictor = Predictor  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "cotracker", types.ModuleType("cotracker"))
    monkeypatch.setitem(sys.modules, "cotracker.predictor", module)
    monkeypatch.setattr(cot, "_LOADED", {})
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    clip = tmp_path / "new" / "nut" / "c00"  # (not the run's own clip: tracked here)
    shutil.copytree(tiny_run.data / "nut" / "c00", clip)
    base = ["estimate", str(run_dir), "--video", str(clip), "--bootstrap", "20"]
    assert main([*base, "--cotracker-checkpoint", str(tmp_path / "c.pth")]) == 2
    assert "are for a run tracked with CoTracker; this run's tracks are lk's" in (
        capsys.readouterr().err
    )
    ckpt = tmp_path / "moved" / "scaled_online.pth"
    ckpt.parent.mkdir()
    torch.save({"model": {"w": torch.zeros(2)}}, ckpt)
    inputs = json.loads((run_dir / "inputs.json").read_text())
    inputs["track_config"].update(backend="cotracker", cotracker_weights=cot.weights_digest(ckpt),
                                  cotracker_checkpoint="/gone/scaled_online.pth")  # fmt: skip
    atomic_write_json(run_dir / "inputs.json", inputs)
    assert main(base) == 2
    err = capsys.readouterr().err
    assert (
        "/gone/scaled_online.pth: the CoTracker checkpoint this run's tracks were made "
        "with is not there: give it with --cotracker-checkpoint PATH"
    ) in err
    assert main([*base, "--cotracker-checkpoint", str(ckpt)]) == 0
    assert "size" in capsys.readouterr().out
    other = tmp_path / "other.pth"
    torch.save({"model": {"w": torch.ones(2)}}, other)
    assert main([*base, "--cotracker-checkpoint", str(other)]) == 2
    assert "holds other weights" in capsys.readouterr().err


def test_a_calibration_on_other_catalog_values_is_made_again(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """The catalog's sizes and densities corrected (or given, or left out) after the run was
    calibrated: estimate calibrates again (the old values stayed the truth without a word)."""
    from types import SimpleNamespace

    from gmvh_core.analysis.embed import load_known
    from gmvh_core.analysis.estimate import load_calibration
    from gmvh_core.analysis.known import Known, catalog_drift

    then = SimpleNamespace(ref_materials=["a", "b"], size_kind="log_mm", density_kind="class",
                           size_known={"a": 0.0, "b": 1.0}, density_known={"a": 0.0})  # fmt: skip
    assert catalog_drift(then, Known(size={"a": 0.0, "b": 1.0, "c": 5.0})) is None
    assert catalog_drift(then, Known(size={"a": math.log(4.0), "b": 1.0})) == (
        "was calibrated on other catalog values (size of a: 1 mm then, 4 mm now)")  # fmt: skip
    assert "(size of b: 2.718 mm then, not known now)" in str(
        catalog_drift(then, Known(size={"a": 0.0}))
    )
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    path = run_dir / "calibration.json"
    if not path.is_file():
        assert main(["embed", str(run_dir)]) == 0
    d = json.loads(path.read_text())
    truth = dict(d["size_known"])
    first = sorted(truth)[0]
    d["size_known"][first] += 1.0  # as made on another catalog value
    path.write_text(json.dumps(d))
    data = Path(json.loads((run_dir / "config.json").read_text())["data"])
    known = load_known(data, None)
    assert catalog_drift(SimpleNamespace(**{**d, "size_kind": "log_mm"}), known) is not None
    from gmvh_core.analysis.known import data_set_drift

    assert (
        data_set_drift(SimpleNamespace(**{**d, "size_kind": "log_mm"}), tmp_path / "gone") is None
    )
    cal = load_calibration(run_dir, data)
    assert cal.size_known == pytest.approx(truth) and catalog_drift(cal, known) is None
    assert json.loads(path.read_text())["size_known"] == pytest.approx(truth)


def test_embed_out_on_a_full_disk_leaves_no_half(
    tiny_run: TinyRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """The latents CSV and its per-material means go together: a new --out whose means could
    not be written (a full disk) is not left alone."""
    import errno

    import gmvh_core.analysis.embed as embed

    real = embed.atomic_write_text

    def full(path, text):
        if str(path).endswith(".by_material.csv"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, text)

    monkeypatch.setattr(embed, "atomic_write_text", full)
    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    out = tmp_path / "l.csv"
    assert main(["embed", str(run), "--out", str(out)]) == 2
    assert "l.by_material.csv: No space left on device" in capsys.readouterr().err
    assert not out.exists()
    earlier = "clip,material,split,z0,z1\nfine/c00,fine,train,0.1,0.2\n"
    out.write_text(earlier)  # an earlier --out: put back as it was, not left beside old means
    assert main(["embed", str(run), "--out", str(out)]) == 2
    assert out.read_text() == earlier


def _listing(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime for p in sorted(folder.rglob("*"))}


def test_a_read_only_run_is_refused_before_any_work(
    tiny_run: TinyRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """A colleague's run on a read-only share: `gmvh analyze` trained its controls for minutes,
    then failed naming `controls/first_frame/s0`; `gmvh embed RUN --out mine.csv` named
    `RUN/.axis_pairs.json.9as6_nri.tmp`. Each command that writes into the run now says so
    first. Root ignores mode bits, so the file system's refusal (EROFS) is stood in."""
    import errno
    import tempfile

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)  # the session's run stays as it is
    assert main(["embed", str(run_dir)]) == 0  # (a calibration, for the --data case below)
    calibrated = (run_dir / "calibration.json").read_bytes()
    (run_dir / "calibration.json").unlink()  # (estimate would make it)
    capsys.readouterr()
    real = tempfile.NamedTemporaryFile

    def refused(*args: Any, **kwargs: Any) -> Any:
        if Path(kwargs.get("dir", "")).resolve() == run_dir.resolve():
            raise OSError(errno.EROFS, "Read-only file system")
        return real(*args, **kwargs)

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", refused)
    before = _listing(run_dir)
    video = next(tiny_run.data.glob(f"{UNSEEN[0]}/*/video.mp4"))
    for argv, command in (
        (["evaluate", str(run_dir)], "gmvh evaluate"),
        (["analyze", str(run_dir), "--seeds", "1"], "gmvh analyze"),
        (["embed", str(run_dir), "--out", str(tmp_path / "mine.csv")], "gmvh embed"),
        (["estimate", str(run_dir), "--video", str(video)], "gmvh estimate"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith(f"gmvh: error: {run_dir}: cannot write in it (Read-only file "
                              f"system): `{command}` writes ")  # fmt: skip
        assert err.endswith("copy the run to a folder you can write, and give that")
    assert _listing(run_dir) == before
    assert not (tmp_path / "mine.csv").exists()
    # another data set through a calibrated run: its latents go into the run (it embedded
    # every clip, then failed to write them)
    (run_dir / "calibration.json").write_bytes(calibrated)
    ext_data = tmp_path / "ext_data"  # (the run's own is refused as --data)
    shutil.copytree(tiny_run.data, ext_data)
    argv = ["embed", str(run_dir), "--data", str(ext_data), "--tracks", str(tiny_run.tracks)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "cannot write in it (Read-only file system): `gmvh embed --data` writes the other" in err


def test_every_seeded_control_takes_the_runs_seeds(monkeypatch: pytest.MonkeyPatch) -> None:
    """The untrained and chance controls drew seeds 0, 1, ... whatever the run's --seed (the
    trained seeds, the first-frame control and leave one material out took the run's seed and
    the next ones): runs that differed only in --seed had the very same chance latents."""
    from types import SimpleNamespace

    from gmvh_core.analysis import analyze as A
    from gmvh_core.learn import run as learn_run

    drawn: dict[str, list[int]] = {"untrained": [], "chance": [], "trained": [], "first": []}
    emb = SimpleNamespace(raw=np.zeros((6, 4)), with_raw=lambda z: z)
    monkeypatch.setattr(A, "score_latents", lambda z, known, cal: z)
    monkeypatch.setattr(A, "embed_run", lambda r: r)
    monkeypatch.setattr(learn_run, "load_run", lambda r: r)
    monkeypatch.setattr(A, "seed_run", lambda run, s, e: drawn["trained"].append(s) or s)
    monkeypatch.setattr(A, "first_frame_seed", lambda run, s, c: drawn["first"].append(s) or s)
    for name in ("tracks_pca", "visibility_pca", "first_step_pca"):
        monkeypatch.setattr(A.controls, name, lambda e, d: None)
    monkeypatch.setattr(A.controls, "untrained_encoder",
                        lambda e, c, s: drawn["untrained"].append(s) or s)  # fmt: skip
    monkeypatch.setattr(A.controls, "chance", lambda e, d, s: drawn["chance"].append(s) or s)
    run = SimpleNamespace(cfg=SimpleNamespace(seed=5))
    out = A.method_scores(run, emb, None, A.AnalyzeConfig(seeds=3))
    assert drawn == {"untrained": [5, 6, 7], "chance": [5, 6, 7], "trained": [6, 7],
                     "first": [5, 6, 7]}  # fmt: skip
    assert out["chance"] == [5, 6, 7] and out["untrained"] == [5, 6, 7]


def test_the_reason_a_given_force_is_left_out_of_the_ood_score() -> None:
    """Each way the force part drops out is named, not only the constant force (the last
    reason said "averages 0 N" for a prediction that was not finite)."""
    from types import SimpleNamespace

    from gmvh_core.analysis.estimate import _unused_force

    full = SimpleNamespace(force_ref=[[0.0, 0.0]], force_unit=1.0, force_scale=[1.0, 1.0])
    varying = np.linspace(1.0, 2.0, 50)
    assert _unused_force(SimpleNamespace(force_ref=None, force_unit=None, force_scale=None),
                         varying).startswith("the calibration has no force part")  # fmt: skip
    assert _unused_force(SimpleNamespace(**{**vars(full), "force_unit": 0.0}),
                         varying).startswith("the calibration has no force part")  # fmt: skip
    gaps = varying.copy()
    gaps[3] = np.nan
    assert _unused_force(full, gaps).startswith("the force over the tracked span has gaps")
    assert _unused_force(full, np.full(50, 2.5)).startswith("the force is constant (2.5 N)")
    assert _unused_force(full, varying).startswith("the model's force prediction for this clip")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        # (weights of 1000 overflowed math.exp in a traceback)
        (lambda d: d.update(size_weights=[1000.0] * len(d["size_weights"])),
         "size_weights predict values far from every known size"),
        # (-I gave NaN distances to the nearest materials, with numpy's warnings, and exit 0)
        (lambda d: d.update(within_cov=(-np.eye(len(d["within_cov"]))).tolist()),
         r"within_cov is not a covariance \(symmetric, positive definite"),
        (lambda d: d["ref_latents"][0].__setitem__(0, 1e300), "ref_latents holds a latent over 1e"),
    ],
)  # fmt: skip
def test_a_calibration_of_impossible_values_is_refused(
    tiny_run: TinyRun, tmp_path: Path, capsys: pytest.CaptureFixture[str], edit, message: str
) -> None:
    clip = tiny_run.data / "nut" / "c00"
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    cal_path = run_dir / "calibration.json"
    if not cal_path.is_file():
        assert main(["embed", str(run_dir)]) == 0
    capsys.readouterr()
    d = json.loads(cal_path.read_text())
    edit(d)
    cal_path.write_text(json.dumps(d))
    assert main(["estimate", str(run_dir), "--video", str(clip), "--bootstrap", "20"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"gmvh: error: {cal_path}: "), err
    assert re.search(message, err[0]) and "run `gmvh embed RUN` to make it again" in err[0]


def test_a_latent_too_large_to_rank_is_refused(
    tiny_run: TinyRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """1e308 in latents.csv overflowed the pairs' ranking (numpy's warnings, then an SVD
    traceback)."""
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run, run_dir)
    if not (run_dir / "latents.csv").is_file():
        assert main(["embed", str(run_dir)]) == 0
    capsys.readouterr()
    rows = (run_dir / "latents.csv").read_text().splitlines()
    cells = rows[1].split(",")
    rows[1] = ",".join([*cells[:-1], "1e308"])
    (run_dir / "latents.csv").write_text("\n".join(rows) + "\n")
    assert main(["pairs", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    said = "size is out of range (normalized latents lie within 1e+06; a hand edit?)"
    assert err == [
        f"gmvh: error: {run_dir / 'latents.csv'}: clip {cells[0]}: latent 1e+308 in {said}"
    ]


def test_pairs_of_no_run_folder_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`gmvh pairs nope` said "nope/latents.csv: latents not found (run gmvh embed RUN first)"."""
    assert main(["pairs", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err == f"gmvh: error: {tmp_path / 'nope'}: run folder not found\n"
    (tmp_path / "a_file").write_text("x")
    assert main(["pairs", str(tmp_path / "a_file")]) == 2
    assert capsys.readouterr().err == f"gmvh: error: {tmp_path / 'a_file'}: not a run folder\n"


def test_a_clip_folders_force_without_samples_in_its_phase_is_left_out(
    tiny_run: TinyRun, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:  # fmt: skip
    """Its curve, a straight line bridged over the phase, fed the OOD score without a word
    (the same file as --force is refused)."""
    clip = tmp_path / "clip"
    shutil.copytree(tiny_run.data / "nut" / "c00", clip)
    meta = json.loads((clip / "meta.json").read_text())
    rows = (clip / "force.csv").read_text().splitlines()
    kept = [r for r in rows[1:] if not meta["phase_start_s"] <= float(r.split(",")[0])
            <= meta["phase_end_s"]]  # fmt: skip
    (clip / "force.csv").write_text("\n".join([rows[0], *kept]) + "\n")
    with caplog.at_level("WARNING"):
        code = main(["estimate", str(tiny_run.run), "--video", str(clip), "--bootstrap", "20",
                     "--json"])  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert f"{clip / 'force.csv'}: only 0 force samples over the clip's phase" in caplog.text
    assert "it is left out of the OOD score (video alone)" in caplog.text
    assert out["ood_score"]["inputs"] == "video alone" and out["ood_score"]["force_source"] is None


def test_a_motion_path_run_embeds_and_estimates_from_video(
    tiny_run: TinyRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run trained with `--motion-path` goes through embed and estimate as the paper's model
    does: its latent is the encoder's, the path only adds to the force curve."""
    out = tmp_path / "run"
    args = ["train", "--data", str(tiny_run.data), "--tracks", str(tiny_run.tracks), "--out",
            str(out), "--preset", "tiny", "--epochs", "2", "--threads", "1",
            "--motion-path", "4", *[a for m in UNSEEN for a in ("--unseen", m)]]  # fmt: skip
    assert main(args) == 0
    assert main(["embed", str(out)]) == 0
    rows = read_latents(out / "latents.csv")
    assert len(rows) > 0
    clip = tiny_run.data / "nut" / "c00"
    capsys.readouterr()  # (train's and embed's lines)
    assert main(["estimate", str(out), "--video", str(clip), "--bootstrap", "20", "--json",
                 "--video-only"]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rep["size"]["lo"] <= rep["size"]["value"] <= rep["size"]["hi"]
    assert isinstance(rep["ood"], bool)


def test_embed_data_and_analyze_external_refuse_the_own_data_set_and_other_tracking(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """`gmvh embed --data` of the run's own data set wrote all its clips again as "external",
    and tracks of other settings of the same shape (another backend) gave latents of another
    kind of input, both exit 0 (QA sweep). Both are refused before any work, as `analyze
    --external` refused the first."""
    before = _listing(tiny_run.run)
    own = ["embed", str(tiny_run.run), "--data", str(tiny_run.data), "--tracks",
           str(tiny_run.tracks)]  # fmt: skip
    assert main(own) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{tiny_run.data}: --data: this is the run's own data set" in err
    other, tracks = tmp_path / "other_data", tmp_path / "tracks"  # the same recordings' copy
    shutil.copytree(tiny_run.data, other)
    shutil.copytree(tiny_run.tracks, tracks)
    for path in tracks.glob("*/*/tracks.npz"):  # tracked with another forward-backward check
        res = TrackResult.load(path)
        replace(res, config={**res.config, "fb_threshold_px": 2.5}).save(path)
    inputs = tiny_run.run / "inputs.json"
    said = (f"{tracks}: tracked with other settings than this run's tracks (fb_threshold_px; "
            f"see {inputs}): track {other} as the run's own clips were")  # fmt: skip
    for argv in (["embed", str(tiny_run.run), "--data", str(other), "--tracks", str(tracks),
                  "--out", str(tmp_path / "lat.csv")],
                 ["analyze", str(tiny_run.run), "--seeds", "1", "--external", str(other),
                  str(tracks)]):  # fmt: skip
        assert main(argv) == 2
        assert said in capsys.readouterr().err.strip().splitlines()[-1]
    assert _listing(tiny_run.run) == before and not (tmp_path / "lat.csv").exists()


def test_the_users_pair_is_told_from_the_rankings_in_old_and_new_files(tmp_path: Path) -> None:
    from gmvh_core.analysis.embed import users_pair

    ranked = [{"i": 0, "j": 2}, {"i": 1, "j": 3}]
    path = tmp_path / "axis_pairs.json"
    for rec, want in (
        ({"chosen": [1, 3], "pairs": ranked}, (1, 3)),  # (before chosen_by: not the first)
        ({"chosen": [0, 2], "pairs": ranked}, None),  # (the ranking's own first)
        ({"chosen": [0, 2], "chosen_by": "--pair", "pairs": ranked}, (0, 2)),
        ({"chosen": [1, 3], "chosen_by": "ranking", "pairs": ranked}, None),
        ({"chosen": [5, 6], "chosen_by": "--pair", "pairs": ranked}, None),  # (not ranked)
        (ranked, None),  # (a hand-made list of pairs: no choice in it)
    ):
        path.write_text(json.dumps(rec))
        assert users_pair(tmp_path) == want
    path.write_text("{cut")
    assert users_pair(tmp_path) is None and users_pair(tmp_path / "none") is None


def test_a_scripts_estimate_inputs_are_checked(tiny_run: TinyRun) -> None:
    """A depth of 0.0 was read as not given (the clip's own taken), inf gave a -inf density in
    the report; a dict config, a video of None and a seed of "x" were raw tracebacks; one
    path given to estimate_inputs was split into its letters (QA sweep of the Python API)."""
    from gmvh_core.analysis.estimate import EstimateConfig, estimate, estimate_inputs

    clip = next(tiny_run.data.glob("*/c00"))
    for bad, said in (({"depth_m": 0.0}, "depth_m must be a positive number of metres"),
                      ({"depth_m": float("inf")}, "depth_m must be a positive number"),
                      ({"video": None}, "video must be a path, not None"),
                      ({"seed": "x"}, "seed must be an integer, not 'x'"),
                      ({"roi": [True] * 4}, "roi must be 4 integers")):  # fmt: skip
        with pytest.raises(GmvhError, match=re.escape(said)):
            EstimateConfig(**{"video": clip, **bad})
    with pytest.raises(GmvhError, match="cfg must be an EstimateConfig, not dict"):
        estimate(tiny_run.run, {"video": clip})  # type: ignore[arg-type]
    with pytest.raises(GmvhError, match=r"loaded must be load_estimator\(RUN\)'s"):
        estimate(tiny_run.run, EstimateConfig(video=clip), ({},))  # type: ignore[arg-type]
    listed = estimate_inputs([tiny_run.data])
    assert len(listed) > 1 and estimate_inputs(str(tiny_run.data)) == listed  # type: ignore[arg-type]
    assert estimate_inputs(tiny_run.data) == listed  # type: ignore[arg-type]


def test_embed_of_a_run_estimate_does_not_read_says_so(
    tiny_run: TinyRun, tmp_path: Path, capsys
) -> None:
    """`gmvh embed` of an IF run wrote its calibration and said so as of any run, and `gmvh
    estimate` then refused the run, naming its model: embed now says what the calibration is
    for."""
    from gmvh_core.learn.config import make_config
    from gmvh_core.learn.train import train_run

    cfg = make_config("tiny", data=str(tiny_run.data), tracks=str(tiny_run.tracks),
                      unseen=list(UNSEEN), epochs=1, threads=1, model="if")  # fmt: skip
    run = train_run(cfg, tmp_path / "if")
    assert main(["embed", str(run)]) == 0
    out = capsys.readouterr().out
    assert "note: a 'if' run: its latents and calibration are for comparing" in out
    assert (run / "calibration.json").is_file()
    clip = tiny_run.data / UNSEEN[0] / "c00"
    assert main(["estimate", str(run), "--video", str(clip)]) == 2
    assert "estimate needs a tracked-points run, not model 'if'" in capsys.readouterr().err
    assert main(["embed", str(tiny_run.run), "--out", str(tmp_path / "p.csv")]) == 0
    assert "note: a " not in capsys.readouterr().out


def test_a_raw_videos_force_is_read_once_and_its_depth_asked_first(
    tiny_run: TinyRun, tmp_path: Path, capsys, monkeypatch
) -> None:
    """A QA sweep: estimate read a raw video's --force itself and then its ingest read it
    again (a 5-million-row log: 39 s against ingest's 26), and only then said that the
    density from force needs --depth-m. Its ingest alone reads it now."""
    import gmvh_core.analysis.estimate as estimate

    def second_read(*args: object) -> None:
        raise AssertionError("a raw video's --force read by estimate too")

    clip = tiny_run.data / "pebble" / "c01"
    raw = tmp_path / "phone.mp4"
    shutil.copyfile(clip / "video.mp4", raw)
    monkeypatch.setattr(estimate, "read_force", second_read)
    base = ["estimate", str(tiny_run.run), "--video", str(raw), "--entry-edge", "right",
            "--roi", "33,8,67,67", "--bootstrap", "20", "--force", str(clip / "force.csv"),
            "--phase-start-s", "0.02", "--phase-end-s", "0.95", "--json"]  # fmt: skip
    assert main(base) == 2
    assert "density from force needs the probe depth (--depth-m)" in capsys.readouterr().err
    assert main([*base, "--depth-m", "0.06"]) == 0
    assert json.loads(capsys.readouterr().out)["force_mean_n"] > 0
