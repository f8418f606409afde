"""Demonstration traces (``nrp-trace/1``): the model a trace reader builds.

A trace is what a demonstration recorder (VR engine, motion capture, simulator) writes
after segmenting one episode into force-dynamic states; the contract is
``spec/demonstration-trace.md``. :mod:`nrp.formats.trace_reader` reads one
(:func:`~nrp.formats.trace_reader.read_trace`) and :mod:`nrp.formats.trace_checks` holds the
checks; what they build is a :class:`Trace`, every type CURIE expanded to a full IRI:

>>> from nrp.formats.trace_reader import read_trace
>>> trace = read_trace("tests/data/traces/valid_hang.json")
>>> trace.objects[0].type_iri
'http://w3id.org/nrp/shop#HangingDummy'
>>> trace.tf[trace.frame_of("HangingDummy_0")].pose.shape
(4, 7)

Every rejection is a :class:`TraceError` naming the file, the place and the problem::

    demo.json: states[3].supporter: unknown id 'Basket_9'
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np

from nrp.formats.errors import InputError
from nrp.formats.namespaces import STANDARD_PREFIXES

__all__ = ["FORMAT", "QUATERNION_TOLERANCE", "SCHEMA", "STANDARD_PREFIXES", "Action", "Agent", "Feature",
           "KnownClass", "Object", "Part", "State", "Trace", "TraceError", "Track", "WrenchTrack"]

FORMAT = "nrp-trace/1"
#: How far a quaternion's norm may be off 1 (within it, quaternions are normalised).
QUATERNION_TOLERANCE = 1e-3
SCHEMA: Mapping[str, Any] = json.loads(
    (Path(__file__).parent / "schemas" / "nrp-trace-1.schema.json").read_text("utf-8")
)

#: A callback telling whether the knowledge base knows a class IRI.
KnownClass = Callable[[str], bool]


class TraceError(InputError):
    """A rejected trace: ``str()`` is ``"<source>: <place>: <message>"``.

    ``place`` is a path into the document such as ``"states[3].supporter"``, a
    ``"line L column C"`` for malformed JSON, or ``""`` for the whole file.
    """

    def __init__(self, place: str = "", message: str = "", source: str | None = "<dict>",
                 line: int | None = None, column: int | None = None) -> None:
        super().__init__(place, message, source, line, column)


@dataclass(frozen=True, slots=True)
class Part:
    """A part of an agent (hand, gripper) whose pose is the tf entry ``frame``."""

    id: str
    type_iri: str
    frame: str


@dataclass(frozen=True, slots=True)
class Agent:
    """Someone who acts in the demonstration (a person, a robot)."""

    id: str
    type_iri: str
    parts: list[Part]


@dataclass(frozen=True, slots=True)
class Feature:
    """A relevant part of an object (hole, tip, grasp point).

    ``pose`` is ``(x, y, z, qx, qy, qz, qw)`` in the object's frame, quaternion normalised.
    """

    id: str
    type_iri: str
    pose: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Object:
    """A thing in the scene; ``size`` is its bounding box in its own frame, if known."""

    id: str
    type_iri: str
    frame: str
    size: tuple[float, float, float] | None
    features: list[Feature]


@dataclass(frozen=True, slots=True)
class State:
    """A relation that held from ``start`` to ``end`` (``None``: until the end).

    ``type`` is ``contact``, ``support``, ``grasp`` or ``containment``; ``roles`` maps
    each role key to an id, e.g. ``{"supported": "Box_0", "supporter": "Table_0"}``,
    except ``contact``, whose ``"objects"`` is a pair of ids.
    """

    id: str
    type: str
    roles: dict[str, str | tuple[str, str]]
    start: float
    end: float | None


@dataclass(frozen=True, slots=True)
class Action:
    """An action segmented by the recorder; ``type_iri`` is ``None`` for an anonymous one."""

    id: str
    type_iri: str | None
    agent: str
    objects: tuple[str, ...]
    start: float
    end: float | None


@dataclass(frozen=True, slots=True, eq=False)
class Track:
    """Timed poses of a frame: ``t`` (N,) and ``pose`` (N, 7), read-only float64.

    Rows of ``pose`` are ``[x, y, z, qx, qy, qz, qw]`` with unit quaternions.
    """

    t: np.ndarray
    pose: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class WrenchTrack:
    """Timed wrenches of a frame: ``t`` (N,) and ``wrench`` (N, 6) ``[f, torque]``."""

    t: np.ndarray
    wrench: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class Trace:
    """One validated demonstration; all type CURIEs are expanded to full IRIs.

    >>> from nrp.formats.trace_reader import read_trace
    >>> trace = read_trace("tests/data/traces/valid_hang.json")
    >>> [s.type for s in trace.states if s.roles.get("supported") == "HangingDummy_0"]
    ['support', 'support', 'support']
    >>> trace.duration
    3.0
    """

    id: str
    description: str | None
    recorded_at: datetime | None
    environment: str | None
    task: str | None
    prefixes: dict[str, str]
    agents: list[Agent]
    objects: list[Object]
    states: list[State]
    actions: list[Action]
    tf: dict[str, Track]
    wrench: dict[str, WrenchTrack]

    @property
    def duration(self) -> float:
        """The latest time in the trace: last tf or wrench sample, or state or action bound."""
        times = [track.t[-1] for track in chain(self.tf.values(), self.wrench.values())]
        times += [
            time
            for item in chain(self.states, self.actions)
            for time in (item.start, item.end)
            if time is not None
        ]
        return float(max(times, default=0.0))

    def frame_of(self, id: str) -> str:
        """The tf frame of the agent part or object ``id``.

        >>> from nrp.formats.trace_reader import read_trace
        >>> read_trace("tests/data/traces/valid_hang.json").frame_of("Avatar_0_RightHand")
        'right_hand'
        """
        for agent in self.agents:
            for part in agent.parts:
                if part.id == id:
                    return part.frame
        for obj in self.objects:
            if obj.id == id:
                return obj.frame
        raise KeyError(f"{id!r} is not an agent part or object of trace {self.id!r}")
