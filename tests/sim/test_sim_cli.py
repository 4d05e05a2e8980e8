"""`gmvh simulate / materials / physics` end to end on the tiny preset."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from gmvh_core.catalog import load_catalog
from gmvh_core.recording import load_dataset
from gmvh_core.sim import derive_seed
from workbench.cli import main


def test_simulate_tiny_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "data"
    args = ["simulate", "--preset", "tiny", "--material", "millet", "--material", "gravel"]
    args += [
        "--clips",
        "1",
        "--seed",
        "4",
        "--frames",
        "12",
        "--depth-cm",
        "1.5",
        "--beds",
        "2",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    ds = load_dataset(out, check_video=True)
    assert [c.key for c in ds.clips] == ["gravel/c000", "millet/c000"]
    assert all(c.meta.n_frames == 12 and c.meta.depth_m == pytest.approx(0.015) for c in ds.clips)
    assert all(c.meta.extra["sim_config"]["beds_per_material"] == 2 for c in ds.clips)
    for c in ds.clips:  # (what learn/data.bed_of splits by: bed 0 of its material)
        assert c.meta.extra["bed"] == str(derive_seed(4, c.meta.material, "bed", 0))
    assert main(args) == 0  # second run: everything is skipped
    assert len(load_dataset(out).clips) == 2
    assert capsys.readouterr().out.splitlines()[-1] == f"2 clips asked for are in {out}"
    one = args[:3] + args[5:]  # gravel only
    assert main(one) == 0  # what the run asked for, and what the data set holds besides
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"1 clip asked for is in {out} (it holds 2)"
    )
    runs = json.loads((out / "dataset.json").read_text())["runs"]  # which commands made it
    assert [(r["made"], r["seed"], r["simulated"], r["materials"]) for r in runs] == [
        ("simulate", 4, 2, ["gravel", "millet"]), ("simulate", 4, 0, ["gravel", "millet"]),
        ("simulate", 4, 0, ["gravel"])]  # fmt: skip
    assert all(r["git_commit"] and r["command"] for r in runs)


def test_unknown_material_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "data"
    code = main(["simulate", "--preset", "tiny", "--material", "kryptonite", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    known = ", ".join(gm15_names())
    assert err == f"gmvh: error: {GM15}: unknown material 'kryptonite' (known: {known})"
    assert not out.exists()  # (no data set begun: dataset.json, catalog.toml)


GM15 = Path(__file__).parents[2] / "gmvh_core" / "catalogs" / "gm15.toml"  # (the catalog looked in)


def gm15_names() -> list[str]:
    from gmvh_core.catalog import load_catalog

    return load_catalog(GM15).names()


def test_simulate_into_another_kind_of_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tracks = tmp_path / "tracks"
    (tracks / "m" / "c000").mkdir(parents=True)
    (tracks / "tracking.json").write_text("{}")
    (tracks / "m" / "c000" / "tracks.npz").write_bytes(b"kept")
    args = ["simulate", "--preset", "tiny", "--material", "millet", "--out", str(tracks)]
    assert main(args) == 2
    assert "holds a tracks folder (tracking.json)" in capsys.readouterr().err
    assert (tracks / "m" / "c000" / "tracks.npz").read_bytes() == b"kept"
    assert sorted(p.name for p in tracks.iterdir()) == ["m", "tracking.json"]


def test_unwritable_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "f").write_text("x")  # a file where a folder must be made
    args = ["simulate", "--preset", "tiny", "--material", "millet", "--out"]
    assert main([*args, str(tmp_path / "f" / "data")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(tmp_path / "f") in err and "Traceback" not in err


def test_bad_catalog_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[materials.x\n")
    assert main(["materials", "--catalog", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err


def test_materials_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["materials", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["crushed_peanut"]["cohesion"] > 0 and len(d) == 18


def test_materials_toml_is_the_start_of_a_catalog(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["materials", "--toml"]) == 0
    text = capsys.readouterr().out
    mine = tmp_path / "my.toml"
    mine.write_text(text + "\n[materials.lentil]\n" + _table_of(text, "millet"))
    assert main(["materials", "--catalog", str(mine), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    shipped = {n: m.to_dict() for n, m in load_catalog().materials.items()}
    assert {n: v for n, v in d.items() if n != "lentil"} == shipped  # the same entries
    assert d["lentil"] == {**shipped["millet"], "name": "lentil"}


def _table_of(text: str, name: str) -> str:
    """The lines of `[materials.NAME]`'s table in a catalog's text."""
    lines = text.split("\n")
    start = lines.index(f"[materials.{name}]") + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("[")), len(lines))
    return "\n".join(lines[start:end]) + "\n"


def test_physics_command_writes_a_report(tmp_path: Path) -> None:
    out = tmp_path / "physics.json"
    code = main(["physics", "--beds", "1", "--out", str(out)])
    d = json.loads(out.read_text())
    assert code == (0 if d["ok"] else 1)
    assert set(d["checks"]) == {
        "depth exponent in [1.5, 2.5]",
        "force proportional to density within 10%",
        "force rises with friction",
        "speed change < 10%",
    }
    # (the numbers depend on the seed and beds: it said neither, nor the code that made it)
    assert d["seed"] == 0 and d["beds"] == 1 and d["provenance"]["git_commit"]
    assert "numpy" in d["provenance"]["packages"] and d["provenance"]["command"]
    from gmvh_core.sim.command import check_physics_out

    check_physics_out(out)  # (an earlier report: written again)


def test_classes_that_contradict_the_values_are_said(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A catalog whose "small" material is larger than a "large" one was taken without a
    word: the axis-pair ranking reads the classes, the calibration the values."""
    from gmvh_core.catalog import shipped_catalog_path

    assert load_catalog().class_contradictions() == []
    assert load_catalog(shipped_catalog_path("controlled")).class_contradictions() == []
    text = shipped_catalog_path("gm15").read_text()
    start = text.index("[materials.millet]")
    end = text.index("[materials.", start + 1)
    millet = text[start:end].replace('size_class = "small"', 'size_class = "large"')
    assert millet != text[start:end]
    mine = tmp_path / "mine.toml"
    mine.write_text(text[:start] + millet + text[end:])
    lines = load_catalog(mine).class_contradictions()  # (every small and medium one is larger)
    assert len(lines) > 3 and all("more than millet's 2 of class 'large'" in x for x in lines)
    assert any(
        x.startswith("materials.cassia_seed: size_class 'small' with size_mm 3.6") for x in lines
    )
    with caplog.at_level("WARNING"):
        assert main(["materials", "--catalog", str(mine)]) == 0
    assert all(f"{mine}: {x}" in caplog.text for x in lines)


