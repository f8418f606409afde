"""Shadow Program Inversion (SPI): gradient descent over a program's inputs through its shadow.

The shadow program is frozen (weights fixed, dropout off); Adam moves the program's inputs to
minimise a task objective (:mod:`nrp.shadow.objectives`) of the predicted trajectory (seed 3.1,
Listing 3.1). Beyond the seed:

* inputs stay inside their declared domains, narrowed to the data domain of the trained
  shadow skills (:meth:`nrp.shadow.program.ShadowProgram.bounds`): Adam works on coordinates
  scaled to [0, 1] over that box (``lr=0.01`` moves about 1 % of a domain per step) and every
  step is projected back into it (ordering constraints such as ``min_force <= max_force`` too);
* any subset is frozen (``freeze``: parameter paths, skills ``sub/skill`` or subprograms);
  parameters without a domain (poses, booleans) never move;
* ``starts`` starting points are optimised in one batch -- the program's own values and
  uniform random points of the box -- and the best point seen is kept;
* the result is written back into the source program, with a readable diff::

    from nrp.shadow.spi import optimize
    result = optimize(program, "fail+0.02*cycle", models="out/models", freeze=["peg/touch"])
    result.program.save("optimized.json")
    print(result.diff)                       # peg/search.extents_x: 0.005 m -> 0.0131 m ...
    result.initial, result.final, result.history[:3]

``models`` is a folder of shadow-skill checkpoints (default :func:`nrp.shadow.program.default_models_dir`,
``$NRP_SHADOW_MODELS`` or ``~/.cache/nrp/shadow``, when it exists; else every skill is its prior).
"""
from __future__ import annotations

import difflib
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from nrp.formats.program import Program, diff
from nrp.formats.program_text import to_text
from nrp.shadow.kinematics import one_thread
from nrp.shadow.objectives import Objective, parse_objective
from nrp.shadow.program import ShadowProgram, default_models_dir

__all__ = ["ONE_THREAD_STARTS", "SPIResult", "invert", "optimize", "prune"]

#: Up to this many starts, SPI runs torch on one thread: its small batches are bound by the
#: GRUs' step-by-step latency, not by arithmetic (bench/shadow_programs.py, 200 iterations of 16 starts,
#: runs at about the same time: 7.1 vs 7.9 s and 9.1 vs 10.6 s on one vs two threads).
ONE_THREAD_STARTS = 64


@dataclass
class SPIResult:
    """The outcome of :func:`optimize`.

    ``program`` the optimised source program; ``history`` the best objective among the starts
    at each iteration; ``initial`` / ``final`` the objective of the given / optimised program
    (predicted by the shadow); ``diff`` the changed parameters, one per line; ``text_diff`` a
    unified diff of the text forms; ``parts`` each objective term before and after;
    ``stopped`` whether ``should_stop`` ended it early; ``trajectories`` the predicted (L, 22)
    ``initial`` and ``optimised`` trajectories and the optimised program's ``prior``.
    """

    program: Program
    history: list[float]
    initial: float
    final: float
    diff: str
    text_diff: str
    objective: str
    changes: dict[str, tuple[Any, Any]] = field(default_factory=dict)
    parts: dict[str, tuple[float, float]] = field(default_factory=dict)
    iterations: int = 0
    starts: int = 1
    stopped: bool = False
    trajectories: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict[str, Any]:
        """A JSON-able summary (the optimised program in ``nrp-program/1`` form included)."""
        plain = lambda v: list(v) if isinstance(v, tuple) else v  # noqa: E731
        return {"objective": self.objective, "initial": self.initial, "final": self.final,
                "history": list(self.history), "iterations": self.iterations, "starts": self.starts,
                "stopped": self.stopped, "diff": self.diff.splitlines(),
                "changes": {k: [plain(a), plain(b)] for k, (a, b) in self.changes.items()},
                "parts": {k: list(v) for k, v in self.parts.items()}, "program": self.program.to_json()}


