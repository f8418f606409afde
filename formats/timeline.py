"""A demonstration's actions in time: the recorded ones and anonymous fillers, with the
states whose situations hold at each action's start, during it and at its end; and the
states as the NEEM sees them when recordings do not line up to the frame.

Both the NEEM builder (:mod:`nrp.synth.neem`, step 5 of the seed's six) and the
demonstration factor of planned motions (:mod:`nrp.shadow.planned_motion`) cut a trace
this way:

>>> from nrp.formats.trace_reader import read_trace
>>> trace = read_trace("tests/data/traces/valid_hang.json")
>>> [(s.local, s.start, s.end) for s in timeline(trace)][:2]
[('Action_0', 0.0, 0.8), ('a1', 0.8, 1.2)]

**Timing tolerance.** Recorders other than nrp's own (a VR rig, motion capture, another
simulator) lose a contact for a frame while an object slides, drop a grasp for a moment
while the hand keeps holding, and report the changes of one event (a grasp begins, the
support ends) a few frames apart. :func:`effective_states` reads a trace with
:class:`Tolerances` (whose defaults live in the knowledge base, ``nrp:DefaultTimingTolerances``
in ``kb/ontologies/nrp.ttl``):

1. *bridging*: two states of the same type over the same participants with a gap shorter
   than the type's threshold (``contact_gap``, ``support_gap``, ``containment_gap``;
   ``grasp_gap`` only while the gripper keeps touching the object through the gap) are
   one state;
2. *lag*: state changes less than ``lag`` apart are one event: a run of changes whose
   span is within ``lag`` is moved to its first time (the event's onset); a state that thereby lasts no
   time is dropped (noise shorter than the tolerance). The end of a grasp (a release) ends its
   run: the changes after it (the hand leaving the object) are a later event, so the release
   stays an action of its own however soon the hand leaves.

Each effective state remembers the trace states it stands for (``sources``); the NEEM
keeps the originals and links them (:mod:`nrp.synth.neem`). With
``Tolerances()`` (all zero) the states are the trace's own:

>>> from nrp.formats.trace import State
>>> flicker = [State("c1", "contact", {"objects": ("A", "B")}, 0.0, 1.0),
...            State("c2", "contact", {"objects": ("A", "B")}, 1.03, 2.0)]
>>> [(e.state.start, e.state.end, e.sources) for e in bridge_states(flicker, Tolerances(contact_gap=0.1), 3.0)]
[(0.0, 2.0, ('c1', 'c2'))]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nrp.formats.errors import InputError
from nrp.formats.trace import State, Trace

__all__ = ["EffectiveState", "Segment", "Tolerances", "bridge_states", "effective_states", "situation_sets",
           "timeline"]


@dataclass(frozen=True)
class Tolerances:
    """How far a recording may be off the frame (seconds; 0 = exactly as recorded).

    ``contact_gap``, ``support_gap``, ``containment_gap``: gaps shorter than these in a
    state of that type are bridged; ``grasp_gap``: likewise for a grasp, if the gripper
    touches the object throughout the gap; ``lag``: state changes closer than this are one
    event.
    """

    contact_gap: float = 0.0
    support_gap: float = 0.0
    containment_gap: float = 0.0
    grasp_gap: float = 0.0
    lag: float = 0.0

    def __post_init__(self) -> None:
        for name, value in self.as_dict().items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InputError(name, f"{value!r}: a tolerance is a finite number of seconds, not negative")

    def as_dict(self) -> dict[str, float]:
        return {"contact_gap": self.contact_gap, "support_gap": self.support_gap,
                "containment_gap": self.containment_gap, "grasp_gap": self.grasp_gap, "lag": self.lag}

    @property
    def exact(self) -> bool:
        """Whether nothing is bridged or snapped."""
        return not any(self.as_dict().values())


@dataclass(frozen=True)
class EffectiveState:
    """A state as the NEEM sees it: ``state`` (its id is the first source's, or
    ``<first>_bridged`` when it differs from that trace state) and the trace states it stands for."""

    state: State
    sources: tuple[str, ...]

    @property
    def changed(self) -> bool:
        """Whether it differs from its one trace state (bridged, or its times moved)."""
        return self.state.id != self.sources[0]


@dataclass(frozen=True)
class Segment:
    """An action of the NEEM's timeline: recorded (``trace_id`` set) or anonymous."""

    local: str
    start: float
    end: float
    type_iri: str | None
    trace_id: str | None
    agent: str | None
    objects: tuple[str, ...]