def test_physics_takes_a_users_catalog(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`gmvh physics` read the shipped controlled catalog only: a user's own material could
    not be checked before simulating a data set of it."""
    from gmvh_core.catalog import shipped_catalog_path

    text = shipped_catalog_path("controlled").read_text()
    mine = tmp_path / "mine.toml"
    mine.write_text(text.replace("[materials.base]", "[materials.my_sand]", 1))
    out = tmp_path / "physics.json"
    code = main(["physics", "--catalog", str(mine), "--material", "my_sand", "--beds", "1",
                 "--out", str(out)])  # fmt: skip
    d = json.loads(out.read_text())
    assert code == (0 if d["ok"] else 1)
    assert d["material"] == "my_sand" and d["catalog"] == str(mine) and d["n_grains"] > 0
    assert capsys.readouterr().out.startswith("my_sand: mean force")
    assert main(["physics", "--catalog", str(mine), "--beds", "1"]) == 2  # (base is renamed)
    err = capsys.readouterr().err  # (the default material is the controlled catalog's)
    assert f"{mine}: no material 'base' here (known: " in err and "give --material NAME" in err
    lacking = tmp_path / "lacking.toml"  # (a material of recordings only: no density)
    lacking.write_text(re.sub(r"(?m)^density_kg_m3 = .*\n", "", text))
    assert main(["physics", "--catalog", str(lacking), "--beds", "1"]) == 2
    assert "materials.base has no density_kg_m3" in capsys.readouterr().err


def test_physics_out_never_replaces_a_users_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A user's notes were replaced by the report (found by a walkthrough)."""
    for name, text in (("notes.json", "my precious notes\n"), ("cfg.json", '{"a": 1}')):
        mine = tmp_path / name
        mine.write_text(text)
        assert main(["physics", "--beds", "1", "--out", str(mine)]) == 2
        err = capsys.readouterr().err
        assert f"{mine}: exists and is not a physics report gmvh wrote" in err
        assert mine.read_text() == text


def test_physics_out_inside_a_data_set_is_refused_before_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It replaced a clip's meta.json with its report."""
    data = tmp_path / "data"
    (data / "sand" / "c000").mkdir(parents=True)
    (data / "dataset.json").write_text("{}")
    meta = data / "sand" / "c000" / "meta.json"
    meta.write_text("{}")
    assert main(["physics", "--beds", "1", "--out", str(meta)]) == 2
    assert "--out" in capsys.readouterr().err and meta.read_text() == "{}"


def test_too_few_frames_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["simulate", "--preset", "tiny", "--frames", "3", "--out", str(tmp_path / "d")])
    assert code == 2 and "no constant-speed phase" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_friction_jitter_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["simulate", "--preset", "tiny", "--material", "glass_beads", "--out"]
    with pytest.raises(SystemExit):  # (a flag error naming the flag, as --packing-jitter's)
        main([*base, str(tmp_path / "d"), "--friction-jitter", "1"])
    assert "argument --friction-jitter: must be under 1, not 1" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    assert main([*base, str(tmp_path / "d"), "--friction-jitter", "0.2"]) == 0
    meta = json.loads((tmp_path / "d" / "glass_beads" / "c000" / "meta.json").read_text())
    assert meta["extra"]["sim_config"]["friction_jitter"] == 0.2
    mu = load_catalog()["glass_beads"].friction
    assert 0.8 * mu <= meta["extra"]["friction"] <= 1.2 * mu != meta["extra"]["friction"]


