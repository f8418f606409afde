"""DGPMP2-ND timings on this CPU: one plan, batched throughput, warm starts.

    .venv/bin/python bench/planner.py [--states 50] [--batches 1 4 16 40] [--repeats 5]

Problems: the household cell's transfer motion (:mod:`nrp.sim.household`: the lifted cup to one
of the 4 cupboard targets, the grasped cup as attached spheres, 10 mm SDF), initialised with
the straight joint-space line to an IK solution of the target (which collides).

1. one 6-DoF trajectory of N support states (B = 1), cold start: median wall time and
   Gauss-Newton iterations (target < 0.5 s);
2. batched throughput: B problems (the 4 targets, repeated) in one call;
3. warm starts, as in SPI-DP: the goal moves by 5 mm (along -x) per "outer iteration" (10);
   Gauss-Newton iterations per re-plan when initialised with the straight line (cold) or
   with the previous plan (warm; the seed reports up to 100 down to 2-5).
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from nrp.shadow.arm import ArmModel
from nrp.shadow.planner import Planner, PlannerConfig, straight_line
from nrp.shadow.sdf import scene_sdf
from nrp.sim.cells import household as H
from nrp.sim.control import Controller

BOUNDS = ([-0.45, -0.65, -0.1], [1.05, 1.05, 1.1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=50)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 16, 40])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    ap.add_argument("--step", type=float, default=0.8, help="Gauss-Newton step rate beta")
    ap.add_argument("--settle", type=int, default=2)
    args = ap.parse_args()
    dtype = getattr(torch, args.dtype)

    cell = H.household_cell()
    ctl = Controller(cell, record=False)
    if not all(r.success for r in cell.pick(ctl)):
        raise SystemExit("pick-up failed")
    sdf = scene_sdf(cell.model, cell.data, voxel=0.01, bounds=BOUNDS)
    arm = ArmModel(mount=ctl.mount, attached=H.cup_spheres(), dtype=dtype)
    cfg = PlannerConfig(n_states=args.states, step=args.step, patience=75, settle=args.settle)
    planner = Planner(sdf, arm, cfg)
    targets = torch.tensor(cell.targets, dtype=dtype)
    start1 = torch.tensor(ctl.q(), dtype=dtype)[None]
    q_targets, ok = planner.goal_configuration(targets, start1.expand(4, 6))
    assert bool(ok.all())
    print(f"torch {torch.__version__}, {os.cpu_count()}-core CPU, torch threads 1 (set by the planner), "
          f"{args.dtype}, N = {args.states} support states (12-D), {arm.n_spheres} spheres, SDF {sdf.shape}, "
          f"step {args.step}, settle {args.settle}")
    try:
        print(f"load average {os.getloadavg()}")
    except OSError:
        pass

    def problems(B: int):
        idx = torch.arange(B) % 4
        start = start1.expand(B, 6).clone()
        return start, targets[idx], straight_line(start, q_targets[idx], cfg.n_states, cfg.duration)

    # 1. one plan
    print("\n== one 6-DoF plan (B = 1), cold start from the straight joint-space line")
    print(f"{'target':>6} {'median s':>9} {'min s':>7} {'iters':>6} {'feasible':>9} {'ms/iter':>8}")
    for t in range(4):
        start, goal, init = start1, targets[t:t + 1], straight_line(start1, q_targets[t:t + 1], cfg.n_states,
                                                                     cfg.duration)
        times, res = [], None
        for _ in range(args.repeats + 1):
            t0 = time.perf_counter()
            res = planner.plan(start, goal, init=init)
            times.append(time.perf_counter() - t0)
        times = times[1:]
        it = int(res.iterations[0])
        print(f"{t:>6} {statistics.median(times):>9.3f} {min(times):>7.3f} {it:>6} {str(bool(res.feasible[0])):>9} "
              f"{1000 * statistics.median(times) / max(it + 1, 1):>8.1f}")

    # 2. batches
    print("\n== batched throughput (one call, problems stop independently)")
    print(f"{'B':>4} {'s/call':>8} {'plans/s':>8} {'ms/plan':>8} {'feasible':>9} {'max iters':>10}")
    for B in args.batches:
        start, goal, init = problems(B)
        planner.plan(start, goal, init=init)
        t0 = time.perf_counter()
        res = planner.plan(start, goal, init=init)
        dt = time.perf_counter() - t0
        print(f"{B:>4} {dt:>8.3f} {B / dt:>8.1f} {1000 * dt / B:>8.1f} {int(res.feasible.sum()):>6}/{B} "
              f"{int(res.iterations.max()):>10}")

    # 3. warm starts
    print("\n== re-planning while the goal moves 5 mm per outer iteration (4 targets batched)")
    start, goal, init = problems(4)
    direction = torch.tensor([-1.0, 0.0, 0.0], dtype=dtype)
    prev = None
    cold_iters, warm_iters = [], []
    t_cold = t_warm = 0.0
    for k in range(10):
        g = goal.clone()
        g[:, :3] += 0.005 * k * direction
        q_goal, _ = planner.goal_configuration(g, q_targets)
        t0 = time.perf_counter()
        cold = planner.plan(start, g, init=straight_line(start, q_goal, cfg.n_states, cfg.duration))
        t_cold += time.perf_counter() - t0
        t0 = time.perf_counter()
        warm = planner.plan(start, g, init=cold.theta if prev is None else prev)
        t_warm += time.perf_counter() - t0
        prev = warm.theta.detach()
        cold_iters.append(cold.iterations.tolist())
        warm_iters.append(warm.iterations.tolist())
        print(f"  outer {k}: iterations cold {cold.iterations.tolist()}  warm {warm.iterations.tolist()}  "
              f"feasible cold {int(cold.feasible.sum())}/4 warm {int(warm.feasible.sum())}/4")
    print(f"mean iterations: cold {np.mean(cold_iters):.1f}, warm {np.mean(warm_iters[1:]):.1f} "
          f"(outer iterations 1-9); time cold {t_cold:.2f} s, warm {t_warm:.2f} s")


if __name__ == "__main__":
    main()
