"""Speed of shadow programs: forward pass against the matmul limit, SPI iterations, training throughput.

    .venv/bin/python bench/shadow_programs.py [--threads N] [--batch 256] [--steps 500] [--strides 1,10]
    .venv/bin/python bench/shadow_programs.py --strides 10       # about 1 min on a loaded 2-core machine

First the limit, measured in the same run: the GFLOP/s of torch's matmul on ``--threads``
threads (default: the cores free now, :func:`nrp.api.machine.torch_threads`), the best of a
large square product and of the adapter's own largest product. Then, for a spiral-search shadow
skill as its prior alone and with neural adapters of two sizes (the 3 x 64 GRUs of
bench/spi_spiral.py and the seed's 4 x 128), each at the temporal strides of ``--strides`` (1:
GRUs on every step; 10: the default of shadow.train.TrainConfig; random weights, the speed does
not depend on them):

* the forward pass of ``--batch`` spiral searches x ``--steps`` steps without gradients, the
  adapter's matmul FLOPs, the time those take at the measured rate (the limit) and the ratio of
  the forward to it (target: the 3 x 64 adapter at stride 10 within 2x),
* the forward pass of ``--batch`` whole touch-and-search programs (30 touch steps, then the
  search's ``--steps - 30``),
* 200 SPI iterations (16 starts, forward + backward, the touch-and-search program with
  ``--steps`` search steps; target with the 3 x 64 adapter at stride 10: < 5 s),
* training throughput (executions per second; batches of 32, forward + backward + AdamW).

Times are the best of ``--repeats`` runs after one warm-up run (torch's one-off imports
excluded); the load average is printed before and after (the machine may be shared).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np
import torch

from nrp.api.machine import retain_freed_memory, torch_threads


#: The clock of every figure: the process's CPU time on one torch thread (the machine may be
#: shared: time spent waiting for a core is not the program's), else wall time (set in main).
clock = time.process_time


def best_of(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append(clock() - t)
    return min(times)


def matmul_rate(shapes: list[tuple[int, int, int]], repeats: int) -> tuple[float, str]:
    """The best GFLOP/s of ``torch.mm`` over products (m, k) @ (k, n) of ``shapes``, and which."""
    best, which = 0.0, ""
    for m, k, n in shapes:
        a, b = torch.randn(m, k), torch.randn(k, n)
        count = max(1, int(2e8 // (2 * m * k * n)))            # about 0.2 GFLOP per timed run

        def run():
            for _ in range(count):
                torch.mm(a, b)

        rate = 2 * m * k * n * count / best_of(run, repeats) / 1e9
        if rate > best:
            best, which = rate, f"({m} x {k}) @ ({k} x {n})"
    return best, which


def adapter_flops(batch: int, steps: int, hidden: int, layers: int, stride: int, params: int = 9,
                  width: int = 22) -> float:
    """Multiply-add FLOPs of a NeuralAdapter's matrix products on ``batch`` x ``steps``: input
    layer, each GRU's input and hidden projections (3 gates), output layer, on ceil(steps/stride) steps."""
    m = batch * -(-steps // stride)
    return 2.0 * m * ((width + params) * hidden + layers * 2 * hidden * 3 * hidden + hidden * width)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: the cores free now)")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--strides", default="1,10", help="comma-separated adapter strides (default 1,10)")
    args = ap.parse_args()
    load_before = os.getloadavg()
    threads = args.threads or torch_threads()
    retained = retain_freed_memory()                # as the nrp CLI does
    torch.set_num_threads(threads)
    global clock
    clock = time.process_time if threads == 1 else time.perf_counter

    from nrp.shadow.adapters import Adaptation, MinMax, NeuralAdapter, trajectory_loss
    from nrp.shadow.collect import peg_search_program
    from nrp.shadow.program import ShadowProgram
    from nrp.shadow.skills import ShadowSkill
    from nrp.shadow.spi import optimize

    program = peg_search_program()
    rng = np.random.default_rng(0)
    B, L = args.batch, args.steps
    x = np.tile([3.0, 25.0, 0.002, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0], (B, 1))
    x[:, 4:6] = rng.uniform(0.002, 0.02, (B, 2))
    x[:, 6] = rng.uniform(0.0005, 0.005, B)
    x[:, 7] = rng.uniform(0.005, 0.05, B)
    x[:, 8] = rng.uniform(0.05, 0.5, B)
    x = torch.tensor(x, dtype=torch.float32)
    start = torch.zeros(B, 22)
    start[:, 2:5] = torch.tensor([0.45, -0.2, 0.12])
    start[:, 5] = 1.0

    def adaptation(hidden: int, layers: int, stride: int, steps: int) -> Adaptation:
        bare = ShadowSkill("spiral_search_relative", steps, 0.1)
        with torch.no_grad():
            prior = bare.prior(x[:32], start[:32])
        return Adaptation(NeuralAdapter(9, hidden, layers, stride=stride), MinMax.fit(x),
                          MinMax.for_trajectories(prior))

    strides = [int(s) for s in args.strides.split(",")]
    rows: list[tuple[str, tuple[int, int, int] | None]] = [("prior only", None)]
    for hidden, layers, name in ((64, 3, "3 x 64"), (128, 4, "4 x 128 (seed)")):
        rows += [(f"adapter {name}, stride {s}", (hidden, layers, s)) for s in strides]

    shapes = [(1024, 1024, 1024), (B * -(-L // 10), 64, 192)]      # a large square one, the GRUs' input projection
    rate, which = matmul_rate(shapes, args.repeats)
    print(f"torch {torch.__version__}, {threads} thread(s) of {os.cpu_count()} CPUs, load average "
          f"{load_before[0]:.2f} before; times are {'CPU' if clock is time.process_time else 'wall'} times "
          f"(SPI also wall); freed memory retained: {retained}")
    print(f"matmul: {rate:.1f} GFLOP/s (best of {which}); measured again before each row's forward, "
          f"whose limit and ratio use that rate")
    from nrp.shadow.params import ParamLayout

    layout = ParamLayout.of(program)
    xp = torch.tensor(np.tile(layout.values(program), (B, 1)), dtype=torch.float32)
    search_cols = [c for path in layout.paths if path.startswith("peg/search.") for c in
                   range(layout.slices[path].start, layout.slices[path].stop)]
    xp[:, search_cols] = x
    s0 = start.clone()
    s0[:, 18] = 5.0
    print(f"{'spiral shadow skill':<32} {'forward ' + str(B) + 'x' + str(L):>16} {'GFLOP/s':>8} {'GFLOP':>6} "
          f"{'limit':>8} {'ratio':>6} {'program ' + str(B) + 'x' + str(L):>16} "
          f"{'SPI ' + str(args.iterations) + ' it (wall)':>19} {'train (exec/s)':>15}")
    warm = ShadowProgram(program, {"peg/touch": ShadowSkill("move_linear_relative_contact", 30, 0.1),
                                   "peg/search": ShadowSkill("spiral_search_relative", L, 0.1)})
    optimize(program, "fail+0.02*cycle", shadow=warm, iterations=1, starts=16, freeze=["peg/touch"],
             start_state=s0[0], keep_irrelevant=True)            # one-off costs of a first SPI run (lazy imports)
    for label, size in rows:
        ad = None if size is None else adaptation(*size, L)
        skill = ShadowSkill("spiral_search_relative", L, 0.1, ad).eval()
        rate = matmul_rate(shapes, args.repeats)[0]
        with torch.no_grad():
            fwd = best_of(lambda: skill(x, start), args.repeats)
        touch = ShadowSkill("move_linear_relative_contact", 30, 0.1)
        search = ShadowSkill("spiral_search_relative", L - 30, 0.1, None if ad is None else
                             adaptation(size[0], size[1], size[2], L - 30)).eval()
        whole = ShadowProgram(program, {"peg/touch": touch, "peg/search": search})
        with torch.no_grad():
            fwd_program = best_of(lambda: whole(xp, s0), args.repeats)
        shadow = ShadowProgram(program, {"peg/touch": touch, "peg/search": skill})
        t, wall = clock(), time.perf_counter()
        optimize(program, "fail+0.02*cycle", shadow=shadow, iterations=args.iterations, starts=16,
                 freeze=["peg/touch"], start_state=s0[0], keep_irrelevant=True)      # on one thread (shadow.spi)
        spi, spi_wall = clock() - t, time.perf_counter() - wall
        train = float("nan")
        if ad is not None:
            ad.train()
            optim = torch.optim.AdamW(ad.parameters(), lr=1e-3)
            with torch.no_grad():
                prior = skill.prior(x[:32], start[:32])
            target = ad.loss_target(prior)

            def step():
                optim.zero_grad()
                trajectory_loss(ad.raw(x[:32], prior), target).backward()
                optim.step()

            train = 32 / best_of(step, args.repeats)
            ad.eval()
        flops = 0.0 if size is None else adapter_flops(B, L, size[0], size[1], size[2])
        limit = flops / (rate * 1e9)
        bound = (f"{flops / 1e9:>6.2f} {limit * 1000:>5.0f} ms {fwd / limit:>5.1f}x" if size is not None
                 else f"{'':>6} {'':>8} {'':>6}")
        print(f"{label:<32} {fwd * 1000:>13.0f} ms {rate:>8.1f} {bound} {fwd_program * 1000:>13.0f} ms "
              f"{spi:>7.2f} s ({spi_wall:5.1f} s) {train:>15.1f}", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} after")


if __name__ == "__main__":
    main()
