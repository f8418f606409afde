"""Skill-based source programs: the model, JSON (``nrp-program/1``) and a readable text form.

A program is a sequence of subprograms, one per task; a subprogram is a sequence of
parameterised skills (seed, section 2.3.2). Every parameter is a typed, unit-carrying
:class:`Param`, checked against the skill-type registry :data:`SKILL_TYPES`, whose numeric
domains are the box SPI optimises in. Parameters a skill omits take the registry default:

>>> from nrp.synth.program import NRP, Program, Skill, Subprogram, to_text, from_text
>>> approach = Skill("move_to_point", "approach", {"goal": (0.45, -0.2, 0.95, 1, 0, 0, 0)})
>>> approach.params["vel"]
Param(value=0.25, unit='m/s', kind='scalar')
>>> grasp = Skill("grasp", "grasp", {"width": 0.02})
>>> program = Program("demo", subprograms=[Subprogram("take_out", NRP + "TakingOutOf", skills=[approach, grasp])])
>>> print(to_text(program), end="")
# nrp-program/1
program demo:
<BLANKLINE>
    subprogram take_out(task_type=nrp:TakingOutOf):
        approach = move_to_point(goal=pose(0.45, -0.2, 0.95, 1, 0, 0, 0), vel=0.25 m/s, acc=0.5 m/s^2)
        grasp = grasp(width=0.02 m, force=20 N)
>>> from_text(to_text(program)) == program == Program.from_json(program.to_json())
True

SPI reads the parameters by path and writes optimised values back as a new program:

>>> program.parameters()["take_out/grasp.width"]
Param(value=0.02, unit='m', kind='scalar')
>>> faster = program.set_param("take_out/approach.vel", 0.4)
>>> diff(program, faster)
['take_out/approach.vel: 0.25 m/s -> 0.4 m/s']

Every rejection is a :class:`ProgramError` naming the place::

    subprograms[1].skills[2].params.vel: 0.9 m/s is outside [0.005, 0.1]   (JSON)
    hang.txt:63:17: hang/search.vel: 0.9 m/s is outside [0.005, 0.1]      (text)
    hang.txt:64:13: expected ')', got 'acc'

The text form (:func:`to_text`, :func:`from_text`) is Python-like::

    # nrp-program/1
    @provenance(task_type=nrp:HangingTask, actions=["a0"])
    program hang_dummy(scene="lab", robot="ur5e_2f85"):
        "Take the dummy out of the basket and hang it on the bar."

        subprogram hang(task_type=nrp:InsertHoleOntoPeg, task=<http://w3id.org/nrp/neem/d1#a2>):
            @provenance(trace_states=["st4"], note="stop when the tab touches the bar tip")
            contact = move_linear_relative_contact(direction=vec(0, 0, 1), max_distance=0.05 m, ...)

- ``program``, ``subprogram`` and ``name = skill_type(...)`` lines; indentation is for
  readers only, a statement may span lines inside brackets;
- values: ``pose(x, y, z, qx, qy, qz, qw)`` (metres, scalar-last quaternion),
  ``vec(x, y, z)`` with an optional unit, numbers with a unit (``0.25 m/s``, ``20 N``;
  none for dimensionless ones), ``True``/``False``, JSON string literals;
- IRIs as CURIEs (``soma:PickingUp``, prefixes :data:`PREFIXES`) or ``<full IRI>``;
- the optional ``"..."`` line after ``program`` is the description; an ``@provenance(...)``
  line belongs to the program, subprogram or skill below it;
- ``#`` comments are ignored (``# nrp-program/1`` on the first line is checked).
"""

from __future__ import annotations

import json
import math
import numbers
import re
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, NamedTuple

from jsonschema import ValidationError
from jsonschema.validators import validator_for

__all__ = [
    "DUL", "FORMAT", "KINDS", "NRP", "PREFIXES", "QUATERNION_TOLERANCE", "SCHEMA", "SHOP",
    "SKILL_TYPES", "SOMA", "UNITS",
    "Param", "ParamSpec", "Program", "ProgramError", "Provenance", "Skill", "SkillType",
    "Subprogram", "diff", "from_text", "to_text",
]

FORMAT = "nrp-program/1"
SOMA = "http://www.ease-crc.org/ont/SOMA.owl#"
DUL = "http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#"
NRP = "http://w3id.org/nrp/robot#"
SHOP = "http://w3id.org/nrp/shop#"
#: The prefixes of CURIEs in the text form.
PREFIXES: Mapping[str, str] = MappingProxyType({"soma": SOMA, "dul": DUL, "nrp": NRP, "shop": SHOP})
KINDS = ("pose", "vector3", "scalar", "int", "bool", "str", "path")
#: The units of scalars and vectors; ``""`` is dimensionless.
UNITS = ("", "m", "m/s", "m/s^2", "N", "Nm", "s", "rad")
#: How far a pose's quaternion norm may be from 1.
QUATERNION_TOLERANCE = 1e-3
SCHEMA: Mapping[str, Any] = json.loads(
    (Path(__file__).parent / "schemas" / "program-1.schema.json").read_text("utf-8")
)

Kind = Literal["pose", "vector3", "scalar", "int", "bool", "str", "path"]
Value = tuple[float, ...] | tuple[tuple[float, ...], ...] | float | int | bool | str

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_IRI = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:[^\s<>\"{}|\\^`]+\Z")
_CURIE_LOCAL = r"[A-Za-z0-9_][A-Za-z0-9_.-]*"
_PATH = re.compile(r"(\w+)/(\w+)\.(\w+)\Z", re.ASCII)
_INDENT = "    "
_WIDTH = 120


# --------------------------------------------------------------------------- errors


class ProgramError(ValueError):
    """An invalid program: ``[source[:line:column]: ][place: ]message``.

    >>> str(ProgramError("params.vel", "0.9 m/s is outside [0.005, 0.5]").within("skills[2]"))
    'skills[2].params.vel: 0.9 m/s is outside [0.005, 0.5]'
    """

    def __init__(self, place: str, message: str, source: str | None = None,
                 line: int | None = None, column: int | None = None) -> None:
        super().__init__(place, message, source, line, column)
        self.place, self.message = place, message
        self.source, self.line, self.column = source, line, column

    def __str__(self) -> str:
        where = ":".join(str(part) for part in (self.source, self.line, self.column) if part is not None)
        return ": ".join(part for part in (where, self.place, self.message) if part)

    def within(self, prefix: str) -> ProgramError:
        """The same error one level up: its place prefixed with ``prefix``."""
        separator = "" if not self.place or self.place.startswith("[") else "."
        place = prefix + (separator + self.place if self.place else "")
        return ProgramError(place, self.message, self.source, self.line, self.column)

    def located(self, source: str | None, line: int | None = None, column: int | None = None) -> ProgramError:
        """The same error in file ``source``, at ``line`` and ``column`` if given."""
        return ProgramError(self.place, self.message, source, line, column)