def test_packing_jitter_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    base = ["simulate", "--preset", "tiny", "--material", "glass_beads", "--out"]
    with pytest.raises(SystemExit):
        main([*base, str(tmp_path / "d"), "--packing-jitter", "1.5"])
    assert "--packing-jitter: must be <= 1, not 1.5" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    assert main([*base, str(tmp_path / "d"), "--packing-jitter", "0.5"]) == 0
    meta = json.loads((tmp_path / "d" / "glass_beads" / "c000" / "meta.json").read_text())
    assert meta["extra"]["sim_config"]["packing_jitter"] == 0.5
    mu = load_catalog()["glass_beads"].friction
    assert 0.5 * mu <= meta["extra"]["pour_friction"] <= mu
    # (the tiny preset settles one bed a material: its clips share one packing, said)
    with caplog.at_level("WARNING"):
        assert main([*base, str(tmp_path / "one"), "--packing-jitter", "0.5", "--clips", "2"]) == 0
    assert "each material has one bed here (the tiny preset's; --beds): its 2 clips share" \
        in caplog.text  # fmt: skip
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert main([*base, str(tmp_path / "two"), "--packing-jitter", "0.5", "--clips", "2",
                     "--beds", "2"]) == 0  # fmt: skip
    assert "one bed here" not in caplog.text
    # a clip made before the option reads as made without it: resumed, not refused
    assert main([*base, str(tmp_path / "e")]) == 0
    path = tmp_path / "e" / "glass_beads" / "c000" / "meta.json"
    old = json.loads(path.read_text())
    del old["extra"]["sim_config"]["packing_jitter"]
    path.write_text(json.dumps(old))
    assert main([*base, str(tmp_path / "e"), "--clips", "2"]) == 0
    assert main([*base, str(tmp_path / "e"), "--clips", "2", "--packing-jitter", "0.5"]) == 2
    assert "simulated with other settings (packing_jitter 0, asked 0.5)" in capsys.readouterr().err


