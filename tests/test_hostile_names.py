"""No user string can break or inject into the knowledge base (issue #14).

A bundled demonstration is renamed with each hostile string of ``tests/data/hostile_names.json``
(quotes, backslashes, control characters, Turtle / N-Triples / Prolog / JSON injection attempts,
line separators, emoji ...): every id but the trace id and every frame name becomes
``hostile + old + hostile``, consistently. The trace must be accepted, its NEEM must be the plain
demo's NEEM up to the names (the same triples, nothing injected), the ids and frames must come
back unchanged from queries, TF poses must be the same, and a refused ingest must leave the KB
as it was. A representative subset also goes through abstraction, synthesis in the lab scene
and ``nrp neem export``. Strings the spec does not allow are refused with the place named.
"""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote

import pytest
import rdflib
import rdflib.compare
from conftest import DATA, ROOT

from nrp.formats.namespaces import neem_namespace
from nrp.formats.program_text import from_text, to_text
from nrp.formats.trace import TraceError
from nrp.formats.trace_reader import load_trace
from nrp.kb.bridge import PrologError, quote_atom
from nrp.sim.scene import load_scene
from nrp.synth import neem
from nrp.synth.abstraction import abstract
from nrp.synth.synthesis import synthesize

HANG = ROOT / "examples" / "demos" / "hang_healingsalve_00.json"
RECORDED_ACTIONS = DATA / "traces" / "valid_hang.json"  # has typed, recorded actions
CORPUS = json.loads((DATA / "hostile_names.json").read_text())
ALLOWED = {e["label"]: e["text"] for e in CORPUS["allowed"]}
ALLOWED["long"] = "x" * 2000
ALLOWED["long-unicode"] = "\u03a9" * 300 + "\u6f22\u5b57" * 200 + "\U0001F600" * 100 + "\u00fcml\u00e4ut"
REFUSED = {e["label"]: e["text"] for e in CORPUS["refused"]}
#: the strings that also go through abstraction, synthesis and export (a few seconds each)
SUBSET = ["cr", "nul", "all-c0", "ttl-injection", "prolog-injection", "nt-injection", "parens", "percent-escapes",
          "line-separators", "emoji", "empty"]
