"""The package's dependency ranges and the exact versions it is tested with agree."""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact pin"
            pins[canonicalize_name(name)] = version
    return pins


def _requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    extras = project["optional-dependencies"]
    return [Requirement(r) for r in [*project["dependencies"], *extras["ray"]]]


def test_every_dependency_has_a_range_and_a_pin_inside_it() -> None:
    pins = _pins()
    requirements = _requirements()
    assert {"numpy", "torch", "rerun-sdk", "viser", "ray"} <= {r.name for r in requirements}
    for req in requirements:
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} has no pin in constraints.txt"
        assert req.specifier.contains(pins[name]), f"{req.name}=={pins[name]} is not {req}"
        # a range, not a pin: gmvh installs beside other packages
        assert not any(s.operator == "==" for s in req.specifier), req


def test_the_installed_versions_are_the_pinned_ones() -> None:
    """`make` installed with constraints.txt: what the tests run with is what it pins."""
    for name, version in _pins().items():
        installed = importlib.metadata.version(name)  # (torch's local label: 2.13.0+cpu)
        assert SpecifierSet(f"=={version}").contains(installed), (name, installed)


def test_gmvh_core_never_imports_rerun_viser_or_the_workbench() -> None:
    """The layering rule: gmvh_core is the library, the workbench (Rerun, viser, the CLI) is
    built on it. Read from every source file (a lazy import inside a function too), and seen
    in a process that imports every gmvh_core module."""
    import ast
    import subprocess
    import sys

    core = ROOT / "gmvh_core"
    banned = ("rerun", "viser", "workbench")
    found = []
    for path in sorted(core.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])  # fmt: skip
            found += [f"{path.name}: {n}" for n in names if n.split(".")[0] in banned]
    assert found == []
    script = (
        "import importlib, pkgutil, sys, gmvh_core\n"
        "for m in pkgutil.walk_packages(gmvh_core.__path__, 'gmvh_core.'):\n"
        "    importlib.import_module(m.name)\n"
        f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {banned!r})))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300, check=True)  # fmt: skip
    assert out.stdout.strip() == ""
