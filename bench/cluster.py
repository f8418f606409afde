"""Batch conversion on Ray against the local worker pool, the scaling from 1 to 2 Ray workers,
the engine's own cost per task, and a projection for a cluster of 100 nodes.

Run: .venv/bin/python bench/cluster.py [--traces 60] [--scene lab]      (about 6 min on 2 cores)

Needs the extra ``nrp[ray]``. The corpus is bench/batch.py's (the bundled demonstrations, some
under a second name, and 5 malformed traces), cut to ``--traces``. Each row is one ``nrp batch``
command (a fresh process: start-up included, as a user runs it):

- ``local 2``: the local worker pool (``--workers 2``), the baseline;
- ``ray 1`` / ``ray 2``: ``--ray`` (a local Ray instance with 1 or 2 CPUs, one warm worker each).

Printed per row: wall time, programs/min, the ratio to the baseline, and the steady state (the
wall time after the first result came back, so without start-up). Then the engine's cost per
task: a no-op task through :class:`nrp.api.cluster.RayPool` and through the local pool (both
with 2 workers, started before timing). The projection for 100 nodes of 2 CPUs: every task
costs the measured synthesis time of one trace on one worker; the driver (this machine) does,
per task, the engine's dispatch and writing the trace's folder, one at a time. Throughput is
the lower of the nodes' rate and the driver's rate.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from batch import make_traces  # noqa: E402  (the corpus of bench/batch.py)

from nrp.api.cluster import RayPool  # noqa: E402
from nrp.api.pipeline import write_folder  # noqa: E402
from nrp.api.workers import WorkerPool  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def noop(ctx, i: int) -> int:
    return i


def batch(folder: Path, out: Path, scene: str, workers: int, ray: bool) -> dict[str, float]:
    """One ``nrp batch`` run; wall time and the time until the first result folder appeared."""
    argv = [sys.executable, "-m", "nrp.api.cli", "batch", str(folder), "--scene", scene, "-o", str(out),
            "--workers", str(workers)] + (["--ray"] if ray else [])
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    first = None
    while proc.poll() is None:
        if first is None and any(out.glob("*/result.json")):
            first = time.perf_counter() - t0
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):      # 1: some traces were bad (the corpus has 5)
        raise SystemExit(f"nrp batch failed ({proc.returncode}): {proc.stderr.read()}")
    results = json.loads((out / "summary.json").read_text())
    programs = sum(r["status"] == "ok" for r in results)
    task_times = [r["time"] for r in results if r.get("time")]
    return {"wall": wall, "first": first or wall, "programs": programs, "traces": len(results),
            "task": statistics.mean(task_times)}


def per_task_cost(pool, n: int) -> float:
    """Seconds per no-op task through ``pool`` (its workers already started)."""
    for f in [pool.submit(noop, i=i).future for i in range(4)]:
        f.result(timeout=300)
    t0 = time.perf_counter()
    for f in [pool.submit(noop, i=i).future for i in range(n)]:
        f.result(timeout=300)
    return (time.perf_counter() - t0) / n


def write_cost(out: Path) -> float:
    """Seconds the driver takes to write one trace's folder (atomic), on ``out``'s results."""
    folders = [p for p in out.iterdir() if (p / "program.json").exists()][:20]
    contents = [{f.name: f.read_text() for f in p.iterdir() if f.is_file()} for p in folders]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for k, files in enumerate(contents):
            write_folder(Path(tmp) / str(k), files, atomic=True)
        return (time.perf_counter() - t0) / len(contents)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--traces", type=int, default=60)
    parser.add_argument("--scene", default="lab")
    parser.add_argument("--noop-tasks", type=int, default=300)
    args = parser.parse_args()
    base = Path(tempfile.mkdtemp(prefix="nrp-cluster-"))
    try:
        folder = base / "traces"
        folder.mkdir()
        make_traces(folder)
        for path in sorted(folder.glob("*.json"))[args.traces:]:
            path.unlink()
        rows = {}
        for name, workers, ray in (("local 2", 2, False), ("ray 1", 1, True), ("ray 2", 2, True)):
            rows[name] = batch(folder, base / name.replace(" ", "_"), args.scene, workers, ray)
        base_rate = rows["local 2"]["programs"] / rows["local 2"]["wall"] * 60
        print(f"{rows['local 2']['traces']} traces ({rows['local 2']['programs']} programs), scene {args.scene}, "
              f"2-core CPU\n")
        print(f"{'run':<9}{'wall s':>8}{'prog/min':>10}{'vs local':>10}{'steady s':>10}{'steady prog/min':>17}"
              f"{'task s':>8}")
        for name, r in rows.items():
            rate = r["programs"] / r["wall"] * 60
            steady = r["wall"] - r["first"]
            print(f"{name:<9}{r['wall']:>8.1f}{rate:>10.1f}{rate / base_rate:>9.2f}x{steady:>10.1f}"
                  f"{(r['programs'] - 1) / steady * 60:>17.1f}{r['task']:>8.2f}")
        s1, s2 = (rows[n]["wall"] - rows[n]["first"] for n in ("ray 1", "ray 2"))
        print(f"\nscaling 1 -> 2 Ray workers (steady state): {s1 / s2:.2f}x (2.00x is linear)")

        with RayPool(2) as pool:
            ray_cost = per_task_cost(pool, args.noop_tasks)
        with WorkerPool(2) as pool:
            pool.wait_ready(300)
            local_cost = per_task_cost(pool, args.noop_tasks)
        write = write_cost(base / "ray_2")
        print(f"\nengine cost per task (no-op, 2 workers): Ray {ray_cost * 1e3:.2f} ms, local pool "
              f"{local_cost * 1e3:.2f} ms ({ray_cost / local_cost:.1f}x); driver writes a folder in "
              f"{write * 1e3:.2f} ms")

        task = rows["ray 1"]["task"]            # one trace's synthesis on an uncontended worker
        nodes_rate = 100 * 2 / task
        driver_rate = 1 / (ray_cost + write)
        rate = min(nodes_rate, driver_rate)
        print(f"\nprojection, 100 nodes x 2 CPUs: nodes {nodes_rate * 60:,.0f} traces/min "
              f"(200 / {task:.2f} s), driver {driver_rate * 60:,.0f} traces/min (1 / {(ray_cost + write) * 1e3:.1f} ms)"
              f" -> {rate * 60:,.0f} programs/min, 10,000 demonstrations in {10_000 / rate / 60:.1f} min "
              f"(+ start-up {rows['ray 2']['first']:.0f} s) against {10_000 / (base_rate / 60) / 3600:.1f} h locally")
    finally:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
