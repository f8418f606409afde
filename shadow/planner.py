"""DGPMP2-ND: differentiable Gaussian-process motion planning for the UR5e (seed, section 2.5).

Planning is MAP inference on a factor graph over ``N`` support states ``theta_i = [q_i, qdot_i]``
(12 numbers for our 6 joints), solved by Gauss-Newton, batched over ``B`` problems and written
in plain torch so that the whole unrolled loop is differentiable (SPI-DP, :mod:`nrp.shadow.spi_dp`,
backpropagates through it)::

    from nrp.shadow.arm import ArmModel
    from nrp.shadow.planner import Planner, PlannerConfig
    from nrp.shadow.sdf import scene_sdf
    arm = ArmModel(mount=scene.robot_mount_matrix())           # robot spheres + kinematics
    planner = Planner(scene_sdf(scene.model, scene.data), arm, PlannerConfig(n_states=50))
    q_goal = planner.goal_configuration(goal, start_q)         # (B, 6) IK, for the initial line
    result = planner.plan(start_q, goal, init=straight_line(start_q, q_goal, 50, 4.0))
    result.theta        # (B, N, 12) optimised support states;  result.q  (B, N, 6)
    result.feasible     # (B,) critical error zero: clear of obstacles, within limits, at the goal

``start_q`` is (B, 6), ``goal`` the (B, 4, 4) or (B, 7) world TCP goal pose.

Factors (residual ``r``, Jacobian ``H = dr/dtheta``, weight ``1 / sigma^2``)
    * GP prior (constant velocity, white-noise acceleration with power ``sigma_gp^2``): between
      consecutive states, ``r = Phi theta_i - theta_{i+1}``, ``Phi = [[I, dt I], [0, I]]``, with
      the inverse covariance ``Q^-1 = [[12/dt^3, -6/dt^2], [-6/dt^2, 4/dt]] / sigma_gp^2``.
    * start: ``theta_0 = [start_q, 0]`` (C-space start prior); goal velocity ``qdot_{N-1} = 0``.
    * Cartesian goal: ``r = [p - p_goal, rho * vee(skew(R R_goal^T))]`` of the TCP at the last
      state, ``H`` the TCP's geometric Jacobian (``rho`` = :attr:`PlannerConfig.rot_scale` m/rad).
      An optional C-space goal ``goal_q`` adds ``q_{N-1} - goal_q``.
    * obstacles: every collision geom of the arm and gripper is approximated by a cylinder along
      its axis (capsules and cylinders with their own radius, boxes along their longest axis),
      and the cylinder is covered by spheres along the axis (:class:`ArmModel`); each sphere of
      each state has the hinge residual ``r = max(0, epsilon + radius - sdf(centre))`` with
      ``H = -grad sdf(centre)^T J_centre(q)``. Objects held by the gripper are extra spheres in
      the TCP frame (``attached``).
    * joint limits (seed eq. 2.16): ``r = max(0, q - upper') + min(0, q - lower')`` with the
      limits shrunk by ``limit_margin``, ``H`` diagonal 0/1.
    * demonstration: per state, the TCP position (``demo`` (B, N, 3)) or pose ((B, N, 7)) minus
      the demonstration's, ``H`` the TCP Jacobian, weight ``1 / sigma_demo^2``.

Each Gauss-Newton iteration assembles the normal equations, which are block tridiagonal
(12 x 12 blocks), and solves them by a batched block Cholesky (linear in ``N``). The loop is
the seed's (Listing 2.5): ``theta += step * delta``; the *critical error* (start, goal,
obstacle, limit errors, each beyond its tolerance) decides: the best-by-critical-error iterate
is returned, the step rate decays by ``decay`` every iteration at which the critical error is
zero, and a problem stops when its critical error has not decreased for ``patience``
iterations, when its total error falls below ``threshold``, after ``max_iters`` iterations,
or (our addition, since decaying steps change nothing) once its critical error has been zero
for ``settle`` iterations. Problems stop independently; stopped ones are frozen (and no
longer computed). With ``restarts`` > 0, problems still infeasible are re-planned from their
straight line plus a random smooth joint-space bump (the seed's remedy for local minima),
the demonstration factor's sigma tripled at each restart (a demonstration to another
compartment pulls the plan into the board between, seed 3.3.2.1).

Performance: :meth:`Planner.plan` runs with one torch thread (small batched ops; on a busy
2-core CPU the thread pool makes them many times slower); do the same around a backward pass
through a plan (``torch.set_num_threads(1)``; :func:`nrp.shadow.spi_dp.spi_dp` does).

Shapes: B problems, N support states, S robot spheres. All tensors are in the planner's dtype
(float64 by default: the goal factor's weight is ~1e8 relative to the GP's).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import torch

from nrp.shadow.arm import DOF, ArmModel
from nrp.shadow.kinematics import one_thread
from nrp.shadow.sdf import SignedDistanceField

__all__ = ["FactorErrors", "PlanResult", "Planner", "PlannerConfig",
           "interpolate", "retarget", "sample", "solve_block_tridiagonal", "straight_line", "to_matrix"]

STATE = 2 * DOF


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class PlannerConfig:
    """Hyper-parameters of :class:`Planner` (lengths in m, angles in rad, time in s).

    >>> PlannerConfig(n_states=20, step=0.4).duration
    4.0
    """

    n_states: int = 50            # N support states
    duration: float = 4.0         # time from the first to the last support state
    step: float = 0.5             # Gauss-Newton step rate beta
    decay: float = 0.1            # step-rate factor per iteration with zero critical error
    patience: int = 20            # iterations without a decrease of the critical error
    max_iters: int = 100
    threshold: float = 0.0        # stop when the total error is below (0: off)
    settle: int = 2               # stop after this many iterations with zero critical error
    sigma_gp: float = 1.0         # GP acceleration noise (rad / s^1.5)
    sigma_start: float = 1e-4     # start state prior
    sigma_goal: float = 1e-4      # Cartesian goal prior (m; rotation scaled by rot_scale)
    sigma_goal_vel: float = 1e-3  # zero velocity at the goal
    sigma_obs: float = 0.01       # obstacle factor (m)
    sigma_lim: float = 1e-3       # joint limit factor (rad)
    sigma_demo: float = 0.1       # demonstration factor (m)
    epsilon: float = 0.03         # obstacle margin of the hinge (m)
    clearance: float = 0.005      # distance counted as collision-free in the critical error (m)
    limit_margin: float = 0.01    # the limit factor keeps this far inside the limits (rad)
    goal_tol: float = 1e-4        # goal position tolerance of the critical error (m)
    goal_rot_tol: float = 1e-3    # goal rotation tolerance (rad)
    start_tol: float = 1e-4       # start configuration tolerance (rad)
    rot_scale: float = 0.1        # metres per radian in pose residuals
    damping: float = 1e-9         # added to the diagonal of the normal equations
    restarts: int = 0             # re-plan infeasible problems from this many perturbed inits
    restart_bump: float = 0.6     # joint-space amplitude of a restart's perturbation (rad)

    def __post_init__(self) -> None:
        for name in ("n_states", "max_iters"):
            if getattr(self, name) < (2 if name == "n_states" else 0):
                raise ValueError(f"PlannerConfig.{name}: {getattr(self, name)} is too small")
        for name in ("duration", "step", "sigma_gp", "sigma_start", "sigma_goal", "sigma_goal_vel", "sigma_obs",
                     "sigma_lim", "sigma_demo"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PlannerConfig.{name}: must be > 0, got {getattr(self, name)}")

    @property
    def dt(self) -> float:
        """Time between support states."""
        return self.duration / (self.n_states - 1)


# --------------------------------------------------------------------------- small math


def to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """(B, 7) ``[x, y, z, qx, qy, qz, qw]`` or (B, 4, 4) -> (B, 4, 4) (differentiable)."""
    if pose.shape[-2:] == (4, 4):
        return pose
    if pose.shape[-1] != 7:
        raise ValueError(f"pose: expected (..., 7) or (..., 4, 4), got {tuple(pose.shape)}")
    q = pose[..., 3:] / pose[..., 3:].norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    rot = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], dim=-1).reshape(*pose.shape[:-1], 3, 3)
    top = torch.cat([rot, pose[..., :3, None]], dim=-1)
    bottom = torch.zeros(*pose.shape[:-1], 1, 4, dtype=pose.dtype, device=pose.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def _rot_residual(Rm: torch.Tensor, R_goal: torch.Tensor) -> torch.Tensor:
    """(..., 3) ``vee(skew(R R_goal^T))`` = sin(angle) * axis of the rotation from R_goal to R."""
    A = Rm @ R_goal.transpose(-1, -2)
    return 0.5 * torch.stack([A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]], -1)


def _rot_angle(Rm: torch.Tensor, R_goal: torch.Tensor) -> torch.Tensor:
    """(...) angle (rad) between rotations (..., 3, 3)."""
    A = Rm @ R_goal.transpose(-1, -2)
    cos = (A.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    sin = _rot_residual(Rm, R_goal).norm(dim=-1)
    return torch.atan2(sin, cos)


def solve_block_tridiagonal(D: torch.Tensor, C: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve a batch of symmetric positive definite block-tridiagonal systems by block Cholesky.

    Args:
        D: (B, N, d, d) diagonal blocks.
        C: (B, N-1, d, d) sub-diagonal blocks (``A[i+1, i] = C[i]``, ``A[i, i+1] = C[i]^T``).
        b: (B, N, d) right-hand sides.
    Returns:
        x: (B, N, d). Differentiable in D, C and b.
    """
    N = D.shape[1]
    L = torch.linalg.cholesky(D[:, 0])
    y = torch.linalg.solve_triangular(L, b[:, 0, :, None], upper=False)
    Ls, Ws, ys = [L], [], [y]
    for i in range(N - 1):
        W = torch.linalg.solve_triangular(L.transpose(-1, -2), C[:, i], upper=True, left=False)  # C L^-T
        L = torch.linalg.cholesky(D[:, i + 1] - W @ W.transpose(-1, -2))
        y = torch.linalg.solve_triangular(L, b[:, i + 1, :, None] - W @ y, upper=False)
        Ls.append(L), Ws.append(W), ys.append(y)
    x = torch.linalg.solve_triangular(Ls[-1].transpose(-1, -2), ys[-1], upper=True)
    xs = [x]
    for i in range(N - 2, -1, -1):
        x = torch.linalg.solve_triangular(Ls[i].transpose(-1, -2), ys[i] - Ws[i].transpose(-1, -2) @ x, upper=True)
        xs.append(x)
    return torch.stack(xs[::-1], dim=1)[..., 0]


