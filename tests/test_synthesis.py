"""Synthesis: a demonstration and a scene give a program a robot programmer would accept."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from nrp.formats.program import Program
from nrp.formats.program_text import from_text, to_text
from nrp.sim.geometry import pose_to_matrix
from nrp.sim.scene import load_scene
from nrp.synth.neem import read_demonstration
from nrp.synth.synthesis import synthesize

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"


@pytest.fixture(scope="module")
def scenes(kb):
    return {name: load_scene(kb, name) for name in ("lab", "supermarket")}


def skills(program: Program) -> list[tuple[str, str, object]]:
    return [(sub.name, skill.type, skill) for sub, skill in program.skills()]


def goal(skill) -> np.ndarray:
    return np.array(skill.params["goal"].value)


def feature_site(scene, thing: str, suffix: str) -> np.ndarray:
    return scene.data.site_xpos[scene.model.site(f"{thing}_{suffix}").id].copy()


def in_order(types: list[str], wanted: list[str]) -> bool:
    it = iter(types)
    return all(any(t == w for t in it) for w in wanted)


@pytest.mark.parametrize("scene_name", ["lab", "supermarket"])
def test_hang_program(kb, scenes, scene_name):
    scene = scenes[scene_name]
    result = synthesize(kb, read_demonstration(kb, DEMOS / "hang_healingsalve_00.json"), scene)
    program = result.program
    assert program is not None, result.report.text()
    types = [t for _, t, _ in skills(program)]
    assert in_order(types, ["open_gripper", "move_to_point", "move_linear", "grasp", "move_linear",
                            "move_to_point", "move_linear_relative_contact", "spiral_search_relative",
                            "insert", "release", "move_linear"])
    # the approach before the contact is in front of the bar's tip, pointing along the bar
    subs = {sub.name: sub for sub in program.subprograms}
    hang = [s for s in program.subprograms if s.task_type.endswith(("MakingContact", "InsertHoleOntoPeg"))][0]
    approach = next(s for s in hang.skills if s.name == "approach")
    bar = next(a for a in result.report.attempts if a.ok).assignment["ShelfMountingBar_2"]
    tip = feature_site(scene, bar, "tip")
    root = scene.data.xpos[scene.model.body(bar).id]
    axis = (tip - root) / np.linalg.norm(tip - root)
    T = pose_to_matrix(goal(approach))
    assert np.dot(T[:3, 2], -axis) > 0.99          # TCP approach axis along the bar, towards the wall
    hole_offset = T[:3, 3] - tip
    assert 0.0 < np.dot(hole_offset, axis) < 0.15   # in front of the tip, not past it
    assert subs  # subprograms are named after their tasks
    assert all(s.provenance.trace_states for s in program.subprograms)


@pytest.mark.parametrize("scene_name", ["lab", "supermarket"])
def test_unhang_program(kb, scenes, scene_name):
    scene = scenes[scene_name]
    result = synthesize(kb, read_demonstration(kb, DEMOS / "unhang_healingsalve_00.json"), scene)
    program = result.program
    assert program is not None, result.report.text()
    types = [t for _, t, _ in skills(program)]
    assert in_order(types, ["grasp", "move_to_point", "move_linear", "release"])
    tasks = [s.task_type.rsplit("#")[1] for s in program.subprograms]
    if scene_name == "supermarket":  # a product hangs there: take it off the bar
        assert "ExtractHoleFromPeg" in tasks
    else:  # nothing hangs in the lab: the product is picked from the basket instead
        assert "ExtractHoleFromPeg" not in tasks
    assert "PuttingInto" in tasks
    lower = next(s for s in program.subprograms if s.task_type.endswith("PuttingInto")).skills[-1]
    basket = scene.data.xpos[scene.model.body("ShoppingBasket_0").id]
    assert np.hypot(*(goal(lower)[:2] - basket[:2])) < 0.1  # released over the basket


@pytest.mark.parametrize("scene_name", ["lab", "supermarket"])
def test_place_program(kb, scenes, scene_name):
    scene = scenes[scene_name]
    result = synthesize(kb, read_demonstration(kb, DEMOS / "place_healingsalve_00.json"), scene)
    program = result.program
    assert program is not None, result.report.text()
    place = next(s for s in program.subprograms if s.task_type.endswith("Placing"))
    assert [s.type for s in place.skills][-4:] == ["move_to_point", "move_linear_relative_contact", "release",
                                                   "move_linear"]
    depart, release = place.skills[-1], place.skills[-2]
    assert depart.name == "depart" and "not demonstrated" in depart.provenance.note  # the last task backs off
    before = pose_to_matrix(goal(place.skills[-4]))
    assert goal(depart)[2] > goal(place.skills[-4])[2] - 0.05 + 0.07  # 8 cm back up along the approach axis
    assert release.type == "release" and np.dot(before[:3, 2], [0, 0, -1]) > 0.99
    attempt = next(a for a in result.report.attempts if a.ok)
    surface = attempt.assignment["ShelfBoard_0"]
    if scene_name == "lab":  # no shelf board: the knowledge base relaxes it to a placement surface
        assert surface == "Table_0"
        assert any("PlacementSurface" in r for r in attempt.relaxations)
    else:
        assert surface == "ShelfBoard_0"


def test_program_round_trips(kb, scenes, tmp_path):
    program = synthesize(kb, read_demonstration(kb, DEMOS / "hang_batterypack_00.json"), scenes["lab"]).program
    assert program is not None
    assert from_text(to_text(program)) == program
    program.save(tmp_path / "p.json")
    assert Program.load(tmp_path / "p.json") == program


def test_relaxation_of_a_product_type_missing_in_the_scene(kb, scenes):
    result = synthesize(kb, read_demonstration(kb, DEMOS / "hang_batterypack_00.json"), scenes["lab"])
    attempt = next(a for a in result.report.attempts if a.ok)
    assert attempt.assignment["BatteryPack_0"] == "HealingSalve_0"
    assert any("shop:BatteryPack relaxed to shop:HangingProduct" in r for r in attempt.relaxations)


def test_backtracking_finds_the_next_object_when_the_first_is_unreachable(kb):
    scene = load_scene(kb, "supermarket")
    m, d = scene.model, scene.data
    adr = m.jnt_qposadr[m.body_jntadr[m.body("HealingSalve_0").id]]
    d.qpos[adr:adr + 3] += (2.5, 0.0, 0.0)          # far out of reach
    mujoco.mj_forward(m, d)
    result = synthesize(kb, read_demonstration(kb, DEMOS / "hang_healingsalve_00.json"), scene)
    assert result.program is not None, result.report.text()
    rejected = [a for a in result.report.attempts if not a.ok]
    assert rejected and rejected[0].assignment["HealingSalve_0"] == "HealingSalve_0"
    assert "no IK solution" in rejected[0].reason
    ok = next(a for a in result.report.attempts if a.ok)
    assert ok.assignment["HealingSalve_0"] != "HealingSalve_0"  # another product of the scene


def test_too_wide_product_is_rejected_with_the_reason(kb, scenes):
    result = synthesize(kb, read_demonstration(kb, DEMOS / "place_batterypack_00.json"), scenes["supermarket"])
    reasons = [a.reason for a in result.report.attempts if not a.ok]
    assert any("100 mm wide; the gripper opens to 85 mm" in r for r in reasons)
    assert result.program is not None  # another product is found after backtracking


def test_inconsistent_demo_gives_no_program_and_says_why(kb, scenes):
    glitch = next((DEMOS / "special").glob("hang_glitch_*.json"))
    result = synthesize(kb, read_demonstration(kb, glitch), scenes["lab"])
    assert result.program is None
    assert "no consistent interpretation" in result.report.failure


def test_synth_command(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "synth", str(DEMOS / "place_hangingdummy_00.json"),
                           "--scene", "lab", "-o", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    program = Program.load(out / "program.json")
    assert from_text((out / "program.txt").read_text()) == program
    report = json.loads((out / "report.json").read_text())
    assert report["grounded_candidates"] == 1 and report["attempts"][-1]["ok"]
    assert "candidate" in (out / "report.txt").read_text()


@pytest.fixture(scope="module")
def hang_all(kb, scenes):
    """Every program of the first twelve candidates of a hanging demo in the lab (breadth first:
    they include making contact with the bar, then releasing or placing, and putting down)."""
    return synthesize(kb, read_demonstration(kb, DEMOS / "hang_healingsalve_00.json"), scenes["lab"],
                      all_programs=True, max_candidates=12)


def _touches_bar(sub) -> bool:
    return any("-> ShelfMountingBar_0" in fact for fact in sub.provenance.kb_facts)


def test_letting_go_at_a_bar_it_does_not_hang_on_is_rejected(hang_all):
    # "make contact with the bar, then release" is a candidate of a hanging demo; in the
    # robot's world the product would fall off the bar's tip, so that grounding is refused
    reasons = [a.reason for a in hang_all.report.attempts if not a.ok]
    assert any("it would fall: the product is at ShelfMountingBar_0 but does not hang on it" in r for r in reasons)
    assert hang_all.programs
    for program in hang_all.programs:
        subs = program.subprograms
        for before, after in zip(subs, subs[1:]):
            assert not (before.name == "making_contact" and _touches_bar(before) and after.name == "releasing")


def test_contact_moves_must_reach_what_they_touch(hang_all):
    # a touch or put-down whose contact move would end in the air is refused in grounding
    reasons = [a.reason for a in hang_all.report.attempts if not a.ok]
    assert any(r.endswith("ShelfMountingBar_0 to touch within 50 mm") for r in reasons)


def test_a_bar_is_never_relaxed_onto_another_kind_of_thing(hang_all):
    # the demonstrated bar stands for the lab's bar only: never the basket, the table or the salve
    for attempt in hang_all.report.attempts:
        assert attempt.assignment.get("ShelfMountingBar_2", "ShelfMountingBar_0") == "ShelfMountingBar_0"
