"""Differentiable priors: the planned trajectory of a skill, batched, as a torch graph.

Primitive planners (all batched over ``B``, differentiable in their tensor arguments):

* :func:`trapezoid_progress` -- distance along a path after ``t = k dt`` seconds of a
  trapezoidal velocity profile (the one :func:`nrp.sim.control.trapezoid` executes), and a soft
  EOS token that rises when the profile ends;
* :func:`archimedean_spiral` -- the spiral of :func:`nrp.sim.skills.spiral_points` (the seed's
  Listing 2.1, written as a fixed-size batched sampling that always terminates) with its arc
  length, and :func:`along` to resample any sampled path at arc-length positions;
* :func:`linear` (straight line + slerp), :func:`circular` (arc about an axis) and
  :func:`joint_space` (joint interpolation through the differentiable FK of
  :class:`nrp.shadow.kinematics.Kinematics`).

:data:`PRIORS` maps each skill type of :data:`nrp.formats.skill_types.SKILL_TYPES` to its prior
``prior(params, start, steps, dt) -> (B, L, 22)``: ``params`` maps parameter names to
tensors ((B,) for scalars, (B, 3) / (B, 7) for vectors and poses), ``start`` is the (B, 22)
state the skill starts in, the result a trajectory tensor (:mod:`nrp.shadow.tensors`) whose
success token is 1 (a plan assumes it works)::

    import torch
    from nrp.shadow.priors import PRIORS
    p = {"extents_x": torch.tensor([0.01]), "extents_y": torch.tensor([0.01]),
         "path_increment": torch.tensor([0.001]), "vel": torch.tensor([0.01]), "acc": torch.tensor([0.1]),
         "min_force": torch.tensor([3.0]), "max_force": torch.tensor([25.0]),
         "min_depth": torch.tensor([0.002]), "max_depth": torch.tensor([0.01])}
    trajectory = PRIORS["spiral_search_relative"](p, start, steps=300, dt=0.1)    # (1, 300, 22)
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping

import torch
from torch import Tensor

from nrp.shadow.kinematics import matrix_to_pose7, pose7_to_matrix, shared_kinematics
from nrp.shadow.rotations import quaternion_angle, sinc
from nrp.shadow.tensors import GRIPPER, JOINTS, POS, QUAT, WIDTH

__all__ = ["PRIORS", "ROT_LENGTH", "along", "along_spiral", "archimedean_spiral", "assemble", "circular", "joint_space",
           "linear", "mount_of", "quat_mul", "quat_rotate", "slerp", "spiral_arc", "spiral_points_at",
           "trapezoid_progress"]

Prior = Callable[[Mapping[str, Tensor], Tensor, int, float], Tensor]
ROT_LENGTH = 0.1            # metres of path per radian of rotation, as sim.skills.move_linear counts it
GRIPPER_SPEED = 0.15        # m/s of the 2F-85's fingers in the simulation (about 0.5 s for the full stroke)
_EPS = 1e-9


# --------------------------------------------------------------------------- quaternions (x, y, z, w)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of (..., 4) scalar-last quaternions."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack([aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw,
                        aw * bw - ax * bx - ay * by - az * bz], dim=-1)


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4) (broadcast)."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * torch.cross(u.expand_as(v), v, dim=-1)
    return v + w * t + torch.cross(u.expand_as(v), t, dim=-1)


def _axis_angle(axis: Tensor, angle: Tensor) -> Tensor:
    """(..., 4) quaternion of rotations by ``angle`` (...) about unit ``axis`` (..., 3)."""
    half = angle[..., None] / 2
    return torch.cat([axis * torch.sin(half), torch.cos(half)], dim=-1)


def slerp(q0: Tensor, q1: Tensor, u: Tensor) -> Tensor:
    """Spherical interpolation from ``q0`` (B, 4) to ``q1`` (B, 4) at fractions ``u`` (B, L): (B, L, 4).

    The angle between the quaternions is ``2 atan2(|q1 - q0|, |q1 + q0|)`` (no ``acos``) and the
    weights ``sin(a phi) / sin(phi) = a sinc(a phi) / sinc(phi)`` (:func:`nrp.shadow.rotations.sinc`), so
    values and gradients are exact and finite for equal quaternions too::

        q = slerp(q0, q1, torch.linspace(0, 1, 5)[None])        # (1, 5, 4), q[:, 0] = q0, q[:, -1] = q1
    """
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    phi = 2 * torch.atan2(torch.linalg.vector_norm(q1 - q0, dim=-1, keepdim=True),
                          torch.linalg.vector_norm(q1 + q0, dim=-1, keepdim=True))[:, None, :]   # (B, 1, 1), <= pi/2
    u = u[..., None]
    w0 = (1 - u) * sinc((1 - u) * phi) / sinc(phi)
    w1 = u * sinc(u * phi) / sinc(phi)
    q = w0 * q0[:, None] + w1 * q1[:, None]
    return q / q.norm(dim=-1, keepdim=True)


# --------------------------------------------------------------------------- time scaling


def trapezoid_progress(length: Tensor, vel: Tensor, acc: Tensor, steps: int, dt: float,
                       delay: float = 0.0) -> tuple[Tensor, Tensor]:
    """Distance travelled and a soft EOS token at ``t = k dt`` (k < ``steps``) of trapezoidal profiles.

    ``length``, ``vel``, ``acc``: (B,) path lengths and the speed and acceleration limits
    (triangular when ``vel`` is not reached). Returns ``(s (B, L), eos (B, L))``: ``s`` in
    ``[0, length]``; ``eos = sigmoid((t - duration - delay) / dt)`` rises from 0 to 1 within a
    step of the profile's end (``delay`` seconds after it), differentiable in the duration.

    >>> s, eos = trapezoid_progress(torch.tensor([0.1]), torch.tensor([0.05]), torch.tensor([0.1]), 40, 0.1)
    >>> round(float(s[0, 25]), 4), round(float(eos[0, 10]), 3), round(float(eos[0, 39]), 3)
    (0.1, 0.0, 1.0)
    """
    length = length.clamp(min=0.0)
    vel, acc = vel.clamp(min=_EPS), acc.clamp(min=_EPS)
    triangular = vel * vel / acc >= length
    peak = torch.where(triangular, torch.sqrt(length * acc + _EPS ** 2), vel)
    t_acc = peak / acc
    cruise = torch.where(triangular, torch.zeros_like(length), (length - vel * t_acc) / vel)
    duration = 2 * t_acc + cruise
    t = torch.arange(steps, dtype=length.dtype, device=length.device)[None, :] * dt
    T, ta, v, a, D = (x[:, None] for x in (length, t_acc, peak, acc, duration))
    rising = 0.5 * a * t * t
    cruising = 0.5 * a * ta * ta + v * (t - ta)
    left = (D - t).clamp(min=0.0)
    falling = T - 0.5 * a * left * left
    s = torch.where(t < ta, rising, torch.where(t < D - ta, cruising, falling))
    s = torch.minimum(s, T.expand_as(s))
    eos = torch.sigmoid((t - D - delay) / dt)
    return s, eos


# --------------------------------------------------------------------------- paths


def _spiral_samples(theta_max: Tensor, samples: int | None) -> int:
    """The sample count of :func:`archimedean_spiral` (its docs)."""
    if samples is not None:
        return samples
    turns = float((theta_max / (2 * math.pi)).max().detach()) if theta_max.numel() else 1.0
    return int(min(16384, max(256, math.ceil(128 * turns) + 1)))


def archimedean_spiral(extents_x: Tensor, extents_y: Tensor, path_increment: Tensor,
                       samples: int | None = None) -> tuple[Tensor, Tensor]:
    """Archimedean spirals in the x-y plane: ``(points (B, N, 2), arc length (B, N))``.

    The radius grows by ``path_increment`` per turn up to ``max(extents) / 2``; x and y are
    scaled to the half extents (as :func:`nrp.sim.skills.spiral_points`). Each spiral is sampled at
    ``N`` equal steps of its angle (default: 128 per turn of the spiral with the most turns, at
    least 256, at most 16384), so the loop the seed's Listing 2.1 runs is a fixed-size tensor
    operation that always terminates; gradients flow to all three parameters.
    (:func:`spiral_search_prior` uses the same spiral through :func:`spiral_arc` and
    :func:`along_spiral`, which do not build the (B, N, 2) points.)
    """
    u, theta_max = _spiral_angles(extents_x, extents_y, path_increment, samples)
    points = spiral_points_at(u[None, :], theta_max, extents_x, extents_y)
    segment = torch.sqrt(((points[:, 1:] - points[:, :-1]) ** 2).sum(-1) + 1e-18)
    arc = torch.cat([torch.zeros_like(segment[:, :1]), torch.cumsum(segment, dim=1)], dim=1)
    return points, arc


def _spiral_angles(extents_x: Tensor, extents_y: Tensor, path_increment: Tensor,
                   samples: int | None) -> tuple[Tensor, Tensor]:
    """``(u (N,), theta_max (B,))``: the sampled fractions of the spiral's angle and its largest angle."""
    r_max = torch.maximum(extents_x, extents_y) / 2
    theta_max = 2 * math.pi * r_max / path_increment.clamp(min=_EPS)
    u = torch.linspace(0.0, 1.0, _spiral_samples(theta_max, samples), dtype=extents_x.dtype,
                       device=extents_x.device)
    return u, theta_max


