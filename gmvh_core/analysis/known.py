"""Known property values of materials: from a catalog, or from the user's class marks.

A marks file is JSON: {"material": {"size": "small", "density": "heavy"}, ...} (either key may
be left out). Catalog values become log size (mm) and log density (kg/m^3); marks become the
class ordinals 0, 1, 2.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gmvh_core.analysis.pairs import class_values
from gmvh_core.catalog import UNSIMULATED_KEYS
from gmvh_core.errors import GmvhError
from gmvh_core.io import read_json, short
from gmvh_core.recording import CATALOG_NAME, Dataset

log = logging.getLogger(__name__)


@dataclass
class Known:
    """What is known about each material (for calibration, axis pairs and evaluation)."""

    size: dict[str, float] = field(default_factory=dict)  # material -> size target
    size_kind: str = "log_mm"  # "log_mm" or "class"
    density: dict[str, float] = field(default_factory=dict)  # material -> density target
    density_kind: str = "log_kg_m3"  # "log_kg_m3" or "class"
    size_mm: dict[str, float] = field(default_factory=dict)  # true size (catalog), if known
    density_kg_m3: dict[str, float] = field(default_factory=dict)  # true density, if known
    size_class: dict[str, float] = field(default_factory=dict)  # size class ordinal
    density_class: dict[str, float] = field(default_factory=dict)  # density class ordinal


def said_names(names: list[str], most: int = 10) -> str:
    """Names for a one-line message: each cut short, the first `most` of them (a marks file's
    100 KB name was said whole)."""
    shown = ", ".join(short(n, 60) for n in names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def material_params(dataset: Dataset, as_simulated: bool = False) -> dict[str, dict]:
    """Catalog entry of each material of the data set (catalog.toml, else clip meta params).
    `as_simulated`: a simulated material's entry is the one its clips were made with (their
    meta.json), whatever catalog.toml says now (an edit of a field that is not scored, such as
    friction, is allowed there, and said)."""
    params: dict[str, dict] = {}
    if (dataset.root / CATALOG_NAME).is_file():
        from gmvh_core.catalog import load_catalog

        cat = load_catalog(dataset.root / CATALOG_NAME)
        params = {n: m.to_dict() for n, m in cat.materials.items() if n in dataset.materials}
        _check_catalog_matches_clips(dataset, params)
    for clip in dataset.clips:
        made = clip.meta.material_params
        if made and (clip.material not in params or as_simulated):
            params[clip.material] = made
    return params


SCORED_KEYS = ("size_mm", "density_kg_m3", "size_class", "density_class")  # what is scored


def _check_catalog_matches_clips(dataset: Dataset, params: dict[str, dict]) -> None:
    """GmvhError when the data set's catalog.toml gives a simulated material another size,
    density or class than its clips were simulated with (their meta.json): an edited catalog
    would score the clips against values they do not have. (Real clips carry none: their
    catalog entry is the user's knowledge, and may be corrected.)"""
    checked: set[str] = set()
    for clip in dataset.clips:
        made = clip.meta.material_params
        if not made or clip.material in checked or clip.material not in params:
            continue
        checked.add(clip.material)
        edited = sorted(k for k in made if k not in (*SCORED_KEYS, *UNSIMULATED_KEYS)
                        and k in params[clip.material]
                        and _as_list(params[clip.material][k]) != _as_list(made[k]))  # fmt: skip
        if edited:
            log.warning("%s: materials.%s's %s differ from what its clips were simulated with "
                        "(%s's meta.json): the clips' values are what groups materials that "
                        "differ only in density", dataset.root / CATALOG_NAME, clip.material,
                        ", ".join(edited), clip.key)  # fmt: skip
        for key in SCORED_KEYS:
            if key in made and params[clip.material].get(key) != made[key]:
                raise GmvhError(
                    dataset.root / CATALOG_NAME,
                    f"materials.{clip.material}.{key} is {params[clip.material].get(key)!r}, "
                    f"but {clip.key} was simulated with {made[key]!r} (its meta.json): the "
                    "catalog was edited after the clips were made; put the value back (to "
                    "score them against other classes, give `--marks`)",
                )  # fmt: skip


DENSITY_KEYS = ("name", "label", "density_kg_m3", "density_class", "note", "colour")


def _as_list(v: Any) -> Any:
    """A value as JSON holds it (the catalog's colour tuple is meta.json's list)."""
    return list(v) if isinstance(v, tuple) else v


def density_only_groups(params: dict[str, dict]) -> list[list[str]]:
    """Groups of >= 2 materials whose entries differ only in density (and name, note, colour)."""
    groups: dict[str, list[str]] = {}
    for name, p in params.items():
        rest = {k: v for k, v in p.items() if k not in DENSITY_KEYS}
        if rest.get("size_mm") is None or p.get("density_kg_m3") is None:
            continue  # (a material whose size or density is not known)
        groups.setdefault(repr(sorted(rest.items())), []).append(name)
    out = []
    for names in groups.values():
        dens = {params[n].get("density_kg_m3") for n in names}
        if len(names) >= 2 and len(dens) == len(names):
            out.append(sorted(names))
    return sorted(out)


def from_dataset(dataset: Dataset) -> Known:
    """Catalog values of the data set's materials (its catalog.toml, else clip meta params)."""
    params = material_params(dataset)
    known = Known()
    for name, p in params.items():
        if p.get("size_mm"):
            known.size_mm[name] = float(p["size_mm"])
        if p.get("density_kg_m3"):
            known.density_kg_m3[name] = float(p["density_kg_m3"])
        for kind, attr in (("size", "size_class"), ("density", "density_class")):
            if p.get(attr):
                getattr(known, attr).update(class_values({name: str(p[attr])}, kind))
    known.size = {m: math.log(v) for m, v in known.size_mm.items()}
    known.density = {m: math.log(v) for m, v in known.density_kg_m3.items()}
    return known


UNMARKED = "unmarked"  # a material the user has not put in a class (as the workbench writes)


SESSION_READS_VERSIONS = (1, 2)  # the workbench session schema versions gmvh reads


def check_session_version(raw: dict[str, Any], where: str | Path) -> int:
    """A saved session's schema version, or a GmvhError for one this gmvh does not read (the
    workbench refused a session `gmvh pairs` and `gmvh embed --marks` took)."""
    version = raw.get("schema_version")
    if type(version) is not int or version not in SESSION_READS_VERSIONS:  # (True == 1)
        raise GmvhError(
            where,
            f"schema version {version!r} is not supported "
            f"(this gmvh reads versions {', '.join(map(str, SESSION_READS_VERSIONS))})",
        )
    return version


def session_marks(raw: dict[str, Any], marks_path: str | Path) -> dict[str, dict[str, str]]:
    """The class marks of a saved workbench session (its `size_class` and `density_class`
    maps) in the marks layout material -> {"size": .., "density": ..}."""
    check_session_version(raw, marks_path)
    out: dict[str, dict[str, str]] = {}
    for key, kind in (("size_class", "size"), ("density_class", "density")):
        marks = raw.get(key, {})
        if not isinstance(marks, dict):
            raise GmvhError(marks_path, f"session's '{key}' must map material names to classes")
        for name, cls in marks.items():
            out.setdefault(name, {})[kind] = cls
    return out


def check_session_run(raw: dict[str, Any], marks_path: str | Path, run_dir: Path) -> None:
    """A session's marks belong to its run (as the workbench holds them): one saved for
    another run that is still there is refused; one whose run is gone is read, with a
    warning (the workbench adopts it)."""
    saved = raw.get("run")
    if not isinstance(saved, str):
        raise GmvhError(marks_path, "session's 'run' must be the path of a run folder (a string)")
    here = run_dir.resolve()
    if Path(saved).resolve() == here:
        return
    if Path(saved).is_dir():
        raise GmvhError(marks_path, f"a session saved for the run {saved}, not {here}: give "
                        "that run, or a session of this one")  # fmt: skip
    log.warning("%s: a session saved for the run %s, which is gone; its marks are read for %s",
                marks_path, saved, here)  # fmt: skip


def apply_marks(
    known: Known, marks_path: str | Path, materials: list[str], run_dir: Path | None = None
) -> Known:
    """Replace the calibration targets with the user's class marks (checked names).

    The file maps material -> {"size": "small"|"medium"|"large", "density": "light"|...},
    either key optional and "unmarked" meaning no mark. A saved workbench session
    (sessions/NAME.json) gives the classes the workbench ranked by: the catalog's classes with
    the session's marks over them. The session must be of `run_dir` (when given); its marks of
    materials not in the data set rank nothing and are said and left out, as the workbench
    keeps them (a marks file naming an unknown material is an error: a typo, most likely)."""
    raw = read_json(marks_path, pipe_ok=True)  # (the user's own file: `--marks <(...)`)
    if not isinstance(raw, dict):
        raise GmvhError(marks_path, "class marks must be a JSON object material -> marks")
    sizes: dict[str, float] = {}
    dens: dict[str, float] = {}
    unknown = sorted(set(raw) - set(materials))
    if "schema_version" in raw and ("size_class" in raw or "density_class" in raw):
        if run_dir is not None:
            check_session_run(raw, marks_path, run_dir)
        raw = session_marks(raw, marks_path)
        sizes, dens = dict(known.size_class), dict(known.density_class)
        unknown = sorted(set(raw) - set(materials))
        if unknown:
            log.warning("%s: class marks for materials not in the data set are left out: %s",
                        marks_path, said_names(unknown))  # fmt: skip
            raw = {m: v for m, v in raw.items() if m in materials}
            unknown = []
    if unknown:
        raise GmvhError(marks_path, f"unknown material(s) in class marks: {said_names(unknown)}")
    for name, m in raw.items():
        if not isinstance(m, dict):
            raise GmvhError(marks_path, f"marks of {name!r} must be {{'size': .., 'density': ..}}")
        odd = sorted(set(m) - {"size", "density"})
        if odd:
            raise GmvhError(marks_path, f"marks of {name!r}: unknown key(s) {', '.join(odd)} "
                            "(use 'size' and 'density')")  # fmt: skip
        try:
            for kind, out in (("size", sizes), ("density", dens)):
                if m.get(kind) == UNMARKED:
                    out.pop(name, None)
                elif kind in m:
                    out.update(class_values({name: m[kind]}, kind))
        except GmvhError as exc:
            raise GmvhError(marks_path, exc.problem) from None
    if not sizes and not dens:
        raise GmvhError(marks_path, "no material has a size or density mark")
    known.size, known.size_kind = sizes, "class"
    known.density, known.density_kind = dens, "class"
    return known


def data_set_drift(cal: Any, data: Path) -> str | None:
    """`catalog_drift` of `cal` against the data set `data`'s catalog values; None as well
    when that data set is not there or cannot be read (a run sent alone: its calibration is
    what there is), or the calibration was made on class marks."""
    from gmvh_core.recording import DATASET_NAME, load_dataset

    if "class" in (cal.size_kind, cal.density_kind) or not (data / DATASET_NAME).is_file():
        return None
    try:
        return catalog_drift(cal, from_dataset(load_dataset(data)))
    except GmvhError as exc:  # (a clip of it damaged: not this estimate's problem)
        log.info("%s: catalog values not compared with the calibration's (%s)", data, exc)
        return None


def catalog_drift(cal: Any, known: Known) -> str | None:
    """Why a calibration made on the catalog's values (`cal`: size_known, density_known, their
    kinds and ref_materials) no longer matches the catalog's `known` values of its seen
    materials: a value corrected, given or left out since (None: the same). One made on class
    marks is not compared (the marks are not kept)."""
    seen = set(cal.ref_materials)
    for what, kinds, then, now, unit in (
        ("size", (cal.size_kind, known.size_kind), cal.size_known, known.size, "mm"),
        ("density", (cal.density_kind, known.density_kind), cal.density_known, known.density,
         "kg/m^3"),
    ):  # fmt: skip
        if "class" in kinds:  # (marks on either side: no catalog values to compare)
            continue
        now = {m: v for m, v in now.items() if m in seen}
        for m in sorted(set(then) | set(now)):
            a, b = then.get(m), now.get(m)
            if a is None or b is None or abs(a - b) > 1e-9:
                was, now_is = (("not known" if v is None else f"{math.exp(v):.4g} {unit}")
                               for v in (a, b))  # fmt: skip
                return (f"was calibrated on other catalog values ({what} of {m}: {was} then, "
                        f"{now_is} now)")  # fmt: skip
    return None
