"""Synthesized hanging programs on held-out worlds of the issue's variation (bars up to 1 cm off,
products up to 5 mm): task success, cycle time and where the failures happen.

    MUJOCO_GL=osmesa .venv/bin/python bench/hang_touch.py [--cases lab:hang_healingsalve_00,...]
        [--evals 20] [--workers 2] [--out out/hang_touch] [--programs DIR ...]

Synthesizes each case's program (cached in ``--out/<scene>_<demo>/program.json``, like
``bench/close_loop.py``) or takes ``program.json`` of the same case from every ``--programs``
folder (e.g. the programs an earlier version synthesized, to compare before/after), and executes
them on the bench's held-out worlds (``bench/close_loop.py``'s ``EVAL_SEED``, stream 1: the same
worlds).  Prints per program the task success, mean cycle time and the failing skills with their
count; about 10 s per execution on the shared 2 cores.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from close_loop import CASES, EVAL_SEED, synthesized  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=",".join(CASES[:1] + CASES[3:4]))
    ap.add_argument("--evals", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--perturb", default="bar_tip=0.01,product=0.005")
    ap.add_argument("--out", default="out/hang_touch")
    ap.add_argument("--programs", nargs="*", default=[], help="folders with <scene>_<demo>/program.json to compare")
    ap.add_argument("--only-given", action="store_true", help="only the --programs, not the one synthesized now")
    args = ap.parse_args()

    from nrp.formats.program import Program
    from nrp.kb.bridge import KnowledgeBase
    from nrp.shadow.scene_runs import SceneRunner, seeds_of
    from nrp.sim.skills.perturb import Variation

    variation = Variation.parse(args.perturb)
    worlds = seeds_of(EVAL_SEED, args.evals, stream=1)
    kb = KnowledgeBase()
    scenes: dict = {}
    t_all = time.perf_counter()
    try:
        for case in args.cases.split(","):
            scene_name, demo = case.split(":", 1)
            versions = {} if args.only_given else {
                "synthesized now": synthesized(Path(args.out) / f"{scene_name}_{demo}", demo, scene_name, kb, scenes)}
            for folder in args.programs:
                versions[folder] = Program.load(Path(folder) / f"{scene_name}_{demo}" / "program.json")
            with SceneRunner(scene_name, workers=args.workers, kb=kb, loaded=scenes.get(scene_name)) as runner:
                for label, program in versions.items():
                    t = time.perf_counter()
                    runs = runner.evaluate(program, [{}], worlds, variation)[0]
                    ok = np.array([r.success for r in runs])
                    where = collections.Counter(
                        f"{r.results[-1].name}: {r.results[-1].reason.split(' after')[0]}" if r.results and
                        not r.results[-1].success else "goal" for r in runs if not r.success)
                    lows = [float(r.bar_offset[2]) * 1000 for r in runs if not r.success]
                    print(f"  per world: {''.join('1' if r.success else '0' for r in runs)}")
                    print(f"{scene_name}/{demo} [{label}]: task success {ok.mean():.0%} ({ok.sum()}/{len(ok)}), "
                          f"cycle {np.mean([r.duration for r in runs]):.1f} s, {time.perf_counter() - t:.0f} s wall; "
                          f"failures {dict(where)}; their bar z offsets (mm) {np.round(lows, 1).tolist()}", flush=True)
    finally:
        kb.close()
    print(f"total {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    main()
