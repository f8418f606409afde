"""Differentiable UR5e kinematics in torch (pytorch-kinematics): FK and Jacobian for the shadow
skills, their priors and the planner; the IK is :mod:`nrp.sim.kinematics`' (tensors in and out).

The pytorch-kinematics chain is built from the very model the simulator uses (the compiled
model of :class:`nrp.sim.kinematics.Kinematics`: the UR5e of ``sim/robots/ur5e.xml`` with the
gripper of ``sim/robots/gripper_2f85.xml``), so the geometry has one source of truth; its FK
equals the numpy one to round-off (tests/test_kinematics.py). :func:`chain_from_mjmodel` does
what ``pk.build_chain_from_mjcf`` does, in float64 (see there why).

Performance note: on a busy 2-core CPU torch's intra-op thread pool makes these small
batched ops 10-100x slower (a batch of eight 6x6 solves: 1.3 ms with 2 threads while the
other core is busy, 18 us with one). FK and Jacobian therefore run single-threaded for
batches of up to :data:`SMALL_BATCH` rows (:func:`one_thread`), whatever the process setting.

Conventions are those of :mod:`nrp.sim.kinematics` (mount frame, ``tcp`` site, scalar-last
7-vectors, Jacobian rows ``[v; w]``)::

    kin = shared_kinematics()
    q = torch.tensor([[0.3, -1.2, 1.5, -1.9, -1.6, 0.4]], dtype=torch.float64, requires_grad=True)
    kin.fk_pose7(q).sum().backward()          # q.grad: d pose / d q
"""
from __future__ import annotations

import contextlib
import functools
from typing import Callable, Iterator, NamedTuple, TypeVar

import mujoco
import numpy as np
import pytorch_kinematics as pk
import torch
from pytorch_kinematics.transforms import rotation_conversions as rc

from nrp.shadow.rotations import matrix_to_quaternion, matrix_to_rotvec
from nrp.sim import kinematics as numpy_kinematics
from nrp.sim import robot as R

__all__ = ["IKResult", "Kinematics", "chain_from_mjmodel", "matrix_to_pose7", "one_thread", "pose7_to_matrix",
           "pose_error", "shared_kinematics", "torch_threads"]

#: Batches of up to this many rows run on one torch thread (see the module docs).
SMALL_BATCH = 512

_F = TypeVar("_F", bound=Callable)


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run torch on ``n`` intra-op threads inside the block, then restore the setting."""
    before = torch.get_num_threads()
    if n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def one_thread() -> contextlib.AbstractContextManager[None]:
    """:func:`torch_threads` (1): small batches of small operations run faster without the thread pool."""
    return torch_threads(1)


def _small_batches_on_one_thread(method: _F) -> _F:
    """Decorator: call ``method(self, x, ...)`` under :func:`one_thread` when ``x`` has at
    most :data:`SMALL_BATCH` rows (a single pose or configuration counts as one)."""
    @functools.wraps(method)
    def wrapper(self, x, *args, **kwargs):
        rows = int(np.prod(np.shape(x)[:-2 if np.ndim(x) >= 2 and np.shape(x)[-2:] == (4, 4) else -1]))
        if rows > SMALL_BATCH:
            return method(self, x, *args, **kwargs)
        with one_thread():
            return method(self, x, *args, **kwargs)
    return wrapper  # type: ignore[return-value]


class IKResult(NamedTuple):
    """:class:`nrp.sim.kinematics.IKResult` as tensors (B = number of targets).

    q:       (B, 6) joint solution (best seed; for failures the lowest-error seed)
    success: (B,)   bool, pos_err < pos_tol and rot_err < rot_tol
    pos_err: (B,)   position error (m)
    rot_err: (B,)   rotation error angle (rad)
    """

    q: torch.Tensor
    success: torch.Tensor
    pos_err: torch.Tensor
    rot_err: torch.Tensor


# ---------------------------------------------------------------- pose utils
def pose7_to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """(B, 7) ``[x, y, z, qx, qy, qz, qw]`` -> (B, 4, 4)."""
    pose = torch.as_tensor(pose)
    quat_wxyz = rc.xyzw_to_wxyz(pose[..., 3:7])
    quat_wxyz = quat_wxyz / quat_wxyz.norm(dim=-1, keepdim=True)
    T = torch.zeros(pose.shape[:-1] + (4, 4), dtype=pose.dtype, device=pose.device)
    T[..., :3, :3] = rc.quaternion_to_matrix(quat_wxyz)
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose7(T: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) -> (B, 7) ``[x, y, z, qx, qy, qz, qw]`` (qw >= 0).

    Gradient-safe at every orientation, axis-aligned ones included (Shepperd's method,
    :func:`nrp.shadow.rotations.matrix_to_quaternion`)::

        T = torch.eye(4, dtype=torch.float64).requires_grad_(True)
        matrix_to_pose7(T)[6].backward()          # T.grad is finite
    """
    T = torch.as_tensor(T)
    q = matrix_to_quaternion(T[..., :3, :3])
    return torch.cat([T[..., :3, 3], rc.wxyz_to_xyzw(q)], dim=-1)


