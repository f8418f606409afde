"""The spiral-search experiment of the seed (3.1.3.2) in the MuJoCo peg cell: SPI vs. baselines.

    MUJOCO_GL=osmesa .venv/bin/python bench/spi_spiral.py [--out out/spi_spiral] [--budget 1000] [--evals 200]

A grasped peg is brought into contact 5 mm above a plate whose hole is displaced between
executions (Gaussian, mean 4, 3 mm, sigma 1.5 mm: :class:`shadow.data.HoleDistribution`); then a
spiral search (``peg_search`` program). Steps, each cached in ``--out`` (delete a file to redo it):

1. ``train.npz``: ``--budget`` executions with the spiral's extents, path increment, speed and
   acceleration sampled uniformly (path increment 0.5-5 mm, speed 5-50 mm/s, acceleration
   0.05-0.5 m/s^2, extents over their declared 1-20 mm);
2. ``models/``: shadow skills for ``touch`` and ``search`` (stacked GRUs, see --hidden/--layers/--adapter-stride);
3. SPI (``fail + 0.02*cycle``, the touch frozen) from the default parameters;
4. CMA-ES run directly on simulated executions with the same budget (``--budget`` executions,
   ``--repeats`` per candidate, same objective measured in the simulator);
5. ``--evals`` executions each of the default, random (uniform in the data box; also the
   held-out set of the shadow skill), SPI and CMA-ES parameters, on the same hole offsets.

Prints the shadow skill's held-out accuracy and a table of failure rate, cycle time and path
length measured in the simulator, with the changes relative to the defaults; writes
``results.json`` and ``spi.png``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

BOX = {"peg/search.path_increment": (0.0005, 0.005), "peg/search.vel": (0.005, 0.05),
       "peg/search.acc": (0.05, 0.5)}
WEIGHT = 0.02                    # objective: fail + WEIGHT * cycle time (s)
OBJECTIVE = f"fail+{WEIGHT}*cycle"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/spi_spiral")
    ap.add_argument("--budget", type=int, default=1000, help="executions for SPI's data and for CMA-ES")
    ap.add_argument("--evals", type=int, default=200, help="executions per evaluated parameter set")
    ap.add_argument("--repeats", type=int, default=5, help="executions per CMA-ES candidate")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--adapter-stride", type=int, default=None,
                    help="steps per GRU step (default: shadow.train.TrainConfig's, 10)")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--steps", type=int, default=120, help="search trajectory length (0.1 s steps)")
    args = ap.parse_args()

    import torch

    from shadow.blackbox import cma_es
    from shadow.data import (SEARCH_PARAMS, HoleDistribution, SkillDataset, collect, peg_search_program,
                             save_executions, summarize)
    from shadow.params import ParamLayout
    from shadow.plots import plot_optimization
    from shadow.spi import optimize
    from shadow.train import TrainConfig, evaluate, train_skill
    from sim.cells import PegCell

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    holes = HoleDistribution()
    program = peg_search_program()
    layout = ParamLayout.of(program)
    paths = list(SEARCH_PARAMS)
    lower = np.array([BOX.get(p, (layout.lower[layout.slices[p]][0], 0))[0] for p in paths])
    upper = np.array([BOX.get(p, (0, layout.upper[layout.slices[p]][0]))[1] for p in paths])
    results: dict = {"objective": OBJECTIVE, "budget": args.budget, "evals": args.evals,
                     "holes": {"mean": holes.mean, "sigma": holes.sigma}, "box": BOX}
    t_all = time.perf_counter()

    # 1. training data
    train_file = out / "train.npz"
    if not train_file.exists():
        log(f"collecting {args.budget} training executions ({args.workers} workers)")
        t = time.perf_counter()
        runs = collect(program, args.budget, box=BOX, holes=holes, seed=0, workers=args.workers)
        save_executions(train_file, runs, box={k: list(v) for k, v in BOX.items()})
        log(f"  {time.perf_counter() - t:.0f} s, failure rate {summarize(runs)['failure_rate']:.3f}")

    # 5a. the evaluation offsets and the random-parameter set (also the held-out data)
    random_file = out / "random.npz"
    if not random_file.exists():
        log(f"collecting {args.evals} executions with random parameters (held-out set)")
        runs = collect(program, args.evals, box=BOX, holes=holes, seed=12345, workers=args.workers)
        save_executions(random_file, runs, box={k: list(v) for k, v in BOX.items()})

    # 2. shadow skills
    models = out / "models"
    trained = {}
    stride = TrainConfig.stride if args.adapter_stride is None else args.adapter_stride
    for name, steps, epochs in (("touch", 30, max(10, args.epochs // 3)), ("search", args.steps, args.epochs)):
        ck = models / ("move_linear_relative_contact.pt" if name == "touch" else "spiral_search_relative.pt")
        data = SkillDataset.load(train_file, name, steps, 5)
        held = SkillDataset.load(random_file, name, steps, 5)
        if not ck.exists():
            log(f"training {name}: {len(data)} executions, {steps} steps, GRU {args.hidden} x {args.layers}, "
                f"stride {stride}, {epochs} epochs")
            t = time.perf_counter()
            skill, losses = train_skill(data, TrainConfig(hidden=args.hidden, layers=args.layers, stride=stride,
                                                          epochs=epochs))
            log(f"  {time.perf_counter() - t:.0f} s, loss {losses[0]:.4f} -> {losses[-1]:.4f}")
            skill.save(ck, skill_name=name, evaluation=evaluate(skill, held))
        from shadow.skills import ShadowSkill

        trained[name] = ShadowSkill.load(ck)
        trained[name].meta["evaluation"] = evaluate(trained[name], held)
        log(f"{name} held out ({len(held)} executions): " +
            ", ".join(f"{k} {v:.4g}" for k, v in trained[name].meta["evaluation"].items()))
    results["shadow_search_held_out"] = trained["search"].meta["evaluation"]
    results["shadow_touch_held_out"] = trained["touch"].meta["evaluation"]

    # 3. SPI
    t = time.perf_counter()
    spi = optimize(program, OBJECTIVE, models=models, iterations=200, starts=16, freeze=["peg/touch"], lr=0.02)
    results["spi"] = {"seconds": time.perf_counter() - t, "initial": spi.initial, "final": spi.final,
                      "diff": spi.diff.splitlines()}
    log(f"SPI {time.perf_counter() - t:.1f} s: predicted {spi.initial:.4f} -> {spi.final:.4f}\n  "
        + spi.diff.replace("\n", "\n  "))
    plot_optimization(spi, out / "spi.png")
    spi.program.save(out / "spi_program.json")

    cell = PegCell() if args.workers <= 1 else None

    # 4. CMA-ES on the simulator
    cma_file = out / "cma.json"
    if not cma_file.exists():
        log(f"CMA-ES on the simulator: {args.budget} executions, {args.repeats} per candidate")
        generation = [0]

        def measured(X: np.ndarray, repeats: int) -> np.ndarray:
            generation[0] += 1
            values = [dict(zip(paths, map(float, row))) for row in X for _ in range(repeats)]
            runs = collect(program, len(values), values=values, holes=holes, seed=1000 + generation[0],
                           workers=args.workers, cell=cell)
            cost = [float(not r.success) + WEIGHT * r.duration for r in runs]
            return np.array(cost).reshape(len(X), repeats).mean(axis=1)

        x0 = np.array([program.parameters()[p].value for p in paths])
        t = time.perf_counter()
        best, trace = cma_es(measured, lower, upper, x0, budget=args.budget, repeats=args.repeats, seed=0)
        cma_file.write_text(json.dumps({"values": dict(zip(paths, best.tolist())), "trace": trace,
                                        "seconds": time.perf_counter() - t}, indent=1))
    cma = json.loads(cma_file.read_text())
    results["cma"] = {k: cma[k] for k in ("values", "seconds")}
    results["cma"]["executions"] = cma["trace"][-1]["executions"] if cma["trace"] else 0

    # 5b. evaluation in the simulator, same hole offsets for every parameter set
    sets = {"default": {}, "SPI": {p: spi.program.parameters()[p].value for p in paths}, "CMA-ES": cma["values"]}
    table = {}
    for label, values in sets.items():
        t = time.perf_counter()
        runs = collect(program, args.evals, values=[values] * args.evals, holes=holes, seed=12345,
                       workers=args.workers, cell=cell)
        table[label] = summarize(runs)
        table[label]["objective"] = table[label]["failure_rate"] + WEIGHT * table[label]["cycle_time"]
        log(f"evaluated {label} ({time.perf_counter() - t:.0f} s)")
    from sim.skills import load_trajectories

    batch = load_trajectories(random_file)
    per_run: dict[int, list[bool]] = {}
    for i, k in enumerate(batch.meta["execution"]):
        per_run.setdefault(k, []).append(bool(batch.success[i]))
    n_search = {k: len(v) for k, v in per_run.items()}
    fail = np.array([not (all(v) and n_search[k] == 2) for k, v in per_run.items()], float)
    durations = np.zeros(len(per_run))
    lengths = np.zeros(len(per_run))
    for i, k in enumerate(batch.meta["execution"]):
        durations[k] += batch.durations[i]
        t = batch.trajectory(i)
        lengths[k] += np.linalg.norm(np.diff(t[:, 2:5], axis=0), axis=1).sum()
    table["random"] = {"executions": len(per_run), "failure_rate": float(fail.mean()),
                       "failure_se": float(fail.std(ddof=1) / np.sqrt(len(fail))),
                       "cycle_time": float(durations.mean()), "path_length": float(lengths.mean() * 1000)}
    table["random"]["objective"] = table["random"]["failure_rate"] + WEIGHT * table["random"]["cycle_time"]
    results["table"] = table
    results["seconds"] = time.perf_counter() - t_all
    (out / "results.json").write_text(json.dumps(results, indent=1))

    base = table["default"]
    print(f"\nspiral search in the peg cell, {args.evals} simulated executions per row "
          f"(hole offset N({holes.mean}, {holes.sigma}) m); SPI and CMA-ES each used {args.budget} executions")
    print(f"{'parameters':<10} {'failure rate':>16} {'cycle time (s)':>15} {'path (mm)':>10} {'objective':>10}")
    for label in ("default", "random", "CMA-ES", "SPI"):
        row = table[label]
        rel = lambda k: (row[k] / base[k] - 1) * 100 if base[k] else 0.0  # noqa: E731
        print(f"{label:<10} {row['failure_rate']:>6.3f} ± {row['failure_se']:.3f} ({rel('failure_rate'):+4.0f}%) "
              f"{row['cycle_time']:>6.2f} ({rel('cycle_time'):+4.0f}%) {row['path_length']:>6.1f} "
              f"{row['objective']:>10.4f}")
    for label in ("CMA-ES", "SPI"):
        vals = sets[label]
        print(f"{label}: " + ", ".join(f"{p.split('.')[-1]}={v:.4g}" for p, v in vals.items()))
    ev = results["shadow_search_held_out"]
    print(f"search shadow skill, held out ({ev['executions']} executions): success accuracy "
          f"{ev['success_accuracy']:.3f}, trajectory MSE (normalised) {ev['trajectory_mse']:.4f}, "
          f"position RMSE {ev['position_rmse_mm']:.2f} mm, duration MAE {ev['duration_mae_s']:.2f} s")
    print(f"total {results['seconds']:.0f} s (2-core CPU, shared)")


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
