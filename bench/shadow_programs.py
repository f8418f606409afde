"""Speed of shadow programs: forward pass, SPI iterations, training throughput.

    .venv/bin/python bench/shadow_programs.py [--threads 1] [--batch 256] [--steps 500] [--strides 1,10]

Prints, for a spiral-search shadow skill as its prior alone and with neural adapters of two
sizes (the seed's 4 x 128 GRUs and the 3 x 64 of bench/spi_spiral.py), each at the temporal
strides of ``--strides`` (1: GRUs on every step; 10: the default of shadow.train.TrainConfig;
random weights, the speed does not depend on them):

* the forward pass of ``--batch`` spiral searches x ``--steps`` steps, and of ``--batch`` whole
  touch-and-search programs (30 touch steps, a prior, then the search's ``--steps - 30``:
  ``--steps`` in all), without gradients (target < 100 ms),
* 200 SPI iterations (16 starts, forward + backward, the touch-and-search program with
  ``--steps`` search steps; target < 10 s),
* training throughput (executions per second; batches of 32, forward + backward + AdamW).

Times are the best of ``--repeats`` runs after one warm-up run (torch's one-off imports excluded).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np
import torch


def best_of(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--strides", default="1,10", help="comma-separated adapter strides (default 1,10)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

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

    print(f"torch {torch.__version__}, {args.threads} thread(s), 2-core CPU (shared)")
    from nrp.shadow.params import ParamLayout

    layout = ParamLayout.of(program)
    xp = torch.tensor(np.tile(layout.values(program), (B, 1)), dtype=torch.float32)
    search_cols = [c for path in layout.paths if path.startswith("peg/search.") for c in
                   range(layout.slices[path].start, layout.slices[path].stop)]
    xp[:, search_cols] = x
    s0 = start.clone()
    s0[:, 18] = 5.0
    print(f"{'spiral shadow skill':<32} {'forward ' + str(B) + 'x' + str(L):>16} {'program ' + str(B) + 'x' + str(L):>16}"
          f" {'SPI ' + str(args.iterations) + ' it':>12} {'train (exec/s)':>15}")
    for label, size in rows:
        ad = None if size is None else adaptation(*size, L)
        skill = ShadowSkill("spiral_search_relative", L, 0.1, ad).eval()
        with torch.no_grad():
            fwd = best_of(lambda: skill(x, start), args.repeats)
        touch = ShadowSkill("move_linear_relative_contact", 30, 0.1)
        search = ShadowSkill("spiral_search_relative", L - 30, 0.1, None if ad is None else
                             adaptation(size[0], size[1], size[2], L - 30)).eval()
        whole = ShadowProgram(program, {"peg/touch": touch, "peg/search": search})
        with torch.no_grad():
            fwd_program = best_of(lambda: whole(xp, s0), args.repeats)
        shadow = ShadowProgram(program, {"peg/touch": touch, "peg/search": skill})
        t = time.perf_counter()
        optimize(program, "fail+0.02*cycle", shadow=shadow, iterations=args.iterations, starts=16,
                 freeze=["peg/touch"], start_state=s0[0], keep_irrelevant=True)
        spi = time.perf_counter() - t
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
        print(f"{label:<32} {fwd * 1000:>13.0f} ms {fwd_program * 1000:>13.0f} ms {spi:>10.2f} s {train:>15.1f}")


if __name__ == "__main__":
    main()
