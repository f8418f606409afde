"""Simulation speed while executing a source program in the MuJoCo physics (sim.execute), against
bare physics on the same states.

    .venv/bin/python bench/simulation.py [--program tests/data/sim/lab_hang.json] [--runs 5] [--seeds 0 1 2] [--control-steps K]

The headline is the execution's physics steps per second as a fraction of bare ``mj_step`` on the
**same states**: one instrumented run of the program keeps the physics state (``mj_getState``,
full integration state with the controls) and the gripper servo's model parameters before
every ``Controller.step`` call; the bare rate replays exactly those calls, each from its own
state, timing only ``mj_step(m, d, k)`` (MuJoCo's own loop, no Python between steps). The
timed executions and the bare replays alternate (``--runs`` pairs), so both see the same
machine load; the ratio is of their sums. Also printed: the real-time factor of each run
(nominal and perturbed ``--seeds``) and per skill type. Everything runs on one core (MuJoCo is
single-threaded here; the IK's torch runs with one thread). The first run includes one-off
costs (torch import, building the IK chain), so it is reported apart.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np

from nrp.formats.program import Program
from nrp.kb.bridge import KnowledgeBase
from nrp.sim import robot as R
from nrp.sim.control import Controller
from nrp.sim.scene import load_scene
from nrp.sim.skills.execute import run_program
from nrp.sim.skills.perturb import perturb, unperturb

ROOT = Path(__file__).resolve().parents[1]
STATE = mujoco.mjtState.mjSTATE_INTEGRATION
#: Model arrays a run changes (the gripper servo, by set_grip_force): part of a replayed state.
GRIP_ARRAYS = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange")


class _StateRecorder(Controller):
    """A controller that keeps, before each :meth:`step` call, the physics state, the gripper
    servo's model parameters and the number of steps (for the bare replay)."""

    def __init__(self, scene, **kwargs) -> None:
        self.calls: list[tuple[np.ndarray, tuple[np.ndarray, ...], int]] = []
        super().__init__(scene, **kwargs)

    def step(self, n: int = 1) -> None:
        m, d = self.model, self.data
        state = np.empty(mujoco.mj_stateSize(m, STATE))
        mujoco.mj_getState(m, d, state, STATE)
        a = self.grip_act
        self.calls.append((state, tuple(getattr(m, k)[a].copy() for k in GRIP_ARRAYS), int(n)))
        super().step(n)


def execute(program: Program, scene, goal, seed: int | None = None, control_steps: int | None = None,
            controller: type[Controller] = Controller):
    """:func:`run_program` from the reset (and perturbed) scene, on a ``controller`` with
    ``control_steps`` (``None``: its default); the execution report and the controller."""
    wall = time.perf_counter()
    unperturb(scene)
    scene.reset()
    if seed is not None:
        perturb(scene, seed)
    ctl = controller(scene, **({} if control_steps is None else {"control_steps": control_steps}))
    report = run_program(program, scene, goal=goal, reset=False, controller=ctl)
    report.wall_time = time.perf_counter() - wall
    return report, ctl


def record_states(program: Program, scene, goal, control_steps: int | None = None):
    """The step calls of one nominal run of ``program`` (each a state, the gripper servo, steps)."""
    return execute(program, scene, goal, None, control_steps, _StateRecorder)[1].calls


