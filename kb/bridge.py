"""The Python bridge to the nrp knowledge base (SWI-Prolog, via pyswip).

One :class:`KnowledgeBase` holds the embedded SWI-Prolog (started by a thread of
its own). A query runs on the calling Python thread, in a Prolog engine of that
thread, one query at a time under one lock (SWI-Prolog's C interface through
ctypes; pyswip only embeds Prolog and is not thread-safe). Queries cross the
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
from typing import Any, Iterable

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


class _CInterface:
    """The few SWI-Prolog C functions a query needs, called through ctypes.

    A query is one call of ``bridge:answer_json/4`` with the goal text as a Prolog string
    and the JSON reply read back as a string: no goal text for pyswip to parse, no term
    conversion (pyswip only embeds SWI-Prolog). ctypes releases the GIL during the call.
    """

    PL_Q_NODEBUG, PL_Q_CATCH_EXCEPTION = 0x0004, 0x0008
    PL_STRING, REP_UTF8 = 6, 0x00100000
    CVT_STRING, BUF_MALLOC = 0x00000002, 0x00020000
    PL_CLEANUP_NO_RECLAIM_MEMORY = 0x10000

    def __init__(self, lib: Any) -> None:
        from ctypes import POINTER, c_char_p, c_double, c_int, c_int64, c_size_t, c_uint, c_void_p

        def fn(name: str, restype: Any, *argtypes: Any) -> Any:
            f = lib[name]                  # a fresh function pointer: pyswip's own stay as they are
            f.restype, f.argtypes = restype, list(argtypes)
            return f

        self.open_frame = fn("PL_open_foreign_frame", c_size_t)
        self.discard_frame = fn("PL_discard_foreign_frame", None, c_size_t)
        self.new_term_refs = fn("PL_new_term_refs", c_size_t, c_int)
        self.put_chars = fn("PL_put_chars", c_int, c_size_t, c_int, c_size_t, c_char_p)
        self.put_int64 = fn("PL_put_int64", c_int, c_size_t, c_int64)
        self.put_float = fn("PL_put_float", c_int, c_size_t, c_double)
        self.predicate = fn("PL_predicate", c_void_p, c_char_p, c_int, c_char_p)
        self.call_predicate = fn("PL_call_predicate", c_int, c_void_p, c_int, c_void_p, c_size_t)
        self.get_nchars = fn("PL_get_nchars", c_int, c_size_t, POINTER(c_size_t), POINTER(c_char_p), c_uint)
        self.free = fn("PL_free", None, c_void_p)
        self.thread_self = fn("PL_thread_self", c_int)
        self.attach_engine = fn("PL_thread_attach_engine", c_int, c_void_p)
        self.destroy_engine = fn("PL_thread_destroy_engine", c_int)
        self.cleanup = fn("PL_cleanup", c_int, c_int)
        self._answer_json = None

    def answer_json(self, goal: str, max_answers: int, time_limit: float) -> str:
        """The JSON text of ``bridge:answer_json(Goal, Max, TimeLimit, J)`` on this thread's engine."""
        from ctypes import byref, c_char_p, c_size_t, string_at

        if self._answer_json is None:
            self._answer_json = self.predicate(b"answer_json", 4, b"bridge")
        text = goal.encode("utf-8")
        fid = self.open_frame()
        try:
            t = self.new_term_refs(4)
            if not (self.put_chars(t, self.PL_STRING | self.REP_UTF8, len(text), text)
                    and self.put_int64(t + 1, int(max_answers)) and self.put_float(t + 2, float(time_limit))):
                raise MemoryError("SWI-Prolog could not hold the goal")
            if not self.call_predicate(None, self.PL_Q_NODEBUG | self.PL_Q_CATCH_EXCEPTION, self._answer_json, t):
                raise RuntimeError("bridge:answer_json/4 failed, which it never does")
            length, chars = c_size_t(), c_char_p()
            if not self.get_nchars(t + 3, byref(length), byref(chars), self.CVT_STRING | self.REP_UTF8 | self.BUF_MALLOC):
                raise RuntimeError("bridge:answer_json/4 answered no string")
            try:
                return string_at(chars, length.value).decode("utf-8")
            finally:
                self.free(chars)
        finally:
            self.discard_frame(fid)


class _ThreadEngine:
    """A calling thread's own Prolog engine, destroyed (in that thread) when the thread ends."""

    def __init__(self, c: _CInterface) -> None:
        self.c = c
        self.attached = c.thread_self() == -1 and c.attach_engine(None) >= 0

    def __del__(self) -> None:
        if self.attached:
            self.c.destroy_engine()


class _Engine:
    """The embedded SWI-Prolog, for the whole process.

    SWI-Prolog is embedded once per process by its owner thread, which loads the knowledge
    base's Prolog and at exit shuts Prolog down. Queries run on the *caller's* thread, each
    thread with a Prolog engine of its own (attached at its first query, destroyed when it
    ends), one query at a time under one lock: the safety of a single owner without the two
    thread hand-offs per query (about 0.2 ms on a busy 2-core machine).
    """

    def __init__(self) -> None:
        self.jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.lock = threading.Lock()
        self.local = threading.local()
        self.c: _CInterface | None = None
        started: Future = Future()
        self.thread = threading.Thread(target=self._serve, args=(started,), name="prolog-owner", daemon=True)
        self.thread.start()
        started.result()
        atexit.register(self.shutdown)

    def _serve(self, started: Future) -> None:
        try:
            from pyswip import Prolog
            from pyswip.core import _lib

            prolog = Prolog()
            for module in ("nrp", "bridge"):
                path = (PROLOG_DIR / module).as_posix()
                list(prolog.query(f"use_module(user:{quote_atom(path)})"))
            list(prolog.query("use_module(user:library(semweb/rdf11))"))
            self.c = _CInterface(_lib)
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
                    future.set_result(func())
                except BaseException as exc:
                    future.set_exception(exc)

    def answer_json(self, goal: str, max_answers: int, time_limit: float) -> str:
        """``bridge:answer_json/4`` of ``goal`` on the calling thread (see the class docstring)."""
        if not self.thread.is_alive():
            raise RuntimeError("the Prolog engine has shut down")
        with self.lock:
            if threading.current_thread() is not self.thread and getattr(self.local, "engine", None) is None:
                self.local.engine = _ThreadEngine(self.c)
            return self.c.answer_json(goal, max_answers, time_limit)

    def shutdown(self) -> None:
        if self.thread.is_alive():
            with self.lock:
                engine = getattr(self.local, "engine", None)   # this thread's (the main thread's, at exit)
                if engine is not None:
                    self.local.engine = None
                    del engine
            future: Future = Future()
            self.jobs.put((lambda: self.c.cleanup(self.c.PL_CLEANUP_NO_RECLAIM_MEMORY), future))
            future.result()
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
        self.query("rdf_reset_db")
        if load_ontologies:
            self.load_ontologies(soma_dir if soma_dir is not None else soma_dir_setting())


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
        if self._closed:
            raise RuntimeError("this KnowledgeBase is closed")
        limit = self.timeout if timeout is None else timeout
        reply = json.loads(self._engine.answer_json(goal, max_answers, limit))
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
