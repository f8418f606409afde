"""nrp: shadow programs and Shadow Program Inversion (SPI), seed sections 2.4 and 3.1; differentiable
motion planning (DGPMP2-ND) and SPI-DP, sections 2.5 and 3.3.

Modules, from data to optimisation:

* :mod:`nrp.shadow.tensors` -- trajectory tensors (B, L, 22): EOS and success tokens, then the state;
* :mod:`nrp.shadow.priors` -- differentiable priors (trapezoidal lines, arcs, the Archimedean spiral,
  joint-space motion through FK) and the prior of every skill type;
* :mod:`nrp.shadow.adapters` -- stacked-GRU neural adapters, min-max normalisation, the loss (Eq. 2.1);
* :mod:`nrp.shadow.skills` -- a shadow skill: prior + optional adapter, checkpoints;
* :mod:`nrp.shadow.params` -- a program's parameters as one flat tensor, mapped by name both ways;
* :mod:`nrp.shadow.program` -- the shadow program of a source program (Listing 2.4), its adapters' checkpoints;
* :mod:`nrp.shadow.collect` -- executions in a simulator cell (sampled parameters, perturbations);
* :mod:`nrp.shadow.datasets` -- datasets of one skill or a whole program, read from executions;
* :mod:`nrp.shadow.train` -- training and held-out evaluation of shadow skills and program-level adapters;
* :mod:`nrp.shadow.objectives` -- task objectives (fail, cycle, path, wrench, contact, demo) and sums;
* :mod:`nrp.shadow.spi` -- SPI: :func:`nrp.shadow.spi.optimize`;
* :mod:`nrp.shadow.blackbox` -- CMA-ES and random search on executions (the baselines);
* :mod:`nrp.shadow.plots` -- plots of SPI runs and predictions;
* :mod:`nrp.shadow.sdf` -- signed distance fields of a scene's collision geometry (cached per scene);
* :mod:`nrp.shadow.planner` -- DGPMP2-ND: batched, differentiable Gauss-Newton motion planning;
* :mod:`nrp.shadow.planned_motion` -- the planner as the prior of Move to Point; planning a program's motions;
* :mod:`nrp.shadow.spi_dp` -- SPI-DP: program inputs and trajectories optimised together.
"""
