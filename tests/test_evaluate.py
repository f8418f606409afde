"""Synthesized programs in the physics: goal inference, nrp run, nrp eval (sim/evaluate.py)."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nrp.sim.scene import load_scene
from nrp.sim.skills.execute import run_program
from nrp.synth.evaluate import evaluate_demos, goal_for, parse_goal, plot, summarize, table, variant_of, write_csv
from nrp.synth.neem import read_demonstration
from nrp.synth.synthesis import synthesize

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"
CASES = {  # demo -> the goal the synthesized program must reach in the lab
    "hang_healingsalve_00.json": ("hangs_on", "HealingSalve_0", "ShelfMountingBar_0"),
    "unhang_healingsalve_00.json": ("in", "HealingSalve_0", "ShoppingBasket_0"),
    "place_healingsalve_00.json": ("on", "HealingSalve_0", "Table_0"),
}


@pytest.fixture(scope="module")
def lab(kb):
    return load_scene(kb, "lab")


@pytest.fixture(scope="module")
def programs(kb, lab):
    out = {}
    for demo in CASES:
        lab.reset()                      # grounding reads the current physics state
        result = synthesize(kb, read_demonstration(kb, DEMOS / demo), lab)
        assert result.program is not None, result.report.text()
        out[demo] = result.program
    return out


@pytest.mark.parametrize("demo", list(CASES))
def test_synthesized_program_succeeds_in_the_lab(lab, programs, demo):
    program = programs[demo]
    goal = goal_for(program, lab)
    relation, obj, target = CASES[demo]
    assert goal == {"relation": relation, "object": lab.iri(obj), "target": lab.iri(target)}
    report = run_program(program, lab, goal=goal, record=False)
    assert report.success, report.summary()
    assert report.task_success, report.summary()


def test_goal_parsing_and_variants(lab):
    assert parse_goal("hangs_on:HealingSalve_0:ShelfMountingBar_0", lab)["target"] == lab.iri("ShelfMountingBar_0")
    with pytest.raises(ValueError, match="RELATION:OBJECT:TARGET"):
        parse_goal("hangs_on:HealingSalve_0", lab)
    with pytest.raises(ValueError, match="not an individual"):
        parse_goal("on:Nothing_0:Table_0", lab)
    assert variant_of("hang_healingsalve_00.json") == "healingsalve"
    assert variant_of("unhang_batterypack_02.json") == "batterypack"


def test_nrp_run(programs, tmp_path):
    path = tmp_path / "place.json"
    programs["place_healingsalve_00.json"].save(path)
    png = tmp_path / "final.png"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "osmesa"))
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "run", str(path), "--scene", "lab", "--render", str(png)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "goal: HealingSalve_0 on Table_0" in proc.stdout
    assert "placing/put_down" in proc.stdout and "task_success=yes" in proc.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # an explicit goal that does not hold: exit status 1
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "run", str(path), "--scene", "lab",
                           "--goal", "in:HealingSalve_0:ShoppingBasket_0"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1 and "task_success=no" in proc.stdout, proc.stdout + proc.stderr
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "run", str(tmp_path / "missing.json"), "--scene", "lab"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "missing.json" in proc.stderr


def test_eval_on_three_demos(kb, lab, tmp_path):
    folder = tmp_path / "demos"
    folder.mkdir()
    for demo in CASES:
        shutil.copy(DEMOS / demo, folder / demo)
    (folder / "special").mkdir()          # only the top level counts
    shutil.copy(DEMOS / "place_batterypack_00.json", folder / "special" / "place_batterypack_00.json")
    rows = evaluate_demos(kb, folder, lab, perturb_seeds=0, max_candidates=2)
    assert [r.demo for r in rows] == sorted(CASES)
    for r in rows:
        assert r.variant == "healingsalve"
        assert r.candidates >= r.considered >= r.grounded >= 1
        assert r.executions >= r.grounded and 0 <= r.task_successes <= r.executions
    by = {r.scenario: r for r in rows}
    assert by["hang"].candidates > 2          # the uncapped count, not the cap
    assert by["hang"].task_successes >= 1 and by["place"].task_successes >= 1, [r.failures for r in rows]
    # in the lab the product starts in the basket: unhanging "into the basket" holds before the run
    assert by["unhang"].task_successes == 0
    assert any("goal holds before the run" in f for f in by["unhang"].failures), by["unhang"].failures
    [summary] = summarize(rows)
    assert summary["demos"] == 3 and 0 < summary["plan_success"] <= 1 and 0 < summary["task_success"] < 1
    assert "healingsalve" in table(rows)
    write_csv(rows, tmp_path / "eval.csv")
    plot(rows, tmp_path / "eval.png")
    with open(tmp_path / "eval.csv", newline="") as f:
        lines = list(csv.DictReader(f))
    assert [line["demo"] for line in lines] == sorted(CASES)
    assert all(0.0 <= float(line["task_success"]) <= 1.0 for line in lines)
    assert (tmp_path / "eval.png").read_bytes()[:4] == b"\x89PNG"
