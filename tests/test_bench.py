"""Every benchmark script starts as README runs it (``.venv/bin/python bench/<x>.py``).

A script's own folder comes first on ``sys.path``, so a ``bench/sim.py`` would hide the ``sim``
package from every import of the benchmarks (``bench/kinematics.py`` failed so).
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "bench").glob("*.py"))


def test_no_benchmark_is_named_after_an_importable_module(tmp_path):
    names = [p.stem for p in SCRIPTS]
    code = ("import importlib.util, json, sys\n"
            "print(json.dumps([n for n in sys.argv[1:] if importlib.util.find_spec(n) is not None]))")
    proc = subprocess.run([sys.executable, "-c", code, *names], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == [], "bench scripts named after modules they would hide"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_benchmark_starts_and_parses_its_arguments(script):
    proc = subprocess.run([sys.executable, str(script.relative_to(ROOT)), "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: {script.name}"), proc.stdout


def test_readme_names_only_existing_benchmarks():
    readme = (ROOT / "README.md").read_text()
    named = set(re.findall(r"bench/([\w]+\.py)", readme))
    assert named and named <= {p.name for p in SCRIPTS}, named - {p.name for p in SCRIPTS}
