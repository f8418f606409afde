"""Knowledge-base benchmarks: load time, holds/3 and instance_of/2 rates, Python round trip.

Run: .venv/bin/python bench/knowledge_base.py [--soma-dir ../shared/ontologies/soma]
Prints one line per figure with its target.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
from pathlib import Path

from nrp.kb.bridge import PROLOG_DIR, KnowledgeBase, quote_atom

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SOMA = ROOT.parent / "shared" / "ontologies" / "soma"

PROLOG_BENCH = r"""
:- use_module(library(semweb/rdf11)).
bench_load(Best) :-
    findall(T, (between(1, 5, _), statistics(walltime, _),
                nrp_load_ontologies, statistics(walltime, [_, T])), Ts),
    min_list(Ts, Best).
bench_holds(N, Rate) :-
    findall(S-P, (limit(200, rdf(S, P, _))), Pairs0), length(Pairs0, K),
    numlist(1, N, Is),
    statistics(cputime, T0),
    forall(member(I, Is), (J is I mod K, nth0(J, Pairs0, S-P), once(holds(S, P, _)))),
    statistics(cputime, T1),
    statistics(cputime, T2),
    forall(member(I, Is), (J is I mod K, nth0(J, Pairs0, _))),
    statistics(cputime, T3),
    Rate is N / max(1.0e-9, (T1 - T0) - (T3 - T2)).
bench_instance_of(N, Rate) :-
    rdf_transaction(forall(between(1, 200, I),
        ( atom_concat('http://w3id.org/nrp/shop#P_', I, P),
          rdf_assert(P, rdf:type, 'http://w3id.org/nrp/shop#HealingSalve', bench) ))),
    Classes = ['http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#PhysicalObject',
               'http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#Entity',
               'http://w3id.org/nrp/shop#Product',
               'http://www.ease-crc.org/ont/SOMA.owl#Gripper'],
    statistics(cputime, T0),
    forall(between(1, N, I),
           ( J is I mod 200 + 1, atom_concat('http://w3id.org/nrp/shop#P_', J, P),
             C is I mod 4, nth0(C, Classes, Class),
             ( instance_of(P, Class) -> true ; true ) )),
    statistics(cputime, T1),
    Rate is N / (T1 - T0),
    rdf_unload_graph(bench).
"""


def prolog_figures(soma_dir: Path | None) -> dict[str, float]:
    bench = Path("/tmp/nrp_bench_kb.pl")
    bench.write_text(PROLOG_BENCH)
    load = "nrp_load_ontologies" if soma_dir is None else f"nrp_load_ontologies([soma_dir('{soma_dir}')])"
    goal = (f"consult('{bench}'), bench_load(L), format('load_ms ~4f~n', [L]), {load}, "
            "bench_holds(1000000, H), format('holds ~0f~n', [H]), "
            "bench_instance_of(300000, R), format('instance_of ~0f~n', [R]), halt")
    out = subprocess.run(["swipl", "-q", "-g", goal, str(PROLOG_DIR / "nrp.pl")],
                         capture_output=True, text=True, check=True).stdout
    return {k: float(v) for k, v in (line.split() for line in out.splitlines())}


GOAL = "holds(shop:'HealingSalve', rdfs:subClassOf, C)"


def round_trip_us(n: int = 3000) -> tuple[float, float, float]:
    """Median and p95 of one Python query (``kb.query``), and the wall time the same query
    takes inside Prolog (``bridge:answer_json/4`` in a loop): what the boundary itself costs is
    the difference."""
    with KnowledgeBase() as kb:
        for _ in range(200):
            kb.query("X = 1")
        samples = []
        for _ in range(n):
            t = time.perf_counter()
            kb.query(GOAL)
            samples.append((time.perf_counter() - t) * 1e6)
        inside = kb.query_one(
            f"get_time(T0), forall(between(1, {n}, _), bridge:answer_json({quote_atom(GOAL)}, 10000, 10.0, _)), "
            f"get_time(T1), U is (T1 - T0) / {n} * 1.0e6")["U"]
    return statistics.median(samples), statistics.quantiles(samples, n=20)[18], inside


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--soma-dir", type=Path, default=DEFAULT_SOMA if DEFAULT_SOMA.exists() else None)
    args = parser.parse_args()
    ours = prolog_figures(None)
    print(f"load bundled ontologies     {ours['load_ms']:8.1f} ms      (target < 500 ms)")
    print(f"holds/3 lookups in Prolog   {ours['holds']:10,.0f} /s  (target >= 500,000/s)")
    med, p95, inside = round_trip_us()
    print(f"Python round trip per query {med:8.0f} us      median, p95 {p95:.0f} us (target < 100 us); "
          f"the same query inside Prolog {inside:.0f} us: the boundary adds {med - inside:.0f} us "
          f"({med / inside:.2f}x)")
    if args.soma_dir:
        real = prolog_figures(args.soma_dir.resolve())
        print(f"instance_of/2 over real SOMA+DUL {real['instance_of']:10,.0f} /s (target >= 100,000/s)")
        print(f"holds/3 over real SOMA+DUL  {real['holds']:10,.0f} /s")
    else:
        print("instance_of/2 over real SOMA+DUL: skipped (no --soma-dir)")


if __name__ == "__main__":
    main()