def invert(shadow: ShadowProgram, x0: np.ndarray, objective: Objective, start: torch.Tensor, *,
           free: np.ndarray, lower: np.ndarray, upper: np.ndarray, iterations: int = 200, starts: int = 16,
           lr: float = 0.01, seed: int = 0, progress: Callable[[int, int, float], None] | None = None,
           should_stop: Callable[[], bool] | None = None) -> tuple[np.ndarray, list[float], bool]:
    """The inputs (P,) minimising ``objective(shadow(x, start))`` from ``x0`` (P,) over the box
    ``[lower, upper]`` in the ``free`` (P,) components; returns ``(best x, history, stopped)``."""
    P = len(x0)
    lo = torch.as_tensor(np.where(free, lower, x0), dtype=torch.float32)
    span = torch.as_tensor(np.where(free, upper - lower, 0.0), dtype=torch.float32)
    base = torch.as_tensor(x0, dtype=torch.float32)
    mask = torch.as_tensor(free)
    gen = torch.Generator().manual_seed(seed)
    z0 = torch.where(span > 0, (base - lo) / span.clamp(min=1e-12), torch.zeros(P)).clamp(0, 1)
    z = torch.cat([z0[None], torch.rand(max(starts, 1) - 1, P, generator=gen)]).requires_grad_(True)
    starts = z.shape[0]
    s0 = start.reshape(1, -1).expand(starts, -1)
    dt = shadow.step_dt
    layout = shadow.layout

    def inputs(zz: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, lo + zz * span, base)

    optim = torch.optim.Adam([z], lr=lr)
    best = torch.full((starts,), float("inf"))
    best_z = z.detach().clone()
    history: list[float] = []
    stopped = False
    for it in range(iterations + 1):
        optim.zero_grad()
        cost = objective(shadow(inputs(z), s0), dt)
        with torch.no_grad():
            better = cost < best
            best = torch.where(better, cost.detach(), best)
            best_z[better] = z.detach()[better]
        history.append(float(cost.detach().min()))
        if progress is not None:
            progress(it, iterations, float(best.min()))
        if it == iterations:
            break
        if should_stop is not None and should_stop():
            stopped = True
            break
        cost.sum().backward()
        optim.step()
        with torch.no_grad():                  # project back into the box, ordered pairs repaired
            x = layout.project(inputs(z.clamp(0, 1)).numpy())
            z.copy_(torch.where(span > 0, (torch.as_tensor(x, dtype=torch.float32) - lo) / span.clamp(min=1e-12),
                                torch.zeros_like(z)))
    winner = int(torch.argmin(best))
    return inputs(best_z[winner:winner + 1])[0].detach().numpy().astype(float), history, stopped


def prune(shadow: ShadowProgram, objective: Objective, start: torch.Tensor, x0: np.ndarray, x: np.ndarray,
          tolerance: float = 1e-3) -> np.ndarray:
    """``x`` (P,) with every parameter put back to its value in ``x0`` (P,) whose change does not
    lower the objective by more than ``tolerance`` (relative): the diff keeps only changes that matter."""
    layout = shadow.layout

    def cost(v: np.ndarray) -> float:
        with torch.no_grad():
            return float(objective(shadow(torch.as_tensor(v[None], dtype=torch.float32), start[None]),
                                   shadow.step_dt)[0])

    current = x.copy()
    value = cost(current)
    for path in reversed(layout.paths):       # later skills first: their changes depend on earlier ones
        cols = layout.slices[path]
        if np.allclose(current[cols], x0[cols]):
            continue
        trial = current.copy()
        trial[cols] = x0[cols]
        trial = layout.project(trial)
        c = cost(trial)
        if c <= value + tolerance * max(abs(value), 1e-6):
            current, value = trial, c
    return current


