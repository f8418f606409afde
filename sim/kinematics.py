"""Batched UR5e kinematics in numpy: FK, geometric Jacobian, multi-seed IK.

The serial chain is read from the very model the simulator uses
(:func:`nrp.sim.robot.robot_spec`: the UR5e of ``sim/robots/ur5e.xml`` with the gripper of
``sim/robots/gripper_2f85.xml``, compiled by MuJoCo), so the geometry has one source of
truth: :class:`Chain` folds the fixed body and site offsets between the six hinge joints
into seven constant transforms, and the FK of a batch is six Rodrigues rotations composed
with them (float64). No torch: grounding, the physics' skills and the scene builder use
this; the differentiable (torch) FK of the shadow skills and the planner is
:mod:`nrp.shadow.kinematics`, whose IK is this one.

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
Measured on random reachable targets (8 seeds): 100 % success, errors < 1e-11 m
(``bench/kinematics.py``, which also compares pytorch-kinematics' ``PseudoInverseIK``).
The random start configurations come from :class:`UniformStream`, the stream of
``torch.rand`` with a seeded CPU generator, which this IK drew from when it ran in torch:
the same seeds, so the same answers (tests/test_kinematics.py checks both).

    kin = shared_kinematics()
    T = kin.fk(q)                          # (B, 4, 4) TCP poses of q (B, 6)
    res = kin.ik(T, seeds=8, q0=q_near)    # IKResult: q (B, 6), success (B,), errors
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple, Optional

import mujoco
import numpy as np

from nrp.sim import robot as R
from nrp.sim.geometry import pose_to_matrix

__all__ = ["Chain", "IKResult", "Kinematics", "UniformStream", "pose_error", "shared_kinematics"]

_EYE3 = np.eye(3)


class UniformStream:
    """Uniform doubles in [0, 1) from MT19937 seeded with ``init_genrand(seed)``, each from 53
    bits of two consecutive 32-bit outputs (high word first): the stream of
    ``torch.rand(..., dtype=torch.float64, generator=torch.Generator().manual_seed(seed))``.

    >>> UniformStream(0).random((1, 3)).round(6).tolist()
    [[0.970053, 0.70782, 0.459383]]
    """

    def __init__(self, seed: int = 0):
        self._bits = np.random.MT19937(0)
        self._bits.state = np.random.RandomState(int(seed)).get_state(legacy=False)

    def random(self, shape: int | tuple[int, ...]) -> np.ndarray:
        """An array of ``shape`` of the next uniform doubles (row-major order)."""
        n = int(np.prod(shape))
        words = self._bits.random_raw(2 * n).reshape(n, 2)
        bits = ((words[:, 0] << np.uint64(32)) | words[:, 1]) & np.uint64((1 << 53) - 1)
        return (bits.astype(np.float64) * (1.0 / (1 << 53))).reshape(shape)


class IKResult(NamedTuple):
    """Result of :meth:`Kinematics.ik` (B = number of targets).

    q:       (B, 6) joint solution (best seed; for failures the lowest-error seed)
    success: (B,)   bool, pos_err < pos_tol and rot_err < rot_tol
    pos_err: (B,)   position error (m)
    rot_err: (B,)   rotation error angle (rad)
    """

    q: np.ndarray
    success: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray


# ---------------------------------------------------------------- pose error
def _rotvec(Rm: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) rotation vectors (angle in [0, pi]): Shepperd's quaternion
    (the largest of the four ``4 q_i^2`` chosen, ``w >= 0``), then ``2 atan2(|v|, w) v / |v|``
    with its series where ``|v| << w``."""
    m00, m01, m02 = Rm[:, 0, 0], Rm[:, 0, 1], Rm[:, 0, 2]
    m10, m11, m12 = Rm[:, 1, 0], Rm[:, 1, 1], Rm[:, 1, 2]
    m20, m21, m22 = Rm[:, 2, 0], Rm[:, 2, 1], Rm[:, 2, 2]
    t = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    a, b, c = m21 - m12, m02 - m20, m10 - m01          # row i of this (N, 4, 4) is 4 q_i q
    d, e, f = m10 + m01, m02 + m20, m12 + m21
    rows = np.stack([np.stack([t[:, 0], a, b, c], -1), np.stack([a, t[:, 1], d, e], -1),
                     np.stack([b, d, t[:, 2], f], -1), np.stack([c, e, f, t[:, 3]], -1)], -2)
    best = np.argmax(t, axis=-1)
    n = np.arange(len(t))
    q = rows[n, best] / (2 * np.sqrt(t[n, best]))[:, None]
    q = np.where(q[:, :1] < 0, -q, q)
    w, v = q[:, :1], q[:, 1:]
    s2 = (v * v).sum(-1, keepdims=True)
    small = s2 < (1e-4 * w) ** 2                           # atan(x)/x = 1 - x^2/3 + x^4/5 there
    s = np.sqrt(np.where(small, 1.0, s2))
    w_series = np.where(small, w, 1.0)
    x2 = np.where(small, s2, 0.0) / (w_series * w_series)
    return 2 * v * np.where(small, (1 - x2 / 3 + x2 * x2 / 5) / w_series, np.arctan2(s, w) / s)


