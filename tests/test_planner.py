"""shadow.planner (DGPMP2-ND): planning around an obstacle, joint limits, demonstrations,
batching, warm starts, and gradients through the unrolled Gauss-Newton loop."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch

from nrp.shadow.arm import ArmModel
from nrp.shadow.planner import Planner, PlannerConfig, interpolate, solve_block_tridiagonal, straight_line
from nrp.shadow.sdf import scene_sdf
from nrp.sim import robot as R
from nrp.sim.control import Controller
from nrp.sim.geometry import cylinder_spheres

POST = dict(pos=[0.5, 0.0, 0.2], size=[0.06, 0.06, 0.2])     # a 12 x 12 x 40 cm post on the floor
CFG = PlannerConfig(n_states=30, duration=3.0)


def down(x: float, y: float, z: float) -> list[float]:
    return [x, y, z, 1.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def post_cell(tmp_path_factory):
    """The robot, a floor and one post between the start and goal poses (module docs)."""
    spec = mujoco.MjSpec()
    R.set_recommended_options(spec)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1])
    spec.worldbody.add_geom(name="post", type=mujoco.mjtGeom.mjGEOM_BOX, **POST)
    R.attach_robot(spec)
    m = spec.compile()
    d = R.home_data(m)
    scene = SimpleNamespace(model=m, data=d)
    sdf = scene_sdf(m, d, voxel=0.02, bounds=([-0.3, -0.8, -0.1], [1.0, 0.8, 1.0]),
                    cache_dir=tmp_path_factory.mktemp("sdf"))
    arm = ArmModel()
    planner = Planner(sdf, arm, CFG)
    goals = torch.tensor([down(0.5, -0.3, 0.3), down(0.5, 0.3, 0.3)], dtype=torch.float64)
    q, ok = planner.goal_configuration(goals, torch.tensor(R.HOME_Q)[None].expand(2, 6))
    assert bool(ok.all())
    return SimpleNamespace(scene=scene, sdf=sdf, arm=arm, planner=planner, goals=goals, q=q)


def mujoco_contacts(scene, q_path: np.ndarray) -> list:
    """MuJoCo's collision query along a joint path (N, 6) (the controller's path check)."""
    return Controller(scene, record=False).path_contacts(q_path, first_only=False)


def dense(planner: Planner, theta: torch.Tensor) -> np.ndarray:
    return interpolate(theta, planner.config.dt, 8)[0, :, :6].detach().numpy()


def test_block_tridiagonal_solver_matches_a_dense_solve():
    g = torch.Generator().manual_seed(0)
    B, N, d = 3, 7, 4
    M = torch.randn(B, N * d, N * d, generator=g, dtype=torch.float64)
    A = M @ M.transpose(1, 2) + N * d * torch.eye(N * d, dtype=torch.float64)
    block = torch.arange(N * d) // d
    A = A * ((block[:, None] - block[None, :]).abs() <= 1)
    D = torch.stack([A[:, i * d:(i + 1) * d, i * d:(i + 1) * d] for i in range(N)], 1)
    C = torch.stack([A[:, (i + 1) * d:(i + 2) * d, i * d:(i + 1) * d] for i in range(N - 1)], 1)
    b = torch.randn(B, N, d, generator=g, dtype=torch.float64)
    x = solve_block_tridiagonal(D, C, b)
    assert torch.allclose(x.reshape(B, -1), torch.linalg.solve(A, b.reshape(B, -1)), atol=1e-12)


def test_arm_spheres_cover_the_mujoco_collision_geoms():
    arm = ArmModel()
    m = R.load_robot_model()
    d = mujoco.MjData(m)
    q = np.array([0.3, -1.2, 1.4, -1.9, -1.5, 0.4])
    d.qpos[R.arm_qpos_indices(m)] = q
    mujoco.mj_kinematics(m, d)
    st = arm.forward(torch.tensor(q)[None])
    c = st.centres[0].numpy()
    r = arm.spheres[:, 3].numpy()
    # every collision geom's sampled surface points (but the fixed base's) lie inside some sphere
    rng = np.random.default_rng(1)
    for g in range(m.ngeom):
        if m.body(m.geom_bodyid[g]).name == R.BASE_BODY:
            continue
        size = m.geom_size[g]
        t = m.geom_type[g]
        u = rng.uniform(-1, 1, (300, 3))
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            local = u * size[:3]
        else:                                         # cylinder / capsule body: radius, half-length
            ang = rng.uniform(0, 2 * np.pi, 300)
            local = np.stack([size[0] * np.cos(ang), size[0] * np.sin(ang), u[:, 2] * size[1]], -1)
        world = local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        inside = (np.linalg.norm(world[:, None] - c[None], axis=-1) <= r[None] + 1e-9).any(1)
        assert inside.all(), m.geom(g).name
    # the TCP and its Jacobian agree with MuJoCo's
    T = R.site_pose(m, d, R.TCP_SITE)
    assert np.allclose(st.tcp[0].numpy(), T, atol=1e-9)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_comPos(m, d)
    mujoco.mj_jacSite(m, d, jp, jr, m.site(R.TCP_SITE).id)
    dof = R.arm_dof_indices(m)
    assert np.allclose(st.tcp_jacobian[0].numpy(), np.vstack([jp[:, dof], jr[:, dof]]), atol=1e-9)
    # sphere-centre Jacobians against finite differences
    h = 1e-6
    for j in range(6):
        dq = torch.zeros(6, dtype=torch.float64)
        dq[j] = h
        fd = (arm.forward(torch.tensor(q)[None] + dq).centres - arm.forward(torch.tensor(q)[None] - dq).centres) / (2 * h)
        assert torch.allclose(fd[0], st.centre_jacobian()[0, :, :, j], atol=1e-7)


def test_plan_around_a_single_obstacle(post_cell):
    c = post_cell
    start, goal = c.q[:1], c.goals[1:]
    init = straight_line(start, c.q[1:], CFG.n_states, CFG.duration)
    before = c.planner.errors(init, start, goal)
    assert before.obstacle.item() > 0 and before.clearance.item() < -0.02      # the line hits the post
    assert mujoco_contacts(c.scene, dense(c.planner, init))
    result = c.planner.plan(start, goal, init=init)
    assert bool(result.feasible.all()), result.errors
    assert result.errors.clearance.item() > CFG.clearance
    assert result.errors.goal_pos.item() < 1e-4 and result.errors.goal_rot.item() < 1e-3
    assert torch.allclose(result.q[0, 0], start[0], atol=1e-4)
    assert result.qdot[0, -1].abs().max() < 0.01
    assert int(result.iterations[0]) < 40
    assert not mujoco_contacts(c.scene, dense(c.planner, result.theta))       # and MuJoCo agrees
    # the critical error went down to zero over the iterations
    crit = torch.stack(result.history)[:, 0]
    assert crit[0] > 0 and crit.min() == 0


def test_joint_limits_are_respected(post_cell):
    c = post_cell
    start, goal = c.q[:1], c.goals[1:]
    line = straight_line(start, c.q[1:], CFG.n_states, CFG.duration)
    # a tight elbow limit and an initial trajectory that leaves it in the middle
    upper = c.arm.upper.clone()
    upper[2] = float(max(start[0, 2], c.q[1, 2])) + 0.15
    bump = torch.sin(torch.linspace(0, np.pi, CFG.n_states, dtype=torch.float64)) * 0.5
    init = line.clone()
    init[0, :, 2] += bump
    limited = Planner(c.sdf, c.arm, CFG, upper=upper)
    assert limited.errors(init, start, goal).limit.item() > 1.0
    result = limited.plan(start, goal, init=init)
    assert bool(result.feasible.all()), result.errors
    assert result.errors.limit.item() == 0
    assert bool((result.q[0, :, 2] <= upper[2] + 1e-9).all())
    assert result.q[0, :, 2].max() > upper[2] - 0.05          # it did press against the limit
    free = Planner(c.sdf, c.arm, dataclasses.replace(CFG, sigma_lim=1e3), upper=upper).plan(start, goal, init=init)
    assert free.q[0, :, 2].max() > upper[2] + 0.01            # without the factor it would not


def test_batched_plans_equal_single_plans_and_warm_starts_converge_at_once(post_cell):
    c = post_cell
    starts = torch.stack([c.q[0], c.q[1]])
    goals = torch.stack([c.goals[1], c.goals[0]])                  # there and back
    batch = c.planner.plan(starts, goals)
    assert bool(batch.feasible.all())
    single = c.planner.plan(starts[1:], goals[1:])
    assert torch.allclose(single.theta[0], batch.theta[1], atol=1e-9)
    assert int(single.iterations[0]) == int(batch.iterations[1])
    warm = c.planner.plan(starts, goals, init=batch.theta.detach())
    assert bool(warm.feasible.all())
    assert int(warm.iterations.max()) <= CFG.settle + 1 < int(batch.iterations.min())


def test_demonstration_factor_pulls_the_trajectory_to_the_demonstration(post_cell):
    c = post_cell
    start, goal = c.q[:1], c.goals[1:]
    plain = c.planner.plan(start, goal)
    tcp = c.arm.forward(plain.q).tcp[..., :3, 3]
    # a demonstrated hand path higher above the post than the planned one
    lift = 0.12 * torch.sin(torch.linspace(0, np.pi, CFG.n_states, dtype=torch.float64))[None, :, None]
    demo = tcp.detach() + lift * torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    pulled = c.planner.plan(start, goal, demo=demo, config=dataclasses.replace(CFG, sigma_demo=0.02))
    assert bool(pulled.feasible.all()), pulled.errors
    dist = lambda r: (c.arm.forward(r.q).tcp[..., :3, 3] - demo).norm(dim=-1).mean().item()  # noqa: E731
    assert dist(pulled) < 0.5 * dist(plain)
    same = Planner(c.sdf, c.arm, dataclasses.replace(CFG, sigma_demo=0.02))
    assert pulled.errors.demo.item() < 0.5 * same.errors(plain.theta, start, goal, demo=demo).demo.item()


def test_plan_is_differentiable_against_finite_differences(post_cell):
    c = post_cell
    cfg = PlannerConfig(n_states=6, duration=2.0, max_iters=3, patience=100, settle=100, epsilon=0.05)
    planner = Planner(c.sdf.to(torch.float64), c.arm, cfg)
    start = c.q[:1].clone()
    goal_q, _ = planner.goal_configuration(c.goals[1:], start)
    init = straight_line(start, goal_q, cfg.n_states, cfg.duration)
    assert planner.errors(init, start, c.goals[1:]).obstacle.item() > 0       # the obstacle factor is active
    rot = c.goals[1:, 3:]

    def f(xyz: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        result = planner.plan(q0, torch.cat([xyz, rot], -1), init=init)
        assert int(result.iterations[0]) == 3
        return result.theta[0, 2:4]

    xyz = c.goals[1:, :3].clone().requires_grad_(True)
    q0 = start.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (xyz, q0), eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_bad_input_is_named(post_cell):
    c = post_cell
    with pytest.raises(ValueError, match="start_q"):
        c.planner.plan(torch.zeros(1, 5), c.goals[:1])
    with pytest.raises(ValueError, match="goal"):
        c.planner.plan(c.q[:1], c.goals[:, :3])
    with pytest.raises(ValueError, match="demo"):
        c.planner.plan(c.q[:1], c.goals[:1], demo=torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="init"):
        c.planner.plan(c.q[:1], c.goals[:1], init=torch.zeros(1, 4, 12))
    with pytest.raises(ValueError, match="sigma_obs"):
        PlannerConfig(sigma_obs=0)
    assert cylinder_spheres(0.04, 0.1).shape == (5, 4)
