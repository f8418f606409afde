"""The seed's nonstationary search experiment (3.2.3.3) in the MuJoCo peg cell: lifelong SPI vs. baselines.

    MUJOCO_GL=osmesa .venv/bin/python bench/lifelong.py [--out out/lifelong] [--envs 40] [--per-env 16]
        [--executions 150] [--seeds 3] [--refit-every 5] [--eval 60] [--targets 3] [--sizes 32,64,128]

(the defaults: 45 min wall on the 2 cores shared at load 11-14, 16 min of CPU; ``--quick``, 24 x 12
source executions, 80 executions x 3 seeds, 2 targets, about 17 min at load 8.)
A grasped peg touches a plate 5 mm above the nominal hole -- straight down or diagonally, the
touch's ``direction`` shifting where it lands by up to 5 mm -- then searches with a spiral. The
hole follows :class:`nrp.shadow.lifelong.DriftProcess`: a constant drift plus jumps (probability
0.03, up to 3 mm), scatter 0.4 mm. Steps, each cached in ``--out`` (delete a file to redo it):

1. ``source.npz``: the source dataset, ``--per-env`` executions in each of ``--envs`` environments
   drawn from :class:`nrp.shadow.lifelong.EnvironmentFamily` (hole means in a 6 mm disc, scatter
   0.2-1 mm), parameters uniform over :data:`nrp.shadow.lifelong.BOX`; ``pretrained/``: the
   program adapter pretrained on it;
2. for every seed (one drift sequence each, the same for every method), ``--executions``
   executions in a row of: the expert's parameters (the program's declared defaults); SPI
   optimised once (finetuned on the first 32 executions, at the defaults, then fixed); lifelong
   SPI (the same start, then finetuned from the pretrained model on the ring buffer of the last 64
   executions and re-optimised every ``--refit-every`` executions, 3 % exploration scatter); CMA-ES
   (pycma) online, one execution per candidate. Every execution counts;
3. the data-efficiency row: in ``--targets`` stationary environments of the family, the
   pretrained model finetuned on 32, 64 and 128 target executions (all at the defaults, as in the
   seed), SPI, ``--eval`` executions of the result (and of the pretrained model's SPI, no target data).

Prints failure rate and cycle time per method (all executions, and after the first refit), the
data-efficiency row; writes ``results.json`` and ``lifelong.png`` (failure rate and cycle time
over the execution index, moving mean over 15 executions and the seeds).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("expert", "SPI once", "lifelong SPI", "CMA-ES")
WARMUP = 32          # executions at the defaults before SPI's first finetuning (SPI once and lifelong)
_CELL = None


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _cell():
    global _CELL
    from nrp.sim.cells.peg import PegCell

    if _CELL is None:
        _CELL = PegCell()
    return _CELL


def _run(program, hole):
    from nrp.shadow.collect import Execution, execute

    results = execute(_cell(), program, hole)
    return Execution({}, np.asarray(hole), results, complete=len(results) == len(list(program.skills())))


def run_method(job: tuple) -> tuple:
    """Worker: one method over one seed's drift sequence; ``(method, seed, rows)``, a row per execution."""
    import torch

    from nrp.shadow.blackbox import cma_es
    from nrp.shadow.lifelong import (BOX, DriftProcess, LifelongLoop, LoopSettings, lifelong_program, run_loop,
                                     task_success)

    torch.set_num_threads(1)
    method, seed, n, out, refit_every = job
    program = lifelong_program()
    means, holes = DriftProcess().sample(n, seed=1000 + seed)
    rows = []

    def row(k, run, values):
        rows.append({"k": k, "success": task_success(run), "cycle": run.duration, "hole": holes[k].tolist(),
                     "mean": means[k].tolist(), "values": {p: list(v) if isinstance(v, tuple) else v
                                                           for p, v in values.items()}})

    if method == "expert":
        for k in range(n):
            row(k, _run(program, holes[k]), {})
    elif method in ("SPI once", "lifelong SPI"):
        import shutil

        folder = Path(out) / "runs" / f"{method.replace(' ', '_')}_{seed}"
        shutil.rmtree(folder, ignore_errors=True)
        settings = LoopSettings(buffer=64, min_buffer=WARMUP, refit_every=refit_every, seed=seed,
                                refits=1 if method == "SPI once" else None,
                                scatter=0.0 if method == "SPI once" else 0.03)
        loop = LifelongLoop.create(folder, program, Path(out) / "pretrained", settings)

        def execute(p, k):
            return _run(p, holes[k])

        for rec in run_loop(loop, execute, n):
            rows.append({"k": rec.index, "success": rec.success, "cycle": rec.duration,
                         "hole": holes[rec.index].tolist(), "mean": means[rec.index].tolist(),
                         "values": {p: list(v) if isinstance(v, tuple) else v for p, v in rec.values.items()},
                         "refit": bool(rec.refit)})
    elif method == "CMA-ES":
        paths = list(BOX)
        # the box's free components: direction x, y, then the search's scalars
        lower = np.array([-1.0, -1.0] + [BOX[p][0][0] for p in paths[1:]])
        upper = np.array([1.0, 1.0] + [BOX[p][1][0] for p in paths[1:]])
        d = program.parameters()
        x0 = np.array([0.0, 0.0] + [d[p].value for p in paths[1:]])

        def values_of(x):
            return {paths[0]: (float(x[0]), float(x[1]), 1.0), **{p: float(v) for p, v in zip(paths[1:], x[2:])}}

        def evaluate(X, repeats):
            costs = []
            for x in X:
                k = len(rows)
                values = values_of(x)
                run = _run(program.with_values(values), holes[k])
                row(k, run, values)
                costs.append(float(not task_success(run)) + 0.02 * run.duration)
            return np.array(costs)

        lam = 4 + int(3 * np.log(len(x0)))
        best, _ = cma_es(evaluate, lower, upper, np.clip(x0, lower, upper), budget=n - n % lam, repeats=1,
                         seed=seed, popsize=lam)
        while len(rows) < n:                     # the rest of the budget: its recommendation
            k = len(rows)
            row(k, _run(program.with_values(values_of(best)), holes[k]), values_of(best))
    return method, seed, rows


