"""Which room may a module touch: imports only go down the floors, as README's layout says.

    api  ->  shadow  ->  synth  ->  sim  ->  kb  ->  formats

A module may import from its own package and from any package on a lower floor, never from
a higher one; ``formats`` imports no other part of nrp (and nothing heavier than numpy and
jsonschema); imports are absolute (``from nrp.sim.scene import ...``), so this test can read
them. Below ``api``, the entry points, a module imports nrp modules at its top, not inside
functions, except where :data:`LAZY` says why.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"formats": 0, "kb": 1, "sim": 2, "synth": 3, "shadow": 4, "api": 5}
#: Function-local imports of nrp modules outside api/, and why each waits.
LAZY: dict[tuple[str, str], str] = {}
#: What formats/ may import besides the standard library.
FORMATS_DEPENDENCIES = {"numpy", "jsonschema"}


def sources() -> list[Path]:
    return sorted(p for package in FLOORS for p in (ROOT / package).rglob("*.py"))


def imports(path: Path) -> list[tuple[int, str, bool]]:
    """``(line, module, inside a function)`` of every import statement of ``path``."""
    tree = ast.parse(path.read_text())
    local = {id(sub) for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
             for sub in ast.walk(node) if isinstance(sub, (ast.Import, ast.ImportFrom))}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name, id(node) in local) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = "." * node.level + (node.module or "")
            out.append((node.lineno, module, id(node) in local))
    return out


SOURCES = sources()


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(ROOT)) for p in SOURCES])
def test_imports_only_go_down(path):
    package = path.relative_to(ROOT).parts[0]
    for line, module, _ in imports(path):
        assert not module.startswith("."), f"{path.name}:{line}: relative import {module!r}: write it absolute"
        parts = module.split(".")
        if parts[0] in FLOORS:
            pytest.fail(f"{path.name}:{line}: {module} is imported without the nrp root (nrp.{module})")
        if parts[0] == "nrp" and len(parts) > 1:
            target = parts[1]
            assert target in FLOORS, f"{path.name}:{line}: unknown part of nrp {module!r}"
            assert FLOORS[target] <= FLOORS[package], (
                f"{path.relative_to(ROOT)}:{line}: {package} (floor {FLOORS[package]}) imports {module} "
                f"(floor {FLOORS[target]}): imports only go down")


def test_formats_is_the_ground_floor():
    for path in (ROOT / "formats").rglob("*.py"):
        for line, module, _ in imports(path):
            top = module.split(".")[0]
            if top == "nrp":
                assert module.startswith("nrp.formats"), f"{path.name}:{line}: formats imports {module}"
            else:
                assert top in sys.stdlib_module_names or top in FORMATS_DEPENDENCIES or top == "__future__", (
                    f"{path.name}:{line}: formats imports {module}; it may use only {sorted(FORMATS_DEPENDENCIES)}")


def test_modules_below_api_import_nrp_at_their_top():
    found = set()
    for path in SOURCES:
        rel = str(path.relative_to(ROOT))
        if rel.startswith("api/"):
            continue
        for line, module, inside in imports(path):
            if inside and module.startswith("nrp."):
                assert (rel, module) in LAZY, (
                    f"{rel}:{line}: {module} is imported inside a function; import it at the top, or say in "
                    "tests/test_layout.py LAZY why it must wait")
                found.add((rel, module))
    assert found == set(LAZY), f"LAZY names imports that are gone: {set(LAZY) - found}"