def test_bench_numbers_on_the_tiny_preset() -> None:
    import argparse

    from gmvh_core.sim import bench

    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    numbers, goals = bench.run(
        p.parse_args(
            [
                "--preset",
                "tiny",
                "--material",
                "glass_beads",
                "--all-cores",
                "--convergence-beds",
                "0",
            ]
        )
    )
    assert numbers["grains"] > 0 and numbers["frames"] == 40
    parts = (
        numbers["physics_s_per_clip"] + numbers["render_s_per_clip"] + numbers["encode_s_per_clip"]
    )
    assert parts > 0 and numbers["s_per_clip"] == pytest.approx(parts, abs=0.003)  # rounded
    assert numbers["realtime_factor"] > 0 and "s_per_clip" in goals


def test_a_data_set_whose_simulate_did_not_finish_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A data set cut short by an interrupt looked like a complete smaller one to `gmvh track`
    and `gmvh train` (found by a walkthrough); a finished simulate clears the mark."""
    from gmvh_core.recording import UNFINISHED_NAME, unfinished_note
    from gmvh_core.sim import clip as sim_clip

    out = tmp_path / "data"
    args = ["simulate", "--preset", "tiny", "--material", "millet", "--clips", "2"]
    args += ["--frames", "40", "--depth-cm", "1.5", "--out", str(out)]
    real = sim_clip.run_task
    calls: list[object] = []

    def second_fails(task: object) -> object:  # (Ctrl-C after the first clip)
        calls.append(task)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(sim_clip, "run_task", second_fails)
    assert main(args) == 130
    assert len(load_dataset(out).clips) == 1 and (out / UNFINISHED_NAME).is_file()
    # (the file itself names the clip still to go, not the whole plan, for other readers)
    assert json.loads((out / UNFINISHED_NAME).read_text())["clips"] == ["millet/c001"]
    note = unfinished_note(out)
    assert note is not None
    assert "did not finish (1 of 2 planned clips to go, millet/c001)" in note
    assert main(["track", str(out), "--out", str(tmp_path / "t"), "--preset", "tiny"]) == 0
    assert "a `gmvh simulate` into this data set did not finish" in caplog.text
    monkeypatch.setattr(sim_clip, "run_task", real)
    # a later simulate of another material finishes its own clips, not the earlier one's:
    # the mark stays, naming the clip still to go
    other = [*args[:4], "coffee_bean", "--clips", "1", *args[7:]]
    assert main(other) == 0
    note = unfinished_note(out)
    assert note is not None and "(1 of 3 planned clips to go, millet/c001)" in note
    assert main(args) == 0
    assert len(load_dataset(out).clips) == 3 and not (out / UNFINISHED_NAME).exists()
    assert unfinished_note(out) is None


def test_an_unfinished_mark_whose_clips_are_all_there_says_nothing(tmp_path: Path) -> None:
    """Its listed clips all there (made by hand, or by another command): no warning, where
    the old count still read "1 of 2 planned clips to go"."""
    import json

    from gmvh_core.recording import META_NAME, UNFINISHED_NAME, unfinished_note

    for clip in ("c000", "c001"):
        (tmp_path / "millet" / clip).mkdir(parents=True)
        (tmp_path / "millet" / clip / META_NAME).write_text("{}")
    mark = {"planned": 2, "to_simulate": 1, "clips": ["millet/c001"],
            "planned_clips": ["millet/c000", "millet/c001"]}  # fmt: skip
    (tmp_path / UNFINISHED_NAME).write_text(json.dumps(mark))
    assert unfinished_note(tmp_path) is None
    (tmp_path / "millet" / "c001" / META_NAME).unlink()
    note = unfinished_note(tmp_path)
    assert note is not None and "(1 of 2 planned clips to go, millet/c001)" in note


def test_the_data_sets_own_catalog_and_its_checks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """A custom material: simulate took gm15 without --catalog, though the data set had its
    own; a true sand radius hung for minutes; an edited catalog scored clips silently against
    values they were not simulated with (found by a walkthrough)."""
    from gmvh_core.analysis.known import from_dataset
    from gmvh_core.catalog import shipped_catalog_path
    from gmvh_core.errors import GmvhError

    text = shipped_catalog_path().read_text()
    mine = tmp_path / "mine.toml"
    lentil = text.split("[materials.millet]", 1)[1].split("\n[materials.", 1)[0]
    lentil = lentil.replace('"Millet"', '"Lentil"').replace(
        "density_kg_m3 = 760", "density_kg_m3 = 900"
    )
    mine.write_text(text + "\n[materials.lentil]" + lentil)  # (millet's twin, but for density)
    out = tmp_path / "data"
    base = ["simulate", "--preset", "tiny", "--clips", "1", "--frames", "12", "--out", str(out)]
    assert main([*base, "--material", "millet", "--catalog", str(mine)]) == 0
    assert main([*base, "--material", "lentil"]) == 0  # the data set's own catalog
    assert [c.key for c in load_dataset(out).clips] == ["lentil/c000", "millet/c000"]
    capsys.readouterr()
    sand = tmp_path / "sand.toml"
    sand.write_text(text.replace("sim_radius_mm = 1.5", "sim_radius_mm = 0.15", 1))
    demo = ["simulate", "--preset", "demo", "--clips", "1", "--material", "millet"]
    assert main([*demo, "--catalog", str(sand), "--out", str(tmp_path / "fine")]) == 2
    err = capsys.readouterr().err
    assert "materials.millet: grains of sim_radius_mm 0.15 fill this preset's bed (" in err
    assert "at most 20,000 are taken" in err and not (tmp_path / "fine").exists()
    for radius, said in (("1e-300", "more than can be counted"), ("1e-160", "more than can")):
        # (r^2 underflowed: a ZeroDivisionError; or the count overflowed int())
        dust = tmp_path / f"dust{radius}.toml"
        dust.write_text(text.replace("sim_radius_mm = 1.5", f"sim_radius_mm = {radius}", 1))
        argv = [*demo, "--catalog", str(dust), "--out", str(tmp_path / "dust")]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert (
            "fill this preset's bed (" in err and f"with {said}" in err and "Traceback" not in err
        )
    # (a --frames that makes the bed long is named as a cause: the catalog was blamed alone;
    # the bed: 500,000 mm of travel, 35 behind and 4,585 ahead for its heap, bed.ahead_mm)
    assert main([*base, "--material", "millet", "--frames", "1000000"]) == 2
    err = capsys.readouterr().err
    assert "fill this preset's bed (504619 x 30 mm for 1000000 frames at 2 cm)" in err
    assert "give fewer --frames or a smaller --depth-cm where those made the bed long" in err
    catalog = out / "catalog.toml"
    catalog.write_text(catalog.read_text().replace("size_mm = 2.0", "size_mm = 9.0", 1))
    with pytest.raises(GmvhError, match=r"materials.millet.size_mm is 9.0, but millet/c000 was "
                       r"simulated with 2.0 \(its meta.json\)"):  # fmt: skip
        from_dataset(load_dataset(out))
    # a field that is not scored may be edited, but the clips' values group the materials that
    # differ only in density (an edited friction split millet from its twin without a word)
    from gmvh_core.analysis.known import density_only_groups, material_params

    catalog.write_text(catalog.read_text().replace("size_mm = 9.0", "size_mm = 2.0", 1))
    assert density_only_groups(material_params(load_dataset(out), as_simulated=True)) == [
        ["lentil", "millet"]
    ]
    catalog.write_text(catalog.read_text().replace("friction = 0.35", "friction = 0.5", 1))
    with caplog.at_level("WARNING"):
        params = material_params(load_dataset(out), as_simulated=True)
    assert params["millet"]["friction"] == 0.35 and density_only_groups(params) == [
        ["lentil", "millet"]
    ]
    assert "materials.lentil's friction differ from what its clips were simulated with" in \
        caplog.text or "materials.millet's friction differ" in caplog.text  # fmt: skip


def test_a_killed_simulates_temporary_file_in_a_finished_clip_is_removed(tmp_path: Path) -> None:
    """A finished clip's meta.json is written again with its timings; a kill then left an
    empty `.meta.json.x.tmp` in the clip's folder, which no later run removed (found by a
    walkthrough: the clean-up looked 2 levels deep)."""
    base = ["simulate", "--preset", "tiny", "--material", "glass_beads", "--out", str(tmp_path)]
    assert main(base) == 0
    left = tmp_path / "glass_beads" / "c000" / ".meta.json.5yfa7og0.tmp"
    left.write_bytes(b"")
    assert main(base) == 0
    assert not left.exists() and (left.parent / "meta.json").is_file()


def test_a_simulate_that_will_not_fit_on_the_disk_says_so_early(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The clips still to go, at the mean size of those written, against the free disk: said
    once, after the first clip, not at the full disk hours later; a run that fits says nothing."""
    import shutil
    from collections import namedtuple

    out = tmp_path / "data"
    args = ["simulate", "--preset", "tiny", "--material", "millet", "--clips", "3"]
    args += ["--frames", "40", "--depth-cm", "1.5", "--workers", "1", "--out", str(out)]
    usage = namedtuple("usage", "total used free")
    free = {"bytes": 10**12}
    monkeypatch.setattr(shutil, "disk_usage", lambda _: usage(2 * 10**12, 0, free["bytes"]))
    with caplog.at_level("WARNING"):
        assert main(args) == 0
    assert "to simulate need about" not in caplog.text
    clip = sum(f.stat().st_size for f in (out / "millet" / "c000").iterdir())
    shutil.rmtree(out)
    caplog.clear()
    free["bytes"] = clip  # (room for one more clip, not the two still to go)
    with caplog.at_level("WARNING"):
        assert main(args) == 0  # (a warning: the tmpfs of a test never fills)
    said = [r.getMessage() for r in caplog.records if "to simulate need about" in r.getMessage()]
    assert len(said) == 1, said
    assert f"the 2 clips still to simulate need about {2 * clip / 1e6:,.1f} MB" in said[0]
    assert f"of the 1 written ({clip / 1e6:,.1f} MB each), and {clip / 1e6:,.1f} MB are free"\
        in said[0] and str(out) in said[0]  # fmt: skip


