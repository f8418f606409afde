"""The readable, editable text form of ``nrp-program/1`` programs, which parses back.

>>> from nrp.formats.program import Program
>>> program = Program.load("tests/data/programs/hang.json")
>>> from_text(to_text(program)) == program
True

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
- IRIs as CURIEs (``soma:PickingUp``, prefixes
  :data:`~nrp.formats.namespaces.TEXT_PREFIXES`: ``soma``, ``dul``, ``nrp``, ``shop``, ``sft``) or ``<full IRI>``;
- the optional ``"..."`` line after ``program`` is the description; an ``@provenance(...)``
  line belongs to the program, subprogram or skill below it;
- ``#`` comments are ignored (``# nrp-program/1`` on the first line is checked).

Every rejection is a :class:`~nrp.formats.values.ProgramError` with file, line and column::

    hang.txt:63:17: hang/search.vel: 0.9 m/s is outside [0.005, 0.1]
    hang.txt:64:13: expected ')', got 'acc'
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from typing import Any, NamedTuple

from nrp.formats.namespaces import TEXT_PREFIXES as PREFIXES
from nrp.formats.program import FORMAT, IRI, NAME, Program, Provenance, Skill, Subprogram
from nrp.formats.skill_types import SKILL_TYPES
from nrp.formats.values import UNITS, Param, ParamSpec, ProgramError, number_text, param_path

__all__ = ["from_text", "outline", "to_text"]

_CURIE_LOCAL = r"[A-Za-z0-9_][A-Za-z0-9_.-]*"
_INDENT = "    "
_WIDTH = 120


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


def _param_text(param: Param, indent: str) -> str:
    """A parameter's value in a skill line; a path of poses one pose a line (it reads back the same)."""
    if param.kind != "poses":
        return param.text()
    poses = [f"{indent}{_INDENT}({', '.join(map(number_text, pose))})" for pose in param.value]
    return "poses(\n" + ",\n".join(poses) + f",\n{indent})"


def to_text(program: Program) -> str:
    """The program as readable, editable text; :func:`from_text` reads it back to an equal program."""
    return _layout(program)[0]


def outline(program: Program) -> list[dict[str, Any]]:
    """Where each part of :func:`to_text`'s text is, with its provenance: one entry per program,
    subprogram and skill, in text order, ``{"kind", "path", "first", "head", "last", "provenance"}``
    (1-based lines: ``first`` the first of its ``@provenance`` lines, ``head`` the statement's
    first line, ``last`` the statement's last line; ``path`` ``""``, ``"sub"`` or ``"sub/skill"``).
    What the workbench shows when the pointer rests on a line.

    >>> from nrp.formats.program import Program
    >>> [(p["kind"], p["path"], p["head"]) for p in outline(Program.load("tests/data/programs/hang.json"))][:2]
    [('program', '', 3), ('subprogram', 'take_out', 12)]
    """
    return _layout(program)[1]


def _layout(program: Program) -> tuple[str, list[dict[str, Any]]]:
    """The text form and its :func:`outline`."""
    spans: list[dict[str, Any]] = []

    def element(kind: str, path: str, provenance: Provenance, head: list[str], indent: str) -> None:
        first = len(lines) + 1
        lines.extend(_provenance_lines(provenance, indent))
        spans.append({"kind": kind, "path": path, "first": first, "head": len(lines) + 1,
                      "last": len(lines) + len(head), "provenance": provenance.to_json()})
        lines.extend(head)

    header = [f"{name}={_string(getattr(program, name))}" for name in ("scene", "robot") if getattr(program, name)]
    lines = [f"# {FORMAT}"]
    element("program", "", program.provenance,
            [f"program {program.name}({', '.join(header)}):" if header else f"program {program.name}:"], "")
    if program.description:
        lines.append(_INDENT + _string(program.description))
    for sub in program.subprograms:
        task = f", task={_iri_text(sub.task)}" if sub.task else ""
        lines.append("")
        element("subprogram", sub.name, sub.provenance,
                [f"{_INDENT}subprogram {sub.name}(task_type={_iri_text(sub.task_type)}{task}):"], _INDENT)
        for skill in sub.skills:
            args = [f"{name}={_param_text(param, 3 * _INDENT)}" for name, param in skill.params.items()]
            element("skill", f"{sub.name}/{skill.name}", skill.provenance,
                    _call(f"{skill.name} = {skill.type}", args, 2 * _INDENT), 2 * _INDENT)
    return "\n".join(lines) + "\n", spans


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
                  "iri": "an IRI", "bool": "True or False", "list": "a list", "path": "a path",
                  "poses": "a path of poses"}
_LITERAL_OF_KIND = {"pose": "pose", "vector3": "vec", "scalar": "number", "int": "number", "bool": "bool",
                    "str": "str", "path": "path", "poses": "poses"}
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
    unit = literal.unit or {"pose": "m", "path": "rad", "poses": "m"}.get(spec.kind, "")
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
        if not NAME.match(token.text):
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
        if token.kind == "word" and token.text in ("path", "poses") and self.peek(1).text == "(":
            self.next()
            self.expect("op", "(")
            waypoints = [self.numbers()]
            while self.peek().text == "," and self.peek(1).text != ")":
                self.next()
                waypoints.append(self.numbers())
            if self.peek().text == ",":            # a trailing comma (one pose a line)
                self.next()
            self.expect("op", ")")
            return _Literal(token.text, tuple(waypoints), "", token)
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
            if not IRI.match(iri):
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
            raise self.error(token, error.message, param_path(sub, name.text, error.place)) from None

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
    nrp.formats.values.ProgramError: p.txt:3:25: s/g.width: expected unit 'm', got unit 'N'
    """
    first = text.lstrip().split("\n", 1)[0].strip()
    if first.startswith("# nrp-program/") and first != f"# {FORMAT}":
        raise ProgramError("", f"unsupported format {first[2:]!r} (expected {FORMAT})", source, 1, 1)
    return _Parser(text, source).program()
