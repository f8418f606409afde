"""The skills of :data:`nrp.formats.skill_types.SKILL_TYPES`, executed in the MuJoCo physics.

Each skill is a function ``skill(ctl, **params) -> SkillResult`` taking exactly the parameters
of its registry entry (same names, the registry's units: metres, m/s, N; poses are world TCP
poses ``[x, y, z, qx, qy, qz, qw]``, directions and axes are in the TCP frame at the skill's
start)::

    from nrp.sim.control import Controller
    from nrp.sim.skills import execute_skill, move_linear_relative_contact
    ctl = Controller(scene)
    result = move_linear_relative_contact(ctl, direction=(0, 0, 1), max_distance=0.05, force_threshold=5,
                                          vel=0.01, acc=0.1)
    result.success, result.reason, result.duration, result.trajectory.shape   # (True, '...', 1.2, (61, 22))
    execute_skill(ctl, skill)            # a nrp.formats.program.Skill

What each skill does (forces are those the tool exerts on the environment, tared at the
skill's start when the tool touches nothing, see :mod:`nrp.sim.control`):

``move_to_point``
    With a ``path`` (joint waypoints planned e.g. by :mod:`nrp.shadow.planner`): the path must start
    at the current configuration and end at the goal (2 mm, 0.01 rad); the polyline through it
    is checked for contacts like below and followed with a trapezoidal profile in path length
    (peak TCP speed ``vel``, acceleration ``acc``, joint speed <= 1 rad/s). Without one:
    IK of the goal (batched DLS of :mod:`nrp.sim.kinematics` from several seeds), the solutions
    ordered by joint distance from the current configuration; the first whose straight
    joint-space path is free of unexpected contacts (:meth:`Controller.path_contacts`, the
    held object carried along) is executed with a trapezoidal profile whose peak TCP speed
    and acceleration are ``vel`` and ``acc`` (joint speed <= 1 rad/s). Fails when no IK
    solution exists ("unreachable"), when every path collides, or when the arm does not
    arrive (2 mm, 0.01 rad).
``move_linear``
    Straight line (position) and constant-axis rotation from the current pose to ``goal``,
    trapezoidal in the path length (rotation counts 0.1 m per rad), differential IK every
    control tick. The line is first followed kinematically (reachability, collisions); fails
    if that fails or the arm does not arrive.
``move_linear_relative_contact``
    Moves along ``direction`` with a trapezoidal profile over ``max_distance`` and stops as
    soon as the force along the motion reaches ``force_threshold`` (success), then holds the
    arm there pushing with the threshold force; fails if ``max_distance`` passes without contact.
``spiral_search_relative``
    First presses along TCP z (admittance) until the force reaches ``min_force``; from there
    an Archimedean spiral in the TCP's x-y plane (radius ``extents/2``, ``path_increment``
    between windings, trapezoidal in arc length with ``vel``/``acc``) while an admittance law
    keeps the pressing force near ``min_force + 0.25 (max_force - min_force)`` (at most
    1.5 ``min_force``). Success when the TCP has advanced more than ``min_depth`` along z
    beyond the contact; failure when the force exceeds ``max_force``, the advance exceeds
    ``max_depth``, or the spiral ends.
``insert``
    Moves ``distance`` along ``axis`` (trapezoidal) while yielding to lateral forces
    (admittance, up to 1 cm off the line); fails as soon as the force exceeds ``max_force``
    or if the arm does not arrive (2 mm short).
``grasp``
    Closes with the pad force limited to ``force``; success if the fingers stopped on a
    body touched by both fingers (it becomes the *held* object) without closing fully.
``release`` / ``open_gripper``
    Open to ``width``; success when the opening is reached (release: and the held object
    no longer touches both fingers).
``close_gripper``
    Closes to ``width`` with the force limit; success when the width is reached or the
    fingers are stopped by an object between them (then held).
``move_to_region``
    Samples ``attempts`` goal poses in the box (the centre first, then uniform), and moves
    like ``move_to_point`` to the first reachable one with a collision-free path.

Every skill records its trajectory (:data:`nrp.formats.trajectories.COLUMNS`, 50 Hz);
:func:`save_trajectories` writes many to one ``.npz`` and :func:`load_trajectories` reads it.
"""
from __future__ import annotations

import functools
import inspect
import math
import time
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from nrp.sim import robot as R
from nrp.sim.control import Controller, Trapezoid, rotation_error, rotvec_matrix, trapezoid

__all__ = ["SKILLS", "SkillResult", "execute_skill", "grasp", "insert",
           "close_gripper", "move_linear", "move_linear_relative_contact", "move_to_point", "move_to_region",
           "open_gripper", "release", "spiral_search_relative", "spiral_points"]

