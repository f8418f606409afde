"""Reader for demonstration traces in the ``nrp-trace/1`` format.

A trace is what a demonstration recorder (VR engine, motion capture, simulator) writes
after segmenting one episode into force-dynamic states; the contract is
``spec/demonstration-trace.md``. Read one file, or several without stopping on a bad one:

>>> from nrp.synth.trace import read_trace, read_traces, TraceError
>>> trace = read_trace("tests/data/traces/valid_hang.json")
>>> trace.objects[0].type_iri
'http://w3id.org/nrp/shop#HangingDummy'
>>> trace.tf[trace.frame_of("HangingDummy_0")].pose.shape
(4, 7)
>>> traces, errors = read_traces(["a.json", "b.json.gz"])   # doctest: +SKIP

Data that is already parsed goes through :func:`load_trace`; pass ``known_class`` to
reject types the knowledge base does not know:

>>> load_trace(data, source="upload", known_class=kb.is_class)  # doctest: +SKIP

Every rejection is a :class:`TraceError` naming the file, the place and the problem::

    demo.json: states[3].supporter: unknown id 'Basket_9'

Only the first error is reported. Checks run in this order: JSON syntax (line and
column; also NaN / Infinity, integers too long for Python to convert and nesting deeper
than :data:`MAX_DEPTH`), duplicate keys in a JSON object, the JSON Schema
``synth/schemas/nrp-trace-1.schema.json`` (errors in document order, an unknown
``format`` first), lone surrogates in strings, then the semantic checks: prefix
declarations, unique ids, and each top-level entry in the order ``recorded_at``,
``task``, ``agents``, ``objects``, ``states``, ``actions``, ``tf``, ``wrench``. Every
check is linear in the size of the document, however many keys or errors it has.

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
import gzip
import json
import math
import re
import sys
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import datetime
from itertools import chain
from pathlib import Path
from types import MappingProxyType
from typing import Any, NoReturn

import numpy as np
from jsonschema import ValidationError
from jsonschema.validators import extend, validator_for

__all__ = [
    "FORMAT",
    "MAX_DEPTH",
    "QUATERNION_TOLERANCE",
    "SCHEMA",
    "STANDARD_PREFIXES",
    "Action",
    "Agent",
    "Feature",
    "Object",
    "Part",
    "State",
    "Trace",
    "TraceError",
    "Track",
    "WrenchTrack",
    "load_trace",
    "parse_json",
    "read_trace",
    "read_traces",
]

FORMAT = "nrp-trace/1"
QUATERNION_TOLERANCE = 1e-3
STANDARD_PREFIXES: Mapping[str, str] = MappingProxyType({
    "soma": "http://www.ease-crc.org/ont/SOMA.owl#",
    "dul": "http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#",
    "nrp": "http://w3id.org/nrp/robot#",
    "shop": "http://w3id.org/nrp/shop#",
})
SCHEMA: Mapping[str, Any] = json.loads(
    (Path(__file__).parent / "schemas" / "nrp-trace-1.schema.json").read_text("utf-8")
)

KnownClass = Callable[[str], bool]
JsonPath = tuple[str | int, ...]


# --------------------------------------------------------------------------- model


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


class TraceError(Exception):
    """A rejected trace: ``str()`` is ``"<source>: <place>: <message>"``.

    ``place`` is a path into the document such as ``"states[3].supporter"``, a
    ``"line L column C"`` for malformed JSON, or ``""`` for the whole file.
    """

    def __init__(self, place: str, message: str, source: str = "<dict>") -> None:
        super().__init__(place, message, source)
        self.place = place
        self.message = message
        self.source = source

    def __str__(self) -> str:
        return ": ".join(part for part in (self.source, self.place, self.message) if part)


# --------------------------------------------------------------------------- reading


def read_trace(path: str | Path, known_class: KnownClass | None = None) -> Trace:
    """Read and validate the trace file ``path`` (``.json`` or ``.json.gz``).

    >>> read_trace("demo.json", known_class=lambda iri: iri in kb_classes)  # doctest: +SKIP

    Raises :class:`TraceError` for an unreadable file or an invalid trace.
    """
    path = Path(path)
    source = str(path)
    return load_trace(parse_json(_read_text(path), source), source, known_class)


def load_trace(
    data: Any, source: str = "<dict>", known_class: KnownClass | None = None
) -> Trace:
    """Validate already-parsed JSON ``data`` (dicts, lists, str, int, float, None).

    >>> load_trace(json.loads(text), source="upload.json")  # doctest: +SKIP

    ``source`` names the data in error messages. Raises :class:`TraceError`.
    """
    _check_schema(data, source)
    _check_unicode(data, source)
    return _Loader(data, source, known_class).trace()


def read_traces(
    paths: Iterable[str | Path], known_class: KnownClass | None = None
) -> tuple[list[Trace], list[TraceError]]:
    """Read every file of ``paths``; return the good traces and the errors, in order.

    A trace whose ``id`` was already read from an earlier file is an error.

    >>> traces, errors = read_traces(sorted(Path("demos").glob("*.json*")))  # doctest: +SKIP
    """
    traces: list[Trace] = []
    errors: list[TraceError] = []
    first_source: dict[str, str] = {}
    for path in paths:
        try:
            trace = read_trace(path, known_class)
        except TraceError as error:
            errors.append(error)
            continue
        if trace.id in first_source:
            message = f"duplicate trace id {trace.id!r} (already read from {first_source[trace.id]})"
            errors.append(TraceError("id", message, str(path)))
        else:
            first_source[trace.id] = str(path)
            traces.append(trace)
    return traces, errors


def _read_text(path: Path) -> str:
    source = str(path)
    if path.name.endswith(".json.gz"):
        opener = gzip.open
    elif path.name.endswith(".json"):
        opener = open
    else:
        raise TraceError("", "expected a .json or .json.gz file", source)
    try:
        with opener(path, "rb") as file:
            raw = file.read()
    except (OSError, EOFError, zlib.error) as exc:
        raise TraceError("", f"cannot read: {getattr(exc, 'strerror', None) or exc}", source) from exc
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TraceError(f"byte {exc.start}", "not valid UTF-8", source) from exc


class _NonFiniteConstant(Exception):
    """``NaN``, ``Infinity`` or ``-Infinity``, which Python's json accepts but JSON does not."""