@contextmanager
def _at(prefix: str) -> Iterator[None]:
    """Prefix the place of a :class:`ProgramError` raised in the block with ``prefix``."""
    try:
        yield
    except ProgramError as error:
        raise error.within(prefix) from None


def _param_path(sub: str, skill: str, place: str) -> str:
    """``hang/search.vel`` for the place ``params.vel`` of a skill error."""
    return f"{sub}/{skill}.{place.removeprefix('params.')}"


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_name(name: Any, place: str) -> None:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ProgramError(place, f"invalid name {_show(name)}: expected a letter or _, then letters, digits or _")


def _check_iri(iri: Any, place: str) -> None:
    if not isinstance(iri, str) or not _IRI.match(iri):
        raise ProgramError(place, f"expected an absolute IRI (scheme:...), got {_show(iri)}")


def _check_str(value: Any, place: str) -> None:
    if not isinstance(value, str):
        raise ProgramError(place, f"expected a string, got {_show(value)}")


def _check_instance(value: Any, cls: type, place: str) -> None:
    if not isinstance(value, cls):
        raise ProgramError(place, f"expected a {cls.__name__}, got {type(value).__name__}")


def _unique(names: Iterable[str], what: str, place: str) -> None:
    seen: set[str] = set()
    for index, name in enumerate(names):
        if name in seen:
            raise ProgramError(f"{place}[{index}].name", f"duplicate {what} name {name!r}")
        seen.add(name)


# --------------------------------------------------------------------------- parameters


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _finite(value: Any) -> bool:
    try:
        return _is_real(value) and math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        return False


def _floats(value: Any, count: int, what: str) -> tuple[float, ...]:
    items = None if isinstance(value, (str, bytes)) or not isinstance(value, Iterable) else list(value)
    if items is None or len(items) != count or not all(map(_finite, items)):
        raise ProgramError("", f"expected {what}: {count} finite numbers, got {_show(value)}")
    return tuple(float(item) for item in items)


def _pose(value: Any, unit: str) -> tuple[float, ...]:
    pose = _floats(value, 7, "a pose [x, y, z, qx, qy, qz, qw]")
    if unit != "m":
        raise ProgramError("", f"a pose's position is in 'm', got unit {unit!r}")
    norm = math.hypot(*pose[3:])
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ProgramError("", f"quaternion {pose[3:]} has norm {norm:.6g}, expected 1")
    return pose


def _vector3(value: Any, unit: str) -> tuple[float, ...]:
    return _floats(value, 3, "a vector3 [x, y, z]")


def _path(value: Any, unit: str) -> tuple[tuple[float, ...], ...]:
    items = None if isinstance(value, (str, bytes)) or not isinstance(value, Iterable) else list(value)
    if items is None or len(items) < 2:
        raise ProgramError("", f"expected a path: at least 2 joint waypoints of 6 numbers, got {_show(value)}")
    if unit != "rad":
        raise ProgramError("", f"a path's joint positions are in 'rad', got unit {unit!r}")
    waypoints = []
    for index, item in enumerate(items):
        with _at(f"[{index}]"):
            waypoints.append(_floats(item, 6, "a joint waypoint [q1, ..., q6]"))
    return tuple(waypoints)


def _scalar(value: Any, unit: str) -> float:
    if not _finite(value):
        raise ProgramError("", f"expected a finite number, got {_show(value)}")
    return float(value)


def _int(value: Any, unit: str) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise ProgramError("", f"expected an integer, got {_show(value)}")
    return int(value)


def _bool(value: Any, unit: str) -> bool:
    if not isinstance(value, bool):
        raise ProgramError("", f"expected True or False, got {_show(value)}")
    return value


def _str(value: Any, unit: str) -> str:
    _check_str(value, "")
    return value


_NORMALISERS = {"pose": _pose, "vector3": _vector3, "scalar": _scalar, "int": _int, "bool": _bool, "str": _str,
                "path": _path}


def _normalised(kind: Any, value: Any, unit: Any) -> Value:
    if kind not in KINDS:
        raise ProgramError("", f"unknown kind {_show(kind)} (expected one of {', '.join(KINDS)})")
    if unit not in UNITS:
        raise ProgramError("", f"unknown unit {_show(unit)} (expected one of {', '.join(map(repr, UNITS))})")
    if kind in ("int", "bool", "str") and unit:
        raise ProgramError("", f"a {kind} has no unit, got {unit!r}")
    return _NORMALISERS[kind](value, unit)


