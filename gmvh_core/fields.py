"""Checking a JSON record against the dataclass it is loaded into: a hand-edited file is one
line naming the field, not a traceback where the value is first used."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

from gmvh_core.errors import GmvhError


def check_fields(
    cls: type,
    d: dict[str, Any],
    path: str | Path,
    what: str,
    fix: str,
    prefix: str = "",
    skip: Iterable[str] = (),
    unknown_ok: bool = False,
    finite: bool = True,
) -> None:
    """GmvhError naming the first field of dataclass `cls` that `d` lacks, or whose value is
    not of its annotated kind (finite numbers where it says float), or (unless `unknown_ok`)
    a key it does not know. `what` names the file's kind, `fix` the way out. `finite=False`
    takes NaN and infinity as floats (values gmvh writes where one is not known)."""
    if not isinstance(d, dict):
        raise GmvhError(path, f"not {what} ({prefix.rstrip('.') or 'the file'} is not a JSON "
                        "object)")  # fmt: skip
    names, skip = {f.name: f for f in fields(cls)}, set(skip)
    unknown = sorted(set(d) - set(names) - skip)
    if unknown and not unknown_ok:
        raise GmvhError(path, f"not {what} (unknown key {prefix}{unknown[0]})")
    for name, f in names.items():
        if name in skip:
            continue
        if name not in d:
            if f.default is MISSING and f.default_factory is MISSING:
                raise GmvhError(path, f"not {what} (no {prefix}{name})")
            continue
        if not of_kind(d[name], str(f.type), finite):
            raise GmvhError(path, f"{prefix}{name} is not a {f.type} (a hand edit?): {fix}")


def finite_number(value: Any) -> bool:
    """Whether a JSON value is a finite number (bool is not; nor is an integer past a float's
    range, such as 10**400 in a hand edit, where math.isfinite raises OverflowError)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def of_kind(value: Any, kind: str, finite: bool = True) -> bool:
    """Whether a JSON value is of an annotation written as text (float: a number, finite
    unless `finite` is False)."""
    kind = kind.strip()
    if kind.endswith("| None"):
        return value is None or of_kind(value, kind[: -len("| None")], finite)
    if kind == "Any":
        return True
    if kind == "float":
        # (not finite: inf and nan are taken as asked; an int still within a float's range)
        return finite_number(value) or (not finite and isinstance(value, float))
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind in ("str", "bool"):
        return isinstance(value, {"str": str, "bool": bool}[kind])
    if kind.startswith("list[") and kind.endswith("]"):
        return isinstance(value, list) and all(of_kind(v, kind[5:-1], finite) for v in value)
    if kind.startswith("dict[str, ") and kind.endswith("]"):
        return isinstance(value, dict) and all(
            isinstance(k, str) and of_kind(v, kind[10:-1], finite) for k, v in value.items()
        )
    return True  # (a kind this check does not know: taken as it is)


def nan_for_null(value: Any, kind: str) -> Any:
    """A JSON value of annotation `kind` with null read as NaN where a float is asked (not
    `float | None`): gmvh writes a number that is not known as null (JSON has no NaN)."""
    kind = kind.strip()
    if kind.endswith("| None"):
        return None if value is None else nan_for_null(value, kind[: -len("| None")])
    if kind == "float":
        return math.nan if value is None else value
    if kind.startswith("list[") and kind.endswith("]") and isinstance(value, list):
        return [nan_for_null(v, kind[5:-1]) for v in value]
    if kind.startswith("dict[str, ") and kind.endswith("]") and isinstance(value, dict):
        return {k: nan_for_null(v, kind[10:-1]) for k, v in value.items()}
    return value


def nan_for_null_fields(cls: type, d: Any) -> Any:
    """`d` (a record of dataclass `cls`) with nan_for_null applied to each field it holds."""
    if not isinstance(d, dict):
        return d
    kinds = {f.name: str(f.type) for f in fields(cls)}
    return {k: nan_for_null(v, kinds[k]) if k in kinds else v for k, v in d.items()}


def paths_as_given(obj: Any) -> None:
    """Make a str (or other path-like) value of each field of dataclass `obj` annotated as a
    Path a Path, as the CLI's would be: a script may pass `video="clip/video.mp4"`."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        if "Path" in str(f.type) and isinstance(value, str | os.PathLike):
            if not isinstance(value, Path):
                setattr(obj, f.name, Path(value))
