"""Catalog: shipped presets load, their design holds, and bad catalogs fail clearly."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest
from scipy.stats import spearmanr

from gmvh_core.catalog import Material, load_catalog, shipped_catalog_path
from gmvh_core.errors import GmvhError

GM15_NAMED = [
    "millet",
    "cassia_seed",
    "coffee_bean",
    "sand",
    "sunflower_seed",
    "inshell_peanut",
    "crushed_peanut",
    "cat_litter",
    "large_macaroni",
]


def test_gm15_has_the_paper_materials_and_beach_sands() -> None:
    cat = load_catalog()
    names = cat.names()
    assert set(GM15_NAMED) <= set(names)
    assert {"beach_far", "beach_middle", "beach_near"} <= set(names)
    assert len([n for n in names if not n.startswith("beach_")]) == 15
    assert cat.text == shipped_catalog_path("gm15").read_text()


def test_gm15_relative_order_and_special_materials() -> None:
    cat = load_catalog()
    assert cat["millet"].size_mm < cat["coffee_bean"].size_mm < cat["large_macaroni"].size_mm
    assert cat["sand"].size_mm < cat["millet"].size_mm
    assert cat["sand"].sim_radius_mm >= cat["sand"].size_mm / 2  # coarse-grained, and says so
    assert "coarse" in cat["sand"].note
    pea = cat["crushed_peanut"]
    assert pea.cohesion > 0 and pea.adhesion > 0 and pea.sheen > 0
    assert pea.texture < min(m.texture for m in cat.materials.values() if m.name != pea.name)
    near, far = cat["beach_near"], cat["beach_far"]
    assert near.cohesion > 5 * cat["beach_middle"].cohesion > 0
    assert far.cohesion == 0 and abs(far.density_kg_m3 / cat["sand"].density_kg_m3 - 1) < 0.1


def test_gm15_size_does_not_move_with_density_and_friction() -> None:
    ms = [m for m in load_catalog().materials.values() if not m.name.startswith("beach_")]
    size = [m.size_mm for m in ms]
    rho_fric = spearmanr(size, [m.friction for m in ms])[0]
    rho_dens = spearmanr(size, [m.density_kg_m3 for m in ms])[0]
    assert abs(rho_fric) < 0.3
    assert rho_dens < 0.3  # never rising together


def _differences(a: Material, b: Material) -> set[str]:
    skip = {"name", "label", "note", "size_class", "density_class"}
    return {
        f.name
        for f in fields(Material)
        if f.name not in skip and getattr(a, f.name) != getattr(b, f.name)
    }


def test_controlled_variants_change_one_property() -> None:
    cat = load_catalog(shipped_catalog_path("controlled"))
    base = cat["base"]
    groups = {
        frozenset({"size_mm", "sim_radius_mm"}): "size",
        frozenset({"density_kg_m3"}): "density",
        frozenset({"friction"}): "friction",
        frozenset({"shape", "n_vertices"}): "shape",
        frozenset({"shape"}): "shape",
        frozenset({"cohesion"}): "cohesion",
    }
    seen = set()
    for name in cat.names():
        if name == "base":
            continue
        diff = frozenset(_differences(base, cat[name]))
        assert diff in groups, f"{name} changes {sorted(diff)}"
        seen.add(groups[diff])
    assert seen == {"size", "density", "friction", "shape", "cohesion"}
    assert _differences(cat["base_heavy"], cat["base_light"]) == {"density_kg_m3"}


BAD = [
    ("not toml [", "not valid TOML"),
    ("x = 1\n", "unknown top-level key(s) x: each material is a table [materials.<name>]"),
    ("[material.a]\nx = 1\n", "unknown top-level key(s) material"),  # (a typo: it was left out)
    ("", "no [materials"),
    ('[materials."açaí"]\nlabel = "A"\n', "name must be snake_case ASCII"),
    ('[materials."lentil²"]\nlabel = "A"\n', "name must be snake_case ASCII"),
    ("[materials.a]\nlabel = 'A'\n", "missing field"),
    ("[materials.a]\nfoo = 1\n", "unknown field"),
    (f"[materials.{'a' * 300}]\nlabel = 'A'\n", "a name of 300 characters; at most 100"),
    ("x = " + "[" * 50_000 + "]" * 50_000 + "\n", "not valid TOML (nested too deeply)"),
]


@pytest.mark.parametrize(("text", "problem"), BAD)
def test_bad_catalog_names_the_file_and_problem(tmp_path: Path, text: str, problem: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(GmvhError) as err:
        load_catalog(p)
    assert str(p) in str(err.value) and problem in str(err.value)


@pytest.mark.parametrize(
    ("field", "value", "problem"),
    [
        ("density_kg_m3", "-5", "materials.millet.density_kg_m3 must be > 0"),
        ("shape", '"blob"', "materials.millet.shape must be one of"),
        ("colour", "[1, 2]", "materials.millet.colour must be"),
        ("friction", '"high"', "materials.millet.friction must be a number"),
        ("friction", "inf", "materials.millet.friction must be a finite number, not inf"),
        ("density_kg_m3", "1e300", "materials.millet.density_kg_m3 is 1e.300: at most 25000"),
        ("sim_radius_mm", "60", "materials.millet.sim_radius_mm is 60: at most 20 is taken"),
        ("size_mm", "-inf", "materials.millet.size_mm must be a finite number"),
        ("label", '" "', "materials.millet.label must not be empty"),
        # (0.1 drew needles of grains simulated as disks)
        (
            "aspect",
            "0.1",
            "materials.millet.aspect is 0.1: it is length / width, at least 1 "
            "\\(for grains 10 times as long as wide give 10\\)",
        ),
    ],
)
def test_bad_field_is_named(tmp_path: Path, field: str, value: str, problem: str) -> None:
    text = shipped_catalog_path().read_text()
    head, rest = text.split("[materials.millet]", 1)
    lines = rest.splitlines()
    lines = [f"{field} = {value}" if ln.startswith(f"{field} =") else ln for ln in lines]
    p = tmp_path / "c.toml"
    p.write_text(head + "[materials.millet]" + "\n".join(lines))
    with pytest.raises(GmvhError, match=problem.replace("[", r"\[")):
        load_catalog(p)


def test_unknown_material_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(GmvhError, match="unknown material 'plutonium' \\(known: millet"):
        load_catalog()["plutonium"]
    with pytest.raises(GmvhError, match="catalog file not found"):
        load_catalog(tmp_path / "none.toml")
    with pytest.raises(GmvhError, match="no shipped catalog"):
        shipped_catalog_path("nope")


def test_a_catalog_saved_with_a_byte_order_mark_reads(tmp_path: Path) -> None:
    """A Windows editor's BOM was "not valid TOML (Invalid statement (at line 1, column 1))"."""
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + shipped_catalog_path().read_bytes())
    cat = load_catalog(p)
    assert cat.names() == load_catalog().names() and not cat.text.startswith("\ufeff")


def test_a_bond_that_reforms_needs_a_bond(tmp_path: Path) -> None:
    text = shipped_catalog_path().read_text()
    p = tmp_path / "c.toml"  # (millet's cohesion is 0)
    p.write_text(text.replace("[materials.millet]", "[materials.millet]\ncohesion_reform = 0.5", 1))
    with pytest.raises(GmvhError, match="materials.millet.cohesion_reform is a fraction of "
                       "cohesion, which is 0"):  # fmt: skip
        load_catalog(p)
