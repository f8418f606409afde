"""Traces to NEEMs in the real knowledge base: situations, transitions, anonymous actions, TF, export."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import rdflib
import rdflib.compare
from conftest import DATA, ROOT

from nrp.formats.namespaces import neem_namespace
from nrp.formats.timeline import Tolerances, timeline
from nrp.formats.trace import TraceError
from nrp.formats.trace_reader import load_trace, read_trace
from nrp.kb.bridge import PrologError, quote_atom
from nrp.synth import neem
from nrp.synth.tf import TFStore

HANG = DATA / "traces" / "valid_hang.json"
GOLDEN = {HANG: DATA / "neem" / "valid_hang.nt",
          ROOT / "examples/demos/hang_healingsalve_00.json": DATA / "neem" / "hang_healingsalve_00.nt",
          ROOT / "examples/demos/special/hang_interrupted_hangingdummy_00.json":
              DATA / "neem" / "hang_interrupted_hangingdummy_00.nt"}
NS = "http://w3id.org/nrp/neem/hang_demo_001#"


def local(iri: str) -> str:
    return iri.split("#", 1)[1]


def situations(kb, kind: str, action: str) -> list[str]:
    return sorted(local(a["S"]) for a in kb.query(f"has_{kind}_situation('{NS}{action}', S)"))


@pytest.fixture
def hang(clean_kb):
    graph = neem.ingest(clean_kb, HANG, Tolerances())   # the states exactly as recorded
    assert graph == "neem/hang_demo_001"
    return clean_kb


def test_semantic_map(hang):
    kb = hang
    assert kb.ask(f"instance_of('{NS}HangingDummy_0', shop:'HangingProduct')")
    assert kb.query_one(f"holds('{NS}Avatar_0', dul:hasPart, P)") == {"P": NS + "Avatar_0_RightHand"}
    assert kb.query_one(f"holds('{NS}Avatar_0_RightHand', soma:hasNameString, N)")["N"] == "right_hand"
    holes = kb.query(f"holds('{NS}HangingDummy_0', nrp:hasFeature, F), instance_of(F, nrp:'Hole')")
    assert len(holes) == 1
    assert kb.ask(f"instance_of('{NS}Task', nrp:'HangingTask')")


def test_states_situations_and_bindings(hang):
    kb = hang
    states = kb.query("instance_of(S, soma:'State')")
    assert len(states) == 6
    assert kb.ask(f"holds('{NS}st1', dul:isClassifiedBy, T), instance_of(T, soma:'SupportState')")
    assert kb.query_one(f"has_time_interval('{NS}st1', B, E)") == {"B": 0.0, "E": 0.9}
    assert kb.query_one(f"has_time_interval('{NS}st5', B, E)") == {"B": 2.7, "E": 3.0}  # end null: to the end
    supported = {(local(a["O"]), local(a["S"]), local(a["Sit"])) for a in kb.query("object_supported(O, S, Sit)")}
    assert supported == {("HangingDummy_0", "ShoppingBasket_0", "st1_situation"),
                         ("HangingDummy_0", "ShelfMountingBar_0", "st4_situation"),
                         ("HangingDummy_0", "ShelfMountingBar_0", "st5_situation")}
    # interrupted and resumed: two states over the same pair
    assert sum(1 for s in supported if s[1] == "ShelfMountingBar_0") == 2
    assert [local(a["G"]) for a in kb.query("object_grasped(O, G, _)")] == ["Avatar_0_RightHand"]
    touching = {(local(a["A"]), local(a["B"])) for a in kb.query("objects_touch(A, B, _)")}
    assert touching == {("Avatar_0_RightHand", "HangingDummy_0"), ("HangingDummy_0", "Avatar_0_RightHand")}
    assert [local(a["C"]) for a in kb.query(f"object_contained('{NS}HangingDummy_0', C, _)")] == ["ShoppingBasket_0"]


def test_actions_anonymous_and_transitions(hang):
    kb = hang
    episode = kb.query_one("neem_episode(hang_demo_001, E)")["E"]
    actions = [local(a) for a in kb.query_one(f"neem_actions('{episode}', A)")["A"]]
    assert actions == ["Action_0", "a1", "a2", "a3"]  # one anonymous action fills 0.0-0.8
    assert kb.ask(f"holds('{NS}Action_0', nrp:isAnonymous, true)")
    assert kb.ask(f"instance_of('{NS}a1', soma:'PickingUp')")
    assert len(kb.query("instance_of(T, soma:'SituationTransition')")) == 4
    assert situations(kb, "initial", "a1") == ["st0_situation", "st1_situation", "st2_situation"]
    assert situations(kb, "terminal", "a1") == ["st2_situation", "st3_situation"]
    assert situations(kb, "runtime", "a1") == ["st0_situation", "st2_situation"]
    assert situations(kb, "terminal", "a3") == ["st5_situation"]
    assert situations(kb, "initial", "a3") == ["st2_situation", "st3_situation", "st4_situation"]


def test_anonymous_actions_for_every_state_change():
    data = json.loads(HANG.read_text())
    data["actions"] = []
    trace = load_trace(data)
    segments = timeline(trace)
    # breakpoints 0, 0.8, 0.9, 1.2, 2.5, 2.6, 2.7, 2.9, 3.0 -> 8 stretches
    assert [(s.start, s.end) for s in segments] == [(0.0, 0.8), (0.8, 0.9), (0.9, 1.2), (1.2, 2.5),
                                                    (2.5, 2.6), (2.6, 2.7), (2.7, 2.9), (2.9, 3.0)]
    assert all(s.trace_id is None for s in segments)
    # exactly one action ongoing at every moment
    for t in np.linspace(0.0, 3.0, 301)[1:-1]:
        assert sum(s.start < t < s.end for s in segments) <= 1
        assert sum(s.start <= t <= s.end for s in segments) >= 1


def test_rejected_trace_changes_nothing(clean_kb):
    kb = clean_kb
    before = kb.graphs()
    data = json.loads(HANG.read_text())
    data["objects"][0]["type"] = "shop:NoSuchThing"
    with pytest.raises(TraceError, match=r"objects\[0\]\.type"):
        neem.ingest(kb, load_trace(data, known_class=neem.known_class_checker(kb)))
    assert kb.graphs() == before


def stored(kb, graph: str) -> dict:
    """Everything of ``graph`` in the KB: its rdf_db triples, the graph list and every TF track."""
    return {"triples": kb.query_one(f"findall(S-P-O, rdf_db:rdf(S, P, O, {quote_atom(graph)}), T0), msort(T0, T)")["T"],
            "graphs": kb.graphs(),
            "tracks": kb.query_one("findall(X-G-Ts-Ps, tf_track(X, G, Ts, Ps), K0), msort(K0, K)")["K"]}


def test_ingestion_is_all_or_nothing(clean_kb):
    """A document the KB refuses leaves the old NEEM of that id, its triples and tracks, as they were."""
    kb = clean_kb
    trace = read_trace(HANG)
    graph = neem.ingest(kb, trace)
    before = stored(kb, graph)
    good = json.loads(neem.neem_document(trace))
    bad_track = copy.deepcopy(good)
    bad_track["tracks"][-1]["pose"].pop()  # 7 N - 1 numbers: refused after the triples were read
    bad_triple = copy.deepcopy(good)
    bad_triple["triples"][-1][2] = len(good["iris"])  # no such IRI
    for document, error in ((bad_track, "tf_track"), (bad_triple, "neem_document")):
        with pytest.raises(PrologError, match=error):
            kb.query(f"neem_load_json({quote_atom(json.dumps(document))}, {quote_atom(graph)})")
        assert stored(kb, graph) == before
    with pytest.raises(PrologError, match="JSON|json"):
        kb.query(f"neem_load_json({quote_atom(json.dumps(good)[:-1])}, {quote_atom(graph)})")
    assert stored(kb, graph) == before


def test_the_kb_holds_exactly_the_built_triples(hang):
    """What neem_load_json stored is the builder's triples, literal forms and datatypes included."""
    kb = hang
    trace = read_trace(HANG)
    goal = ("rdf_db:rdf(S, P, O0, 'neem/hang_demo_001'), "
            "( O0 = literal(type(T, L)) -> O = lit(L, T) ; O0 = literal(L) -> O = lit(L) ; O = O0 )")
    found = set()
    for a in kb.query(goal):
        o = a["O"]
        if isinstance(o, dict):
            o = neem.Literal(*o["args"])
        found.add((a["S"], a["P"], o))
    assert found == set(neem.neem_triples(trace))


