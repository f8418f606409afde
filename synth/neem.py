"""Demonstration traces to NEEMs (narrative-enabled episodic memories) in the knowledge base.

A NEEM is built in the seed's six steps (section 4.1.3) and lives in its own named
graph ``neem/<trace id>``; its individuals are named ``http://w3id.org/nrp/neem/<id>#<local>``
after the ids in the trace (:func:`iri_local`: what an IRI fragment cannot hold is
percent-encoded, so any id gives a valid IRI; see :class:`_Names` for ids that would clash):

1. the semantic map: the agents, their parts, the objects and their features, each with
   ``nrp:hasFrameName`` (its TF frame) and ``nrp:hasTraceId``;
2. the episode (an ``nrp:Episode``) executing the top-level task (the trace's ``task``,
   else a ``dul:Task``);
3. one ``soma:State`` per trace state, classified (``dul:isClassifiedBy``) by a state type
   (``soma:ContactState``, ``soma:SupportState``, ``soma:ContainmentState`` or our
   ``nrp:GraspState``), with a time interval and a situation that manifests in it
   (``nrp:manifestsIn``) and satisfies a relation description (``nrp:SupportRelation`` ...)
   whose ``soma:RoleFillerBinding`` s tie role individuals to the participants;
4. one action per recorded action;
5. one anonymous ``dul:Action`` (``nrp:isAnonymous true``) for every stretch between two
   state changes that no recorded action covers, so that exactly one action is ongoing
   at every moment;
6. one ``soma:SituationTransition`` per action with its initial, runtime and terminal
   situations.

Step 3 also adds the *effective* states of :func:`nrp.formats.timeline.effective_states`
when timing tolerances change anything: a bridged state ``<first>_bridged`` (a
``soma:State`` with its own situation) ``nrp:bridges`` the trace states it stands for, each
of which ``nrp:bridgedInto`` it; a trace state dropped as shorter than the lag tolerance is
``nrp:isNoise true``. The trace states keep their own situations; only the effective ones
take part in the actions' transitions. The episode records the tolerances, unless all are 0
(``nrp:contactGap``, ``nrp:supportGap``, ``nrp:containmentGap``, ``nrp:graspGap``,
``nrp:eventLag``).

Situations per action, for a state ``s`` (``s.end`` is infinite when the state held to the
end of the recording) and an action ``[a0, a1]``: initial if ``s.start <= a0 < s.end``;
terminal if ``s.start <= a1 < s.end`` (at the end of the recording: if ``s.end`` is
infinite); runtime if ``s.start <= a0`` and ``a1 <= s.end``.

The NEEM is built as data, triples with full IRIs and typed literals
(:func:`neem_triples`), and reaches the knowledge base as one JSON document
(:func:`neem_document`, read by ``neem_load_json/2`` in ``kb/prolog/neem.pl``), never as
Turtle or Prolog text, so no id, name or frame can change what is stored. Its poses go to
the TF store (``kb/prolog/tf.pl``) in the same document. :func:`export` writes the same
triples as Turtle or JSON-LD.

Usage::

    from nrp.synth.neem import ingest, ingest_batch, neem_triples
    neem_triples(trace)                              # [(subject, predicate, object), ...]
    graph = ingest(kb, trace)                        # 'neem/<id>'; all or nothing (the KB's tolerances)
    graph = ingest(kb, trace, Tolerances())          # states exactly as recorded
    ingested, errors = ingest_batch(kb, paths)       # bad traces reported, the rest kept
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, NamedTuple, Sequence
from urllib.parse import quote, unquote

import numpy as np

from nrp.formats.namespaces import NRP, PREFIXES, expand, neem_namespace
from nrp.formats.timeline import Tolerances, effective_states, situation_sets, timeline
from nrp.formats.trace import Trace, TraceError
from nrp.formats.trace_reader import read_trace
from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase, PrologError

STATE_TYPES = {
    # trace state type: (state type class, relation class, [(role key, role class)])
    "contact": ("soma:ContactState", "nrp:ContactRelation",
                [("objects", "nrp:ConnectedObject"), ("objects", "nrp:ConnectedObject")]),
    "support": ("soma:SupportState", "nrp:SupportRelation",
                [("supported", "nrp:SupportedObject"), ("supporter", "nrp:Supporter")]),
    "grasp": ("nrp:GraspState", "nrp:GraspRelation",
              [("object", "nrp:GraspedObject"), ("gripper", "nrp:GripperRole")]),
    "containment": ("soma:ContainmentState", "nrp:ContainmentRelation",
                    [("contained", "nrp:ContainedObject"), ("container", "nrp:ContainerRole")]),
}

#: The episode's record of the tolerances its NEEM was built with (same properties as the
#: knowledge base's defaults, ``nrp:DefaultTimingTolerances``).
_TOLERANCE_PROPERTIES = {"contact_gap": "nrp:contactGap", "support_gap": "nrp:supportGap",
                         "containment_gap": "nrp:containmentGap", "grasp_gap": "nrp:graspGap", "lag": "nrp:eventLag"}

FEATURE_PROPERTIES = {
    NRP + "Hole": "nrp:hasHole",
    NRP + "Tip": "nrp:hasTip",
    NRP + "GraspPoint": "nrp:hasGraspPoint",
    NRP + "Base": "nrp:hasBase",
}


def neem_graph(trace_id: str) -> str:
    """The named graph of a trace's NEEM: ``neem/<id>``."""
    return f"neem/{trace_id}"


