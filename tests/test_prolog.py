"""Run the plunit tests that live beside the Prolog code (kb/prolog/*.plt) in a real swipl."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from nrp.kb.bridge import PROLOG_DIR


def test_plunit_suites_pass():
    swipl = shutil.which("swipl")
    if swipl is None:
        pytest.fail("swipl is not installed: run scripts/install.sh")
    goal = "load_test_files([]), (run_tests -> halt(0) ; halt(1))"
    files = [str(PROLOG_DIR / name) for name in ("nrp.pl", "safe_query.pl")]
    proc = subprocess.run([swipl, "-g", goal, "-t", "halt(2)", *files],
                          capture_output=True, text=True, timeout=300)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    assert output.count(".") >= 20, output  # one dot per passed test
