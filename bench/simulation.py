"""Simulation speed while executing a source program in the MuJoCo physics (sim.execute).

    .venv/bin/python bench/simulation.py [--program tests/data/sim/lab_hang.json] [--runs 3] [--seeds 0 1 2]

Prints, per run, the real-time factor (simulated seconds per wall-clock second) of the whole
execution and per skill type: simulated and wall time, real-time factor. Also the bare
physics step rate of the scene (``mj_step`` alone, the upper bound). Everything runs on one
core (MuJoCo is single-threaded here; the IK's torch runs with one thread). The first run
includes one-off costs (torch import, building the IK chain), so it is reported apart.
"""
from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict
from pathlib import Path

import mujoco

ROOT = Path(__file__).resolve().parents[1]


def step_rate(model: mujoco.MjModel, data: mujoco.MjData, seconds: float = 2.0) -> float:
    """Bare physics: simulated seconds per wall second of ``mj_step`` from the current state."""
    d = mujoco.MjData(model)
    mujoco.mj_copyData(d, model, data)
    n = int(seconds / model.opt.timestep)
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(model, d)
    return n * model.opt.timestep / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--program", type=Path, default=ROOT / "tests" / "data" / "sim" / "lab_hang.json")
    ap.add_argument("--runs", type=int, default=3, help="timed runs of the nominal world (after a warm-up run)")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2], help="perturbation seeds, one run each")
    args = ap.parse_args()

    from nrp.formats.program import Program
    from nrp.kb.bridge import KnowledgeBase
    from nrp.sim.scene import load_scene
    from nrp.sim.skills.execute import run_program

    program = Program.load(args.program)
    print(f"program {program.name} ({args.program}), {sum(len(s.skills) for s in program.subprograms)} skills; "
          f"cpu count {os.cpu_count()}, load average {os.getloadavg()}")
    with KnowledgeBase() as kb:
        scene = load_scene(kb, program.scene or "lab")
        scene.reset()
        print(f"scene {scene.name}: timestep {scene.model.opt.timestep:.6g} s, bare mj_step "
              f"{step_rate(scene.model, scene.data):.0f}x real time")
        products = scene.of_type("http://w3id.org/nrp/shop#HealingSalve")
        bars = scene.of_type("http://w3id.org/nrp/shop#ShelfMountingBar")
        goal = {"relation": "hangs_on", "object": products[0], "target": bars[0]} if products and bars else None

        t0 = time.perf_counter()
        first = run_program(program, scene, goal=goal)
        print(f"\nwarm-up run (one-off costs included): {time.perf_counter() - t0:.2f} s wall, "
              f"{first.sim_time:.1f} s simulated, {first.real_time_factor:.1f}x; success={first.success} "
              f"task={first.task_success}")

        per_type: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
        reports = []
        runs = [(None, i) for i in range(args.runs)] + [(seed, 0) for seed in args.seeds]
        for seed, _ in runs:
            report = run_program(program, scene, goal=goal, perturb_seed=seed)
            reports.append(report)
            for r in report.skill_results:
                acc = per_type[r.skill]
                acc[0] += r.duration
                acc[1] += r.wall_time
                acc[2] += 1
            label = "nominal" if seed is None else f"seed {seed}"
            print(f"{label:>8}: {report.sim_time:6.1f} s simulated in {report.wall_time:5.2f} s wall = "
                  f"{report.real_time_factor:5.1f}x real time; success={report.success} task={report.task_success}")
        sim = sum(r.sim_time for r in reports)
        wall = sum(r.wall_time for r in reports)
        print(f"\noverall: {sim:.1f} s simulated in {wall:.2f} s wall = {sim / wall:.1f}x real time "
              f"({len(reports)} runs)")
        print(f"\n{'skill type':<30} {'count':>5} {'sim s':>8} {'wall s':>8} {'x real':>7} {'ms wall/skill':>14}")
        for skill, (s, w, n) in sorted(per_type.items(), key=lambda kv: -kv[1][1]):
            print(f"{skill:<30} {n:>5} {s:>8.2f} {w:>8.3f} {s / w if w else float('inf'):>7.1f} {1000 * w / n:>14.1f}")
        scene.unload(kb)


if __name__ == "__main__":
    main()