def _number(value: float) -> str:
    """The shortest text that reads back as ``value``: ``20`` for 20.0, ``0.0072``."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _unit_text(unit: str) -> str:
    return f"unit {unit!r}" if unit else "no unit"


@dataclass(frozen=True, slots=True)
class Param:
    """A typed parameter value with its unit.

    ``kind`` is one of :data:`KINDS`: ``pose`` (7 numbers ``[x, y, z, qx, qy, qz, qw]``,
    scalar-last unit quaternion, unit ``"m"``), ``vector3``, ``scalar`` (unit one of
    :data:`UNITS`), ``int``, ``bool`` or ``str`` (no unit), ``path`` (2 or more joint
    waypoints of 6 numbers, unit ``"rad"``: a planned joint path, text ``path((...), (...))``). Values are normalised: numbers
    to ``float`` (``int`` for an int), sequences to tuples.

    >>> Param(20, "N")
    Param(value=20.0, unit='N', kind='scalar')
    >>> Param([0, 0, 1], "", "vector3").text()
    'vec(0, 0, 1)'
    >>> Param([0.4, 0.1, 0.9, 0, 0, 0, 2], "m", "pose")
    Traceback (most recent call last):
    ...
    synth.program.ProgramError: quaternion (0.0, 0.0, 0.0, 2.0) has norm 2, expected 1
    """

    value: Value
    unit: str = ""
    kind: Kind = "scalar"

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _normalised(self.kind, self.value, self.unit))

    def text(self) -> str:
        """The value as the text form writes it: ``0.25 m/s``, ``pose(...)``, ``"tcp"``."""
        unit = f" {self.unit}" if self.unit else ""
        match self.kind:
            case "pose":
                return f"pose({', '.join(map(_number, self.value))})"
            case "path":
                return "path(" + ", ".join(f"({', '.join(map(_number, q))})" for q in self.value) + ")"
            case "vector3":
                return f"vec({', '.join(map(_number, self.value))}){unit}"
            case "scalar":
                return _number(self.value) + unit
            case "str":
                return json.dumps(self.value, ensure_ascii=False)
            case _:  # int, bool
                return str(self.value)

    def to_json(self) -> dict[str, Any]:
        """``{"kind": ..., "value": ..., "unit": ...}``."""
        value = self.value
        if self.kind == "path":
            value = [list(q) for q in value]
        elif isinstance(value, tuple):
            value = list(value)
        return {"kind": self.kind, "value": value, "unit": self.unit}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """A skill parameter's declaration: kind, unit, default and domain.

    ``domain`` is the closed interval ``[lo, hi]`` that a scalar or int, or each component
    of a vector3, must lie in; ``default`` is ``None`` for a required parameter, unless
    ``optional``: then a skill may leave it out and has no value for it.
    """

    kind: Kind
    unit: str = ""
    default: Value | None = None
    domain: tuple[float, float] | None = None
    doc: str = ""
    optional: bool = False

    def describe(self) -> str:
        """``'a scalar in m/s'``, ``'a pose'``."""
        article = "an" if self.kind == "int" else "a"
        return f"{article} {self.kind}" + (f" in {self.unit}" if self.unit and self.kind not in ("pose", "path") else "")

    def check(self, value: Param | Value) -> Param:
        """``value`` (a :class:`Param`, or a bare value in this spec's unit) if it fits."""
        param = value if isinstance(value, Param) else Param(value, self.unit, self.kind)
        if param.kind != self.kind:
            raise ProgramError("", f"expected {self.describe()}, got a {param.kind}")
        if param.unit != self.unit:
            raise ProgramError("", f"expected {_unit_text(self.unit)}, got {_unit_text(param.unit)}")
        if self.domain is not None:
            lo, hi = self.domain
            components = param.value if isinstance(param.value, tuple) else (param.value,)
            if not all(lo <= component <= hi for component in components):
                each = " (each component)" if param.kind == "vector3" else ""
                raise ProgramError("", f"{param.text()} is outside [{_number(lo)}, {_number(hi)}]{each}")
        return param


@dataclass(frozen=True, slots=True)
class SkillType:
    """A skill type of the registry: its parameters and the ordering constraints between them.

    ``ordered`` holds pairs ``(a, b)`` of scalar parameters with ``a <= b``.
    """

    name: str
    iri: str
    doc: str
    params: Mapping[str, ParamSpec]
    ordered: tuple[tuple[str, str], ...] = ()

    def check(self, params: Mapping[str, Param | Value]) -> dict[str, Param]:
        """``params`` checked, completed with defaults, in declaration order."""
        if not isinstance(params, Mapping):
            raise ProgramError("params", f"expected a mapping of parameters, got {type(params).__name__}")
        for name in params:
            if name not in self.params:
                expected = ", ".join(self.params)
                raise ProgramError(f"params.{name}", f"unknown parameter of {self.name} (expected: {expected})")
        checked = {}
        for name, spec in self.params.items():
            with _at(f"params.{name}"):
                if name in params:
                    checked[name] = spec.check(params[name])
                elif spec.optional:
                    continue
                elif spec.default is None:
                    raise ProgramError("", f"missing parameter of {self.name} ({spec.describe()}, no default)")
                else:
                    checked[name] = spec.check(spec.default)
        for low, high in self.ordered:
            if checked[low].value > checked[high].value:
                raise ProgramError(f"params.{low}", f"{checked[low].text()} exceeds {high} = {checked[high].text()}")
        return checked


def _scalar_spec(unit: str, default: float, domain: tuple[float, float], doc: str) -> ParamSpec:
    return ParamSpec("scalar", unit, default, domain, doc)


# Domains fit the project's UR5e arm with a Robotiq 2F-85 gripper (85 mm stroke, 20-235 N).
_GOAL = ParamSpec("pose", "m", doc="goal pose of the TCP in the world frame")
_FREE_VEL = _scalar_spec("m/s", 0.25, (0.005, 0.5), "maximum TCP speed")
_FREE_ACC = _scalar_spec("m/s^2", 0.5, (0.01, 1.5), "maximum TCP acceleration")
_LINEAR_VEL = _scalar_spec("m/s", 0.1, (0.005, 0.5), "maximum TCP speed")
_LINEAR_ACC = _scalar_spec("m/s^2", 0.25, (0.01, 1.5), "maximum TCP acceleration")
_CONTACT_VEL = _scalar_spec("m/s", 0.01, (0.005, 0.1), "maximum TCP speed in contact")
_CONTACT_ACC = _scalar_spec("m/s^2", 0.1, (0.01, 0.5), "maximum TCP acceleration in contact")
_AXIS = ParamSpec("vector3", "", (0.0, 0.0, 1.0), (-1.0, 1.0), "direction in the TCP frame")
_GRIP_FORCE = _scalar_spec("N", 20.0, (20.0, 235.0), "gripping force")


def _width(default: float, doc: str) -> ParamSpec:
    return _scalar_spec("m", default, (0.0, 0.085), doc)


def _force(default: float, doc: str) -> ParamSpec:
    return _scalar_spec("N", default, (1.0, 40.0), doc)


#: The skill types, by name (the ``nrp:skillName`` of their primitive task class).
SKILL_TYPES: Mapping[str, SkillType] = MappingProxyType({skill.name: skill for skill in (
    SkillType("move_to_point", NRP + "MoveToPoint", "planned joint-space motion of the TCP to a goal pose",
              {"goal": _GOAL, "vel": _FREE_VEL, "acc": _FREE_ACC,
               "path": ParamSpec("path", "rad", doc="joint waypoints of a planned path to the goal (optional)",
                                 optional=True)}),
    SkillType("move_linear", NRP + "MoveLinear", "straight-line Cartesian motion of the TCP",
              {"goal": _GOAL, "vel": _LINEAR_VEL, "acc": _LINEAR_ACC}),
    SkillType("move_linear_relative_contact", NRP + "MoveLinearRelativeContact",
              "linear motion along a TCP-frame direction until a force threshold is reached", {
                  "direction": _AXIS,
                  "max_distance": _scalar_spec("m", 0.05, (0.001, 0.2), "distance after which the skill fails"),
                  "force_threshold": _force(5.0, "contact force that ends the motion"),
                  "vel": _CONTACT_VEL, "acc": _CONTACT_ACC}),
    SkillType("spiral_search_relative", NRP + "SpiralSearchRelative",
              "Archimedean spiral in the TCP's XY plane under contact force until the TCP drops", {
                  "min_force": _force(3.0, "least force pushing along the TCP's Z axis"),
                  "max_force": _force(25.0, "force at which the search fails"),
                  "min_depth": _scalar_spec("m", 0.002, (0.0005, 0.02), "drop that ends the search successfully"),
                  "max_depth": _scalar_spec("m", 0.01, (0.001, 0.05), "drop at which the search fails"),
                  "extents_x": _scalar_spec("m", 0.005, (0.001, 0.02), "size of the spiral along X"),
                  "extents_y": _scalar_spec("m", 0.005, (0.001, 0.02), "size of the spiral along Y"),
                  "path_increment": _scalar_spec("m", 0.0005, (0.0001, 0.005), "distance between windings"),
                  "vel": _CONTACT_VEL, "acc": _CONTACT_ACC},
              ordered=(("min_force", "max_force"), ("min_depth", "max_depth"))),
    SkillType("insert", NRP + "Insert", "compliant motion along a peg's or bar's axis", {
        "axis": _AXIS,
        "distance": _scalar_spec("m", 0.02, (0.001, 0.2), "insertion depth"),
        "max_force": _force(20.0, "force at which the insertion fails"),
        "vel": _CONTACT_VEL, "acc": _CONTACT_ACC}),
    SkillType("grasp", NRP + "Grasp", "close the gripper on an object until it is held",
              {"width": _width(0.0, "expected finger distance on the object"), "force": _GRIP_FORCE}),
    SkillType("release", NRP + "Release", "open the gripper to let go of a held object",
              {"width": _width(0.085, "finger distance to open to")}),
    SkillType("open_gripper", NRP + "OpenGripper", "open the gripper to a given width",
              {"width": _width(0.085, "finger distance to open to")}),
    SkillType("close_gripper", NRP + "CloseGripper", "close the gripper to a given width",
              {"width": _width(0.0, "finger distance to close to"), "force": _GRIP_FORCE}),
    SkillType("move_to_region", NRP + "MoveToRegion", "planned motion of the TCP to any free pose inside a box", {
        "center": ParamSpec("pose", "m", doc="centre and orientation of the box in the world frame"),
        "extents": ParamSpec("vector3", "m", (0.05, 0.05, 0.05), (0.0, 0.5), "size of the box along its axes"),
        "vel": _FREE_VEL, "acc": _FREE_ACC,
        "attempts": ParamSpec("int", "", 50, (1, 500), "goal poses the planner samples in the box")}),
)})


def _skill_type(name: Any) -> SkillType:
    if name not in SKILL_TYPES:
        raise ProgramError("type", f"unknown skill type {_show(name)} (known: {', '.join(SKILL_TYPES)})")
    return SKILL_TYPES[name]


# --------------------------------------------------------------------------- model


def _strings(value: Any, place: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Iterable) or not all(isinstance(v, str) for v in value):
        raise ProgramError(place, f"expected a list of strings, got {_show(value)}")
    return tuple(value)


@dataclass(frozen=True, slots=True)
class Provenance:
    """Where a program, subprogram or skill came from.

    ``task_type`` is the IRI of the demonstrated task type, ``actions`` and
    ``trace_states`` are ids of the trace's actions and states, ``kb_facts`` the
    knowledge-base facts used, ``note`` a remark for the reader.

    >>> Provenance(SOMA + "Grasping", actions=["a2"], trace_states=["st3"]).actions
    ('a2',)
    """

    task_type: str | None = None
    actions: tuple[str, ...] = ()
    trace_states: tuple[str, ...] = ()
    kb_facts: tuple[str, ...] = ()
    note: str = ""

    def __post_init__(self) -> None:
        if self.task_type is not None:
            _check_iri(self.task_type, "task_type")
        for name in ("actions", "trace_states", "kb_facts"):
            object.__setattr__(self, name, _strings(getattr(self, name), name))
        _check_str(self.note, "note")

    def to_json(self) -> dict[str, Any]:
        return {"task_type": self.task_type, "actions": list(self.actions), "trace_states": list(self.trace_states),
                "kb_facts": list(self.kb_facts), "note": self.note}


@dataclass(frozen=True, slots=True)
class Skill:
    """One parameterised skill of type ``type`` (a key of :data:`SKILL_TYPES`).

    ``params`` maps parameter names to :class:`Param` s or bare values in the declared
    unit; omitted parameters take their defaults, and the stored mapping holds every
    parameter in declaration order. Treat it as read-only; change values with
    :meth:`Program.set_param`.

    >>> Skill("release", "let_go").params
    {'width': Param(value=0.085, unit='m', kind='scalar')}
    >>> Skill("release", "let_go", {"width": 0.1})
    Traceback (most recent call last):
    ...
    synth.program.ProgramError: params.width: 0.1 m is outside [0, 0.085]
    """

    type: str
    name: str
    params: Mapping[str, Param] = field(default_factory=dict)
    provenance: Provenance = Provenance()

    def __post_init__(self) -> None:
        spec = _skill_type(self.type)
        _check_name(self.name, "name")
        object.__setattr__(self, "params", spec.check(self.params))
        _check_instance(self.provenance, Provenance, "provenance")

    def to_json(self) -> dict[str, Any]:
        return {"type": self.type, "name": self.name,
                "params": {name: param.to_json() for name, param in self.params.items()},
                "provenance": self.provenance.to_json()}


@dataclass(frozen=True, slots=True)
class Subprogram:
    """A sequence of skills that executes one task.

    ``task_type`` is the task's class IRI (``SOMA + "PickingUp"``), ``task`` the IRI of
    the task individual (e.g. in a NEEM), if any. Skill names are unique in a subprogram.
    """

    name: str
    task_type: str
    task: str | None = None
    skills: tuple[Skill, ...] = ()
    provenance: Provenance = Provenance()

    def __post_init__(self) -> None:
        _check_name(self.name, "name")
        _check_iri(self.task_type, "task_type")
        if self.task is not None:
            _check_iri(self.task, "task")
        object.__setattr__(self, "skills", tuple(self.skills))
        for index, skill in enumerate(self.skills):
            _check_instance(skill, Skill, f"skills[{index}]")
        _unique((skill.name for skill in self.skills), "skill", "skills")
        _check_instance(self.provenance, Provenance, "provenance")

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "task_type": self.task_type, "task": self.task,
                "skills": [skill.to_json() for skill in self.skills], "provenance": self.provenance.to_json()}


