"""Pose and rotation math in numpy, and which bodies of a MuJoCo model are the robot.

One place for what the simulator, the recorder, the scenes and grounding all need.
Conventions: a *pose* is ``[x, y, z, qx, qy, qz, qw]`` (scalar-last quaternion, as
everywhere in nrp's formats); a bare *quaternion* here is MuJoCo's ``[w, x, y, z]``
(scalar first), as the functions that take one say. The heavy lifting is MuJoCo's own
``mju_*`` routines:

>>> T = pose_to_matrix([0.1, 0.2, 0.3, 0, 0, 0.7071068, 0.7071068])
>>> np.round(matrix_to_pose(T), 6).tolist()
[0.1, 0.2, 0.3, 0.0, 0.0, 0.707107, 0.707107]
>>> q = axis_angle_quat([0, 0, 1], np.pi / 2)                  # [w, x, y, z]
>>> np.round(rotate(q, [1, 0, 0]), 6).tolist()
[0.0, 1.0, 0.0]
>>> round(quat_angle(q, quat_mul(q, axis_angle_quat([1, 0, 0], 0.3))), 6)
0.3

Differentiable (torch) rotations are :mod:`nrp.shadow.rotations`.
"""

from __future__ import annotations

import math
from typing import Sequence

import mujoco
import numpy as np

__all__ = ["axis_angle_quat", "cylinder_spheres", "descends", "matrix_to_pose", "matrix_to_quat", "pose_to_matrix",
           "quat_angle", "quat_conj", "quat_mul", "quat_to_matrix", "robot_bodies", "rotate", "rotation_error",
           "rotvec_matrix", "slerp", "slerp_matrix", "wxyz_to_xyzw", "xyzw_to_wxyz"]


