"""The closed loop on a program that synthesis wrote: executions in its scene, its shadow, SPI,
verification by re-execution (``shadow.scene_runs``, ``shadow.close_loop``, ``nrp shadow collect
PROGRAM --scene``, ``nrp optimize`` of a scene's program).

Everything runs in the lab's MuJoCo physics on the program synthesized from
``examples/demos/hang_healingsalve_00.json``, with few executions and tiny networks: what is
checked is that the parts meet (data made by one step is what the next reads), that resumed
runs are exactly whole runs, and that verification measures and refuses.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nrp.formats.errors import InputError
from nrp.formats.trajectories import load_trajectories
from nrp.shadow.close_loop import (judge, measured_objective, optimize_in_scene, refine, shadow_for, train_models,
                                   trust_box, verify)
from nrp.shadow.scene_runs import (SceneRunner, collect_in_scene, default_vary, load_scene_executions,
                                   save_scene_executions, vary_paths)
from nrp.shadow.skills import ShadowSkill
from nrp.shadow.train import TrainConfig
from nrp.sim.scene import load_scene
from nrp.sim.skills.execute import run_prefix, run_program
from nrp.sim.skills.perturb import Variation
from nrp.synth.evaluate import goal_for

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "examples" / "demos" / "hang_healingsalve_00.json"
SEARCH = "insert_hole_onto_peg/search"
TINY = TrainConfig(hidden=8, layers=1, stride=5, epochs=3)


@pytest.fixture(scope="module")
def lab(module_kb):
    """The knowledge base, the lab scene and the program synthesized for it (``nrp synth``'s pipeline)."""
    from nrp.api.pipeline import make_program
    from nrp.synth.neem import read_demonstration

    scene = load_scene(module_kb, "lab")
    outcome = make_program(module_kb, read_demonstration(module_kb, DEMO), scene)
    assert outcome.program is not None, outcome.reason
    yield module_kb, scene, outcome.program


def test_a_resumed_run_is_the_whole_run_to_the_bit(lab):
    kb, scene, program = lab
    goal = goal_for(program, scene)
    variation = Variation(bar_tip=0.01, product=0.005, bar_shift=(0.0, 0.0, -0.003)).kwargs()
    whole = run_program(program, scene, perturb_seed=5, goal=goal, perturbation=variation)
    keys = [f"{sub.name}/{skill.name}" for sub, skill in program.skills()]
    prefix = run_prefix(program, scene, keys.index(SEARCH), perturb_seed=5, perturbation=variation)
    run_program(program, scene, perturb_seed=9, goal=goal)            # the scene is elsewhere in between
    resumed = run_program(program, scene, goal=goal, resume=prefix)
    assert (resumed.success, resumed.task_success, resumed.paths) == (whole.success, whole.task_success, whole.paths)
    for a, b in zip(whole.skill_results, resumed.skill_results, strict=True):
        assert np.array_equal(a.trajectory, b.trajectory) and a.reason == b.reason
    assert resumed.perturbation.offsets.keys() == whole.perturbation.offsets.keys()
    other = program.with_values({"grasping/grasp.force": 60.0})
    with pytest.raises(ValueError, match="does not begin with the"):
        run_program(other, scene, goal=goal, resume=prefix)


def test_variations_are_declared_data():
    v = Variation.parse("bar_tip=0.008,bar_shift=0:0:-0.008")
    assert v.to_json() == {"bar_tip": 0.008, "product": 0.01, "bar_shift": [0.0, 0.0, -0.008]}
    assert Variation.from_json(v.to_json()) == v
    with pytest.raises(InputError, match="perturb.wobble: unknown key"):
        Variation.parse("wobble=1")
    with pytest.raises(InputError, match="bar_tip: 0.5 m: a radius between 0 and 0.1 m"):
        Variation.parse("bar_tip=0.5")
    with pytest.raises(InputError, match="expected KEY=VALUE"):
        Variation.parse("bar_tip")


def test_vary_names_parameters_skills_and_subprograms(lab):
    _, _, program = lab
    search = vary_paths(program, [SEARCH])
    assert search[0] == SEARCH + ".min_force" and len(search) == 9
    assert SEARCH + ".extents_x" in default_vary(program)
    assert not any(p.startswith("grasping/") for p in default_vary(program, ["grasping"]))
    with pytest.raises(InputError, match="no such parameter, skill or subprogram"):
        vary_paths(program, ["insert_hole_onto_peg/wiggle"])


def test_collect_train_optimise_and_verify_in_the_scene(lab, tmp_path):
    kb, scene, program = lab
    variation = Variation(bar_tip=0.006, product=0.003)
    vary = [SEARCH + ".extents_x", SEARCH + ".extents_y", SEARCH + ".vel"]
    with SceneRunner("lab", loaded=scene) as runner:
        runs = collect_in_scene(runner, program, 5, vary=vary, variation=variation, seed=3)
        again = collect_in_scene(runner, program, 5, vary=vary, variation=variation, seed=3, done={0: runs[0]})
        assert [r.values for r in again] == [r.values for r in runs] and [r.seed for r in again] == [r.seed for r in runs]
        assert [r.success for r in again] == [r.success for r in runs]          # same worlds, same outcomes
        data = save_scene_executions(tmp_path / "runs.npz", runs, program, "lab", variation, vary=vary, seed=3)
        meta = load_trajectories(data).meta
        assert meta["variation"] == variation.to_json() and meta["vary"] == vary and len(meta["perturb_seed"]) == 5
        assert [r.task_success for r in load_scene_executions(data)] == [r.task_success for r in runs]

        report = train_models(data, None, tmp_path / "models", skills=["varied"], config=TINY)
        assert report.files == ["insert_hole_onto_peg.search.pt", f"{program.name}._program.adapter.pt"]
        shadow = shadow_for(program, tmp_path / "models")
        lo, hi = shadow.bounds()
        free = [p for p in shadow.layout.paths if (hi > lo)[shadow.layout.slices[p]].any()]
        assert free == vary                                  # only what the data varied can move
        assert float(shadow.start_state()[4]) == pytest.approx(runs[0].results[0].trajectory[0, 4], abs=1e-3)

        outcome = optimize_in_scene(program, runner, tmp_path / "models", verify_runs=2, seed=1,
                                    spi=dict(iterations=5, starts=4))
        checked = outcome.verification
        assert len(checked.seeds) == 2 and outcome.executions == 6         # and the unperturbed scene
        assert checked.before["executions"] == checked.after["executions"] == 2
        assert checked.accepted == (checked.after["task_success"] >= checked.before["task_success"]
                                    and checked.after["objective"] <= checked.before["objective"] + 1e-9)

        refined = optimize_in_scene(program, runner, tmp_path / "models", data=data, rounds=1, per_round=2,
                                    verify_runs=0, seed=1, config=TINY, spi=dict(iterations=3, starts=2))
        assert refined.verification is None and refined.executions == 2 and len(refined.rounds) == 1
        assert load_trajectories(Path(refined.rounds[0]["models"]) / "runs.npz").meta["perturb_seed"][:5] == \
            meta["perturb_seed"]


@pytest.mark.parametrize("height", [0.004, 0.008])
def test_the_touch_meets_a_bar_that_sits_up_to_a_centimetre_off(lab, height):
    """Issue 15 (a): with the hole 8 mm above the bar's axis, a bar 4 mm or more high threaded
    the tab's window and the touch ended "no contact within 80 mm"; the approach now leaves room
    for the declared 1 cm, and the spiral reaches the hole from there."""
    _, scene, program = lab
    report = run_program(program, scene, perturb_seed=1, goal=goal_for(program, scene),
                         perturbation=Variation(bar_tip=0.0, product=0.0, bar_shift=(0.0, 0.0, height)).kwargs(),
                         record=False)
    touches = [r for r in report.skill_results if r.name == "touch"]
    assert len(touches) == 2 and all(r.success for r in touches), [r.reason for r in touches]
    assert report.task_success and all(r.success for r in report.skill_results), report.summary()


def test_refinement_steps_stay_in_the_trust_region_and_are_measured(lab, tmp_path):
    """Issue 15 (b): SPI moves the inputs at most ``trust`` of their box from the input, and the
    step is kept only if it does no worse than the input on the same worlds (else the input)."""
    _, scene, program = lab
    variation = Variation(bar_tip=0.006, product=0.003)
    vary = [SEARCH + ".extents_x", SEARCH + ".extents_y", SEARCH + ".vel"]
    with SceneRunner("lab", loaded=scene) as runner:
        runs = collect_in_scene(runner, program, 4, vary=vary, variation=variation, seed=5)
        data = save_scene_executions(tmp_path / "runs.npz", runs, program, "lab", variation, vary=vary, seed=5)
        train_models(data, None, tmp_path / "models", config=TINY)
        shadow = shadow_for(program, tmp_path / "models")
        layout, x0 = shadow.layout, shadow.layout.values(program)
        lo, hi = shadow.bounds()
        t_lo, t_hi = trust_box(shadow, x0, 0.1)
        assert np.all(t_lo >= lo) and np.all(t_hi <= hi) and np.all(t_hi - t_lo <= 0.2 * (hi - lo) + 1e-9)
        result, rounds = refine(program, runner, tmp_path / "models", data=data, rounds=1, per_round=2, trust=0.1,
                                seed=2, config=TINY, spi=dict(iterations=20, starts=4, lr=0.05))
    assert runner.executions == 4 + 2 and len(rounds) == 1         # the step and the input, one world each
    step = rounds[0]
    for p in vary:
        cols = layout.slices[p]
        span = float((hi - lo)[cols][0])
        assert abs(step["step"][p] - float(x0[cols][0])) <= 0.1 * span + 1e-6, (p, step)
    assert step["reason"].startswith("accepted" if step["accepted"] else "refused")
    values = result.program.parameters()
    expected = step["step"] if step["accepted"] else {p: program.parameters()[p].value for p in vary}
    assert {p: values[p].value for p in vary} == pytest.approx(expected), step["reason"]


def test_verification_refuses_a_program_that_does_worse(lab):
    _, scene, program = lab
    # a spiral of 1 mm never reaches the hole when the bar is off by a centimetre
    worse = program.with_values({SEARCH + ".extents_x": 0.001, SEARCH + ".extents_y": 0.001})
    with SceneRunner("lab", loaded=scene) as runner:
        checked = verify(runner, program, worse, runs=3, seed=4, variation=Variation(bar_tip=0.01, bar_shift=(0, 0, -0.008)))
    assert checked.after["task_success"] < checked.before["task_success"] or \
        checked.after["objective"] > checked.before["objective"]
    assert not checked.accepted and checked.reason.startswith("refused:")
    assert measured_objective("fail+0.5*cycle+wrench", {"task_success": 0.5, "cycle_time": 2.0, "path_length": 1.0}) == 1.5


def test_missing_or_foreign_models_are_named(lab, tmp_path):
    _, _, program = lab
    with pytest.raises(InputError, match="no shadow models here: train them"):
        shadow_for(program, tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=f"no shadow models of program '{program.name}'"):
        shadow_for(program, tmp_path / "empty")


def test_shadow_skills_of_another_cell_do_not_fit_a_program_of_a_scene(lab, tmp_path):
    """The issue's NaN: peg-cell shadow skills, found by skill type, taken for the lab program's."""
    _, scene, program = lab
    (tmp_path / "peg").mkdir()
    ShadowSkill("spiral_search_relative", 20, 0.1).save(tmp_path / "peg" / "spiral_search_relative.pt")
    with pytest.raises(InputError, match="shadow skills only: spiral_search_relative.pt"):
        shadow_for(program, tmp_path / "peg")
    with SceneRunner("lab", loaded=scene) as runner, pytest.raises(InputError, match="no shadow models of program"):
        optimize_in_scene(program, runner, tmp_path / "peg", verify_runs=1)


def test_a_program_that_fails_sooner_is_not_better_for_its_short_cycle():
    """The issue's SPI-DP case: input and result both fail, the result at its first skill (0.02 s)."""
    row = lambda ok, done, cycle: {"task_success": ok, "skills_done": done, "cycle_time": cycle,  # noqa: E731
                                   "objective": (1 - ok) + cycle}
    accepted, reason = judge(row(0.0, 9.0, 19.8), row(0.0, 0.0, 0.02), 3)
    assert not accepted and "got less far" in reason
    assert judge(row(0.5, 9.0, 20.0), row(0.5, 9.0, 18.0), 3)[0]
    assert not judge(row(0.5, 9.0, 20.0), row(0.4, 12.0, 10.0), 3)[0]
    assert judge(row(0.0, 9.0, 19.8), row(0.67, 12.0, 30.6), 3)[0]      # success first, whatever the weights
    assert not judge(row(0.5, 9.0, 20.0), row(0.5, 9.0, 21.0), 3)[0]