def test_batch_keeps_the_good_and_reports_the_bad(clean_kb, tmp_path):
    kb = clean_kb
    good = json.loads(HANG.read_text())
    paths = []
    for i in range(3):
        d = copy.deepcopy(good)
        d["id"] = f"good_{i}"
        paths.append(tmp_path / f"good_{i}.json")
        paths[-1].write_text(json.dumps(d))
    bad = copy.deepcopy(good)
    bad["id"] = "bad_0"
    bad["states"][1]["supporter"] = "Basket_9"
    (tmp_path / "bad_0.json").write_text(json.dumps(bad))
    (tmp_path / "bad_1.json").write_text("{not json")
    paths[1:1] = [tmp_path / "bad_0.json", tmp_path / "bad_1.json"]
    graphs, errors = neem.ingest_batch(kb, paths)
    assert graphs == ["neem/good_0", "neem/good_1", "neem/good_2"]
    assert [str(e) for e in errors][0].endswith("states[1].supporter: unknown id 'Basket_9'")
    assert len(errors) == 2 and "bad_1.json" in str(errors[1])
    assert sorted(g for g in kb.graphs() if g.startswith("neem/")) == graphs
    assert len(kb.query("neem_episode(Id, _)")) == 3


def test_tf_from_prolog_and_python_agree(hang):
    kb = hang
    trace = read_trace(HANG)
    store = TFStore.from_trace(trace)
    frame = trace.frame_of("HangingDummy_0")
    for t in (0.0, 0.25, 1.7, 3.0):
        prolog = kb.query_one(f"tf_pose('{NS}HangingDummy_0', {t}, P)")["P"]
        assert np.allclose(prolog, store.pose(frame, t), atol=1e-9)
    assert kb.query(f"tf_pose('{NS}HangingDummy_0', 3.5, P)") == []  # outside: undefined
    with pytest.raises(ValueError, match="no pose at t=3.5"):
        store.pose(frame, 3.5)


