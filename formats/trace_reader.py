"""Reading demonstration traces (``nrp-trace/1``), one file or many without stopping on a bad one.

>>> from nrp.formats.trace_reader import read_trace, read_traces
>>> trace = read_trace("tests/data/traces/valid_hang.json")
>>> trace.duration
3.0
>>> traces, errors = read_traces(["a.json", "b.json.gz"])   # doctest: +SKIP

Data that is already parsed goes through :func:`load_trace`; pass ``known_class`` to
reject types the knowledge base does not know:

>>> load_trace(data, source="upload", known_class=kb.is_class)  # doctest: +SKIP

Only the first error is reported, as a :class:`~nrp.formats.trace.TraceError`. The JSON is
read strictly (:func:`nrp.formats.json_text.parse_json`: line and column for bad syntax,
NaN / Infinity, integers too long for Python and nesting deeper than
:data:`~nrp.formats.json_text.MAX_DEPTH`; the path of a duplicate key), then checked as
:mod:`nrp.formats.trace_checks` describes.
"""

from __future__ import annotations

import gzip
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from nrp.formats.json_text import parse_json
from nrp.formats.trace import KnownClass, Trace, TraceError
from nrp.formats.trace_checks import check_trace

__all__ = ["load_trace", "parse_trace_json", "read_trace", "read_traces"]


def parse_trace_json(text: str, source: str) -> Any:
    """Parse a trace's JSON text strictly; a :class:`TraceError` naming the place."""
    return parse_json(text, source, TraceError)


def read_trace(path: str | Path, known_class: KnownClass | None = None) -> Trace:
    """Read and validate the trace file ``path`` (``.json`` or ``.json.gz``).

    >>> read_trace("demo.json", known_class=lambda iri: iri in kb_classes)  # doctest: +SKIP

    Raises :class:`TraceError` for an unreadable file or an invalid trace.
    """
    path = Path(path)
    source = str(path)
    return load_trace(parse_trace_json(_read_text(path), source), source, known_class)


def load_trace(
    data: Any, source: str = "<dict>", known_class: KnownClass | None = None
) -> Trace:
    """Validate already-parsed JSON ``data`` (dicts, lists, str, int, float, None).

    >>> load_trace(json.loads(text), source="upload.json")  # doctest: +SKIP

    ``source`` names the data in error messages. Raises :class:`TraceError`.
    """
    return check_trace(data, source, known_class)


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
