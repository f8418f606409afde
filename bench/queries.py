"""Isolation of sandboxed queries: a cheap query's latency while slow ones run, and how far
big-integer arithmetic overruns a query's time limit.

Run: .venv/bin/python bench/queries.py [--slow 10] [--samples 40]

Starts ``nrp serve`` on a free loopback port with a fresh data folder and measures, over
HTTP, the latency of a cheap query (``subclass_of/2``) on an idle service and while
``--slow`` clients each run a slow goal: sleeping (``sleep/1``), burning CPU (``repeat,
fail``) and multiplying big integers. Printed per condition: median, p90 and max latency,
and the median's excess over idle (the issue's bound: 100 ms). Then, for goals whose single
arithmetic steps are long, the wall time of the refusal against the 1 s time limit.
Everything shares the 2-core machine with the load generator, so the ratios are what to
compare across runs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from nrp.api.server import ServerProcess  # noqa: E402

CHEAP = {"goal": "subclass_of(shop:'ShelfMountingBar', C)"}
SLOW = {
    "sleep": {"goal": "sleep(6)", "time_limit": 10},
    "cpu": {"goal": "repeat, fail", "time_limit": 6, "inference_limit": 200_000_000},
    "bignum": {"goal": "between(1, inf, _), X is 7^(10^6), fail", "time_limit": 6, "inference_limit": 200_000_000},
}
OVERRUN = [
    "X is 7^(5*10^7)",
    "X is 3^(10^7), Y is X*X*X*X*X*X*X*X",
    "X is 3^(10^7), sum_list([X*X*X*X*X*X*X*X], Y)",
    "X is 3^(10^7), Y is X^20",
    "X is 7^20000, Y is " + "*".join(["X"] * 3000),
    "X is 7^200000, Y is " + "*".join(["X"] * 1000),
]


def latencies(client: httpx.Client, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        response = client.post("/v1/query", json=CHEAP)
        out.append(time.perf_counter() - t0)
        assert response.status_code == 200, response.text
    return sorted(out)


def row(name: str, lat: list[float], idle: float | None) -> str:
    median, p90 = statistics.median(lat), lat[int(0.9 * (len(lat) - 1))]
    excess = "" if idle is None else f"{(median - idle) * 1e3:+9.1f}"
    return f"{name:<22}{median * 1e3:9.1f}{p90 * 1e3:9.1f}{lat[-1] * 1e3:9.1f}{excess:>12}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slow", type=int, default=10, help="slow clients at once (default 10)")
    parser.add_argument("--samples", type=int, default=40, help="cheap queries per condition (default 40)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="nrp-bench-queries-") as tmp, ServerProcess(tmp, workers=1) as server:
        with httpx.Client(base_url=server.url, timeout=60) as client:
            latencies(client, 10)                                   # warm up
            idle = latencies(client, args.samples)
            idle_median = statistics.median(idle)
            print(f"query threads: {client.get('/v1/health').json()['queries']['threads']}; "
                  f"{args.slow} slow clients; {args.samples} cheap queries per condition")
            print(f"{'condition':<22}{'p50 ms':>9}{'p90 ms':>9}{'max ms':>9}{'p50-idle':>12}")
            print(row("idle", idle, None))
            for name, body in SLOW.items():
                def slow() -> None:
                    with httpx.Client(base_url=server.url, timeout=60) as c:
                        c.post("/v1/query", json=body)

                threads = [threading.Thread(target=slow) for _ in range(args.slow)]
                for t in threads:
                    t.start()
                time.sleep(0.5)
                print(row(f"{args.slow} x {name}", latencies(client, args.samples), idle_median))
                for t in threads:
                    t.join()
            print(f"\n{'goal (time limit 1 s)':<48}{'wall s':>8}  refusal")
            for goal in OVERRUN:
                t0 = time.perf_counter()
                response = client.post("/v1/query", json={"goal": goal, "time_limit": 1})
                wall = time.perf_counter() - t0
                kind = response.json().get("error", {}).get("type", "answered")
                shown = goal if len(goal) < 48 else goal[:40] + f"...({len(goal)})"
                print(f"{shown:<48}{wall:8.2f}  {kind}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
