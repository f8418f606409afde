"""Planned motions: DGPMP2-ND as the prior of Move to Point, and planning a program's transfers.

:class:`PlannedMotion` is a shadow skill whose prior is the planner (seed 3.3.1.2): from the
start configurations and goal poses of B motions it plans (differentiably) and returns the
trajectory tensor in the column layout of :data:`nrp.formats.trajectories.COLUMNS`::

    motion = PlannedMotion(planner, rate=50)
    out = motion(start_q, goal)                  # start_q (B, 6), goal (B, 7) world
    out.trajectory                               # (B, T, 22): eos, success, x..qw, q1..q6, gripper, fx..tz
    out.result                                   # the PlanResult (theta (B, N, 12), errors, iterations)
    out.path(0)                                  # (K, 6) joint waypoints for move_to_point(path=...)

The trajectory is the GP interpolation of the support states at ``rate`` Hz over the planner's
``duration`` (plus the end, if the duration is not a whole number of samples); the TCP pose comes from the planner's differentiable kinematics, the wrench of a
free-space motion is zero, the success token is the plan's feasibility, EOS is 1 on the last
row. It is differentiable in ``start_q``, ``goal``, ``init`` and ``demo``, so it plugs into a
shadow program as the skill model of ``move_to_point``: its start is the previous skill's last
joint row (columns ``q1..q6``), its goal the skill's ``goal`` parameter.

:func:`plan_program` plans every ``move_to_point`` of a source program with DGPMP2-ND and
writes the plans into the program as the skills' ``path`` parameters. It runs the program in
the MuJoCo physics skill by skill, so that each motion is planned from where the robot really
is, with the object it really holds (its collision geoms as spheres in the TCP frame) and the
other objects where they really are (static and movable geoms in the signed distance field).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Mapping

import mujoco
import numpy as np
import torch

from nrp.formats.timeline import timeline
from nrp.formats.trajectories import COLUMNS
from nrp.shadow.arm import ArmModel, _geom_spheres
from nrp.shadow.kinematics import matrix_to_pose7
from nrp.shadow.planner import Planner, PlannerConfig, PlanResult, interpolate, sample, straight_line
from nrp.shadow.sdf import SignedDistanceField, scene_sdf
from nrp.sim import robot as R
from nrp.sim.control import Controller
from nrp.sim.skills import execute_skill

__all__ = ["MotionPlan", "PlannedMotion", "PlannedMotionOutput", "fit_ends", "hand_paths", "held_spheres",
           "plan_program", "planned_prior"]


@dataclass
class PlannedMotionOutput:
    """``trajectory`` (B, T, 22) in :data:`nrp.formats.trajectories.COLUMNS`; ``result`` the plan."""

    trajectory: torch.Tensor
    result: PlanResult
    dt: float

    def path(self, b: int, per_segment: int = 2) -> np.ndarray:
        """(K, 6) joint waypoints of plan ``b`` (GP-interpolated support states) for ``move_to_point``."""
        return interpolate(self.result.theta[b:b + 1].detach(), self.dt, per_segment)[0, :, :6].cpu().numpy()


class PlannedMotion:
    """DGPMP2-ND as a shadow skill (module docs).

    Args:
        planner: the :class:`Planner` (its SDF, robot model and configuration).
        rate: output rate of the trajectory tensor (Hz).
        gripper: the opening written to the ``gripper`` column (m).
    """

    def __init__(self, planner: Planner, rate: float = 50.0, gripper: float = R.GRIPPER_OPEN) -> None:
        self.planner, self.rate, self.gripper = planner, float(rate), float(gripper)

    def __call__(self, start_q: torch.Tensor, goal: torch.Tensor, init: torch.Tensor | None = None,
                 demo: torch.Tensor | None = None) -> PlannedMotionOutput:
        """Plan and sample B motions: start_q (B, 6), goal (B, 7); see :meth:`Planner.plan`."""
        result = self.planner.plan(start_q, goal, init=init, demo=demo)
        return PlannedMotionOutput(self.trajectory(result.theta, result.feasible), result, self.planner.config.dt)

    def trajectory(self, theta: torch.Tensor, success: torch.Tensor) -> torch.Tensor:
        """(B, T, 22) trajectory tensor of support states theta (B, N, 12), success (B,) bool."""
        c = self.planner.config
        n = int(math.floor(c.duration * self.rate + 1e-9))
        times = torch.cat([torch.arange(n + 1, dtype=theta.dtype) / self.rate, torch.tensor([c.duration], dtype=theta.dtype)])
        times = times[:-1] if abs(float(times[-2]) - c.duration) < 1e-9 else times
        states = sample(theta, c.dt, times)                                     # (B, T, 12)
        B, T, _ = states.shape
        tcp = self.planner.arm.forward(states[..., :6]).tcp                     # (B, T, 4, 4)
        pose = matrix_to_pose7(tcp.reshape(-1, 4, 4)).reshape(B, T, 7)
        eos = torch.zeros(B, T, 1, dtype=theta.dtype)
        eos[:, -1] = 1
        ok = success.to(theta.dtype)[:, None, None].expand(B, T, 1)
        grip = torch.full((B, T, 1), self.gripper, dtype=theta.dtype)
        wrench = torch.zeros(B, T, 6, dtype=theta.dtype)
        out = torch.cat([eos, ok, pose, states[..., :6], grip, wrench], dim=-1)
        assert out.shape[-1] == len(COLUMNS)
        return out


def planned_prior(planner: Planner):
    """A shadow-skill prior (:data:`nrp.shadow.priors.Prior`) for ``move_to_point``: the planner.

    ``prior(params, start (B, 22), steps, dt) -> (B, steps, 22)`` plans from the start's joints
    to ``params["goal"]`` (B, 7) and samples the plan every ``dt`` s; a plan shorter than
    ``steps`` is padded by repeating its last state, a longer one keeps its first ``steps - 1``
    rows and its last. The gripper column keeps the start's opening::

        shadow = ShadowProgram.build(program, planner=planner)   # every move_to_point planned
    """
    def prior(p, start: torch.Tensor, steps: int, dt: float) -> torch.Tensor:
        motion = PlannedMotion(planner, rate=1.0 / dt)
        traj = motion(start[:, 9:15].double(), p["goal"].double()).trajectory.to(start.dtype)
        traj = torch.cat([traj[..., :15], start[:, None, 15:16].expand(-1, traj.shape[1], 1), traj[..., 16:]], dim=-1)
        T = traj.shape[1]
        if T >= steps:
            return torch.cat([traj[:, :steps - 1], traj[:, -1:]], dim=1)
        return torch.cat([traj, traj[:, -1:].expand(-1, steps - T, -1)], dim=1)
    return prior


# --------------------------------------------------------------------------- demonstrations
def hand_paths(program, trace) -> dict[str, np.ndarray]:
    """The demonstrated hand positions (K, 3) behind each ``move_to_point`` of ``program``.

    A skill's subprogram names the NEEM actions it was grounded from (its provenance); their
    time span (:func:`nrp.formats.timeline.timeline`) cuts the hand's track (the first agent part's tf
    frame) of the :class:`nrp.synth.trace.Trace`. The positions are in the demonstration's frame:
    :func:`fit_ends` moves them onto a motion's start and goal (``plan_program(fit=True)``).
    """

    spans = {seg.local: (seg.start, seg.end) for seg in timeline(trace)}
    hand = trace.tf[trace.agents[0].parts[0].frame]
    out: dict[str, np.ndarray] = {}
    for sub in program.subprograms:
        windows = [spans[a] for a in sub.provenance.actions if a in spans]
        if not windows:
            continue
        t0, t1 = min(w[0] for w in windows), max(w[1] for w in windows)
        inside = (hand.t >= t0) & (hand.t <= t1)
        if inside.sum() < 2:
            continue
        for skill in sub.skills:
            if skill.type == "move_to_point":
                out[f"{sub.name}/{skill.name}"] = np.array(hand.pose[inside, :3])
    return out


def fit_ends(path: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """``path`` (K, 3) bent to run from ``start`` (3,) to ``goal`` (3,): each point moved by the
    blend of the two end offsets, by its fraction of the arc length; its shape is kept.

    >>> fit_ends(np.array([[0.0, 0, 0], [1, 1, 0], [2, 0, 0]]), np.zeros(3), np.array([2.0, 0, 1]))[1]
    array([1. , 1. , 0.5])
    """
    path = np.asarray(path, float)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    u = arc / arc[-1] if arc[-1] > 0 else np.linspace(0.0, 1.0, len(path))
    return path + (1 - u)[:, None] * (np.asarray(start) - path[0]) + u[:, None] * (np.asarray(goal) - path[-1])


# --------------------------------------------------------------------------- programs


def held_spheres(ctl: Controller) -> np.ndarray | None:
    """(K, 4) spheres in the TCP frame covering the collision geoms of the held object, or None."""
    if ctl.held is None:
        return None
    m, d = ctl.model, ctl.data
    T_tcp_inv = np.linalg.inv(ctl.tcp_matrix())
    out = []
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) != ctl.held or not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        T = np.eye(4)
        T[:3, :3] = d.geom_xmat[g].reshape(3, 3)
        T[:3, 3] = d.geom_xpos[g]
        local = T_tcp_inv @ T
        s = _geom_spheres(m, g)
        s[:, :3] = s[:, :3] @ local[:3, :3].T + local[:3, 3]
        out.append(s)
    return np.concatenate(out) if out else None


@dataclass
class MotionPlan:
    """One planned ``move_to_point`` of :func:`plan_program`: ``path`` "subprogram/skill",
    ``feasible``, ``iterations``, ``clearance`` (m), ``goal_error`` (m, planned), ``executed``
    (the skill's outcome in the physics with the plan) and its ``reason``."""

    path: str
    feasible: bool
    iterations: int
    clearance: float
    goal_error: float
    executed: bool
    reason: str


def _obstacle_geoms(m: mujoco.MjModel, robot_bodies: frozenset[int], held: int | None) -> list[int]:
    return [g for g in range(m.ngeom) if (m.geom_contype[g] or m.geom_conaffinity[g])
            and int(m.geom_bodyid[g]) not in robot_bodies and int(m.geom_bodyid[g]) != held]


Refine = Callable[[str, Planner, torch.Tensor, torch.Tensor, PlanResult], tuple[torch.Tensor, PlanResult]]


def plan_program(program, scene, config: PlannerConfig | None = None, voxel: float = 0.02,
                 demos: Mapping[str, np.ndarray] | None = None, reset: bool = True, refine: Refine | None = None,
                 fit: bool = False):
    """Plan every ``move_to_point`` of ``program`` with DGPMP2-ND (module docs).

    Args:
        program: a :class:`nrp.formats.program.Program`.
        scene: a :class:`nrp.sim.scene.Scene` or ``model``/``data`` holder with our robot; it is
            reset (keyframe ``home``) first unless ``reset=False``, and left where the run ended.
        config: planner configuration (default: 50 states, 4 s, step 0.5, 2 restarts).
        voxel: SDF resolution (m); fields are cached on disk (:func:`nrp.shadow.sdf.scene_sdf`).
        demos: optional demonstrations by skill path ``"subprogram/skill"``: (K, 3) world TCP
            positions, resampled to the support states (the demonstration factor); with ``fit``
            each is first bent onto the motion's start and goal (:func:`fit_ends`), for paths
            demonstrated elsewhere (:func:`hand_paths`).
        refine: ``refine(path, planner, start_q (1, 6), goal (1, 7), plan) -> (goal, plan)`` called
            on each motion before it runs (SPI-DP: :func:`nrp.shadow.spi_dp.optimize_trajectories`);
            a changed goal is written into the skill's ``goal`` parameter.
    Returns:
        ``(program with path (and refined goal) parameters, [MotionPlan, ...])``. Skills after a failing one are
        not run; their motions are not planned.
    """

    cfg = config or PlannerConfig(restarts=2)
    if reset:
        m, d = scene.model, scene.data
        if m.nkey:
            mujoco.mj_resetDataKeyframe(m, d, max(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, R.HOME_KEY), 0))
        else:
            mujoco.mj_resetData(m, d)
        mujoco.mj_forward(m, d)
    ctl = Controller(scene, record=False)
    plans: list[MotionPlan] = []
    values = {}
    arms: dict[bytes, ArmModel] = {}
    for sub, skill in program.skills():
        where = f"{sub.name}/{skill.name}"
        if skill.type != "move_to_point":
            if not execute_skill(ctl, skill).success:
                break
            continue
        att = held_spheres(ctl)
        key = b"" if att is None else np.round(att, 5).tobytes()
        if key not in arms:
            arms[key] = ArmModel(mount=ctl.mount, attached=att)
        arm = arms[key]
        sdf: SignedDistanceField = scene_sdf(ctl.model, ctl.data, voxel=voxel,
                                             geoms=_obstacle_geoms(ctl.model, ctl.robot_bodies, ctl.held))
        planner = Planner(sdf, arm, cfg)
        start = torch.as_tensor(ctl.q_cmd, dtype=arm.dtype)[None]
        goal = torch.as_tensor(skill.params["goal"].value, dtype=arm.dtype)[None]
        demo = None
        if demos is not None and where in demos:
            shown = demos[where]
            if fit:
                shown = fit_ends(shown, ctl.tcp_matrix()[:3, 3], np.asarray(skill.params["goal"].value[:3]))
            k = np.linspace(0, len(shown) - 1, cfg.n_states)
            demo = torch.as_tensor(np.stack([np.interp(k, np.arange(len(shown)), shown[:, i])
                                             for i in range(3)], axis=1), dtype=arm.dtype)[None]
        q_goal, ok = planner.goal_configuration(goal, start)
        if not bool(ok[0]):
            plans.append(MotionPlan(where, False, 0, math.nan, math.nan, False, "unreachable: no IK solution"))
            break
        result = planner.plan(start, goal, init=straight_line(start, q_goal, cfg.n_states, cfg.duration), demo=demo)
        if refine is not None:
            goal, result = refine(where, planner, start, goal, result)
            if not torch.equal(goal, torch.as_tensor(skill.params["goal"].value, dtype=arm.dtype)[None]):
                values[f"{where}.goal"] = tuple(float(x) for x in goal[0])
                skill = dataclasses.replace(skill, params={**skill.params, "goal": values[f"{where}.goal"]})
        path = interpolate(result.theta.detach(), cfg.dt, 2)[0, :, :6].numpy()
        path[0] = ctl.q_cmd
        planned = dataclasses.replace(skill, params={**skill.params, "path": [tuple(q) for q in path]}) \
            if bool(result.feasible[0]) else skill
        outcome = execute_skill(ctl, planned)
        plans.append(MotionPlan(where, bool(result.feasible[0]), int(result.iterations[0]),
                                float(result.errors.clearance[0]), float(result.errors.goal_pos[0]),
                                outcome.success, outcome.reason))
        if bool(result.feasible[0]):
            values[f"{where}.path"] = tuple(tuple(float(x) for x in q) for q in path)
        if not outcome.success:
            break
    return program.with_values(values), plans