def straight_line(start_q: torch.Tensor, goal_q: torch.Tensor, n_states: int, duration: float) -> torch.Tensor:
    """Support states (B, N, 12) of the straight joint-space motion start_q (B, 6) -> goal_q (B, 6),
    timed by the cubic ``3u^2 - 2u^3`` (at rest at both ends)."""
    u = torch.linspace(0, 1, n_states, dtype=start_q.dtype, device=start_q.device)[None, :, None]
    dq = (goal_q - start_q)[:, None, :]
    s, ds = 3 * u ** 2 - 2 * u ** 3, (6 * u - 6 * u ** 2) / duration
    return torch.cat([start_q[:, None, :] + s * dq, ds * dq], dim=-1)


def interpolate(theta: torch.Tensor, dt: float, per_segment: int) -> torch.Tensor:
    """GP (constant-velocity prior) interpolation of support states theta (B, N, 12) spaced ``dt``:
    (B, (N-1) * per_segment + 1, 12), ``per_segment`` samples per interval. The posterior mean
    of the white-noise-acceleration prior between two states is their cubic Hermite curve."""
    B, N, _ = theta.shape
    k = max(int(per_segment), 1)
    tau = torch.arange(k, dtype=theta.dtype, device=theta.device) / k                   # (k,)
    h00, h10 = 2 * tau ** 3 - 3 * tau ** 2 + 1, tau ** 3 - 2 * tau ** 2 + tau
    h01, h11 = -2 * tau ** 3 + 3 * tau ** 2, tau ** 3 - tau ** 2
    d00, d10 = 6 * tau ** 2 - 6 * tau, 3 * tau ** 2 - 4 * tau + 1
    d01, d11 = -6 * tau ** 2 + 6 * tau, 3 * tau ** 2 - 2 * tau
    q0, v0 = theta[:, :-1, None, :DOF], theta[:, :-1, None, DOF:]
    q1, v1 = theta[:, 1:, None, :DOF], theta[:, 1:, None, DOF:]
    c = lambda h: h[None, None, :, None]  # noqa: E731
    q = c(h00) * q0 + c(h10) * dt * v0 + c(h01) * q1 + c(h11) * dt * v1
    v = (c(d00) * q0 + c(d01) * q1) / dt + c(d10) * v0 + c(d11) * v1
    out = torch.cat([q, v], dim=-1).reshape(B, (N - 1) * k, STATE)
    return torch.cat([out, theta[:, -1:]], dim=1)


