"""Real recordings benchmark (issue 17): realistic recordings to verified programs.

Run: MUJOCO_GL=osmesa .venv/bin/python bench/synth.py [--seeds 60] [--first 1000] [--scenes lab supermarket]
     [--bundled] [--workers 2] [--out out/bench_synth]

Records ``--seeds`` realistic demonstrations (``nrp record --realistic SEED`` for seeds
``--first .. --first+N-1``, seeds the tests do not use; cached in ``OUT/traces/``), then for
each one and each scene synthesizes with physics verification (what ``nrp synth`` does by
default) and runs the emitted program once more from the reset scene with its goal checked
(:func:`nrp.sim.skills.execute.run_program`). ``--bundled`` does the same for the clean demos
of ``examples/demos/`` (unperturbed). Prints, per scenario and scene, how many yield a program
that succeeds in the physics, the time to the first verified program (median, max) with its
stages (NEEM, abstraction, grounding, physics), and every failure with its reason. A
recording whose program's goal already holds in the reset scene (unhanging in the lab, whose
product starts in the basket) is reported as "goal holds before the run", not as a success,
and that row is left out of the rate (column ``strict``: counted as a failure, e.g. a
supermarket place program that puts the product back where it was). Rows are appended to
``OUT/rows.jsonl`` as they finish.
About 1 min per recording and scene on a loaded 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import statistics
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

ROOT = Path(__file__).resolve().parents[1]

from nrp.kb.bridge import KnowledgeBase  # noqa: E402
from nrp.sim.demo.realistic import RecordingError, profile_for, record_realistic  # noqa: E402
from nrp.sim.demo.record import save_trace  # noqa: E402
from nrp.sim.scene import load_scene  # noqa: E402
from nrp.sim.skills.execute import run_program  # noqa: E402
from nrp.sim.skills.goals import check_goal  # noqa: E402
from nrp.sim.skills.perturb import unperturb  # noqa: E402
from nrp.synth.goal import goal_for  # noqa: E402
from nrp.synth.neem import read_demonstration  # noqa: E402
from nrp.synth.synthesis import synthesize  # noqa: E402


def _record(job):
    seed, folder = job
    path = Path(folder) / f"realistic_{seed:04d}.json"
    if path.exists():
        return seed, str(path), ""
    try:
        trace = record_realistic(seed)
    except RecordingError as exc:
        return seed, None, str(exc)
    save_trace(trace, path)
    return seed, str(path), ""


_KB = None
_SCENES: dict = {}


def _init(scenes):
    global _KB
    _KB = KnowledgeBase()
    _KB.__enter__()
    for name in scenes:
        _SCENES[name] = load_scene(_KB, name)


class _TimeLimit(Exception):
    pass


def _alarm(signum, frame):
    raise _TimeLimit


def _synth(job):
    path, scene_name, kind, scenario, limit, several = job
    scene = _SCENES[scene_name]
    row = {"demo": Path(path).stem, "scene": scene_name, "kind": kind, "scenario": scenario, "several": several}
    t = time.perf_counter()
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(int(limit) if limit else 0)
    try:
        trace = read_demonstration(_KB, path)
        unperturb(scene)
        scene.reset()
        result = synthesize(_KB, trace, scene, verify=True)
    except _TimeLimit:
        row.update(status="over the time limit", reason=f"no verified program within {limit} s",
                   wall=time.perf_counter() - t)
        return row
    except Exception as exc:            # a bench row, not a crash: the reason is the figure
        row.update(status="error", reason=f"{type(exc).__name__}: {exc}", wall=time.perf_counter() - t)
        return row
    finally:
        signal.alarm(0)
    row["wall"] = time.perf_counter() - t
    row["timings"] = result.report.timings
    row["candidates"] = result.report.candidates
    row["physics_runs"], row["pruned"] = list(result.report.physics_runs), result.report.pruned
    program = result.program
    if program is None:
        row.update(status="no program", reason=result.report.no_program_reason())
        return row
    row["tasks"] = [sp.task_type.rsplit("#", 1)[-1] for sp in program.subprograms]
    goal = goal_for(program, scene)
    unperturb(scene)
    scene.reset()
    if goal is not None and check_goal(scene, goal):
        row.update(status="goal holds before the run", reason=check_goal(scene, goal).reason)
        return row
    report = run_program(program, scene, goal=goal, record=False)
    unperturb(scene)
    scene.reset()
    if report.task_success:
        row.update(status="ok", reason="")
    else:
        row.update(status="fails in the physics",
                   reason=report.failed or (report.goal.reason if report.goal else "no goal"))
    return row


def summarize(rows: list[dict]) -> None:
    """Print the table per kind, scenario and scene, and the failures."""
    print()
    print(f"{'kind':9s} {'scenario':9s} {'scene':12s} {'ok/n':>8s} {'rate':>6s} {'vacuous':>7s} {'strict':>6s} "
          f"{'t med':>6s} {'t max':>6s}   stages median (s): neem abstr ground physics")
    groups = defaultdict(list)
    for r in rows:
        groups[(r["kind"], r["scenario"], r["scene"])].append(r)
        groups[(r["kind"], "all", r["scene"])].append(r)
        if r.get("several") is not None:    # the recording has several tasks (put back, picked again)?
            groups[(r["kind"], "several" if r["several"] else "one-task", r["scene"])].append(r)
    for key in sorted(groups):
        rs = groups[key]
        counted = [r for r in rs if r["status"] != "goal holds before the run"]
        ok = sum(r["status"] == "ok" for r in counted)
        times = [r["timings"]["total"] for r in rs if r["status"] == "ok"]
        med = statistics.median(times) if times else float("nan")
        mx = max(times) if times else float("nan")
        stages = [statistics.median([r["timings"].get(s, 0.0) for r in rs if r["status"] == "ok"] or [float("nan")])
                  for s in ("neem", "abstraction", "grounding", "physics")]
        rate = ok / len(counted) if counted else float("nan")
        strict = ok / len(rs) if rs else float("nan")      # a vacuous row counted as a failure
        print(f"{key[0]:9s} {key[1]:9s} {key[2]:12s} {ok:>3d}/{len(counted):<4d} {rate:6.0%} {len(rs) - len(counted):>7d} "
              f"{strict:6.0%} "
              f"{med:6.1f} {mx:6.1f}   " + " ".join(f"{s:5.2f}" for s in stages))
    print("\nfailures:")
    for r in rows:
        if r["status"] not in ("ok",):
            print(f"  {r['kind']} {r['demo']} {r['scene']}{' (several tasks)' if r.get('several') else ''}: "
                  f"{r['status']}: {r['reason']}")


def _scenario(path: Path) -> str:
    return path.stem.split("_")[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=60)
    parser.add_argument("--first", type=int, default=1000)
    parser.add_argument("--scenes", nargs="+", default=["lab", "supermarket"])
    parser.add_argument("--bundled", action="store_true", help="also the clean demos of examples/demos/")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--limit", type=float, default=0, metavar="S",
                        help="give up a synthesis after S seconds (row 'over the time limit'; default 0: none)")
    parser.add_argument("--out", default=str(ROOT / "out/bench_synth"))
    parser.add_argument("--report", action="store_true",
                        help="only print the table of the rows OUT/rows.jsonl holds (e.g. of an interrupted run)")
    args = parser.parse_args()
    out = Path(args.out)
    if args.report:
        rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines() if line.strip()]
        summarize(rows)
        print(f"\n{len(rows)} syntheses (from {out / 'rows.jsonl'})")
        return
    (out / "traces").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = []
    recorded = []
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.workers) as pool:
        for seed, path, why in pool.imap(_record, [(s, str(out / "traces")) for s in
                                                    range(args.first, args.first + args.seeds)]):
            if path is None:
                print(f"seed {seed}: the recording failed in the physics: {why}", flush=True)
                continue
            recorded.append(seed)
            for scene in args.scenes:
                jobs.append((path, scene, "realistic", profile_for(seed).scenario, args.limit, profile_for(seed).repeat))
    t_rec = time.perf_counter() - t0
    print(f"recorded {len(recorded)} of {args.seeds} realistic seeds in {t_rec:.0f} s", flush=True)
    if args.bundled:
        for path in sorted((ROOT / "examples/demos").glob("*.json")):
            for scene in args.scenes:
                jobs.append((str(path), scene, "bundled", _scenario(path), args.limit, False))
    rows = []
    with ctx.Pool(args.workers, initializer=_init, initargs=(args.scenes,)) as pool, \
            open(out / "rows.jsonl", "a", encoding="utf-8") as log:
        for row in pool.imap_unordered(_synth, jobs):
            rows.append(row)
            log.write(json.dumps(row) + "\n")
            log.flush()
            st = row.get("timings", {})
            print(f"{row['kind']:9s} {row['demo']:44s} {row['scene']:12s} {row['status']:26s} "
                  f"{st.get('total', 0):6.1f} s  {row['reason'][:120]}", flush=True)
    summarize(rows)
    print(f"\n{len(rows)} syntheses in {time.perf_counter() - t0:.0f} s ({args.workers} workers; "
          f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
