"""Batched UR5e kinematics (FK, Jacobian, multi-seed IK) with pytorch-kinematics.

The pytorch-kinematics chain is built from the very model the simulator
uses (:func:`nrp.sim.robot.robot_spec`: the UR5e of ``sim/robots/ur5e.xml`` with
the gripper of ``sim/robots/gripper_2f85.xml``, compiled by MuJoCo), so the
geometry has one source of truth.  :func:`chain_from_mjmodel` does what
``pk.build_chain_from_mjcf`` does, in float64 (see there why).

Performance note: on a busy 2-core CPU torch's intra-op thread pool makes
these small batched ops 10-100x slower (a batch of eight 6x6 solves: 1.3 ms
with 2 threads while the other core is busy, 18 us with one).  FK, Jacobian
and IK therefore run single-threaded for batches of up to
:data:`SMALL_BATCH` rows (:func:`one_thread`), whatever the process setting.

Conventions
-----------
* Poses are in the robot MOUNT frame (the model root / ``base_pose`` frame,
  see :mod:`nrp.sim.robot`); world pose = ``base_pose @ fk(q)``.
* The end effector is the ``tcp`` site (fingertip centre with the gripper,
  the flange without).
* 7-vectors are ``[x, y, z, qx, qy, qz, qw]`` (scalar-LAST quaternion).
* Jacobian rows are ``[v_x, v_y, v_z, w_x, w_y, w_z]`` of the tcp origin in
  the mount frame (geometric Jacobian), columns are the six arm joints in
  :data:`nrp.sim.robot.ARM_JOINT_NAMES` order.

IK
--
Damped least squares (Levenberg-Marquardt style damping that grows with the
error, step-length limit, projection onto the joint limits) run in parallel
from ``seeds`` start configurations per target (the first one is ``q0`` if
given, else :data:`nrp.sim.robot.HOME_Q`; the rest are uniform random).  Targets
leave the batch as soon as one of their seeds has converged; the seeds of
targets still unsolved are re-sampled every ``restart_every`` iterations
(keeping the best).  Among the seeds that reach the tolerances the one
closest to the reference ``q0`` (after shifting revolute joints by multiples
of 2 pi inside the limits) is chosen and polished with a few Newton steps.
Measured on random reachable targets (8 seeds): 100 % success (3072/3072),
errors < 1e-11 m; pytorch-kinematics' ``PseudoInverseIK`` (``method="pk"``,
kept for comparison, see ``bench/kinematics.py``) reached 99.87 % and was
several times slower because it iterates the whole batch.
"""
from __future__ import annotations

import contextlib
import functools
import math
from typing import Callable, Iterator, NamedTuple, Optional, TypeVar

import mujoco
import numpy as np
import pytorch_kinematics as pk
import torch
from pytorch_kinematics.transforms import rotation_conversions as rc

from nrp.sim import robot as R
from nrp.sim.rotations import matrix_to_quaternion, matrix_to_rotvec

__all__ = ["IKResult", "Kinematics", "shared_kinematics", "one_thread", "pose7_to_matrix", "matrix_to_pose7", "pose_error"]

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
    """Result of :meth:`Kinematics.ik` (B = number of targets).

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
    :func:`nrp.sim.rotations.matrix_to_quaternion`)::

        T = torch.eye(4, dtype=torch.float64).requires_grad_(True)
        matrix_to_pose7(T)[6].backward()          # T.grad is finite
    """
    T = torch.as_tensor(T)
    q = matrix_to_quaternion(T[..., :3, :3])
    return torch.cat([T[..., :3, 3], rc.wxyz_to_xyzw(q)], dim=-1)


