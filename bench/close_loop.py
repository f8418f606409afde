"""The closed loop, measured: synthesized hanging programs vs. their SPI-optimised versions, and
CMA-ES and random search given the same number of simulated executions.

    MUJOCO_GL=osmesa .venv/bin/python bench/close_loop.py [--out out/close_loop]
        [--cases lab:hang_healingsalve_00,...,supermarket:hang_hangingdummy_01]
        [--train 60] [--rounds 2] [--per-round 20] [--local 0.25] [--trust 0.5] [--repeats 2]
        [--seeds 3] [--evals 200] [--workers 2]
        [--epochs 60] [--iterations 150] [--starts 16] [--ray [ADDRESS]]

With ``--ray`` every execution (training data, refinement rounds, the CMA-ES and random-search
candidates, the held-out worlds) is a task on the warm workers of a Ray cluster (README: "Batch
work on a Ray cluster"): the full experiment, about 11 core-hours, then spreads over its nodes.

For every case (a scene and a demonstration; default six demonstrations, three per scene), steps cached in ``--out/<scene>_<demo>/`` (a rerun of the same
command resumes; delete a file to redo its step):

1. ``program.json``: the program synthesized from the demonstration for the scene, through
   ``nrp.api.pipeline.make_program`` (what ``nrp synth`` runs);
2. ``train.npz``: ``--train`` executions in the scene, each in its own world of the variation
   ``--perturb`` (default: bars up to 1 cm off in the plane across them, products up to 5 mm),
   with the ``--vary`` parameters (default: the spiral search's shape, speed and forces and the
   slide-on's force and speed) drawn uniformly within ``--local`` (a fraction of each span) of the
   synthesized values in ``BOX`` (their declared domains, narrowed so that a random spiral ends
   within about a minute; ``--local 0``: all of ``BOX``); saved as they finish;
3. per seed S: "SPI, refined": the shadow program trained on ``train.npz`` (torch seed S), then
   ``--rounds`` trust-region rounds (``nrp.shadow.close_loop.refine``: SPI's step within
   ``--trust`` of the incumbent and the incumbent executed on the same ``--per-round``/2 worlds,
   the step kept if it does no worse, training again) (``optimize_in_scene``), objective
   ``fail + 0.02 cycle``;
4. per seed S: CMA-ES (``cma``, seed S) and random search (seed S) on simulated executions
   (``--repeats`` per candidate, each in a fresh world of the variation), the same objective
   measured, spending as many executions as SPI did (``--train`` + ``--rounds`` x ``--per-round``);
5. ``evals.json``: the synthesized program and every optimised one executed on the same
   ``--evals`` held-out worlds (seeds of their own), in chunks saved as they finish.

Prints per program and over all programs: task success, cycle time and objective measured in the
simulator (mean and spread (std) over the seeds), the executions each method spent, and the wall
time of the whole run; writes ``results.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WEIGHT = 0.02
OBJECTIVE = f"fail+{WEIGHT}*cycle"
EVAL_SEED = 12345
CASES = ["lab:hang_healingsalve_00", "lab:hang_batterypack_00", "lab:hang_hangingdummy_00",
         "supermarket:hang_healingsalve_01", "supermarket:hang_batterypack_01", "supermarket:hang_hangingdummy_01"]
VARY = ["insert_hole_onto_peg/search.min_force", "insert_hole_onto_peg/search.max_force",
        "insert_hole_onto_peg/search.extents_x", "insert_hole_onto_peg/search.extents_y",
        "insert_hole_onto_peg/search.path_increment", "insert_hole_onto_peg/search.vel",
        "insert_hole_onto_peg/slide_on.max_force", "insert_hole_onto_peg/slide_on.vel"]
#: Sampling boxes narrower than the declared domains: a spiral of 50 mm at 0.1 mm per winding and
#: 5 mm/s would search for over an hour of simulated time.
BOX = {"insert_hole_onto_peg/search.path_increment": (0.0015, 0.005),
       "insert_hole_onto_peg/search.vel": (0.008, 0.05),
       "insert_hole_onto_peg/search.extents_x": (0.01, 0.05), "insert_hole_onto_peg/search.extents_y": (0.01, 0.05),
       "insert_hole_onto_peg/search.min_force": (1.0, 6.0), "insert_hole_onto_peg/search.max_force": (8.0, 40.0),
       "insert_hole_onto_peg/slide_on.max_force": (5.0, 40.0), "insert_hole_onto_peg/slide_on.vel": (0.005, 0.05)}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def synthesized(out: Path, demo: str, scene_name: str, kb, scenes: dict):
    """The program of ``demo`` for ``scene_name`` (cached in ``out/program.json``)."""
    from nrp.api.pipeline import make_program
    from nrp.formats.program import Program
    from nrp.sim.scene import load_scene
    from nrp.synth.neem import read_demonstration

    file = out / "program.json"
    if file.exists():
        return Program.load(file)
    if scene_name not in scenes:
        scenes[scene_name] = load_scene(kb, scene_name)
    scene = scenes[scene_name]
    scene.reset()
    trace = read_demonstration(kb, ROOT / "examples" / "demos" / f"{demo}.json")
    outcome = make_program(kb, trace, scene)
    if outcome.program is None:
        raise SystemExit(f"{demo} in {scene_name}: no program ({outcome.reason})")
    out.mkdir(parents=True, exist_ok=True)
    outcome.program.save(file)
    return outcome.program


def local_box(program, vary, local: float) -> dict[str, tuple[float, float]]:
    """``BOX`` of ``vary`` narrowed to ``local`` (a fraction of each span) either side of the
    program's values (0: the whole box)."""
    params = program.parameters()
    box = {}
    for p in vary:
        lo, hi = BOX[p]
        if local > 0:
            x = min(max(float(params[p].value), lo), hi)
            lo, hi = max(lo, x - local * (BOX[p][1] - BOX[p][0])), min(hi, x + local * (BOX[p][1] - BOX[p][0]))
        box[p] = (lo, hi)
    return box


