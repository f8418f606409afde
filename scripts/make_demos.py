#!/usr/bin/env python
"""Regenerate the demonstration traces in ``examples/demos/``.

    .venv/bin/python scripts/make_demos.py [--out examples/demos] [--jobs 2]

Writes 30 clean traces -- 12 ``hang``, 9 ``unhang``, 9 ``place``, spread evenly over the
three product variants (``hang_healingsalve_00.json`` ...) -- and, in ``special/``, an
interrupted and a glitched ``hang`` demonstration (``hang_interrupted_*.json``,
``hang_glitch_*.json``).  Every trace is recorded in the MuJoCo simulation by
:func:`nrp.sim.record.record`; a seed whose demonstration fails in the physics is skipped
(and reported) and the next seed is tried, so every shipped trace reached its goal.
Recording is deterministic: the same seeds give the same files.
"""
from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nrp.sim.demo.env import VARIANTS
from nrp.sim.demo.record import RecordingError, record, save_trace

PER_VARIANT = {"hang": 4, "unhang": 3, "place": 3}
SPECIAL = [("hang", "interrupted", {"interrupt": True}, "hangingdummy"),
           ("hang", "glitch", {"glitch": True}, "healingsalve")]
SEED_BASE = {"hang": 100, "unhang": 200, "place": 300}
MAX_TRIES = 10


def _job(args):
    scenario, variant, seed, flags = args
    t0 = time.perf_counter()
    try:
        trace = record(scenario, seed, variant=variant, **flags)
    except RecordingError as exc:
        return args, None, str(exc), time.perf_counter() - t0
    return args, trace, None, time.perf_counter() - t0


def _states_line(trace: dict) -> str:
    out = []
    for s in trace["states"]:
        if s["type"] == "support":
            out.append(f"support({s['supporter']})")
        elif s["type"] in ("grasp", "containment"):
            out.append(s["type"])
    return " ".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "examples" / "demos"))
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    out = Path(a.out)
    (out / "special").mkdir(parents=True, exist_ok=True)

    # (file name, scenario, variant, flags, first seed)
    plan = []
    for scenario, n in PER_VARIANT.items():
        for vi, variant in enumerate(VARIANTS):
            for k in range(n):
                seed = SEED_BASE[scenario] + 10 * vi * MAX_TRIES + k * MAX_TRIES
                plan.append((f"{scenario}_{variant}_{k:02d}.json", scenario, variant, {}, seed))
    for scenario, tag, flags, variant in SPECIAL:
        plan.append((f"special/{scenario}_{tag}_{variant}_00.json", scenario, variant, flags,
                     SEED_BASE[scenario] + 900))

    failures = []
    rows = []
    t_all = time.perf_counter()
    pending = {name: (sc, var, fl, seed, 0) for name, sc, var, fl, seed in plan}
    with ProcessPoolExecutor(max_workers=max(1, a.jobs)) as pool:
        while pending:
            names = list(pending)
            jobs = [(pending[n][0], pending[n][1], pending[n][3] + pending[n][4], pending[n][2])
                    for n in names]
            for name, (args, trace, err, dt) in zip(names, pool.map(_job, jobs)):
                sc, var, fl, seed, tries = pending.pop(name)
                if trace is None:
                    failures.append((name, args[2], err))
                    if tries + 1 >= MAX_TRIES:
                        print(f"GIVING UP on {name}: {err}", file=sys.stderr)
                        return 1
                    pending[name] = (sc, var, fl, seed, tries + 1)
                    continue
                save_trace(trace, out / name)
                dur = trace["tf"][trace["objects"][0]["frame"]]["t"][-1]
                rows.append((name, args[2], dur, dt, _states_line(trace)))
    rows.sort()
    for name, seed, dur, dt, line in rows:
        print(f"{name:45s} seed {seed:4d}  {dur:5.1f} s  ({dt:4.1f} s)  {line}")
    for name, seed, err in failures:
        print(f"failed (skipped) {name} seed {seed}: {err}")
    n_ok = len(rows)
    print(f"{n_ok} traces written to {out} in {time.perf_counter() - t_all:.0f} s; "
          f"{len(failures)} failed seeds skipped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