def pose_error(T_target: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """(N, 6) error ``[p_t - p, rotvec(R_t R^T)]`` in the mount frame.

    Matches the Jacobian convention: for small errors ``err ~ J dq``.  The rotation vector is
    :func:`nrp.sim.rotations.matrix_to_rotvec` (finite gradients at 0 and 180 degrees)::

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
    a moment, so the simulator's skills, grounding and the shadow priors all use this one."""
    return Kinematics()


class Kinematics:
    """Batched kinematics of the nrp UR5e (+ gripper) model.

    Args:
        dtype: torch dtype (float64 recommended for IK precision).
        device: torch device.
        gripper: chain to the gripper ``tcp`` (True) or to the bare flange.
        end_site: end-effector site name (default ``tcp``; ``flange`` and
            ``ft_sensor`` also work).
    """

    def __init__(self, dtype: torch.dtype = torch.float64, device="cpu", gripper: bool = True,
                 end_site: str = R.TCP_SITE):
        self.dtype = dtype
        self.device = torch.device(device)
        self.model = R.robot_spec(gripper=gripper).compile()  # robot alone, world = mount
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

    def _target(self, target) -> torch.Tensor:
        t = torch.as_tensor(target, dtype=self.dtype, device=self.device)
        if t.shape[-2:] == (4, 4):
            return t.reshape(-1, 4, 4)
        if t.shape[-1] == 7:
            return pose7_to_matrix(t.reshape(-1, 7))
        raise ValueError(f"target must be (B, 4, 4) or (B, 7); got {tuple(t.shape)}")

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
    def sample_q(self, n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """(n, 6) uniform random configurations inside the limits, each joint
        restricted to [-pi, pi] (every pose is reachable within that box)."""
        lo = torch.clamp(self.lower, min=-math.pi)
        hi = torch.clamp(self.upper, max=math.pi)
        u = torch.rand(n, 6, generator=generator, dtype=self.dtype).to(self.device)
        return lo + u * (hi - lo)

    def wrap_to_reference(self, q: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """Shift each revolute joint of q (N, 6) by k*2pi (k in -2..2) to be as
        close as possible to ref (N, 6) while staying inside the limits."""
        best = q.clone()
        best_d = torch.full_like(q, float("inf"))
        for k in (-2, -1, 0, 1, 2):
            cand = q + 2 * math.pi * k
            ok = (cand >= self.lower - 1e-9) & (cand <= self.upper + 1e-9)
            d = torch.where(ok, (cand - ref).abs(), torch.full_like(q, float("inf")))
            better = d < best_d
            best = torch.where(better, cand, best)
            best_d = torch.where(better, d, best_d)
        return best

    @_small_batches_on_one_thread
    def ik(
        self,
        target,
        seeds: int = 8,
        q0=None,
        max_iters: int = 100,
        pos_tol: float = 1e-4,
        rot_tol: float = 1e-3,
        method: str = "dls",
        seed: int = 0,
        damping: float = 1e-5,
        lm_damping: float = 0.05,
        max_step: float = 0.5,
        restart_every: int = 30,
    ) -> IKResult:
        """Inverse kinematics for a batch of TCP targets.

        Args:
            target: (B, 4, 4) poses or (B, 7) ``[x, y, z, qx, qy, qz, qw]`` in
                the mount frame (a single (4, 4) / (7,) is treated as B = 1).
            seeds: start configurations per target (>= 1); seed 0 is ``q0``.
            q0: (B, 6) or (6,) reference / first seed (default HOME_Q).  The
                returned solution is the successful seed closest to it.
            max_iters: iteration cap.
            pos_tol, rot_tol: success tolerances (m, rad).  Seeds keep iterating
                until 100x tighter, so returned errors are usually far smaller.
            method: ``"dls"`` (default) or ``"pk"`` (PseudoInverseIK).
            seed: RNG seed for the random start configurations.
            damping: constant DLS damping lambda (rad-scale).
            lm_damping: error-proportional damping, lambda^2 += lm * |err|^2.
            max_step: max joint step per iteration (rad, inf-norm).
            restart_every: for targets still unsolved, re-sample all seeds but
                the best (and seed 0) every this many iterations (0 = never).

        Returns:
            :class:`IKResult` with q (B, 6), success (B,), pos_err (B,), rot_err (B,).
            Every returned q is inside the joint limits.
        """
        T_t = self._target(target)
        B = T_t.shape[0]
        S = max(int(seeds), 1)
        if q0 is None:
            ref = self.home.expand(B, 6)
        else:
            ref = self._q(q0).expand(B, 6)
        ref = torch.clamp(ref, self.lower, self.upper)
        gen = torch.Generator().manual_seed(seed)
        init = torch.empty(B, S, 6, dtype=self.dtype, device=self.device)
        init[:, 0] = ref
        if S > 1:
            init[:, 1:] = self.sample_q(B * (S - 1), gen).reshape(B, S - 1, 6)

        if method == "dls":
            q = self._dls(T_t, init.reshape(B * S, 6), S, max_iters, pos_tol * 1e-2, rot_tol * 1e-2,
                          damping, lm_damping, max_step, restart_every=restart_every, gen=gen)
        elif method == "pk":
            q = self._pk_ik(T_t, init, max_iters, pos_tol * 1e-2, rot_tol * 1e-2)
        else:
            raise ValueError(f"unknown IK method {method!r}")
        q = torch.clamp(q, self.lower, self.upper)

        # evaluate all seeds, pick per target
        err = pose_error(T_t.repeat_interleave(S, 0), self.fk(q))
        pe = err[:, :3].norm(dim=-1).reshape(B, S)
        re = err[:, 3:].norm(dim=-1).reshape(B, S)
        ok = (pe < pos_tol) & (re < rot_tol)
        q = self.wrap_to_reference(q, ref.repeat_interleave(S, 0)).reshape(B, S, 6)
        dist = (q - ref.unsqueeze(1)).abs().sum(-1)
        score = torch.where(ok, dist, 1e6 + pe / pos_tol + re / rot_tol)
        best = score.argmin(dim=1)
        idx = torch.arange(B, device=self.device)
        q = q[idx, best]
        # polish the chosen solutions (a few Newton steps: ~1e-4 -> ~1e-10)
        q = self._dls(T_t, q, 1, 10, 1e-11, 1e-11, damping, lm_damping, max_step)
        err = pose_error(T_t, self.fk(q))
        pe, re = err[:, :3].norm(dim=-1), err[:, 3:].norm(dim=-1)
        return IKResult(q=q, success=(pe < pos_tol) & (re < rot_tol), pos_err=pe, rot_err=re)

    def ik_solutions(self, target, q_ref, extra: int = 4, seed: int = 0) -> list[np.ndarray]:
        """Distinct IK solutions of one TCP target, nearest ``q_ref`` first.

        ``target``: (4, 4) or (7,) mount-frame pose; ``q_ref``: (6,). The IK starts from
        ``q_ref``, :data:`nrp.sim.robot.HOME_Q` and ``extra`` random configurations (seeded), each
        solution is shifted by multiples of 2 pi towards ``q_ref`` inside the limits, and
        solutions within 0.01 rad of an earlier one are dropped. Returns (6,) arrays sorted
        by L1 distance to ``q_ref`` (empty if the pose is unreachable). Motion planners try
        them in this order until one has a collision-free path.
        """
        T = self._target(target)
        ref = np.asarray(q_ref, dtype=float).reshape(6)
        rng = np.random.default_rng(seed)
        q0s = np.vstack([ref, R.HOME_Q, rng.uniform(-math.pi, math.pi, (extra, 6))])
        res = self.ik(T.expand(len(q0s), 4, 4), seeds=8, q0=torch.as_tensor(q0s, dtype=self.dtype), max_iters=100)
        ok = res.success
        if not bool(ok.any()):
            return []
        wrapped = self.wrap_to_reference(res.q[ok], torch.as_tensor(ref, dtype=self.dtype).expand(int(ok.sum()), 6))
        found: list[np.ndarray] = []
        for q in wrapped.numpy():
            if not any(np.max(np.abs(q - f)) < 1e-2 for f in found):
                found.append(q)
        return sorted(found, key=lambda q: float(np.abs(q - ref).sum()))

    def _dls(self, T_t, q, S, max_iters, pos_stop, rot_stop, damping, lm_damping, max_step,
             restart_every: int = 0, gen: Optional[torch.Generator] = None):
        """Batched DLS on q (B*S, 6), S seeds per target T_t (B, 4, 4).

        Only targets without a converged seed are iterated (active set).  With
        ``restart_every`` > 0, every that many iterations the seeds of still
        unsolved targets are re-sampled, except the best one (and seed 0).
        """
        B = T_t.shape[0]
        q = q.clone()
        eye = torch.eye(6, dtype=self.dtype, device=self.device)
        seed_ix = torch.arange(S, device=self.device)
        active = torch.arange(B, device=self.device)  # unsolved targets
        for it in range(max_iters):
            rows = (active[:, None] * S + seed_ix).reshape(-1)
            qa = q[rows]
            J, T = self.chain.jacobian_tensor(qa, ret_eef_pose=True)
            e = pose_error(T_t[active].repeat_interleave(S, 0), T)  # (n*S, 6)
            pe, re = e[:, :3].norm(dim=-1), e[:, 3:].norm(dim=-1)
            done = (pe < pos_stop) & (re < rot_stop)
            solved = done.reshape(-1, S).any(dim=1)
            lam2 = damping ** 2 + lm_damping * (e * e).sum(-1)
            A = J @ J.transpose(1, 2) + lam2[:, None, None] * eye
            dq = (J.transpose(1, 2) @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)
            scale = torch.clamp(max_step / dq.abs().amax(dim=-1).clamp_min(1e-12), max=1.0)
            dq = dq * (scale * (~done))[:, None]
            q[rows] = torch.clamp(qa + dq, self.lower, self.upper)
            if restart_every and S > 2 and (it + 1) % restart_every == 0 and it + 1 < max_iters:
                unsolved = ~solved
                if unsolved.any():
                    cost = (pe / pos_stop + re / rot_stop).reshape(-1, S)
                    keep = torch.zeros_like(cost, dtype=torch.bool)
                    keep[:, 0] = True
                    keep[torch.arange(cost.shape[0]), cost.argmin(dim=1)] = True
                    redo = (~keep) & unsolved[:, None]
                    redo_rows = rows.reshape(-1, S)[redo]
                    q[redo_rows] = self.sample_q(redo_rows.numel(), gen)
            active = active[~solved]
            if active.numel() == 0:
                break
        return q

    def _pk_ik(self, T_t, init, max_iters, pos_stop, rot_stop):
        B, S, _ = init.shape
        solver = pk.PseudoInverseIK(
            self.chain,
            pos_tolerance=pos_stop,
            rot_tolerance=rot_stop,
            retry_configs=init[0],
            joint_limits=torch.stack([self.lower, self.upper], dim=1),
            max_iterations=max_iters,
            early_stopping_any_converged=True,
            early_stopping_no_improvement=None,
            enforce_joint_limits=True,
        )
        solver.initial_config = init  # per-target seeds (B, S, 6)
        sol = solver.solve(pk.Transform3d(matrix=T_t, dtype=self.dtype, device=self.device))
        return sol.solutions.reshape(B * S, 6)
