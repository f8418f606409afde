"""Black-box baselines for SPI: optimisers that only see noisy costs of executed parameter sets.

Both work in a box ``[lower, upper]`` (P,) and count their budget in *executions*: the
function ``evaluate(X (K, P), repeats) -> (K,)`` executes each row ``repeats`` times (in the
simulator) and returns the mean measured cost.

* :func:`random_search` -- uniform candidates, each executed ``repeats`` times; the one with
  the lowest mean cost wins;
* :func:`cma_es` -- a (mu/mu_w, lambda) CMA-ES (Hansen's tutorial defaults: rank-one and
  rank-mu covariance updates, cumulative step-size adaptation) in coordinates scaled to [0, 1],
  candidates clipped into the box; it recommends its final mean.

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
    """CMA-ES from ``x0`` with step size ``sigma`` (of the box) until ``budget`` executions are spent."""
    rng = np.random.default_rng(seed)
    span = np.asarray(upper, float) - np.asarray(lower, float)
    n = len(span)
    lam = popsize or 4 + int(3 * math.log(n))
    mu = lam // 2
    w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1 / np.sum(w ** 2)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chi = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    m = np.clip((np.asarray(x0, float) - lower) / span, 0, 1)
    C, pc, ps = np.eye(n), np.zeros(n), np.zeros(n)
    spent, generation, log = 0, 0, []
    best_cost = math.inf
    while spent + lam * repeats <= budget:
        generation += 1
        vals, vecs = np.linalg.eigh(C)
        D = np.sqrt(np.maximum(vals, 1e-20))
        Z = rng.standard_normal((lam, n))
        Y = Z @ np.diag(D) @ vecs.T
        U = np.clip(m + sigma * Y, 0, 1)
        Y = (U - m) / sigma                  # the steps actually taken (boundary handling by clipping)
        costs = evaluate(np.clip(lower + U * span, lower, upper), repeats)
        spent += lam * repeats
        order = np.argsort(costs)
        best_cost = min(best_cost, float(costs[order[0]]))
        y_w = w @ Y[order[:mu]]
        m = m + sigma * y_w
        C_inv_sqrt = vecs @ np.diag(1 / D) @ vecs.T
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * C_inv_sqrt @ y_w
        hsig = np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * generation)) < (1.4 + 2 / (n + 1)) * chi
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * y_w
        rank_mu = (Y[order[:mu]].T * w) @ Y[order[:mu]]
        C = (1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C) + cmu * rank_mu
        C = (C + C.T) / 2
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chi - 1))
        sigma = float(min(sigma, 1.0))
        log.append({"executions": spent, "generation": generation, "best_cost": best_cost,
                    "mean_cost": float(costs.mean()), "sigma": sigma,
                    "mean": np.clip(lower + np.clip(m, 0, 1) * span, lower, upper).tolist()})
    return np.clip(lower + np.clip(m, 0, 1) * span, lower, upper), log