def optimize(program: Program, objective: str = "fail+cycle", *, models: str | Path | None = None,
             iterations: int = 200, starts: int = 16, freeze: Sequence[str] = (), lr: float = 0.01,
             seed: int = 0, progress: Callable[[int, int, float], None] | None = None,
             should_stop: Callable[[], bool] | None = None, start_state: Any = None,
             shadow: ShadowProgram | None = None, keep_irrelevant: bool = False,
             bounds: tuple[np.ndarray, np.ndarray] | None = None) -> SPIResult:
    """Optimise ``program``'s inputs with SPI (module docs).

    Args:
        program: the source program.
        objective: a weighted sum of objectives (:func:`nrp.shadow.objectives.parse_objective`).
        models: folder of shadow-skill checkpoints (default: :func:`nrp.shadow.program.default_models_dir`
            if it exists).
        iterations: Adam steps.
        starts: starting points optimised in one batch (the program's values and random ones).
        freeze: parameter paths (``sub/skill.param``), skills (``sub/skill``) or subprograms kept fixed.
        lr: Adam's step size in domain-scaled coordinates.
        seed: seed of the random starts.
        progress: called ``progress(iteration, iterations, best objective)`` every iteration.
        should_stop: polled every iteration; ``True`` ends the run with the best point so far.
        start_state: the (22,) state the program starts in (default: the trained skills' data mean).
        shadow: an already built shadow program (``models`` is then ignored).
        keep_irrelevant: keep changes that do not lower the objective (by default they are
            undone, :func:`prune`, so the diff shows only what matters).
        bounds: the box ``(lower, upper)`` (P,) the inputs stay in (default: the shadow's,
            :meth:`ShadowProgram.bounds`; e.g. a trust region around the program's values).
    """
    if iterations < 0 or starts < 1 or not lr > 0:
        raise ValueError(f"SPI needs iterations >= 0, starts >= 1 and lr > 0, got {iterations}, {starts}, {lr}")
    goal = parse_objective(objective)
    if shadow is None:
        folder = models if models is not None else (default_models_dir() if default_models_dir().is_dir() else None)
        shadow = ShadowProgram.build(program, folder)
    flags = [(p, p.requires_grad) for p in shadow.parameters()]
    training = shadow.training
    shadow.eval()
    for p, _ in flags:
        p.requires_grad_(False)

    try:
        with one_thread() if starts <= ONE_THREAD_STARTS else nullcontext():
            return _optimize(program, objective, goal, shadow, iterations, starts, freeze, lr, seed, progress,
                             should_stop, start_state, keep_irrelevant, bounds)
    finally:                                   # the shadow as it was (its weights are shared)
        for p, flag in flags:
            p.requires_grad_(flag)
        shadow.train(training)


def _optimize(program: Program, objective: str, goal: Objective, shadow: ShadowProgram, iterations: int,
              starts: int, freeze: Sequence[str], lr: float, seed: int,
              progress: Callable[[int, int, float], None] | None, should_stop: Callable[[], bool] | None,
              start_state: Any, keep_irrelevant: bool,
              bounds: tuple[np.ndarray, np.ndarray] | None) -> SPIResult:
    layout = shadow.layout
    x0 = layout.values(program)
    lower, upper = shadow.bounds() if bounds is None else bounds
    free = layout.optimisable & ~layout.mask(list(freeze)) & (upper > lower)
    start = shadow.start_state() if start_state is None else torch.as_tensor(start_state, dtype=torch.float32)
    if start.shape != (22,):
        raise ValueError(f"start_state must be a (22,) row (shadow.tensors), got shape {tuple(start.shape)}")
    best, history, stopped = invert(shadow, x0, goal, start, free=free, lower=lower, upper=upper,
                                    iterations=iterations, starts=starts, lr=lr, seed=seed, progress=progress,
                                    should_stop=should_stop)
    if not keep_irrelevant:
        best = prune(shadow, goal, start, x0, best)
    optimised = layout.write_back(program, best, only=free)
    x1 = layout.values(optimised)
    with torch.no_grad():
        theta, prior = shadow.forward_with_priors(torch.as_tensor(np.stack([x0, x1]), dtype=torch.float32),
                                                  start[None].expand(2, -1))
        costs = goal(theta, shadow.step_dt)
        parts = {k: (float(v[0]), float(v[1])) for k, v in goal.parts(theta, shadow.step_dt).items()}
    before, after = program.parameters(), optimised.parameters()
    changes = {p: (before[p].value, after[p].value) for p in before if before[p] != after[p]}
    text_diff = "".join(difflib.unified_diff(to_text(program).splitlines(True), to_text(optimised).splitlines(True),
                                             "before", "after"))
    return SPIResult(optimised, history, float(costs[0]), float(costs[1]), "\n".join(diff(program, optimised)),
                     text_diff, objective, changes, parts, len(history) - 1, starts, stopped,
                     {"initial": theta[0].numpy(), "optimised": theta[1].numpy(), "prior": prior[1].numpy()})