def pose_error(T_target: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """(N, 6) error ``[p_t - p, rotvec(R_t R^T)]`` in the mount frame, differentiable.

    Matches the Jacobian convention: for small errors ``err ~ J dq``. The rotation vector is
    :func:`nrp.shadow.rotations.matrix_to_rotvec` (finite gradients at 0 and 180 degrees)::

        err = pose_error(kin.fk(q_goal), kin.fk(q))       # (N, 6)
    """
    dp = T_target[..., :3, 3] - T[..., :3, 3]
    dr = matrix_to_rotvec(T_target[..., :3, :3] @ T[..., :3, :3].transpose(-1, -2))
    return torch.cat([dp, dr], dim=-1)


# ---------------------------------------------------------------- chain
_JOINT_TYPES = {int(mujoco.mjtJoint.mjJNT_HINGE): "revolute", int(mujoco.mjtJoint.mjJNT_SLIDE): "prismatic"}


def chain_from_mjmodel(m: mujoco.MjModel, dtype: torch.dtype = torch.float64, device="cpu") -> pk.Chain:
    """pytorch-kinematics ``Chain`` of a compiled MuJoCo model (root = world).

    Same construction as ``pk.build_chain_from_mjcf`` (bodies -> frames with
    their joint, sites -> fixed child frames), but reading the compiled model
    directly and creating every offset in ``dtype``: pk 0.10's builder
    creates the offsets in float32 (~3e-8 m FK error) and its XML input
    would go through ``MjSpec.to_xml``'s 6-digit number formatting.
    """
    def tf3(quat, pos):
        return pk.Transform3d(rot=torch.as_tensor(np.array(quat), dtype=dtype),
                              pos=torch.as_tensor(np.array(pos), dtype=dtype), dtype=dtype, device=device)

    def recurse(parent_frame, parent_id):
        for bid in range(1, m.nbody):
            if m.body_parentid[bid] != parent_id:
                continue
            body = m.body(bid)
            if m.body_jntnum[bid] > 1:
                raise ValueError(f"body {body.name!r} has more than one joint")
            if m.body_jntnum[bid] == 1:
                jid = m.body_jntadr[bid]
                jtype = _JOINT_TYPES[int(m.jnt_type[jid])]
                joint = pk.frame.Joint(
                    m.joint(jid).name, offset=tf3([1, 0, 0, 0], m.jnt_pos[jid]),
                    axis=torch.as_tensor(m.jnt_axis[jid].copy(), dtype=dtype), joint_type=jtype,
                    limits=(float(m.jnt_range[jid][0]), float(m.jnt_range[jid][1])),
                    dtype=dtype, device=device)
            else:
                joint = pk.frame.Joint(body.name + "_fixed_joint", dtype=dtype, device=device)
            frame = pk.frame.Frame(name=body.name, joint=joint,
                                   link=pk.frame.Link(body.name, offset=tf3(m.body_quat[bid], m.body_pos[bid])))
            parent_frame.children = parent_frame.children + [frame]
            recurse(frame, bid)
        for sid in range(m.nsite):
            if m.site_bodyid[sid] == parent_id:
                name = m.site(sid).name
                frame = pk.frame.Frame(name=name, joint=pk.frame.Joint(name + "_fixed_joint", dtype=dtype,
                                                                           device=device),
                                       link=pk.frame.Link(name, offset=tf3(m.site_quat[sid], m.site_pos[sid])))
                parent_frame.children = parent_frame.children + [frame]

    root = pk.frame.Frame("world", link=pk.frame.Link("world"),
                          joint=pk.frame.Joint(dtype=dtype, device=device))
    recurse(root, 0)
    return pk.Chain(root, dtype=dtype, device=device)


# ---------------------------------------------------------------- kinematics
@functools.lru_cache(maxsize=1)
def shared_kinematics() -> "Kinematics":
    """The process's one :class:`Kinematics` (float64, with the gripper); building the chain takes
    a moment, so the shadow priors and skills all use this one."""
    return Kinematics()


class Kinematics:
    """Differentiable kinematics of the nrp UR5e (+ gripper) model.

    Args:
        dtype: torch dtype (float64 recommended for IK precision).
        device: torch device.
        gripper: chain to the gripper ``tcp`` (True) or to the bare flange.
        end_site: end-effector site name (default ``tcp``; ``flange`` and
            ``ft_sensor`` also work).

    ``numpy`` is the :class:`nrp.sim.kinematics.Kinematics` of the same model (its ``model``
    is this one's), which solves :meth:`ik`.
    """

    def __init__(self, dtype: torch.dtype = torch.float64, device="cpu", gripper: bool = True,
                 end_site: str = R.TCP_SITE):
        self.dtype = dtype
        self.device = torch.device(device)
        self.numpy = (numpy_kinematics.shared_kinematics() if (gripper, end_site) == (True, R.TCP_SITE)
                      else numpy_kinematics.Kinematics(gripper=gripper, end_site=end_site))
        self.model = self.numpy.model
        full = chain_from_mjmodel(self.model, dtype=dtype, device=self.device)
        self.chain = pk.SerialChain(full, end_site, dtype=dtype, device=self.device)
        names = tuple(self.chain.get_joint_parameter_names())
        if names != R.ARM_JOINT_NAMES:
            raise RuntimeError(f"unexpected chain joints {names}")
        self.joint_names = names
        self._eef = self.chain._serial_eef_frame_idx
        low, high = self.chain.get_joint_limits()  # limits read from the MJCF
        self.lower = torch.as_tensor(low, dtype=dtype, device=self.device)
        self.upper = torch.as_tensor(high, dtype=dtype, device=self.device)
        self.home = torch.as_tensor(R.HOME_Q, dtype=dtype, device=self.device)

    # ---------------------------------------------------------------- helpers
    def _q(self, q) -> torch.Tensor:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 1:
            q = q.unsqueeze(0)
        if q.ndim != 2 or q.shape[1] != 6:
            raise ValueError(f"q must have shape (B, 6); got {tuple(q.shape)}")
        return q

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(x, device=self.device).to(self.dtype)

    @staticmethod
    def _array(x) -> np.ndarray | None:
        """A tensor (detached) or array as a float64 numpy array."""
        if x is None:
            return None
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().to(torch.float64).numpy()
        return np.asarray(x, dtype=float)

    def within_limits(self, q, tol: float = 1e-9) -> torch.Tensor:
        """(B,) bool: q (B, 6) inside the joint limits."""
        q = self._q(q)
        return ((q >= self.lower - tol) & (q <= self.upper + tol)).all(dim=-1)

    # ---------------------------------------------------------------- FK / J
    @_small_batches_on_one_thread
    def fk(self, q) -> torch.Tensor:
        """TCP pose. q: (B, 6) -> (B, 4, 4) in the mount frame."""
        return self.chain.forward_kinematics_tensor(self._q(q))[self._eef]

    @_small_batches_on_one_thread
    def fk_pose7(self, q) -> torch.Tensor:
        """TCP pose. q: (B, 6) -> (B, 7) ``[x, y, z, qx, qy, qz, qw]``."""
        return matrix_to_pose7(self.fk(q))

    @_small_batches_on_one_thread
    def jacobian(self, q) -> torch.Tensor:
        """Geometric Jacobian of the TCP. q: (B, 6) -> (B, 6, 6), rows [v; w]."""
        return self.chain.jacobian_tensor(self._q(q))

    @_small_batches_on_one_thread
    def fk_and_jacobian(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """q: (B, 6) -> ((B, 4, 4) TCP pose, (B, 6, 6) Jacobian), one FK pass."""
        J, T = self.chain.jacobian_tensor(self._q(q), ret_eef_pose=True)
        return T, J

    # ---------------------------------------------------------------- IK
    def ik(self, target, seeds: int = 8, q0=None, **options) -> IKResult:
        """:meth:`nrp.sim.kinematics.Kinematics.ik` (same arguments) of tensors, not
        differentiable: the answer as tensors of this dtype and device."""
        res = self.numpy.ik(self._array(target), seeds=seeds, q0=self._array(q0), **options)
        return IKResult(q=self._tensor(res.q), success=torch.as_tensor(res.success, device=self.device),
                        pos_err=self._tensor(res.pos_err), rot_err=self._tensor(res.rot_err))

    def ik_solutions(self, target, q_ref, extra: int = 4, seed: int = 0) -> list[np.ndarray]:
        """:meth:`nrp.sim.kinematics.Kinematics.ik_solutions` (arrays (6,), nearest ``q_ref`` first)."""
        return self.numpy.ik_solutions(self._array(target), self._array(q_ref), extra, seed)
