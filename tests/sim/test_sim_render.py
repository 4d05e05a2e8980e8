"""Material-driven rendering: the oil film merges grain outlines; other materials are untouched."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gmvh_core.catalog import load_catalog
from gmvh_core.errors import GmvhError
from gmvh_core.sim import PRESETS
from gmvh_core.sim import render as render_mod

CFG = PRESETS["tiny"].with_(frames=2, image_noise=0.0, blur_px=0.0, light_change=0.0)
R = 12.0  # grain radius, px


def _truth() -> dict[str, np.ndarray]:
    """A row of three disks at y = 300: two touching (x 200, 224), one 3 px apart (x 251)."""
    phi = np.arange(24) * 2 * np.pi / 24
    disk = R * np.stack([np.cos(phi), np.sin(phi)], 1)
    xy = np.array([[200.0, 300.0], [224.0, 300.0], [251.0, 300.0]])
    g, f = len(xy), CFG.frames
    return {
        "frame_t_s": np.arange(f, dtype=np.float64) / CFG.fps,
        "grain_xy": np.repeat(xy[None], f, 0).astype(np.float32),
        "grain_angle": np.zeros((f, g), dtype=np.float32),
        "grain_visible": np.ones((f, g), dtype=bool),
        "grain_vertices": np.repeat(disk[None], g, 0).astype(np.float32),
        "grain_radius_px": np.full(g, R, dtype=np.float32),
        "probe_box_px": np.array([[20.0, 0.0, 30.0, 100.0]] * f, dtype=np.float32),
    }


def _render(material_name: str, **changes: float) -> np.ndarray:
    mat = replace(load_catalog()[material_name], **changes)
    truth = _truth()
    look = render_mod.make_look(mat, truth, CFG, np.random.default_rng(3))
    return render_mod.render_frame(look, truth, 0, CFG).astype(np.float32)


def _step(img: np.ndarray, x: int) -> float:
    """Mean absolute horizontal difference across the column x, over the disks' middle rows."""
    rows = slice(300 - 6, 300 + 7)
    return float(np.abs(img[rows, x + 2] - img[rows, x - 2]).mean())


def test_oil_film_lowers_contrast_at_grain_boundaries_and_bridges_gaps() -> None:
    dry = _render("crushed_peanut", oil_film=0.0, sheen=0.0)
    oily = _render("crushed_peanut", oil_film=1.0, sheen=0.0)
    # the gap between the 2nd and 3rd disk (x 236..239) shows the dark wall when dry
    gap = (slice(298, 303), slice(237, 239))
    assert dry[gap].mean() < 0.6 * dry[300, 224].mean()
    assert oily[gap].mean() > 0.8 * oily[300, 224].mean()  # the film bridges it
    # the outline against that gap and the contact between the touching pair fade
    assert _step(oily, 236) < 0.5 * _step(dry, 236)
    edge_dry = np.abs(np.diff(dry[280:320, 180:270], axis=1)).max()
    edge_oily = np.abs(np.diff(oily[280:320, 180:270], axis=1)).max()
    assert edge_oily < 0.5 * edge_dry
    # the grains stay where they are: the far outer outline still borders the wall
    assert oily[300, 180].mean() < 0.6 * oily[300, 200].mean()


def test_oil_film_also_smears_the_highlight() -> None:
    sharp = _render("crushed_peanut", oil_film=0.0)
    oily = _render("crushed_peanut", oil_film=1.0)
    assert oily[280:320, 185:265].max() < sharp[280:320, 185:265].max()


def test_materials_without_oil_film_never_take_the_film_path(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    cat = load_catalog()
    oily = [m.name for m in cat.materials.values() if m.oil_film > 0]
    assert oily == ["crushed_peanut"]
    before = _render("millet")

    def boom(*_: object) -> None:
        raise AssertionError("oil film applied to a material without one")

    monkeypatch.setattr(render_mod, "_oil_film", boom)
    after = _render("millet")
    assert np.array_equal(before, after)
    assert np.array_equal(_render("millet", oil_film=0.0), before)


@pytest.mark.parametrize(
    ("field", "good", "bad"), [("oil_film", "1.0", "1.5"), ("cohesion_reform", "1.0", "-0.5")]
)
def test_catalog_checks_unit_ranges(tmp_path: Path, field: str, good: str, bad: str) -> None:
    text = (Path(load_catalog().path)).read_text(encoding="utf-8")
    broken = text.replace(f"{field} = {good}", f"{field} = {bad}")
    assert broken != text
    path = tmp_path / "bad.toml"
    path.write_text(broken, encoding="utf-8")
    with pytest.raises(GmvhError, match=f"{field} must be in 0..1"):
        load_catalog(path)
