"""Start-up of the command line: how much of ``nrp synth``'s wall time is the synthesis (issue 18).

    MUJOCO_GL=osmesa .venv/bin/python bench/startup.py [--runs 3] [--demo examples/demos/hang_healingsalve_00.json]
                                                       [--scene lab] [--out out/bench_startup]

Each run, in this order: ``nrp --help`` (wall), then ``nrp synth DEMO --scene SCENE -o OUT`` (wall, and the
synthesis time it reports on its last line: NEEM, abstraction, grounding and the physics verification);
the ratio wall / reported of the same run, whose target is <= 1.5 (issue 18; the rest is interpreter
start, imports, the knowledge base, reading the scene and demonstration, writing and exiting). Then one
more ``nrp synth`` under ``-X importtime`` (not timed) gives the import time of the heaviest modules and
says whether torch, pytorch_kinematics and matplotlib were imported at all. Prints the medians and
every run; the load average before and after (the machine is shared: compare ratios, not seconds).
About 15 s per run on a loaded 2-core machine.
"""
from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NRP = Path(sys.executable).parent / "nrp"
#: Packages whose import time is printed when they are imported (and said to be absent when not).
HEAVY = ("torch", "pytorch_kinematics", "matplotlib", "matplotlib.pyplot", "scipy", "mujoco", "pyswip", "numpy",
         "jsonschema")
_REPORTED = re.compile(r"attempts, ([0-9.]+) s; report in")


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "osmesa")
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    env.pop("PYTHONIMPORTTIME", None)
    return env


def wall(cmd: list[str], env: dict[str, str]) -> tuple[float, str, str]:
    """Wall time (s), stdout and stderr of ``cmd``; fails loudly if it does."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return dt, proc.stdout, proc.stderr


def import_times(stderr: str) -> dict[str, tuple[int, int]]:
    """``{module: (indent level, cumulative microseconds)}`` of a ``-X importtime`` log (first import)."""
    out: dict[str, tuple[int, int]] = {}
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = line[len("import time:"):].split("|")
        level = (len(name) - len(name.lstrip(" "))) // 2
        out.setdefault(name.strip(), (level, int(cumulative)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3, help="paired runs of nrp --help and nrp synth")
    ap.add_argument("--demo", type=Path, default=Path("examples/demos/hang_healingsalve_00.json"))
    ap.add_argument("--scene", default="lab")
    ap.add_argument("--out", type=Path, default=Path("out/bench_startup"), help="folder for the programs written")
    ap.add_argument("--top", type=int, default=12, help="how many of the slowest top-level imports to print")
    args = ap.parse_args()
    env = _environment()
    synth = [str(NRP), "synth", str(args.demo), "--scene", args.scene, "-o", str(args.out)]
    print(f"machine: {os.cpu_count()} cores, load average before {os.getloadavg()}")
    print(f"command: {' '.join(synth[1:])}")

    rows = []
    print(f"\n{'run':>3} {'--help s':>9} {'synth wall s':>13} {'reported s':>11} {'wall/reported':>14}")
    for i in range(args.runs):
        t_help, _, _ = wall([str(NRP), "--help"], env)
        t_synth, out, _ = wall(synth, env)
        match = _REPORTED.search(out)
        if match is None:
            raise SystemExit(f"no synthesis time in the output of nrp synth:\n{out}")
        reported = float(match.group(1))
        rows.append((t_help, t_synth, reported, t_synth / reported))
        print(f"{i:>3} {t_help:>9.3f} {t_synth:>13.2f} {reported:>11.2f} {t_synth / reported:>14.2f}")
    med = [statistics.median(r[k] for r in rows) for k in range(4)]
    print(f"{'med':>3} {med[0]:>9.3f} {med[1]:>13.2f} {med[2]:>11.2f} {med[3]:>14.2f}   "
          f"(target: --help < 0.3 s, wall/reported <= 1.5)")
    print(f"start-up and exit outside the synthesis: {med[1] - med[2]:.2f} s (median of wall - reported)")

    _, _, log = wall([sys.executable, "-X", "importtime", "-m", "nrp.api.cli", *synth[1:]], env)
    times = import_times(log)
    total = sum(us for level, us in times.values() if level == 0)
    print(f"\nimports of nrp synth (-X importtime, one run): {total / 1e6:.2f} s in all")
    for name in HEAVY:
        if name in times:
            print(f"  {name:<24} {times[name][1] / 1e6:6.3f} s")
        else:
            print(f"  {name:<24} not imported")
    print(f"slowest top-level imports:")
    top = sorted(((us, name) for name, (level, us) in times.items() if level == 0), reverse=True)[:args.top]
    for us, name in top:
        print(f"  {name:<40} {us / 1e6:6.3f} s")
    print(f"\nload average after {os.getloadavg()}")


if __name__ == "__main__":
    main()
