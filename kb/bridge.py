"""The Python bridge to the nrp knowledge base (SWI-Prolog, via pyswip).

One :class:`KnowledgeBase` owns the embedded SWI-Prolog engine on a single
thread of its own: pyswip is not thread-safe, so every query, from any
Python thread, is handed to that thread and waited for. Queries cross the
boundary as text, answers come back as one JSON document (see
``kb/prolog/bridge.pl``), so values are plain Python ones:

- IRIs are **full IRI strings** (``"http://w3id.org/nrp/shop#HealingSalve"``),
  never CURIEs; use :func:`nrp.formats.namespaces.curie` to shorten one for display;
- numbers are ``int``/``float``, strings and other atoms ``str``, lists
  ``list``, unbound variables ``None``, other compound terms
  ``{"functor": str, "args": [...]}``.

Usage::

    from nrp.kb.bridge import KnowledgeBase

    with KnowledgeBase() as kb:                 # loads the bundled ontologies
        kb.query("subclass_of(shop:'HealingSalve', C)")
        # [{'C': 'http://w3id.org/nrp/shop#HealingSalve'}, ...]
        kb.ask("instance_of(X, shop:'Product')")    # False: no individuals yet
        kb.load("lab.ttl", graph="scene/lab")

A failing goal gives ``[]``; a goal that raises gives :class:`PrologError`
carrying Prolog's own message; one that runs out of time gives
:class:`QueryTimeout`.
"""

from __future__ import annotations

import atexit
import json
import os
import queue
import re
import threading
from concurrent.futures import Future
from pathlib import Path
from typing import Any, Callable, Iterable

from nrp.formats.errors import NrpError

PROLOG_DIR = Path(__file__).resolve().parent / "prolog"
ONTOLOGY_DIR = Path(__file__).resolve().parent / "ontologies"

Answer = dict[str, Any]


class PrologError(NrpError):
    """A goal raised a Prolog exception.

    ``type`` is the formal error's name (``"existence_error"``,
    ``"syntax_error"``, ...), ``message`` Prolog's own message text and
    ``term`` the exception term as Prolog prints it.
    """

    def __init__(self, type: str, message: str, term: str = ""):
        super().__init__("", message)
        self.type = type
        self.term = term


class QueryTimeout(PrologError):
    """A goal did not finish within its time limit."""


# Characters that quote_atom writes as \xHEX\ escapes: every control character (C0, DEL,
# C1) and the Unicode line and paragraph separators.
_ATOM_ESCAPED = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_SURROGATE = re.compile(r"[\ud800-\udfff]")


def quote_atom(text: str) -> str:
    """Return ``text`` as a quoted Prolog atom that reads back as exactly ``text``.

    ``quote_atom("it's")`` is ``'it\\'s'``; backslashes and quotes are escaped, and every
    control character (and U+2028, U+2029) becomes a hexadecimal escape (``"a\\rb"`` gives
    ``'a\\xd\\b'``), so the goal text holds no control character at all (pyswip passes it
    as a NUL-terminated C string). Other characters, non-BMP ones included, stay as they are.

    Raises ``ValueError`` for a lone surrogate (``"\\ud800"``): no Prolog atom holds one.
    """
    if not text.isascii() and (bad := _SURROGATE.search(text)):
        raise ValueError(f"lone surrogate U+{ord(bad[0]):04X} at index {bad.start()} cannot be a Prolog atom")
    escaped = text.replace("\\", "\\\\").replace("'", "\\'")
    if not escaped.isprintable():  # every character of _ATOM_ESCAPED is unprintable
        escaped = _ATOM_ESCAPED.sub(lambda m: f"\\x{ord(m[0]):x}\\", escaped)
    return "'" + escaped + "'"


def soma_dir_setting() -> Path | None:
    """The directory of the real SOMA/DUL files chosen by ``nrp kb import-soma``, if any.

    ``NRP_SOMA_DIR`` in the environment wins over the saved setting.
    """
    if os.environ.get("NRP_SOMA_DIR"):
        return Path(os.environ["NRP_SOMA_DIR"])
    config = config_path()
    if config.exists():
        value = json.loads(config.read_text()).get("soma_dir")
        return Path(value) if value else None
    return None


