"""A demonstration's actions in time: the recorded ones and anonymous fillers, with the
states whose situations hold at each action's start, during it and at its end.

Both the NEEM builder (:mod:`nrp.synth.neem`, step 5 of the seed's six) and the
demonstration factor of planned motions (:mod:`nrp.shadow.planned_motion`) cut a trace
this way:

>>> from nrp.formats.trace_reader import read_trace
>>> trace = read_trace("tests/data/traces/valid_hang.json")
>>> [(s.local, s.start, s.end) for s in timeline(trace)][:2]
[('Action_0', 0.0, 0.8), ('a1', 0.8, 1.2)]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nrp.formats.trace import Trace

__all__ = ["Segment", "situation_sets", "timeline"]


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


def timeline(trace: Trace) -> list[Segment]:
    """The NEEM's actions in time order: the recorded ones plus anonymous fillers (step 5).

    Breakpoints are every state start and end, every action bound, 0 and the end of
    the recording; each stretch between two breakpoints that no recorded action covers
    becomes one anonymous action.
    """
    end_of_recording = trace.duration
    recorded = [Segment(a.id, a.start, end_of_recording if a.end is None else a.end, a.type_iri, a.id,
                        a.agent, a.objects) for a in trace.actions]
    points = {0.0, end_of_recording}
    for item in (*trace.states, *recorded):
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


def situation_sets(trace: Trace, segment: Segment) -> tuple[list[str], list[str], list[str]]:
    """The trace ids of the states whose situations are initial, runtime and terminal for ``segment``."""
    last = segment.end >= trace.duration
    initial, runtime, terminal = [], [], []
    for s in trace.states:
        end = math.inf if s.end is None or s.end >= trace.duration else s.end
        if s.start <= segment.start < end:
            initial.append(s.id)
        if s.start <= segment.start and segment.end <= end:
            runtime.append(s.id)
        if (end == math.inf and s.start <= segment.end) if last else (s.start <= segment.end < end):
            terminal.append(s.id)
    return initial, runtime, terminal
