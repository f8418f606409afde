"""SPI-DP: joint optimisation of motion goals and trajectories through DGPMP2-ND (seed 3.3).

A double loop (seed Fig. 3.16): the outer loop is Adam over program inputs -- here the goal
positions of B planned motions (``goal`` (B, 7), orientation kept), each inside a box domain;
the inner loop is the DGPMP2-ND planner, run unrolled so that the task objective's gradient
flows through every Gauss-Newton iteration back to the goals. Each outer iteration warm-starts
the planner with the previous outer iteration's trajectories (seed 3.3.1.3: up to ~100 inner
iterations at first, a few at the end), bent to end at an IK solution of the new goal
(:func:`nrp.shadow.planner.retarget`; without that, a goal that moved by more than the goal
tolerance costs more Gauss-Newton iterations than a fresh straight line). Going beyond the seed (its 3.3.4 proposes it), the
outer objective adds the planner's obstacle and joint-limit errors of the planned trajectory,
so the optimiser cannot push a goal into an obstacle::

    from nrp.shadow.spi_dp import spi_dp
    out = spi_dp(planner, start_q, goal, objective=lambda theta, goal: ((goal[:, :3] - aim) ** 2).sum(-1),
                 lower=goal[:, :3] - 0.1, upper=goal[:, :3] + 0.1, iterations=15, lr=0.005)
    out.goal, out.theta, out.history[-1]      # optimised goals (B, 7), trajectories (B, N, 12), stats

``objective(theta (B, N, 12), goal (B, 7)) -> (B,)`` is the task objective Phi (differentiable).
The outer objective per motion is ``Phi + w_obs * sum relu(epsilon + r - sdf)^2 + w_lim * sum
violation^2`` over all states and spheres.

:func:`optimize_trajectories` applies it to a source program: while the program runs in the
physics (:func:`nrp.shadow.planned_motion.plan_program`), each ``move_to_point``'s goal is optimised
against keeping the planned motion short and smooth while staying clear of obstacles, and the
optimised goals and paths are written back (for ``nrp optimize --trajectories``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import torch

from nrp.shadow.kinematics import one_thread
from nrp.shadow.planned_motion import plan_program
from nrp.shadow.planner import FactorErrors, Planner, PlannerConfig, PlanResult, retarget, straight_line

__all__ = ["SPIDPResult", "motion_constraint_cost", "optimize_trajectories", "spi_dp"]

Objective = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def motion_constraint_cost(planner: Planner, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable program-level motion constraints of trajectories theta (B, N, 12):
    ``(obstacle (B,), limit (B,))``: sums of squared hinge residuals ``relu(epsilon + r - sdf)``
    (m^2) over states and spheres, and of squared joint-limit violations (rad^2)."""
    q = theta[..., :6]
    st = planner.arm.forward(q)
    if planner.sdf is not None:
        d = planner.sdf.distance(st.centres.to(planner.sdf.values.dtype)).to(q)
        obstacle = (torch.relu(planner.config.epsilon - (d - planner.arm.spheres[:, 3])) ** 2).sum((-1, -2))
    else:
        obstacle = q.new_zeros(q.shape[0])
    limit = ((torch.relu(q - planner.upper) + torch.relu(planner.lower - q)) ** 2).sum((-1, -2))
    return obstacle, limit


@dataclass
class SPIDPResult:
    """Output of :func:`spi_dp`: optimised ``goal`` (B, 7) and its plan ``theta`` (B, N, 12) and
    ``errors``, of the outer iterate with the lowest outer loss among those with a feasible plan
    (the lowest loss if none is feasible), and ``history``: per outer iteration a dict with
    ``loss``, ``objective``, ``obstacle``, ``limit`` (B,) lists, ``inner`` (B,) inner iterations
    and ``feasible`` (B,)."""

    goal: torch.Tensor
    theta: torch.Tensor
    errors: FactorErrors
    history: list[dict] = field(default_factory=list)


def spi_dp(planner: Planner, start_q: torch.Tensor, goal: torch.Tensor, objective: Objective,
           lower: torch.Tensor | None = None, upper: torch.Tensor | None = None, iterations: int = 15,
           lr: float = 0.005, w_obstacle: float = 1e3, w_limit: float = 1e3, warm_start: bool = True,
           init: torch.Tensor | None = None, demo: torch.Tensor | None = None) -> SPIDPResult:
    """Optimise the goal positions of B planned motions (module docs).

    Args:
        planner: the inner planner (its configuration sets the inner loop).
        start_q: (B, 6) start configurations; goal: (B, 7) initial world goal poses.
        objective: task objective ``(theta, goal) -> (B,)`` to minimise.
        lower, upper: (B, 3) box domain of the goal positions (default: unbounded).
        iterations: outer Adam iterations; lr: outer learning rate alpha (m).
        w_obstacle, w_limit: weights of the motion constraints in the outer objective (0: the
            seed's SPI-DP, whose goals may drift into collision).
        warm_start: initialise each inner plan with the previous outer iteration's trajectories.
        init: (B, N, 12) initial trajectories of the first outer iteration (default: straight lines).
        demo: (B, N, 3 | 7) demonstration for the planner's demonstration factor.
    """

    with one_thread():            # the backward pass through the unrolled planner: 10-30x faster here
        return _spi_dp(planner, start_q, goal, objective, lower, upper, iterations, lr, w_obstacle, w_limit,
                       warm_start, init, demo)