def timeline(trace: Trace, states: list[State] | None = None) -> list[Segment]:
    """The NEEM's actions in time order: the recorded ones plus anonymous fillers (step 5).

    Breakpoints are every state start and end (of ``states``, by default the trace's; the
    NEEM passes its effective states), every action bound, 0 and the end of the recording;
    each stretch between two breakpoints that no recorded action covers becomes one
    anonymous action.
    """
    states = trace.states if states is None else states
    end_of_recording = trace.duration
    recorded = [Segment(a.id, a.start, end_of_recording if a.end is None else a.end, a.type_iri, a.id,
                        a.agent, a.objects) for a in trace.actions]
    points = {0.0, end_of_recording}
    for item in (*states, *recorded):
        points.add(item.start)
        if item.end is not None:
            points.add(item.end)
    points = sorted(p for p in points if p <= end_of_recording)
    segments = list(recorded)
    agent = trace.agents[0].id
    for i, (t0, t1) in enumerate(zip(points, points[1:])):
        middle = (t0 + t1) / 2
        if any(s.start <= middle <= s.end for s in recorded):
            continue
        segments.append(Segment(f"Action_{i}", t0, t1, None, None, agent, ()))
    if not segments:  # a recording without any state change: one anonymous action
        segments.append(Segment("Action_0", 0.0, end_of_recording, None, None, agent, ()))
    return sorted(segments, key=lambda s: (s.start, s.end))


def situation_sets(trace: Trace, segment: Segment, states: list[State] | None = None
                   ) -> tuple[list[str], list[str], list[str]]:
    """The ids of the states (``states``, by default the trace's) whose situations are initial,
    runtime and terminal for ``segment``."""
    last = segment.end >= trace.duration
    initial, runtime, terminal = [], [], []
    for s in trace.states if states is None else states:
        end = math.inf if s.end is None or s.end >= trace.duration else s.end
        if s.start <= segment.start < end:
            initial.append(s.id)
        if s.start <= segment.start and segment.end <= end:
            runtime.append(s.id)
        if (end == math.inf and s.start <= segment.end) if last else (s.start <= segment.end < end):
            terminal.append(s.id)
    return initial, runtime, terminal


def _participants(state: State) -> tuple:
    roles = state.roles
    if state.type == "contact":
        return ("contact", tuple(sorted(roles["objects"])))
    return (state.type, tuple(sorted(roles.items())))


def _touching(states: list[State], a: str, b: str, t0: float, t1: float, duration: float) -> bool:
    """Whether some contact state of ``a`` and ``b`` covers ``[t0, t1]``."""
    pair = {a, b}
    return any(s.type == "contact" and set(s.roles["objects"]) == pair and s.start <= t0
               and (duration if s.end is None else s.end) >= t1 for s in states)