def sample(theta: torch.Tensor, dt: float, times: torch.Tensor) -> torch.Tensor:
    """GP interpolation of support states theta (B, N, 12) spaced ``dt`` at times (T,) in
    ``[0, (N-1) dt]``: (B, T, 12) (cubic Hermite, as :func:`interpolate`)."""
    N = theta.shape[1]
    t = times.to(theta.dtype).clamp(0, (N - 1) * dt)
    i = torch.clamp((t / dt).floor().long(), max=N - 2)
    tau = (t - i.to(t) * dt) / dt
    q0, v0 = theta[:, i, :DOF], theta[:, i, DOF:]
    q1, v1 = theta[:, i + 1, :DOF], theta[:, i + 1, DOF:]
    c = lambda h: h[None, :, None]  # noqa: E731
    h00, h10 = 2 * tau ** 3 - 3 * tau ** 2 + 1, tau ** 3 - 2 * tau ** 2 + tau
    h01, h11 = -2 * tau ** 3 + 3 * tau ** 2, tau ** 3 - tau ** 2
    d00, d10 = 6 * tau ** 2 - 6 * tau, 3 * tau ** 2 - 4 * tau + 1
    d01, d11 = -6 * tau ** 2 + 6 * tau, 3 * tau ** 2 - 2 * tau
    q = c(h00) * q0 + c(h10) * dt * v0 + c(h01) * q1 + c(h11) * dt * v1
    v = (c(d00) * q0 + c(d01) * q1) / dt + c(d10) * v0 + c(d11) * v1
    return torch.cat([q, v], dim=-1)


