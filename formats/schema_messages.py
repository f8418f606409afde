"""JSON Schema errors as short messages with their places, for every schema of nrp's formats.

:func:`first_error` picks the error to report (the first in document order, keys given
in ``first`` before all others) and says it as ``(place, message)``; a schema's
``title`` names its instance in the message (``"unknown state type 'touch' (expected
one of contact, ...)"``), ``description`` explains a pattern, and a ``description``
without a ``title`` says what a value must be where its size or shape is wrong:

>>> from jsonschema.validators import validator_for
>>> schema = {"type": "object", "required": ["id"], "additionalProperties": False,
...           "properties": {"id": {"type": "string", "title": "id"}, "n": {"type": "integer"}}}
>>> first_error(validator_for(schema)(schema), {"id": "a", "n": 1.5})
('n', 'expected an integer, got 1.5')
>>> first_error(validator_for(schema)(schema), {"id": "a", "x": 0})
('x', "unknown key 'x'")
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from jsonschema import ValidationError

from nrp.formats.json_text import JsonPath, json_place, show

__all__ = ["finite", "first_error", "schema_message"]

_JSON_TYPES = {
    "object": "an object", "array": "an array", "string": "a string", "number": "a number",
    "integer": "an integer", "boolean": "a boolean", "null": "null",
}
_NUMBER_TYPES = frozenset({int, float})


def finite(value: int | float) -> bool:
    """Whether a JSON number is finite (an integer beyond the float range is not)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def first_error(validator: Any, data: Any, first: Iterable[str] = ()) -> tuple[str, str] | None:
    """``(place, message)`` of the error of ``data`` to report, or ``None`` if it is valid.

    Errors under the top-level keys ``first`` come before the others (a trace's unknown
    ``format`` explains everything else); then document order.
    """
    errors = [(_error_path(error), error) for error in validator.iter_errors(data)]
    if not errors:
        return None
    position = _DocumentOrder(data).position
    ahead = tuple(first)
    path, error = min(errors, key=lambda item: (not (item[0][:1] and item[0][0] in ahead), position(item[0])))
    return json_place(path), schema_message(error)


def schema_message(error: ValidationError) -> str:
    """A short message for ``error``; a schema's ``title`` names its instance."""
    value, expected, title = error.instance, error.validator_value, error.schema.get("title")
    described = error.schema.get("description") if not title else None   # says what a value must be
    match error.validator:
        case "required":
            key = next(key for key in expected if key not in value)
            return f"missing required key {key!r}" + (f" for a {title}" if title else "")
        case "additionalProperties":
            return f"unknown key {_unknown_keys(error)[0]!r}"
        case "type" if type(value) in _NUMBER_TYPES and not finite(value):
            return f"non-finite {title or 'number'} {show(value)}"
        case "type":
            wanted = [expected] if isinstance(expected, str) else expected
            return f"expected {' or '.join(_JSON_TYPES[name] for name in wanted)}, got {show(value)}"
        case "minimum" if title:
            return f"negative {title} {show(value)}" if expected == 0 else f"{title} {show(value)} is below {expected}"
        case "const" if title:
            return f"unknown {title} {show(value)} (expected {show(expected)})"
        case "const":
            return f"expected {show(expected)}, got {show(value)}"
        case "enum" if title:
            return f"unknown {title} {show(value)} (expected one of {', '.join(map(str, expected))})"
        case "enum":
            return f"expected one of {', '.join(map(repr, expected))}, got {show(value)}"
        case "pattern" if title:
            return f"invalid {title} {show(value)}: {error.schema.get('description', 'malformed')}"
        case "minLength" if title:
            return f"empty {title}"
        case "minItems" | "maxItems" | "pattern" | "minimum" | "maximum" | "oneOf" | "anyOf" if described:
            return described
        case "minItems":
            return f"expected at least {expected} entries, got {len(value)}"
        case "maxItems":
            return f"expected at most {expected} entries, got {len(value)}"
        case "uniqueItems":
            return f"entries must be distinct, got {show(value)}"
        case "not" if title:
            return f"{error.path[-1]!r} is a {title}"
        case _:
            return error.schema.get("description", error.message)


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
