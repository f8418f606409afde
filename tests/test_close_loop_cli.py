"""The README's closed-loop walkthrough, as a new user pastes it: ``nrp synth`` -> ``nrp shadow
collect --scene`` -> ``nrp shadow train`` -> ``nrp shadow eval`` -> ``nrp optimize`` -> ``nrp run``,
each step's input made by the step before; each a process of its own, as a user runs them.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from nrp.formats.program import Program

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "examples" / "demos" / "hang_healingsalve_00.json"
SEARCH = "insert_hole_onto_peg/search"


class _Said:
    def __init__(self):
        self.out = self.err = ""


def main(argv: list[str], said: _Said | None = None) -> int:
    """``nrp ARGV`` in a process of its own (its output kept in ``said``)."""
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", *argv], capture_output=True, text=True, cwd=ROOT,
                          timeout=1800)
    if said is not None:
        said.out, said.err = proc.stdout, proc.stderr
    return proc.returncode


def test_the_walkthrough_chains(tmp_path):
    """README: synth -> collect -> train -> eval -> optimize -> run, each input made by the step before."""
    out = tmp_path / "out"
    said = _Said()
    assert main(["synth", str(DEMO), "--scene", "lab", "-o", str(out)]) == 0
    program = out / "program.json"
    assert main(["shadow", "collect", str(program), "--scene", "lab", "-n", "4", "--held-out", "2",
                 "--vary", SEARCH + ".extents_x", SEARCH + ".vel", "--perturb", "bar_tip=0.005,product=0.002",
                 "-o", str(out / "runs.npz")], said) == 0
    assert "4 executions of" in said.out and (out / "runs.held_out.npz").is_file()
    assert main(["shadow", "train", str(out / "runs.npz"), "-o", str(out / "models"), "--epochs", "2",
                 "--hidden", "8", "--layers", "1"], said) == 0
    assert "_program.adapter.pt" in said.out
    assert main(["shadow", "eval", str(out / "models"), str(out / "runs.held_out.npz"), "--json"], said) == 0
    report = json.loads(said.out)
    assert report[f"{Program.load(program).name}._program.adapter.pt"]["executions"] == 2
    code = main(["optimize", str(program), "--models", str(out / "models"), "--iterations", "3", "--starts", "2",
                 "--verify", "2", "-o", str(out / "optimized.json")], said)
    assert "executed in the scene on the same 2 seeded worlds" in said.out
    if code == 0:
        assert (out / "optimized.json").is_file()
        assert main(["run", str(out / "optimized.json"), "--scene", "lab"]) in (0, 1)
    else:
        assert code == 1 and "refused" in said.err and not (out / "optimized.json").exists()
    assert main(["optimize", str(program), "--models", str(tmp_path / "none"), "-o", str(out / "x.json")], said) == 2
    assert "not a folder of shadow-skill checkpoints" in said.err
