"""NEEM benchmarks: read + validate + build a 10 s / 30 Hz / 5-frame demo, 60 demos, TF lookups.

Run: .venv/bin/python bench/neem.py
Synthetic demos are made from tests/data/traces/valid_hang.json by resampling its tracks
to 30 Hz over 10 s (5 frames), so the figures do not depend on the recorder.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from nrp.formats.trace_reader import read_trace
from nrp.kb.bridge import KnowledgeBase, quote_atom
from nrp.synth import neem
from nrp.synth.tf import TFStore

ROOT = Path(__file__).resolve().parents[1]


def synthetic_demo(i: int, seconds: float = 10.0, rate: float = 30.0) -> dict:
    data = json.loads((ROOT / "tests/data/traces/valid_hang.json").read_text())
    data["id"] = f"bench_{i:03d}"
    scale = seconds / 3.0
    t = np.round(np.arange(0, seconds + 1e-9, 1 / rate), 6)
    for frame, track in data["tf"].items():
        pose = np.array(track["pose"], dtype=float)
        src = np.array(track["t"], dtype=float) * scale
        interp = np.stack([np.interp(t, src, pose[:, k]) for k in range(7)], axis=1)
        interp[:, 3:] /= np.linalg.norm(interp[:, 3:], axis=1, keepdims=True)
        data["tf"][frame] = {"t": t.tolist(), "pose": np.round(interp, 5).tolist()}
    data["tf"]["head"] = data["tf"]["right_hand"]  # a fifth frame, as a VR headset would give
    data.pop("wrench", None)
    for item in data["states"] + data.get("actions", []):
        item["start"] = round(item["start"] * scale, 6)
        if item.get("end") is not None:
            item["end"] = round(item["end"] * scale, 6)
    return data


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    with tempfile.TemporaryDirectory() as tmp, KnowledgeBase() as kb:
        paths = []
        for i in range(60):
            p = Path(tmp) / f"bench_{i:03d}.json"
            p.write_text(json.dumps(synthetic_demo(i)))
            paths.append(p)
        trace = read_trace(paths[0])
        frames, samples = len(trace.tf), len(next(iter(trace.tf.values())).t)
        known = neem.known_class_checker(kb)
        one = []
        for _ in range(10):
            t0 = time.perf_counter()
            neem.ingest(kb, read_trace(paths[0], known_class=known))
            one.append(time.perf_counter() - t0)
        print(f"one demo ({frames} frames x {samples} samples): read+validate+build "
              f"{statistics.median(one) * 1e3:6.1f} ms median (target < 100 ms)")
        t0 = time.perf_counter()
        graphs, errors = neem.ingest_batch(kb, paths)
        assert len(graphs) == 60 and not errors
        print(f"60 demos: {time.perf_counter() - t0:6.2f} s (target < 10 s)")

        thing = neem.individual(trace.id, trace.objects[0].id)
        n = 20000
        r = kb.query_one(f"numlist(1, {n}, Is), statistics(cputime, T0), "
                         f"forall(member(I, Is), (T is I mod 300 / 30.0, tf_pose({quote_atom(thing)}, T, _))), "
                         "statistics(cputime, T1), Rate is %d / (T1 - T0)" % n)
        print(f"TF lookups from Prolog: {r['Rate']:10,.0f} /s")
        store = TFStore()
        big_t = np.linspace(0, 100, 100_000)
        big_pose = np.tile([0.0, 0, 0, 0, 0, 0, 1], (len(big_t), 1))
        big_pose[:, 0] = big_t
        store.set_track("big", big_t, big_pose)
        queries = np.random.default_rng(0).uniform(0, 100, 1_000_000)
        t0 = time.perf_counter()
        store.poses("big", queries)
        dt = time.perf_counter() - t0
        print(f"TF lookups from Python (batched, 10^5-sample track): {len(queries) / dt:12,.0f} /s")


if __name__ == "__main__":
    main()