def _reject_constant(name: str) -> NoReturn:
    raise _NonFiniteConstant(name)


#: How deeply JSON arrays and objects may nest (a valid trace nests 5 deep: the
#: document, ``tf``, a frame, its ``pose`` array and a sample). Deeper documents are
#: refused while parsing, so no later step (schema, messages) recurses without bound.
MAX_DEPTH = 100

_STRING = r'"[^"\\]*(?:\\.[^"\\]*)*"'
_STRING_OR_CONSTANT = re.compile(rf'{_STRING}|(-?Infinity|NaN)')
_STRING_OR_BRACKET = re.compile(rf'{_STRING}|([\[{{])|[\]}}]')
_STRING_OR_NUMBER = re.compile(rf'{_STRING}|(-?\d+)(\.\d+)?([eE][-+]?\d+)?')
_JSON_STRING = re.compile(_STRING)
_NOT_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")


def parse_json(text: str, source: str) -> Any:
    """Parse JSON text as a trace reader does; ``source`` names the input.

    A :class:`TraceError` with the line and column for bad syntax (control characters
    in strings included), NaN / Infinity, an integer too long for Python to convert
    (``sys.get_int_max_str_digits()``, 4300 digits: far beyond any finite double) and
    nesting deeper than :data:`MAX_DEPTH`; with the path for a duplicate key in an object.
    """
    duplicates: dict[int, str] = {}  # id(JSON object) -> its first repeated key

    def make_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        obj = dict(pairs)
        if len(obj) < len(pairs):
            duplicates[id(obj)] = _first_repeated(key for key, _ in pairs)
        return obj

    try:
        data = json.loads(text, parse_constant=_reject_constant, object_pairs_hook=make_object)
    except json.JSONDecodeError as exc:
        place = f"line {exc.lineno} column {exc.colno}"
        raise TraceError(place, f"malformed JSON: {_decode_message(exc)}", source) from None
    except _NonFiniteConstant as exc:
        match = next(m for m in _STRING_OR_CONSTANT.finditer(text) if m[1])
        message = f"malformed JSON: non-finite number {exc} is not allowed"
        raise TraceError(_line_column(text, match.start()), message, source) from None
    except RecursionError:
        if (error := _depth_error(text, source)) is None:
            raise  # not from nesting: a genuine bug
        raise error from None
    except ValueError as exc:  # only int() raises another ValueError: too many digits
        raise _integer_error(text, source) or TraceError("", f"malformed JSON: {exc}", source) from None
    if error := _depth_error(text, source):
        raise error
    if duplicates:
        path = _path_of_duplicate(data, duplicates)
        raise TraceError(_place(path), f"duplicate key {path[-1]!r}", source)
    return data


