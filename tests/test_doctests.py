"""The examples in nrp's docstrings are tests too: every module's doctests run with the suite
(what ``pytest --doctest-modules`` does, but by import name, so that each module is imported
once, as ``nrp.<package>.<module>``)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("formats", "kb", "sim", "synth", "shadow", "api")


def modules() -> list[str]:
    names = []
    for package in PACKAGES:
        pkg = importlib.import_module(f"nrp.{package}")
        names.append(pkg.__name__)
        names += [m.name for m in pkgutil.walk_packages(pkg.__path__, prefix=f"{pkg.__name__}.")]
    return sorted(names)


MODULES = modules()


def test_every_package_module_is_collected():
    files = {p.relative_to(ROOT).with_suffix("") for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    named = {Path(*m.split(".")[1:]) for m in MODULES}
    assert {f.parent if f.name == "__init__" else f for f in files} == named


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name, monkeypatch):
    monkeypatch.chdir(ROOT)                       # examples name files relative to the repository
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    failures = []
    for test in finder.find(module, name):
        result = runner.run(test, out=failures.append)
        if result.failed:
            failures.append(f"-- in {test.name}")
    assert not failures, "\n".join(failures)
