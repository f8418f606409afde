"""Task-abstraction benchmark and the seed's "# Cands." column over examples/demos/.

Run: .venv/bin/python bench/abstraction.py
Prints, per demo, the number of candidate task sequences and the time to find all of
them; then the per-product-variant table (Tables 4.1/4.2 analog: # demos, # candidates);
then the time for all candidates of one demo and of 60 demos (the 30 demos, twice, under
other trace ids) with all 60 NEEMs in the knowledge base.
"""

from __future__ import annotations

import argparse
import glob
import json
import statistics
import time
from collections import defaultdict
from pathlib import Path

from nrp.formats.trace_reader import load_trace
from nrp.kb.bridge import KnowledgeBase
from nrp.synth import neem
from nrp.synth.abstraction import abstract

ROOT = Path(__file__).resolve().parents[1]

CAP = 10_000  # candidates counted per demo at most


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    paths = sorted(glob.glob(str(ROOT / "examples/demos/*.json")))
    with KnowledgeBase() as kb:
        known = neem.known_class_checker(kb)
        traces = [load_trace(json.loads(Path(p).read_text()), source=p, known_class=known) for p in paths]
        rows, per_variant = [], defaultdict(list)
        for path, trace in zip(paths, traces):
            neem.ingest(kb, trace)
            t0 = time.perf_counter()
            result = abstract(kb, trace.id, max_candidates=CAP)
            dt = time.perf_counter() - t0
            n = len(result.candidates)
            name = Path(path).stem
            rows.append((name, n, dt))
            per_variant[name.split("_")[1]].append(n)
            neem.unload(kb, trace.id)
        print(f"{'demo':32s} {'# cands':>8s} {'time':>8s}")
        for name, n, dt in rows:
            print(f"{name:32s} {n:8d} {dt * 1e3:6.1f} ms")
        print()
        print(f"{'variant':14s} {'# demos':>8s} {'# cands (min / median / max)':>30s} {'consistent':>11s}")
        for variant, counts in sorted(per_variant.items()):
            print(f"{variant:14s} {len(counts):8d} {min(counts):10d} / {statistics.median(counts):6.1f} / {max(counts):5d}"
                  f" {sum(c > 0 for c in counts):7d}/{len(counts)}")
        print()
        one = [dt for _, _, dt in rows]
        print(f"all candidates of one demo (only its NEEM loaded): median {statistics.median(one) * 1e3:.1f} ms, "
              f"max {max(one) * 1e3:.1f} ms (target < 50 ms)")

        copies = []
        for k in range(2):
            for trace in traces:
                data = json.loads(Path(paths[traces.index(trace)]).read_text())
                data["id"] = f"{trace.id}_copy{k}"
                copies.append(load_trace(data, source="copy", known_class=known))
        for trace in copies:
            neem.ingest(kb, trace)
        t0 = time.perf_counter()
        total = sum(len(abstract(kb, trace.id, max_candidates=CAP).candidates) for trace in copies)
        dt = time.perf_counter() - t0
        print(f"all candidates of {len(copies)} demos ({total} candidates, all 60 NEEMs loaded): {dt:.2f} s (target < 5 s)")


if __name__ == "__main__":
    main()