# -------------------------------------------------------------- names and IRIs
# The ASCII characters besides letters, digits and "_.-~" that an IRI fragment holds as
# they are (RFC 3987 ifragment: sub-delims, ":", "@", "/", "?").
_FRAGMENT_SAFE = "!$&'()*+,;=:@/?"


def iri_local(text: str) -> str:
    """``text`` as the local part (fragment) of an IRI: ``iri_local("Box (7)")`` is ``'Box%20(7)'``.

    The ASCII characters an RFC 3987 fragment may hold stay as they are; every other one
    (spaces, control characters, ``#``, ``<``, ``"``, ``\\``, ``%`` itself, and all
    non-ASCII text, so that no reader has to agree on Unicode whitespace or format
    characters) is percent-encoded as UTF-8. Different texts give different names, and
    ``urllib.parse.unquote`` gives the text back. The ids of the bundled demos
    (``[A-Za-z0-9_.-]``) are unchanged.
    """
    return quote(text, safe=_FRAGMENT_SAFE)


def trace_local(trace_id: str, iri: str) -> str | None:
    """The trace id (or generated name) of a NEEM individual of ``trace_id``; ``None`` if not one."""
    ns = neem_namespace(trace_id)
    return unquote(iri[len(ns):]) if iri.startswith(ns) else None


def individual(trace_id: str, id: str) -> str:
    """The IRI of the NEEM individual of the trace ``trace_id`` made for the thing ``id``."""
    return neem_namespace(trace_id) + iri_local(id)


class _Names:
    """The local names of a NEEM's individuals.

    A thing of the trace is named by its id (:func:`iri_local`); what the NEEM adds is named
    after its owner, ``<id>_<suffix>`` (``st3_situation``), or is a generated name
    (``Episode``, ``Task``, ``Action_4`` for anonymous actions). Ids can make two of these
    meet (an object called ``Episode``, a state ``a1`` beside an object ``a1_time``); then
    the NEEM is named again with ``escaped`` names: separators become ``%5F`` and generated
    names start with ``%2D``, which no id's :func:`iri_local` holds, so no two meet. The
    things named by ids keep their names either way.
    """

    def __init__(self, escaped: bool = False):
        self.escaped = escaped
        self.owners: dict[str, tuple[bool, str, str]] = {}
        self.names: dict[tuple[bool, str, str], str] = {}
        self.clash = False

    def __call__(self, base: str, suffix: str = "", generated: bool = False) -> str:
        key = (generated, base, suffix)
        if (local := self.names.get(key)) is None:
            local = self.names[key] = self._name(base, suffix, generated)
            if self.owners.setdefault(local, key) != key:
                self.clash = True
        return local

    def _name(self, base: str, suffix: str, generated: bool) -> str:
        if self.escaped:
            return ("%2D" if generated else "") + iri_local(base) + (f"%5F{suffix}" if suffix else "")
        return iri_local(base) + (f"_{suffix}" if suffix else "")


