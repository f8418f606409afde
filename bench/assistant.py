"""The interactive assistant's perception, planning, execution and dialogue, measured.

    MUJOCO_GL=osmesa .venv/bin/python bench/assistant.py [--seeds 10] [--runs 2] [--defects 3] [--only PART ...]

1. Defect detection over ``--seeds`` blade sections with 6 seeded defects each (dents, bumps,
   scratches of 0.3-1.5 mm): true and false positives and false negatives, with the default
   scanner (0.05 mm noise, 0.2 % lost rays) and a poor one (0.1 mm noise, 5 % lost rays).
2. Tool-path deviation: the planned meander (over the detected defects, 50 mm pad, 50 % overlap)
   against the true surface (normal distance, defects included) and against the scanned cloud
   (the nearest point's height), also outside the defects' regions and against the surface as
   designed (no defects): RMSE, MAE, max in mm (the seed: 0.37 / 0.35 / 1.05 mm).
3. Execution: ``--runs`` sanding programs per force set-point (10 N fine, 20 N rough fiberglass),
   each on a blade section with ``--defects`` defects: force error against the set-point on the
   path (mean and max, N, after 0.3 s of build-up) and the share of the seeded defects' area the
   pad covered.
4. The dialogue parser on the hand-written corpus (tests/data/assist/answers.json, written while
   the parser was developed) and on a held-out set written afterwards and never tuned on
   (answers_heldout.json): accuracy by category.
"""
from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def detection(seeds: int) -> None:
    from nrp.sim.cells.blade import BladeCell
    from nrp.sim.perception import detect_defects, match_defects, scan

    print("## Defect detection (6 seeded defects per section)")
    print(f"{'scanner':<34} {'seeded':>6} {'TP':>4} {'FP':>4} {'FN':>4}  {'precision':>9} {'recall':>6}")
    for name, noise, dropout in (("default (0.05 mm, 0.2 % lost)", 5e-5, 0.002), ("poor (0.1 mm, 5 % lost)", 1e-4, 0.05)):
        tp = fp = fn = 0
        for seed in range(seeds):
            cell = BladeCell(seed)
            cloud = scan(cell, cell.workpieces["BladeSection_0"], seed=100 + seed, noise=noise, dropout=dropout)
            a, b, c = match_defects(detect_defects(cloud).regions, cell.defects)
            tp, fp, fn = tp + a, fp + b, fn + c
        print(f"{name:<34} {tp + fn:>6} {tp:>4} {fp:>4} {fn:>4}  {tp / max(tp + fp, 1):>9.3f} {tp / max(tp + fn, 1):>6.3f}")


def deviation(seeds: int) -> None:
    from scipy.spatial import cKDTree

    from nrp.sim.cells.blade import PAD_DIAMETER, BladeCell
    from nrp.sim.coverage import meander, path_quality, region_around
    from nrp.sim.perception import detect_defects, scan

    print("\n## Tool-path deviation (mm)")
    rows = defaultdict(list)
    turns, steps = [], []
    for seed in range(seeds):
        cell = BladeCell(seed)
        wp = cell.workpieces["BladeSection_0"]
        cloud = scan(cell, wp, seed=100 + seed)
        found = detect_defects(cloud)
        path = meander(found.surface, region_around(found.regions, PAD_DIAMETER, wp.bounds), PAD_DIAMETER, 0.5)
        q = path_quality(path)
        turns.append(q["max_turn"])
        steps.append(q["max_step"])
        x, y, z = path[:, 0], path[:, 1], path[:, 2]
        normal = found.surface.normal(x, y)
        true = (z - cell.surface.height(x, y)) * normal[:, 2]
        rows["true surface (with defects)"].append(true)
        away = ~np.any([d.contains(x, y) for d in cell.defects], axis=0)
        rows["true surface, outside defects"].append(true[away])
        rows["as designed (no defects)"].append((z - cell.surface.nominal(x, y)) * normal[:, 2])
        _, nearest = cKDTree(cloud[:, :2]).query(path[:, :2])
        rows["scanned cloud (nearest point)"].append(z - cloud[nearest, 2])
    print(f"{'against':<32} {'RMSE':>6} {'MAE':>6} {'MAX':>6}  (RMSE over sections: mean, std)")
    for name, per in rows.items():
        e = np.concatenate(per) * 1000
        rmse = [float(np.sqrt(np.mean((p * 1000) ** 2))) for p in per]
        print(f"{name:<32} {np.sqrt(np.mean(e ** 2)):6.3f} {np.mean(np.abs(e)):6.3f} {np.max(np.abs(e)):6.3f}"
              f"  ({np.mean(rmse):.3f}, {np.std(rmse):.3f})")
    print(f"smoothness: largest step {max(steps) * 1000:.2f} mm, largest rotation between poses "
          f"{np.degrees(max(turns)):.2f} deg")