def collected(file: Path, runner, program, n: int, vary, variation, seed: int, scene: str, box: dict):
    """``n`` executions with ``vary`` sampled over ``box``, resumable (``file.partial/``)."""
    from nrp.shadow.collect import Checkpoint
    from nrp.shadow.scene_runs import collect_in_scene, load_scene_executions, save_scene_executions

    if file.exists():
        return load_scene_executions(file)
    checkpoint = Checkpoint(file.with_name(file.name + ".partial"), {
        "program": program.to_json(), "n": n, "seed": seed, "vary": list(vary), "box": box,
        "variation": variation.to_json()}, program,
        save=lambda p, runs: save_scene_executions(p, runs, program), load=load_scene_executions)
    done = checkpoint.load()
    runs = collect_in_scene(runner, program, n, vary=vary, variation=variation, seed=seed, box=box, done=done,
                            finished=checkpoint.add)
    save_scene_executions(file, runs, program, scene, variation, vary=list(vary), seed=seed, box=box)
    checkpoint.clear()
    return runs


def black_box(method: str, runner, program, vary, variation, budget: int, repeats: int, seed: int) -> dict:
    """CMA-ES or random search on simulated executions of ``program`` over ``BOX`` of ``vary``."""
    from nrp.shadow.blackbox import cma_es, random_search
    from nrp.shadow.scene_runs import seeds_of

    params = program.parameters()
    lower = np.array([BOX[p][0] for p in vary])
    upper = np.array([BOX[p][1] for p in vary])
    x0 = np.clip([float(params[p].value) for p in vary], lower, upper)
    generation = [0]

    def simulated(X: np.ndarray, reps: int) -> np.ndarray:
        generation[0] += 1
        sets = [dict(zip(vary, map(float, row))) for row in X]
        worlds = seeds_of(seed, reps, stream=1000 * (1 + (method == "random")) + generation[0])
        runs = runner.evaluate(program, sets, worlds, variation)        # [set][world]
        return np.array([np.mean([float(not r.success) + WEIGHT * r.duration for r in row]) for row in runs])

    t = time.perf_counter()
    if method == "cma":
        best, trace = cma_es(simulated, lower, upper, x0, budget=budget, repeats=repeats, seed=seed)
    else:
        best, trace = random_search(simulated, lower, upper, budget=budget, repeats=repeats, seed=seed, x0=x0)
    return {"values": dict(zip(vary, best.tolist())), "executions": trace[-1]["executions"] if trace else 0,
            "seconds": time.perf_counter() - t}


