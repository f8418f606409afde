"""A fresh service worker's first synthesis against its second, without and with the warm-up
(``WorkerPool(warmup=nrp.api.tasks.warm_up)``, what ``nrp serve`` uses).

Run: .venv/bin/python bench/worker_warmup.py      (about 1 min)

For each setting one worker process starts (its start is not timed), then synthesizes two
bundled demonstrations for the lab one after the other; printed: both times and their ratio
(the goal: the first within 1.5x of the second).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from nrp.api import tasks
from nrp.api.workers import WorkerPool

ROOT = Path(__file__).resolve().parents[1]
DEMOS = [ROOT / "examples" / "demos" / f"hang_healingsalve_0{i}.json" for i in (0, 1)]


def first_and_second(warmup) -> tuple[float, float]:
    traces = [json.loads(p.read_text()) for p in DEMOS]
    with WorkerPool(1, warmup=warmup) as pool:
        pool.wait_ready(300)                 # the start (and warm-up) is not timed
        times = []
        for trace in traces:
            t = time.perf_counter()
            pool.submit(tasks.synthesize_trace, trace=trace, scene="lab").future.result()
            times.append(time.perf_counter() - t)
    return times[0], times[1]


def main() -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    print(f"{'worker':<12}{'first s':>9}{'second s':>10}{'ratio':>8}")
    for name, warmup in (("cold", None), ("warmed up", tasks.warm_up)):
        first, second = first_and_second(warmup)
        print(f"{name:<12}{first:9.2f}{second:10.2f}{first / second:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