POS_TOL = 0.002            # arrival tolerances of the motion skills (m, rad)
ROT_TOL = 0.01
JOINT_VEL = 1.0            # joint speed / acceleration limits of joint-space motions (rad/s, rad/s^2)
JOINT_ACC = 2.5
ROT_LENGTH = 0.1           # metres of path per radian of rotation (move_linear)
GRIP_TOL = 0.002           # gripper width tolerance (m)
INSERT_GAIN = 0.002        # lateral admittance of insert (m/s per N)


@dataclass
class SkillResult:
    """The outcome of one skill execution.

    ``trajectory`` is (T, 22) with the columns :data:`nrp.formats.trajectories.COLUMNS` (EOS token 1 on
    the last row, success token on every row); ``duration`` is simulated seconds (``start_time``
    the simulation time at the start, ``wall_time`` the wall-clock seconds it took); ``skill``,
    ``name`` and ``params`` (plain values) say what ran; ``info`` holds skill-specific
    measurements (e.g. ``force`` at a contact stop, ``depth`` of a search).
    """

    success: bool
    reason: str
    duration: float
    trajectory: np.ndarray
    skill: str = ""
    name: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    start_time: float = 0.0
    info: dict[str, float] = field(default_factory=dict)
    wall_time: float = 0.0


class _Outcome(Exception):
    """Raised inside a skill body to end it: success flag, reason, measurements."""

    def __init__(self, success: bool, reason: str, **info: float) -> None:
        super().__init__(reason)
        self.success, self.reason, self.info = success, reason, info


def _run(ctl: Controller, skill: str, name: str | None, params: Mapping[str, Any],
         body: Callable[[], None]) -> SkillResult:
    wall = time.perf_counter()
    ctl.begin_record()
    t0 = ctl.time
    try:
        body()
        raise _Outcome(True, "done")
    except _Outcome as outcome:
        success, reason, info = outcome.success, outcome.reason, outcome.info
    trajectory = ctl.end_record(success)
    plain = {k: _plain(v) for k, v in params.items()}
    return SkillResult(success, reason, ctl.time - t0, trajectory, skill, name or skill, plain, t0,
                       {k: float(v) for k, v in info.items()}, time.perf_counter() - wall)


def _plain(value: Any) -> Any:
    """A parameter value as plain JSON-able Python (lists of floats for vectors and poses)."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_plain(x) if isinstance(x, (tuple, list, np.ndarray)) else float(x) for x in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return float(value) if isinstance(value, (float, np.floating)) else value


def _fail(reason: str, **info: float) -> _Outcome:
    return _Outcome(False, reason, **info)


def _ok(reason: str, **info: float) -> _Outcome:
    return _Outcome(True, reason, **info)


def _unit(v: Sequence[float], what: str) -> np.ndarray:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise _fail(f"{what} is the zero vector")
    return v / n


def _ticks(ctl: Controller) -> float:
    return ctl.control_steps * ctl.dt


# --------------------------------------------------------------------------- joint-space motion


@functools.lru_cache(maxsize=1)
def _kinematics():
    from nrp.sim.kinematics import Kinematics

    return Kinematics()


def _batched_ik(ctl: Controller, targets: np.ndarray, q0s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """IK of world TCP targets (B, 4, 4) from references (B, 6): ``(q (B, 6), success (B,))``."""
    import torch

    kin = _kinematics()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        mount = np.linalg.inv(ctl.mount)
        local = torch.as_tensor(np.einsum("ij,bjk->bik", mount, targets))
        res = kin.ik(local, seeds=8, q0=torch.as_tensor(q0s), max_iters=100)
    finally:
        torch.set_num_threads(threads)
    return res.q.numpy().astype(float), res.success.numpy().astype(bool)


def _wrap_near(q: np.ndarray, ref: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``q`` (6,) with each joint shifted by multiples of 2 pi towards ``ref`` inside the limits."""
    out = q.copy()
    for j in range(6):
        best = out[j]
        for k in (-2, -1, 1, 2):
            c = q[j] + 2 * math.pi * k
            if lower[j] - 1e-9 <= c <= upper[j] + 1e-9 and abs(c - ref[j]) < abs(best - ref[j]):
                best = c
        out[j] = best
    return out