@dataclass(frozen=True, slots=True)
class Program:
    """A skill-based source program: a sequence of subprograms with unique names.

    >>> program = Program.load("tests/data/programs/hang.json")
    >>> [(sub.name, skill.name) for sub, skill in program.skills()][:2]
    [('take_out', 'open'), ('take_out', 'approach')]
    >>> program.save("/tmp/hang.json")    # doctest: +SKIP
    """

    name: str
    description: str = ""
    scene: str = ""
    robot: str = ""
    subprograms: tuple[Subprogram, ...] = ()
    provenance: Provenance = Provenance()

    def __post_init__(self) -> None:
        _check_name(self.name, "name")
        for name in ("description", "scene", "robot"):
            _check_str(getattr(self, name), name)
        object.__setattr__(self, "subprograms", tuple(self.subprograms))
        for index, subprogram in enumerate(self.subprograms):
            _check_instance(subprogram, Subprogram, f"subprograms[{index}]")
        _unique((sub.name for sub in self.subprograms), "subprogram", "subprograms")
        _check_instance(self.provenance, Provenance, "provenance")

    def skills(self) -> Iterator[tuple[Subprogram, Skill]]:
        """Every ``(subprogram, skill)`` in execution order."""
        for subprogram in self.subprograms:
            for skill in subprogram.skills:
                yield subprogram, skill

    def parameters(self) -> dict[str, Param]:
        """Every parameter by path ``subprogram/skill.param``, in execution order.

        Its domain is ``SKILL_TYPES[skill.type].params[param].domain``.
        """
        return {f"{sub.name}/{skill.name}.{name}": param
                for sub, skill in self.skills() for name, param in skill.params.items()}

    def set_param(self, path: str, value: Param | Value) -> Program:
        """A copy with parameter ``path`` (``"hang/search.extents_x"``) set to ``value``.

        ``value`` is a :class:`Param` or a bare value in the parameter's unit.
        """
        return self.with_values({path: value})

    def with_values(self, values: Mapping[str, Param | Value]) -> Program:
        """A copy with several parameters set, by path: ``{"hang/search.vel": 0.02, ...}``."""
        changes: dict[tuple[str, str], dict[str, Param]] = {}
        for path, value in values.items():
            sub, skill, name = self._locate(path)
            with _at(path):
                changes.setdefault((sub, skill.name), {})[name] = SKILL_TYPES[skill.type].params[name].check(value)

        def skill_of(sub: Subprogram, skill: Skill) -> Skill:
            if (sub.name, skill.name) not in changes:
                return skill
            try:
                return replace(skill, params={**skill.params, **changes[sub.name, skill.name]})
            except ProgramError as error:  # an ordering constraint
                raise ProgramError(_param_path(sub.name, skill.name, error.place), error.message) from None

        def subprogram_of(sub: Subprogram) -> Subprogram:
            if all(name != sub.name for name, _ in changes):
                return sub
            return replace(sub, skills=[skill_of(sub, skill) for skill in sub.skills])

        return replace(self, subprograms=[subprogram_of(sub) for sub in self.subprograms])

    def _locate(self, path: str) -> tuple[str, Skill, str]:
        """The subprogram name, skill and parameter name of ``path``."""
        match = _PATH.match(path)
        if not match:
            raise ProgramError(path, "expected a parameter path 'subprogram/skill.param'")
        sub_name, skill_name, name = match.groups()
        skill = next((skill for sub, skill in self.skills() if (sub.name, skill.name) == (sub_name, skill_name)), None)
        if skill is None:
            raise ProgramError(path, f"no skill {sub_name}/{skill_name}")
        if name not in skill.params and not (name in SKILL_TYPES[skill.type].params
                                             and SKILL_TYPES[skill.type].params[name].optional):
            raise ProgramError(path, f"no parameter {name!r} in {skill.type} (expected: {', '.join(skill.params)})")
        return sub_name, skill, name

    def to_json(self) -> dict[str, Any]:
        """The ``nrp-program/1`` document; :meth:`from_json` reads it back to an equal program."""
        return {"format": FORMAT, "name": self.name, "description": self.description, "scene": self.scene,
                "robot": self.robot, "provenance": self.provenance.to_json(),
                "subprograms": [sub.to_json() for sub in self.subprograms]}

    @classmethod
    def from_json(cls, data: Any, source: str | None = None) -> Program:
        """The program of an ``nrp-program/1`` document, checked against :data:`SCHEMA` first.

        ``source`` names the document in errors.
        """
        try:
            _check_schema(data)
            return _program_from_json(data)
        except ProgramError as error:
            raise error.located(source) from None

    def save(self, path: str | Path) -> None:
        """Write the program as JSON (UTF-8; objects and arrays on one line where they fit)."""
        Path(path).write_text(_json_text(self.to_json(), "") + "\n", "utf-8")

    @classmethod
    def load(cls, path: str | Path) -> Program:
        """Read a program saved by :meth:`save`; errors name the file."""
        try:
            data = json.loads(Path(path).read_text("utf-8"))
        except json.JSONDecodeError as error:
            raise ProgramError("", f"invalid JSON: {error.msg}", str(path), error.lineno, error.colno) from None
        return cls.from_json(data, source=str(path))


