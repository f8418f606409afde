"""How predictable is a spiral search's success from its parameters alone?

Run: MUJOCO_GL=osmesa .venv/bin/python bench/spiral_noise.py [--sets 25] [--repeats 16] [--workers 2]

The spiral experiment (bench/spi_spiral.py) moves the hole between executions (a Gaussian
offset that the program, and so its shadow skill, never sees). For ``--sets`` parameter sets
drawn like its training data (uniform over the same box), each set runs ``--repeats`` times
with fresh hole offsets. A predictor that knows each set's true success probability p can be
right at best max(p, 1 - p) of the time; the mean of that over the sets estimates the ceiling
of a shadow skill's success-token accuracy on held-out executions (a slight overestimate for
a finite ``--repeats``). Prints the per-set success rates and the ceiling.
"""
from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np
from spi_spiral import BOX  # this folder is first on sys.path

from nrp.shadow.collect import SEARCH_PARAMS, HoleDistribution, collect, peg_search_program, sample_values


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--sigma-mm", type=float, default=None,
                    help="hole scatter (mm, both axes; default: HoleDistribution's)")
    args = ap.parse_args()
    program = peg_search_program()
    rng = np.random.default_rng(args.seed)
    sets = [sample_values(program, SEARCH_PARAMS, rng, BOX) for _ in range(args.sets)]
    values = [v for v in sets for _ in range(args.repeats)]
    holes = HoleDistribution() if args.sigma_mm is None else HoleDistribution(sigma=(args.sigma_mm / 1000,) * 2)
    runs = collect(program, len(values), values=values, holes=holes, seed=args.seed,
                   workers=args.workers)
    outcomes: dict[tuple, list[bool]] = defaultdict(list)
    for run in runs:
        outcomes[tuple(sorted(run.values.items()))].append(run.success)
    rates = np.array([np.mean(v) for v in outcomes.values()])
    print(f"{len(outcomes)} parameter sets x {args.repeats} hole offsets N({holes.mean}, {holes.sigma}) m "
          f"({len(runs)} executions, 2-core CPU)")
    print("success rate per set:", " ".join(f"{r:.2f}" for r in sorted(rates)))
    print(f"overall success {np.mean([r.success for r in runs]):.3f}; sets with 0 < p < 1: "
          f"{int(np.sum((rates > 0) & (rates < 1)))}/{len(rates)}")
    print(f"accuracy ceiling of a success predictor from the parameters: {np.mean(np.maximum(rates, 1 - rates)):.3f}")


if __name__ == "__main__":
    main()
