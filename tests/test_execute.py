"""Source programs executed in the physics of the lab scene; goals and perturbations.

``tests/data/sim/lab_hang.json`` is a hand-written program for the ``lab`` scene: take the
healing salve out of the basket (top-down grasp at ``Scene.grasp_tcp_pose``), approach above
the bar's tip holding it upright (orientation of ``Scene.prehang_tcp_pose``), find the bar by
touch (set the product down on it: its height; push the product's side against it: its
horizontal position), thread the tab onto the bar with a compliant insert, lower it onto the
bar, release and retract along the bar.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nrp.formats.program import Program, Skill
from nrp.formats.trajectories import load_trajectories, save_trajectories
from nrp.sim.scene import load_scene
from nrp.sim.skills.execute import ExecutionReport, run_program
from nrp.sim.skills.goals import GoalCheck, check_goal, product_hangs_on_bar, product_in_basket, product_on
from nrp.sim.skills.perturb import perturb, unperturb

PROGRAM = Path(__file__).resolve().parent / "data" / "sim" / "lab_hang.json"


@pytest.fixture(scope="module")
def lab(kb):
    scene = load_scene(kb, "lab")
    scene.salve = scene.iri("HealingSalve_0")
    scene.bar = scene.iri("ShelfMountingBar_0")
    scene.basket = scene.iri("ShoppingBasket_0")
    scene.goal = {"relation": "hangs_on", "object": scene.salve, "target": scene.bar}
    yield scene
    unperturb(scene)
    scene.unload(kb)


@pytest.fixture(scope="module")
def program() -> Program:
    return Program.load(PROGRAM)


def test_goals_in_the_initial_state(lab):
    lab.reset()
    hangs = product_hangs_on_bar(lab, lab.salve, lab.bar)
    assert isinstance(hangs, GoalCheck) and not hangs and "the tab is not across the bar" in hangs.reason
    assert product_in_basket(lab, lab.salve, lab.basket)
    assert product_on(lab, lab.salve, lab.basket)
    assert not product_on(lab, lab.salve, lab.iri("Table_0"))
    both = check_goal(lab, [{"relation": "in", "object": lab.salve, "target": lab.basket},
                            {"relation": "hangs_on", "object": lab.salve, "target": lab.bar}])
    assert not both and "hangs_on" in both.reason
    with pytest.raises(ValueError, match="unknown goal relation"):
        check_goal(lab, {"relation": "under", "object": lab.salve, "target": lab.bar})
    assert lab.data.time == 0.0                      # the checks leave the physics alone


def test_hand_written_hanging_program_hangs_the_salve(lab, program, tmp_path):
    report = run_program(program, lab, goal=lab.goal)
    assert isinstance(report, ExecutionReport)
    assert report.success, report.summary()
    assert report.task_success, report.goal.reason
    assert len(report.skill_results) == sum(len(sub.skills) for sub in program.subprograms)
    assert product_hangs_on_bar(lab, lab.salve, lab.bar)
    assert not product_in_basket(lab, lab.salve, lab.basket)
    assert report.sim_time == pytest.approx(sum(r.duration for r in report.skill_results) + 0.5, abs=0.05)
    # the skills that find the bar stopped at their force thresholds
    by_name = dict(zip(report.paths, report.skill_results))
    for path, threshold in (("hang/touch_top", 3.0), ("hang/touch_side", 3.0)):
        assert abs(by_name[path].info["force"] - threshold) < 2.0, path
    saved = save_trajectories(tmp_path / "lab.npz", report, meta={"program": program.name})
    back = load_trajectories(saved)
    assert back.skill_names == [r.name for r in report.skill_results] and bool(back.success.all())
    assert back.meta["program"] == "lab_hang"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hanging_program_copes_with_a_perturbed_world(lab, program, seed):
    report = run_program(program, lab, perturb_seed=seed, goal=lab.goal)
    shifts = report.perturbation.offsets
    assert 0.0 < np.linalg.norm(shifts["ShelfMountingBar_0"]) <= 0.01
    assert 0.0 < np.linalg.norm(shifts["HealingSalve_0"]) <= 0.01
    assert report.success and report.task_success, report.summary()


def test_perturbations_are_deterministic_and_undone(lab):
    unperturb(lab)
    nominal = lab.model.body("ShelfMountingBar_0").pos.copy()
    lab.reset()
    a = perturb(lab, 7)
    salve_a = lab.data.body("HealingSalve_0").xpos.copy()
    lab.reset()
    b = perturb(lab, 7)                               # not accumulated: nominal + the same offsets
    assert all(np.array_equal(a.offsets[k], b.offsets[k]) for k in a.offsets)
    assert np.allclose(lab.data.body("HealingSalve_0").xpos, salve_a)
    assert np.allclose(lab.model.body("ShelfMountingBar_0").pos, nominal + a.offsets["ShelfMountingBar_0"])
    bar_axis = np.array([0.0, -1.0, 0.0])
    assert abs(a.offsets["ShelfMountingBar_0"] @ bar_axis) < 1e-12      # across the bar, not along it
    assert a.offsets["HealingSalve_0"][2] == 0.0                      # in the table plane
    c = perturb(lab, 8)
    assert not np.allclose(c.offsets["ShelfMountingBar_0"], a.offsets["ShelfMountingBar_0"])
    unperturb(lab)
    lab.reset()
    assert np.allclose(lab.model.body("ShelfMountingBar_0").pos, nominal)


def test_execution_stops_at_the_first_failing_skill(lab, program):
    take_out = program.subprograms[0]
    broken = replace(program, subprograms=[
        replace(take_out, skills=[take_out.skills[0],
                                  Skill("move_to_point", "nowhere", {"goal": (2.0, 0.0, 1.0, 1, 0, 0, 0)}),
                                  *take_out.skills[1:]]), *program.subprograms[1:]])
    report = run_program(broken, lab, goal=lab.goal, record=False)
    assert not report.success and report.failed == "take_out/nowhere"
    assert [r.success for r in report.skill_results] == [True, False]
    assert "unreachable" in report.skill_results[-1].reason
    assert report.task_success is False and report.skill_results[0].trajectory.shape == (0, 22)


def test_a_product_still_in_the_gripper_does_not_hang(lab, program):
    without_release = replace(program, subprograms=program.subprograms[:2])
    report = run_program(without_release, lab, goal=lab.goal, record=False)
    assert report.success and not report.task_success
    assert "touches the robot" in report.goal.reason


def test_a_program_for_another_scene_is_refused(lab, program):
    with pytest.raises(ValueError, match="for scene 'supermarket'"):
        run_program(replace(program, scene="supermarket"), lab)


def test_a_hanging_product_moves_with_its_bar(kb):
    scene = load_scene(kb, "supermarket")
    try:
        salve, bar = scene.iri("HealingSalve_1"), scene.iri("ShelfMountingBar_0")
        assert product_hangs_on_bar(scene, salve, bar)                 # as the scene builder hangs it
        shifts = perturb(scene, 3).offsets
        assert np.array_equal(shifts["HealingSalve_1"], shifts["ShelfMountingBar_0"])
        assert product_hangs_on_bar(scene, salve, bar)
        assert len({tuple(v) for k, v in shifts.items() if k.startswith("ShelfMountingBar")}) == 5
    finally:
        unperturb(scene)
        scene.unload(kb)
