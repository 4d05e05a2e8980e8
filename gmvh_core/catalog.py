"""The material catalog: TOML presets of granular materials that the simulator draws.

A catalog file holds one `[materials.<name>]` table per material with the fields of
`Material`. Users extend it by copying a shipped catalog (`gmvh materials --toml > my.toml`
writes `gmvh_core/catalogs/gm15.toml`, comments and all), editing it and passing
`--catalog FILE`.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any

from gmvh_core.errors import GmvhError

CATALOG_DIR = Path(__file__).resolve().parent / "catalogs"
SHAPES = ("round", "polygon")
NAME_RE = re.compile(r"[a-z0-9_]*[a-z0-9][a-z0-9_]*")  # (snake_case ASCII, as earlier ones)
NAME_MAX = 100  # characters of a material name (a folder name: 255 bytes at most)
SIZE_CLASSES = ("small", "medium", "large")
DENSITY_CLASSES = ("light", "medium", "heavy")
UNSIMULATED_KEYS = ("name", "label", "note")  # what a catalog may say of a material freely


@dataclass(frozen=True, kw_only=True)
class Material:
    """One granular material. Units are in the field names; `note` explains choices.

    The true values and classes may be left out of a material only recorded (not simulated):
    unknown, it is not scored or calibrated on for that property (a value made up to fill the
    field was taken as the truth)."""

    name: str  # catalog key, also the data folder name (snake_case)
    label: str  # human name
    size_mm: float | None = None  # TRUE mean particle size (diameter, mm); None: not known
    sim_radius_mm: float  # simulated mean grain radius (mm); fine grains are coarse-grained
    size_rel_std: float  # relative standard deviation of the simulated radius
    shape: str  # "round" (disk) or "polygon"
    n_vertices: int  # polygon corners (ignored for round grains)
    aspect: float  # length / width of a grain (1 = isotropic)
    density_kg_m3: float | None = None  # bulk density (container mass / volume), kg/m^3
    friction: float  # Coulomb friction coefficient grain-grain and grain-probe
    restitution: float  # coefficient of restitution (0 = no bounce)
    cohesion: float  # tensile strength of grain-grain bonds, kPa (0 = cohesionless)
    colour: tuple[int, int, int]  # mean RGB colour, 0..255
    colour_var: float  # relative per-grain colour variation, 0..1
    texture: float  # contrast of the grain-fixed texture (spots, stripes), 0..1
    size_class: str | None = None  # small | medium | large (by hand, as in GM15-VF)
    density_class: str | None = None  # light | medium | heavy
    note: str = ""  # free text: coarse-graining, what a field stands for, caveats
    adhesion: float = 0.0  # adhesive strength grain-probe, kPa (oil film, moisture)
    sheen: float = 0.0  # strength of a specular highlight fixed to the light, 0..1
    oil_film: float = 0.0  # oil film bridging grains and smearing their outlines, 0..1
    # strength of a re-formed bond, as a fraction of `cohesion`: wet grains that touch again
    # form a new liquid bridge (0 = a broken bond stays broken, as in a cemented material)
    cohesion_reform: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["colour"] = list(self.colour)
        return d


@dataclass
class Catalog:
    """A loaded catalog: its file, its exact text (copied into data sets) and its materials."""

    path: Path
    text: str
    materials: dict[str, Material]

    def __getitem__(self, name: str) -> Material:
        try:
            return self.materials[name]
        except KeyError:
            known = ", ".join(self.names())
            raise GmvhError(self.path, f"unknown material {name!r} (known: {known})") from None

    def __contains__(self, name: object) -> bool:
        return name in self.materials

    def names(self) -> list[str]:
        return list(self.materials)

    def class_contradictions(self) -> list[str]:
        """A line for each class that contradicts the values: a material of a smaller size
        (or lighter density) class than another but a larger size_mm (density_kg_m3). The
        axis-pair ranking reads the classes and the calibration the values, so they would
        disagree. Materials without a class or a value take no part."""
        out = []
        for cls, val, order in (("size_class", "size_mm", SIZE_CLASSES),
                                ("density_class", "density_kg_m3", DENSITY_CLASSES)):  # fmt: skip
            have = [m for m in self.materials.values()
                    if getattr(m, cls) is not None and getattr(m, val) is not None]  # fmt: skip
            rank = {m.name: order.index(getattr(m, cls)) for m in have}
            for a in have:
                v = getattr(a, val)
                above = [b for b in have if rank[b.name] > rank[a.name] and getattr(b, val) < v]
                if above:
                    b = min(above, key=lambda m: getattr(m, val))
                    more = f" (and {len(above) - 1} more)" if len(above) > 1 else ""
                    out.append(f"materials.{a.name}: {cls} {getattr(a, cls)!r} with {val} {v:g}, "
                               f"more than {b.name}'s {getattr(b, val):g} of class "
                               f"{getattr(b, cls)!r}{more}")  # fmt: skip
        return out


def shipped_catalog_path(name: str = "gm15") -> Path:
    """Path of a catalog shipped with gmvh: "gm15" or "controlled"."""
    path = CATALOG_DIR / f"{name}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in CATALOG_DIR.glob("*.toml")))
        raise GmvhError(path, f"no shipped catalog {name!r} (shipped: {known})")
    return path


def load_catalog(path: str | Path | None = None) -> Catalog:
    """Read and validate a catalog file (None: the shipped gm15 catalog)."""
    path = Path(path) if path is not None else shipped_catalog_path("gm15")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GmvhError(path, "catalog file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise GmvhError(path, f"unreadable catalog ({exc})") from None
    text = text.removeprefix("\ufeff")  # (a byte-order mark, as Windows editors save it)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GmvhError(path, f"not valid TOML ({exc})") from None
    except RecursionError:  # (arrays nested past Python's recursion limit)
        raise GmvhError(path, "not valid TOML (nested too deeply)") from None
    other = sorted(set(data) - {"materials"})
    if other:  # (a typo, [material.x], was left out without a word)
        raise GmvhError(path, f"unknown top-level key(s) {', '.join(other)}: each material is "
                        "a table [materials.<name>]")  # fmt: skip
    table = data.get("materials")
    if not isinstance(table, dict) or not table:
        raise GmvhError(path, "no [materials.<name>] tables")
    materials = {name: _parse_material(name, entry, path) for name, entry in table.items()}
    return Catalog(path=path, text=text, materials=materials)


def _parse_material(name: str, entry: Any, path: Path) -> Material:
    where = f"materials.{name}"
    if not isinstance(entry, dict):
        raise GmvhError(path, f"{where} must be a table")
    if not NAME_RE.fullmatch(name):  # (isalnum took accented letters, ², into folder names)
        raise GmvhError(path, f"{where}: name must be snake_case ASCII: a-z, 0-9 and _, with "
                        "a letter or digit")  # fmt: skip
    if len(name) > NAME_MAX:  # (300 characters failed later: "meta.json: File name too long")
        raise GmvhError(path, f"materials.{name[:40]}...: a name of {len(name)} characters; "
                        f"at most {NAME_MAX} (it names the data set's folders)")  # fmt: skip
    known = {f.name for f in fields(Material)} - {"name"}
    unknown = sorted(entry.keys() - known)
    if unknown:
        raise GmvhError(path, f"{where}: unknown field(s) {', '.join(unknown)}")
    required = {f.name for f in fields(Material) if f.default is MISSING} - {"name"}
    missing = sorted(required - entry.keys())
    if missing:
        raise GmvhError(path, f"{where}: missing field(s) {', '.join(missing)}")
    values: dict[str, Any] = {"name": name}
    for f in fields(Material):
        if f.name == "name" or f.name not in entry:
            continue
        values[f.name] = _check_field(f.name, entry[f.name], f"{where}.{f.name}", path)
    if not values["label"].strip():
        raise GmvhError(path, f"{where}.label must not be empty (the name shown for it)")
    if values.get("cohesion_reform", 0.0) > 0 and values["cohesion"] == 0:
        raise GmvhError(path, f"{where}.cohesion_reform is a fraction of cohesion, which is 0: "
                        "give the bonds a cohesion, or leave cohesion_reform out")  # fmt: skip
    return Material(**values)


_POSITIVE = {"size_mm", "sim_radius_mm", "density_kg_m3", "aspect"}
_UNIT = {"colour_var", "texture", "restitution", "size_rel_std", "sheen", "oil_film",
         "cohesion_reform"}  # fmt: skip
_NONNEG = {"friction", "cohesion", "adhesion"}
# largest values taken: above them a typo (60 for 6), not a granular material of a probe drag
# (a grain of sim_radius_mm over 20 is as large as the bed below the probe tip)
_AT_MOST = {"size_mm": 200.0, "sim_radius_mm": 20.0, "density_kg_m3": 25000.0, "aspect": 10.0,
            "friction": 5.0, "cohesion": 100.0, "adhesion": 100.0}  # fmt: skip
_CHOICES = {"shape": SHAPES, "size_class": SIZE_CLASSES, "density_class": DENSITY_CLASSES}


def _check_field(name: str, value: Any, where: str, path: Path) -> Any:
    if name in ("label", "note") or name in _CHOICES:
        if not isinstance(value, str):
            raise GmvhError(path, f"{where} must be a string")
        if name in _CHOICES and value not in _CHOICES[name]:
            raise GmvhError(path, f"{where} must be one of {', '.join(_CHOICES[name])}")
        return value
    if name == "colour":
        ok = isinstance(value, list) and len(value) == 3
        if not ok or not all(
            isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value
        ):  # (true, false was taken as 1, 0 and written to meta.json as true, false)
            raise GmvhError(path, f"{where} must be [r, g, b] with integers 0..255")
        return (value[0], value[1], value[2])
    if name == "n_vertices":
        if not isinstance(value, int) or isinstance(value, bool) or not 3 <= value <= 12:
            raise GmvhError(path, f"{where} must be an integer 3..12")
        return value
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise GmvhError(path, f"{where} must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise GmvhError(path, f"{where} must be a finite number, not {v}")
    if name in _AT_MOST and v > _AT_MOST[name]:
        raise GmvhError(path, f"{where} is {v:g}: at most {_AT_MOST[name]:g} is taken (a typo?)")
    if name in _POSITIVE and not v > 0:
        raise GmvhError(path, f"{where} must be > 0")
    if name in _UNIT and not 0 <= v <= 1:
        raise GmvhError(path, f"{where} must be in 0..1")
    if name in _NONNEG and not v >= 0:
        raise GmvhError(path, f"{where} must be >= 0")
    if name == "aspect" and v < 1:  # (0.1 drew needles of grains simulated as disks)
        raise GmvhError(path, f"{where} is {v:g}: it is length / width, at least 1 (for "
                        f"grains {1 / v:g} times as long as wide give {1 / v:g})")  # fmt: skip
    return v