def spiral_points_at(u: Tensor, theta_max: Tensor, extents_x: Tensor, extents_y: Tensor) -> Tensor:
    """(B, K, 2) points of :func:`archimedean_spiral`'s spirals at angle fractions ``u`` (B, K) or (1, K)."""
    theta = u * theta_max[:, None]
    return torch.stack([u * torch.cos(theta) * extents_x[:, None] / 2,
                        u * torch.sin(theta) * extents_y[:, None] / 2], dim=-1)


class _SpiralArc(torch.autograd.Function):
    """Arc lengths (B, N) of :func:`archimedean_spiral`'s polylines, with the backward pass
    written out: the samples' gradient is a reverse cumulative sum and three dot products per
    spiral, about a third of the full-size passes autograd makes through points and segments."""

    @staticmethod
    def forward(ctx: Any, u: Tensor, theta_max: Tensor, extents_x: Tensor, extents_y: Tensor) -> Tensor:
        theta = u[None, :] * theta_max[:, None]
        cu, su = u * torch.cos(theta), u * torch.sin(theta)                     # (B, N): x and y before scaling
        px, py = cu * (extents_x[:, None] / 2), su * (extents_y[:, None] / 2)     # halving is exact: the same values
        dx, dy = px[:, 1:] - px[:, :-1], py[:, 1:] - py[:, :-1]
        segment = (dx ** 2).add_(dy ** 2).add_(1e-18).sqrt_()
        arc = torch.cat([torch.zeros_like(segment[:, :1]), torch.cumsum(segment, dim=1)], dim=1)
        ctx.save_for_backward(u, cu, su, dx, dy, segment, extents_x, extents_y)
        return arc

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, d_arc: Tensor) -> tuple[Tensor | None, ...]:
        u, cu, su, dx, dy, segment, ex, ey = ctx.saved_tensors
        d_seg = torch.flip(torch.cumsum(torch.flip(d_arc[:, 1:], [1]), dim=1), [1])   # arc_j sums segments i < j
        d_seg /= segment
        qx, qy = d_seg * dx, d_seg * dy                                              # dL/d(dx), dL/d(dy)

        def dot(a: Tensor, b: Tensor) -> Tensor:
            return (a * b).sum(dim=1)               # (bmm as a batched dot product is slower at N ~ 10^4)

        def diff(v: Tensor) -> Tensor:
            return v[:, 1:] - v[:, :-1]

        d_ex = dot(qx, diff(cu)) / 2                                                # px = cu ex / 2
        d_ey = dot(qy, diff(su)) / 2
        # d px / d theta_max = -u su ex / 2, d py / d theta_max = u cu ey / 2
        d_theta = dot(qy, diff(u * cu)) * ey / 2 - dot(qx, diff(u * su)) * ex / 2
        return None, d_theta, d_ex, d_ey


