"""The arm as the motion planner sees it: spheres along its collision geometry, moved by the
kinematics, with their Jacobians (:class:`ArmModel`, :class:`ArmState`).

Every collision geom of the arm and gripper is approximated by a cylinder along its axis
(capsules and cylinders with their own radius, boxes along their longest axis), covered by
spheres along that axis (:func:`nrp.sim.geometry.cylinder_spheres`); objects held by the
gripper are extra spheres in the TCP frame. Shapes: B configurations, S spheres::

    from nrp.shadow.arm import ArmModel
    arm = ArmModel(mount=scene.robot_mount_matrix())
    state = arm.state(q)                  # q (B, 6): TCP pose, sphere centres (B, S, 3), Jacobians
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import mujoco
import numpy as np
import torch

from nrp.shadow.kinematics import Kinematics
from nrp.sim import robot as R
from nrp.sim.geometry import cylinder_spheres, pose_to_matrix

__all__ = ["DOF", "ArmModel", "ArmState"]

#: The arm's joints.
DOF = 6


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a x b over the last dimension (3), broadcasting; plain ops (faster than linalg.cross here)."""
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], dim=-1)


class ArmState(NamedTuple):
    """Kinematic quantities of configurations q (..., 6) in the world frame.

    tcp: (..., 4, 4); tcp_jacobian: (..., 6, 6) rows [v; w]; centres: (..., S, 3) sphere
    centres; axes, origins: (..., 6, 3) the joints' world axes and positions; moves: (S, 6)
    1 where joint j moves sphere s. :meth:`centre_jacobian` gives sphere Jacobians.
    """

    tcp: torch.Tensor
    tcp_jacobian: torch.Tensor
    centres: torch.Tensor
    axes: torch.Tensor
    origins: torch.Tensor
    moves: torch.Tensor

    def centre_jacobian(self, index: tuple[torch.Tensor, ...] | None = None) -> torch.Tensor:
        """Positional Jacobians (..., S, 3, 6) of all sphere centres, or (K, 3, 6) of the
        centres ``centres[index]`` for an index tuple (batch indices..., sphere index)."""
        if index is None:
            d = self.centres[..., :, None, :] - self.origins[..., None, :, :]         # (..., S, 6, 3)
            J = _cross(self.axes[..., None, :, :].expand_as(d), d) * self.moves[..., None]
        else:
            *batch, sphere = index
            d = self.centres[index][:, None, :] - self.origins[tuple(batch)]          # (K, 6, 3)
            J = _cross(self.axes[tuple(batch)], d) * self.moves[sphere][..., None]
        return J.transpose(-1, -2)


def _geom_spheres(model: mujoco.MjModel, g: int) -> np.ndarray:
    """(K, 4) spheres in the geom's frame covering its cylinder approximation."""
    t, size = int(model.geom_type[g]), model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_SPHERE:
        return np.array([[0, 0, 0, size[0]]], float)
    if t == G.mjGEOM_CAPSULE:     # the cylinder part plus one sphere per rounded end
        ends = np.array([[0, 0, -size[1], size[0]], [0, 0, size[1], size[0]]])
        return np.concatenate([cylinder_spheres(size[0], size[1]), ends])
    if t == G.mjGEOM_CYLINDER:
        return cylinder_spheres(size[0], size[1])
    if t == G.mjGEOM_BOX:
        axis = int(np.argmax(size[:3]))
        others = [i for i in range(3) if i != axis]
        T = np.eye(4)
        T[:3, :3] = np.roll(np.eye(3), 2 - axis, axis=1)   # local z -> box axis (cyclic: det +1)
        return cylinder_spheres(float(np.hypot(*size[others])), float(size[axis]), T)
    raise ValueError(f"robot geom {model.geom(g).name!r}: no cylinder approximation for type {G(t).name}")


