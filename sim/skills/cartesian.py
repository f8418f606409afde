"""Cartesian motions: ``move_linear``, the contact move ``move_linear_relative_contact``, the spiral
search ``spiral_search_relative`` and ``insert``; described in :mod:`nrp.sim.skills`."""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from nrp.sim import robot as R
from nrp.sim.control import Controller, trapezoid
from nrp.sim.geometry import rotation_error, rotvec_matrix
from nrp.sim.skills.outcome import (INSERT_GAIN, POS_TOL, ROT_LENGTH, SkillResult, arrived, control_period, fail,
                                    run_skill, succeed, unit_vector)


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
            raise fail(f"unreachable: the line leaves the workspace at {100 * u:.0f} % "
                        f"({pe * 1000:.1f} mm IK error)")
        if np.max(np.abs(q_new - q)) > 0.3:
            raise fail(f"unreachable: singular configuration at {100 * u:.0f} % of the line")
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
            raise fail(f"the line collides: {hits[0]} at {100 * hits[0].index / (len(path) - 1):.0f} %")
        profile = trapezoid(length, vel, acc)
        tick, t = control_period(ctl), 0.0
        while t < profile.duration:
            t += tick
            ctl.track(at(profile.position(t) / length if length > 0 else 1.0))
        for _ in range(5):
            ctl.track(T1, iterations=5)
        ctl.settle(timeout=1.0)
        arrived(ctl, T1, "arrived")

    return run_skill(ctl, "move_linear", name, {"goal": goal, "vel": vel, "acc": acc}, body)


def _relative_start(ctl: Controller, tcp_vector: Sequence[float], what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start a motion along a TCP-frame vector: tare the F/T sensor, then ``(T0 (4, 4) commanded
    TCP pose, p_start (3,) measured TCP position, the unit vector (3,) in the world frame)``."""
    direction = unit_vector(tcp_vector, what)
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
        tick, t = control_period(ctl), 0.0
        end = profile.duration + 0.3          # a little time for the arm to catch up at the end
        T = T0.copy()
        dx, dy, dz = d.tolist()
        while t < end:
            t += tick
            s = profile.position(t)
            T[:3, 3] = T0[:3, 3] + (s * dx, s * dy, s * dz)
            ctl.track(T)
            fx, fy, fz = ctl.world_force().tolist()
            force = fx * dx + fy * dy + fz * dz
            if force >= force_threshold:
                travelled = float((ctl.tcp_matrix()[:3, 3] - p_start) @ d)
                ctl.press(force_threshold * d)       # stop, keeping the threshold force
                ctl.hold(0.05)
                raise succeed(f"contact at {force:.1f} N after {travelled * 1000:.1f} mm", force=force,
                          distance=travelled)
        travelled = float((ctl.tcp_matrix()[:3, 3] - p_start) @ d)
        raise fail(f"no contact within {max_distance * 1000:.0f} mm", distance=travelled,
                    force=float(ctl.world_force() @ d))

    return run_skill(ctl, "move_linear_relative_contact", name, params, body)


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
        tick = control_period(ctl)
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
                raise fail(f"no surface to search on within {max_depth * 1000:.0f} mm", force=f_z)
            push(f_z)
            ctl.track(_offset(T0, z_cmd * ez))
        else:
            raise fail("could not build up the pressing force", force=float(ctl.wrench()[2]))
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
                raise fail(f"force {f_z:.1f} N exceeds max_force", force=f_z, depth=depth)
            if depth > max_depth:
                raise fail(f"dropped {depth * 1000:.1f} mm, deeper than max_depth", depth=depth, force=f_z)
            if depth > min_depth:
                ctl.hold(0.02)
                lateral = ctl.tcp_matrix()[:3, 3] - p_ref
                raise succeed(f"dropped {depth * 1000:.1f} mm at {1000 * (lateral @ ex):.1f}, "
                          f"{1000 * (lateral @ ey):.1f} mm", depth=depth, force=f_z, peak_force=peak,
                          x=float(lateral @ ex), y=float(lateral @ ey))
            if t > profile.duration + 0.2:
                raise fail("spiral finished without a drop", depth=depth, force=f_z, peak_force=peak)
            push(f_z)
            arc = profile.position(t)
            x = float(np.interp(arc, s, pts[:, 0]))
            y = float(np.interp(arc, s, pts[:, 1]))
            ctl.track(_offset(T0, x * ex + y * ey + z_cmd * ez))

    return run_skill(ctl, "spiral_search_relative", name, params, body)


def insert(ctl: Controller, axis: Sequence[float] = (0.0, 0.0, 1.0), distance: float = 0.02,
           max_force: float = 20.0, vel: float = 0.01, acc: float = 0.1, *, name: str | None = None) -> SkillResult:
    """Compliant motion ``distance`` along ``axis`` (TCP frame); fails above ``max_force``."""
    params = {"axis": axis, "distance": distance, "max_force": max_force, "vel": vel, "acc": acc}

    def body() -> None:
        T0, p_start, a = _relative_start(ctl, axis, "axis")
        profile = trapezoid(distance, vel, acc)
        tick, t = control_period(ctl), 0.0
        ax, ay, az = a.tolist()
        ox, oy, oz = T0[:3, 3].tolist()
        lx = ly = lz = 0.0                      # the lateral offset (world)
        gain = INSERT_GAIN
        peak = 0.0
        T = T0.copy()                           # the commanded pose (T0 moved along the axis and sideways)
        while t < profile.duration + 0.3:       # one control tick per pass: plain floats, no arrays made
            t += tick
            fx, fy, fz = ctl.world_force().tolist()
            magnitude = math.sqrt(fx * fx + fy * fy + fz * fz)
            peak = max(peak, magnitude)
            if magnitude > max_force:
                done = float((ctl.tcp_matrix()[:3, 3] - p_start) @ a)
                raise fail(f"force {magnitude:.1f} N exceeds max_force after {done * 1000:.1f} mm",
                            force=magnitude, distance=done)
            along = fx * ax + fy * ay + fz * az   # yield: move against the lateral force the tool exerts
            lx -= gain * (fx - along * ax) * tick
            ly -= gain * (fy - along * ay) * tick
            lz -= gain * (fz - along * az) * tick
            n = math.sqrt(lx * lx + ly * ly + lz * lz)
            if n > 0.01:
                shrink = 0.01 / n
                lx, ly, lz = lx * shrink, ly * shrink, lz * shrink
            s = profile.position(t)
            T[:3, 3] = (ox + (s * ax + lx), oy + (s * ay + ly), oz + (s * az + lz))
            ctl.track(T)
        done = float((ctl.tcp_matrix()[:3, 3] - p_start) @ a)
        if done < distance - POS_TOL:
            raise fail(f"stopped {1000 * (distance - done):.1f} mm short", distance=done, peak_force=peak)
        raise succeed(f"inserted {done * 1000:.1f} mm (peak force {peak:.1f} N)", distance=done, peak_force=peak,
                  lateral=math.sqrt(lx * lx + ly * ly + lz * lz))

    return run_skill(ctl, "insert", name, params, body)