def data_efficiency(job: tuple) -> tuple:
    """Worker: finetune on ``size`` target executions of environment ``target``, SPI, evaluate."""
    import torch

    from nrp.shadow.collect import collect, load_executions, save_executions
    from nrp.shadow.lifelong import BOX, EnvironmentFamily, LoopSettings, finetune, lifelong_program, task_success
    from nrp.shadow.program import ShadowProgram
    from nrp.shadow.spi import optimize

    torch.set_num_threads(1)
    target, sizes, evals, out = job
    program = lifelong_program()
    holes = EnvironmentFamily().sample(np.random.default_rng(90_000 + target))
    file = Path(out) / f"target_{target}.npz"
    if not file.exists():
        save_executions(file, collect(program, max(sizes), vary=[], holes=holes, seed=91_000 + target, cell=_cell()))
    runs = load_executions(file, program)
    pretrained = ShadowProgram.build(program, Path(out) / "pretrained")
    frozen = [p for p in program.parameters() if p not in BOX]
    rows = {}
    for size in [0, *sizes]:
        shadow = finetune(pretrained, runs[:size])[0] if size else pretrained
        s = LoopSettings()                       # SPI as the loop runs it
        spi = optimize(program, s.objective, shadow=shadow, iterations=s.iterations, starts=s.starts, freeze=frozen,
                       lr=s.spi_lr, seed=target)
        test = collect(spi.program, evals, vary=[], holes=holes, seed=92_000 + target, cell=_cell())
        rows[str(size)] = {"failure_rate": float(np.mean([not task_success(r) for r in test])),
                      "cycle_time": float(np.mean([r.duration for r in test]))}
    default = collect(program, evals, vary=[], holes=holes, seed=92_000 + target, cell=_cell())
    rows["expert"] = {"failure_rate": float(np.mean([not task_success(r) for r in default])),
                      "cycle_time": float(np.mean([r.duration for r in default]))}
    return target, {"hole_mean": list(holes.mean), "hole_sigma": holes.sigma[0], "rows": rows}


