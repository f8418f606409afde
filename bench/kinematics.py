"""Throughput of the batched UR5e kinematics on this CPU: numpy (sim.kinematics) and torch (shadow.kinematics).

    .venv/bin/python bench/kinematics.py [--threads 1 2] [--batches 1 256] [--seeds 8]

Prints, per batch size, FK, Jacobian and IK timings of the numpy kinematics (what grounding,
the skills and, through it, the shadow priors and planner solve IK with), then per torch
thread count the differentiable torch FK and Jacobian, and pytorch-kinematics'
``PseudoInverseIK`` on the same targets from the same start configurations, for comparison
with our damped least squares. IK targets are FK poses of random in-limit configurations
(reachable); success = pos < 1e-4 m and rot < 1e-3 rad.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
import pytorch_kinematics as pk
import torch

from nrp.shadow.kinematics import Kinematics as TorchKinematics
from nrp.sim.kinematics import Kinematics, UniformStream, pose_error


def timeit(fn, min_time=0.5, min_reps=3):
    fn()  # warm-up
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_time and reps >= min_reps:
            return dt / reps


def pk_ik(tkin: TorchKinematics, kin: Kinematics, targets: np.ndarray, seeds: int, max_iters: int = 100):
    """pytorch-kinematics' PseudoInverseIK from the start configurations our IK uses (HOME_Q and
    ``seeds - 1`` random ones of seed 0), tolerances 100x tighter than success as ours: (B,) success."""
    B = len(targets)
    init = np.empty((B, seeds, 6))
    init[:, 0] = kin.home
    if seeds > 1:
        init[:, 1:] = kin.sample_q(B * (seeds - 1), UniformStream(0)).reshape(B, seeds - 1, 6)
    init_t = torch.as_tensor(init)
    solver = pk.PseudoInverseIK(
        tkin.chain, pos_tolerance=1e-6, rot_tolerance=1e-5, retry_configs=init_t[0],
        joint_limits=torch.stack([tkin.lower, tkin.upper], dim=1), max_iterations=max_iters,
        early_stopping_any_converged=True, early_stopping_no_improvement=None, enforce_joint_limits=True)
    solver.initial_config = init_t  # per-target seeds (B, S, 6)
    sol = solver.solve(pk.Transform3d(matrix=torch.as_tensor(targets), dtype=torch.float64))
    q = torch.clamp(sol.solutions.reshape(B * seeds, 6), tkin.lower, tkin.upper).numpy()
    err = pose_error(np.repeat(targets, seeds, axis=0), kin.fk(q))
    ok = (np.linalg.norm(err[:, :3], axis=-1) < 1e-4) & (np.linalg.norm(err[:, 3:], axis=-1) < 1e-3)
    return ok.reshape(B, seeds).any(axis=1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args()

    kin, tkin = Kinematics(), TorchKinematics(dtype=torch.float64)
    print(f"numpy {np.__version__}, torch {torch.__version__}, cpu count {os.cpu_count()}, float64, "
          f"seeds/target {args.seeds}, load average {os.getloadavg()}")
    rng = np.random.default_rng(0)
    cases = {}
    print("\n== numpy (sim.kinematics: FK, Jacobian, damped least squares IK)")
    print(f"{'B':>5} {'FK ms':>9} {'FK poses/s':>11} {'Jac ms':>9} | {'IK ms':>9} {'targets/s':>10} "
          f"{'success':>8} {'max pos err':>12} {'max rot err':>12}")
    for B in args.batches:
        q = kin.sample_q(B, rng)
        targets = kin.fk(q)
        cases[B] = q, targets
        t_fk = timeit(lambda: kin.fk(q))
        t_j = timeit(lambda: kin.jacobian(q))
        res = kin.ik(targets, seeds=args.seeds)
        t_ik = timeit(lambda: kin.ik(targets, seeds=args.seeds), min_time=1.0, min_reps=2)
        ok = res.success
        pe = res.pos_err[ok].max() if ok.any() else float("nan")
        re = res.rot_err[ok].max() if ok.any() else float("nan")
        print(f"{B:>5} {t_fk * 1e3:>9.3f} {B / t_fk:>11.0f} {t_j * 1e3:>9.3f} | {t_ik * 1e3:>9.1f} "
              f"{B / t_ik:>10.1f} {ok.mean():>8.1%} {pe:>12.2e} {re:>12.2e}")
    for nt in args.threads:
        torch.set_num_threads(nt)
        print(f"\n== torch threads: {nt} (shadow.kinematics FK and Jacobian; pytorch-kinematics PseudoInverseIK)")
        print(f"{'B':>5} {'FK ms':>9} {'FK poses/s':>11} {'Jac ms':>9} | {'pk IK ms':>9} {'targets/s':>10} "
              f"{'success':>8}")
        for B in args.batches:
            q, targets = cases[B]
            qt = torch.as_tensor(q)
            t_fk = timeit(lambda: tkin.fk(qt))
            t_j = timeit(lambda: tkin.jacobian(qt))
            ok = pk_ik(tkin, kin, targets, args.seeds)
            t_ik = timeit(lambda: pk_ik(tkin, kin, targets, args.seeds), min_time=1.0, min_reps=2)
            print(f"{B:>5} {t_fk * 1e3:>9.3f} {B / t_fk:>11.0f} {t_j * 1e3:>9.3f} | {t_ik * 1e3:>9.1f} "
                  f"{B / t_ik:>10.1f} {ok.mean():>8.1%}")


if __name__ == "__main__":
    main()