def row_of(runs) -> dict:
    from nrp.shadow.scene_runs import measure

    row = measure(runs)
    row["objective"] = (1 - row["task_success"]) + WEIGHT * row["cycle_time"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/close_loop")
    ap.add_argument("--cases", default=",".join(CASES), help="SCENE:DEMO,... (demonstrations of examples/demos)")
    ap.add_argument("--perturb", default="bar_tip=0.01,product=0.005", help="the worlds (nrp shadow collect --perturb)")
    ap.add_argument("--vary", nargs="+", default=VARY)
    ap.add_argument("--train", type=int, default=60, help="executions the shadow is first trained on")
    ap.add_argument("--rounds", type=int, default=2, help="refinement rounds of SPI")
    ap.add_argument("--per-round", type=int, default=20, help="executions per refinement round")
    ap.add_argument("--local", type=float, default=0.25,
                    help="training executions within this fraction of each box span either side of the input (0: all "
                         "of BOX)")
    ap.add_argument("--trust", type=float, default=0.5,
                    help="SPI's trust region: a fraction of the trained box either side of the incumbent (0: none)")
    ap.add_argument("--repeats", type=int, default=2, help="executions per CMA-ES / random-search candidate")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--evals", type=int, default=200, help="held-out worlds every program is executed on")
    ap.add_argument("--chunk", type=int, default=20, help="held-out worlds per saved chunk")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                    help="executions as Ray tasks: a local instance of --workers CPUs, or the cluster at ADDRESS")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--iterations", type=int, default=150, help="SPI's Adam iterations")
    ap.add_argument("--starts", type=int, default=16, help="SPI's starting points")
    args = ap.parse_args()

    import torch

    from nrp.api.cluster import open_pool
    from nrp.kb.bridge import KnowledgeBase
    from nrp.shadow.close_loop import optimize_in_scene, train_models
    from nrp.shadow.scene_runs import SceneRunner, seeds_of, vary_paths
    from nrp.shadow.train import TrainConfig
    from nrp.sim.skills.perturb import Variation

    torch.set_num_threads(1)
    t_all = time.perf_counter()
    out_root = Path(args.out)
    out_root.mkdir(parents=True, exist_ok=True)
    variation = Variation.parse(args.perturb)
    seeds = list(range(args.seeds))
    budget = args.train + args.rounds * args.per_round
    results: dict = {"objective": OBJECTIVE, "variation": variation.to_json(), "vary": args.vary, "box": BOX,
                     "budget": budget, "seeds": len(seeds), "evals": args.evals, "settings": vars(args),
                     "cpus": os.cpu_count(), "programs": {}}
    kb = KnowledgeBase()
    pool = open_pool(args.ray, args.workers) if args.ray else None
    scenes: dict = {}
    cases = [tuple(case.split(":", 1)) for case in args.cases.split(",")]
    if any(len(case) != 2 for case in cases):
        raise SystemExit(f"--cases {args.cases}: expected SCENE:DEMO,...")
    try:
        for scene_name, demo in cases:
            out = out_root / f"{scene_name}_{demo}"
            program = synthesized(out, demo, scene_name, kb, scenes)
            vary = vary_paths(program, args.vary)
            label = f"{scene_name}/{demo}"
            with SceneRunner(scene_name, workers=args.workers, kb=kb, loaded=scenes.get(scene_name),
                             pool=pool) as runner:
                t = time.perf_counter()
                train = collected(out / "train.npz", runner, program, args.train, vary, variation, 0, scene_name,
                                  local_box(program, vary, args.local))
                log(f"{label}: {len(train)} training executions ({time.perf_counter() - t:.0f} s), task success "
                    f"{np.mean([r.success for r in train]):.0%}")
                sets: dict[str, dict] = {}
                for s in seeds:
                    file = out / f"spi_{s}.json"
                    if not file.exists():
                        t = time.perf_counter()
                        models = out / f"models_{s}"
                        config = TrainConfig(hidden=32, layers=2, stride=5, epochs=args.epochs, seed=s)
                        train_models(out / "train.npz", program, models, config=config, seed=s)
                        outcome = optimize_in_scene(program, runner, models, objective=OBJECTIVE, data=out / "train.npz",
                                                    rounds=args.rounds, per_round=args.per_round, verify_runs=0, seed=s,
                                                    trust=args.trust or None,
                                                    variation=variation, config=config,
                                                    spi=dict(iterations=args.iterations, starts=args.starts, lr=0.02))
                        changed = outcome.program.parameters()
                        file.write_text(json.dumps({"values": {p: changed[p].value for p in vary},
                                                    "executions": args.train + outcome.executions,
                                                    "predicted": [outcome.spi.initial, outcome.spi.final],
                                                    "rounds": outcome.rounds, "seconds": time.perf_counter() - t},
                                                   indent=1))
                        log(f"{label} SPI, refined (seed {s}): {time.perf_counter() - t:.0f} s, predicted "
                            f"{outcome.spi.initial:.3f} -> {outcome.spi.final:.3f}\n  "
                            + outcome.spi.diff.replace("\n", "\n  "))
                    sets[f"SPI, refined/{s}"] = json.loads(file.read_text())
                    for method in ("cma", "random"):
                        file = out / f"{method}_{s}.json"
                        if not file.exists():
                            found = black_box(method, runner, program, vary, variation, budget, args.repeats, s)
                            file.write_text(json.dumps(found, indent=1))
                            log(f"{label} {method} (seed {s}): {found['executions']} executions, "
                                f"{found['seconds']:.0f} s")
                        sets[f"{'CMA-ES' if method == 'cma' else 'random search'}/{s}"] = json.loads(file.read_text())
                # 5. every program on the same held-out worlds, in chunks
                labels = ["synthesized"] + list(sets)
                value_sets = [{}] + [sets[k]["values"] for k in sets]
                worlds = seeds_of(EVAL_SEED, args.evals, stream=1)
                evals_file = out / "evals.json"
                evals = json.loads(evals_file.read_text()) if evals_file.exists() else {}
                if evals.get("labels") != labels or evals.get("values") != value_sets:
                    evals = {"labels": labels, "values": value_sets, "chunks": {}}
                for c in range(0, len(worlds), args.chunk):
                    if str(c) in evals["chunks"]:
                        continue
                    t = time.perf_counter()
                    runs = runner.evaluate(program, value_sets, worlds[c:c + args.chunk], variation)
                    evals["chunks"][str(c)] = [[{"success": r.success, "duration": r.duration,
                                                 "path_length": r.path_length} for r in row] for row in runs]
                    evals_file.write_text(json.dumps(evals))
                    log(f"{label}: held-out worlds {c}..{c + len(runs[0]) - 1} ({time.perf_counter() - t:.0f} s)")
            per_set = [sum((evals["chunks"][str(c)][j] for c in range(0, len(worlds), args.chunk)), [])
                       for j in range(len(labels))]
            rows = {}
            for label_j, runs in zip(labels, per_set):
                ok = np.array([r["success"] for r in runs], float)
                rows[label_j] = {"task_success": float(ok.mean()), "cycle_time": float(np.mean([r["duration"] for r in runs])),
                                 "objective": float(1 - ok.mean() + WEIGHT * np.mean([r["duration"] for r in runs])),
                                 "executions": sets.get(label_j, {}).get("executions", 0)}
            results["programs"][label] = {"program": program.name, "rows": rows}
    finally:
        kb.close()
        if pool is not None:
            pool.close()
    results["seconds"] = time.perf_counter() - t_all
    (out_root / "results.json").write_text(json.dumps(results, indent=1))
    print_table(results, seeds)