def _first_repeated(keys: Iterable[str]) -> str:
    """The first key of ``keys`` that repeats an earlier one (there must be one)."""
    seen: set[str] = set()
    for key in keys:
        if key in seen:
            return key
        seen.add(key)
    raise ValueError("no repeated key")


def _decode_message(error: json.JSONDecodeError) -> str:
    """Python's message for a JSON syntax error, saying which control character is raw."""
    if error.msg == "Invalid control character at":
        code = ord(error.doc[error.pos])
        return f"control character U+{code:04X} in a string (JSON needs it escaped: \\u{code:04x})"
    return error.msg


def _line_column(text: str, index: int) -> str:
    """``"line L column C"`` of ``text[index]`` (both from 1)."""
    line = text.count("\n", 0, index) + 1
    return f"line {line} column {index - text.rfind(chr(10), 0, index)}"


def _max_depth(text: str) -> int:
    """How deeply the arrays and objects of the JSON ``text`` nest (brackets in strings aside)."""
    brackets = _JSON_STRING.sub('""', text).encode("utf-8").translate(None, _NOT_BRACKET)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets, dtype=np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1).astype(np.int32)
    return int(np.cumsum(steps).max())


def _depth_error(text: str, source: str) -> TraceError | None:
    """The error for ``text`` nesting deeper than :data:`MAX_DEPTH`, at the first bracket
    too deep; ``None`` if it does not."""
    if _max_depth(text) <= MAX_DEPTH:
        return None
    depth = 0
    for match in _STRING_OR_BRACKET.finditer(text):
        if match[1]:
            depth += 1
            if depth > MAX_DEPTH:
                message = f"JSON arrays and objects nested deeper than {MAX_DEPTH} levels"
                return TraceError(_line_column(text, match.start()), message, source)
        elif match[0] in "]}":
            depth -= 1
    return None


def _integer_error(text: str, source: str) -> TraceError | None:
    """The error for the first integer of ``text`` with more digits than Python converts."""
    limit = sys.get_int_max_str_digits()
    for match in _STRING_OR_NUMBER.finditer(text):
        digits = match[1] and len(match[1].lstrip("-"))
        if digits and digits > limit and not (match[2] or match[3]):
            message = f"number out of range: an integer of {digits} digits"
            return TraceError(_line_column(text, match.start()), message, source)
    return None


def _path_of_duplicate(data: Any, duplicates: dict[int, str]) -> JsonPath | None:
    """The path of the first repeated key in ``data``, depth first in document order."""
    stack: list[tuple[JsonPath, Any]] = [((), data)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, dict):
            if id(node) in duplicates:
                return (*path, duplicates[id(node)])
            children: list[tuple[str | int, Any]] = list(node.items())
        elif isinstance(node, list):
            children = list(enumerate(node))
        else:
            continue
        stack.extend(((*path, key), child) for key, child in reversed(children))
    return None


# --------------------------------------------------------------------------- schema


def _finite(value: int | float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        return False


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
        "number", lambda checker, value: base.TYPE_CHECKER.is_type(value, "number") and _finite(value)
    )
    return extend(base, type_checker=checker)(runtime)


_VALIDATOR = _compile_validator(SCHEMA)
_JSON_TYPES = {
    "object": "an object", "array": "an array", "string": "a string",
    "number": "a number", "boolean": "a boolean", "null": "null",
}


def _check_schema(data: Any, source: str) -> None:
    errors = [(_error_path(error), error) for error in _VALIDATOR.iter_errors(data)]
    if errors:
        position = _DocumentOrder(data).position
        path, error = min(errors, key=lambda item: (item[0][:1] != ("format",), position(item[0])))
        raise TraceError(_place(path), _schema_message(error), source)