def test_a_materials_label_or_note_edited_is_no_other_simulation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Editing a material's label in DATA/catalog.toml refused more clips of it as "simulated
    with other settings (material label ...)", and the same catalog given as --catalog as
    "differs from the catalog given to this run", while the analysis takes the edit (a label
    and a note say nothing of the simulation: UNSIMULATED_KEYS). QA sweep."""
    from gmvh_core.recording import load_dataset

    out = tmp_path / "data"
    base = ["simulate", "--preset", "tiny", "--frames", "12", "--material", "millet", "--out",
            str(out)]  # fmt: skip
    assert main([*base, "--clips", "1"]) == 0
    catalog = out / "catalog.toml"
    text = catalog.read_text()
    assert 'label = "Millet"' in text
    catalog.write_text(text.replace('label = "Millet"', 'label = "Millet (hulled)"', 1))
    assert main([*base, "--clips", "2"]) == 0
    edited = tmp_path / "edited.toml"
    edited.write_text(catalog.read_text().replace('"Millet (hulled)"', '"Proso millet"', 1))
    assert main([*base, "--clips", "3", "--catalog", str(edited)]) == 0
    assert len(load_dataset(out).clips) == 3
    capsys.readouterr()
    edited.write_text(re.sub(r"friction = [0-9.]+", "friction = 0.01", edited.read_text(), count=1))
    assert main([*base, "--clips", "4", "--catalog", str(edited)]) == 2  # (what is simulated)
    assert (
        "differs from the catalog given to this run (material friction)" in capsys.readouterr().err
    )


def test_clips_of_a_material_the_catalog_lacks_refuse_more_clips(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With DATA/catalog.toml deleted, a custom material's clips escaped the same-settings
    check: a demo clip of seed 9 went in beside tiny clips of seed 0, exit 0, and gm15's
    catalog (without the custom material) was written as the data set's (QA sweep)."""
    from gmvh_core.catalog import shipped_catalog_path

    text = shipped_catalog_path().read_text()
    lentil = text.split("[materials.millet]", 1)[1].split("\n[materials.", 1)[0]
    mine = tmp_path / "mine.toml"
    mine.write_text(text + "\n[materials.lentil]" + lentil.replace('"Millet"', '"Lentil"'))
    out = tmp_path / "data"
    tiny = ["simulate", "--preset", "tiny", "--frames", "12", "--clips", "1", "--out", str(out)]
    assert main([*tiny, "--material", "lentil", "--catalog", str(mine)]) == 0
    (out / "catalog.toml").unlink()
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    argv = ["simulate", "--preset", "demo", "--material", "millet", "--seed", "9", "--out",
            str(out)]  # fmt: skip
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{out / 'lentil' / 'c000' / 'meta.json'}: a clip of material 'lentil', which" in err
    assert "(put DATA/catalog.toml back)" in err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing written


