"""Real recordings (issue 17): recordings whose state changes do not line up to the frame
interpret by merging consecutive actions, synthesize to programs verified in the physics,
and the evaluation does not count goals that hold before the run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from nrp.formats.trace_reader import read_trace
from nrp.sim.demo.realistic import profile_for, record_realistic
from nrp.sim.scene import load_scene
from nrp.sim.skills.execute import run_program
from nrp.synth import neem
from nrp.synth.abstraction import abstract
from nrp.synth.evaluate import evaluate_demo
from nrp.synth.goal import goal_for
from nrp.synth.neem import read_demonstration
from nrp.synth.synthesis import synthesize

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"


def _lagged_unhang(tmp_path: Path, support_end: float, contact_end: float) -> Path:
    """The bundled unhang demo with the VR convention for support: the salve is still
    supported by the bar after the grasp begins (support end), and it keeps touching the bar
    while it slides over the tip (contact end)."""
    data = json.loads((DEMOS / "unhang_healingsalve_00.json").read_text())
    data["id"] = f"unhang_lagged_{int(support_end * 1000)}_{int(contact_end * 1000)}"
    support = next(s for s in data["states"] if s["type"] == "support" and s["supporter"] == "ShelfMountingBar_0")
    contact = next(s for s in data["states"] if s["type"] == "contact" and "ShelfMountingBar_0" in s["objects"])
    support["end"], contact["end"] = support_end, contact_end
    path = tmp_path / f"{data['id']}.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("support_end,contact_end", [(2.7, 2.83), (2.7, 3.1)])
def test_support_that_ends_before_the_contact_is_one_merged_extraction(kb, tmp_path, support_end, contact_end):
    path = _lagged_unhang(tmp_path, support_end, contact_end)
    trace_id = neem.ingest(kb, path).split("/", 1)[1]
    result = abstract(kb, trace_id, max_candidates=3)
    assert result.candidates, result.explain()
    first = result.candidates[0]
    extract = next(t for t in first if t.type == "nrp:ExtractHoleFromPeg")
    assert extract.merged and len(extract.actions) == 2
    assert extract.end == pytest.approx(contact_end, abs=0.11)       # the run ends where the contact does
    step = extract.proof[0]
    assert step.kind == "merged" and set(step.trace_states) == set(extract.actions)
    assert "fits no task alone" in str(step) and "merged" in result.explain()
    neem.unload(kb, trace_id)


def test_a_slip_to_the_floor_is_not_merged_into_a_placing(kb):
    path = DEMOS / "special" / "hang_glitch_healingsalve_00.json"
    trace_id = neem.ingest(kb, path).split("/", 1)[1]
    result = abstract(kb, trace_id)
    assert result.candidates == []
    assert "no consistent interpretation" in result.explain()
    neem.unload(kb, trace_id)


def test_realistic_profiles_vary_with_the_seed():
    profiles = [profile_for(seed) for seed in range(40)]
    for field in ("scenario", "hand", "lag", "flicker", "regrasp", "repeat", "support_while_grasped"):
        assert len({getattr(p, field) for p in profiles}) > 1, field
    assert profile_for(3) == profile_for(3)
    assert profile_for(3, "hang").scenario == "hang"


@pytest.fixture(scope="module")
def supermarket(kb):
    return load_scene(kb, "supermarket")


@pytest.fixture(scope="module")
def lab(kb):
    return load_scene(kb, "lab")


def test_realistic_hang_synthesizes_a_program_verified_in_the_physics(kb, supermarket, tmp_path):
    profile = profile_for(7, "hang")
    assert (profile.hand, profile.regrasp, profile.support_while_grasped) == ("left", True, True)
    assert profile.lag and profile.flicker
    trace = record_realistic(7, "hang")
    assert profile.describe() in trace["description"]
    path = tmp_path / "realistic.json"
    path.write_text(json.dumps(trace))
    read_trace(path)                                     # a valid nrp-trace/1 file
    demo = read_demonstration(kb, path)
    result = synthesize(kb, demo, supermarket, verify=True)
    assert result.program is not None, result.report.text()
    assert "physics" in result.report.timings
    runs, reused = result.report.physics_runs
    assert runs >= len(result.program.subprograms)           # every task ran in the physics
    assert f"{runs} task runs" in result.report.text()
    ok = [a for a in result.report.attempts if a.ok]
    assert ok and ok[-1].reason.startswith("verified in the physics")
    goal = goal_for(result.program, supermarket)
    assert goal is not None and goal["relation"] == "hangs_on"
    report = run_program(result.program, supermarket, goal=goal, record=False)
    assert report.task_success, report.summary()


def test_a_several_task_recording_synthesizes_a_verified_program_in_the_supermarket(kb, supermarket, tmp_path):
    """Realistic seed 38: the product is put back into the basket, picked again and hung, and
    nothing is demonstrated between letting it go and grasping it again. Let go, the product
    still falls and slides into the basket; the second grasp must be grounded where it comes
    to rest, not where it was let go (that grasp closed on nothing, and the search then tried
    every alternative of every earlier task with every bar: over 30 min). So the first
    candidate with its first object assignment verifies, each task run once in the physics."""
    profile = profile_for(38)
    assert profile.scenario == "hang" and profile.repeat
    path = tmp_path / "several.json"
    path.write_text(json.dumps(record_realistic(38)))
    demo = read_demonstration(kb, path)
    result = synthesize(kb, demo, supermarket, verify=True, max_candidates=1)
    assert result.program is not None, result.report.text()
    [attempt] = result.report.attempts
    assert attempt.ok and attempt.reason.startswith("verified in the physics"), result.report.text()
    tasks = [t.rsplit(":", 1)[-1] for t in attempt.tasks]
    assert tasks.count("Grasping") == 2 and tasks.index("PuttingInto") < tasks.index("Grasping", 1) \
        < tasks.index("InsertHoleOntoPeg")
    assert tasks[tasks.index("PuttingInto") + 1:tasks.index("Grasping", 1)] == ["Releasing"]
    runs, reused = result.report.physics_runs
    assert (runs, reused, result.report.pruned) == (len(tasks), 0, 0)     # no alternative failed
    goal = goal_for(result.program, supermarket)
    assert goal is not None and goal["relation"] == "hangs_on"
    report = run_program(result.program, supermarket, goal=goal, record=False)
    assert report.task_success, report.summary()


def test_a_task_that_fails_from_every_state_is_given_up_for_every_candidate(kb, lab, tmp_path):
    """Realistic seed 25 (place, several tasks) in the lab: the candidates that read the second
    put-down as a Releasing let the product go 4 cm above the table whatever spot the first
    Placing chose. That Releasing is given up after failing from 3 states (not after every spot
    of every Placing, candidate after candidate: over 300 s), each such candidate rejected with
    that reason, and the candidate with two Placings verifies."""
    profile = profile_for(25)
    assert profile.scenario == "place" and profile.repeat
    path = tmp_path / "several.json"
    path.write_text(json.dumps(record_realistic(25)))
    result = synthesize(kb, read_demonstration(kb, path), lab, verify=True)
    text = result.report.text()
    assert result.program is not None, text
    given_up = [a for a in result.report.attempts if "given up after failing from 3 states" in a.reason]
    assert given_up and all(not a.ok and "soma:Releasing" in a.tasks for a in given_up), text
    assert "it would be let go" in given_up[0].reason
    assert result.report.pruned >= len(given_up)
    tasks = [sp.task_type.rsplit("#", 1)[-1] for sp in result.program.subprograms]
    assert tasks.count("Placing") == 2 and "Releasing" not in tasks, tasks
    goal = goal_for(result.program, lab)
    report = run_program(result.program, lab, goal=goal, record=False)
    assert report.task_success, report.summary()


def test_evaluation_does_not_count_a_goal_that_holds_before_the_run(kb, lab):
    # in the lab the product starts in the basket: "in the basket" holds at reset
    row = evaluate_demo(kb, DEMOS / "unhang_healingsalve_00.json", lab, max_candidates=1)
    assert row.executions >= 1 and row.task_successes == 0
    assert any("goal holds before the run" in f for f in row.failures), row.failures


def _nrp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nrp.api.cli", *args], capture_output=True, text=True, timeout=600)


def test_cli_options_are_checked(tmp_path):
    out = _nrp("record", "-o", str(tmp_path / "d.json"))
    assert out.returncode == 2 and "--scenario" in out.stderr
    out = _nrp("record", "--realistic", "3", "--glitch", "-o", str(tmp_path / "d.json"))
    assert out.returncode == 2 and "--realistic" in out.stderr
    out = _nrp("abstract", str(DEMOS / "hang_healingsalve_00.json"), "--tolerance", "lagg=0.2")
    assert out.returncode == 2 and "NAME=SECONDS" in out.stderr
    out = _nrp("abstract", str(DEMOS / "hang_healingsalve_00.json"), "--tolerance", "lag=-1")
    assert out.returncode == 2 and "not negative" in out.stderr
    out = _nrp("abstract", str(DEMOS / "hang_healingsalve_00.json"), "--tolerance", "lag=0.2", "--max", "1")
    assert out.returncode == 0 and "candidate 1" in out.stdout, out.stderr