def test_slerp_interpolates_orientation():
    half = np.sqrt(0.5)
    store = TFStore({"f": (np.array([0.0, 1.0]),
                           np.array([[0, 0, 0, 0, 0, 0, 1], [2, 0, 0, 0, 0, half, half]], dtype=float))})
    pose = store.pose("f", 0.5)
    assert np.allclose(pose[:3], [1, 0, 0])
    angle = 2 * np.arctan2(pose[5], pose[6])
    assert np.isclose(angle, np.pi / 4)  # halfway between 0 and 90 degrees about z
    batch = store.poses("f", np.linspace(0, 1, 100_000))
    assert batch.shape == (100_000, 7) and np.allclose(np.linalg.norm(batch[:, 3:], axis=1), 1)


def test_export_import_round_trip(hang, tmp_path):
    kb = hang
    trace = read_trace(HANG)
    out = neem.export(trace, tmp_path / "neem.ttl")
    kb.load(out, graph="import/hang")
    same = ("findall(S-P-O, rdf(S, P, O, 'neem/hang_demo_001'), A0), sort(A0, A), "
            "findall(S-P-O, rdf(S, P, O, 'import/hang'), B0), sort(B0, B), length(A, N), A == B")
    assert kb.query_one(same)["N"] == kb.graphs()["neem/hang_demo_001"]
    jsonld = neem.export(trace, tmp_path / "neem.jsonld")
    a = rdflib.Graph().parse(out, format="turtle")
    b = rdflib.Graph().parse(jsonld, format="json-ld")
    assert rdflib.compare.isomorphic(a, b)


def test_unload_removes_triples_and_tracks(hang):
    kb = hang
    assert kb.ask("tf_track(_, N), N > 0")
    neem.unload(kb, "hang_demo_001")
    assert "neem/hang_demo_001" not in kb.graphs()
    assert not kb.ask("tf_track(_, _)")


def test_recorded_hang_demo_becomes_the_expected_neem(clean_kb):
    from nrp.sim.demo.record import record

    kb = clean_kb
    data = record("hang", 3)
    trace = load_trace(data, source="recorder", known_class=neem.known_class_checker(kb))
    neem.ingest(kb, trace)
    ns = neem_namespace(trace.id)
    episode = kb.query_one(f"neem_episode('{trace.id}', E)")["E"]
    actions = kb.query_one(f"neem_actions('{episode}', A)")["A"]
    product = next(o.id for o in trace.objects if o.type_iri.endswith(("HealingSalve", "HangingDummy", "BatteryPack")))

    def relations(situation_kind: str, action: str) -> set[str]:
        found = set()
        for a in kb.query(f"has_{situation_kind}_situation('{action}', S), object_supported('{ns}{product}', X, S)"):
            found.add("supported by " + local(a["X"]).rsplit("_", 1)[0])
        if kb.ask(f"has_{situation_kind}_situation('{action}', S), object_grasped('{ns}{product}', _, S)"):
            found.add("grasped")
        return found

    assert relations("initial", actions[0]) == {"supported by ShoppingBasket"}
    assert "grasped" in set().union(*(relations("initial", a) for a in actions))
    assert relations("terminal", actions[-1]) == {"supported by ShelfMountingBar"}
    # support by the basket ends before support by the bar begins, with a grasp in between
    order = [sorted(relations("initial", a)) for a in actions]
    first_grasp = next(i for i, r in enumerate(order) if "grasped" in r)
    assert all("supported by ShelfMountingBar" not in r for r in order[:first_grasp + 1])


def ntriples(graph: rdflib.Graph) -> list[str]:
    return sorted(set(graph.serialize(format="nt", encoding="utf-8").decode().splitlines()) - {""})


@pytest.mark.parametrize("path", list(GOLDEN), ids=lambda p: p.stem)
def test_triples_match_the_recorded_neem(path):
    """The N-Triples recorded from the Turtle builder before it was replaced."""
    golden = GOLDEN[path].read_text().splitlines()
    assert ntriples(neem.rdf_graph(read_trace(path))) == golden
