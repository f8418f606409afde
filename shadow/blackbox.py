"""Black-box baselines for SPI: optimisers that only see noisy costs of executed parameter sets.

Both work in a box ``[lower, upper]`` (P,) and count their budget in *executions*: the
function ``evaluate(X (K, P), repeats) -> (K,)`` executes each row ``repeats`` times (in the
simulator) and returns the mean measured cost.

* :func:`random_search` -- uniform candidates, each executed ``repeats`` times; the one with
  the lowest mean cost wins;
* :func:`cma_es` -- CMA-ES as practitioners run it: the maintained ``cma`` package (pycma,
  Hansen's own implementation, default settings but the population size), in coordinates
  scaled to [0, 1] with pycma's bound handling; it recommends its final mean.

::

    best, log = cma_es(evaluate, lower, upper, x0, budget=1000, repeats=5, seed=0)
    log[-1]        # {'executions': 1000, 'best_cost': ..., 'mean': [...]}
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

__all__ = ["cma_es", "random_search"]

Evaluate = Callable[[np.ndarray, int], np.ndarray]


def random_search(evaluate: Evaluate, lower: np.ndarray, upper: np.ndarray, *, budget: int, repeats: int = 10,
                  seed: int = 0, x0: np.ndarray | None = None, batch: int = 10) -> tuple[np.ndarray, list[dict]]:
    """The best of ``budget // repeats`` uniform candidates (``x0`` first if given)."""
    rng = np.random.default_rng(seed)
    n = max(1, budget // repeats)
    X = rng.uniform(lower, upper, size=(n, len(lower)))
    if x0 is not None:
        X[0] = np.clip(x0, lower, upper)
    costs = np.concatenate([evaluate(X[i:i + batch], repeats) for i in range(0, n, batch)])
    best = int(np.argmin(costs))
    log = [{"executions": (i + 1) * repeats, "cost": float(c), "best_cost": float(costs[:i + 1].min())}
           for i, c in enumerate(costs)]
    return X[best], log


def cma_es(evaluate: Evaluate, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray, *, budget: int,
           repeats: int = 5, sigma: float = 0.3, popsize: int | None = None,
           seed: int = 0) -> tuple[np.ndarray, list[dict]]:
    """CMA-ES (the ``cma`` package, Hansen's pycma) from ``x0`` with step size ``sigma`` (of the
    box), in coordinates scaled to [0, 1] with pycma's bound handling, until ``budget``
    executions are spent; returns its recommendation (the final distribution mean, ``xfavorite``) and a log
    per generation. ``seed`` seeds pycma's sampling (``seed + 1``: pycma reads 0 as "random")."""
    import cma

    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    span = upper - lower
    n = len(span)
    if n < 2:
        raise ValueError(f"CMA-ES needs at least 2 parameters, got {n} (pycma does not optimise one)")
    lam = popsize or 4 + int(3 * math.log(n))
    if lam * repeats > budget:
        raise ValueError(f"CMA-ES: a budget of {budget} executions is less than one generation "
                         f"({lam} candidates x {repeats} repeats)")
    m0 = np.clip((np.asarray(x0, float) - lower) / np.where(span > 0, span, 1.0), 0, 1)
    es = cma.CMAEvolutionStrategy(m0.tolist(), sigma, {"bounds": [0.0, 1.0], "popsize": lam, "seed": int(seed) + 1,
                                                      "verbose": -9, "maxfevals": math.inf, "tolfun": 0,
                                                      "tolx": 0, "tolflatfitness": 10**9})

    def world(u: np.ndarray) -> np.ndarray:
        return np.clip(lower + np.clip(u, 0, 1) * span, lower, upper)

    spent, generation, log = 0, 0, []
    best_cost = math.inf
    while spent + lam * repeats <= budget:
        generation += 1
        U = np.array(es.ask())
        costs = np.asarray(evaluate(world(U), repeats), float)
        spent += lam * repeats
        es.tell(list(U), costs.tolist())
        best_cost = min(best_cost, float(costs.min()))
        log.append({"executions": spent, "generation": generation, "best_cost": best_cost,
                    "mean_cost": float(costs.mean()), "sigma": float(es.sigma),
                    "mean": world(np.asarray(es.result.xfavorite)).tolist()})
    return world(np.asarray(es.result.xfavorite)), log