# The readers of schema-checked data; ``_at`` puts the JSON path into errors.


def _provenance_from_json(data: Mapping[str, Any]) -> Provenance:
    with _at("provenance"):
        return Provenance(data.get("task_type"), data.get("actions", ()), data.get("trace_states", ()),
                          data.get("kb_facts", ()), data.get("note", ""))


def _skill_from_json(data: Mapping[str, Any]) -> Skill:
    params = {}
    for name, param in data["params"].items():
        with _at(f"params.{name}"):
            params[name] = Param(param["value"], param["unit"], param["kind"])
    return Skill(data["type"], data["name"], params, _provenance_from_json(data.get("provenance", {})))


def _subprogram_from_json(data: Mapping[str, Any]) -> Subprogram:
    skills = []
    for index, skill in enumerate(data["skills"]):
        with _at(f"skills[{index}]"):
            skills.append(_skill_from_json(skill))
    return Subprogram(data["name"], data["task_type"], data.get("task"), skills,
                      _provenance_from_json(data.get("provenance", {})))


def _program_from_json(data: Mapping[str, Any]) -> Program:
    subprograms = []
    for index, sub in enumerate(data["subprograms"]):
        with _at(f"subprograms[{index}]"):
            subprograms.append(_subprogram_from_json(sub))
    return Program(data["name"], data.get("description", ""), data.get("scene", ""), data.get("robot", ""),
                   subprograms, _provenance_from_json(data.get("provenance", {})))


