"""Skill-based source programs (``nrp-program/1``): the model and its JSON.

A program is a sequence of subprograms, one per task; a subprogram is a sequence of
parameterised skills (seed, section 2.3.2). Every parameter is a typed, unit-carrying
:class:`~nrp.formats.values.Param`, checked against the skill-type registry
:data:`~nrp.formats.skill_types.SKILL_TYPES`. Parameters a skill omits take the registry default:

>>> from nrp.formats.namespaces import NRP
>>> from nrp.formats.program_text import from_text, to_text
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

Every rejection is a :class:`~nrp.formats.values.ProgramError` naming the place::

    subprograms[1].skills[2].params.vel: 0.9 m/s is outside [0.005, 0.1]   (JSON)
    hang.txt:63:17: hang/search.vel: 0.9 m/s is outside [0.005, 0.1]      (text)

The readable text form is :mod:`nrp.formats.program_text`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from jsonschema.validators import validator_for

from nrp.formats.schema_messages import first_error
from nrp.formats.skill_types import SKILL_TYPES, skill_type
from nrp.formats.values import Param, ProgramError, Value, at, check_str, number_text, param_path, show

__all__ = ["FORMAT", "IRI", "NAME", "SCHEMA", "Program", "Provenance", "Skill", "Subprogram", "check_iri", "check_name", "diff"]

FORMAT = "nrp-program/1"
SCHEMA: Mapping[str, Any] = json.loads(
    (Path(__file__).parent / "schemas" / "program-1.schema.json").read_text("utf-8")
)

#: A program, subprogram or skill name.
NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
#: An absolute IRI.
IRI = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:[^\s<>\"{}|\\^`]+\Z")
_PATH = re.compile(r"(\w+)/(\w+)\.(\w+)\Z", re.ASCII)
_WIDTH = 120


def check_name(name: Any, place: str) -> None:
    if not isinstance(name, str) or not NAME.match(name):
        raise ProgramError(place, f"invalid name {show(name)}: expected a letter or _, then letters, digits or _")


def check_iri(iri: Any, place: str) -> None:
    if not isinstance(iri, str) or not IRI.match(iri):
        raise ProgramError(place, f"expected an absolute IRI (scheme:...), got {show(iri)}")


def _check_instance(value: Any, cls: type, place: str) -> None:
    if not isinstance(value, cls):
        raise ProgramError(place, f"expected a {cls.__name__}, got {type(value).__name__}")


def _unique(names: Iterable[str], what: str, place: str) -> None:
    seen: set[str] = set()
    for index, name in enumerate(names):
        if name in seen:
            raise ProgramError(f"{place}[{index}].name", f"duplicate {what} name {name!r}")
        seen.add(name)


# --------------------------------------------------------------------------- model


def _strings(value: Any, place: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Iterable) or not all(isinstance(v, str) for v in value):
        raise ProgramError(place, f"expected a list of strings, got {show(value)}")
    return tuple(value)


@dataclass(frozen=True, slots=True)
class Provenance:
    """Where a program, subprogram or skill came from.

    ``task_type`` is the IRI of the demonstrated task type, ``actions`` and
    ``trace_states`` are ids of the trace's actions and states, ``kb_facts`` the
    knowledge-base facts used, ``note`` a remark for the reader.

    >>> Provenance("http://www.ease-crc.org/ont/SOMA.owl#Grasping", actions=["a2"], trace_states=["st3"]).actions
    ('a2',)
    """

    task_type: str | None = None
    actions: tuple[str, ...] = ()
    trace_states: tuple[str, ...] = ()
    kb_facts: tuple[str, ...] = ()
    note: str = ""

    def __post_init__(self) -> None:
        if self.task_type is not None:
            check_iri(self.task_type, "task_type")
        for name in ("actions", "trace_states", "kb_facts"):
            object.__setattr__(self, name, _strings(getattr(self, name), name))
        check_str(self.note, "note")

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
    nrp.formats.values.ProgramError: params.width: 0.1 m is outside [0, 0.085]
    """

    type: str
    name: str
    params: Mapping[str, Param] = field(default_factory=dict)
    provenance: Provenance = Provenance()

    def __post_init__(self) -> None:
        spec = skill_type(self.type)
        check_name(self.name, "name")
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
        check_name(self.name, "name")
        check_iri(self.task_type, "task_type")
        if self.task is not None:
            check_iri(self.task, "task")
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
        check_name(self.name, "name")
        for name in ("description", "scene", "robot"):
            check_str(getattr(self, name), name)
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
            with at(path):
                changes.setdefault((sub, skill.name), {})[name] = SKILL_TYPES[skill.type].params[name].check(value)

        def skill_of(sub: Subprogram, skill: Skill) -> Skill:
            if (sub.name, skill.name) not in changes:
                return skill
            try:
                return replace(skill, params={**skill.params, **changes[sub.name, skill.name]})
            except ProgramError as error:  # an ordering constraint
                raise ProgramError(param_path(sub.name, skill.name, error.place), error.message) from None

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

    def to_json_text(self) -> str:
        """The ``nrp-program/1`` document as JSON text, as :meth:`save` writes it (objects and
        arrays on one line where they fit)."""
        return _json_text(self.to_json(), "") + "\n"

    def save(self, path: str | Path) -> None:
        """Write the program as JSON (UTF-8; :meth:`to_json_text`)."""
        Path(path).write_text(self.to_json_text(), "utf-8")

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
    with at("provenance"):
        return Provenance(data.get("task_type"), data.get("actions", ()), data.get("trace_states", ()),
                          data.get("kb_facts", ()), data.get("note", ""))


def _skill_from_json(data: Mapping[str, Any]) -> Skill:
    params = {}
    for name, param in data["params"].items():
        with at(f"params.{name}"):
            params[name] = Param(param["value"], param["unit"], param["kind"])
    return Skill(data["type"], data["name"], params, _provenance_from_json(data.get("provenance", {})))


def _subprogram_from_json(data: Mapping[str, Any]) -> Subprogram:
    skills = []
    for index, skill in enumerate(data["skills"]):
        with at(f"skills[{index}]"):
            skills.append(_skill_from_json(skill))
    return Subprogram(data["name"], data["task_type"], data.get("task"), skills,
                      _provenance_from_json(data.get("provenance", {})))


def _program_from_json(data: Mapping[str, Any]) -> Program:
    subprograms = []
    for index, sub in enumerate(data["subprograms"]):
        with at(f"subprograms[{index}]"):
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


def _check_schema(data: Any) -> None:
    if error := first_error(_VALIDATOR, data, first=("format",)):
        raise ProgramError(*error)


# --------------------------------------------------------------------------- diff


def _diff_text(params: Mapping[str, Param], name: str) -> str:
    """A parameter's value in a diff line; a joint path by its waypoint count and end."""
    if name not in params:
        return "(none)"
    param = params[name]
    if param.kind == "path":
        return f"path of {len(param.value)} waypoints to ({', '.join(number_text(v) for v in param.value[-1])})"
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