def spiral_arc(extents_x: Tensor, extents_y: Tensor, path_increment: Tensor,
               samples: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """``(u (N,), theta_max (B,), arc (B, N))``: :func:`archimedean_spiral`'s samples as angle
    fractions, the spirals' largest angles and their arc lengths (equal to its ``arc``)."""
    u, theta_max = _spiral_angles(extents_x, extents_y, path_increment, samples)
    return u, theta_max, _SpiralArc.apply(u, theta_max, extents_x, extents_y)


def along_spiral(u: Tensor, theta_max: Tensor, extents_x: Tensor, extents_y: Tensor, arc: Tensor,
                 s: Tensor) -> Tensor:
    """:func:`along` the spirals of :func:`spiral_arc` (points (B, L, 2) at arc lengths ``s`` (B, L)),
    the two samples around each position evaluated where they are needed, not all N of them."""
    s = torch.minimum(s.clamp(min=0.0), arc[:, -1:])
    hi = torch.searchsorted(arc.detach().contiguous(), s.detach().contiguous()).clamp(1, arc.shape[1] - 1)
    lo = hi - 1
    a0, a1 = arc.gather(1, lo), arc.gather(1, hi)
    w = ((s - a0) / (a1 - a0).clamp(min=1e-12)).clamp(0.0, 1.0)[..., None]
    p0 = spiral_points_at(u[lo], theta_max, extents_x, extents_y)
    p1 = spiral_points_at(u[hi], theta_max, extents_x, extents_y)
    return p0 + w * (p1 - p0)


def along(points: Tensor, arc: Tensor, s: Tensor) -> Tensor:
    """Points (B, L, K) at arc-length positions ``s`` (B, L) of sampled paths ``points`` (B, N, K)
    with increasing arc lengths ``arc`` (B, N) (linear interpolation, clamped at the ends)."""
    s = torch.minimum(s.clamp(min=0.0), arc[:, -1:])
    hi = torch.searchsorted(arc.detach().contiguous(), s.detach().contiguous()).clamp(1, arc.shape[1] - 1)
    lo = hi - 1
    a0, a1 = arc.gather(1, lo), arc.gather(1, hi)
    w = ((s - a0) / (a1 - a0).clamp(min=1e-12)).clamp(0.0, 1.0)[..., None]
    K = points.shape[-1]
    p0 = points.gather(1, lo[..., None].expand(-1, -1, K))
    p1 = points.gather(1, hi[..., None].expand(-1, -1, K))
    return p0 + w * (p1 - p0)


def linear(start: Tensor, goal: Tensor, vel: Tensor, acc: Tensor, steps: int, dt: float) -> tuple[Tensor, Tensor]:
    """Straight line and slerp from ``start`` to ``goal`` poses (B, 7), trapezoidal in the path
    length (rotation counts :data:`ROT_LENGTH` m per rad): ``(poses (B, L, 7), eos (B, L))``."""
    dp = goal[:, :3] - start[:, :3]
    q0 = start[:, 3:] / start[:, 3:].norm(dim=-1, keepdim=True)
    q1 = goal[:, 3:] / goal[:, 3:].norm(dim=-1, keepdim=True)
    dist = torch.sqrt((dp * dp).sum(-1) + 1e-18)
    length = torch.maximum(dist, quaternion_angle(q0, q1) * ROT_LENGTH)
    s, eos = trapezoid_progress(length, vel, acc, steps, dt)
    u = s / length[:, None].clamp(min=1e-9)
    pos = start[:, None, :3] + u[..., None] * dp[:, None]
    return torch.cat([pos, slerp(q0, q1, u)], dim=-1), eos


def circular(start: Tensor, center: Tensor, axis: Tensor, angle: Tensor, vel: Tensor, acc: Tensor, steps: int,
             dt: float) -> tuple[Tensor, Tensor]:
    """An arc of ``angle`` (B,) rad about ``axis`` (B, 3) through ``center`` (B, 3) from ``start``
    (B, 7), the orientation turning along, trapezoidal in arc length: ``(poses (B, L, 7), eos (B, L))``."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    r = start[:, :3] - center
    r_perp = r - (r * axis).sum(-1, keepdim=True) * axis
    radius = torch.sqrt((r_perp * r_perp).sum(-1) + 1e-18)
    length = torch.maximum(radius * angle.abs(), angle.abs() * ROT_LENGTH)
    s, eos = trapezoid_progress(length, vel, acc, steps, dt)
    phi = angle[:, None] * s / length[:, None].clamp(min=1e-9)              # (B, L)
    rot = _axis_angle(axis[:, None].expand(-1, steps, -1), phi)             # (B, L, 4)
    pos = center[:, None] + quat_rotate(rot, r[:, None].expand(-1, steps, -1))
    quat = quat_mul(rot, start[:, None, 3:].expand(-1, steps, -1))
    return torch.cat([pos, quat], dim=-1), eos


def _fk(q: Tensor) -> Tensor:
    """(N, 4, 4) TCP poses in the mount frame of joint configurations (N, 6), in ``q``'s dtype."""
    kin = shared_kinematics()
    return kin.fk(q.to(kin.dtype)).to(q.dtype)


def _pose_matrix(pose: Tensor) -> Tensor:

    return pose7_to_matrix(pose)


def _matrix_pose(T: Tensor) -> Tensor:

    return matrix_to_pose7(T)


def mount_of(start: Tensor) -> Tensor:
    """(B, 4, 4) world pose of the robot's mount, from start states (B, 22) (TCP pose and joints)."""
    return _pose_matrix(start[:, 2:9]) @ torch.linalg.inv(_fk(start[:, JOINTS]))


def joint_space(start: Tensor, q_goal: Tensor, vel: Tensor, acc: Tensor, steps: int, dt: float,
                joint_vel: float = 1.0, joint_acc: float = 2.5) -> tuple[Tensor, Tensor, Tensor]:
    """Straight joint-space motion from the joints of ``start`` (B, 22) to ``q_goal`` (B, 6), timed
    like :func:`nrp.sim.skills.move_to_point` (peak TCP speed ``vel``, acceleration ``acc``, joint speed
    <= ``joint_vel``), the poses through the differentiable FK:
    ``(poses (B, L, 7) world, joints (B, L, 6), eos (B, L))``."""
    q0 = start[:, JOINTS]
    B = q0.shape[0]
    u = torch.linspace(0.0, 1.0, 9, dtype=q0.dtype, device=q0.device)
    path = q0[:, None] + u[None, :, None] * (q_goal - q0)[:, None]          # (B, 9, 6)
    tcp = _fk(path.reshape(-1, 6))[:, :3, 3].reshape(B, 9, 3)
    dx_ds = torch.sqrt(((tcp[:, 1:] - tcp[:, :-1]) ** 2).sum(-1) + 1e-18).amax(dim=1) * 8
    dq_ds = (q_goal - q0).abs().amax(dim=1).clamp(min=1e-9)
    v = torch.minimum(vel / dx_ds.clamp(min=1e-9), joint_vel / dq_ds)
    a = torch.minimum(acc / dx_ds.clamp(min=1e-9), joint_acc / dq_ds)
    s, eos = trapezoid_progress(torch.ones_like(v), v, a, steps, dt)
    joints = q0[:, None] + s[..., None] * (q_goal - q0)[:, None]            # (B, L, 6)
    mount = mount_of(start)
    T = mount[:, None] @ _fk(joints.reshape(-1, 6)).reshape(B, steps, 4, 4)
    return _matrix_pose(T.reshape(-1, 4, 4)).reshape(B, steps, 7), joints, eos


def _ik(start: Tensor, goal: Tensor) -> Tensor:
    """(B, 6) joint goals of world TCP goal poses (B, 7) near the start joints (no gradient)."""
    kin = shared_kinematics()
    with torch.no_grad():
        local = torch.linalg.inv(mount_of(start)).to(kin.dtype) @ _pose_matrix(goal).to(kin.dtype)
        result = kin.ik(local, seeds=8, q0=start[:, JOINTS].to(kin.dtype), max_iters=100)
    return result.q.to(start.dtype)


# --------------------------------------------------------------------------- skill priors


def assemble(start: Tensor, eos: Tensor, pose: Tensor | None = None, joints: Tensor | None = None,
             gripper: Tensor | None = None, wrench: Tensor | None = None) -> Tensor:
    """A (B, L, 22) trajectory with success token 1: the given parts, the rest held at ``start`` (B, 22).

    ``eos`` (B, L); ``pose`` (B, L, 7); ``joints`` (B, L, 6); ``gripper`` (B, L); ``wrench`` (B, L, 6).
    """
    B, L = eos.shape
    out = start[:, None, :].expand(B, L, WIDTH).clone()       # one full-size write, then the parts in place
    out[..., 0] = eos
    out[..., 1] = 1.0
    for cols, part in ((slice(2, 9), pose), (JOINTS, joints), (GRIPPER, gripper), (slice(16, 22), wrench)):
        if part is not None:
            out[..., cols] = part
    return out


def _relative_line(p: Mapping[str, Tensor], start: Tensor, direction: Tensor, distance: Tensor, steps: int,
                   dt: float) -> tuple[Tensor, Tensor]:
    """Poses (B, L, 7) and EOS (B, L) of a line ``distance`` along ``direction`` (TCP frame)."""
    q = start[:, QUAT]
    d = direction / direction.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    s, eos = trapezoid_progress(distance, p["vel"], p["acc"], steps, dt)
    world = quat_rotate(q[:, None], d[:, None].expand(-1, steps, -1)) * s[..., None]
    pos = start[:, None, POS] + world
    return torch.cat([pos, q[:, None].expand(-1, steps, -1)], dim=-1), eos


def move_linear_prior(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """Straight line to ``goal`` (joints held: the adapter or FK users fill them in)."""
    pose, eos = linear(start[:, 2:9], p["goal"], p["vel"], p["acc"], steps, dt)
    return assemble(start, eos, pose=pose)


def move_to_point_prior(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """Joint-space motion to the IK solution of ``goal`` nearest the start, poses by FK."""
    pose, joints, eos = joint_space(start, _ik(start, p["goal"]), p["vel"], p["acc"], steps, dt)
    return assemble(start, eos, pose=pose, joints=joints)


def move_to_region_prior(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """Joint-space motion to the box centre (the pose the skill tries first)."""
    pose, joints, eos = joint_space(start, _ik(start, p["center"]), p["vel"], p["acc"], steps, dt)
    return assemble(start, eos, pose=pose, joints=joints)


def contact_prior(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """The line along ``direction`` over ``max_distance`` (contact, and so the stop, is the adapter's to learn)."""
    pose, eos = _relative_line(p, start, p["direction"], p["max_distance"], steps, dt)
    return assemble(start, eos, pose=pose)


def insert_prior(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """The line ``distance`` along ``axis``."""
    pose, eos = _relative_line(p, start, p["axis"], p["distance"], steps, dt)
    return assemble(start, eos, pose=pose)


def spiral_search_prior(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """The spiral of :func:`archimedean_spiral` in the start's TCP x-y plane, trapezoidal in arc length
    (``vel``, ``acc``), pressing with the force the skill's admittance aims at."""
    ex, ey = p["extents_x"], p["extents_y"]
    u, theta_max, arc = spiral_arc(ex, ey, p["path_increment"])
    s, eos = trapezoid_progress(arc[:, -1], p["vel"], p["acc"], steps, dt)
    xy = along_spiral(u, theta_max, ex, ey, arc, s)                          # (B, L, 2)
    q = start[:, QUAT]
    axes = quat_rotate(q[:, None], torch.eye(3, dtype=q.dtype, device=q.device)[:2].expand(len(q), 2, 3))  # TCP x, y (B, 2, 3)
    trajectory = assemble(start, eos)
    # xy @ axes as two products: a (B, L, 2) @ (B, 2, 3) bmm is slower than the arithmetic it does
    trajectory[..., POS] = start[:, None, POS] + (xy[..., :1] * axes[:, None, 0] + xy[..., 1:] * axes[:, None, 1])
    f_goal = torch.minimum(p["min_force"] + 0.25 * (p["max_force"] - p["min_force"]), 1.5 * p["min_force"])
    trajectory[..., 18] = f_goal[:, None]                                    # fz: the force the admittance aims at
    return trajectory


def _gripper_to(p: Mapping[str, Tensor], start: Tensor, steps: int, dt: float) -> Tensor:
    """The fingers moving to ``width`` at :data:`GRIPPER_SPEED`, the arm still."""
    w0 = start[:, GRIPPER]
    distance = (p["width"] - w0).abs()
    s, eos = trapezoid_progress(distance, torch.full_like(w0, GRIPPER_SPEED), torch.full_like(w0, 2.0), steps, dt)
    direction = torch.sign(p["width"] - w0)[:, None]
    return assemble(start, eos, gripper=w0[:, None] + direction * s)


#: The prior of each skill type: ``prior(params, start (B, 22), steps, dt) -> (B, L, 22)``.
PRIORS: Mapping[str, Prior] = {
    "move_to_point": move_to_point_prior,
    "move_linear": move_linear_prior,
    "move_linear_relative_contact": contact_prior,
    "spiral_search_relative": spiral_search_prior,
    "insert": insert_prior,
    "grasp": _gripper_to,
    "release": _gripper_to,
    "open_gripper": _gripper_to,
    "close_gripper": _gripper_to,
    "move_to_region": move_to_region_prior,
}