def _json_text(value: Any, indent: str) -> str:
    """``value`` as JSON, on one line if that fits in :data:`_WIDTH` at ``indent``, else one item a line."""
    line = json.dumps(value, ensure_ascii=False)
    if len(indent) + len(line) <= _WIDTH or not isinstance(value, (dict, list)) or not value:
        return line
    inner = indent + "  "
    if isinstance(value, dict):
        items = [f"{inner}{json.dumps(key)}: {_json_text(item, inner)}" for key, item in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    return "[\n" + ",\n".join(inner + _json_text(item, inner) for item in value) + f"\n{indent}]"


# --------------------------------------------------------------------------- JSON Schema


_VALIDATOR = validator_for(SCHEMA)(SCHEMA)
_JSON_TYPES = {"object": "an object", "array": "an array", "string": "a string", "number": "a number",
               "integer": "an integer", "boolean": "a boolean", "null": "null"}


def _check_schema(data: Any) -> None:
    error = next(_VALIDATOR.iter_errors(data), None)
    if error is not None:
        path = list(error.absolute_path)
        if error.validator == "additionalProperties":
            path.append(_unknown_key(error))
        raise ProgramError(_json_place(path), _schema_message(error))


def _json_place(path: list[str | int]) -> str:
    """``subprograms[1].skills[2].params.vel`` for ``["subprograms", 1, "skills", 2, ...]``."""
    place = "".join(f"[{step}]" if isinstance(step, int) else f".{step}" for step in path)
    return place.removeprefix(".")


def _unknown_key(error: ValidationError) -> str:
    return next(key for key in error.instance if key not in error.schema.get("properties", {}))


def _schema_message(error: ValidationError) -> str:
    value, expected = error.instance, error.validator_value
    match error.validator:
        case "required":
            return f"missing required key {next(key for key in expected if key not in value)!r}"
        case "additionalProperties":
            return "unknown key"
        case "type":
            return f"expected {_JSON_TYPES[expected]}, got {_show(value)}"
        case "const":
            return f"expected {_show(expected)}, got {_show(value)}"
        case "enum":
            return f"expected one of {', '.join(map(repr, expected))}, got {_show(value)}"
        case _:
            return error.schema.get("description", error.message)


# --------------------------------------------------------------------------- text form


def _iri_text(iri: str) -> str:
    """``soma:PickingUp`` for an IRI under one of :data:`PREFIXES`, else ``<iri>``."""
    for prefix, namespace in PREFIXES.items():
        local = iri.removeprefix(namespace)
        if local != iri and re.fullmatch(_CURIE_LOCAL, local):
            return f"{prefix}:{local}"
    return f"<{iri}>"


def _string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)


def _call(head: str, args: list[str], indent: str) -> list[str]:
    """``head(args)`` on one line if it fits in :data:`_WIDTH`, else one argument a line."""
    line = f"{indent}{head}({', '.join(args)})"
    if len(line) <= _WIDTH or not args:
        return [line]
    return [f"{indent}{head}(", *(f"{indent}{_INDENT}{arg}," for arg in args), f"{indent})"]


def _provenance_lines(provenance: Provenance, indent: str) -> list[str]:
    if provenance == Provenance():
        return []
    args = [f"task_type={_iri_text(provenance.task_type)}"] if provenance.task_type else []
    for name in ("actions", "trace_states", "kb_facts"):
        if getattr(provenance, name):
            args.append(f"{name}=[{', '.join(map(_string, getattr(provenance, name)))}]")
    if provenance.note:
        args.append(f"note={_string(provenance.note)}")
    return _call("@provenance", args, indent)


def to_text(program: Program) -> str:
    """The program as readable, editable text; :func:`from_text` reads it back to an equal program."""
    header = [f"{name}={_string(getattr(program, name))}" for name in ("scene", "robot") if getattr(program, name)]
    lines = [f"# {FORMAT}", *_provenance_lines(program.provenance, "")]
    lines.append(f"program {program.name}({', '.join(header)}):" if header else f"program {program.name}:")
    if program.description:
        lines.append(_INDENT + _string(program.description))
    for sub in program.subprograms:
        task = f", task={_iri_text(sub.task)}" if sub.task else ""
        lines += ["", *_provenance_lines(sub.provenance, _INDENT),
                  f"{_INDENT}subprogram {sub.name}(task_type={_iri_text(sub.task_type)}{task}):"]
        for skill in sub.skills:
            lines += _provenance_lines(skill.provenance, 2 * _INDENT)
            args = [f"{name}={param.text()}" for name, param in skill.params.items()]
            lines += _call(f"{skill.name} = {skill.type}", args, 2 * _INDENT)
    return "\n".join(lines) + "\n"


class _Token(NamedTuple):
    kind: str  # string, iri, curie, number, word, op, newline, end
    text: str
    line: int
    column: int


_TOKEN = re.compile(r"""
    (?P<space>[ \t\f]+) | (?P<comment>\#[^\r\n]*) | (?P<newline>\r\n|\r|\n)
  | (?P<string>"(?:[^"\\\r\n]|\\.)*")
  | (?P<iri><[^<>\s"]*>)
  | (?P<curie>[A-Za-z][\w-]*:""" + _CURIE_LOCAL + r""")
  | (?P<number>[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)
  | (?P<word>[A-Za-z_]\w*(?:/\w+(?:\^\d+)?)?)
  | (?P<op>[()\[\],=:@])
""", re.VERBOSE | re.ASCII)


def _tokens(text: str, source: str) -> list[_Token]:
    """The tokens of ``text``; newlines inside brackets, blank lines and comments are dropped."""
    tokens: list[_Token] = []
    line, line_start, depth, position = 1, 0, 0, 0
    while position < len(text):
        match = _TOKEN.match(text, position)
        column = position - line_start + 1
        if match is None:
            what = {'"': "unterminated string", "<": "unterminated IRI or a space in it"}.get(
                text[position], f"unexpected character {text[position]!r}")
            raise ProgramError("", what, source, line, column)
        kind, position = match.lastgroup, match.end()
        if kind == "newline":
            if depth == 0 and tokens and tokens[-1].kind != "newline":
                tokens.append(_Token("newline", "", line, column))
            line, line_start = line + 1, position
        elif kind not in ("space", "comment"):
            depth = max(0, depth + (match[0] in "([") - (match[0] in ")]")) if kind == "op" else depth
            tokens.append(_Token(kind, match[0], line, column))
    column = position - line_start + 1
    if tokens and tokens[-1].kind != "newline":
        tokens.append(_Token("newline", "", line, column))
    return [*tokens, _Token("end", "", line, column)]