def _ik_candidates(ctl: Controller, T_goal: np.ndarray, extra: int = 4) -> list[np.ndarray]:
    """Distinct IK solutions (6,) of the world TCP pose ``T_goal`` (4, 4), closest to the current
    joint targets first (L1 distance): :meth:`nrp.sim.kinematics.Kinematics.ik_solutions`, each
    polished on the physics model."""
    q_now = ctl.q_cmd.copy()
    found: list[np.ndarray] = []
    for q in _kinematics().ik_solutions(np.linalg.inv(ctl.mount) @ T_goal, q_now, extra):
        q, converged = ctl.solve_ik(T_goal, q)
        if converged and not any(np.max(np.abs(q - f)) < 1e-2 for f in found):
            found.append(q)
    return sorted(found, key=lambda q: float(np.abs(q - q_now).sum()))


def _joint_profile(ctl: Controller, path: np.ndarray, vel: float, acc: float) -> Trapezoid:
    """Time scaling of a straight joint path (N, 6): peak TCP speed ``vel``, acceleration ``acc``,
    joint speed <= :data:`JOINT_VEL`; the profile's ``length`` is 1 (the path fraction)."""
    pts = np.array([ctl.fk(q)[:3, 3] for q in path])
    steps = max(len(path) - 1, 1)
    dx_ds = np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) * steps if len(path) > 1 else 0.0
    dq_ds = float(np.max(np.abs(path[-1] - path[0])))
    v = min(vel / dx_ds if dx_ds > 1e-9 else math.inf, JOINT_VEL / dq_ds if dq_ds > 1e-9 else math.inf)
    a = min(acc / dx_ds if dx_ds > 1e-9 else math.inf, JOINT_ACC / dq_ds if dq_ds > 1e-9 else math.inf)
    if not math.isfinite(v):
        return trapezoid(0.0, 1.0, 1.0)
    return trapezoid(1.0, v, a)


def _execute_joint_path(ctl: Controller, q_goal: np.ndarray, path: np.ndarray, vel: float, acc: float,
                        T_goal: np.ndarray) -> None:
    profile = _joint_profile(ctl, path, vel, acc)
    duration = max(profile.duration, _ticks(ctl))
    ctl.move_joints(q_goal, duration, profile=lambda u: profile.position(u * duration))
    ctl.settle(q_goal, timeout=1.5)
    _arrived(ctl, T_goal, "arrived")


def _arrived(ctl: Controller, T_goal: np.ndarray, how: str) -> None:
    """End a motion: success if the TCP is within POS_TOL / ROT_TOL of ``T_goal`` (4, 4)."""
    T = ctl.tcp_matrix()
    pe = float(np.linalg.norm(T[:3, 3] - T_goal[:3, 3]))
    re = float(np.linalg.norm(rotation_error(T_goal[:3, :3], T[:3, :3])))
    if pe > POS_TOL or re > ROT_TOL:
        raise _fail(f"did not arrive: {pe * 1000:.1f} mm, {math.degrees(re):.2f} deg from the goal",
                    pos_error=pe, rot_error=re)
    raise _ok(f"{how} ({pe * 1000:.2f} mm)", pos_error=pe, rot_error=re)