def _unknown_keys(error: ValidationError) -> list[str]:
    return [key for key in error.instance if key not in error.schema.get("properties", {})]


def _error_path(error: ValidationError) -> JsonPath:
    path = tuple(error.absolute_path)
    if error.validator == "additionalProperties":
        return (*path, _unknown_keys(error)[0])
    return path


class _DocumentOrder:
    """Where paths into ``data`` are in document order; each object's keys are indexed once,
    so ordering many errors stays linear in their number."""

    def __init__(self, data: Any) -> None:
        self.data = data
        self.indices: dict[int, dict[str, int]] = {}  # id(JSON object) -> key -> its index

    def position(self, path: JsonPath) -> tuple[int, ...]:
        """The index of each step of ``path`` among its siblings."""
        node, position = self.data, []
        for key in path:
            if isinstance(node, dict):
                if (index := self.indices.get(id(node))) is None:
                    index = self.indices[id(node)] = {k: i for i, k in enumerate(node)}
                position.append(index[key])
            else:
                position.append(key)
            node = node[key]
        return tuple(position)


def _schema_message(error: ValidationError) -> str:
    """A short message for ``error``; a schema's ``title`` names its instance."""
    value, expected, title = error.instance, error.validator_value, error.schema.get("title")
    match error.validator:
        case "required":
            key = next(key for key in expected if key not in value)
            return f"missing required key {key!r}" + (f" for a {title}" if title else "")
        case "additionalProperties":
            return f"unknown key {_unknown_keys(error)[0]!r}"
        case "type" if type(value) in _NUMBER_TYPES and not _finite(value):
            return f"non-finite {title or 'number'} {_show(value)}"
        case "type":
            wanted = [expected] if isinstance(expected, str) else expected
            return f"expected {' or '.join(_JSON_TYPES[name] for name in wanted)}, got {_show(value)}"
        case "minimum":  # every minimum of the schema is 0
            return f"negative {title} {_show(value)}"
        case "const":
            return f"unknown {title} {_show(value)} (expected {_show(expected)})"
        case "enum":
            return f"unknown {title} {_show(value)} (expected one of {', '.join(expected)})"
        case "pattern":
            return f"invalid {title} {_show(value)}: {error.schema['description']}"
        case "minLength":
            return f"empty {title}"
        case "minItems":
            return f"expected at least {expected} entries, got {len(value)}"
        case "maxItems":
            return f"expected at most {expected} entries, got {len(value)}"
        case "uniqueItems":
            return f"entries must be distinct, got {_show(value)}"
        case "not":
            return f"{error.path[-1]!r} is a {title}"
        case _:
            return error.message


def _show(value: Any, limit: int = 40) -> str:
    """``value`` for a message: strings as Python literals like ids elsewhere, the rest as JSON."""
    text = repr(value) if isinstance(value, str) else json.dumps(value, default=repr)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_PLAIN_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


def _place(path: JsonPath) -> str:
    """``("tf", "Box_0", "pose", 17)`` -> ``"tf.Box_0.pose[17]"``; odd keys are quoted."""
    place = ""
    for key in path:
        if isinstance(key, int):
            place += f"[{key}]"
        elif _PLAIN_KEY.fullmatch(key):
            place += f".{key}" if place else key
        else:
            place += f"[{json.dumps(key)}]"
    return place


# --------------------------------------------------------------------------- text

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
                raise TraceError(_place(path), _surrogate_message(bad, "string"), source)
        elif isinstance(node, dict):
            for key in node:
                if bad := _SURROGATE.search(key):
                    raise TraceError(_place((*path, key)), _surrogate_message(bad, "key"), source)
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
            yield (i,), f"expected {width} numbers, got {_show(row)}"
            continue
        else:
            cells = (((i, j), value) for j, value in enumerate(row))
        for index, value in cells:
            if type(value) not in _NUMBER_TYPES:
                yield index, f"expected a number, got {_show(value)}"
            elif not _finite(value):
                yield index, f"non-finite number {_show(value)}"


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
        raise TraceError(_place(path), message, self.source)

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
