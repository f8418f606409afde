"""The checks of a demonstration trace (``nrp-trace/1``), the spec's and the choices it leaves open.

:func:`check_trace` takes parsed JSON and builds the :class:`~nrp.formats.trace.Trace`, or
raises the first :class:`~nrp.formats.trace.TraceError`. Checks run in this order: the JSON
Schema ``formats/schemas/nrp-trace-1.schema.json`` (errors in document order, an unknown
``format`` first), lone surrogates in strings, then the semantic checks: prefix
declarations, unique ids, and each top-level entry in the order ``recorded_at``,
``task``, ``agents``, ``objects``, ``states``, ``actions``, ``tf``, ``wrench``. Every
check is linear in the size of the document, however many keys or errors it has.

>>> check_trace({"format": "nrp-trace/2"}, "demo.json")
Traceback (most recent call last):
    ...
nrp.formats.trace.TraceError: demo.json: format: unknown format 'nrp-trace/2' (expected 'nrp-trace/1')

Choices the spec leaves open:

- Unknown keys are rejected everywhere, so that a misspelt optional key (``"frmae"``,
  ``"edn"``) cannot silently change the meaning of a trace.
- A type is ``prefix:name`` (standard prefix or one declared in ``prefixes``; the
  standard ones cannot be redefined), a full IRI in angle brackets ``<scheme:...>``, or
  a bare ``http://`` / ``https://`` IRI.
- ``end`` may be absent, which means the same as ``null``; an action's ``objects`` is
  required (possibly empty).
- References: a grasp's ``object`` is an object and its ``gripper`` an agent part; the
  other state roles name an agent, agent part, object or feature; an action's ``agent``
  is an agent and its ``objects`` are objects or features.
- ``known_class`` is called once per distinct type IRI of a trace; exceptions it raises
  propagate unchanged.
- Only the trace ``id`` has a pattern (the spec's). The ids of agents, parts, objects,
  features, states and actions and the frame names may be any strings, empty or with
  spaces, quotes, control characters or any Unicode (``SM_HealingSalve (7)``); only a
  lone surrogate (``"\\ud800"``, not a character) is refused. Prefix IRIs and type IRIs
  hold no spaces, control characters or ``<>"{}|\\^`` (they are IRIs).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Iterable, Iterator, Mapping
from datetime import datetime
from itertools import chain
from typing import Any, NoReturn

import numpy as np
from jsonschema.validators import extend, validator_for

from nrp.formats.json_text import JsonPath, json_place, show
from nrp.formats.schema_messages import finite, first_error
from nrp.formats.trace import (QUATERNION_TOLERANCE, SCHEMA, STANDARD_PREFIXES, Action, Agent, Feature, KnownClass,
                               Object, Part, State, Trace, TraceError, Track, WrenchTrack)

__all__ = ["check_trace"]


def check_trace(data: Any, source: str = "<dict>", known_class: KnownClass | None = None) -> Trace:
    """The :class:`Trace` of parsed JSON ``data``, checked; raises :class:`TraceError`."""
    _check_schema(data, source)
    _check_unicode(data, source)
    return _Loader(data, source, known_class).trace()


def _compile_validator(schema: Mapping[str, Any]) -> Any:
    """A validator for ``schema`` with finite numbers only and no per-sample checks.

    The samples of the tf and wrench arrays are checked by :meth:`_Loader.samples` with
    numpy, with the same rules: jsonschema takes some 200 ms on a 10 s, 30 Hz, 5-frame
    trace where numpy takes under 1 ms.
    """
    runtime = copy.deepcopy(dict(schema))
    for name in ("times", "poses", "wrenches"):
        del runtime["$defs"][name]["items"]
    base = validator_for(runtime)
    checker = base.TYPE_CHECKER.redefine(
        "number", lambda checker, value: base.TYPE_CHECKER.is_type(value, "number") and finite(value)
    )
    return extend(base, type_checker=checker)(runtime)


_VALIDATOR = _compile_validator(SCHEMA)


def _check_schema(data: Any, source: str) -> None:
    if error := first_error(_VALIDATOR, data, first=("format",)):
        raise TraceError(*error, source)


_SURROGATE = re.compile(r"[\ud800-\udfff]")
_SAMPLE_KEYS = frozenset({"t", "pose", "wrench"})  # under tf/wrench: numbers, checked by samples()


def _check_unicode(data: Any, source: str) -> None:
    """Refuse a key or string that holds a lone surrogate (JSON's ``"\\ud800"``): it is not
    a character, so no UTF-8 text, IRI or Prolog atom can hold it."""
    stack: list[tuple[JsonPath, Any]] = [((), data)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, str):
            if bad := _SURROGATE.search(node):
                raise TraceError(json_place(path), _surrogate_message(bad, "string"), source)
        elif isinstance(node, dict):
            for key in node:
                if bad := _SURROGATE.search(key):
                    raise TraceError(json_place((*path, key)), _surrogate_message(bad, "key"), source)
            track = len(path) == 2 and path[0] in ("tf", "wrench")  # its samples are numbers
            stack.extend(((*path, key), value) for key, value in reversed(node.items())
                         if not (track and key in _SAMPLE_KEYS))
        elif isinstance(node, list):
            stack.extend(((*path, i), value) for i, value in reversed(list(enumerate(node))))


def _surrogate_message(match: re.Match, what: str) -> str:
    return f"not valid Unicode: the {what} holds a lone surrogate U+{ord(match[0]):04X} at character {match.start()}"


# --------------------------------------------------------------------------- semantics

_NUMBER_TYPES = frozenset({int, float})
_IRI_CHARS = r'[^\s\x00-\x1f\x7f-\x9f<>"{}|\\^`]+'  # as the schema's prefix IRI
_BRACKETED_IRI = re.compile(rf"<([A-Za-z][A-Za-z0-9+.-]*:{_IRI_CHARS})>")
_HTTP_IRI = re.compile(rf"https?://{_IRI_CHARS}")
_CURIE = re.compile(rf"([A-Za-z_][A-Za-z0-9_.-]*):({_IRI_CHARS})")

_KIND_NAMES = {
    "agent": "an agent", "part": "an agent part", "object": "an object",
    "feature": "a feature", "state": "a state", "action": "an action",
}
Kinds = tuple[frozenset[str], str]  # the kinds of thing a reference may name, in words
_ANY_THING: Kinds = (
    frozenset({"agent", "part", "object", "feature"}),
    "an agent, agent part, object or feature",
)
_OBJECT: Kinds = (frozenset({"object"}), "an object")
_ROLES: dict[str, dict[str, Kinds]] = {
    "contact": {"objects": _ANY_THING},
    "support": {"supported": _ANY_THING, "supporter": _ANY_THING},
    "grasp": {"object": _OBJECT, "gripper": (frozenset({"part"}), "an agent part")},
    "containment": {"contained": _ANY_THING, "container": _ANY_THING},
}
_ACTION_AGENT: Kinds = (frozenset({"agent"}), "an agent")
_ACTION_OBJECT: Kinds = (frozenset({"object", "feature"}), "an object or feature")


def _identified(data: dict[str, Any]) -> Iterator[tuple[JsonPath, str, dict[str, Any]]]:
    """Every ``(path, kind, entry)`` that has an id, in document order."""
    for i, agent in enumerate(data["agents"]):
        yield ("agents", i), "agent", agent
        for j, part in enumerate(agent.get("parts", [])):
            yield ("agents", i, "parts", j), "part", part
    for i, obj in enumerate(data["objects"]):
        yield ("objects", i), "object", obj
        for j, feature in enumerate(obj.get("features", [])):
            yield ("objects", i, "features", j), "feature", feature
    for key, kind in (("states", "state"), ("actions", "action")):
        for i, entry in enumerate(data.get(key, [])):
            yield (key, i), kind, entry


def _only_numbers(rows: list[Any], width: int | None) -> bool:
    values = rows if width is None else chain.from_iterable(rows)
    return set(map(type, values)) <= _NUMBER_TYPES


def _bad_samples(rows: list[Any], width: int | None) -> Iterator[tuple[JsonPath, str]]:
    """``(index, message)`` for each bad sample of ``rows``, in order (the slow path)."""
    for i, row in enumerate(rows):
        if width is None:
            cells: Iterable[tuple[JsonPath, Any]] = [((i,), row)]
        elif not isinstance(row, list | tuple) or len(row) != width:
            yield (i,), f"expected {width} numbers, got {show(row)}"
            continue
        else:
            cells = (((i, j), value) for j, value in enumerate(row))
        for index, value in cells:
            if type(value) not in _NUMBER_TYPES:
                yield index, f"expected a number, got {show(value)}"
            elif not finite(value):
                yield index, f"non-finite number {show(value)}"


def _normalise_quaternions(poses: np.ndarray) -> tuple[int, float] | None:
    """Normalise the quaternions of ``poses`` (N, 7) in place.

    Returns ``(index, norm)`` of the first quaternion off 1 by more than
    :data:`QUATERNION_TOLERANCE` instead, leaving ``poses`` unusable.
    """
    quaternions = poses[:, 3:]
    norms = np.sqrt(np.einsum("ij,ij->i", quaternions, quaternions))
    off = np.flatnonzero(np.abs(norms - 1.0) > QUATERNION_TOLERANCE)
    if off.size:
        return int(off[0]), float(norms[off[0]])
    quaternions /= norms[:, None]
    return None


def _norm_message(norm: float) -> str:
    return f"quaternion norm {norm:.6g} is off 1 by more than {QUATERNION_TOLERANCE:g}"


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


class _Loader:
    """Semantic checks of a schema-valid document, building the :class:`Trace`."""

    def __init__(self, data: dict[str, Any], source: str, known_class: KnownClass | None) -> None:
        self.data = data
        self.source = source
        self.known_class = known_class
        self.known: dict[str, bool] = {}
        self.prefixes = dict(STANDARD_PREFIXES)
        self.kinds: dict[str, str] = {}  # id -> "agent", "part", ...

    def fail(self, path: JsonPath, message: str) -> NoReturn:
        raise TraceError(json_place(path), message, self.source)

    def trace(self) -> Trace:
        data = self.data
        self.declare_prefixes()
        self.declare_ids()
        return Trace(
            id=data["id"],
            description=data.get("description"),
            recorded_at=self.timestamp(),
            environment=data.get("environment"),
            task=self.type_iri(("task",), data["task"]) if "task" in data else None,
            prefixes=self.prefixes,
            agents=[self.agent(("agents", i), entry) for i, entry in enumerate(data["agents"])],
            objects=[self.object(("objects", i), entry) for i, entry in enumerate(data["objects"])],
            states=[self.state(("states", i), entry) for i, entry in enumerate(data["states"])],
            actions=[self.action(("actions", i), entry) for i, entry in enumerate(data.get("actions", []))],
            tf={frame: self.pose_track(frame, entry) for frame, entry in data["tf"].items()},
            wrench={
                frame: self.wrench_track(frame, entry) for frame, entry in data.get("wrench", {}).items()
            },
        )

    def declare_prefixes(self) -> None:
        for name, iri in self.data.get("prefixes", {}).items():
            standard = STANDARD_PREFIXES.get(name, iri)
            if standard != iri:
                message = f"standard prefix {name!r} cannot be redefined (it is <{standard}>)"
                self.fail(("prefixes", name), message)
            self.prefixes[name] = iri

    def declare_ids(self) -> None:
        for path, kind, entry in _identified(self.data):
            id = entry["id"]
            if id in self.kinds:
                first = _KIND_NAMES[self.kinds[id]]
                self.fail((*path, "id"), f"duplicate id {id!r} (already the id of {first})")
            self.kinds[id] = kind

    def timestamp(self) -> datetime | None:
        text = self.data.get("recorded_at")
        if text is None:
            return None
        try:
            return datetime.fromisoformat(text)
        except ValueError:
            self.fail(("recorded_at",), f"invalid ISO 8601 timestamp {text!r}")

    def type_iri(self, path: JsonPath, curie: str) -> str:
        iri = self.expand(path, curie)
        if self.known_class is not None:
            if iri not in self.known:
                self.known[iri] = bool(self.known_class(iri))
            if not self.known[iri]:
                self.fail(path, f"unknown type {curie!r} (<{iri}>)")
        return iri

    def expand(self, path: JsonPath, curie: str) -> str:
        if bracketed := _BRACKETED_IRI.fullmatch(curie):
            return bracketed[1]
        if _HTTP_IRI.fullmatch(curie):
            return curie
        match = _CURIE.fullmatch(curie)
        if match is None:
            self.fail(path, f"{curie!r} is neither a CURIE (prefix:name) nor an IRI (<...> or http(s)://...)")
        prefix, name = match.groups()
        if prefix not in self.prefixes:
            self.fail(path, f"undeclared prefix {prefix!r} in {curie!r}")
        return self.prefixes[prefix] + name

    def frame(self, path: JsonPath, entry: dict[str, Any]) -> str:
        if "frame" in entry:
            if entry["frame"] not in self.data["tf"]:
                self.fail((*path, "frame"), f"no tf entry for frame {entry['frame']!r}")
            return entry["frame"]
        if entry["id"] not in self.data["tf"]:
            self.fail((*path, "id"), f"no tf entry for frame {entry['id']!r} (the frame defaults to the id)")
        return entry["id"]

    def reference(self, path: JsonPath, id: str, kinds: Kinds) -> str:
        allowed, description = kinds
        kind = self.kinds.get(id)
        if kind is None:
            self.fail(path, f"unknown id {id!r}")
        if kind not in allowed:
            self.fail(path, f"{id!r} is {_KIND_NAMES[kind]}, expected {description}")
        return id

    def interval(self, path: JsonPath, entry: dict[str, Any]) -> tuple[float, float | None]:
        start, end = entry["start"], entry.get("end")
        if end is None:
            return float(start), None
        if end < start:
            self.fail((*path, "end"), f"end {end} is before start {start}")
        return float(start), float(end)

    def agent(self, path: JsonPath, entry: dict[str, Any]) -> Agent:
        return Agent(
            entry["id"],
            self.type_iri((*path, "type"), entry["type"]),
            [self.part((*path, "parts", j), part) for j, part in enumerate(entry.get("parts", []))],
        )

    def part(self, path: JsonPath, entry: dict[str, Any]) -> Part:
        return Part(entry["id"], self.type_iri((*path, "type"), entry["type"]), self.frame(path, entry))

    def object(self, path: JsonPath, entry: dict[str, Any]) -> Object:
        return Object(
            entry["id"],
            self.type_iri((*path, "type"), entry["type"]),
            self.frame(path, entry),
            tuple(map(float, entry["size"])) if "size" in entry else None,
            [self.feature((*path, "features", j), f) for j, f in enumerate(entry.get("features", []))],
        )

    def feature(self, path: JsonPath, entry: dict[str, Any]) -> Feature:
        type_iri = self.type_iri((*path, "type"), entry["type"])
        pose = np.array([entry["pose"]], dtype=np.float64)
        if bad := _normalise_quaternions(pose):
            self.fail((*path, "pose"), _norm_message(bad[1]))
        return Feature(entry["id"], type_iri, tuple(pose[0].tolist()))

    def state(self, path: JsonPath, entry: dict[str, Any]) -> State:
        roles: dict[str, str | tuple[str, str]] = {}
        for key, kinds in _ROLES[entry["type"]].items():
            if key == "objects":
                first, second = entry[key]
                roles[key] = (
                    self.reference((*path, key, 0), first, kinds),
                    self.reference((*path, key, 1), second, kinds),
                )
            else:
                roles[key] = self.reference((*path, key), entry[key], kinds)
        return State(entry["id"], entry["type"], roles, *self.interval(path, entry))

    def action(self, path: JsonPath, entry: dict[str, Any]) -> Action:
        return Action(
            entry["id"],
            self.type_iri((*path, "type"), entry["type"]) if "type" in entry else None,
            self.reference((*path, "agent"), entry["agent"], _ACTION_AGENT),
            tuple(
                self.reference((*path, "objects", k), id, _ACTION_OBJECT)
                for k, id in enumerate(entry["objects"])
            ),
            *self.interval(path, entry),
        )

    def samples(self, path: JsonPath, rows: list[Any], width: int | None) -> np.ndarray:
        """``rows`` (numbers, or rows of ``width`` numbers) as a float64 array, converted in bulk."""
        shape = (len(rows),) if width is None else (len(rows), width)
        try:
            array = np.array(rows, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            array = None
        # numpy also converts booleans, None and numeric strings: check the Python types too
        if (
            array is None
            or array.shape != shape
            or not _only_numbers(rows, width)
            or not np.isfinite(array).all()
        ):
            index, message = next(_bad_samples(rows, width))
            self.fail((*path, *index), message)
        return array

    def times(self, path: JsonPath, rows: list[Any]) -> np.ndarray:
        t = self.samples(path, rows, None)
        if (negative := np.flatnonzero(t < 0)).size:
            self.fail((*path, int(negative[0])), f"negative time {t[negative[0]]}")
        if (step := np.flatnonzero(np.diff(t) <= 0)).size:
            i = int(step[0]) + 1
            self.fail((*path, i), f"t is not strictly increasing: {t[i]} after {t[i - 1]}")
        return t

    def track(
        self, path: JsonPath, entry: dict[str, Any], key: str, width: int
    ) -> tuple[np.ndarray, np.ndarray]:
        t = self.times((*path, "t"), entry["t"])
        values = self.samples((*path, key), entry[key], width)
        if len(values) != len(t):
            self.fail(path, f"t has {len(t)} samples but {key} has {len(values)}")
        return t, values

    def pose_track(self, frame: str, entry: dict[str, Any]) -> Track:
        t, pose = self.track(("tf", frame), entry, "pose", 7)
        if bad := _normalise_quaternions(pose):
            self.fail(("tf", frame, "pose", bad[0]), _norm_message(bad[1]))
        return Track(_read_only(t), _read_only(pose))

    def wrench_track(self, frame: str, entry: dict[str, Any]) -> WrenchTrack:
        t, wrench = self.track(("wrench", frame), entry, "wrench", 6)
        return WrenchTrack(_read_only(t), _read_only(wrench))