def config_path() -> Path:
    """Where nrp keeps user settings (``$XDG_CONFIG_HOME/nrp/config.json``)."""
    base = Path(os.environ.get("XDG_CONFIG_HOME", Path.home() / ".config"))
    return base / "nrp" / "config.json"


class _Engine:
    """The embedded SWI-Prolog and the one thread that owns it, for the whole process.

    SWI-Prolog is embedded once per process; its owner thread runs every
    job handed to it, in order, and at exit shuts Prolog down from that same
    thread (so SWI-Prolog's clean-up finds no foreign threads).
    """

    def __init__(self) -> None:
        self.jobs: queue.SimpleQueue = queue.SimpleQueue()
        started: Future = Future()
        self.thread = threading.Thread(target=self._serve, args=(started,), name="prolog-owner", daemon=True)
        self.thread.start()
        started.result()
        atexit.register(self.shutdown)

    def _serve(self, started: Future) -> None:
        try:
            from pyswip import Prolog

            prolog = Prolog()
            for module in ("nrp", "bridge"):
                path = (PROLOG_DIR / module).as_posix()
                list(prolog.query(f"use_module(user:{quote_atom(path)})"))
            list(prolog.query("use_module(user:library(semweb/rdf11))"))
        except BaseException as exc:  # report start-up failures to the creator
            started.set_exception(exc)
            return
        started.set_result(None)
        while True:
            job = self.jobs.get()
            if job is None:
                return
            func, future = job
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(func(prolog))
                except BaseException as exc:
                    future.set_exception(exc)

    def run(self, func: Callable[[Any], Any]) -> Any:
        """Run ``func(prolog)`` on the owner thread and return its result."""
        if threading.current_thread() is self.thread:
            raise RuntimeError("re-entrant knowledge-base call from inside a query")
        if not self.thread.is_alive():
            raise RuntimeError("the Prolog engine has shut down")
        future: Future = Future()
        self.jobs.put((func, future))
        return future.result()

    def shutdown(self) -> None:
        if self.thread.is_alive():
            from pyswip.core import PL_cleanup

            self.run(lambda prolog: PL_cleanup(0))
            self.jobs.put(None)
            self.thread.join()


_engine: _Engine | None = None
_engine_lock = threading.Lock()


def _get_engine() -> _Engine:
    global _engine
    with _engine_lock:
        if _engine is None:
            _engine = _Engine()
        return _engine


