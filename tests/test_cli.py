"""The `nrp` command line, run as a user runs it (a subprocess of the installed entry point)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

NRP = [sys.executable, "-m", "api.cli"]
ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*NRP, *args], capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env={**os.environ, **(env or {})})


def test_query_table():
    proc = run("query", "subclass_of(shop:'ShelfMountingBar', C)")
    assert proc.returncode == 0, proc.stderr
    assert "nrp:Hook" in proc.stdout and "8 answers" in proc.stdout
    assert "WARNING" not in proc.stderr


def test_query_json_and_failure_exit_code():
    proc = run("query", "--json", "subclass_of(X, nrp:'Hook')")
    assert json.loads(proc.stdout) == {"answers": [{"X": "http://w3id.org/nrp/robot#Hook"},
                                                   {"X": "http://w3id.org/nrp/shop#ShelfMountingBar"}],
                                       "truncated": False}
    assert run("query", "subclass_of(shop:'Table', nrp:'Hook')").returncode == 1


def test_query_error_is_one_clear_line():
    proc = run("query", "instance_of(X, foo:'Bar')")
    assert proc.returncode == 1
    assert proc.stderr.strip() == "error: rdf_prefix `foo' does not exist"


def test_import_soma_rejects_a_folder_without_the_files(tmp_path):
    proc = run("kb", "import-soma", str(tmp_path), env={"XDG_CONFIG_HOME": str(tmp_path)})
    assert proc.returncode == 2
    assert "missing SOMA.owl, DUL.owl" in proc.stderr


def test_query_with_every_argument_open():
    proc = run("query", "--json", "--max", "5", "subclass_of(X, Y)")
    assert proc.returncode == 0, proc.stderr
    answers = json.loads(proc.stdout)
    assert len(answers["answers"]) == 5 and answers["truncated"] is True
    assert all(set(a) == {"X", "Y"} and a["X"].startswith("http") for a in answers["answers"])
    proc = run("query", "aggregate_all(count, is_class(_), N)")
    assert proc.returncode == 0 and "1 answer" in proc.stdout, proc.stderr


def test_import_soma_loads_the_real_soma_and_dul(tmp_path):
    from conftest import SOMA_DIR, require_shared

    require_shared(SOMA_DIR / "SOMA.owl")
    env = {"XDG_CONFIG_HOME": str(tmp_path), "NRP_SOMA_DIR": ""}   # not the user's settings
    proc = run("kb", "import-soma", str(SOMA_DIR), env=env)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "SOMA and" in proc.stdout and "classes; nrp now uses them" in proc.stdout
    assert json.loads((tmp_path / "nrp" / "config.json").read_text())["soma_dir"] == str(SOMA_DIR.resolve())
    proc = run("query", "subclass_of(soma:'PreferenceOrder', C)", env=env)     # a class only the real SOMA has
    assert proc.returncode == 0, proc.stderr
    proc = run("query", "--max", "3", "subclass_of(X, Y)", env=env)
    assert proc.returncode == 0 and "3 answers" in proc.stdout, proc.stderr


def test_console_answers_a_goal_on_stdin():
    proc = subprocess.run(["swipl", "-q", str(ROOT / "kb/prolog/console.pl")], input="subclass_of(shop:'ShelfMountingBar', nrp:'Peg').\n",
                          capture_output=True, text=True, timeout=60)
    assert "nrp knowledge base" in proc.stdout
    assert "true." in proc.stdout


def test_optimize_trajectories_runs_spi_dp_over_the_planned_motions(tmp_path):
    out = tmp_path / "synth"
    assert run("synth", "examples/demos/place_healingsalve_00.json", "--scene", "lab", "-o", str(out)).returncode == 0
    optimised = tmp_path / "opt.json"
    proc = run("optimize", str(out / "program.json"), "--trajectories", "--scene", "lab", "--dp-iterations", "1",
               "-o", str(optimised), env={"MUJOCO_GL": "osmesa"})
    assert proc.returncode == 0, proc.stderr
    assert "SPI-DP over" in proc.stdout and "NOT planned" not in proc.stdout
    from synth.program import Program
    before, after = Program.load(out / "program.json"), Program.load(optimised)
    moves = [(sub.name, skill) for sub, skill in after.skills() if skill.type == "move_to_point"]
    assert moves and all("path" in skill.params for _, skill in moves)
    old = {f"{s.name}/{k.name}": k for s, k in before.skills()}
    for sub, skill in moves:
        shift = np.subtract(skill.params["goal"].value[:3], old[f"{sub}/{skill.name}"].params["goal"].value[:3])
        assert np.abs(shift).max() <= 0.03 + 1e-9          # inside the +-3 cm box SPI-DP optimises in
    assert run("optimize", str(out / "program.json"), "--trajectories", "-o", str(optimised)).returncode == 2


def test_optimize_names_a_missing_program(tmp_path):
    proc = run("optimize", "no/such/program.json", "-o", str(tmp_path / "o.json"))
    assert proc.returncode == 2 and "no/such/program.json" in proc.stderr