def retarget(theta: torch.Tensor, goal_q: torch.Tensor, duration: float) -> torch.Tensor:
    """Warm start for a moved goal: support states theta (B, N, 12) bent so that they end at the
    configurations goal_q (B, 6) (the difference blended in by ``3u^2 - 2u^3``, start unchanged)."""
    N = theta.shape[1]
    delta = goal_q - theta[:, -1, :DOF]
    return theta + straight_line(torch.zeros_like(delta), delta, N, duration)


# --------------------------------------------------------------------------- the planner


def _subset(res: dict, keep: torch.Tensor) -> dict:
    """The residuals of the problems ``keep`` (B,) bool (the obstacle factor's sparse rows renumbered)."""
    out = {k: tuple(t[keep] for t in v) for k, v in res.items() if k != "obstacle"}
    if "obstacle" in res:
        r, H, free, (b, n, s) = res["obstacle"]
        rows = keep[b]
        new_b = (torch.cumsum(keep.long(), 0) - 1)[b[rows]]
        out["obstacle"] = (r[keep], H[rows], free[keep], (new_b, n[rows], s[rows]))
    return out


class FactorErrors(NamedTuple):
    """Per-problem errors (B,) of support states (differentiable where noted).

    gp, demo: weighted costs ``0.5 r^T W r`` (differentiable); start, goal (m + rot_scale * rad),
    obstacle (sum over states and spheres of how far each is closer than the clearance, m; a
    sphere already closer at the fixed start state may stay as close, like MuJoCo's path
    check ignores contacts present at a path's start), limit (sum of violations, rad):
    the terms of the critical error, each zero within its tolerance; goal_pos (m), goal_rot (rad);
    clearance: (B,) least ``sdf(centre) - radius`` over states and spheres (m).
    """

    gp: torch.Tensor
    demo: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    obstacle: torch.Tensor
    limit: torch.Tensor
    goal_pos: torch.Tensor
    goal_rot: torch.Tensor
    clearance: torch.Tensor

    @property
    def critical(self) -> torch.Tensor:
        """(B,) the critical error (seed eq. 2.19)."""
        return self.start + self.goal + self.obstacle + self.limit


@dataclass
class PlanResult:
    """The output of :meth:`Planner.plan` (B problems, N states).

    theta: (B, N, 12) best-by-critical-error support states (differentiable in the inputs);
    errors: :class:`FactorErrors` of ``theta``; iterations: (B,) Gauss-Newton iterations run;
    history: critical error (B,) per iteration (list, detached).
    """

    theta: torch.Tensor
    errors: FactorErrors
    iterations: torch.Tensor
    history: list[torch.Tensor] = field(default_factory=list)

    @property
    def q(self) -> torch.Tensor:
        """(B, N, 6) joint positions."""
        return self.theta[..., :DOF]

    @property
    def qdot(self) -> torch.Tensor:
        """(B, N, 6) joint velocities."""
        return self.theta[..., DOF:]

    @property
    def feasible(self) -> torch.Tensor:
        """(B,) bool: critical error zero (clear, within limits, at start and goal)."""
        return self.errors.critical.detach() == 0


