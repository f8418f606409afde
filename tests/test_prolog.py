"""The Prolog side: the plunit tests that live beside the code (kb/prolog/*.plt), run in a
real swipl, and the source hygiene of every Prolog file (kb/prolog/tests/hygiene.pl)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from nrp.kb.bridge import PROLOG_DIR

# Every Prolog file of the knowledge base and of its test support, each checked on its own.
PROLOG_FILES = sorted(PROLOG_DIR.glob("*.pl")) + sorted((PROLOG_DIR / "tests").glob("*.pl"))

# The plunit units of kb/prolog/*.plt and how many tests each has at least.
PLUNIT_UNITS = {"query": 23, "graphs": 4, "tf_pose": 12, "tf_replace": 9, "neem_load_json": 3,
                "neem_demo": 10, "tasks": 4, "abstraction": 20, "grounding": 20, "safe_query": 15,
                "metatasks": 16}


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
    ran = dict(re.findall(r"PL-Unit: (\w+) ([.\-!+*]*)", output))
    assert set(ran) == set(PLUNIT_UNITS), output
    for unit, least in PLUNIT_UNITS.items():
        assert len(ran[unit]) >= least, f"{unit}: {ran[unit]!r}\n{output}"  # a mark per test
    passed = re.search(r"All (\d+) tests passed", output)
    assert passed and int(passed.group(1)) >= sum(PLUNIT_UNITS.values()) - 1, output  # fixmes


@pytest.mark.parametrize("path", PROLOG_FILES, ids=lambda p: p.relative_to(PROLOG_DIR).as_posix())
def test_prolog_source_hygiene(path: Path):
    """``path`` and its plunit file load with autoloading off, with no warning, no undefined
    predicate and no call to another module's private predicate; its module is named after the
    file, its imports are listed, its exports documented (kb/prolog/tests/hygiene.pl)."""
    goal = f"hygiene:hygiene_main({_atom(str(path))})"
    proc = subprocess.run([_swipl(), "-q", "-g", goal, "-t", "halt(2)", str(PROLOG_DIR / "tests" / "hygiene.pl")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr + proc.stdout
