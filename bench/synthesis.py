"""Synthesis benchmark and the seed's "Plan succ." column.

Run: .venv/bin/python bench/synthesis.py [--plan-succ] [--scenes lab supermarket] [--demos STEM ...]
Prints the time to the first valid program for one demo per scenario in each scene (IK and
collision checks included, IK cache cleared before each), with the time per stage; with --plan-succ, for every demo in
examples/demos/ and each scene, how many candidate task sequences ground to a program,
and the per-variant table.
"""

from __future__ import annotations

import argparse
import glob
import statistics
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from nrp.kb.bridge import KnowledgeBase
from nrp.sim.scene import load_scene
from nrp.synth.neem import read_demonstration
from nrp.synth.synthesis import synthesize
from nrp.synth.world import clear_ik_cache

FIRST = ["hang_healingsalve_00", "unhang_healingsalve_00", "place_healingsalve_00"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--plan-succ", action="store_true")
    parser.add_argument("--scenes", nargs="+", default=["lab", "supermarket"])
    parser.add_argument("--demos", nargs="+", help="demo file stems (default: all of examples/demos)")
    args = parser.parse_args()
    with KnowledgeBase() as kb:
        scenes = {name: load_scene(kb, name) for name in args.scenes}
        warm = read_demonstration(kb, ROOT / "examples/demos/hang_healingsalve_00.json")
        synthesize(kb, warm, scenes[args.scenes[0]])  # warm-up
        print(f"{'demo':26s} {'scene':12s} {'first program':>14s}   stages (ms)")
        for name in FIRST:
            for scene_name, scene in scenes.items():
                clear_ik_cache()    # cold: no IK answer of an earlier run reused
                t0 = time.perf_counter()
                result = synthesize(kb, read_demonstration(kb, ROOT / f"examples/demos/{name}.json"), scene)
                dt = time.perf_counter() - t0
                stages = ", ".join(f"{k} {v * 1e3:.0f}" for k, v in result.report.timings.items() if k != "total")
                ok = "ok" if result.program else "none"
                print(f"{name:26s} {scene_name:12s} {dt:10.2f} s {ok:>3s}   {stages}")
        if not args.plan_succ:
            return
        print()
        table: dict[tuple[str, str], list[tuple[int, int]]] = defaultdict(list)
        t_all = time.perf_counter()
        paths = sorted(glob.glob(str(ROOT / "examples/demos/*.json")))
        if args.demos:
            paths = [p for p in paths if Path(p).stem in args.demos]
        for path in paths:
            variant = Path(path).stem.split("_")[1]
            for scene_name, scene in scenes.items():
                result = synthesize(kb, read_demonstration(kb, path), scene, all_programs=True)
                report = result.report
                table[(scene_name, variant)].append((report.candidates, report.grounded_candidates))
                print(f"{Path(path).stem:26s} {scene_name:12s} {report.grounded_candidates:3d} / "
                      f"{report.candidates:3d} candidates ground ({report.timings['total']:.1f} s)")
        print(f"\n(all: {time.perf_counter() - t_all:.0f} s)\n")
        print(f"{'scene':12s} {'variant':14s} {'# demos':>8s} {'# cands':>8s} {'plan succ.':>11s} {'demos with a program':>21s}")
        for (scene_name, variant), rows in sorted(table.items()):
            cands = sum(c for c, _ in rows)
            grounded = sum(g for _, g in rows)
            print(f"{scene_name:12s} {variant:14s} {len(rows):8d} {statistics.mean(c for c, _ in rows):8.1f} "
                  f"{grounded:5d}/{cands:<5d} {sum(g > 0 for _, g in rows):14d}/{len(rows)}")


if __name__ == "__main__":
    main()
