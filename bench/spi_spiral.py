"""The spiral-search experiment of the seed (3.1.3.2) in the MuJoCo peg cell: SPI vs. baselines.

    MUJOCO_GL=osmesa .venv/bin/python bench/spi_spiral.py [--out out/spi_spiral] [--budgets 1000,300]
        [--seeds 3] [--evals 200] [--sigma-mm 0.25]

A grasped peg is brought into contact 5 mm above a plate whose hole is displaced between
executions (Gaussian, mean 4, 3 mm, sigma ``--sigma-mm``, default 0.25 mm:
:class:`nrp.shadow.collect.HoleDistribution`); then a spiral search (``peg_search`` program). Steps,
each cached in ``--out`` (delete a file to redo it):

1. ``train.npz``: max(``--budgets``) executions with the spiral's extents, path increment, speed
   and acceleration sampled uniformly (path increment 0.5-5 mm, speed 5-50 mm/s, acceleration
   0.05-0.5 m/s^2, extents over their declared 1-20 mm); ``random.npz``: ``--evals`` more, the
   "random parameters" row; ``heldout.npz``: ``--held-out`` more, the held-out set of the shadow
   skills (a large one: on 200 executions an accuracy of 0.9 has a standard error of 0.02);
2. for every budget B and seed S: shadow skills for ``touch`` and ``search`` trained (torch seed S)
   on the first B executions (``models_B_S/``), then SPI (``fail + 0.02*cycle``, the touch frozen,
   16 starts) from the default parameters;
3. for every budget B and seed S: CMA-ES (seed S) run directly on simulated executions, spending B
   executions (``--repeats`` per candidate), same objective measured in the simulator;
4. for every budget B and seed S, "SPI, refined" (the seed's finetuning on the program's own
   executions, 3.2, in rounds): shadow skills trained on the first B/2 executions, then
   ``--rounds`` times: SPI, B/2/``--rounds`` executions at parameters scattered around SPI's
   result (5 % of the box), the search skill trained again on all executions so far; SPI on
   the last model. It spends B executions, as the others do;
5. ``--evals`` executions each of the default parameters and of every result, on the same hole
   offsets as the random row.

Prints the shadow skills' held-out accuracy and, per budget, failure rate, cycle time, path
length and objective measured in the simulator (mean and spread over the seeds), with the
changes relative to the defaults; writes ``results.json`` and ``spi.png`` (the first SPI run).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

BOX = {"peg/search.path_increment": (0.0005, 0.005), "peg/search.vel": (0.005, 0.05),
       "peg/search.acc": (0.05, 0.5)}
WEIGHT = 0.02                    # objective: fail + WEIGHT * cycle time (s)
OBJECTIVE = f"fail+{WEIGHT}*cycle"
EVAL_SEED = 12345                # hole offsets (and random parameters) of every evaluated row


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def measured_row(runs) -> dict:
    """Failure rate (and its standard error), cycle time, path length and objective of executions."""
    from nrp.shadow.collect import summarize

    row = summarize(runs)
    row["objective"] = row["failure_rate"] + WEIGHT * row["cycle_time"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/spi_spiral")
    ap.add_argument("--budgets", default="1000,300", help="executions for SPI's data and for CMA-ES (comma-separated)")
    ap.add_argument("--seeds", type=int, default=3, help="training seeds of SPI and seeds of CMA-ES per budget")
    ap.add_argument("--evals", type=int, default=200, help="executions per evaluated parameter set")
    ap.add_argument("--held-out", type=int, default=1000, help="held-out executions to evaluate the shadow skills on")
    ap.add_argument("--sigma-mm", type=float, default=0.25, help="hole scatter in mm (both axes)")
    ap.add_argument("--repeats", type=int, default=5, help="executions per CMA-ES candidate")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--adapter-stride", type=int, default=None,
                    help="steps per GRU step (default: shadow.train.TrainConfig's, 10)")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--steps", type=int, default=120, help="search trajectory length (0.1 s steps)")
    ap.add_argument("--rounds", type=int, default=4, help="refinement rounds of 'SPI, refined'")
    args = ap.parse_args()

    import torch

    from nrp.formats.trajectories import load_trajectories
    from nrp.shadow.blackbox import cma_es
    from nrp.shadow.collect import (SEARCH_PARAMS, HoleDistribution, collect, load_executions, peg_search_program,
                                    save_executions, worker_pool)
    from nrp.shadow.datasets import SkillDataset
    from nrp.shadow.params import ParamLayout
    from nrp.shadow.plots import plot_optimization
    from nrp.shadow.skills import ShadowSkill
    from nrp.shadow.spi import optimize
    from nrp.shadow.train import TrainConfig, evaluate, train_skill

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    budgets = sorted({int(b) for b in args.budgets.split(",")}, reverse=True)
    seeds = list(range(args.seeds))
    holes = HoleDistribution(sigma=(args.sigma_mm / 1000,) * 2)
    program = peg_search_program()
    layout = ParamLayout.of(program)
    paths = list(SEARCH_PARAMS)
    lower = np.array([BOX.get(p, (layout.lower[layout.slices[p]][0], 0))[0] for p in paths])
    upper = np.array([BOX.get(p, (0, layout.upper[layout.slices[p]][0]))[1] for p in paths])
    stride = TrainConfig.stride if args.adapter_stride is None else args.adapter_stride
    results: dict = {"objective": OBJECTIVE, "budgets": budgets, "seeds": len(seeds), "evals": args.evals,
                     "holes": {"mean": holes.mean, "sigma": holes.sigma}, "box": BOX,
                     "adapter": {"hidden": args.hidden, "layers": args.layers, "stride": stride}}
    t_all = time.perf_counter()
    pool = worker_pool(args.workers) if args.workers > 1 else None

    def run(values: list[dict], seed: int):
        return collect(program, len(values), values=values, holes=holes, seed=seed, workers=args.workers, pool=pool)

    # 1. training and held-out data
    meta = {"box": {k: list(v) for k, v in BOX.items()}, "hole_sigma": list(holes.sigma)}
    for name, n, seed in (("train", budgets[0], 0), ("random", args.evals, EVAL_SEED), ("heldout", args.held_out, 777)):
        file = out / f"{name}.npz"
        if file.exists():
            cached = load_trajectories(file).meta
            if cached.get("hole_sigma") != list(holes.sigma) or cached["execution"][-1] + 1 < n:
                raise SystemExit(f"{file} holds other data (hole sigma {cached.get('hole_sigma')}, "
                                 f"{cached['execution'][-1] + 1} executions): use another --out or delete it")
            continue
        log(f"collecting {n} executions with random parameters ({name}.npz, {args.workers} workers)")
        t = time.perf_counter()
        runs = collect(program, n, box=BOX, holes=holes, seed=seed, workers=args.workers, pool=pool)
        save_executions(file, runs, **meta)
        log(f"  {time.perf_counter() - t:.0f} s, failure rate {measured_row(runs)['failure_rate']:.3f}")

    exec_of = np.asarray(load_trajectories(out / "train.npz").meta["execution"])
    lengths = {"touch": (30, max(10, args.epochs // 3)), "search": (args.steps, args.epochs)}   # steps, epochs
    train_sets = {name: SkillDataset.load(out / "train.npz", name, steps, 5) for name, (steps, _) in lengths.items()}
    held_sets = {name: SkillDataset.load(out / "heldout.npz", name, steps, 5) for name, (steps, _) in lengths.items()}

    def first(name: str, n: int) -> SkillDataset:
        """The executions of skill ``name`` among the first ``n`` of train.npz."""
        data = train_sets[name]
        return data.subset([j for j, row in enumerate(data.meta["indices"]) if exec_of[row] < n])

    x0 = np.array([program.parameters()[p].value for p in paths])
    sets: dict[tuple[str, int, int], dict] = {}
    held_out: dict[str, list[dict]] = {"touch": [], "search": []}
    for budget in budgets:
        for seed in seeds:
            # 2. shadow skills and SPI
            models = out / f"models_{budget}_{seed}"
            for name, (steps, epochs) in lengths.items():
                ck = models / ("move_linear_relative_contact.pt" if name == "touch" else "spiral_search_relative.pt")
                held = held_sets[name]
                if ck.exists():
                    ev = evaluate(ShadowSkill.load(ck), held)
                else:
                    data = first(name, budget)
                    log(f"training {name} (budget {budget}, seed {seed}): {len(data)} executions, {steps} steps, "
                        f"GRU {args.hidden} x {args.layers}, stride {stride}, {epochs} epochs")
                    t = time.perf_counter()
                    skill, losses = train_skill(data, TrainConfig(hidden=args.hidden, layers=args.layers,
                                                                  stride=stride, epochs=epochs, seed=seed))
                    log(f"  {time.perf_counter() - t:.0f} s, loss {losses[0]:.4f} -> {losses[-1]:.4f}")
                    ev = evaluate(skill, held)
                    skill.save(ck, skill_name=name, evaluation=ev)
                held_out[name].append({"budget": budget, "seed": seed, **ev})
                log(f"{name} (budget {budget}, seed {seed}) held out ({len(held)} executions): "
                    + ", ".join(f"{k} {v:.4g}" for k, v in ev.items()))
            t = time.perf_counter()
            spi = optimize(program, OBJECTIVE, models=models, iterations=200, starts=16, freeze=["peg/touch"],
                           lr=0.02, seed=seed)
            log(f"SPI (budget {budget}, seed {seed}) {time.perf_counter() - t:.1f} s: predicted "
                f"{spi.initial:.4f} -> {spi.final:.4f}\n  " + spi.diff.replace("\n", "\n  "))
            if not (out / "spi.png").exists():
                plot_optimization(spi, out / "spi.png")
                spi.program.save(out / "spi_program.json")
            sets[("SPI", budget, seed)] = {"values": {p: spi.program.parameters()[p].value for p in paths},
                                           "seconds": time.perf_counter() - t, "predicted": spi.final}

            # 3. CMA-ES on the simulator
            cma_file = out / f"cma_{budget}_{seed}.json"
            if not cma_file.exists():
                log(f"CMA-ES (seed {seed}) on the simulator: {budget} executions, {args.repeats} per candidate")
                generation = [0]

                def simulated(X: np.ndarray, repeats: int) -> np.ndarray:
                    generation[0] += 1
                    runs = run([dict(zip(paths, map(float, row))) for row in X for _ in range(repeats)],
                               1000 * (seed + 1) + generation[0])
                    cost = [float(not r.success) + WEIGHT * r.duration for r in runs]
                    return np.array(cost).reshape(len(X), repeats).mean(axis=1)

                t = time.perf_counter()
                best, trace = cma_es(simulated, lower, upper, x0, budget=budget, repeats=args.repeats, seed=seed)
                cma_file.write_text(json.dumps({"values": dict(zip(paths, best.tolist())), "trace": trace,
                                                "seconds": time.perf_counter() - t}, indent=1))
                log(f"  {time.perf_counter() - t:.0f} s")
            refined_file = out / f"refined_{budget}_{seed}.json"
            if not refined_file.exists():
                t = time.perf_counter()
                values = refined_spi(out / f"refined_{budget}_{seed}", program, budget, seed, args, stride, run,
                                     first, lower, upper)
                refined_file.write_text(json.dumps({"values": values, "seconds": time.perf_counter() - t}))
            sets[("SPI, refined", budget, seed)] = json.loads(refined_file.read_text())

            cma = json.loads(cma_file.read_text())
            sets[("CMA-ES", budget, seed)] = {"values": cma["values"], "seconds": cma["seconds"],
                                              "executions": cma["trace"][-1]["executions"] if cma["trace"] else 0}
    results["held_out"] = held_out

    # 4. evaluation in the simulator, the same hole offsets for every parameter set
    evals_file = out / "evals.json"
    evals = json.loads(evals_file.read_text()) if evals_file.exists() else {}
    todo = {"default": {}, **{f"{m} {b} {s}": v["values"] for (m, b, s), v in sets.items()}}
    for label, values in todo.items():
        key = json.dumps(values, sort_keys=True)
        if key not in evals:
            t = time.perf_counter()
            evals[key] = measured_row(run([values] * args.evals, EVAL_SEED))
            evals_file.write_text(json.dumps(evals, indent=1))
            log(f"evaluated {label} ({time.perf_counter() - t:.0f} s): failure {evals[key]['failure_rate']:.3f}")
    if pool is not None:
        pool.close()
    table = {"default": evals[json.dumps({}, sort_keys=True)],
             "random": measured_row(load_executions(out / "random.npz", program))}
    for (method, budget, seed), v in sets.items():
        v["measured"] = evals[json.dumps(v["values"], sort_keys=True)]
    results["runs"] = [{"method": m, "budget": b, "seed": s, **v} for (m, b, s), v in sets.items()]
    results["table"] = table
    results["seconds"] = time.perf_counter() - t_all
    (out / "results.json").write_text(json.dumps(results, indent=1))

    base = table["default"]
    print(f"\nspiral search in the peg cell, {args.evals} simulated executions per parameter set "
          f"(hole offset N({holes.mean}, {holes.sigma}) m); objective {OBJECTIVE}")
    print(f"{'parameters':<22} {'failure rate':>20} {'cycle time (s)':>15} {'path (mm)':>10} {'objective':>10}")
    for label in ("default", "random"):
        row = table[label]
        print(f"{label:<22} {row['failure_rate']:>6.3f} ± {row['failure_se']:.3f} "
              f"({(row['failure_rate'] / base['failure_rate'] - 1) * 100:+4.0f}%) {row['cycle_time']:>12.2f} "
              f"{row['path_length']:>10.1f} {row['objective']:>10.4f}")
    for budget in budgets:
        for method in ("CMA-ES", "SPI", "SPI, refined"):
            rows = [sets[(method, budget, s)]["measured"] for s in seeds]
            mean = {k: float(np.mean([r[k] for r in rows])) for k in ("failure_rate", "cycle_time", "path_length",
                                                                      "objective")}
            spread = {k: float(np.std([r[k] for r in rows])) for k in mean}
            print(f"{method + f' ({budget})':<22} {mean['failure_rate']:>6.3f} ± {spread['failure_rate']:.3f} "
                  f"({(mean['failure_rate'] / base['failure_rate'] - 1) * 100:+4.0f}%) {mean['cycle_time']:>12.2f} "
                  f"{mean['path_length']:>10.1f} {mean['objective']:>10.4f} ± {spread['objective']:.4f}   per seed: "
                  + " ".join(f"{r['failure_rate']:.3f}/{r['objective']:.3f}" for r in rows))
    print("(± after a method: the spread (std) over its seeds; per seed: failure rate/objective)")
    for name in ("search", "touch"):
        for ev in held_out[name]:
            print(f"{name} shadow skill (budget {ev['budget']}, seed {ev['seed']}), held out ({ev['executions']} "
                  f"executions): success accuracy {ev['success_accuracy']:.3f} (base rate "
                  f"{max(ev['success_rate'], 1 - ev['success_rate']):.3f}), trajectory MSE (normalised) "
                  f"{ev['trajectory_mse']:.4f}, position RMSE {ev['position_rmse_mm']:.2f} mm")
    print(f"total {results['seconds']:.0f} s (2-core CPU, shared)")


def refined_spi(folder: Path, program, budget: int, seed: int, args, stride: int, run, first,
                lower: np.ndarray, upper: np.ndarray) -> dict:
    """SPI refined on its own executions (module docs, step 4); returns the final values.
    ``first(name, n)`` is the training data of skill ``name`` among the first ``n`` executions."""
    import shutil

    from nrp.shadow.collect import SEARCH_PARAMS, save_executions
    from nrp.shadow.datasets import SkillDataset
    from nrp.shadow.spi import optimize
    from nrp.shadow.train import TrainConfig, train_skill

    paths = list(SEARCH_PARAMS)
    half = budget // 2
    per_round = (budget - half) // args.rounds
    rng = np.random.default_rng(50_000 + seed)

    def train(name: str, data: SkillDataset, epochs: int, models: Path) -> None:
        skill, _ = train_skill(data, TrainConfig(hidden=args.hidden, layers=args.layers, stride=stride,
                                                 epochs=epochs, seed=seed))
        skill.save(models / f"{skill.skill_type}.pt", skill_name=name)

    models = folder / "round_0"
    models.mkdir(parents=True, exist_ok=True)
    train("touch", first("touch", half), max(10, args.epochs // 3), models)
    data = first("search", half)
    train("search", data, args.epochs, models)
    for k in range(1, args.rounds + 1):
        spi = optimize(program, OBJECTIVE, models=models, iterations=200, starts=16, freeze=["peg/touch"],
                       lr=0.02, seed=seed)
        centre = np.array([spi.program.parameters()[p].value for p in paths])
        scatter = np.clip(centre + rng.normal(0, 0.05, (per_round, len(paths))) * (upper - lower), lower, upper)
        runs = run([dict(zip(paths, map(float, row))) for row in scatter], 60_000 + 100 * seed + k)
        save_executions(folder / f"round_{k}.npz", runs)
        log(f"SPI, refined (budget {budget}, seed {seed}) round {k}: {per_round} executions around "
            + ", ".join(f"{p.split('.')[-1]}={v:.4g}" for p, v in zip(paths, centre))
            + f": failure {np.mean([not r.success for r in runs]):.3f}")
        data = SkillDataset.concat([data, SkillDataset.load(folder / f"round_{k}.npz", "search", args.steps, 5)])
        previous, models = models, folder / f"round_{k}"
        models.mkdir(exist_ok=True)
        shutil.copy(previous / "move_linear_relative_contact.pt", models)
        train("search", data, args.epochs, models)
    spi = optimize(program, OBJECTIVE, models=models, iterations=200, starts=16, freeze=["peg/touch"], lr=0.02,
                   seed=seed)
    return {p: spi.program.parameters()[p].value for p in paths}


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