#: an IRI as this project writes them: ASCII, no spaces, brackets or quotes, %-escapes well formed
VALID_IRI = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:(?:[A-Za-z0-9\-._~!$&'()*+,;=:@/?#]|%[0-9A-F]{2})+")


# ----------------------------------------------------------------------- renaming
def renamed(data: dict, wrap) -> tuple[dict, dict[str, str], dict[str, str]]:
    """``data`` with every id but the trace id, and every frame name, replaced by ``wrap(old)``.

    Returns the new document and the maps old -> new of ids and of frame names."""
    data = copy.deepcopy(data)
    ids, frames = {}, {}

    def rename(entry: dict, has_frame: bool) -> None:
        old = entry["id"]
        if has_frame:
            frames.setdefault(entry.get("frame", old), wrap(entry.get("frame", old)))
            entry["frame"] = frames[entry.get("frame", old)]
        ids[old] = entry["id"] = wrap(old)

    for agent in data["agents"]:
        rename(agent, False)
        for part in agent.get("parts", []):
            rename(part, True)
    for obj in data["objects"]:
        rename(obj, True)
        for feature in obj.get("features", []):
            rename(feature, False)
    for entry in data["states"] + data.get("actions", []):
        rename(entry, False)
    for state in data["states"]:
        for key in ("supported", "supporter", "object", "gripper", "contained", "container"):
            if key in state:
                state[key] = ids[state[key]]
        if "objects" in state:
            state["objects"] = [ids[o] for o in state["objects"]]
    for action in data.get("actions", []):
        action["agent"] = ids[action["agent"]]
        action["objects"] = [ids[o] for o in action["objects"]]
    for key in ("tf", "wrench"):
        if key in data:
            data[key] = {frames.get(f, wrap(f)): track for f, track in data[key].items()}
    return data, ids, frames


def wrapper(hostile: str):
    return lambda old: hostile + old + hostile


# --------------------------------------------------------------------- KB views
def stored_triples(kb, graph: str) -> set[tuple]:
    """The rdf_db triples of ``graph`` as ``(s, p, o)``, ``o`` an IRI or a :class:`neem.Literal`."""
    goal = (f"rdf_db:rdf(S, P, O0, {quote_atom(graph)}), "
            "( O0 = literal(type(T, L)) -> O = lit(L, T) ; O0 = literal(L) -> O = lit(L) ; O = O0 )")
    return {(a["S"], a["P"], neem.Literal(*a["O"]["args"]) if isinstance(a["O"], dict) else a["O"])
            for a in kb.query(goal, max_answers=100_000)}


def kb_state(kb) -> dict:
    """All graphs with their triple counts and every TF track: what a refused ingest must not change."""
    tracks = kb.query_one("findall(X-G-N, (tf_track(X, G, Ts, _), functor(Ts, _, N)), K0), msort(K0, K)")["K"]
    return {"graphs": kb.graphs(), "tracks": tracks}


def named_back(triples: set[tuple], trace_id: str, back: dict[str, str]) -> set[tuple]:
    """``triples`` with every renamed id and frame mapped ``back``: in the literals, and in the
    (decoded) local names of the NEEM's individuals, which start with the id they are made for.
    Equal for two NEEMs that differ in these names only."""
    ns = neem_namespace(trace_id)
    renames = sorted(back.items(), key=lambda item: -len(item[0]))

    def local(text: str) -> str:
        for new, old in renames:
            if text.startswith(new):
                return old + text[len(new):]
        return text

    def term(value):
        if isinstance(value, neem.Literal):
            return value._replace(lexical=back.get(value.lexical, value.lexical)) if value.datatype is None else value
        return "neem:" + local(neem.trace_local(trace_id, value)) if value.startswith(ns) else value

    return {(term(s), p, term(o)) for s, p, o in triples}


def anonymised(triples: set[tuple], trace_id: str, back: dict[str, str]) -> rdflib.Graph:
    """``triples`` with the NEEM's individuals as blank nodes and renamed literals mapped ``back``:
    isomorphic for two NEEMs that differ in names only, however their individuals are named."""
    ns = neem_namespace(trace_id)
    nodes: dict[str, rdflib.BNode] = {}

    def term(value):
        if isinstance(value, neem.Literal):
            lexical = back.get(value.lexical, value.lexical) if value.datatype is None else value.lexical
            return rdflib.Literal(lexical, datatype=value.datatype and rdflib.URIRef(value.datatype))
        if value.startswith(ns):
            return nodes.setdefault(value, rdflib.BNode())
        return rdflib.URIRef(value)

    graph = rdflib.Graph()
    for s, p, o in triples:
        graph.add((term(s), term(p), term(o)))
    return graph


def things(trace) -> list[str]:
    """The ids of the agent parts and objects: the things with TF tracks."""
    return [p.id for a in trace.agents for p in a.parts] + [o.id for o in trace.objects]


def forget(kb) -> None:
    """Drop the demonstrations (NEEMs, abstractions, TF tracks), keep ontologies and scenes."""
    for graph in kb.graphs():
        if not graph.startswith(("ontology/", "scene/")):
            kb.unload(graph)
    kb.query("tf_unload(_)")


# ----------------------------------------------------------------- the baseline
class Baseline:
    """What the plain demo gives: NEEM triples, poses, abstraction, program (computed once)."""

    def __init__(self, kb, path: Path, scene=None):
        self.data = json.loads(path.read_text())
        self.trace = load_trace(self.data, known_class=neem.known_class_checker(kb))
        graph = neem.ingest(kb, self.trace)
        self.triples = stored_triples(kb, graph)
        self.count = kb.graphs()[graph]
        self.times = sorted({0.0, self.trace.duration / 3, self.trace.duration})
        self.poses = {thing: [self.pose(kb, self.trace.id, thing, t) for t in self.times]
                      for thing in things(self.trace)}
        self.abstraction = abstract(kb, self.trace.id)
        self.program = None
        if scene is not None:
            result = synthesize(kb, self.trace, scene)
            self.program = normalised_program(result.programs[0].to_json(), self.trace.id, {})
        forget(kb)

    @staticmethod
    def pose(kb, trace_id: str, thing: str, t: float) -> list[float]:
        return kb.query_one(f"tf_pose({quote_atom(neem.individual(trace_id, thing))}, {t!r}, P)")["P"]


@pytest.fixture(scope="module")
def lab(kb):
    scene = load_scene(kb, "lab")
    yield scene
    kb.unload(scene.graph)


@pytest.fixture(scope="module")
def baselines(kb, lab):
    return {HANG: Baseline(kb, HANG, lab), RECORDED_ACTIONS: Baseline(kb, RECORDED_ACTIONS)}


@pytest.fixture
def neem_kb(kb, lab):
    """The session KB with the lab scene; every demonstration dropped after the test."""
    yield kb
    forget(kb)


def normalised_program(doc, trace_id: str, back: dict[str, str]):
    """A program document with renamed ids mapped ``back`` (also inside its texts) and task
    IRIs without their hash (made from the IRIs of the task's parameters, which carry the names)."""
    ns = neem_namespace(trace_id)
    renames = sorted(back.items(), key=lambda item: -len(item[0]))

    def text(value: str) -> str:
        for new, old in renames:
            if new and new != old:
                value = value.replace(new, old)
        return value

    def norm(value):
        if isinstance(value, dict):
            return {norm(k): norm(v) for k, v in value.items()}
        if isinstance(value, list):
            return [norm(v) for v in value]
        if isinstance(value, str):
            if value.startswith(ns):
                local = unquote(value[len(ns):])
                return "neem:" + re.sub(r"^(Task_.*)_[0-9a-f]+$", r"\1", text(local))
            return text(value)
        return value

    return norm(doc)


# ------------------------------------------------------------------------ checks
def check_ingest(kb, base: Baseline, data: dict, ids: dict[str, str], frames: dict[str, str],
                 same=lambda triples, trace, back, base: named_back(triples, trace.id, back) ==
                 named_back(base.triples, base.trace.id, {})):
    """Accepted, ingested, the same NEEM up to names (``same``), ids and frames unchanged, the
    same poses, and a refused replacement changes nothing. Returns the trace."""
    trace = load_trace(json.loads(json.dumps(data)), known_class=neem.known_class_checker(kb))
    before = kb_state(kb)
    graph = neem.ingest(kb, trace)
    after = kb_state(kb)
    assert set(after["graphs"]) - set(before["graphs"]) == {graph}
    assert after["graphs"][graph] == base.count  # the same number of triples: nothing injected
    triples = stored_triples(kb, graph)
    assert triples == set(neem.neem_triples(trace, neem.default_tolerances(kb)))  # stored exactly as built
    back = {new: old for old, new in {**frames, **ids}.items()}
    assert same(triples, trace, back, base)
    for s, p, o in triples:
        for iri in (s, p, o) if not isinstance(o, neem.Literal) else (s, p):
            assert VALID_IRI.fullmatch(iri), iri
    for old, new in ids.items():  # queries by the hostile id find it, and give it back unchanged
        found = kb.query(f"atom_string({quote_atom(new)}, V), holds(S, nrp:hasTraceId, V)")
        assert [a["S"] for a in found] == [neem.individual(trace.id, new)]
        assert kb.query_one(f"holds({quote_atom(neem.individual(trace.id, new))}, nrp:hasTraceId, V)")["V"] == new
    for thing in things(trace):
        frame = kb.query_one(f"holds({quote_atom(neem.individual(trace.id, thing))}, nrp:hasFrameName, F)")["F"]
        assert frame == trace.frame_of(thing)
    for old, poses in base.poses.items():
        assert [Baseline.pose(kb, trace.id, ids[old], t) for t in base.times] == poses
    # a replacement that the KB refuses (a malformed track) leaves the NEEM and everything else
    document = json.loads(neem.neem_document(trace, neem.default_tolerances(kb)))
    document["tracks"][-1]["pose"].pop()
    with pytest.raises(PrologError, match="tf_track"):
        kb.query(f"neem_load_json({quote_atom(json.dumps(document, ensure_ascii=False))}, {quote_atom(graph)})")
    assert kb_state(kb) == after and stored_triples(kb, graph) == triples
    return trace


# ------------------------------------------------------------------------- tests
@pytest.mark.parametrize("path", [HANG, RECORDED_ACTIONS], ids=lambda p: p.stem)
@pytest.mark.parametrize("label", list(ALLOWED))
def test_hostile_ids_and_frames_ingest_exactly(neem_kb, baselines, path, label):
    base = baselines[path]
    data, ids, frames = renamed(base.data, wrapper(ALLOWED[label]))
    check_ingest(neem_kb, base, data, ids, frames)


@pytest.mark.parametrize("label", SUBSET)
def test_hostile_names_abstract_synthesize_and_export(neem_kb, baselines, lab, tmp_path, label):
    kb, base = neem_kb, baselines[HANG]
    data, ids, frames = renamed(base.data, wrapper(ALLOWED[label]))
    trace = check_ingest(kb, base, data, ids, frames)
    back = {new: old for old, new in ids.items()}
    # abstraction: the same task sequences, over the same (renamed) objects
    found = abstract(kb, trace.id)
    assert found.type_sequences() == base.abstraction.type_sequences()
    assert [[[back[p.filler] for p in t.parameters] for t in c] for c in found.candidates] == \
        [[[p.filler for p in t.parameters] for t in c] for c in base.abstraction.candidates]
    # synthesis in the lab: the same program, up to the names of the demonstration
    result = synthesize(kb, trace, lab)
    assert result.programs, result.report.text()
    program = result.programs[0]
    assert normalised_program(program.to_json(), trace.id, back) == base.program
    assert from_text(to_text(program)).to_json() == program.to_json()  # names in its texts round-trip
    # export: Turtle and JSON-LD hold exactly the NEEM, and the Turtle loads back into the KB
    tol = neem.default_tolerances(kb)
    built = set(neem.rdf_graph(trace, tol))
    ttl, jsonld = neem.export(trace, tmp_path / "neem.ttl", tol), neem.export(trace, tmp_path / "neem.jsonld", tol)
    assert set(rdflib.Graph().parse(ttl, format="turtle")) == built
    assert set(rdflib.Graph().parse(jsonld, format="json-ld")) == built
    kb.load(ttl, graph="import/hostile")
    assert stored_triples(kb, "import/hostile") == stored_triples(kb, neem.neem_graph(trace.id))


def test_nrp_neem_export_round_trips_a_hostile_trace(tmp_path):
    """The command line, in its own process: a frame with \\r, ids with quotes and an injection."""
    data, _, _ = renamed(json.loads(HANG.read_text()), wrapper("'\r\"" + ALLOWED["ttl-injection"]))
    (tmp_path / "demo.json").write_text(json.dumps(data))
    for name in ("neem.ttl", "neem.jsonld"):
        proc = subprocess.run([sys.executable, "-m", "nrp.api.cli", "neem", "export", str(tmp_path / "demo.json"),
                               "-o", str(tmp_path / name)], capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    trace = load_trace(data)
    built = set(neem.rdf_graph(trace))
    assert set(rdflib.Graph().parse(tmp_path / "neem.ttl", format="turtle")) == built
    assert set(rdflib.Graph().parse(tmp_path / "neem.jsonld", format="json-ld")) == built


@pytest.mark.parametrize("ids_like", [
    {"HealingSalve_0": "Episode", "ShoppingBasket_0": "Task", "st1": "Episode_time"},
    {"st0": "Action_0", "st1": "st0_type", "Table_0": "st2_situation"},
    {"Floor_0": "Action_1_transition", "st3": "Action_2_time", "st4": "st3_relation"},
    {"HealingSalve_0": "%2DEpisode", "st0": "st1%5Ftype", "st1": "_"},
])
def test_ids_that_are_names_the_neem_makes_change_nothing(neem_kb, baselines, ids_like):
    """An object called Episode, a state called Action_0 ...: the NEEM is named apart, not merged."""
    base = baselines[HANG]
    data, ids, frames = renamed(base.data, lambda old: ids_like.get(old, old))

    def isomorphic(triples, trace, back, base):
        return rdflib.compare.isomorphic(anonymised(triples, trace.id, back),
                                         anonymised(base.triples, base.trace.id, {}))

    trace = check_ingest(neem_kb, base, data, ids, frames, same=isomorphic)
    assert trace.objects[0].id == ids["HealingSalve_0"]
    assert abstract(neem_kb, trace.id).type_sequences() == base.abstraction.type_sequences()


@pytest.mark.parametrize("label", list(REFUSED))
def test_strings_the_spec_does_not_allow_are_refused_with_the_place(neem_kb, baselines, label):
    """A lone surrogate is no character: refused wherever it is, and the KB is left as it was."""
    kb, base = neem_kb, baselines[HANG]
    before = kb_state(kb)
    data, _, _ = renamed(base.data, wrapper(REFUSED[label]))
    for parsed in (data, json.loads(json.dumps(data))):
        with pytest.raises(TraceError) as caught:
            neem.ingest(kb, load_trace(parsed, known_class=neem.known_class_checker(kb)))
        assert caught.value.place == "agents[0].id"
        assert "lone surrogate" in caught.value.message
    assert kb_state(kb) == before


@pytest.mark.parametrize("label", list(ALLOWED) + list(REFUSED))
def test_hostile_trace_ids_descriptions_and_prefixes(neem_kb, baselines, label):
    """The trace id has the spec's pattern; description and environment are free text; a prefix
    name is a name and a prefix IRI an IRI. Refusals name the place and change nothing."""
    kb, base = neem_kb, baselines[HANG]
    hostile = ALLOWED.get(label, REFUSED.get(label))
    known = neem.known_class_checker(kb)
    before = kb_state(kb)

    def outcome(edit) -> str:
        data = copy.deepcopy(base.data)
        edit(data)
        try:
            trace = load_trace(json.loads(json.dumps(data)), known_class=known)
        except TraceError as error:
            assert kb_state(kb) == before
            return error.place
        graph = neem.ingest(kb, trace)
        assert kb.graphs()[graph] == base.count
        if trace.id == base.trace.id:
            assert stored_triples(kb, graph) == base.triples  # description, prefixes: not in the NEEM
        forget(kb)
        return "accepted"

    trace_id_ok = re.fullmatch(r"[A-Za-z0-9_.-]{1,128}", hostile) is not None
    assert outcome(lambda d: d.__setitem__("id", hostile)) == ("accepted" if trace_id_ok else "id")
    free_text = "accepted" if label in ALLOWED else "description"
    assert outcome(lambda d: d.__setitem__("description", hostile)) == free_text
    assert outcome(lambda d: d.__setitem__("environment", hostile)) == free_text.replace("description", "environment")
    name_ok = re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", hostile) is not None
    place = outcome(lambda d: d.setdefault("prefixes", {}).__setitem__(hostile, "http://example.org/ex#"))
    assert (place == "accepted") if name_ok else place.startswith("prefixes")
    iri_ok = label in ALLOWED and re.search(r'[\s\x00-\x1f\x7f-\x9f<>"{}|\\^`]', hostile) is None
    place = outcome(lambda d: d.setdefault("prefixes", {}).__setitem__("ex", f"http://example.org/{hostile}#"))
    assert place == ("accepted" if iri_ok else "prefixes.ex")
