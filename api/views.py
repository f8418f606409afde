"""JSON views of stored documents for the workbench page (``GET /v1/traces/{id}/timeline`` and
``/poses``): what a demonstration holds, laid out in time, without the knowledge base.

::

    from nrp.api.views import trace_timeline, trace_poses
    data = json.load(open("examples/demos/hang_healingsalve_00.json"))
    trace_timeline(data)["states"][0]     # {"id": "st0", "type": "contact", "roles": {...}, "start": 0.0, "end": 3.1, ...}
    trace_poses(data, max_samples=100)    # {"tracks": [{"frame": "right_hand", "of": "Avatar_0_RightHand", "t": [...], ...}]}

Types are CURIEs; a state that lasts to the end of the recording has ``end: null`` and
``until`` the recording's end. The actions are the NEEM's timeline (:func:`nrp.formats.timeline.timeline`):
the recorded ones and the anonymous fillers the NEEM builder adds, each with the trace states
whose situations hold at its start (``initial``), throughout (``runtime``) and at its end
(``terminal``) -- the situations the proofs of task abstraction name.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nrp.formats.namespaces import curie
from nrp.formats.timeline import situation_sets, timeline
from nrp.formats.trace import Trace
from nrp.formats.trace_reader import load_trace

__all__ = ["trace_poses", "trace_timeline"]


def _read(data: Any) -> Trace:
    return load_trace(data, source="trace")


def _role_text(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def trace_timeline(data: Any) -> dict[str, Any]:
    """The trace's objects, agents, states and actions (module docs)."""
    trace = _read(data)
    duration = trace.duration
    actions = []
    for segment in timeline(trace):
        initial, runtime, terminal = situation_sets(trace, segment)
        actions.append({"id": segment.local, "type": curie(segment.type_iri) if segment.type_iri else None,
                        "recorded": segment.trace_id is not None, "agent": segment.agent,
                        "objects": list(segment.objects), "start": segment.start, "end": segment.end,
                        "initial": initial, "runtime": runtime, "terminal": terminal})
    return {
        "trace_id": trace.id, "description": trace.description, "environment": trace.environment,
        "task": curie(trace.task) if trace.task else None, "duration": duration,
        "agents": [{"id": a.id, "type": curie(a.type_iri),
                    "parts": [{"id": p.id, "type": curie(p.type_iri), "frame": p.frame} for p in a.parts]}
                   for a in trace.agents],
        "objects": [{"id": o.id, "type": curie(o.type_iri), "frame": o.frame,
                     "size": list(o.size) if o.size else None,
                     "features": [{"id": f.id, "type": curie(f.type_iri)} for f in o.features]}
                    for o in trace.objects],
        "states": [{"id": s.id, "type": s.type, "roles": {k: _role_text(v) for k, v in s.roles.items()},
                    "start": s.start, "end": s.end, "until": duration if s.end is None else s.end}
                   for s in trace.states],
        "actions": actions,
    }


def trace_poses(data: Any, max_samples: int = 300) -> dict[str, Any]:
    """The tracked positions (m) of every TF frame over time (s), each track thinned to at most
    ``max_samples`` evenly spaced samples (first and last kept), and whether the frame moved
    more than 1 mm; ``of`` is the object or agent part whose frame it is."""
    trace = _read(data)
    owners = {o.frame: o.id for o in trace.objects}
    owners.update({p.frame: p.id for a in trace.agents for p in a.parts})
    tracks = []
    for frame, track in trace.tf.items():
        n = len(track.t)
        index = np.unique(np.linspace(0, n - 1, min(n, max(2, max_samples))).round().astype(int)) if n else []
        xyz = track.pose[index, :3]
        moved = bool(n and np.ptp(track.pose[:, :3], axis=0).max() > 1e-3)
        tracks.append({"frame": frame, "of": owners.get(frame), "samples": n, "moved": moved,
                       "t": np.round(track.t[index], 5).tolist(),
                       **{axis: np.round(xyz[:, k], 5).tolist() for k, axis in enumerate("xyz")}})
    return {"trace_id": trace.id, "duration": trace.duration, "tracks": tracks}
