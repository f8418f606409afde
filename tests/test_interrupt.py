"""Ctrl-C in the long runs (``nrp shadow collect``, ``nrp eval``): what was finished is kept, one
line says so and how to resume (exit 130), and the resumed run ends as an uninterrupted one.

The commands run as a user runs them, in their own process group (a terminal sends Ctrl-C to
the whole group, worker processes included); the interrupt is sent once some work is saved.
"""
from __future__ import annotations

import csv
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NRP = [sys.executable, "-m", "nrp.api.cli"]
ENV = {**os.environ, "MUJOCO_GL": "osmesa"}
GIVE_UP = 600          # seconds to wait for the first saved work before failing (not a timing check)


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*NRP, *args], capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=900)


def interrupt_once(args: list[str], saved) -> subprocess.CompletedProcess:
    """Start ``nrp args``, wait until ``saved()`` is true, send SIGINT to its process group."""
    proc = subprocess.Popen([*NRP, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env=ENV, start_new_session=True)
    deadline = time.monotonic() + GIVE_UP
    while proc.poll() is None and not saved() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the command ended before it could be interrupted"
    assert saved(), "nothing was saved to interrupt after"
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_an_interrupted_collection_keeps_its_executions_and_resumes(tmp_path):
    out = tmp_path / "spiral.npz"
    partial = tmp_path / "spiral.npz.partial"
    # enough executions that some are still to run when the interrupt lands (a peg-cell execution
    # takes a fraction of a second: with 5, all had finished within one poll of ``finished``)
    n = 12
    args = ["shadow", "collect", "-n", str(n), "--workers", "2", "--seed", "4", "-o", str(out)]

    def finished() -> list[Path]:
        return [p for p in partial.glob("*.npz") if p.stem.isdigit()]

    proc = interrupt_once(args, lambda: len(finished()) >= 2)
    assert proc.returncode == 130, proc.stderr
    kept = len(finished())
    assert 2 <= kept < n
    assert proc.stderr.splitlines() == [f"nrp: interrupted: kept {kept} of {n} executions in {partial}; "
                                        f"resume with: nrp {shlex.join(args)}"]
    assert "Traceback" not in proc.stdout and not out.exists()

    resumed = run(*args)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming: {kept} of {n} executions done in {partial}" in resumed.stdout
    assert out.exists() and not partial.exists()

    reference = tmp_path / "reference.npz"
    assert run(*args[:-1], str(reference)).returncode == 0
    with np.load(out) as a, np.load(reference) as b:
        assert a.files == b.files
        for key in a.files:
            assert np.array_equal(a[key], b[key]), key


def test_a_partial_collection_of_other_settings_is_not_mixed_in(tmp_path, capsys):
    from nrp.api.cli import main
    from nrp.shadow.collect import Checkpoint, peg_search_program

    out = tmp_path / "spiral.npz"
    Checkpoint(tmp_path / "spiral.npz.partial", {"n": 3, "seed": 1}, peg_search_program()).load()
    assert main(["shadow", "collect", "-n", "2", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"nrp: {tmp_path / 'spiral.npz.partial'}: holds executions of a run with other settings")
    assert len(err.splitlines()) == 1


def rows_without_times(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: v for k, v in row.items() if k not in ("synth_time", "exec_time")} for row in csv.DictReader(f)]


def test_an_interrupted_evaluation_keeps_its_rows_and_resumes(tmp_path):
    demos = tmp_path / "demos"
    demos.mkdir()
    for name in ("place_batterypack_00.json", "place_healingsalve_00.json"):
        shutil.copy(ROOT / "examples" / "demos" / name, demos / name)
    out = tmp_path / "eval"
    partial = out / "eval.partial.json"
    args = ["eval", str(demos), "--scene", "lab", "--max-candidates", "1", "-o", str(out)]

    proc = interrupt_once(args, partial.exists)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.splitlines() == [f"nrp: interrupted: kept the results of 1 of 2 demos in {partial}; "
                                        f"resume with: nrp {shlex.join(args)}"]
    assert proc.stdout.startswith("place_batterypack_00.json") and "Traceback" not in proc.stdout
    assert not (out / "eval.csv").exists()

    resumed = run(*args)
    assert resumed.returncode == 0, resumed.stderr
    assert resumed.stdout.startswith(f"resuming: 1 of 2 demos done in {partial}")
    assert "place_batterypack_00.json" not in resumed.stdout.split("\n\n")[0].splitlines()[1]   # not evaluated again
    assert not partial.exists()

    reference = tmp_path / "reference"
    assert run(*args[:-1], str(reference)).returncode == 0
    assert rows_without_times(out / "eval.csv") == rows_without_times(reference / "eval.csv")
    assert len(rows_without_times(out / "eval.csv")) == 2