# ------------------------------------------------------------------ quaternions ([w, x, y, z])
def xyzw_to_wxyz(q: Sequence[float]) -> np.ndarray:
    """A scalar-last quaternion as MuJoCo's scalar-first one."""
    q = np.asarray(q, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def wxyz_to_xyzw(q: Sequence[float]) -> np.ndarray:
    """MuJoCo's scalar-first quaternion as a scalar-last one."""
    q = np.asarray(q, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def quat_mul(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Hamilton product ``a b`` of ``[w, x, y, z]`` quaternions."""
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def quat_conj(q: Sequence[float]) -> np.ndarray:
    """The conjugate (the inverse of a unit quaternion) of ``[w, x, y, z]``."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def axis_angle_quat(axis: Sequence[float], angle: float) -> np.ndarray:
    """``[w, x, y, z]`` of a turn by ``angle`` (rad) about ``axis`` (any length)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """(3, 3) rotation of the unit quaternion ``[w, x, y, z]``."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """``[w, x, y, z]`` (unit) of a (3, 3) rotation."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(m, dtype=float).reshape(9))
    return q


def rotate(q: Sequence[float], v: Sequence[float]) -> np.ndarray:
    """The 3-vector ``v`` turned by the quaternion ``q`` ``[w, x, y, z]``."""
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, float), np.asarray(q, float))
    return out


def quat_angle(q0: Sequence[float], q1: Sequence[float]) -> float:
    """The angle (rad, 0..pi) of the rotation between two unit quaternions (either order)."""
    d = abs(float(np.dot(q0, q1)))
    return 2.0 * math.acos(min(d, 1.0))


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation (shorter arc) of unit quaternions, batched: ``q0``, ``q1`` (..., 4)
    in either component order (the same for both), ``u`` (...,) or a number -> (..., 4) unit.

    Nearly equal quaternions (``|q0 . q1| > 0.9995``) are interpolated linearly and normalised.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    u = np.asarray(u, dtype=float)
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = dot > 0.9995
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(near, u, np.sin(u * theta) / safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# ------------------------------------------------------------------ rotations and poses
def pose_to_matrix(pose) -> np.ndarray:
    """Pose -> (4, 4) homogeneous matrix.

    Accepts ``None`` (identity), a (3,) position, a (7,) ``[x, y, z, qx, qy, qz, qw]`` pose
    (the quaternion normalised) or a (4, 4) matrix (copied).
    """
    if pose is None:
        return np.eye(4)
    p = np.asarray(pose, dtype=float)
    if p.shape == (4, 4):
        return p.copy()
    T = np.eye(4)
    if p.shape == (3,):
        T[:3, 3] = p
        return T
    if p.shape == (7,):
        T[:3, 3] = p[:3]
        T[:3, :3] = quat_to_matrix(xyzw_to_wxyz(p[3:]) / np.linalg.norm(p[3:]))
        return T
    raise ValueError(f"pose must be None, (3,), (7,) or (4,4); got shape {p.shape}")


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """(4, 4) matrix -> (7,) ``[x, y, z, qx, qy, qz, qw]``."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:3, 3], wxyz_to_xyzw(matrix_to_quat(T[:3, :3]))])


def rotation_error(R_target: np.ndarray, R_now: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (world frame) that turns ``R_now`` (3, 3) into ``R_target`` (3, 3)."""
    q = matrix_to_quat(R_target @ R_now.T)
    if q[0] < 0:
        q = -q
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the rotation vector ``v`` (3,) (axis * angle)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(v, float) / angle, angle)
    return quat_to_matrix(q)


def slerp_matrix(Ra: np.ndarray, Rb: np.ndarray, u: float) -> np.ndarray:
    """The rotation ``u`` (0..1) of the way from ``Ra`` to ``Rb`` (3, 3), along the shorter arc:
    ``exp(u log(Rb Ra^T)) Ra`` (MuJoCo's quaternion routines; scipy's ``Slerp`` gives the same to
    ~1e-15 but its import alone takes 0.5-0.9 s).

    >>> Rz = quat_to_matrix(axis_angle_quat([0, 0, 1], np.pi / 2))
    >>> np.round(slerp_matrix(np.eye(3), Rz, 0.5), 6).tolist()[0]          # 45 degrees about z
    [0.707107, -0.707107, 0.0]
    """
    return rotvec_matrix(u * rotation_error(Rb, Ra)) @ Ra


# ------------------------------------------------------------------ shapes
def cylinder_spheres(radius: float, half_length: float, pose=None, spacing: float | None = None) -> np.ndarray:
    """(K, 4) spheres ``[x, y, z, r]`` covering a cylinder (axis = z of ``pose`` (4, 4) or (7,)).

    The axis is cut into K equal pieces no longer than ``spacing`` (default ``radius``, at most
    5 cm); a sphere sits at the middle of each with radius ``sqrt(radius^2 + (piece/2)^2)``, so
    the union contains the cylinder (flat caps included) and pokes out of each cap by less
    than ``0.62 radius``.

    >>> cylinder_spheres(0.04, 0.06).shape
    (3, 4)
    """
    s = min(radius, 0.05) if spacing is None else spacing
    n = max(int(math.ceil(2 * half_length / s - 1e-9)), 1)
    piece = 2 * half_length / n
    z = -half_length + piece * (np.arange(n) + 0.5)
    T = pose_to_matrix(pose)
    centres = (T[:3, :3] @ np.stack([np.zeros(n), np.zeros(n), z]) + T[:3, 3:4]).T
    r = math.sqrt(radius ** 2 + (piece / 2) ** 2)
    return np.concatenate([centres, np.full((n, 1), r)], axis=1)


# ------------------------------------------------------------------ bodies
def descends(model: mujoco.MjModel, body: int, root: int) -> bool:
    """Whether ``body`` is ``root`` or lies below it in the model's body tree."""
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return body == root


def robot_bodies(model: mujoco.MjModel, base: str = "base") -> frozenset[int]:
    """The ids of the robot's bodies: its base (the body named ``base``, the UR5e's) and
    everything mounted below it (links, flange, gripper, fingers)."""
    root = model.body(base).id
    return frozenset(b for b in range(model.nbody) if descends(model, b, root))