class KnowledgeBase:
    """The nrp knowledge base in an embedded SWI-Prolog, owned by one thread.

    Args:
        load_ontologies: load the bundled ontologies on start.
        soma_dir: a folder with the real ``SOMA.owl`` and ``DUL.owl`` to load
            instead of our upper module; defaults to :func:`soma_dir_setting`.
        timeout: default time limit of a query, in seconds.

    SWI-Prolog is embedded once per process, so only one ``KnowledgeBase``
    may be open at a time: create one and share it; it is safe to call from
    any number of threads. A new ``KnowledgeBase`` (after :meth:`close`)
    starts with an empty triple store.
    """

    _open_lock = threading.Lock()
    _open = False

    def __init__(self, *, load_ontologies: bool = True, soma_dir: str | Path | None = None,
                 timeout: float = 10.0):
        with KnowledgeBase._open_lock:
            if KnowledgeBase._open:
                raise RuntimeError("a KnowledgeBase is already open in this process; share it")
            KnowledgeBase._open = True
        self.timeout = timeout
        self._closed = False
        self._engine = _get_engine()
        self._engine.run(lambda prolog: list(prolog.query("rdf_reset_db")))
        if load_ontologies:
            self.load_ontologies(soma_dir if soma_dir is not None else soma_dir_setting())

    def _submit(self, func: Callable[[Any], Any]) -> Any:
        if self._closed:
            raise RuntimeError("this KnowledgeBase is closed")
        return self._engine.run(func)

    # ----------------------------------------------------------------- queries
    def query(self, goal: str, *, max_answers: int = 10_000, timeout: float | None = None) -> list[Answer]:
        """All answers of ``goal`` (Prolog text, without the final full stop).

        Each answer maps the goal's named variables (not ``_X``) to Python
        values. At most ``max_answers`` are returned: see :meth:`query_page`
        to know whether more exist.
        """
        return self.query_page(goal, max_answers=max_answers, timeout=timeout)[0]

    def query_page(self, goal: str, *, max_answers: int = 10_000,
                   timeout: float | None = None) -> tuple[list[Answer], bool]:
        """Like :meth:`query`, and also whether more than ``max_answers`` answers exist."""
        limit = self.timeout if timeout is None else timeout
        text = f"bridge:answer_json({quote_atom(goal)}, {int(max_answers)}, {float(limit)!r}, J)"

        def run(prolog: Any) -> str:
            (result,) = list(prolog.query(text))  # read fully: pyswip allows one open query
            value = result["J"]
            return value.decode() if isinstance(value, bytes) else str(value)

        reply = json.loads(self._submit(run))
        if "error" in reply:
            err = reply["error"]
            cls = QueryTimeout if err["type"] == "time_limit_exceeded" else PrologError
            raise cls(err["type"], err["message"], err["term"])
        return reply["answers"], reply["truncated"]

    def query_one(self, goal: str, *, timeout: float | None = None) -> Answer | None:
        """The first answer of ``goal``, or ``None`` if it fails."""
        answers = self.query(goal, max_answers=1, timeout=timeout)
        return answers[0] if answers else None

    def ask(self, goal: str, *, timeout: float | None = None) -> bool:
        """Whether ``goal`` has at least one answer."""
        return self.query_one(goal, timeout=timeout) is not None

    # ------------------------------------------------------------------ graphs
    def load_ontologies(self, soma_dir: str | Path | None = None) -> None:
        """(Re)load the bundled ontologies, with the real SOMA/DUL from ``soma_dir`` if given."""
        if soma_dir is None:
            self.query("nrp_load_ontologies")
        else:
            self.query(f"nrp_load_ontologies([soma_dir({quote_atom(str(Path(soma_dir).resolve()))})])",
                       timeout=max(self.timeout, 60.0))

    def load(self, path: str | Path, *, graph: str) -> None:
        """Load an RDF file (``.ttl``, ``.owl``, ``.rdf``, ``.nt``) into ``graph``, all or nothing."""
        self.query(f"kb_load({quote_atom(str(Path(path).resolve()))}, {quote_atom(graph)})")

    def load_all(self, files: Iterable[tuple[str | Path, str]]) -> None:
        """Load several ``(path, graph)`` pairs in one transaction."""
        pairs = ", ".join(f"{quote_atom(str(Path(p).resolve()))}-{quote_atom(g)}" for p, g in files)
        self.query(f"kb_load_all([{pairs}])")

    def unload(self, graph: str) -> None:
        """Drop every triple of ``graph``."""
        self.query(f"kb_unload({quote_atom(graph)})")

    def graphs(self) -> dict[str, int]:
        """The named graphs and their triple counts."""
        return {a["G"]: a["N"] for a in self.query("kb_loaded(G, N)")}

    def save(self, path: str | Path) -> None:
        """Save a snapshot of the whole knowledge base to ``path``."""
        self.query(f"kb_save({quote_atom(str(Path(path).resolve()))})")

    def restore(self, path: str | Path) -> None:
        """Replace the knowledge base by the snapshot at ``path``."""
        self.query(f"kb_restore({quote_atom(str(Path(path).resolve()))})")

    def consult(self, path: str | Path) -> None:
        """Load a Prolog source file into the engine (module-qualified files keep their module)."""
        self.query(f"use_module(user:{quote_atom(Path(path).resolve().as_posix())})")

    # --------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close this knowledge base; a new one may be opened afterwards."""
        if not self._closed:
            self._closed = True
            with KnowledgeBase._open_lock:
                KnowledgeBase._open = False

    def __enter__(self) -> "KnowledgeBase":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