def bare_seconds(model: mujoco.MjModel, calls) -> tuple[float, int]:
    """Wall seconds of ``mj_step`` alone over the recorded calls (each from its own state) and
    the number of physics steps."""
    d = mujoco.MjData(model)
    a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, R.GRIPPER_ACTUATOR_NAME)
    saved = tuple(getattr(model, k)[a].copy() for k in GRIP_ARRAYS) if a >= 0 else ()
    total, steps = 0.0, 0
    clock = time.perf_counter
    try:
        for state, grip, n in calls:
            mujoco.mj_setState(model, d, state, STATE)
            if a >= 0:
                for k, v in zip(GRIP_ARRAYS, grip):
                    getattr(model, k)[a] = v
            t0 = clock()
            mujoco.mj_step(model, d, n)
            total += clock() - t0
            steps += n
    finally:
        for k, v in zip(GRIP_ARRAYS, saved):
            getattr(model, k)[a] = v
    return total, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--program", type=Path, default=ROOT / "tests" / "data" / "sim" / "lab_hang.json")
    ap.add_argument("--runs", type=int, default=5, help="timed nominal runs, each paired with a bare replay")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2], help="perturbation seeds, one run each")
    ap.add_argument("--control-steps", type=int, default=None,
                    help="physics steps per control tick (default: the controller's, sim.control.CONTROL_RATE)")
    args = ap.parse_args()

    program = Program.load(args.program)
    print(f"program {program.name} ({args.program}), {sum(len(s.skills) for s in program.subprograms)} skills; "
          f"cpu count {os.cpu_count()}, load average {tuple(round(x, 2) for x in os.getloadavg())}")
    with KnowledgeBase() as kb:
        scene = load_scene(kb, program.scene or "lab")
        m = scene.model
        steps = Controller(scene, **({} if args.control_steps is None else {"control_steps": args.control_steps})
                           ).control_steps
        print(f"scene {scene.name}: timestep {m.opt.timestep:.6g} s, control tick {steps} steps "
              f"({1 / (steps * m.opt.timestep):.0f} Hz)")
        products = scene.of_type("http://w3id.org/nrp/shop#HealingSalve")
        bars = scene.of_type("http://w3id.org/nrp/shop#ShelfMountingBar")
        goal = {"relation": "hangs_on", "object": products[0], "target": bars[0]} if products and bars else None

        t0 = time.perf_counter()
        first, _ = execute(program, scene, goal, None, args.control_steps)
        print(f"\nwarm-up run (one-off costs included): {time.perf_counter() - t0:.2f} s wall, "
              f"{first.sim_time:.1f} s simulated, {first.real_time_factor:.1f}x; success={first.success} "
              f"task={first.task_success}")
        calls = record_states(program, scene, goal, args.control_steps)

        per_type: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
        exec_wall, bare_wall, exec_steps, bare_steps = [], [], 0, 0
        print(f"\n{'run':>8}  {'sim s':>6} {'wall s':>6} {'x real':>6}   {'bare s':>6} {'x real':>6}   "
              f"{'exec/bare':>9}")
        runs = [None] * args.runs + list(args.seeds)
        for seed in runs:
            report, _ = execute(program, scene, goal, seed, args.control_steps)
            for r in report.skill_results:
                acc = per_type[r.skill]
                acc[0] += r.duration
                acc[1] += r.wall_time
                acc[2] += 1
            steps = int(round(report.sim_time / m.opt.timestep))
            label = "nominal" if seed is None else f"seed {seed}"
            line = (f"{label:>8}  {report.sim_time:6.1f} {report.wall_time:6.2f} {report.real_time_factor:6.1f}   ")
            if seed is None:                  # paired with a bare replay of the nominal run's states
                bare, n = bare_seconds(m, calls)
                exec_wall.append(report.wall_time)
                bare_wall.append(bare)
                exec_steps += steps
                bare_steps += n
                ratio = (steps / report.wall_time) / (n / bare)
                line += f"{bare:6.2f} {n * m.opt.timestep / bare:6.1f}   {100 * ratio:8.1f}%"
            print(line + f"   success={report.success} task={report.task_success}")
        exec_rate = exec_steps / sum(exec_wall)
        bare_rate = bare_steps / sum(bare_wall)
        print(f"\nbare mj_step on the program's states: {bare_rate:,.0f} steps/s "
              f"({bare_rate * m.opt.timestep:.1f}x real time; {1e6 / bare_rate:.1f} us/step)")
        print(f"program execution:                    {exec_rate:,.0f} steps/s "
              f"({exec_rate * m.opt.timestep:.1f}x real time; {1e6 / exec_rate:.1f} us/step, "
              f"median run {statistics.median(exec_wall):.2f} s)")
        print(f"EXECUTION / BARE PHYSICS: {100 * exec_rate / bare_rate:.1f} %  "
              f"(Python per physics step: {1e6 / exec_rate - 1e6 / bare_rate:.1f} us; "
              f"{args.runs} paired runs, load average {tuple(round(x, 2) for x in os.getloadavg())})")

        print(f"\n{'skill type':<30} {'count':>5} {'sim s':>8} {'wall s':>8} {'x real':>7} {'ms wall/skill':>14}")
        for skill, (s, w, n) in sorted(per_type.items(), key=lambda kv: -kv[1][1]):
            print(f"{skill:<30} {n:>5} {s:>8.2f} {w:>8.3f} {s / w if w else float('inf'):>7.1f} {1000 * w / n:>14.1f}")
        scene.unload(kb)


if __name__ == "__main__":
    main()
