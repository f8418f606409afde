"""The seed's household experiment (3.3.2.1) in our simulator: 4 target poses x 10 demonstrations.

    MUJOCO_GL=osmesa .venv/bin/python bench/household.py [--demo-sigma 0.1] [--voxel 0.01]

The cell is :func:`nrp.sim.household.household_cell` (a cup on a table, a cupboard with two
compartments); the robot picks the cup up once (the sim.skills pick-up), then for every
combination of one of the 4 pre-place targets and one of the 10 programmatically generated
demonstrations (:func:`nrp.sim.household.demonstrations`: noisy, irregularly sampled grasp-point
paths, resampled to the planner's 50 states, orientation = the upright grasp) DGPMP2-ND plans
the transfer motion from the lifted cup, initialised with the straight joint-space line to an
IK solution of the target. Reported per target: how many straight initialisations collide
(MuJoCo collision query with the held cup, densified line), how many plans are feasible,
how many plans executed in the MuJoCo physics (``sim.skills.move_to_point`` with the plan as
its ``path``, from the same post-pick state) succeed without any contact along the executed
joint trajectory, the goal error after execution, iterations and planning time.
"""
from __future__ import annotations

import argparse
import copy
import time

import mujoco
import numpy as np
import torch

from nrp.formats.trajectories import COLUMNS
from nrp.shadow.arm import ArmModel
from nrp.shadow.planner import Planner, PlannerConfig, interpolate, straight_line
from nrp.shadow.sdf import scene_sdf
from nrp.sim import skills as S
from nrp.sim.cells import household as H
from nrp.sim.control import Controller
from nrp.sim.skills import joint as J

