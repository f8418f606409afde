"""Throughput of the batched UR5e kinematics (sim.kinematics) on this CPU.

    .venv/bin/python bench/kinematics.py [--threads 1 2] [--batches 1 256]

Prints FK, Jacobian and IK timings for each torch thread count and batch
size, and compares our damped-least-squares IK with pytorch-kinematics'
PseudoInverseIK on the same targets and seeds.  IK targets are FK poses of
random in-limit configurations (reachable); success = pos < 1e-4 m and
rot < 1e-3 rad.
"""
from __future__ import annotations

import argparse
import os
import time

import torch

from nrp.sim.kinematics import Kinematics


def timeit(fn, min_time=0.5, min_reps=3):
    fn()  # warm-up
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_time and reps >= min_reps:
            return dt / reps


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args()

    kin = Kinematics(dtype=torch.float64)
    print(f"torch {torch.__version__}, cpu count {os.cpu_count()}, dtype float64, seeds/target {args.seeds}")
    try:
        print(f"load average {os.getloadavg()}")
    except OSError:
        pass
    gen = torch.Generator().manual_seed(0)
    for nt in args.threads:
        torch.set_num_threads(nt)
        print(f"\n== torch threads: {nt}")
        print(f"{'B':>5} {'FK ms':>9} {'FK poses/s':>11} {'Jac ms':>9} | "
              f"{'IK':>4} {'ms':>9} {'targets/s':>10} {'success':>8} {'max pos err':>12} {'max rot err':>12}")
        for B in args.batches:
            q = kin.sample_q(B, gen)
            targets = kin.fk(q)
            t_fk = timeit(lambda: kin.fk(q))
            t_j = timeit(lambda: kin.jacobian(q))
            for method in ("dls", "pk"):
                res = kin.ik(targets, seeds=args.seeds, method=method)
                t_ik = timeit(lambda: kin.ik(targets, seeds=args.seeds, method=method), min_time=1.0, min_reps=2)
                ok = res.success
                pe = res.pos_err[ok].max().item() if ok.any() else float("nan")
                re = res.rot_err[ok].max().item() if ok.any() else float("nan")
                head = (f"{B:>5} {t_fk * 1e3:>9.3f} {B / t_fk:>11.0f} {t_j * 1e3:>9.3f} |"
                        if method == "dls" else " " * 38 + "|")
                print(f"{head} {method:>4} {t_ik * 1e3:>9.1f} {B / t_ik:>10.1f} "
                      f"{ok.double().mean().item():>8.1%} {pe:>12.2e} {re:>12.2e}")


if __name__ == "__main__":
    main()