class Planner:
    """DGPMP2-ND over a signed distance field (module docs).

    Args:
        sdf: obstacles (world frame); ``None`` plans without obstacles. It is queried in its own
            dtype (float32 is faster; use float64 for finite-difference checks).
        arm: the robot model (default :class:`ArmModel` at the world origin).
        config: :class:`PlannerConfig`.
        lower, upper: (6,) joint limits (default the arm's).
    """

    def __init__(self, sdf: SignedDistanceField | None, arm: ArmModel | None = None,
                 config: PlannerConfig = PlannerConfig(), lower=None, upper=None) -> None:
        self.arm = arm if arm is not None else ArmModel()
        self.dtype, self.device = self.arm.dtype, self.arm.device
        self.sdf = sdf.to(device=self.device) if sdf is not None else None      # queried in its own dtype
        self.config = config
        self.lower = self.arm.lower if lower is None else torch.as_tensor(lower, dtype=self.dtype, device=self.device)
        self.upper = self.arm.upper if upper is None else torch.as_tensor(upper, dtype=self.dtype, device=self.device)
        if self.lower.shape != (DOF,) or self.upper.shape != (DOF,) or bool((self.upper <= self.lower).any()):
            raise ValueError("lower/upper: expected (6,) joint limits with upper > lower")

    # ------------------------------------------------------------------ inputs

    def _tensor(self, x, what: str, shape: tuple[int, ...]) -> torch.Tensor:
        t = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        if t.shape[1:] != shape[1:] or (shape[0] > 0 and t.shape[0] != shape[0]):
            raise ValueError(f"{what}: expected shape {('B',) + shape[1:]}, got {tuple(t.shape)}")
        return t

    def _inputs(self, start_q, goal, demo, goal_q):
        start_q = torch.as_tensor(start_q, dtype=self.dtype, device=self.device)
        if start_q.ndim != 2 or start_q.shape[1] != DOF:
            raise ValueError(f"start_q: expected shape (B, 6), got {tuple(start_q.shape)}")
        B, N = start_q.shape[0], self.config.n_states
        g = torch.as_tensor(goal, dtype=self.dtype, device=self.device)
        if g.shape not in ((B, 7), (B, 4, 4)):
            raise ValueError(f"goal: expected shape (B, 7) or (B, 4, 4) with B = {B}, got {tuple(g.shape)}")
        goal_T = to_matrix(g)
        if demo is not None:
            demo = torch.as_tensor(demo, dtype=self.dtype, device=self.device)
            if demo.shape not in ((B, N, 3), (B, N, 7)):
                raise ValueError(f"demo: expected shape (B, N, 3) or (B, N, 7) with B = {B}, N = {N}, "
                                 f"got {tuple(demo.shape)}")
        if goal_q is not None:
            goal_q = self._tensor(goal_q, "goal_q", (B, DOF))
        return start_q, goal_T, demo, goal_q

    def goal_configuration(self, goal, start_q, seeds: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
        """IK of the world goal poses (B, 7) or (B, 4, 4) nearest to start_q (B, 6):
        ``(q (B, 6), success (B,))`` (detached; for initial trajectories)."""
        with torch.no_grad():
            T = to_matrix(torch.as_tensor(goal, dtype=self.dtype, device=self.device))
            local = torch.linalg.inv(self.arm.mount) @ T
            res = self.arm.kin.ik(local, seeds=seeds, q0=torch.as_tensor(start_q, dtype=self.dtype))
        return res.q.to(self.dtype), res.success

    # ------------------------------------------------------------------ factors

    def _gp(self):
        c, dt = self.config, self.config.dt
        I = torch.eye(DOF, dtype=self.dtype, device=self.device)
        Phi = torch.cat([torch.cat([I, dt * I], 1), torch.cat([0 * I, I], 1)], 0)
        Qi = torch.cat([torch.cat([12 / dt ** 3 * I, -6 / dt ** 2 * I], 1),
                        torch.cat([-6 / dt ** 2 * I, 4 / dt * I], 1)], 0) / c.sigma_gp ** 2
        return Phi, Qi

    def _residuals(self, theta, start_q, goal_T, demo, goal_q):
        """All residuals, Jacobians and weights of support states theta (B, N, 12)."""
        c = self.config
        q, qd = theta[..., :DOF], theta[..., DOF:]
        st = self.arm.forward(q)
        out = {}
        # obstacle hinge (B, N, S)
        if self.sdf is not None:
            d, grad = self.sdf.query(st.centres.to(self.sdf.values.dtype))
            free = d.to(q) - self.arm.spheres[:, 3]
            r = torch.relu(c.epsilon - free)                                   # (B, N, S)
            hit = tuple((r > 0).nonzero().unbind(-1))                          # only active spheres
            H = -(grad[hit].to(q)[:, None, :] @ st.centre_jacobian(hit))[:, 0, :]   # (K, 6)
            out["obstacle"] = (r, H, free, hit)
        # joint limits (B, N, 6)
        lo, hi = self.lower + c.limit_margin, self.upper - c.limit_margin
        r_lim = torch.relu(q - hi) - torch.relu(lo - q)
        out["limit"] = (r_lim, (r_lim != 0).to(q))
        # goal pose at the last state (B, 6)
        T = st.tcp[:, -1]
        r_goal = torch.cat([T[:, :3, 3] - goal_T[:, :3, 3], c.rot_scale * _rot_residual(T[:, :3, :3], goal_T[:, :3, :3])], -1)
        J = st.tcp_jacobian[:, -1]
        H_goal = torch.cat([J[:, :3], c.rot_scale * J[:, 3:]], 1)
        out["goal"] = (r_goal, H_goal, T)
        if demo is not None:
            Tn = st.tcp
            rd = Tn[..., :3, 3] - demo[..., :3]
            Hd = st.tcp_jacobian[..., :3, :]
            if demo.shape[-1] == 7:
                Rd = to_matrix(demo)[..., :3, :3]
                rd = torch.cat([rd, c.rot_scale * _rot_residual(Tn[..., :3, :3], Rd)], -1)
                Hd = torch.cat([Hd, c.rot_scale * st.tcp_jacobian[..., 3:, :]], -2)
            out["demo"] = (rd, Hd)
        return out, st

    def errors(self, theta: torch.Tensor, start_q, goal, demo=None, goal_q=None) -> FactorErrors:
        """:class:`FactorErrors` (B,) of support states theta (B, N, 12) for the given problems."""
        start_q, goal_T, demo, goal_q = self._inputs(start_q, goal, demo, goal_q)
        res, _ = self._residuals(theta, start_q, goal_T, demo, goal_q)
        return self._errors(theta, start_q, goal_T, demo, goal_q, res)

    def _errors(self, theta, start_q, goal_T, demo, goal_q, res) -> FactorErrors:
        c = self.config
        B = theta.shape[0]
        zero = theta.new_zeros(B)
        Phi, Qi = self._gp()
        e = theta[:, :-1] @ Phi.T - theta[:, 1:]
        gp = 0.5 * ((e @ Qi) * e).sum((-1, -2))
        demo_cost = 0.5 * (res["demo"][0] ** 2).sum((-1, -2)) / c.sigma_demo ** 2 if "demo" in res else zero
        start_dev = (theta[:, 0, :DOF] - start_q).abs().amax(-1)
        start = torch.relu(start_dev - c.start_tol)
        _, _, T = res["goal"]
        gpos = (T[:, :3, 3] - goal_T[:, :3, 3]).norm(dim=-1)
        grot = _rot_angle(T[:, :3, :3], goal_T[:, :3, :3])
        goal = torch.relu(gpos - c.goal_tol) + c.rot_scale * torch.relu(grot - c.goal_rot_tol)
        if goal_q is not None:
            goal = goal + torch.relu((theta[:, -1, :DOF] - goal_q).abs().amax(-1) - c.start_tol)
        if "obstacle" in res:
            free = res["obstacle"][2]
            # a sphere already closer than the clearance at the (fixed) start may stay that close
            allowed = torch.clamp(free[:, :1].detach(), max=c.clearance) - 1e-4
            obstacle = torch.relu(allowed - free).sum((-1, -2))
            clearance = free.amin((-1, -2))
        else:
            obstacle, clearance = zero, torch.full_like(zero, math.inf)
        q = theta[..., :DOF]
        limit = (torch.relu(q - self.upper) + torch.relu(self.lower - q)).sum((-1, -2))
        return FactorErrors(gp, demo_cost, start, goal, obstacle, limit, gpos, grot, clearance)

    def _delta(self, theta, start_q, goal_T, demo, goal_q, res):
        """Gauss-Newton step (B, N, 12) of the normal equations at theta."""
        c = self.config
        B, N, _ = theta.shape
        Phi, Qi = self._gp()
        eye = torch.eye(STATE, dtype=self.dtype, device=self.device)
        e = theta[:, :-1] @ Phi.T - theta[:, 1:]                               # (B, N-1, 12)
        PtQ = Phi.T @ Qi
        D = torch.zeros(B, N, STATE, STATE, dtype=self.dtype, device=self.device) + c.damping * eye
        D = D + torch.cat([(PtQ @ Phi).expand(B, N - 1, -1, -1), D.new_zeros(B, 1, STATE, STATE)], 1) \
              + torch.cat([D.new_zeros(B, 1, STATE, STATE), Qi.expand(B, N - 1, -1, -1)], 1)
        C = (-Qi @ Phi).expand(B, N - 1, -1, -1)
        g = e @ Qi                                                               # (B, N-1, 12) = (Qi e)^T
        rhs = -torch.cat([g @ Phi, g.new_zeros(B, 1, STATE)], 1) + torch.cat([g.new_zeros(B, 1, STATE), g], 1)
        # unary factors: add H^T W H to the q-q block, -H^T W r to the rhs (per state)
        Dq = D.new_zeros(B, N, DOF, DOF)
        bq = rhs.new_zeros(B, N, DOF)
        if "obstacle" in res:
            r, H, _, (b, n, s) = res["obstacle"]
            w = 1.0 / c.sigma_obs ** 2
            Dq = Dq.index_put((b, n), w * H[:, :, None] * H[:, None, :], accumulate=True)
            bq = bq.index_put((b, n), -w * H * r[b, n, s][:, None], accumulate=True)
        r_lim, H_lim = res["limit"]
        w = 1.0 / c.sigma_lim ** 2
        Dq = Dq + w * torch.diag_embed(H_lim)
        bq = bq - w * H_lim * r_lim
        if "demo" in res:
            rd, Hd = res["demo"]
            w = 1.0 / c.sigma_demo ** 2
            Dq = Dq + w * Hd.transpose(-1, -2) @ Hd
            bq = bq - w * (Hd.transpose(-1, -2) @ rd[..., None])[..., 0]
        r_goal, H_goal, _ = res["goal"]
        w = 1.0 / c.sigma_goal ** 2
        last_q = w * H_goal.transpose(-1, -2) @ H_goal
        last_b = -w * (H_goal.transpose(-1, -2) @ r_goal[..., None])[..., 0]
        if goal_q is not None:
            last_q = last_q + w * torch.eye(DOF, dtype=self.dtype, device=self.device)
            last_b = last_b - w * (theta[:, -1, :DOF] - goal_q)
        pad_q = D.new_zeros(B, N - 1, DOF, DOF)
        Dq = Dq + torch.cat([pad_q, last_q[:, None]], 1)
        bq = bq + torch.cat([bq.new_zeros(B, N - 1, DOF), last_b[:, None]], 1)
        # start state prior and goal velocity prior (on full 12-blocks)
        ws, wv = 1.0 / c.sigma_start ** 2, 1.0 / c.sigma_goal_vel ** 2
        mu0 = torch.cat([start_q, torch.zeros_like(start_q)], -1)
        first = ws * eye.expand(B, -1, -1)
        first_b = -ws * (theta[:, 0] - mu0)
        vel = torch.diag(torch.cat([torch.zeros(DOF), torch.ones(DOF)]).to(theta)) * wv
        last = vel.expand(B, -1, -1)
        last_vb = -wv * torch.cat([torch.zeros_like(start_q), theta[:, -1, DOF:]], -1)
        zeros_mid = D.new_zeros(B, N - 2, STATE, STATE)
        D = D + torch.cat([first[:, None], zeros_mid, last[:, None]], 1)
        rhs = rhs + torch.cat([first_b[:, None], rhs.new_zeros(B, N - 2, STATE), last_vb[:, None]], 1)
        D = D + torch.nn.functional.pad(Dq, (0, DOF, 0, DOF))
        rhs = rhs + torch.nn.functional.pad(bq, (0, DOF))
        return solve_block_tridiagonal(D, C, rhs)

    # ------------------------------------------------------------------ the loop

    def plan(self, start_q, goal, init: torch.Tensor | None = None, demo=None, goal_q=None,
             config: PlannerConfig | None = None) -> PlanResult:
        """Plan B problems (module docs).

        Args:
            start_q: (B, 6) start configurations (the first state is pulled to ``[start_q, 0]``).
            goal: (B, 7) or (B, 4, 4) world TCP goal poses.
            init: (B, N, 12) initial support states (default: the straight joint-space line to
                :meth:`goal_configuration`); a previous result's ``theta`` warm-starts.
            demo: (B, N, 3) TCP positions or (B, N, 7) TCP poses of a demonstration (world).
            goal_q: (B, 6) optional C-space goal.
            config: overrides the planner's configuration for this call.
        Returns:
            :class:`PlanResult`. Differentiable in start_q, goal, init and demo.
        """
        c = config or self.config
        saved, self.config = self.config, c

        try:
            with one_thread():            # small batched ops: the thread pool only costs here
                result = self._plan(start_q, goal, init, demo, goal_q)
                gen = torch.Generator().manual_seed(0)
                for k in range(c.restarts):
                    bad = (~result.feasible).nonzero()[:, 0]
                    if bad.numel() == 0:
                        break
                    # each restart also trusts the demonstration less (it may lead into collision)
                    self.config = replace(c, sigma_demo=c.sigma_demo * 3 ** (k + 1))
                    result = self._restart(result, bad, gen, start_q, goal, demo, goal_q)
                    self.config = c
                return result
        finally:
            self.config = saved

    def _restart(self, result: PlanResult, bad: torch.Tensor, gen: torch.Generator, start_q, goal, demo,
                 goal_q) -> PlanResult:
        """Re-plan problems ``bad`` from their straight line plus a random smooth joint-space bump
        (seed 3.3.4: restarts from other initial trajectories); keep the better of the two."""
        c = self.config
        sq = torch.as_tensor(start_q, dtype=self.dtype)[bad]
        g = torch.as_tensor(goal, dtype=self.dtype)[bad]
        q_goal = result.theta[bad, -1, :DOF].detach()
        init = straight_line(sq.detach(), q_goal, c.n_states, c.duration)
        direction = torch.randn(len(bad), DOF, generator=gen, dtype=self.dtype)
        direction = direction / direction.norm(dim=-1, keepdim=True)
        u = torch.linspace(0, 1, c.n_states, dtype=self.dtype)
        init[..., :DOF] += c.restart_bump * torch.sin(math.pi * u)[None, :, None] * direction[:, None, :]
        init[..., DOF:] += (c.restart_bump * math.pi / c.duration * torch.cos(math.pi * u))[None, :, None] * direction[:, None, :]
        again = self._plan(sq, g, init, None if demo is None else torch.as_tensor(demo, dtype=self.dtype)[bad],
                           None if goal_q is None else torch.as_tensor(goal_q, dtype=self.dtype)[bad])
        better = again.errors.critical.detach() < result.errors.critical.detach()[bad]
        rows = bad[better]
        theta = result.theta.index_put((rows,), again.theta[better])
        errors = FactorErrors(*(full.index_put((rows,), new[better]) for full, new in zip(result.errors, again.errors)))
        iterations = result.iterations.clone()
        iterations[bad] += again.iterations
        return PlanResult(theta, errors, iterations, result.history)

    def _plan(self, start_q, goal, init, demo, goal_q) -> PlanResult:
        c = self.config
        start_q, goal_T, demo, goal_q = self._inputs(start_q, goal, demo, goal_q)
        B, N = start_q.shape[0], c.n_states
        if init is None:
            q_goal, _ = self.goal_configuration(goal_T, start_q.detach())
            init = straight_line(start_q.detach(), q_goal, N, c.duration)
        theta = self._tensor(init, "init", (B, N, STATE))
        step = torch.full((B,), c.step, dtype=self.dtype, device=self.device)
        best, best_err = theta, None
        min_crit = torch.full((B,), math.inf, dtype=self.dtype, device=self.device)
        patience = torch.zeros(B, dtype=torch.long, device=self.device)
        zero_run = torch.zeros(B, dtype=torch.long, device=self.device)
        iterations = torch.zeros(B, dtype=torch.long, device=self.device)
        crit_all = torch.full((B,), math.inf, dtype=self.dtype, device=self.device)
        idx = torch.arange(B, device=self.device)          # the active problems
        history = []
        for j in range(c.max_iters + 1):
            # only the active problems are evaluated and updated (stopped ones are frozen)
            th, sq, gT = theta[idx], start_q[idx], goal_T[idx]
            dm = demo[idx] if demo is not None else None
            gq = goal_q[idx] if goal_q is not None else None
            res, _ = self._residuals(th, sq, gT, dm, gq)
            err = self._errors(th, sq, gT, dm, gq, res)
            crit = err.critical.detach()
            crit_all = crit_all.index_put((idx,), crit)
            history.append(crit_all.clone())
            improved = crit <= min_crit[idx]
            decreased = (crit < min_crit[idx] * (1 - 1e-6)) | (crit == 0)
            min_crit[idx] = torch.where(improved, crit, min_crit[idx])
            best = best.index_put((idx,), torch.where(improved[:, None, None], th, best[idx]))
            if best_err is None:
                best_err = err
            else:
                best_err = FactorErrors(*(full.index_put((idx,), torch.where(improved, new, full[idx]))
                                          for new, full in zip(err, best_err)))
            patience[idx] = torch.where(decreased, torch.zeros_like(crit, dtype=torch.long), patience[idx] + 1)
            zero_run[idx] = torch.where(crit == 0, zero_run[idx] + 1, torch.zeros_like(crit, dtype=torch.long))
            total = crit + err.gp.detach() + err.demo.detach()
            stop = (patience[idx] > c.patience) | (zero_run[idx] > c.settle) | (improved & (total < c.threshold))
            if j == c.max_iters:
                stop = torch.ones_like(stop)
            keep = ~stop
            if not bool(keep.any()):
                break
            res = _subset(res, keep)
            idx, th, sq, gT = idx[keep], th[keep], sq[keep], gT[keep]
            dm = dm[keep] if dm is not None else None
            gq = gq[keep] if gq is not None else None
            step[idx] = torch.where(crit[keep] == 0, step[idx] * c.decay, step[idx])
            delta = self._delta(th, sq, gT, dm, gq, res)
            theta = theta.index_put((idx,), th + step[idx][:, None, None] * delta)
            iterations[idx] += 1
        return PlanResult(best, best_err, iterations, history)
