"""Load test of the HTTP service: concurrent clients mixing synthesis and query requests.

Run: .venv/bin/python bench/load.py [--url URL] [--clients 50] [--duration 60] [--workers 2]

Without ``--url`` it starts ``nrp serve`` (``--workers`` worker processes) on a free
loopback port with a fresh data folder. Setup (not timed) submits the 30 demonstrations of
examples/demos and, unless ``--cold``, synthesizes each of them for both scenes once (so
the timed part measures a warm service; with ``--cold`` the first requests of each pair
synthesize while 50 clients wait). Then ``--clients`` asyncio clients (httpx) send requests back to back for
``--duration`` seconds, each request drawn at random:

- ``query`` (``--query-share``, default 0.6): one of a few read-only goals on the KB;
- ``synthesize``: ``POST /v1/programs`` for a random demo and scene (lab or supermarket).
  The first request for a (trace, scene) pair synthesizes (``miss``), requests arriving
  while it runs wait for it (``joined``), later ones get the stored programs (``hit``: only
  this result is cached, as a database lookup). A share ``--fresh`` (default 0.01) of the synthesis
  requests sends the trace inline with a new description, i.e. a new trace: validated and
  synthesized from scratch every time.

Meanwhile one more client asks ``GET /v1/health`` every 0.2 s: its latency shows whether the
CPU-heavy synthesis starves the server. Printed: requests, errors (transport errors, 5xx and
any status other than 200/201 -- a 422 "no program" is counted apart), throughput and
p50/p95/max latency per kind and per cache outcome. Load generator and server share the
machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import httpx

from nrp.api.server import ServerProcess

GOALS = [
    "subclass_of(shop:'HealingSalve', C)",
    "instance_of(X, nrp:'Hook')",
    "kb_call([instance_of(B, nrp:'Hook'), holds(B, nrp:hasFrameName, F)])",
    "aggregate_all(count, holds(_, _, _), N)",
    "subclass_of(C, soma:'PhysicalTask')",
    "kb_loaded(G, N)",
]
SCENES = ["lab", "supermarket"]


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


async def main_async(args: argparse.Namespace, url: str) -> int:
    demos = sorted((ROOT / "examples" / "demos").glob("*.json"))
    docs = {p.stem: json.loads(p.read_text()) for p in demos}
    limits = httpx.Limits(max_connections=args.clients + 10, max_keepalive_connections=args.clients + 10)
    async with httpx.AsyncClient(base_url=url, timeout=600, limits=limits) as client, \
            httpx.AsyncClient(base_url=url, timeout=60) as prober:     # its own connection: no client-side wait
        ids = {}
        for stem, doc in docs.items():
            r = await client.post("/v1/traces", json=doc)
            r.raise_for_status()
            ids[stem] = r.json()["id"]
        if not args.cold:
            t0 = time.perf_counter()
            probe: list[float] = []
            warming = asyncio.gather(*(client.post("/v1/programs", json={"trace": tid, "scene": scene})
                                       for tid in ids.values() for scene in SCENES))
            while not warming.done():          # health while only synthesis works (in the workers)
                t1 = time.perf_counter()
                (await prober.get("/v1/health")).raise_for_status()
                probe.append(time.perf_counter() - t1)
                await asyncio.sleep(0.2)
            warm = await warming
            print(f"warm-up: {len(warm)} (trace, scene) pairs synthesized in {time.perf_counter() - t0:.1f} s "
                  f"({sum(r.status_code == 201 for r in warm)} programs); meanwhile health p50 "
                  f"{statistics.median(probe) * 1000:.1f} ms, p95 {pct(probe, 0.95) * 1000:.1f} ms, "
                  f"max {max(probe) * 1000:.1f} ms ({len(probe)} probes)", flush=True)
        print(f"setup: {len(ids)} traces submitted; {args.clients} clients for {args.duration:.0f} s "
              f"(query share {args.query_share}, fresh synthesis share {args.fresh})", flush=True)

        latencies: dict[str, list[float]] = defaultdict(list)
        counts: dict[str, int] = defaultdict(int)
        errors: list[str] = []
        stop_at = time.monotonic() + args.duration
        rng = random.Random(args.seed)
        fresh_counter = [0]

        async def one_request() -> None:
            t0 = time.perf_counter()
            if rng.random() < args.query_share:
                kind = "query"
                r = await client.post("/v1/query", json={"goal": rng.choice(GOALS), "max_answers": 50})
                ok = r.status_code == 200
                label = kind
            else:
                kind = "synthesize"
                stem = rng.choice(list(ids))
                scene = rng.choice(SCENES)
                if rng.random() < args.fresh:
                    fresh_counter[0] += 1
                    doc = dict(docs[stem], description=f"load test variant {fresh_counter[0]} {time.time()}")
                    r = await client.post("/v1/programs", json={"trace": doc, "scene": scene})
                else:
                    r = await client.post("/v1/programs", json={"trace": ids[stem], "scene": scene})
                ok = r.status_code in (200, 201)
                if ok:
                    label = f"synthesize/{r.json()['cache']}"
                elif r.status_code == 422 and r.json().get("error", {}).get("type") == "no_program":
                    ok, label = True, "synthesize/no_program"
                else:
                    label = kind
            dt = time.perf_counter() - t0
            if not ok:
                errors.append(f"{kind}: {r.status_code} {r.text[:200]}")
            latencies[kind].append(dt)
            if label != kind:
                latencies[label].append(dt)
            counts[kind] += 1

        async def client_loop() -> None:
            while time.monotonic() < stop_at:
                try:
                    await one_request()
                except httpx.HTTPError as exc:
                    errors.append(f"transport: {type(exc).__name__}: {exc}")

        health: list[float] = []

        async def health_loop() -> None:
            while time.monotonic() < stop_at:
                t0 = time.perf_counter()
                try:
                    r = await prober.get("/v1/health")
                    if r.status_code != 200:
                        errors.append(f"health: {r.status_code}")
                except httpx.HTTPError as exc:
                    errors.append(f"health transport: {exc}")
                health.append(time.perf_counter() - t0)
                await asyncio.sleep(0.2)

        t_start = time.perf_counter()
        await asyncio.gather(health_loop(), *(client_loop() for _ in range(args.clients)))
        wall = time.perf_counter() - t_start

    total = sum(counts.values())
    print(f"\n{total} requests in {wall:.1f} s (the last ones finish after the {args.duration:.0f} s mark): "
          f"{total / wall:.1f} requests/s; errors: {len(errors)}")
    print(f"{'kind':<26} {'n':>6} {'per s':>7} {'p50 ms':>9} {'p95 ms':>9} {'max ms':>9}")
    for kind in sorted(latencies):
        values = latencies[kind]
        print(f"{kind:<26} {len(values):>6} {len(values) / wall:>7.1f} {statistics.median(values) * 1000:>9.1f} "
              f"{pct(values, 0.95) * 1000:>9.1f} {max(values) * 1000:>9.1f}")
    print(f"{'health (0.2 s probe)':<26} {len(health):>6} {len(health) / wall:>7.1f} "
          f"{statistics.median(health) * 1000:>9.1f} {pct(health, 0.95) * 1000:>9.1f} {max(health) * 1000:>9.1f}")
    for line in errors[:10]:
        print("error:", line)
    return 0 if not errors else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--url", help="a running server (default: start one)")
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the started server")
    parser.add_argument("--query-share", type=float, default=0.6)
    parser.add_argument("--fresh", type=float, default=0.01, help="share of synthesis requests with a new trace")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cold", action="store_true",
                        help="skip the warm-up that synthesizes every (demo, scene) pair before the clock starts")
    args = parser.parse_args()
    if args.url:
        return asyncio.run(main_async(args, args.url))
    with tempfile.TemporaryDirectory(prefix="nrp-load-") as tmp:
        with ServerProcess(tmp, workers=args.workers, warm_up=True) as server:
            server_pool = httpx.get(server.url + "/v1/health").json()["workers"]
            print(f"server {server.url} with {server_pool['size']} workers")
            deadline = time.monotonic() + 120                # let the workers open their KBs first
            while httpx.get(server.url + "/v1/health").json()["workers"]["ready"] < args.workers \
                    and time.monotonic() < deadline:
                time.sleep(0.5)
            return asyncio.run(main_async(args, server.url))


if __name__ == "__main__":
    sys.exit(main())