def _pool(workers):
    import multiprocessing as mp

    return mp.get_context("spawn").Pool(workers)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/lifelong")
    ap.add_argument("--envs", type=int, default=40, help="environments of the source dataset")
    ap.add_argument("--per-env", type=int, default=16, help="executions per source environment")
    ap.add_argument("--executions", type=int, default=150, help="executions per method and seed")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--refit-every", type=int, default=5, help="executions between lifelong refits (seed: 1)")
    ap.add_argument("--epochs", type=int, default=40, help="pretraining epochs")
    ap.add_argument("--eval", type=int, default=60, help="executions per evaluation of the data-efficiency row")
    ap.add_argument("--targets", type=int, default=3, help="target environments of the data-efficiency row")
    ap.add_argument("--sizes", default="32,64,128", help="target dataset sizes of the data-efficiency row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true",
                    help="reduced configuration: 24 x 12 source executions, 80 executions, 20 evaluations, 2 targets")
    args = ap.parse_args()
    if args.quick:
        args.envs, args.per_env, args.executions, args.eval, args.epochs, args.targets = 24, 12, 80, 20, 60, 2

    import torch

    from nrp.formats.trajectories import load_trajectories
    from nrp.shadow.collect import collect, save_executions, worker_pool
    from nrp.shadow.lifelong import BOX, EnvironmentFamily, lifelong_program, pretrain, sample_box, task_success
    from nrp.shadow.train import TrainConfig

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    program = lifelong_program()
    sizes = [int(s) for s in args.sizes.split(",")]
    results = {"config": vars(args), "warmup": WARMUP}

    source = out / "source.npz"
    n_source = args.envs * args.per_env
    if source.exists() and load_trajectories(source).meta.get("executions_total") != n_source:
        raise SystemExit(f"{source} holds another source dataset: use another --out or delete it")
    if not source.exists():
        log(f"source dataset: {args.envs} environments x {args.per_env} executions ({args.workers} workers)")
        t = time.perf_counter()
        rng = np.random.default_rng(7)
        family = EnvironmentFamily()
        runs = []
        with worker_pool(args.workers) as pool:
            for e in range(args.envs):
                runs += collect(program, args.per_env, values=sample_box(BOX, rng, args.per_env), holes=family.sample(rng),
                                seed=e, workers=args.workers, pool=pool)
        save_executions(source, runs, program=program.to_json(), executions_total=n_source)
        log(f"  {time.perf_counter() - t:.0f} s, task success rate {np.mean([task_success(r) for r in runs]):.3f}")
    pre = out / "pretrained" / f"{program.name}._program.adapter.pt"
    if not pre.exists():
        log(f"pretraining on {n_source} executions, {args.epochs} epochs")
        t = time.perf_counter()
        info = pretrain(source, program, out / "pretrained",
                        TrainConfig(hidden=64, layers=2, stride=5, epochs=args.epochs, lr=2e-3))
        (out / "pretrain.json").write_text(json.dumps(info, indent=1))
        log(f"  {time.perf_counter() - t:.0f} s; held out: "
            + ", ".join(f"{k} {v:.3g}" for k, v in info["held_out"].items()))
    results["pretrain"] = json.loads((out / "pretrain.json").read_text())

    runs_file = out / "methods.json"
    done = json.loads(runs_file.read_text()) if runs_file.exists() else {}
    jobs = [(m, s, args.executions, str(out), args.refit_every) for s in range(args.seeds) for m in METHODS
            if f"{m} {s}" not in done]
    # the loops first (slowest), so the two workers finish together
    jobs.sort(key=lambda j: j[0] not in ("lifelong SPI", "SPI once"))
    targets = [(t, sizes, args.eval, str(out)) for t in range(args.targets)]
    eff_file = out / "data_efficiency.json"
    eff = json.loads(eff_file.read_text()) if eff_file.exists() else {}
    with _pool(args.workers) as pool:
        pending_eff = [pool.apply_async(data_efficiency, (j,)) for j in targets if str(j[0]) not in eff]
        log(f"{len(jobs)} method runs of {args.executions} executions, {len(pending_eff)} data-efficiency targets")
        for method, seed, rows in pool.imap_unordered(run_method, jobs):
            done[f"{method} {seed}"] = rows
            runs_file.write_text(json.dumps(done))
            log(f"  {method}, seed {seed}: failure rate {np.mean([not r['success'] for r in rows]):.3f}, "
                f"cycle {np.mean([r['cycle'] for r in rows]):.2f} s")
        for p in pending_eff:
            target, row = p.get()
            eff[str(target)] = row
            eff_file.write_text(json.dumps(eff, indent=1))

    # tables
    seeds = range(args.seeds)
    n = args.executions
    print(f"\nnonstationary spiral search, {n} executions per method and seed, {args.seeds} seeds "
          f"(the same drift sequence per seed for every method); first refit after {WARMUP} executions")
    print(f"{'method':<14} {'failure (all)':>16} {'failure (k>=' + str(WARMUP) + ')':>16} {'cycle s (all)':>14} "
          f"{'cycle s (k>=' + str(WARMUP) + ')':>15}   per seed failure (k>={WARMUP})")
    table = {}
    for m in METHODS:
        fails = np.array([[not r["success"] for r in done[f"{m} {s}"]] for s in seeds], float)
        cycles = np.array([[r["cycle"] for r in done[f"{m} {s}"]] for s in seeds])
        late = fails[:, WARMUP:].mean(axis=1)
        table[m] = {"failure_all": float(fails.mean()), "failure_late": float(late.mean()),
                    "failure_late_std": float(late.std()), "cycle_all": float(cycles.mean()),
                    "cycle_late": float(cycles[:, WARMUP:].mean()), "per_seed_late": late.tolist()}
        print(f"{m:<14} {fails.mean():>16.3f} {late.mean():>10.3f} ± {late.std():.3f} {cycles.mean():>14.2f} "
              f"{cycles[:, WARMUP:].mean():>15.2f}   " + " ".join(f"{v:.3f}" for v in late))
    results["table"] = table
    print("(± the spread (std) over the seeds)")
    mean_row: dict = {}
    if eff:
        print(f"\ndata efficiency: failure rate (cycle time) of SPI after finetuning on N target executions, "
              f"{args.eval} executions each, {args.targets} stationary target environments")
        labels = ["expert", "0", *map(str, sizes)]
        print("   " + "".join(f"{('N=' + k) if k != 'expert' else 'expert':>18}" for k in labels))
        for t, row in sorted(eff.items()):
            print(f"t{t} " + "".join(f"{row['rows'][k]['failure_rate']:>10.3f} ({row['rows'][k]['cycle_time']:4.2f})"
                                     for k in labels) + f"   hole {np.round(np.array(row['hole_mean']) * 1000, 1)} mm")
        mean_row = {k: float(np.mean([row["rows"][k]["failure_rate"] for row in eff.values()])) for k in labels}
        print("mean" + "".join(f"{mean_row[k]:>18.3f}" for k in labels))
    results["data_efficiency"] = {"targets": eff, "mean_failure": mean_row}
    results["seconds"] = time.perf_counter() - t_all
    (out / "results.json").write_text(json.dumps(results, indent=1))
    plot(done, seeds, n, out / "lifelong.png")
    print(f"plot: {out / 'lifelong.png'}; total {results['seconds']:.0f} s (2-core CPU, shared)")


def plot(done: dict, seeds, n: int, path: Path, window: int = 15) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    kernel = np.ones(window) / window
    for m in METHODS:
        fails = np.array([[not r["success"] for r in done[f"{m} {s}"]] for s in seeds], float).mean(axis=0)
        cycles = np.array([[r["cycle"] for r in done[f"{m} {s}"]] for s in seeds]).mean(axis=0)
        k = np.arange(window - 1, n)
        axes[0].plot(k, np.convolve(fails, kernel, "valid"), label=m)
        axes[1].plot(k, np.convolve(cycles, kernel, "valid"), label=m)
    axes[0].axvline(WARMUP, color="grey", lw=0.8, ls="--")
    axes[1].axvline(WARMUP, color="grey", lw=0.8, ls="--")
    axes[0].set_ylabel(f"failure rate (mean of {window})")
    axes[1].set_ylabel("cycle time (s)")
    axes[1].set_xlabel("execution index k")
    axes[0].legend(fontsize=8)
    axes[0].set_title("spiral search, hole drifting with jumps (MuJoCo peg cell)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