def pose_error(T_target: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 6) error ``[p_t - p, rotvec(R_t R^T)]`` of poses (N, 4, 4) in the mount frame.

    Matches the Jacobian convention: for small errors ``err ~ J dq``::

        err = pose_error(kin.fk(q_goal), kin.fk(q))       # (N, 6)
    """
    dp = T_target[:, :3, 3] - T[:, :3, 3]
    return np.concatenate([dp, _rotvec(T_target[:, :3, :3] @ np.swapaxes(T[:, :3, :3], -1, -2))], axis=-1)


# ---------------------------------------------------------------- chain
def _offset(pos, quat) -> np.ndarray:
    """(4, 4) transform of a MuJoCo position and ``[w, x, y, z]`` quaternion."""
    T = np.eye(4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    T[:3, :3] = mat.reshape(3, 3)
    T[:3, 3] = pos
    return T


class Chain:
    """The serial chain from a compiled model's root (the mount) to one of its sites.

    ``offsets`` (J + 1, 4, 4): the constant transforms between the joints (root to the first
    joint, ..., the last joint to the site), ``axes`` (J, 3) the unit joint axes in their
    joint's frame, ``names`` the joints and ``lower`` / ``upper`` (J,) their limits. A hinge
    at ``jnt_pos`` p turns about the axis through p, as in MuJoCo:
    ``Trans(p) Rot(axis, q) Trans(-p)``, the translations folded into the offsets.
    """

    def __init__(self, m: mujoco.MjModel, site: str):
        sid = m.site(site).id
        path, b = [], int(m.site_bodyid[sid])
        while b != 0:
            path.append(b)
            b = int(m.body_parentid[b])
        offsets, axes, names, limits = [], [], [], []
        fixed = np.eye(4)
        for b in reversed(path):
            fixed = fixed @ _offset(m.body_pos[b], m.body_quat[b])
            if m.body_jntnum[b] > 1:
                raise ValueError(f"body {m.body(b).name!r} has more than one joint")
            if m.body_jntnum[b] == 1:
                j = int(m.body_jntadr[b])
                if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"joint {m.joint(j).name!r} of the chain to {site!r} is not a hinge")
                offsets.append(fixed @ _offset(m.jnt_pos[j], [1.0, 0.0, 0.0, 0.0]))
                fixed = _offset(-m.jnt_pos[j], [1.0, 0.0, 0.0, 0.0])
                axes.append(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
                names.append(m.joint(j).name)
                limits.append(m.jnt_range[j])
        offsets.append(fixed @ _offset(m.site_pos[sid], m.site_quat[sid]))
        self.offsets = np.array(offsets)
        self.axes = np.array(axes)
        self.names = tuple(names)
        self.lower, self.upper = np.array(limits, dtype=float).reshape(-1, 2).T.copy()
        # Rot(a, q) = cos q I + sin q [a]x + (1 - cos q) a a^T
        self._skew = np.array([[[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]] for a in self.axes])
        self._outer = np.einsum("ji,jk->jik", self.axes, self.axes)

    def forward(self, q: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """``(T (N, 4, 4) site poses, J (N, 6, J) geometric Jacobians or None)`` of q (N, J)."""
        n = q.shape[0]
        c, s = np.cos(q), np.sin(q)
        Rw = np.broadcast_to(self.offsets[0, :3, :3], (n, 3, 3))
        p = np.broadcast_to(self.offsets[0, :3, 3], (n, 3))
        joints = len(self.axes)
        if jacobian:
            z, o = np.empty((n, joints, 3)), np.empty((n, joints, 3))
        for i in range(joints):
            if jacobian:
                z[:, i] = Rw @ self.axes[i]
                o[:, i] = p
            turn = (c[:, i, None, None] * _EYE3 + s[:, i, None, None] * self._skew[i]
                    + (1.0 - c[:, i])[:, None, None] * self._outer[i])
            Rw = Rw @ turn
            A = self.offsets[i + 1]
            p = p + Rw @ A[:3, 3]
            Rw = Rw @ A[:3, :3]
        T = np.zeros((n, 4, 4))
        T[:, :3, :3] = Rw
        T[:, :3, 3] = p
        T[:, 3, 3] = 1.0
        if not jacobian:
            return T, None
        J = np.concatenate([np.cross(z, p[:, None] - o), z], axis=-1).transpose(0, 2, 1)
        return T, J


# ---------------------------------------------------------------- kinematics
@functools.lru_cache(maxsize=1)
def shared_kinematics() -> "Kinematics":
    """The process's one :class:`Kinematics` (with the gripper), for the simulator's skills,
    grounding and the shadow priors."""
    return Kinematics()


class Kinematics:
    """Batched kinematics of the nrp UR5e (+ gripper) model, numpy float64.

    Args:
        gripper: chain to the gripper ``tcp`` (True) or to the bare flange.
        end_site: end-effector site name (default ``tcp``; ``flange`` and
            ``ft_sensor`` also work).

    Configurations are (B, 6) or (6,) (B = 1), targets (B, 4, 4), (4, 4), (B, 7) or (7,);
    every answer is batched.
    """

    def __init__(self, gripper: bool = True, end_site: str = R.TCP_SITE):
        self.model = R.robot_spec(gripper=gripper).compile()  # robot alone, world = mount
        self.chain = Chain(self.model, end_site)
        if self.chain.names != R.ARM_JOINT_NAMES:
            raise RuntimeError(f"unexpected chain joints {self.chain.names}")
        self.joint_names = self.chain.names
        self.lower, self.upper = self.chain.lower, self.chain.upper  # limits read from the MJCF
        self.home = np.asarray(R.HOME_Q, dtype=float)

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _q(q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != 6:
            raise ValueError(f"q must have shape (B, 6); got {tuple(q.shape)}")
        return q

    @staticmethod
    def _target(target) -> np.ndarray:
        t = np.asarray(target, dtype=float)
        if t.shape[-2:] == (4, 4):
            return t.reshape(-1, 4, 4)
        if t.shape[-1] == 7:
            return np.array([pose_to_matrix(p) for p in t.reshape(-1, 7)]).reshape(-1, 4, 4)
        raise ValueError(f"target must be (B, 4, 4) or (B, 7); got {tuple(t.shape)}")

    def within_limits(self, q, tol: float = 1e-9) -> np.ndarray:
        """(B,) bool: q (B, 6) inside the joint limits."""
        q = self._q(q)
        return ((q >= self.lower - tol) & (q <= self.upper + tol)).all(axis=-1)

    # ---------------------------------------------------------------- FK / J
    def fk(self, q) -> np.ndarray:
        """TCP pose. q: (B, 6) -> (B, 4, 4) in the mount frame."""
        return self.chain.forward(self._q(q))[0]

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian of the TCP. q: (B, 6) -> (B, 6, 6), rows [v; w]."""
        return self.chain.forward(self._q(q), jacobian=True)[1]

    def fk_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """q: (B, 6) -> ((B, 4, 4) TCP pose, (B, 6, 6) Jacobian), one FK pass."""
        return self.chain.forward(self._q(q), jacobian=True)

    # ---------------------------------------------------------------- IK
    def sample_q(self, n: int, rng: UniformStream | np.random.Generator | None = None) -> np.ndarray:
        """(n, 6) uniform random configurations inside the limits, each joint
        restricted to [-pi, pi] (every pose is reachable within that box)."""
        lo = np.maximum(self.lower, -math.pi)
        hi = np.minimum(self.upper, math.pi)
        u = (rng if rng is not None else np.random.default_rng()).random((n, 6))
        return lo + u * (hi - lo)

    def wrap_to_reference(self, q: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Shift each revolute joint of q (N, 6) by k*2pi (k in -2..2) to be as
        close as possible to ref (N, 6) while staying inside the limits."""
        best = np.array(q, dtype=float)
        best_d = np.full_like(best, np.inf)
        for k in (-2, -1, 0, 1, 2):
            cand = q + 2 * math.pi * k
            ok = (cand >= self.lower - 1e-9) & (cand <= self.upper + 1e-9)
            d = np.where(ok, np.abs(cand - ref), np.inf)
            better = d < best_d
            best = np.where(better, cand, best)
            best_d = np.where(better, d, best_d)
        return best

    def ik(
        self,
        target,
        seeds: int = 8,
        q0=None,
        max_iters: int = 100,
        pos_tol: float = 1e-4,
        rot_tol: float = 1e-3,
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
            seed: RNG seed for the random start configurations (:class:`UniformStream`).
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
        ref = np.broadcast_to(self.home if q0 is None else self._q(q0), (B, 6))
        ref = np.clip(ref, self.lower, self.upper)
        gen = UniformStream(seed)
        init = np.empty((B, S, 6))
        init[:, 0] = ref
        if S > 1:
            init[:, 1:] = self.sample_q(B * (S - 1), gen).reshape(B, S - 1, 6)

        q = self._dls(T_t, init.reshape(B * S, 6), S, max_iters, pos_tol * 1e-2, rot_tol * 1e-2,
                      damping, lm_damping, max_step, restart_every=restart_every, gen=gen)
        q = np.clip(q, self.lower, self.upper)

        # evaluate all seeds, pick per target
        err = pose_error(np.repeat(T_t, S, axis=0), self.fk(q))
        pe = np.linalg.norm(err[:, :3], axis=-1).reshape(B, S)
        re = np.linalg.norm(err[:, 3:], axis=-1).reshape(B, S)
        ok = (pe < pos_tol) & (re < rot_tol)
        q = self.wrap_to_reference(q, np.repeat(ref, S, axis=0)).reshape(B, S, 6)
        dist = np.abs(q - ref[:, None]).sum(-1)
        score = np.where(ok, dist, 1e6 + pe / pos_tol + re / rot_tol)
        q = q[np.arange(B), score.argmin(axis=1)]
        # polish the chosen solutions (a few Newton steps: ~1e-4 -> ~1e-10)
        q = self._dls(T_t, q, 1, 10, 1e-11, 1e-11, damping, lm_damping, max_step)
        err = pose_error(T_t, self.fk(q))
        pe, re = np.linalg.norm(err[:, :3], axis=-1), np.linalg.norm(err[:, 3:], axis=-1)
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
        res = self.ik(np.broadcast_to(T, (len(q0s), 4, 4)), seeds=8, q0=q0s, max_iters=100)
        ok = res.success
        if not bool(ok.any()):
            return []
        wrapped = self.wrap_to_reference(res.q[ok], np.broadcast_to(ref, (int(ok.sum()), 6)))
        found: list[np.ndarray] = []
        for q in wrapped:
            if not any(np.max(np.abs(q - f)) < 1e-2 for f in found):
                found.append(q)
        return sorted(found, key=lambda q: float(np.abs(q - ref).sum()))

    def _dls(self, T_t, q, S, max_iters, pos_stop, rot_stop, damping, lm_damping, max_step,
             restart_every: int = 0, gen: Optional[UniformStream] = None) -> np.ndarray:
        """Batched DLS on q (B*S, 6), S seeds per target T_t (B, 4, 4).

        Only targets without a converged seed are iterated (active set).  With
        ``restart_every`` > 0, every that many iterations the seeds of still
        unsolved targets are re-sampled, except the best one (and seed 0).
        """
        B = T_t.shape[0]
        q = np.array(q, dtype=float)
        eye = np.eye(6)
        seed_ix = np.arange(S)
        active = np.arange(B)  # unsolved targets
        for it in range(max_iters):
            rows = (active[:, None] * S + seed_ix).reshape(-1)
            qa = q[rows]
            T, J = self.chain.forward(qa, jacobian=True)
            e = pose_error(np.repeat(T_t[active], S, axis=0), T)  # (n*S, 6)
            pe, re = np.linalg.norm(e[:, :3], axis=-1), np.linalg.norm(e[:, 3:], axis=-1)
            done = (pe < pos_stop) & (re < rot_stop)
            solved = done.reshape(-1, S).any(axis=1)
            lam2 = damping ** 2 + lm_damping * (e * e).sum(-1)
            Jt = J.transpose(0, 2, 1)
            A = J @ Jt + lam2[:, None, None] * eye
            dq = (Jt @ np.linalg.solve(A, e[:, :, None]))[:, :, 0]
            scale = np.minimum(max_step / np.maximum(np.abs(dq).max(axis=-1), 1e-12), 1.0)
            dq = dq * (scale * ~done)[:, None]
            q[rows] = np.clip(qa + dq, self.lower, self.upper)
            if restart_every and S > 2 and (it + 1) % restart_every == 0 and it + 1 < max_iters:
                unsolved = ~solved
                if unsolved.any():
                    cost = (pe / pos_stop + re / rot_stop).reshape(-1, S)
                    keep = np.zeros(cost.shape, dtype=bool)
                    keep[:, 0] = True
                    keep[np.arange(cost.shape[0]), cost.argmin(axis=1)] = True
                    redo = ~keep & unsolved[:, None]
                    redo_rows = rows.reshape(-1, S)[redo]
                    q[redo_rows] = self.sample_q(redo_rows.size, gen)
            active = active[~solved]
            if active.size == 0:
                break
        return q