def execution(runs: int, defects: int) -> None:
    from nrp.formats.namespaces import SFT
    from nrp.sim.cells.blade import PAD_DIAMETER, BladeCell
    from nrp.sim.coverage import meander, region_around
    from nrp.sim.perception import detect_defects, scan
    from nrp.synth.assist.program import TreatmentPlan, run_treatment, treatment_program

    print(f"\n## Execution ({defects} defects per section, 50 mm pad, 50 % overlap)")
    print(f"{'set-point':<12} {'runs':>4} {'ok':>3} {'path m':>7} {'err mean N':>10} {'err max N':>9} "
          f"{'coverage':>8} {'wall s':>7}")
    for force, velocity in ((10.0, 0.02), (20.0, 0.03)):
        results, lengths = [], []
        for seed in range(runs):
            cell = BladeCell(seed, defects)
            wp = cell.workpieces["BladeSection_0"]
            found = detect_defects(scan(cell, wp, seed=100 + seed))
            path = meander(found.surface, region_around(found.regions, PAD_DIAMETER, wp.bounds), PAD_DIAMETER, 0.5)
            lengths.append(float(np.sum(np.linalg.norm(np.diff(path[:, :3], axis=0), axis=1))))
            plan = TreatmentPlan("bench", SFT + "Sanding", cell.iri("BladeSection_0"), "", path, force, velocity, 1,
                                 {"force": "bench", "path": "bench"})
            results.append(run_treatment(treatment_program(plan), cell))
        ok = [r for r in results if r["success"]]
        mean = np.mean([r["force_error_mean"] for r in ok]) if ok else float("nan")
        peak = max((r["force_error_max"] for r in ok), default=float("nan"))
        cover = np.mean([r["defect_coverage"] for r in results])
        wall = np.mean([r["wall_time"] for r in results])
        print(f"{force:>7.0f} N    {runs:>4} {len(ok):>3} {np.mean(lengths):>7.2f} {mean:>10.2f} {peak:>9.2f} "
              f"{cover * 100:>7.1f}% {wall:>7.1f}")
        for r in results:
            if not r["success"]:
                print(f"    failed: {r['failed']}: {r['reason']}")


def parser_accuracy() -> None:
    from nrp.kb.bridge import KnowledgeBase
    from nrp.synth.assist import Assistant
    from nrp.synth.assist.corpus import evaluate, load_corpus

    print("\n## Dialogue parser")
    with KnowledgeBase() as kb:
        assistant = Assistant(kb)
        for name in ("answers.json", "answers_heldout.json"):
            outcomes = evaluate(assistant, load_corpus(ROOT / "tests" / "data" / "assist" / name))
            by = defaultdict(list)
            for o in outcomes:
                by[o.category].append(o.correct)
            right = sum(o.correct for o in outcomes)
            print(f"{name}: {right}/{len(outcomes)} correct ({100 * right / len(outcomes):.1f} %); by category: "
                  + ", ".join(f"{c} {sum(v)}/{len(v)}" for c, v in sorted(by.items())))
            for o in outcomes:
                if not o.correct:
                    print(f"    wrong: {o.question}: {o.answer!r}: expected {o.expected}, got {o.got}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="blade sections for detection and deviation (default 10)")
    ap.add_argument("--runs", type=int, default=2, help="executions per force set-point (default 2)")
    ap.add_argument("--defects", type=int, default=3, help="defects per section in the executions (default 3)")
    ap.add_argument("--only", nargs="+", choices=("detection", "deviation", "execution", "parser"),
                    help="run only these parts (default all)")
    args = ap.parse_args()
    parts = set(args.only or ("detection", "deviation", "execution", "parser"))
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    load = os.getloadavg()
    print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)")
    t0 = time.perf_counter()
    if "detection" in parts:
        detection(args.seeds)
    if "deviation" in parts:
        deviation(args.seeds)
    if "execution" in parts:
        execution(args.runs, args.defects)
    if "parser" in parts:
        parser_accuracy()
    load = os.getloadavg()
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
