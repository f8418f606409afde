"""nrp: shadow programs and Shadow Program Inversion (SPI), seed sections 2.4 and 3.1; differentiable
motion planning (DGPMP2-ND) and SPI-DP, sections 2.5 and 3.3.

Modules, from data to optimisation:

* :mod:`shadow.tensors` -- trajectory tensors (B, L, 22): EOS and success tokens, then the state;
* :mod:`shadow.priors` -- differentiable priors (trapezoidal lines, arcs, the Archimedean spiral,
  joint-space motion through FK) and the prior of every skill type;
* :mod:`shadow.adapters` -- stacked-GRU neural adapters, min-max normalisation, the loss (Eq. 2.1);
* :mod:`shadow.skills` -- a shadow skill: prior + optional adapter, checkpoints;
* :mod:`shadow.params` -- a program's parameters as one flat tensor, mapped by name both ways;
* :mod:`shadow.program` -- the shadow program of a source program (Listing 2.4), its adapters' checkpoints;
* :mod:`shadow.data` -- executions in the MuJoCo peg cell, datasets of one skill or a whole program;
* :mod:`shadow.train` -- training and held-out evaluation of shadow skills and program-level adapters;
* :mod:`shadow.objectives` -- task objectives (fail, cycle, path, wrench, contact, demo) and sums;
* :mod:`shadow.spi` -- SPI: :func:`shadow.spi.optimize`;
* :mod:`shadow.blackbox` -- CMA-ES and random search on executions (the baselines);
* :mod:`shadow.plots` -- plots of SPI runs and predictions;
* :mod:`shadow.sdf` -- signed distance fields of a scene's collision geometry (cached per scene);
* :mod:`shadow.planner` -- DGPMP2-ND: batched, differentiable Gauss-Newton motion planning;
* :mod:`shadow.planned_motion` -- the planner as the prior of Move to Point; planning a program's motions;
* :mod:`shadow.spi_dp` -- SPI-DP: program inputs and trajectories optimised together.
"""