class _Literal(NamedTuple):
    kind: str  # number (value: its text), pose, vec (tuples of floats), str, iri, bool, list (of str)
    value: Any
    unit: str
    token: _Token


_LITERAL_NAMES = {"number": "a number", "pose": "a pose", "vec": "a vector", "str": "a string",
                  "iri": "an IRI", "bool": "True or False", "list": "a list", "path": "a path"}
_LITERAL_OF_KIND = {"pose": "pose", "vector3": "vec", "scalar": "number", "int": "number", "bool": "bool",
                    "str": "str", "path": "path"}
_PROGRAM_KEYS = {"scene": "str", "robot": "str"}
_SUBPROGRAM_KEYS = {"task_type": "iri", "task": "iri"}
_PROVENANCE_KEYS = {"task_type": "iri", "actions": "list", "trace_states": "list", "kb_facts": "list",
                    "note": "str"}


def _param_of(literal: _Literal, spec: ParamSpec) -> Param:
    """The parameter that ``literal`` writes, checked against ``spec``."""
    if literal.kind != _LITERAL_OF_KIND[spec.kind]:
        raise ProgramError("", f"expected {spec.describe()}, got {_LITERAL_NAMES[literal.kind]}")
    value = literal.value
    if spec.kind == "int" and not re.fullmatch(r"[-+]?\d+", value):
        raise ProgramError("", f"expected an integer, got {value}")
    if spec.kind in ("int", "scalar"):
        value = int(value) if spec.kind == "int" else float(value)
    unit = literal.unit or {"pose": "m", "path": "rad"}.get(spec.kind, "")
    return spec.check(Param(value, unit, spec.kind))