# ------------------------------------------------------------------- triples
class Literal(NamedTuple):
    """An RDF literal: its lexical form and datatype IRI (``None``: a plain string)."""

    lexical: str
    datatype: str | None = None


#: ``(subject IRI, predicate IRI, object IRI or Literal)``
Triple = tuple[str, str, "str | Literal"]

_XSD = PREFIXES["xsd"]


def _iri(term: str) -> str:
    """A CURIE of a known prefix (``dul:hasPart``), or ``a`` for ``rdf:type``, as a full IRI."""
    return PREFIXES["rdf"] + "type" if term == "a" else expand(term)


def _literal(value: object) -> Literal:
    """A Python value as the NEEM writes it: ``bool`` as ``xsd:boolean``, numbers as
    ``xsd:double`` (``repr`` of the float), anything else as a plain string."""
    if isinstance(value, bool):
        return Literal("true" if value else "false", _XSD + "boolean")
    if isinstance(value, (int, float)):
        return Literal(repr(float(value)), _XSD + "double")
    return Literal(str(value))


def _number_list(values: Iterable[float]) -> Literal:
    return Literal(" ".join(repr(float(v)) for v in values))


class _Triples:
    """Collects a NEEM's triples; ``node`` names its individuals (see :class:`_Names`)."""

    def __init__(self, trace: Trace, names: _Names):
        self.ns = neem_namespace(trace.id)
        self.names = names
        self.triples: list[Triple] = []

    def node(self, base: str, suffix: str = "", generated: bool = False) -> str:
        return self.ns + self.names(base, suffix, generated)

    def add(self, subject: str, predicate: str, obj: str | Literal) -> None:
        self.triples.append((subject, _iri(predicate), obj))


def neem_triples(trace: Trace, tolerances: Tolerances = Tolerances()) -> list[Triple]:
    """The NEEM of ``trace`` as triples with full IRIs (steps 1-6 of the module docstring),
    its states read with ``tolerances`` (default: exactly as recorded)."""
    triples = _Triples(trace, _Names())
    _build(trace, triples, tolerances)
    if triples.names.clash:
        triples = _Triples(trace, _Names(escaped=True))
        _build(trace, triples, tolerances)
        assert not triples.names.clash, "escaped NEEM names are unique by construction"
    return triples.triples