def print_table(results: dict, seeds: list[int]) -> None:
    methods = ("SPI, refined", "CMA-ES", "random search")
    print(f"\nhanging programs synthesized from demonstrations, executed on the same {results['evals']} held-out "
          f"worlds each ({results['variation']}); objective {OBJECTIVE}; every optimiser spends "
          f"{results['budget']} simulated executions")
    head = f"{'program':<36} {'method':<16} {'task success':>18} {'cycle time (s)':>18} {'objective':>16}"
    print(head)
    summary = {m: [] for m in ("synthesized", *methods)}
    for label, prog in results["programs"].items():
        rows = prog["rows"]
        base = rows["synthesized"]
        print(f"{label:<36} {'synthesized':<16} {base['task_success']:>18.1%} {base['cycle_time']:>18.2f} "
              f"{base['objective']:>16.4f}")
        summary["synthesized"].append([base] * len(seeds))
        for m in methods:
            per = [rows[f"{m}/{s}"] for s in seeds]
            summary[m].append(per)
            f = lambda k: (np.mean([r[k] for r in per]), np.std([r[k] for r in per]))  # noqa: E731
            (ts, tss), (ct, cts), (ob, obs) = f("task_success"), f("cycle_time"), f("objective")
            print(f"{'':<36} {m:<16} {ts:>11.1%} ± {tss:4.1%} {ct:>11.2f} ± {cts:4.2f} {ob:>9.4f} ± {obs:.4f}")
    print(f"{'all programs':<36}")
    for m, per_program in summary.items():
        if not per_program:
            continue
        by_seed = np.array([[r["task_success"] for r in seeds_rows] for seeds_rows in per_program])   # (programs, seeds)
        cyc = np.array([[r["cycle_time"] for r in seeds_rows] for seeds_rows in per_program])
        ts, ct = by_seed.mean(axis=0), cyc.mean(axis=0)          # the mean over programs, per seed
        print(f"{'':<36} {m:<16} {ts.mean():>11.1%} ± {ts.std():4.1%} {ct.mean():>11.2f} ± {ct.std():4.2f}")
    print("(± : the spread (std) over the seeds of the optimisers; the synthesized program has no seed)")
    print(f"total {results['seconds']:.0f} s")


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
