"""Joint-space motions: ``move_to_point`` (IK, collision-checked joint paths, or a planned path) and
``move_to_region``; the skills themselves are described in :mod:`nrp.sim.skills`."""
from __future__ import annotations

import math
import zlib
from typing import Sequence

import numpy as np

from nrp.sim import robot as R
from nrp.sim.control import Controller, Trapezoid, trapezoid
from nrp.sim.geometry import rotation_error
from nrp.sim.kinematics import shared_kinematics
from nrp.sim.skills.outcome import (JOINT_ACC, JOINT_VEL, POS_TOL, ROT_TOL, SkillResult, arrived, control_period, fail,
                                    run_skill)


def _batched_ik(ctl: Controller, targets: np.ndarray, q0s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """IK of world TCP targets (B, 4, 4) from references (B, 6): ``(q (B, 6), success (B,))``."""
    local = np.einsum("ij,bjk->bik", np.linalg.inv(ctl.mount), targets)
    res = shared_kinematics().ik(local, seeds=8, q0=q0s, max_iters=100)
    return res.q, res.success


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
    for q in shared_kinematics().ik_solutions(np.linalg.inv(ctl.mount) @ T_goal, q_now, extra):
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
    duration = max(profile.duration, control_period(ctl))
    ctl.move_joints(q_goal, duration, profile=lambda u: profile.position(u * duration))
    ctl.settle(q_goal, timeout=1.5)
    arrived(ctl, T_goal, "arrived")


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
            raise fail(why)
        _execute_joint_path(ctl, q, line, vel, acc, T_goal)

    return run_skill(ctl, "move_to_point", name, params, body)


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
        raise fail(f"path: expected (K >= 2, 6) joint waypoints, got shape {waypoints.shape}")
    gap = float(np.max(np.abs(waypoints[0] - ctl.q_cmd)))
    if gap > 0.01:
        raise fail(f"path: starts {gap:.3f} rad away from the current configuration")
    T_end = ctl.fk(waypoints[-1])
    miss = float(np.linalg.norm(T_end[:3, 3] - T_goal[:3, 3]))
    turn = float(np.linalg.norm(rotation_error(T_goal[:3, :3], T_end[:3, :3])))
    if miss > POS_TOL or turn > ROT_TOL:
        raise fail(f"path: ends {miss * 1000:.1f} mm, {math.degrees(turn):.2f} deg from the goal")
    dense = _densify(np.vstack([ctl.q_cmd, waypoints[1:]]))
    hits = ctl.path_contacts(dense)
    if hits:
        raise fail(f"the path collides: {hits[0]} at {100 * hits[0].index / (len(dense) - 1):.0f} %")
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
    tick, t = control_period(ctl), 0.0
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
    arrived(ctl, T_goal, "arrived along the planned path")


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
        raise fail(f"no reachable collision-free pose among {attempts} samples ({reachable} reachable)")

    return run_skill(ctl, "move_to_region", name, params, body)