def _spi_dp(planner, start_q, goal, objective, lower, upper, iterations, lr, w_obstacle, w_limit, warm_start,
            init, demo) -> SPIDPResult:
    dtype = planner.dtype
    start_q = torch.as_tensor(start_q, dtype=dtype)
    goal = torch.as_tensor(goal, dtype=dtype)
    if goal.ndim != 2 or goal.shape[1] != 7 or goal.shape[0] != start_q.shape[0]:
        raise ValueError(f"goal: expected shape (B, 7) with B = {start_q.shape[0]}, got {tuple(goal.shape)}")
    lo = None if lower is None else torch.as_tensor(lower, dtype=dtype).expand(goal.shape[0], 3)
    hi = None if upper is None else torch.as_tensor(upper, dtype=dtype).expand(goal.shape[0], 3)
    xyz = goal[:, :3].clone().requires_grad_(True)
    rot = goal[:, 3:]
    opt = torch.optim.Adam([xyz], lr=lr)
    cfg = planner.config
    if init is None:
        q_goal, _ = planner.goal_configuration(goal, start_q)
        init = straight_line(start_q, q_goal, cfg.n_states, cfg.duration)
    prev = init.detach()
    history = []
    result: PlanResult | None = None
    best_loss = torch.full((goal.shape[0],), float("inf"), dtype=dtype)
    best_goal, best_theta, best_err = goal.clone(), init.detach().clone(), None
    for _ in range(iterations + 1):
        g = torch.cat([xyz, rot], dim=-1)
        result = planner.plan(start_q, g, init=prev, demo=demo)
        phi = objective(result.theta, g)
        obstacle, limit = motion_constraint_cost(planner, result.theta)
        loss = phi + w_obstacle * obstacle + w_limit * limit
        history.append({"loss": loss.tolist(), "objective": phi.tolist(), "obstacle": obstacle.tolist(),
                        "limit": limit.tolist(), "inner": result.iterations.tolist(),
                        "feasible": result.feasible.tolist(), "goal": g.detach()[:, :3].tolist()})
        with torch.no_grad():       # keep each motion's best feasible outer iterate (any, if none is)
            score = loss.detach() + torch.where(result.feasible, 0.0, 1e9)
            better = score < best_loss
            best_loss = torch.where(better, score, best_loss)
            best_goal = torch.where(better[:, None], g.detach(), best_goal)
            best_theta = torch.where(better[:, None, None], result.theta.detach(), best_theta)
            errs = FactorErrors(*(e.detach() for e in result.errors))
            best_err = errs if best_err is None else FactorErrors(
                *(torch.where(better, new, old) for new, old in zip(errs, best_err)))
        if len(history) > iterations:
            break
        opt.zero_grad()
        loss.sum().backward()
        opt.step()
        with torch.no_grad():
            if lo is not None:
                xyz.copy_(torch.maximum(xyz, lo))
            if hi is not None:
                xyz.copy_(torch.minimum(xyz, hi))
        if warm_start:       # the previous plan, bent to end at an IK solution of the new goal
            theta = result.theta.detach()
            q_goal, ok = planner.goal_configuration(torch.cat([xyz, rot], -1).detach(), theta[:, -1, :6], seeds=1)
            q_goal = torch.where(ok[:, None], q_goal, theta[:, -1, :6])
            prev = retarget(theta, q_goal, cfg.duration)
        else:
            q_goal, _ = planner.goal_configuration(torch.cat([xyz, rot], -1).detach(), start_q)
            prev = straight_line(start_q, q_goal, cfg.n_states, cfg.duration)
    return SPIDPResult(best_goal, best_theta, best_err, history)


def optimize_trajectories(program, scene, iterations: int = 10, lr: float = 0.005, domain: float = 0.03,
                          voxel: float = 0.02, config=None, w_length: float = 1.0):
    """SPI-DP on a source program's planned motions (for ``nrp optimize --trajectories``).

    The program runs in the scene's physics (:func:`nrp.shadow.planned_motion.plan_program`); at each
    ``move_to_point`` the planned motion's goal position is optimised by :func:`spi_dp` within
    +-``domain`` m of its value against ``w_length * (joint path length)^2`` plus a small GP
    smoothness term plus the motion constraints, and the skill runs with the optimised goal and
    its plan as ``path``. (A task objective of the whole program would replace this one.)

    Returns:
        ``(optimised program, {skill path: SPIDPResult}, [MotionPlan, ...])``.
    """

    cfg = config or PlannerConfig(restarts=1)
    results: dict[str, SPIDPResult] = {}

    def refine(where: str, planner: Planner, start: torch.Tensor, goal: torch.Tensor, plan: PlanResult):
        Phi, _ = planner._gp()

        def objective(theta: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
            q = theta[..., :6]
            length = (q[:, 1:] - q[:, :-1]).norm(dim=-1).sum(-1)
            e = theta[:, :-1] @ Phi.T - theta[:, 1:]
            return w_length * length ** 2 + 1e-3 * (e ** 2).sum((-1, -2))

        inner = Planner(planner.sdf, planner.arm, dataclasses.replace(planner.config, restarts=0))
        res = spi_dp(inner, start, goal, objective, lower=goal[:, :3] - domain, upper=goal[:, :3] + domain,
                     iterations=iterations, lr=lr, init=plan.theta.detach())
        results[where] = res
        final = planner.plan(start, res.goal, init=res.theta)
        return res.goal, final

    optimised, plans = plan_program(program, scene, cfg, voxel=voxel, refine=refine)
    return optimised, results, plans
