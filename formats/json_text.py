"""Strict JSON reading, for every document nrp takes from outside (traces, request bodies).

:func:`parse_json` refuses what Python's ``json`` would let through or choke on, each with
the place named: duplicate keys in an object (the path), ``NaN`` / ``Infinity``, integers
too long for Python to convert (``sys.get_int_max_str_digits()``, 4300 digits), nesting
deeper than :data:`MAX_DEPTH` and raw control characters in strings (line and column):

>>> parse_json('{"a": [1, 2.5, "x"]}', "demo.json")
{'a': [1, 2.5, 'x']}
>>> parse_json('{"a": 1, "a": 2}', "demo.json")
Traceback (most recent call last):
    ...
nrp.formats.errors.InputError: demo.json: a: duplicate key 'a'
>>> parse_json('[' * 101 + ']' * 101, "body")
Traceback (most recent call last):
    ...
nrp.formats.errors.InputError: body: line 1 column 101: JSON arrays and objects nested deeper than 100 levels

:func:`json_place` writes a path into a document the way every error message does:

>>> json_place(("tf", "Box_0", "pose", 17)), json_place(("objects", 0, "SM Salve (7)"))
('tf.Box_0.pose[17]', 'objects[0]["SM Salve (7)"]')
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Iterable
from typing import Any, NoReturn

import numpy as np

from nrp.formats.errors import InputError

__all__ = ["MAX_DEPTH", "JsonPath", "json_place", "line_column", "parse_json", "show"]

JsonPath = tuple[str | int, ...]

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
_PLAIN_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


class _NonFiniteConstant(Exception):
    """``NaN``, ``Infinity`` or ``-Infinity``, which Python's json accepts but JSON does not."""


def _reject_constant(name: str) -> NoReturn:
    raise _NonFiniteConstant(name)


def parse_json(text: str, source: str, error: type[InputError] = InputError) -> Any:
    """Parse JSON ``text`` strictly (see the module docstring); ``source`` names the input.

    Raises ``error`` (an :class:`InputError` class, e.g. ``TraceError``) naming the place.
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
        raise error(place, f"malformed JSON: {_decode_message(exc)}", source) from None
    except _NonFiniteConstant as exc:
        match = next(m for m in _STRING_OR_CONSTANT.finditer(text) if m[1])
        message = f"malformed JSON: non-finite number {exc} is not allowed"
        raise error(line_column(text, match.start()), message, source) from None
    except RecursionError:
        if (problem := _depth_error(text)) is None:
            raise  # not from nesting: a genuine bug
        raise error(*problem, source) from None
    except ValueError as exc:  # only int() raises another ValueError: too many digits
        problem = _integer_error(text) or ("", f"malformed JSON: {exc}")
        raise error(*problem, source) from None
    if problem := _depth_error(text):
        raise error(*problem, source)
    if duplicates:
        path = _path_of_duplicate(data, duplicates)
        raise error(json_place(path), f"duplicate key {path[-1]!r}", source)
    return data


def json_place(path: Iterable[str | int]) -> str:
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


def show(value: Any, limit: int = 40) -> str:
    """``value`` for a message: strings as Python literals like ids elsewhere, the rest as JSON."""
    text = repr(value) if isinstance(value, str) else json.dumps(value, default=repr)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def line_column(text: str, index: int) -> str:
    """``"line L column C"`` of ``text[index]`` (both from 1)."""
    line = text.count("\n", 0, index) + 1
    return f"line {line} column {index - text.rfind(chr(10), 0, index)}"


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


def _max_depth(text: str) -> int:
    """How deeply the arrays and objects of the JSON ``text`` nest (brackets in strings aside)."""
    brackets = _JSON_STRING.sub('""', text).encode("utf-8").translate(None, _NOT_BRACKET)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets, dtype=np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1).astype(np.int32)
    return int(np.cumsum(steps).max())


def _depth_error(text: str) -> tuple[str, str] | None:
    """``(place, message)`` for ``text`` nesting deeper than :data:`MAX_DEPTH`, at the first
    bracket too deep; ``None`` if it does not."""
    if _max_depth(text) <= MAX_DEPTH:
        return None
    depth = 0
    for match in _STRING_OR_BRACKET.finditer(text):
        if match[1]:
            depth += 1
            if depth > MAX_DEPTH:
                return line_column(text, match.start()), f"JSON arrays and objects nested deeper than {MAX_DEPTH} levels"
        elif match[0] in "]}":
            depth -= 1
    return None


def _integer_error(text: str) -> tuple[str, str] | None:
    """``(place, message)`` for the first integer of ``text`` with more digits than Python converts."""
    limit = sys.get_int_max_str_digits()
    for match in _STRING_OR_NUMBER.finditer(text):
        digits = match[1] and len(match[1].lstrip("-"))
        if digits and digits > limit and not (match[2] or match[3]):
            return line_column(text, match.start()), f"number out of range: an integer of {digits} digits"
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