class ArmModel:
    """Kinematics and sphere collision model of the nrp UR5e + gripper, in the world frame.

    Args:
        mount: (4, 4) world pose of the robot's mount frame (``Scene.robot_mount_matrix()``).
        dtype, device: of all tensors.
        gripper: with the 2F-85-sized gripper (its geoms at the open finger position).
        attached: (K, 4) extra spheres ``[x, y, z, r]`` in the TCP frame (a held object, see
            :func:`cylinder_spheres`).
        exclude_bodies: robot bodies without obstacle spheres (default the fixed ``base``).

    ``forward(q)`` returns an :class:`ArmState`; ``spheres`` (S, 4) the local spheres,
    ``lower`` / ``upper`` (6,) the joint limits of the MJCF.
    """

    def __init__(self, mount=None, dtype: torch.dtype = torch.float64, device="cpu", gripper: bool = True,
                 attached: np.ndarray | None = None, exclude_bodies: Sequence[str] = (R.BASE_BODY,)) -> None:

        self.dtype, self.device = dtype, torch.device(device)
        self.kin = Kinematics(dtype=dtype, device=device, gripper=gripper)
        m = self.kin.model
        self.mount = torch.as_tensor(pose_to_matrix(mount), dtype=dtype, device=self.device)
        data = mujoco.MjData(m)
        mujoco.mj_kinematics(m, data)     # qpos0: arm at zero, fingers open
        chain_frames = list(self.kin.chain.get_frame_names(exclude_fixed=False))
        joint_bodies = [m.body(m.jnt_bodyid[m.joint(n).id]).name for n in R.ARM_JOINT_NAMES]
        self._joint_frames = joint_bodies
        self._joint_axes = torch.as_tensor(np.array([m.jnt_axis[m.joint(n).id] for n in R.ARM_JOINT_NAMES]),
                                           dtype=dtype, device=self.device)
        self._joint_pos = torch.as_tensor(np.array([m.jnt_pos[m.joint(n).id] for n in R.ARM_JOINT_NAMES]),
                                          dtype=dtype, device=self.device)
        excluded = {m.body(b).id for b in exclude_bodies}

        def body_T(b: int) -> np.ndarray:
            T = np.eye(4)
            T[:3, :3] = data.xmat[b].reshape(3, 3)
            T[:3, 3] = data.xpos[b]
            return T

        spheres, frame_of = [], []
        for g in range(m.ngeom):
            if not (m.geom_contype[g] or m.geom_conaffinity[g]) or int(m.geom_bodyid[g]) in excluded:
                continue
            b = int(m.geom_bodyid[g])
            while m.body(b).name not in chain_frames:      # fingers: carried by gripper_base
                b = int(m.body_parentid[b])
            T_geom = np.eye(4)
            T_geom[:3, :3] = data.geom_xmat[g].reshape(3, 3)
            T_geom[:3, 3] = data.geom_xpos[g]
            local = np.linalg.inv(body_T(b)) @ T_geom
            s = _geom_spheres(m, g)
            s[:, :3] = s[:, :3] @ local[:3, :3].T + local[:3, 3]
            spheres.append(s)
            frame_of += [m.body(b).name] * len(s)
        if attached is not None:
            att = np.asarray(attached, float).reshape(-1, 4)
            spheres.append(att)
            frame_of += [R.TCP_SITE] * len(att)
        self.spheres = torch.as_tensor(np.concatenate(spheres), dtype=dtype, device=self.device)
        self.frames = sorted(set(frame_of), key=chain_frames.index)
        self._sphere_frame = torch.as_tensor([self.frames.index(f) for f in frame_of], device=self.device)
        # joints that move each sphere: those whose body precedes the sphere's frame in the chain
        order = [chain_frames.index(f) for f in frame_of]
        jidx = [chain_frames.index(f) for f in joint_bodies]
        self._moves = torch.as_tensor([[float(j <= o) for j in jidx] for o in order], dtype=dtype, device=self.device)
        self.lower, self.upper = self.kin.lower.clone(), self.kin.upper.clone()

    @property
    def n_spheres(self) -> int:
        return int(self.spheres.shape[0])

    def forward(self, q: torch.Tensor) -> ArmState:
        """Kinematics of q (..., 6) (see :class:`ArmState`), differentiable in q."""
        shape = q.shape[:-1]
        qf = q.reshape(-1, DOF)
        fr = self.kin.chain.forward_kinematics(qf, end_only=False)
        M = self.mount.to(qf)
        world = {name: M @ fr[name].get_matrix() for name in set(self.frames) | set(self._joint_frames) | {R.TCP_SITE}}
        Tj = torch.stack([world[n] for n in self._joint_frames], dim=1)                    # (P, 6, 4, 4)
        z = (Tj[..., :3, :3] @ self._joint_axes[..., None])[..., 0]                         # (P, 6, 3)
        o = (Tj[..., :3, :3] @ self._joint_pos[..., None])[..., 0] + Tj[..., :3, 3]
        T_tcp = world[R.TCP_SITE]
        p = T_tcp[:, :3, 3]
        J_tcp = torch.cat([_cross(z, p[:, None] - o), z], dim=-1).transpose(1, 2)         # (P, 6, 6)
        Tf = torch.stack([world[n] for n in self.frames], dim=1)[:, self._sphere_frame]    # (P, S, 4, 4)
        c = (Tf[..., :3, :3] * self.spheres[:, None, :3]).sum(-1) + Tf[..., :3, 3]           # (P, S, 3)
        S = self.n_spheres
        return ArmState(T_tcp.reshape(*shape, 4, 4), J_tcp.reshape(*shape, 6, 6), c.reshape(*shape, S, 3),
                        z.reshape(*shape, DOF, 3), o.reshape(*shape, DOF, 3), self._moves)
