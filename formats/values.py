"""Typed, unit-carrying values of robot-program parameters, and the errors that name their place.

A :class:`Param` is a value with its unit and kind (``pose``, ``vector3``, ``scalar``,
``int``, ``bool``, ``str``, ``path``, ``poses``), normalised; a :class:`ParamSpec` declares one
(kind, unit, default, domain) and checks values against it:

>>> Param(20, "N")
Param(value=20.0, unit='N', kind='scalar')
>>> ParamSpec("scalar", "m/s", 0.25, (0.005, 0.5)).check(0.9)
Traceback (most recent call last):
    ...
nrp.formats.values.ProgramError: 0.9 m/s is outside [0.005, 0.5]

The skill types that declare them are :mod:`nrp.formats.skill_types`; the programs made of
them :mod:`nrp.formats.program`.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

from nrp.formats.errors import InputError

__all__ = ["KINDS", "QUATERNION_TOLERANCE", "UNITS", "Kind", "Param", "ParamSpec", "ProgramError", "Value", "at",
           "check_str", "number_text", "param_path", "show"]

KINDS = ("pose", "vector3", "scalar", "int", "bool", "str", "path", "poses")
#: The units of scalars and vectors; ``""`` is dimensionless.
UNITS = ("", "m", "m/s", "m/s^2", "N", "Nm", "s", "rad")
#: How far a pose's quaternion norm may be from 1.
QUATERNION_TOLERANCE = 1e-3

Kind = Literal["pose", "vector3", "scalar", "int", "bool", "str", "path", "poses"]
Value = tuple[float, ...] | tuple[tuple[float, ...], ...] | float | int | bool | str


class ProgramError(InputError):
    """An invalid program: ``[source[:line:column]: ][place: ]message``.

    >>> str(ProgramError("params.vel", "0.9 m/s is outside [0.005, 0.5]").within("skills[2]"))
    'skills[2].params.vel: 0.9 m/s is outside [0.005, 0.5]'
    """

    def within(self, prefix: str) -> ProgramError:
        """The same error one level up: its place prefixed with ``prefix``."""
        separator = "" if not self.place or self.place.startswith("[") else "."
        place = prefix + (separator + self.place if self.place else "")
        return ProgramError(place, self.message, self.source, self.line, self.column)

    def located(self, source: str | None, line: int | None = None, column: int | None = None) -> ProgramError:
        """The same error in file ``source``, at ``line`` and ``column`` if given."""
        return ProgramError(self.place, self.message, source, line, column)


@contextmanager
def at(prefix: str) -> Iterator[None]:
    """Prefix the place of a :class:`ProgramError` raised in the block with ``prefix``."""
    try:
        yield
    except ProgramError as error:
        raise error.within(prefix) from None


def param_path(sub: str, skill: str, place: str) -> str:
    """``hang/search.vel`` for the place ``params.vel`` of a skill error."""
    return f"{sub}/{skill}.{place.removeprefix('params.')}"


def show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_str(value: Any, place: str) -> None:
    if not isinstance(value, str):
        raise ProgramError(place, f"expected a string, got {show(value)}")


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
        raise ProgramError("", f"expected {what}: {count} finite numbers, got {show(value)}")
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


def _sequence(value: Any, unit: str, *, expected: str, unit_rule: str, want: str,
              item: Callable[[Any], tuple[float, ...]]) -> tuple[tuple[float, ...], ...]:
    """At least 2 items in ``want`` units, each read by ``item`` (errors name its index)."""
    items = None if isinstance(value, (str, bytes)) or not isinstance(value, Iterable) else list(value)
    if items is None or len(items) < 2:
        raise ProgramError("", f"expected {expected}, got {show(value)}")
    if unit != want:
        raise ProgramError("", f"{unit_rule} {want!r}, got unit {unit!r}")
    out = []
    for index, entry in enumerate(items):
        with at(f"[{index}]"):
            out.append(item(entry))
    return tuple(out)


def _path(value: Any, unit: str) -> tuple[tuple[float, ...], ...]:
    return _sequence(value, unit, expected="a path: at least 2 joint waypoints of 6 numbers",
                     unit_rule="a path's joint positions are in", want="rad",
                     item=lambda v: _floats(v, 6, "a joint waypoint [q1, ..., q6]"))


def _poses(value: Any, unit: str) -> tuple[tuple[float, ...], ...]:
    return _sequence(value, unit, expected="poses: at least 2 poses of 7 numbers", unit_rule="a path of poses is in",
                     want="m", item=lambda v: _pose(v, unit))


def _scalar(value: Any, unit: str) -> float:
    if not _finite(value):
        raise ProgramError("", f"expected a finite number, got {show(value)}")
    return float(value)


def _int(value: Any, unit: str) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise ProgramError("", f"expected an integer, got {show(value)}")
    return int(value)


def _bool(value: Any, unit: str) -> bool:
    if not isinstance(value, bool):
        raise ProgramError("", f"expected True or False, got {show(value)}")
    return value


def _str(value: Any, unit: str) -> str:
    check_str(value, "")
    return value


_NORMALISERS = {"pose": _pose, "vector3": _vector3, "scalar": _scalar, "int": _int, "bool": _bool, "str": _str,
                "path": _path, "poses": _poses}


def _normalised(kind: Any, value: Any, unit: Any) -> Value:
    if kind not in KINDS:
        raise ProgramError("", f"unknown kind {show(kind)} (expected one of {', '.join(KINDS)})")
    if unit not in UNITS:
        raise ProgramError("", f"unknown unit {show(unit)} (expected one of {', '.join(map(repr, UNITS))})")
    if kind in ("int", "bool", "str") and unit:
        raise ProgramError("", f"a {kind} has no unit, got {unit!r}")
    return _NORMALISERS[kind](value, unit)


def number_text(value: float) -> str:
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
    waypoints of 6 numbers, unit ``"rad"``: a planned joint path, text ``path((...), (...))``), ``poses``
    (2 or more poses of 7 numbers, unit ``"m"``: a planned Cartesian path, text
    ``poses((x, y, z, qx, qy, qz, qw), ...)``). Values are normalised: numbers
    to ``float`` (``int`` for an int), sequences to tuples.

    >>> Param(20, "N")
    Param(value=20.0, unit='N', kind='scalar')
    >>> Param([0, 0, 1], "", "vector3").text()
    'vec(0, 0, 1)'
    >>> Param([0.4, 0.1, 0.9, 0, 0, 0, 2], "m", "pose")
    Traceback (most recent call last):
    ...
    nrp.formats.values.ProgramError: quaternion (0.0, 0.0, 0.0, 2.0) has norm 2, expected 1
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
                return f"pose({', '.join(map(number_text, self.value))})"
            case "path":
                return "path(" + ", ".join(f"({', '.join(map(number_text, q))})" for q in self.value) + ")"
            case "poses":
                return "poses(" + ", ".join(f"({', '.join(map(number_text, p))})" for p in self.value) + ")"
            case "vector3":
                return f"vec({', '.join(map(number_text, self.value))}){unit}"
            case "scalar":
                return number_text(self.value) + unit
            case "str":
                return json.dumps(self.value, ensure_ascii=False)
            case _:  # int, bool
                return str(self.value)

    def to_json(self) -> dict[str, Any]:
        """``{"kind": ..., "value": ..., "unit": ...}``."""
        value = self.value
        if self.kind in ("path", "poses"):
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
        return f"{article} {self.kind}" + (f" in {self.unit}" if self.unit and self.kind not in ("pose", "path", "poses")
                                          else "")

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
                raise ProgramError("", f"{param.text()} is outside [{number_text(lo)}, {number_text(hi)}]{each}")
        return param