def _build(trace: Trace, w: _Triples, tolerances: Tolerances) -> None:
    node, add = w.node, w.add
    effective = effective_states(trace, tolerances)
    # 1. semantic map
    for agent in trace.agents:
        add(node(agent.id), "a", agent.type_iri)
        add(node(agent.id), "nrp:hasTraceId", _literal(agent.id))
        for part in agent.parts:
            add(node(part.id), "a", part.type_iri)
            add(node(agent.id), "dul:hasPart", node(part.id))
            add(node(part.id), "nrp:hasFrameName", _literal(part.frame))
            add(node(part.id), "nrp:hasTraceId", _literal(part.id))
    for obj in trace.objects:
        add(node(obj.id), "a", obj.type_iri)
        add(node(obj.id), "nrp:hasFrameName", _literal(obj.frame))
        add(node(obj.id), "nrp:hasTraceId", _literal(obj.id))
        if obj.size is not None:
            add(node(obj.id), "nrp:hasSize", _number_list(obj.size))
        for feature in obj.features:
            add(node(feature.id), "a", feature.type_iri)
            add(node(obj.id), FEATURE_PROPERTIES.get(feature.type_iri, "nrp:hasFeature"), node(feature.id))
            add(node(feature.id), "nrp:hasRelativePose", _number_list(feature.pose))
            add(node(feature.id), "nrp:hasTraceId", _literal(feature.id))

    # 2. the episode and its top-level task
    episode, task = node("Episode", generated=True), node("Task", generated=True)
    add(episode, "a", _iri("nrp:Episode"))
    add(episode, "nrp:hasTraceId", _literal(trace.id))
    add(task, "a", trace.task or _iri("dul:Task"))
    add(episode, "dul:executesTask", task)
    _interval(w, ("Episode", True), 0.0, trace.duration)

    # 3. states, situations, relation descriptions and bindings: the trace's own, then the
    # effective ones that bridging and lag tolerance made (module docs, "Timing tolerance")
    for state in trace.states:
        _state(w, trace, state, node(state.id), (state.id, ""))
    if not tolerances.exact:
        for name, value in tolerances.as_dict().items():
            add(episode, _TOLERANCE_PROPERTIES[name], _literal(value))
    situation_of: dict[str, str] = {}
    kept = {src for e in effective for src in e.sources}
    for e in effective:
        if not e.changed:
            situation_of[e.state.id] = node(e.state.id, "situation")
            continue
        s = node(e.sources[0], "bridged")
        _state(w, trace, e.state, s, (e.sources[0], "bridged_"))
        situation_of[e.state.id] = node(e.sources[0], "bridged_situation")
        for src in e.sources:
            add(s, "nrp:bridges", node(src))
            add(node(src), "nrp:bridgedInto", s)
    for state in trace.states:
        if state.id not in kept:
            add(node(state.id), "nrp:isNoise", _literal(True))

    # 4.-6. actions (recorded and anonymous) and their situation transitions
    for segment in timeline(trace, [e.state for e in effective]):
        generated = segment.trace_id is None
        a = node(segment.local, generated=generated)
        add(a, "a", segment.type_iri or _iri("dul:Action"))
        add(episode, "dul:hasConstituent", a)
        if generated:
            add(a, "nrp:isAnonymous", _literal(True))
        else:
            add(a, "nrp:hasTraceId", _literal(segment.trace_id))
        if segment.agent:
            add(a, "dul:hasParticipant", node(segment.agent))
        for obj in segment.objects:
            add(a, "dul:hasParticipant", node(obj))
        _interval(w, (segment.local, generated), segment.start, segment.end)
        transition = node(segment.local, "transition", generated)
        add(transition, "a", _iri("soma:SituationTransition"))
        add(transition, "nrp:manifestsIn", a)
        for prop, states in zip(("soma:hasInitialSituation", "nrp:hasRuntimeSituation", "soma:hasTerminalSituation"),
                                situation_sets(trace, segment, [e.state for e in effective])):
            for sid in states:
                add(transition, prop, situation_of[sid])


def _state(w: _Triples, trace: Trace, state, s: str, names: tuple[str, str]) -> None:
    """A ``soma:State`` individual ``s`` for ``state``, with its type, interval, situation,
    relation and role bindings; ``names`` = (base, prefix) of the individuals it adds."""
    node, add = w.node, w.add
    base, pre = names
    state_type, relation, roles = STATE_TYPES[state.type]
    add(s, "a", _iri("soma:State"))
    if not pre:
        add(s, "nrp:hasTraceId", _literal(state.id))
    add(node(base, pre + "type"), "a", _iri(state_type))
    add(s, "dul:isClassifiedBy", node(base, pre + "type"))
    time = node(base, pre + "time")
    add(s, "dul:hasTimeInterval", time)
    add(time, "a", _iri("dul:TimeInterval"))
    add(time, "soma:hasIntervalBegin", _literal(state.start))
    add(time, "soma:hasIntervalEnd", _literal(trace.duration if state.end is None else state.end))
    situation, description = node(base, pre + "situation"), node(base, pre + "relation")
    add(situation, "a", _iri("dul:Situation"))
    add(situation, "nrp:manifestsIn", s)
    add(situation, "dul:satisfies", description)
    add(description, "a", _iri(relation))
    fillers = list(state.roles["objects"]) if state.type == "contact" else [state.roles[k] for k, _ in roles]
    for i, ((_, role_class), filler) in enumerate(zip(roles, fillers), start=1):
        binding, role = node(base, f"{pre}binding{i}"), node(base, f"{pre}role{i}")
        add(description, "soma:hasBinding", binding)
        add(binding, "a", _iri("soma:RoleFillerBinding"))
        add(binding, "soma:hasBindingRole", role)
        add(binding, "soma:hasBindingFiller", node(filler))
        add(role, "a", _iri(role_class))
        add(s, "dul:hasParticipant", node(filler))


