"""The Prolog side: the plunit tests that live beside the code (kb/prolog/*.plt), run in a
real swipl, and the source hygiene of every Prolog file (kb/prolog/tests/hygiene.pl)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from nrp.kb.bridge import PROLOG_DIR

# Every Prolog file of the knowledge base and of its test support, each checked on its own.
PROLOG_FILES = sorted(PROLOG_DIR.glob("*.pl")) + sorted((PROLOG_DIR / "tests").glob("*.pl"))


def _swipl() -> str:
    swipl = shutil.which("swipl")
    if swipl is None:
        pytest.fail("swipl is not installed: run scripts/install.sh")
    return swipl


def _atom(text: str) -> str:
    """``text`` as a quoted Prolog atom."""
    return "'" + text.replace("\\", "\\\\").replace("'", "\\'") + "'"


def test_plunit_suites_pass():
    goal = "load_test_files([]), (run_tests -> halt(0) ; halt(1))"
    files = [str(PROLOG_DIR / name) for name in ("nrp.pl", "safe_query.pl")]
    proc = subprocess.run([_swipl(), "-g", goal, "-t", "halt(2)", *files],
                          capture_output=True, text=True, timeout=300)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    assert output.count(".") >= 20, output  # one dot per passed test


@pytest.mark.parametrize("path", PROLOG_FILES, ids=lambda p: p.relative_to(PROLOG_DIR).as_posix())
def test_prolog_source_hygiene(path: Path):
    """``path`` and its plunit file load with autoloading off, with no warning, no undefined
    predicate and no call to another module's private predicate; its module is named after the
    file, its imports are listed, its exports documented (kb/prolog/tests/hygiene.pl)."""
    goal = f"hygiene:hygiene_main({_atom(str(path))})"
    proc = subprocess.run([_swipl(), "-q", "-g", goal, "-t", "halt(2)", str(PROLOG_DIR / "tests" / "hygiene.pl")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr + proc.stdout