def test_a_material_without_clips_takes_the_given_catalogs_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """A material that blew up (no clip written) could not be simulated again with lowered
    values: "differs from the catalog given to this run; simulate into a new --out", losing
    the other materials' clips (QA sweep). With no clip of it yet it takes the new table, and
    DATA/catalog.toml becomes that catalog; a material with clips still refuses a change."""
    from gmvh_core.catalog import load_catalog, shipped_catalog_path

    text = shipped_catalog_path().read_text()
    lentil = text.split("[materials.millet]", 1)[1].split("\n[materials.", 1)[0]
    mine = tmp_path / "mine.toml"
    mine.write_text(text + "\n[materials.lentil]" + lentil.replace('"Millet"', '"Lentil"'))
    out = tmp_path / "data"
    tiny = ["simulate", "--preset", "tiny", "--frames", "12", "--clips", "1", "--out", str(out),
            "--catalog"]  # fmt: skip
    assert main([*tiny, str(mine), "--material", "millet"]) == 0  # (lentil: in it, no clip)
    fixed = tmp_path / "fixed.toml"
    table = "[materials.lentil]"
    head, rest = mine.read_text().split(table)
    fixed.write_text(head + table + re.sub(r"friction = [0-9.]+", "friction = 0.2", rest, count=1))
    with caplog.at_level("WARNING"):
        assert main([*tiny, str(fixed), "--material", "lentil"]) == 0
    assert f"{out / 'catalog.toml'}: now {fixed} (lentil, with no clip yet" in caplog.text
    assert load_catalog(out / "catalog.toml").materials["lentil"].friction == 0.2
    assert (out / "lentil" / "c000" / "meta.json").is_file()
    capsys.readouterr()
    assert main([*tiny, str(mine), "--material", "lentil", "millet"]) == 2  # lentil has a clip
    assert "'lentil' differs from the catalog given to this run (material friction)" in (
        capsys.readouterr().err
    )