def _interval(w: _Triples, owner: tuple[str, bool], start: float, end: float) -> None:
    """Give the event ``owner`` (its base name, and whether generated) a ``dul:TimeInterval``."""
    base, generated = owner
    event, time = w.node(base, generated=generated), w.node(base, "time", generated)
    w.add(event, "dul:hasTimeInterval", time)
    w.add(time, "a", _iri("dul:TimeInterval"))
    w.add(time, "soma:hasIntervalBegin", _literal(start))
    w.add(time, "soma:hasIntervalEnd", _literal(end))


def tf_tracks(trace: Trace) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(thing IRI, t (N,), pose (N, 7))`` for every agent part and object: its frame's track."""
    owners = [(p.id, p.frame) for a in trace.agents for p in a.parts] + [(o.id, o.frame) for o in trace.objects]
    return [(individual(trace.id, thing), trace.tf[frame].t, trace.tf[frame].pose) for thing, frame in owners]


def neem_document(trace: Trace, tolerances: Tolerances = Tolerances()) -> str:
    """The NEEM of ``trace`` as one JSON document for ``neem_load_json/2`` (``kb/prolog/neem.pl``)::

        {"iris": [IRI, ...],
         "triples": [[S, P, O], ...],
         "tracks": [{"thing": I, "t": [T0, ...], "pose": [X0, Y0, Z0, QX0, QY0, QZ0, QW0, X1, ...]}, ...]}

    Every IRI is written once, in ``iris``; ``S``, ``P``, an IRI ``O``, ``I`` and a
    literal's ``type`` are indices into it. A literal ``O`` is ``{"literal": Lexical}`` (a
    plain string) or ``{"literal": Lexical, "type": DatatypeIndex}``. Written by
    :func:`json.dumps`, so any text is escaped as JSON; non-ASCII characters are written as
    themselves (UTF-8) rather than as ``\\u`` escapes, because SWI-Prolog 9.0's
    ``library(http/json)`` reads the escaped surrogate pair of a character beyond U+FFFF
    as two codes.
    """
    iris: dict[str, int] = {}

    def index(iri: str) -> int:
        return iris.setdefault(iri, len(iris))

    def obj(o: str | Literal) -> object:
        if not isinstance(o, Literal):
            return index(o)
        return {"literal": o.lexical} if o.datatype is None else {"literal": o.lexical, "type": index(o.datatype)}

    triples = [[index(s), index(p), obj(o)] for s, p, o in neem_triples(trace, tolerances)]
    tracks = [{"thing": index(thing), "t": t.tolist(), "pose": pose.ravel().tolist()}
              for thing, t, pose in tf_tracks(trace)]
    document = {"iris": list(iris), "triples": triples, "tracks": tracks}
    return json.dumps(document, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


# --------------------------------------------------------------------- ingest
def known_class_checker(kb: KnowledgeBase):
    """A ``known_class`` callback for the trace reader that asks the knowledge base."""
    cache: dict[str, bool] = {}

    def known(iri: str) -> bool:
        if iri not in cache:
            cache[iri] = queries.is_class(kb, iri)
        return cache[iri]

    return known


def read_demonstration(kb: KnowledgeBase, path: str | Path) -> Trace:
    """Read the trace file ``path``, its types checked against the knowledge base's classes.

    Raises :class:`~nrp.formats.trace.TraceError` naming the place of the first problem.
    """
    return read_trace(path, known_class=known_class_checker(kb))


def default_tolerances(kb: KnowledgeBase, **overrides: float | None) -> Tolerances:
    """The knowledge base's timing tolerances (``nrp:DefaultTimingTolerances`` in ``nrp.ttl``),
    with the ``overrides`` that are not ``None`` (``contact_gap=0.05``, ...)."""
    values = queries.timing_tolerances(kb)
    values.update({k: float(v) for k, v in overrides.items() if v is not None})
    return Tolerances(**values)


def ingest(kb: KnowledgeBase, trace: Trace | str | Path, tolerances: Tolerances | None = None) -> str:
    """Put the NEEM of ``trace`` (a :class:`Trace` or a trace file) into the KB; return its graph.

    ``tolerances`` (default: the knowledge base's, :func:`default_tolerances`) say how state
    timing is read (``nrp.formats.timeline``: bridged gaps, lagging changes as one event).

    All or nothing: the RDF graph and the TF tracks are replaced together, and on any
    error the knowledge base is left as it was. Raises :class:`TraceError` for a bad
    trace and :class:`PrologError` if the knowledge base refuses the NEEM.
    """
    if not isinstance(trace, Trace):
        trace = read_trace(trace, known_class=known_class_checker(kb))
    graph = neem_graph(trace.id)
    queries.load_neem(kb, neem_document(trace, default_tolerances(kb) if tolerances is None else tolerances), graph)
    return graph


def ingest_batch(kb: KnowledgeBase, paths: Sequence[str | Path]) -> tuple[list[str], list[TraceError | PrologError]]:
    """Ingest many trace files; a bad one is reported and never stops the others.

    Returns the graphs ingested and the errors (with the file named). A trace id seen
    twice in the batch is an error for the second file.
    """
    graphs, errors, seen = [], [], {}
    known = known_class_checker(kb)
    for path in paths:
        try:
            trace = read_trace(path, known_class=known)
            if trace.id in seen:
                raise TraceError("id", f"duplicate trace id {trace.id!r} (also in {seen[trace.id]})", str(path))
            seen[trace.id] = str(path)
            graphs.append(ingest(kb, trace))
        except (TraceError, PrologError) as exc:
            errors.append(exc)
    return graphs, errors


def unload(kb: KnowledgeBase, trace_id: str) -> None:
    """Remove a NEEM (its graph and its TF tracks) from the knowledge base."""
    queries.unload_neem(kb, neem_graph(trace_id))


def rdf_graph(trace: Trace, tolerances: Tolerances = Tolerances()):
    """The NEEM of ``trace`` as an ``rdflib.Graph``: the triples of :func:`neem_triples`."""
    import rdflib

    graph = rdflib.Graph()
    for prefix, ns in PREFIXES.items():
        graph.bind(prefix, ns)
    graph.bind("neem", neem_namespace(trace.id))
    for s, p, o in neem_triples(trace, tolerances):
        if isinstance(o, Literal):
            value = rdflib.Literal(o.lexical, datatype=None if o.datatype is None else rdflib.URIRef(o.datatype))
        else:
            value = rdflib.URIRef(o)
        graph.add((rdflib.URIRef(s), rdflib.URIRef(p), value))
    return graph


def export(trace: Trace, path: str | Path, tolerances: Tolerances = Tolerances()) -> Path:
    """Write the NEEM of ``trace`` as Turtle (``.ttl``) or JSON-LD (``.jsonld``/``.json``) with rdflib."""
    path = Path(path)
    fmt = {".ttl": "turtle", ".jsonld": "json-ld", ".json": "json-ld"}.get(path.suffix)
    if fmt is None:
        raise ValueError(f"{path}: unknown NEEM file type {path.suffix!r}; use .ttl or .jsonld")
    rdf_graph(trace, tolerances).serialize(path, format=fmt, encoding="utf-8")
    return path