def _plan_to(ctl: Controller, T_goal: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """The first collision-free IK solution and its path to ``T_goal``, or a reason for none."""
    candidates = _ik_candidates(ctl, T_goal)
    if not candidates:
        return None, None, "unreachable: no IK solution"
    collisions = []
    for q in candidates:
        path = ctl.interpolate(ctl.q_cmd, q)
        hits = ctl.path_contacts(path)
        if not hits:
            return q, path, ""
        collisions.append(f"{hits[0]} at {100 * hits[0].index / max(len(path) - 1, 1):.0f} %")
    return None, None, f"every path collides ({len(candidates)} IK solutions): " + "; ".join(collisions[:3])


def move_to_point(ctl: Controller, goal: Sequence[float], vel: float = 0.25, acc: float = 0.5,
                  path: Sequence[Sequence[float]] | None = None, *, name: str | None = None) -> SkillResult:
    """Collision-checked joint-space motion of the TCP to ``goal`` (7,) (world); along the joint
    waypoints ``path`` (K, 6) (a planned path, e.g. by :mod:`nrp.shadow.planner`) when given."""
    params = {"goal": goal, "vel": vel, "acc": acc} | ({} if path is None else {"path": path})

    def body() -> None:
        T_goal = R.pose_to_matrix(np.asarray(goal, float))
        if path is not None:
            _follow_planned_path(ctl, np.asarray(path, float), vel, acc, T_goal)
        q, line, why = _plan_to(ctl, T_goal)
        if q is None:
            raise _fail(why)
        _execute_joint_path(ctl, q, line, vel, acc, T_goal)

    return _run(ctl, "move_to_point", name, params, body)


def _densify(waypoints: np.ndarray, max_step: float = 0.005) -> np.ndarray:
    """(M, 6) the polyline through joint waypoints (K, 6), joints moving <= ``max_step`` rad per sample."""
    out = [waypoints[:1]]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        n = max(1, int(math.ceil(np.max(np.abs(b - a)) / max_step)))
        out.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return np.concatenate(out)


def _follow_planned_path(ctl: Controller, waypoints: np.ndarray, vel: float, acc: float, T_goal: np.ndarray) -> None:
    """Follow joint waypoints (K, 6) from the current joint targets to ``T_goal``: checked (shape,
    start, end, contacts along the densified path), then time-scaled by a trapezoid in path
    length with peak TCP speed ``vel`` / acceleration ``acc`` and joint speed <= :data:`JOINT_VEL`."""
    if waypoints.ndim != 2 or waypoints.shape[1] != 6 or len(waypoints) < 2:
        raise _fail(f"path: expected (K >= 2, 6) joint waypoints, got shape {waypoints.shape}")
    gap = float(np.max(np.abs(waypoints[0] - ctl.q_cmd)))
    if gap > 0.01:
        raise _fail(f"path: starts {gap:.3f} rad away from the current configuration")
    T_end = ctl.fk(waypoints[-1])
    miss = float(np.linalg.norm(T_end[:3, 3] - T_goal[:3, 3]))
    turn = float(np.linalg.norm(rotation_error(T_goal[:3, :3], T_end[:3, :3])))
    if miss > POS_TOL or turn > ROT_TOL:
        raise _fail(f"path: ends {miss * 1000:.1f} mm, {math.degrees(turn):.2f} deg from the goal")
    dense = _densify(np.vstack([ctl.q_cmd, waypoints[1:]]))
    hits = ctl.path_contacts(dense)
    if hits:
        raise _fail(f"the path collides: {hits[0]} at {100 * hits[0].index / (len(dense) - 1):.0f} %")
    # time scaling over the joint-space arc length u in [0, 1]
    steps = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(steps)])
    u /= max(u[-1], 1e-12)
    pts = np.array([ctl.fk(q)[:3, 3] for q in dense[:: max(1, len(dense) // 200)]])
    sub = u[:: max(1, len(dense) // 200)]
    with np.errstate(divide="ignore", invalid="ignore"):
        dx_du = np.nanmax(np.linalg.norm(np.diff(pts, axis=0), axis=1) / np.diff(sub)) if len(sub) > 1 else 0.0
        dq_du = np.nanmax(np.max(np.abs(np.diff(dense, axis=0)), axis=1) / np.diff(u))
    v = min(vel / dx_du if dx_du > 1e-9 else math.inf, JOINT_VEL / dq_du if dq_du > 1e-9 else math.inf)
    a = min(acc / dx_du if dx_du > 1e-9 else math.inf, JOINT_ACC / dq_du if dq_du > 1e-9 else math.inf)
    profile = trapezoid(1.0, v, a) if math.isfinite(v) else trapezoid(0.0, 1.0, 1.0)
    tick, t = _ticks(ctl), 0.0
    q_prev = ctl.q_cmd.copy()
    while t < profile.duration:
        t += tick
        s = profile.position(t)
        q = np.array([np.interp(s, u, dense[:, j]) for j in range(6)])
        ctl.set_arm_target(q, (q - q_prev) / tick)
        q_prev = q
        ctl.step(ctl.control_steps)
    q_goal = dense[-1]
    ctl.set_arm_target(q_goal)
    ctl.settle(q_goal, timeout=1.5, tol=2e-4, vel_tol=0.005)      # a planned goal: settle to ~0.1 mm
    _arrived(ctl, T_goal, "arrived along the planned path")


def _box_samples(center: np.ndarray, extents: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 4, 4) poses: the centre, then uniform in the box (its axes = the centre's)."""
    T = R.pose_to_matrix(center)
    out = np.repeat(T[None], n, axis=0)
    if n > 1:
        offsets = (rng.random((n - 1, 3)) - 0.5) * extents
        out[1:, :3, 3] += offsets @ T[:3, :3].T
    return out


def move_to_region(ctl: Controller, center: Sequence[float], extents: Sequence[float] = (0.05, 0.05, 0.05),
                   vel: float = 0.25, acc: float = 0.5, attempts: int = 50, *, name: str | None = None) -> SkillResult:
    """Joint-space motion to the first reachable, collision-free pose sampled in a box."""
    params = {"center": center, "extents": extents, "vel": vel, "acc": acc, "attempts": attempts}

    def body() -> None:
        rng = np.random.default_rng(zlib.crc32((name or "move_to_region").encode()) ^ ctl.seed)
        goals = _box_samples(np.asarray(center, float), np.asarray(extents, float), int(attempts), rng)
        qs, ok = _batched_ik(ctl, goals, np.repeat(ctl.q_cmd[None], len(goals), axis=0))
        reachable = 0
        for i in np.flatnonzero(ok):
            q = _wrap_near(qs[i], ctl.q_cmd, ctl.q_lower, ctl.q_upper)
            q, converged = ctl.solve_ik(goals[i], q)
            if not converged:
                continue
            reachable += 1
            path = ctl.interpolate(ctl.q_cmd, q)
            if not ctl.path_contacts(path):
                _execute_joint_path(ctl, q, path, vel, acc, goals[i])
        raise _fail(f"no reachable collision-free pose among {attempts} samples ({reachable} reachable)")

    return _run(ctl, "move_to_region", name, params, body)


# --------------------------------------------------------------------------- Cartesian motion


def _interpolated(T0: np.ndarray, T1: np.ndarray) -> tuple[Callable[[float], np.ndarray], float]:
    """The straight-line pose path ``u -> (4, 4)`` (u in [0, 1]) from ``T0`` to ``T1`` and its length."""
    dp = T1[:3, 3] - T0[:3, 3]
    dr = rotation_error(T1[:3, :3], T0[:3, :3])

    def at(u: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rotvec_matrix(u * dr) @ T0[:3, :3]
        T[:3, 3] = T0[:3, 3] + u * dp
        return T

    return at, max(float(np.linalg.norm(dp)), float(np.linalg.norm(dr)) * ROT_LENGTH)


def _follow_kinematically(ctl: Controller, at: Callable[[float], np.ndarray], length: float,
                          resolution: float = 0.002) -> np.ndarray:
    """Joint path (N, 6) along the pose path ``at`` by differential IK; raises a failure if it
    leaves the reachable space (error > 1 mm or a joint jump > 0.3 rad between samples)."""
    n = max(2, int(math.ceil(length / resolution)) + 1)
    q = ctl.q_cmd.copy()
    path = [q]
    for i in range(1, n):
        u = i / (n - 1)
        q_new, pe, re = ctl.ik_step(at(u), q, iterations=5, damping=1e-4, max_step=0.3)
        if pe > 1e-3 or re > 1e-2:
            raise _fail(f"unreachable: the line leaves the workspace at {100 * u:.0f} % "
                        f"({pe * 1000:.1f} mm IK error)")
        if np.max(np.abs(q_new - q)) > 0.3:
            raise _fail(f"unreachable: singular configuration at {100 * u:.0f} % of the line")
        q = q_new
        path.append(q)
    return np.array(path)


def move_linear(ctl: Controller, goal: Sequence[float], vel: float = 0.1, acc: float = 0.25, *,
                name: str | None = None) -> SkillResult:
    """Straight-line Cartesian motion of the TCP to ``goal`` (7,) (world), trapezoidal profile."""
    def body() -> None:
        T0, T1 = ctl.fk(ctl.q_cmd), R.pose_to_matrix(np.asarray(goal, float))
        at, length = _interpolated(T0, T1)
        path = _follow_kinematically(ctl, at, length)
        hits = ctl.path_contacts(path)
        if hits:
            raise _fail(f"the line collides: {hits[0]} at {100 * hits[0].index / (len(path) - 1):.0f} %")
        profile = trapezoid(length, vel, acc)
        tick, t = _ticks(ctl), 0.0
        while t < profile.duration:
            t += tick
            ctl.track(at(profile.position(t) / length if length > 0 else 1.0))
        for _ in range(5):
            ctl.track(T1, iterations=5)
        ctl.settle(timeout=1.0)
        T = ctl.tcp_matrix()
        pe = float(np.linalg.norm(T[:3, 3] - T1[:3, 3]))
        re = float(np.linalg.norm(rotation_error(T1[:3, :3], T[:3, :3])))
        if pe > POS_TOL or re > ROT_TOL:
            raise _fail(f"did not arrive: {pe * 1000:.1f} mm, {math.degrees(re):.2f} deg from the goal",
                        pos_error=pe, rot_error=re)
        raise _ok(f"arrived ({pe * 1000:.2f} mm)", pos_error=pe, rot_error=re)

    return _run(ctl, "move_linear", name, {"goal": goal, "vel": vel, "acc": acc}, body)


def _relative_start(ctl: Controller, tcp_vector: Sequence[float], what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start a motion along a TCP-frame vector: tare the F/T sensor, then ``(T0 (4, 4) commanded
    TCP pose, p_start (3,) measured TCP position, the unit vector (3,) in the world frame)``."""
    direction = _unit(tcp_vector, what)
    ctl.tare()
    T0 = ctl.fk(ctl.q_cmd)
    return T0, ctl.tcp_matrix()[:3, 3], T0[:3, :3] @ direction


def _offset(T0: np.ndarray, dp: np.ndarray) -> np.ndarray:
    T = T0.copy()
    T[:3, 3] = T0[:3, 3] + dp
    return T


def move_linear_relative_contact(ctl: Controller, direction: Sequence[float] = (0.0, 0.0, 1.0),
                                 max_distance: float = 0.05, force_threshold: float = 5.0, vel: float = 0.01,
                                 acc: float = 0.1, *, name: str | None = None) -> SkillResult:
    """Linear motion along ``direction`` (TCP frame) until the force along it reaches
    ``force_threshold`` (success) or ``max_distance`` has passed (failure)."""
    params = {"direction": direction, "max_distance": max_distance, "force_threshold": force_threshold,
              "vel": vel, "acc": acc}

    def body() -> None:
        T0, p_start, d = _relative_start(ctl, direction, "direction")
        profile = trapezoid(max_distance, vel, acc)
        tick, t = _ticks(ctl), 0.0
        end = profile.duration + 0.3          # a little time for the arm to catch up at the end
        while t < end:
            t += tick
            T = _offset(T0, profile.position(t) * d)
            ctl.track(T)
            force = float(ctl.world_force() @ d)
            if force >= force_threshold:
                travelled = float((ctl.tcp_matrix()[:3, 3] - p_start) @ d)
                ctl.press(force_threshold * d)       # stop, keeping the threshold force
                ctl.hold(0.05)
                raise _ok(f"contact at {force:.1f} N after {travelled * 1000:.1f} mm", force=force,
                          distance=travelled)
        travelled = float((ctl.tcp_matrix()[:3, 3] - p_start) @ d)
        raise _fail(f"no contact within {max_distance * 1000:.0f} mm", distance=travelled,
                    force=float(ctl.world_force() @ d))

    return _run(ctl, "move_linear_relative_contact", name, params, body)


def spiral_points(extents_x: float, extents_y: float, path_increment: float,
                  resolution: float = 2e-4) -> tuple[np.ndarray, np.ndarray]:
    """The Archimedean spiral of a search: ``(points (N, 2), arc length (N,))``.

    Radius grows by ``path_increment`` per turn up to ``max(extents) / 2``; x and y are then
    scaled to the half extents (an elliptic spiral when they differ). Points are spaced at
    about ``resolution`` metres.

    >>> pts, s = spiral_points(0.006, 0.006, 0.0005)
    >>> round(float(np.abs(pts).max()), 4), round(float(s[-1]), 3)
    (0.003, 0.057)
    """
    r_max = max(extents_x, extents_y) / 2
    theta_max = 2 * math.pi * r_max / path_increment
    # dense in theta, then resampled by arc length
    theta = np.linspace(0.0, theta_max, max(200, int(theta_max * r_max / resolution * 2) + 2))
    rho = theta / theta_max
    pts = np.stack([rho * np.cos(theta) * extents_x / 2, rho * np.sin(theta) * extents_y / 2], axis=1)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return pts, s


def spiral_search_relative(ctl: Controller, min_force: float = 3.0, max_force: float = 25.0,
                           min_depth: float = 0.002, max_depth: float = 0.01, extents_x: float = 0.005,
                           extents_y: float = 0.005, path_increment: float = 0.0005, vel: float = 0.01,
                           acc: float = 0.1, *, name: str | None = None) -> SkillResult:
    """Force-controlled Archimedean spiral search in the TCP's x-y plane (see the module docs)."""
    params = {"min_force": min_force, "max_force": max_force, "min_depth": min_depth, "max_depth": max_depth,
              "extents_x": extents_x, "extents_y": extents_y, "path_increment": path_increment, "vel": vel,
              "acc": acc}

    def body() -> None:
        ctl.tare()
        f_goal = min(min_force + 0.25 * (max_force - min_force), 1.5 * min_force)
        v_max = max(vel, 0.005)                 # speed of the admittance along z
        gain = v_max / max(f_goal, 1.0)         # m/s per N
        T0 = ctl.fk(ctl.q_cmd)
        ex, ey, ez = T0[:3, 0], T0[:3, 1], T0[:3, 2]
        tick = _ticks(ctl)
        z_cmd = 0.0

        def push(f_z: float) -> None:
            nonlocal z_cmd
            z_cmd += float(np.clip(gain * (f_goal - f_z), -v_max, v_max)) * tick

        # 1. press until the force reaches min_force
        p_first = ctl.tcp_matrix()[:3, 3]
        for _ in range(int(5.0 / tick)):
            f_z = float(ctl.wrench()[2])
            if f_z >= min_force:
                break
            if (ctl.tcp_matrix()[:3, 3] - p_first) @ ez > max_depth:
                raise _fail(f"no surface to search on within {max_depth * 1000:.0f} mm", force=f_z)
            push(f_z)
            ctl.track(_offset(T0, z_cmd * ez))
        else:
            raise _fail("could not build up the pressing force", force=float(ctl.wrench()[2]))
        p_ref = ctl.tcp_matrix()[:3, 3]
        # 2. the spiral
        pts, s = spiral_points(extents_x, extents_y, path_increment)
        profile = trapezoid(float(s[-1]), vel, acc)
        t, peak = 0.0, 0.0
        while True:
            t += tick
            f_z = float(ctl.wrench()[2])
            peak = max(peak, f_z)
            depth = float((ctl.tcp_matrix()[:3, 3] - p_ref) @ ez)
            if f_z > max_force:
                raise _fail(f"force {f_z:.1f} N exceeds max_force", force=f_z, depth=depth)
            if depth > max_depth:
                raise _fail(f"dropped {depth * 1000:.1f} mm, deeper than max_depth", depth=depth, force=f_z)
            if depth > min_depth:
                ctl.hold(0.02)
                lateral = ctl.tcp_matrix()[:3, 3] - p_ref
                raise _ok(f"dropped {depth * 1000:.1f} mm at {1000 * (lateral @ ex):.1f}, "
                          f"{1000 * (lateral @ ey):.1f} mm", depth=depth, force=f_z, peak_force=peak,
                          x=float(lateral @ ex), y=float(lateral @ ey))
            if t > profile.duration + 0.2:
                raise _fail("spiral finished without a drop", depth=depth, force=f_z, peak_force=peak)
            push(f_z)
            arc = profile.position(t)
            x = float(np.interp(arc, s, pts[:, 0]))
            y = float(np.interp(arc, s, pts[:, 1]))
            ctl.track(_offset(T0, x * ex + y * ey + z_cmd * ez))

    return _run(ctl, "spiral_search_relative", name, params, body)


def insert(ctl: Controller, axis: Sequence[float] = (0.0, 0.0, 1.0), distance: float = 0.02,
           max_force: float = 20.0, vel: float = 0.01, acc: float = 0.1, *, name: str | None = None) -> SkillResult:
    """Compliant motion ``distance`` along ``axis`` (TCP frame); fails above ``max_force``."""
    params = {"axis": axis, "distance": distance, "max_force": max_force, "vel": vel, "acc": acc}

    def body() -> None:
        T0, p_start, a = _relative_start(ctl, axis, "axis")
        profile = trapezoid(distance, vel, acc)
        tick, t = _ticks(ctl), 0.0
        lateral = np.zeros(3)
        gain = INSERT_GAIN
        peak = 0.0
        while t < profile.duration + 0.3:
            t += tick
            f = ctl.world_force()
            magnitude = float(np.linalg.norm(f))
            peak = max(peak, magnitude)
            if magnitude > max_force:
                done = float((ctl.tcp_matrix()[:3, 3] - p_start) @ a)
                raise _fail(f"force {magnitude:.1f} N exceeds max_force after {done * 1000:.1f} mm",
                            force=magnitude, distance=done)
            f_lat = f - (f @ a) * a
            lateral -= gain * f_lat * tick      # yield: move against the force the tool exerts
            n = float(np.linalg.norm(lateral))
            if n > 0.01:
                lateral *= 0.01 / n
            ctl.track(_offset(T0, profile.position(t) * a + lateral))
        done = float((ctl.tcp_matrix()[:3, 3] - p_start) @ a)
        if done < distance - POS_TOL:
            raise _fail(f"stopped {1000 * (distance - done):.1f} mm short", distance=done, peak_force=peak)
        raise _ok(f"inserted {done * 1000:.1f} mm (peak force {peak:.1f} N)", distance=done, peak_force=peak,
                  lateral=float(np.linalg.norm(lateral)))

    return _run(ctl, "insert", name, params, body)


# --------------------------------------------------------------------------- gripper


def _wait_gripper(ctl: Controller, target: float | None = None, timeout: float = 2.0) -> None:
    """Step until the fingers reached ``target`` width or stopped moving (after 0.1 s)."""
    tick = _ticks(ctl)
    t = 0.0
    while t < timeout:
        ctl.step(ctl.control_steps)
        t += tick
        if target is not None and abs(ctl.gripper_opening() - target) < GRIP_TOL * 0.25:
            return
        if t > 0.1 and abs(ctl.gripper_speed()) < 1e-3:
            return


def grasp(ctl: Controller, width: float = 0.0, force: float = 20.0, *, name: str | None = None) -> SkillResult:
    """Close with the pad force limited to ``force`` N until the fingers hold an object."""
    def body() -> None:
        ctl.set_grip_force(force)
        ctl.set_gripper(0.0)
        _wait_gripper(ctl)
        ctl.hold(0.15)                       # let the squeeze build up
        opening = ctl.gripper_opening()
        held = ctl.between_pads()
        if opening < GRIP_TOL:
            ctl.held = None
            raise _fail("closed fully: nothing between the pads", opening=opening)
        if held is None:
            ctl.held = None
            raise _fail(f"stopped at {opening * 1000:.1f} mm but no object touches both fingers", opening=opening)
        ctl.held = held
        raise _ok(f"holding {ctl.model.body(held).name} at {opening * 1000:.1f} mm (expected {width * 1000:.1f})",
                  opening=opening)

    return _run(ctl, "grasp", name, {"width": width, "force": force}, body)


def close_gripper(ctl: Controller, width: float = 0.0, force: float = 20.0, *,
                  name: str | None = None) -> SkillResult:
    """Close to ``width`` with the pad force limited to ``force`` N."""
    def body() -> None:
        ctl.set_grip_force(force)
        ctl.set_gripper(width)
        _wait_gripper(ctl, width)
        ctl.hold(0.1)
        opening = ctl.gripper_opening()
        held = ctl.between_pads()
        if held is not None and opening > width + GRIP_TOL:
            ctl.held = held
            raise _ok(f"stopped by {ctl.model.body(held).name} at {opening * 1000:.1f} mm (now held)",
                      opening=opening)
        if abs(opening - width) <= GRIP_TOL:
            ctl.held = held
            raise _ok(f"closed to {opening * 1000:.1f} mm", opening=opening)
        raise _fail(f"blocked at {opening * 1000:.1f} mm (commanded {width * 1000:.1f})", opening=opening)

    return _run(ctl, "close_gripper", name, {"width": width, "force": force}, body)


def _open(ctl: Controller, width: float, release: bool) -> None:
    ctl.set_grip_force(None)
    ctl.set_gripper(width)
    _wait_gripper(ctl, width)
    tick, t = _ticks(ctl), 0.0
    while abs(ctl.gripper_opening() - width) > GRIP_TOL and t < 1.5:
        ctl.step(ctl.control_steps)
        t += tick
    opening = ctl.gripper_opening()
    still = ctl.between_pads()
    ctl.held = still
    if abs(opening - width) > GRIP_TOL:
        raise _fail(f"blocked at {opening * 1000:.1f} mm (commanded {width * 1000:.1f})", opening=opening)
    if release and still is not None:
        raise _fail(f"{ctl.model.body(still).name} still touches both fingers", opening=opening)
    raise _ok(f"opened to {opening * 1000:.1f} mm", opening=opening)


def release(ctl: Controller, width: float = 0.085, *, name: str | None = None) -> SkillResult:
    """Open to ``width`` and let go of the held object."""
    return _run(ctl, "release", name, {"width": width}, lambda: _open(ctl, width, True))


def open_gripper(ctl: Controller, width: float = 0.085, *, name: str | None = None) -> SkillResult:
    """Open to ``width``."""
    return _run(ctl, "open_gripper", name, {"width": width}, lambda: _open(ctl, width, False))


# --------------------------------------------------------------------------- dispatch


#: The skill functions by skill type; their parameters are those of :data:`nrp.formats.skill_types.SKILL_TYPES`.
SKILLS: Mapping[str, Callable[..., SkillResult]] = {
    "move_to_point": move_to_point,
    "move_linear": move_linear,
    "move_linear_relative_contact": move_linear_relative_contact,
    "spiral_search_relative": spiral_search_relative,
    "insert": insert,
    "grasp": grasp,
    "release": release,
    "open_gripper": open_gripper,
    "close_gripper": close_gripper,
    "move_to_region": move_to_region,
}


def skill_parameters(skill_type: str) -> tuple[str, ...]:
    """The parameter names of a skill function (without ``ctl`` and ``name``)."""
    sig = inspect.signature(SKILLS[skill_type])
    return tuple(p for p in sig.parameters if p not in ("ctl", "name"))


def execute_skill(ctl: Controller, skill) -> SkillResult:
    """Execute a :class:`nrp.formats.program.Skill` (its type's function with its parameter values)."""
    if skill.type not in SKILLS:
        raise ValueError(f"no simulation of skill type {skill.type!r}")
    values = {k: p.value for k, p in skill.params.items()}
    return SKILLS[skill.type](ctl, **values, name=skill.name)