BOUNDS = ([-0.45, -0.65, -0.1], [1.05, 1.05, 1.1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, default=10)
    ap.add_argument("--demo-sigma", type=float, default=0.1, help="sigma of the demonstration factor (m)")
    ap.add_argument("--voxel", type=float, default=0.01)
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--step", type=float, default=0.4)
    ap.add_argument("--patience", type=int, default=75)
    ap.add_argument("--restarts", type=int, default=2, help="re-plans of infeasible problems from perturbed inits")
    args = ap.parse_args()
    torch.set_num_threads(1)

    cell = H.household_cell()
    ctl = Controller(cell)
    picked = cell.pick(ctl)
    if not all(r.success for r in picked):
        raise SystemExit("pick-up failed: " + "; ".join(r.reason for r in picked))
    snapshot = copy.copy(cell.data)
    q_start = ctl.q()
    t0 = time.perf_counter()
    sdf = scene_sdf(cell.model, cell.data, voxel=args.voxel, bounds=BOUNDS)
    t_sdf = time.perf_counter() - t0
    arm = ArmModel(mount=ctl.mount, attached=H.cup_spheres())
    cfg = PlannerConfig(n_states=args.states, duration=4.0, step=args.step, patience=args.patience,
                        sigma_demo=args.demo_sigma, restarts=args.restarts)
    planner = Planner(sdf, arm, cfg)
    print(f"SDF {sdf.shape} at {args.voxel * 1000:.0f} mm: {t_sdf:.1f} s ({'cached' if sdf.from_cache else 'built'}); "
          f"{arm.n_spheres} robot + cup spheres; 2-core CPU, torch threads 1")

    demos = H.demonstrations(args.demos)
    n_t, n_d, N = len(cell.targets), len(demos), cfg.n_states
    goals = torch.tensor(np.repeat(cell.targets, n_d, axis=0))                              # (40, 7)
    start = torch.tensor(q_start).expand(len(goals), 6).clone()
    upright = np.repeat(cell.targets[:, 3:][:, None], N, axis=1)                            # (4, N, 4)
    demo = torch.tensor(np.concatenate([np.concatenate([H.resample(d, N), upright[t]], axis=1)[None]
                                        for t in range(n_t) for d in demos]))                # (40, N, 7)
    q_target, ok = planner.goal_configuration(torch.tensor(cell.targets), start[:n_t])    # one IK per target
    if not bool(ok.all()):
        raise SystemExit("a target is unreachable")
    q_goal = q_target.repeat_interleave(n_d, dim=0)
    init = straight_line(start, q_goal, N, cfg.duration)

    # straight joint-space initialisations: MuJoCo collision query (held cup carried along)
    ctl.held = ctl.between_pads()
    init_hits = []
    for t in range(n_t):
        hits = ctl.path_contacts(J._densify(init[t * n_d, :, :6].numpy()))
        init_hits.append(hits[0] if hits else None)
    t0 = time.perf_counter()
    result = planner.plan(start, goals, init=init, demo=demo)
    t_plan = time.perf_counter() - t0
    dem_dist = (arm.forward(result.q).tcp[..., :3, 3] - demo[..., :3]).norm(dim=-1).mean(-1)
    init_dist = (arm.forward(init[..., :6]).tcp[..., :3, 3] - demo[..., :3]).norm(dim=-1).mean(-1)

    rows = []
    for b in range(len(goals)):
        mujoco.mj_copyData(cell.data, cell.model, snapshot)
        c = Controller(cell)
        c.held = c.between_pads()
        path = interpolate(result.theta[b:b + 1].detach(), cfg.dt, 2)[0, :, :6].numpy()
        r = S.move_to_point(c, cell.targets[b // n_d], vel=0.25, acc=0.5, path=path)
        executed = r.trajectory[:, COLUMNS.index("q1"):COLUMNS.index("q6") + 1]
        mujoco.mj_copyData(cell.data, cell.model, snapshot)
        c2 = Controller(cell, record=False)          # contacts along what the physics did
        c2.held = c2.between_pads()
        touched = c2.path_contacts(executed, first_only=True) if r.success else ["not executed"]
        rows.append((r.success, not touched, r.info.get("pos_error", np.nan), r.duration, r.reason))

    print(f"\n{n_t * n_d} plans (B = {len(goals)} in one batch): {t_plan:.2f} s, "
          f"{t_plan / len(goals) * 1000:.0f} ms per plan")
    print(f"{'target':>6} {'straight line collides':>34} {'feasible':>9} {'executed':>9} {'no contact':>11} "
          f"{'goal err mm (max)':>18} {'iters (mean)':>13} {'demo dist cm':>13}")
    total = np.zeros(4, int)
    for t in range(n_t):
        sl = slice(t * n_d, (t + 1) * n_d)
        hit = init_hits[t]
        feas = int(result.feasible[sl].sum())
        ex = sum(rows[b][0] for b in range(t * n_d, (t + 1) * n_d))
        free = sum(rows[b][0] and rows[b][1] for b in range(t * n_d, (t + 1) * n_d))
        err = max(rows[b][2] for b in range(t * n_d, (t + 1) * n_d)) * 1000
        total += (hit is not None, feas, ex, free)
        hit_text = f"yes: {hit.geom1}/{hit.geom2}" if hit is not None else "no"
        print(f"{t:>6} {hit_text:>34} {feas:>6}/{n_d} {ex:>6}/{n_d} {free:>8}/{n_d} {err:>18.3f} "
              f"{result.iterations[sl].double().mean():>13.1f} "
              f"{100 * dem_dist[sl].mean():>6.1f} ({100 * init_dist[sl].mean():.1f} init)")
    errs = np.array([r[2] for r in rows]) * 1000
    print(f"{'all':>6} {f'{total[0]}/{n_t} targets ({total[0] * n_d}/{n_t * n_d} inits)':>34} "
          f"{total[1]:>6}/{n_t * n_d} {total[2]:>6}/{n_t * n_d} {total[3]:>8}/{n_t * n_d} "
          f"{np.nanmax(errs):>18.3f} {result.iterations.double().mean():>13.1f}")
    print(f"goal error after execution: mean {np.nanmean(errs):.3f} mm, max {np.nanmax(errs):.3f} mm "
          f"(target < 1 mm); min planned clearance {result.errors.clearance.min() * 1000:.1f} mm")
    failed = [(b, r[4]) for b, r in enumerate(rows) if not (r[0] and r[1])]
    for b, why in failed[:10]:
        print(f"  plan {b}: {why}")


if __name__ == "__main__":
    main()
