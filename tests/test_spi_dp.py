"""Planned motions (shadow.planned_motion) and SPI-DP (shadow.spi_dp) on a one-post cell."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch

from nrp.formats.namespaces import NRP
from nrp.formats.program import Program, Skill, Subprogram
from nrp.formats.program_text import from_text, to_text
from nrp.formats.trajectories import COLUMNS
from nrp.shadow.arm import ArmModel
from nrp.shadow.planned_motion import PlannedMotion, plan_program
from nrp.shadow.planner import Planner, PlannerConfig
from nrp.shadow.sdf import scene_sdf
from nrp.shadow.spi_dp import motion_constraint_cost, spi_dp
from nrp.sim import robot as R
from nrp.sim.skills.execute import run_program
from nrp.synth.neem import read_demonstration

CFG = PlannerConfig(n_states=30, duration=3.0)


def down(x: float, y: float, z: float) -> list[float]:
    return [x, y, z, 1.0, 0.0, 0.0, 0.0]


def post_scene() -> SimpleNamespace:
    spec = mujoco.MjSpec()
    R.set_recommended_options(spec)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1])
    spec.worldbody.add_geom(name="post", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.5, 0.0, 0.2], size=[0.06, 0.06, 0.2])
    R.attach_robot(spec)
    m = spec.compile()
    d = mujoco.MjData(m)

    def reset() -> None:
        R.home_data(m, d)

    reset()
    return SimpleNamespace(model=m, data=d, reset=reset, name="post")


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    scene = post_scene()
    sdf = scene_sdf(scene.model, scene.data, voxel=0.02, bounds=([-0.3, -0.8, -0.1], [1.0, 0.8, 1.0]),
                    cache_dir=tmp_path_factory.mktemp("sdf"))
    planner = Planner(sdf, ArmModel(), CFG)
    goals = torch.tensor([down(0.5, -0.3, 0.3), down(0.5, 0.3, 0.3)], dtype=torch.float64)
    q, ok = planner.goal_configuration(goals, torch.tensor(R.HOME_Q)[None].expand(2, 6))
    assert bool(ok.all())
    return SimpleNamespace(scene=scene, sdf=sdf, planner=planner, goals=goals, q=q)


def test_planned_motion_outputs_a_differentiable_trajectory_tensor(cell):
    motion = PlannedMotion(cell.planner, rate=50)
    goal = cell.goals[1:].clone().requires_grad_(True)
    out = motion(cell.q[:1], goal)
    traj = out.trajectory
    assert traj.shape == (1, round(CFG.duration * 50) + 1, len(COLUMNS))
    col = {name: i for i, name in enumerate(COLUMNS)}
    assert traj[0, -1, col["eos"]] == 1 and traj[0, :-1, col["eos"]].abs().sum() == 0
    assert bool((traj[0, :, col["success"]] == 1).all()) and bool(out.result.feasible[0])
    q = traj[0, :, col["q1"]:col["q6"] + 1]
    assert torch.allclose(q[0], out.result.q[0, 0], atol=1e-12) and torch.allclose(q[-1], out.result.q[0, -1])
    assert (q[1:] - q[:-1]).abs().max() < 0.05                                # smooth at 50 Hz
    tcp = cell.planner.arm.forward(q).tcp
    assert torch.allclose(traj[0, :, col["x"]:col["z"] + 1], tcp[:, :3, 3], atol=1e-12)
    assert torch.allclose(traj[0, -1, col["x"]:col["z"] + 1], goal[0, :3], atol=1e-4)   # ends at the goal
    assert traj[0, :, col["fx"]:].abs().sum() == 0 and traj[0, 0, col["gripper"]] == R.GRIPPER_OPEN
    traj[0, -1, col["x"]].backward()                          # the end follows the goal: d x_end / d goal_x ~ 1
    assert goal.grad[0, 0] == pytest.approx(1.0, abs=0.05)
    assert out.path(0).shape[1] == 6


def test_plan_program_writes_collision_free_paths_that_run(cell):
    program = Program("around_the_post", subprograms=[Subprogram("move", NRP + "Transporting", skills=[
        Skill("open_gripper", "open"),
        Skill("move_to_point", "start", {"goal": tuple(cell.goals[0].tolist())}),
        Skill("move_to_point", "across", {"goal": tuple(cell.goals[1].tolist())}),
    ])])
    planned, plans = plan_program(program, cell.scene, dataclasses.replace(CFG, restarts=2), voxel=0.02)
    assert [p.path for p in plans] == ["move/start", "move/across"]
    assert all(p.feasible and p.executed for p in plans), plans
    assert "planned path" in plans[1].reason
    params = planned.parameters()
    assert "move/across.path" in params and "move/start.path" in params
    path = np.array(params["move/across.path"].value)
    assert path.shape[1] == 6 and len(path) > 10
    assert from_text(to_text(planned)) == planned == Program.from_json(planned.to_json())
    # the planned path really goes around the post: run the program with it
    report = run_program(planned, cell.scene, record=True)
    assert report.success, report.summary()
    assert "planned path" in report.skill_results[2].reason
    # a path that does not start where the robot is, is refused with a reason
    bad = planned.set_param("move/across.path", [tuple(q + 0.3) for q in path])
    report = run_program(bad, cell.scene, record=False)
    assert not report.success and "path: starts" in report.skill_results[2].reason


def test_spi_dp_keeps_the_goal_out_of_the_obstacle(cell):
    start, goal = cell.q[:1], cell.goals[1:]
    aim = torch.tensor([[0.5, 0.0, 0.25]], dtype=torch.float64)            # inside the post

    def objective(theta, g):
        return 100 * ((g[:, :3] - aim) ** 2).sum(-1)

    box = dict(lower=goal[:, :3] - 0.3, upper=goal[:, :3] + 0.3)
    guarded = spi_dp(cell.planner, start, goal, objective, iterations=8, lr=0.04, **box)
    seed_like = spi_dp(cell.planner, start, goal, objective, iterations=8, lr=0.04, w_obstacle=0.0, w_limit=0.0,
                       **box)
    d0 = (goal[0, :3] - aim[0]).norm()
    last = lambda r: torch.tensor(r.history[-1]["goal"], dtype=torch.float64)  # noqa: E731  the final iterate
    at_goal = lambda xyz: cell.sdf.distance(xyz.float()).item()  # noqa: E731
    # both move the goal towards the aim; without the motion constraints it drifts into the post
    assert (last(seed_like)[0] - aim[0]).norm() < 0.6 * d0
    assert at_goal(last(seed_like)) < 0 and not bool(seed_like.history[-1]["feasible"][0])
    assert (last(guarded)[0] - aim[0]).norm() < 0.9 * d0
    assert at_goal(last(guarded)) > 0.02 and bool(guarded.history[-1]["feasible"][0])
    # the result is the best feasible iterate: outside the post for both
    assert guarded.errors.clearance.item() > 0 and at_goal(guarded.goal[:, :3]) > 0.02
    assert at_goal(seed_like.goal[:, :3]) > 0
    # the outer motion-constraint terms: what the seed-like run let grow at its final iterate
    assert max(h["obstacle"][0] for h in seed_like.history) > 5 * max(h["obstacle"][0] for h in guarded.history)
    obstacle, limit = motion_constraint_cost(cell.planner, guarded.theta)
    assert obstacle.shape == limit.shape == (1,) and limit.item() == 0
    # the inner planner ran every outer iteration, warm-started, and stayed feasible at the end
    assert len(guarded.history) == 9 and all(h["inner"][0] >= 1 for h in guarded.history[1:])
    assert bool((guarded.goal[0, :3] >= box["lower"][0] - 1e-12).all())
    with pytest.raises(ValueError, match="goal"):
        spi_dp(cell.planner, start, goal[:, :3], objective)


def hits_the_post(scene, traj: torch.Tensor) -> bool:
    """Whether the arm, at the joints of any row of ``traj`` (1, L, 22), touches the post (MuJoCo)."""
    m, d = scene.model, mujoco.MjData(scene.model)
    post = m.geom("post").id
    qpos = R.arm_qpos_indices(m)
    for q in traj[0, :, 9:15].detach().numpy():
        d.qpos[qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if any(post in (c.geom1, c.geom2) for c in d.contact[:d.ncon]):
            return True
    return False


def test_a_shadow_program_can_plan_its_move_to_point_with_the_planner(cell):
    from nrp.shadow.params import ParamLayout
    from nrp.shadow.program import ShadowProgram

    program = Program("across", subprograms=[Subprogram("move", NRP + "Transporting", skills=[
        Skill("move_to_point", "across", {"goal": tuple(cell.goals[1].tolist())})])])
    start = torch.zeros(1, len(COLUMNS), dtype=torch.float64)
    start[0, 2:9] = cell.goals[0]
    start[0, 9:15] = cell.q[0]
    layout = ParamLayout.of(program)
    x = torch.tensor(layout.values(program), dtype=torch.float64)[None].requires_grad_(True)
    straight = ShadowProgram.build(program, steps=200, dt=0.02)(x, start)
    planned = ShadowProgram.build(program, steps=200, dt=0.02, planner=cell.planner)(x, start)
    assert planned.shape == straight.shape == (1, 200, len(COLUMNS))
    assert hits_the_post(cell.scene, straight) and not hits_the_post(cell.scene, planned)
    assert torch.allclose(planned[0, -1, 2:5], cell.goals[1, :3], atol=1e-3)
    planned[0, -1, COLUMNS.index("x")].backward()                   # the end follows the goal: d x_end / d goal_x ~ 1
    goal_x = layout.slices["move/across.goal"].start
    assert x.grad[0, goal_x] == pytest.approx(1.0, abs=0.05)


def test_the_demonstration_factor_pulls_planned_motions_toward_the_hand_path(kb):
    from nrp.formats.timeline import Tolerances
    from nrp.formats.trace_reader import read_trace
    from nrp.shadow.planned_motion import fit_ends, hand_paths
    from nrp.sim.scene import load_scene
    from nrp.synth.synthesis import synthesize
    from nrp.synth.world import World

    demo = "examples/demos/place_healingsalve_00.json"
    scene = load_scene(kb, "lab")
    # the recorder's states line up to the frame: read them as they are (no timing tolerance)
    program = synthesize(kb, read_demonstration(kb, demo), scene, tolerances=Tolerances()).program
    paths = hand_paths(program, read_trace(demo))
    assert "placing/above" in paths and paths["placing/above"].shape[1] == 3 and len(paths["placing/above"]) > 20
    world = World(scene)

    def distance_to_demo(config) -> float:
        planned, plans = plan_program(program, scene, config, demos=paths, fit=True)
        assert all(p.feasible and p.executed for p in plans), plans
        skills = {f"{s.name}/{k.name}": k for s, k in planned.skills()}
        tcp = np.array([world.tcp_matrix(np.array(q))[:3, 3] for q in skills["placing/above"].params["path"].value])
        shown = fit_ends(paths["placing/above"], tcp[0], tcp[-1])
        return float(np.mean([np.min(np.linalg.norm(shown - p, axis=1)) for p in tcp]))

    loose = dataclasses.replace(CFG, n_states=50, duration=4.0, sigma_demo=1e3)      # the factor switched off
    tight = dataclasses.replace(loose, sigma_demo=0.02)
    near, far = distance_to_demo(tight), distance_to_demo(loose)
    assert near < 0.7 * far