def bridge_states(states: list[State], tol: Tolerances, duration: float) -> list[EffectiveState]:
    """Step 1 of :func:`effective_states`: bridge short gaps (contacts first, so that a grasp
    gap can count on the contact it keeps). In the order of their first trace state."""
    gaps = {"contact": tol.contact_gap, "support": tol.support_gap, "containment": tol.containment_gap,
            "grasp": tol.grasp_gap}
    groups: dict[tuple, list[State]] = {}
    for s in states:
        groups.setdefault(_participants(s), []).append(s)
    out: list[tuple[State, list[str]]] = []
    contacts: list[State] = []
    for kind in ("contact", "support", "containment", "grasp"):
        for key, members in groups.items():
            if key[0] != kind:
                continue
            members = sorted(members, key=lambda s: (s.start, math.inf if s.end is None else s.end))
            merged: list[tuple[State, list[str]]] = []
            for s in members:
                if merged:
                    last, ids = merged[-1]
                    gap_start = math.inf if last.end is None else last.end
                    gap = s.start - gap_start
                    ok = gap <= gaps[kind] + 1e-9 if gaps[kind] > 0 else gap < 0
                    if ok and kind == "grasp" and gap > 0:
                        ok = _touching(contacts, s.roles["object"], s.roles["gripper"], gap_start, s.start, duration)
                    if ok:
                        end = None if last.end is None or s.end is None else max(last.end, s.end)
                        merged[-1] = (State(last.id, kind, last.roles, last.start, end), ids + [s.id])
                        continue
                merged.append((s, [s.id]))
            out.extend(merged)
            if kind == "contact":
                contacts.extend(st for st, _ in merged)
    order = {s.id: i for i, s in enumerate(states)}
    result = [EffectiveState(s if len(ids) == 1 else State(f"{ids[0]}_bridged", s.type, s.roles, s.start, s.end),
                             tuple(ids)) for s, ids in out]
    return sorted(result, key=lambda e: order[e.sources[0]])


def _snap_map(times: list[float], lag: float, barriers: frozenset[float] = frozenset()) -> dict[float, float]:
    """Each time to the first of its run (the event's onset): runs of times whose span is
    within ``lag``. A time in ``barriers`` ends its run: what follows it is a later event.

    >>> _snap_map([1.0, 1.03, 1.2, 1.25], 0.1) == {1.0: 1.0, 1.03: 1.0, 1.2: 1.2, 1.25: 1.2}
    True
    >>> _snap_map([1.0, 1.03, 1.06], 0.1, barriers=frozenset({1.03})) == {1.0: 1.0, 1.03: 1.0, 1.06: 1.06}
    True
    """
    out: dict[float, float] = {}
    run: list[float] = []
    for t in sorted(set(times)):
        if run and (t - run[0] > lag + 1e-9 or run[-1] in barriers):
            out.update({x: run[0] for x in run})
            run = []
        run.append(t)
    out.update({x: run[0] for x in run})
    return out


def effective_states(trace: Trace, tol: Tolerances) -> list[EffectiveState]:
    """The trace's states as the NEEM sees them with ``tol`` (module docs): bridged, then
    their changes within ``lag`` moved together; states that then last no time are dropped.

    >>> from nrp.formats.trace_reader import read_trace
    >>> trace = read_trace("tests/data/traces/valid_hang.json")
    >>> [e.state.id for e in effective_states(trace, Tolerances())] == [s.id for s in trace.states]
    True
    """
    duration = trace.duration
    bridged = bridge_states(trace.states, tol, duration)
    if tol.lag <= 0:
        return bridged
    inner = [t for e in bridged for t in (e.state.start, e.state.end) if t is not None and 0 < t < duration]
    releases = frozenset(e.state.end for e in bridged if e.state.type == "grasp" and e.state.end is not None)
    snap = _snap_map(inner, tol.lag, releases)      # a release is an event of its own: the hand then leaves
    out = []
    for e in bridged:
        s = e.state
        start = snap.get(s.start, s.start)
        end = None if s.end is None else snap.get(s.end, s.end)
        if end is not None and end <= start:
            continue
        if (start, end) != (s.start, s.end):
            sid = s.id if s.id.endswith("_bridged") else f"{s.id}_bridged"
            s = State(sid, s.type, s.roles, start, end)
        out.append(EffectiveState(s, e.sources))
    return out