class _Parser:
    """A recursive-descent parser of the text form over the tokens of :func:`_tokens`."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self.tokens = _tokens(text, source)
        self.index = 0

    # -- tokens

    def peek(self, ahead: int = 0) -> _Token:
        return self.tokens[min(self.index + ahead, len(self.tokens) - 1)]

    def next(self) -> _Token:
        token = self.peek()
        self.index += 1
        return token

    def error(self, token: _Token, message: str, place: str = "") -> ProgramError:
        return ProgramError(place, message, self.source, token.line, token.column)

    def expect(self, kind: str, text: str | None = None, what: str | None = None) -> _Token:
        token = self.peek()
        if token.kind != kind or (text is not None and token.text != text):
            wanted = what or (repr(text) if text else {"word": "a name", "newline": "end of line"}[kind])
            raise self.error(token, f"expected {wanted}, got {self.describe(token)}")
        return self.next()

    @staticmethod
    def describe(token: _Token) -> str:
        return {"newline": "end of line", "end": "end of text"}.get(token.kind, repr(token.text))

    def name(self) -> _Token:
        token = self.expect("word")
        if not _NAME.match(token.text):
            raise self.error(token, f"expected a name, got {token.text!r}")
        return token

    def at_keyword(self, keyword: str) -> bool:
        return self.peek().text == keyword and self.peek().kind == "word" and self.peek(1).kind == "word"

    # -- values

    def value(self) -> _Literal:
        token = self.peek()
        if token.kind == "number":
            return _Literal("number", self.next().text, self.unit(), token)
        if token.kind == "string":
            return _Literal("str", self.string(), "", token)
        if token.kind in ("iri", "curie"):
            return _Literal("iri", self.iri(), "", token)
        if token.kind == "word" and token.text in ("True", "False"):
            return _Literal("bool", self.next().text == "True", "", token)
        if token.kind == "word" and token.text in ("pose", "vec") and self.peek(1).text == "(":
            return _Literal(self.next().text, self.numbers(), self.unit(), token)
        if token.kind == "word" and token.text == "path" and self.peek(1).text == "(":
            self.next()
            self.expect("op", "(")
            waypoints = [self.numbers()]
            while self.peek().text == ",":
                self.next()
                waypoints.append(self.numbers())
            self.expect("op", ")")
            return _Literal("path", tuple(waypoints), "", token)
        if token.text == "[":
            return _Literal("list", self.strings(), "", token)
        raise self.error(token, f"expected a value, got {self.describe(token)}")

    def unit(self) -> str:
        token = self.peek()
        if token.kind != "word" or self.peek(1).text == "=":  # no unit, maybe a missing ','
            return ""
        if token.text not in UNITS:
            raise self.error(token, f"unknown unit {token.text!r} (known: {', '.join(UNITS[1:])})")
        return self.next().text

    def numbers(self) -> tuple[float, ...]:
        self.expect("op", "(")
        values = [float(self.expect("number", what="a number").text)]
        while self.peek().text == ",":
            self.next()
            values.append(float(self.expect("number", what="a number").text))
        self.expect("op", ")")
        return tuple(values)

    def strings(self) -> tuple[str, ...]:
        self.expect("op", "[")
        values = []
        while self.peek().text != "]":
            values.append(self.string())
            if self.peek().text != ",":
                break
            self.next()
        self.expect("op", "]")
        return tuple(values)

    def string(self) -> str:
        token = self.expect("string", what="a string")
        try:
            return json.loads(token.text)
        except json.JSONDecodeError as error:
            raise self.error(token, f"invalid string: {error.msg}") from None

    def iri(self) -> str:
        token = self.next()
        if token.kind == "iri":
            iri = token.text[1:-1]
            if not _IRI.match(iri):
                raise self.error(token, f"expected an absolute IRI (scheme:...), got {token.text}")
            return iri
        prefix, local = token.text.split(":", 1)
        if prefix not in PREFIXES:
            raise self.error(token, f"unknown prefix {prefix!r} (known: {', '.join(PREFIXES)})")
        return PREFIXES[prefix] + local

    def arguments(self) -> dict[str, tuple[_Token, _Literal]]:
        """``(name=value, ...)``: each name with its token and value."""
        self.expect("op", "(")
        arguments: dict[str, tuple[_Token, _Literal]] = {}
        while self.peek().text != ")":
            key = self.name()
            if key.text in arguments:
                raise self.error(key, f"duplicate argument {key.text!r}")
            self.expect("op", "=")
            arguments[key.text] = key, self.value()
            if self.peek().text != ",":
                break
            self.next()
        self.expect("op", ")")
        return arguments

    def fields(self, keys: Mapping[str, str], what: str) -> dict[str, Any]:
        """The arguments of a header, checked against ``keys`` (name: literal kind)."""
        values = {}
        for name, (key, literal) in self.arguments().items():
            if name not in keys:
                raise self.error(key, f"unknown argument {name!r} of {what} (expected: {', '.join(keys)})")
            if literal.kind != keys[name]:
                wanted = _LITERAL_NAMES[keys[name]]
                raise self.error(literal.token, f"{name}: expected {wanted}, got {_LITERAL_NAMES[literal.kind]}")
            values[name] = literal.value
        return values

    def end_of_line(self) -> None:
        self.expect("newline")

    # -- statements

    def program(self) -> Program:
        provenance = self.provenance()
        self.expect("word", "program")
        name = self.name()
        fields = self.fields(_PROGRAM_KEYS, "program") if self.peek().text == "(" else {}
        self.expect("op", ":")
        self.end_of_line()
        description = ""
        if self.peek().kind == "string":
            description = self.string()
            self.end_of_line()
        subprograms = []
        while self.peek().kind != "end":
            subprograms.append(self.subprogram(subprograms))
        return Program(name.text, description, fields.get("scene", ""), fields.get("robot", ""),
                       subprograms, provenance)

    def subprogram(self, before: list[Subprogram]) -> Subprogram:
        provenance = self.provenance()
        if not self.at_keyword("subprogram"):
            raise self.error(self.peek(), f"expected 'subprogram', got {self.describe(self.peek())}")
        self.next()
        name = self.name()
        if name.text in (sub.name for sub in before):
            raise self.error(name, f"duplicate subprogram name {name.text!r}")
        fields = self.fields(_SUBPROGRAM_KEYS, "subprogram")
        if "task_type" not in fields:
            raise self.error(name, "missing argument 'task_type' of subprogram")
        self.expect("op", ":")
        self.end_of_line()
        skills: list[Skill] = []
        while self.peek().kind != "end" and not self.next_statement_is("subprogram"):
            skills.append(self.skill(name.text, skills))
        return Subprogram(name.text, fields["task_type"], fields.get("task"), skills, provenance)

    def next_statement_is(self, keyword: str) -> bool:
        """Whether the next statement, after any ``@provenance`` line, starts with ``keyword``."""
        start = self.index
        if self.peek().text == "@":
            while self.peek().kind not in ("newline", "end"):
                self.next()
            self.next()
        found = self.at_keyword(keyword)
        self.index = start
        return found

    def skill(self, sub: str, before: list[Skill]) -> Skill:
        provenance = self.provenance()
        name = self.name()
        if name.text in (skill.name for skill in before):
            raise self.error(name, f"duplicate skill name {name.text!r} in {sub}")
        self.expect("op", "=", what="'=' after the skill name")
        type_token = self.name()
        if type_token.text not in SKILL_TYPES:
            raise self.error(type_token, f"unknown skill type {type_token.text!r} (known: {', '.join(SKILL_TYPES)})")
        spec = SKILL_TYPES[type_token.text]
        params, tokens = {}, {}
        for param, (key, literal) in self.arguments().items():
            place = f"{sub}/{name.text}.{param}"
            if param not in spec.params:
                raise self.error(key, f"unknown parameter of {spec.name} (expected: {', '.join(spec.params)})", place)
            try:
                params[param] = _param_of(literal, spec.params[param])
            except ProgramError as error:
                raise self.error(literal.token, error.message, place) from None
            tokens[param] = literal.token
        self.end_of_line()
        try:
            return Skill(spec.name, name.text, params, provenance)
        except ProgramError as error:  # a missing parameter or an ordering constraint
            token = tokens.get(error.place.removeprefix("params."), name)
            raise self.error(token, error.message, _param_path(sub, name.text, error.place)) from None

    def provenance(self) -> Provenance:
        if self.peek().text != "@":
            return Provenance()
        self.next()
        self.expect("word", "provenance")
        fields = self.fields(_PROVENANCE_KEYS, "@provenance")
        self.end_of_line()
        return Provenance(**fields)


def from_text(text: str, source: str = "<text>") -> Program:
    """The program written in ``text`` (see the module docs); ``source`` names it in errors.

    >>> from_text("program p:\\n    subprogram s(task_type=soma:Grasping):\\n        g = grasp(width=1 N)\\n", "p.txt")
    Traceback (most recent call last):
    ...
    synth.program.ProgramError: p.txt:3:25: s/g.width: expected unit 'm', got unit 'N'
    """
    first = text.lstrip().split("\n", 1)[0].strip()
    if first.startswith("# nrp-program/") and first != f"# {FORMAT}":
        raise ProgramError("", f"unsupported format {first[2:]!r} (expected {FORMAT})", source, 1, 1)
    return _Parser(text, source).program()


# --------------------------------------------------------------------------- diff


def _diff_text(params: Mapping[str, Param], name: str) -> str:
    """A parameter's value in a diff line; a joint path by its waypoint count and end."""
    if name not in params:
        return "(none)"
    param = params[name]
    if param.kind == "path":
        return f"path of {len(param.value)} waypoints to ({', '.join(_number(v) for v in param.value[-1])})"
    return param.text()


def diff(before: Program, after: Program) -> list[str]:
    """Readable lines of what changed in the skills and parameter values from ``before`` to ``after``.

    >>> hang = Program.load("tests/data/programs/hang.json")
    >>> diff(hang, hang.set_param("hang/search.extents_x", 0.0072))
    ['hang/search.extents_x: 0.006 m -> 0.0072 m']

    Added and removed skills read ``hang/wiggle: added (insert)``, a changed type
    ``hang/retract: move_linear -> move_to_point``.
    """
    old = {f"{sub.name}/{skill.name}": skill for sub, skill in before.skills()}
    new = {f"{sub.name}/{skill.name}": skill for sub, skill in after.skills()}
    lines = []
    for path in [*old, *(path for path in new if path not in old)]:
        if path not in new:
            lines.append(f"{path}: removed ({old[path].type})")
        elif path not in old:
            lines.append(f"{path}: added ({new[path].type})")
        elif old[path].type != new[path].type:
            lines.append(f"{path}: {old[path].type} -> {new[path].type}")
        else:
            a, b = old[path].params, new[path].params
            lines += [f"{path}.{name}: {_diff_text(a, name)} -> {_diff_text(b, name)}"
                      for name in [*a, *(n for n in b if n not in a)] if a.get(name) != b.get(name)]
    return lines
