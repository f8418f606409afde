"""What the server keeps: traces, programs and jobs, in one SQLite file.

Usage::

    from nrp.api.store import Store

    store = Store("data/nrp.sqlite3")               # creates the file and tables
    tid, created = store.add_trace(data, trace_id="hang_healingsalve_s0100")   # a validated document
    pid = store.add_program(trace=tid, scene="lab", options={"max_candidates": 200},
                            program=program.to_json(), text=to_text(program), report=report.to_json())
    store.program(pid)["program"]                   # the nrp-program/1 document
    jid = store.add_job("synthesize", {"trace": tid, "scene": "lab"})
    store.update_job(jid, state="running", progress=0.5, message="grounding")
    store.add_frames(jid, [(0.0, jpeg_bytes), ...])  # the rendered frames of a run job
    store.frame(jid, 0)                              # {"time": 0.0, "type": "image/jpeg", "body": b"..."}

Design:

- **Ids** are made here, never taken from a client: a trace's id is ``t-`` and the first
  32 hex digits of the SHA-256 of its canonical JSON text (so the same trace submitted
  twice is one trace), programs and jobs get ``p-``/``j-`` and a random UUID. Every id a
  client sends is checked against :data:`ID_PATTERN` first (:func:`check_id`); ids are
  only ever SQL parameters, never file names.
- **Durability**: WAL journal, one connection shared by the server's threads behind a lock
  (SQLite serialises writers anyway); every method is one transaction.
- **Restart**: :meth:`Store.interrupt_unfinished` (called when a server starts) marks the
  jobs that were ``queued`` or ``running`` when the previous server stopped as
  ``interrupted``; nothing else changes, so stored traces and programs survive.

Job states: ``queued`` -> ``running`` -> ``done`` | ``failed`` | ``cancelled``, or
``interrupted`` (the server stopped first). JSON columns hold JSON text; the accessors
return parsed values.
"""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Any

__all__ = ["ID_PATTERN", "FINAL_STATES", "Store", "check_id", "trace_key"]

#: The shape of every id the store hands out: a kind letter, a dash, 32 hex digits.
ID_PATTERN = re.compile(r"[tpjs]-[0-9a-f]{32}")
#: Job states after which nothing changes any more.
FINAL_STATES = frozenset({"done", "failed", "cancelled", "interrupted"})

_SCHEMA = """
CREATE TABLE IF NOT EXISTS traces (
    id TEXT PRIMARY KEY, trace_id TEXT NOT NULL, created REAL NOT NULL,
    size INTEGER NOT NULL, body TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS programs (
    id TEXT PRIMARY KEY, trace TEXT, scene TEXT NOT NULL, options TEXT NOT NULL,
    source TEXT NOT NULL, parent TEXT, created REAL NOT NULL, name TEXT NOT NULL,
    program TEXT NOT NULL, text TEXT NOT NULL, report TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS programs_by_request ON programs (trace, scene, options, source);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, state TEXT NOT NULL, params TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',
    result TEXT, error TEXT, created REAL NOT NULL, started REAL, finished REAL);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, created REAL NOT NULL, updated REAL NOT NULL,
    data TEXT NOT NULL, reply TEXT NOT NULL, job TEXT, program TEXT);
CREATE TABLE IF NOT EXISTS frames (
    job TEXT NOT NULL, number INTEGER NOT NULL, time REAL NOT NULL, type TEXT NOT NULL, body BLOB NOT NULL,
    PRIMARY KEY (job, number));
"""


def check_id(value: str, kind: str) -> str:
    """``value`` if it is an id of ``kind`` (``"t"``, ``"p"``, ``"j"``), else ``ValueError``.

    >>> check_id("p-" + "0" * 32, "p")
    'p-00000000000000000000000000000000'
    """
    if not isinstance(value, str) or not ID_PATTERN.fullmatch(value) or value[0] != kind:
        raise ValueError(f"{value!r} is not a {_KIND_NAMES[kind]} id ({kind}- and 32 hex digits)")
    return value


_KIND_NAMES = {"t": "trace", "p": "program", "j": "job", "s": "session"}


def trace_key(data: Any) -> str:
    """The id of a trace document: ``t-`` + SHA-256 (32 hex digits) of its canonical JSON."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return "t-" + hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


def _dumps(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


#: The columns of the programs and jobs tables that hold JSON.
_PROGRAM_JSON = ("options", "program", "report")
_JOB_JSON = ("params", "result", "error")
_SESSION_JSON = ("data", "reply")


def _decoded(columns: tuple[str, ...], row: sqlite3.Row) -> dict[str, Any]:
    """A row as a dict, its JSON ``columns`` decoded."""
    out = dict(row)
    for column in columns:
        out[column] = _loads(out[column])
    return out


def _loads(text: str | None) -> Any:
    return None if text is None else json.loads(text)


class Store:
    """The SQLite store at ``path`` (created with its tables if missing); thread-safe."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_SCHEMA)

    def _run(self, sql: str, params: tuple = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, params).fetchall()

    def _write(self, sql: str, params: tuple = ()) -> int:
        """Run one statement in its own transaction; the number of rows changed."""
        with self._lock:
            with self._db:
                self._db.execute("BEGIN IMMEDIATE")
                return self._db.execute(sql, params).rowcount

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ----------------------------------------------------------------- traces
    def add_trace(self, data: Any, *, trace_id: str) -> tuple[str, bool]:
        """Store a validated trace document; its id and whether it is new (not stored before)."""
        key = trace_key(data)
        body = json.dumps(data, separators=(",", ":"), ensure_ascii=False)
        changed = self._write("INSERT OR IGNORE INTO traces (id, trace_id, created, size, body) VALUES (?,?,?,?,?)",
                              (key, trace_id, time.time(), len(body.encode("utf-8")), body))
        return key, changed == 1

    def trace(self, key: str, *, body: bool = False) -> dict[str, Any] | None:
        """A trace's metadata (``id``, ``trace_id``, ``created``, ``size``; ``body`` text if asked)."""
        rows = self._run("SELECT * FROM traces WHERE id = ?", (key,))
        if not rows:
            return None
        row = dict(rows[0])
        if not body:
            del row["body"]
        return row

    def traces(self, limit: int = 100) -> list[dict[str, Any]]:
        """The newest traces' metadata, newest first."""
        rows = self._run("SELECT id, trace_id, created, size FROM traces ORDER BY created DESC LIMIT ?", (limit,))
        return [dict(r) for r in rows]

    # --------------------------------------------------------------- programs
    def add_program(self, *, trace: str | None, scene: str, options: dict[str, Any], program: dict[str, Any],
                    text: str, report: dict[str, Any], source: str = "synthesis", parent: str | None = None) -> str:
        """Store a program (``source`` ``synthesis`` or ``optimization``); its new id."""
        key = "p-" + uuid.uuid4().hex
        self._write("INSERT INTO programs (id, trace, scene, options, source, parent, created, name, program, text,"
                    " report) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                    (key, trace, scene, _dumps(options), source, parent, time.time(), program.get("name", ""),
                     _dumps(program), text, _dumps(report)))
        return key

    def program(self, key: str) -> dict[str, Any] | None:
        """Everything stored about a program, JSON columns parsed."""
        rows = self._run("SELECT * FROM programs WHERE id = ?", (key,))
        return _decoded(_PROGRAM_JSON, rows[0]) if rows else None

    def add_synthesis(self, *, trace: str, scene: str, options: dict[str, Any], output: dict[str, Any]) -> list[str]:
        """Store the programs of a synthesis (``api.tasks.synthesize_trace`` output), each with the
        report; their ids in order (empty if nothing grounded: then nothing is stored)."""
        return [self.add_program(trace=trace, scene=scene, options=options, program=p["program"], text=p["text"],
                                 report=output["report"]) for p in output["programs"]]

    def find_programs(self, *, trace: str, scene: str, options: dict[str, Any]) -> list[dict[str, Any]]:
        """The synthesized programs of exactly this request, in the order synthesis found them
        (the synthesis cache); ``[]`` if it was not made yet."""
        rows = self._run("SELECT * FROM programs WHERE trace = ? AND scene = ? AND options = ? AND source = "
                         "'synthesis' ORDER BY rowid", (trace, scene, _dumps(options)))
        return [_decoded(_PROGRAM_JSON, r) for r in rows]

    def programs(self, *, trace: str | None = None, scene: str | None = None, limit: int = 100) -> list[dict]:
        """Program summaries (no documents), newest first, optionally of one trace and/or scene."""
        where, params = [], []
        for column, value in (("trace", trace), ("scene", scene)):
            if value is not None:
                where.append(f"{column} = ?")
                params.append(value)
        sql = ("SELECT id, trace, scene, source, parent, created, name FROM programs"
               + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY created DESC LIMIT ?")
        return [dict(r) for r in self._run(sql, (*params, limit))]


    # ------------------------------------------------------------------- jobs
    def add_job(self, kind: str, params: dict[str, Any]) -> str:
        """A new ``queued`` job; its id."""
        key = "j-" + uuid.uuid4().hex
        self._write("INSERT INTO jobs (id, kind, state, params, created) VALUES (?,?,?,?,?)",
                    (key, kind, "queued", _dumps(params), time.time()))
        return key

    def update_job(self, key: str, *, state: str | None = None, progress: float | None = None,
                   message: str | None = None, result: Any = None, error: dict[str, Any] | None = None) -> bool:
        """Change a job that is not final yet; whether it changed. ``running`` sets ``started``,
        a final state sets ``finished``."""
        sets, params = [], []
        now = time.time()
        if state is not None:
            sets.append("state = ?")
            params.append(state)
            if state == "running":
                sets.append("started = ?")
                params.append(now)
            elif state in FINAL_STATES:
                sets.append("finished = ?")
                params.append(now)
        for column, value in (("progress", progress), ("message", message)):
            if value is not None:
                sets.append(f"{column} = ?")
                params.append(value)
        for column, value in (("result", result), ("error", error)):
            if value is not None:
                sets.append(f"{column} = ?")
                params.append(_dumps(value))
        if not sets:
            return False
        final = ",".join(f"'{s}'" for s in sorted(FINAL_STATES))
        return self._write(f"UPDATE jobs SET {', '.join(sets)} WHERE id = ? AND state NOT IN ({final})",
                           (*params, key)) == 1

    def job(self, key: str) -> dict[str, Any] | None:
        """A job: ``id kind state params progress message result error created started finished``."""
        rows = self._run("SELECT * FROM jobs WHERE id = ?", (key,))
        return _decoded(_JOB_JSON, rows[0]) if rows else None

    def jobs(self, *, state: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """Jobs, newest first, optionally only those in ``state``."""
        if state is None:
            rows = self._run("SELECT * FROM jobs ORDER BY created DESC LIMIT ?", (limit,))
        else:
            rows = self._run("SELECT * FROM jobs WHERE state = ? ORDER BY created DESC LIMIT ?", (state, limit))
        return [_decoded(_JOB_JSON, r) for r in rows]

    # ----------------------------------------------------------------- frames
    def add_frames(self, job: str, frames: list[tuple[float, bytes]], content_type: str = "image/jpeg") -> int:
        """Store the rendered frames of job ``job`` (``(time, image bytes)``, numbered from 0) in
        one transaction, replacing any it had; how many."""
        with self._lock:
            with self._db:
                self._db.execute("BEGIN IMMEDIATE")
                self._db.execute("DELETE FROM frames WHERE job = ?", (job,))
                self._db.executemany("INSERT INTO frames (job, number, time, type, body) VALUES (?,?,?,?,?)",
                                     [(job, i, float(t), content_type, sqlite3.Binary(body))
                                      for i, (t, body) in enumerate(frames)])
        return len(frames)

    def frame(self, job: str, number: int) -> dict[str, Any] | None:
        """Frame ``number`` of job ``job``: ``time`` (s), content ``type`` and ``body`` bytes; None if absent."""
        rows = self._run("SELECT time, type, body FROM frames WHERE job = ? AND number = ?", (job, number))
        return {"time": rows[0]["time"], "type": rows[0]["type"], "body": bytes(rows[0]["body"])} if rows else None

    def interrupt_unfinished(self, message: str = "the server stopped before the job finished") -> list[str]:
        """Mark every ``queued`` or ``running`` job ``interrupted``; their ids."""
        keys = [r["id"] for r in self._run("SELECT id FROM jobs WHERE state IN ('queued', 'running')")]
        for key in keys:
            self.update_job(key, state="interrupted", message=message)
        return keys


    def counts(self) -> dict[str, int]:
        """How many traces, programs, jobs and assistant sessions are stored."""
        return {table: self._run(f"SELECT count(*) FROM {table}")[0][0]
                for table in ("traces", "programs", "jobs", "sessions")}

    # --------------------------------------------------------- assistant sessions
    def new_session_id(self) -> str:
        """A fresh session id (``s-`` and a random UUID)."""
        return "s-" + uuid.uuid4().hex

    def add_session(self, key: str, *, data: dict[str, Any], reply: dict[str, Any], state: str) -> str:
        """Store a new assistant session (its whole state ``data`` and last ``reply``); its id."""
        now = time.time()
        self._write("INSERT INTO sessions (id, state, created, updated, data, reply) VALUES (?,?,?,?,?,?)",
                    (key, state, now, now, _dumps(data), _dumps(reply)))
        return key

    def session(self, key: str) -> dict[str, Any] | None:
        """A session: ``id state created updated data reply job program``, JSON columns parsed."""
        rows = self._run("SELECT * FROM sessions WHERE id = ?", (key,))
        return _decoded(_SESSION_JSON, rows[0]) if rows else None

    def update_session(self, key: str, *, state: str | None = None, data: dict[str, Any] | None = None,
                       reply: dict[str, Any] | None = None, job: str | None = None, program: str | None = None,
                       expect: str | None = None) -> bool:
        """Change a session (what is given); with ``expect``, only if its state is ``expect`` now (a
        compare-and-set: one answer at a time). Whether it changed."""
        sets, params = ["updated = ?"], [time.time()]
        if state is not None:
            sets.append("state = ?")
            params.append(state)
        for column, value in (("data", data), ("reply", reply)):
            if value is not None:
                sets.append(f"{column} = ?")
                params.append(_dumps(value))
        for column, value in (("job", job), ("program", program)):
            if value is not None:
                sets.append(f"{column} = ?")
                params.append(value)
        where, tail = "id = ?", [key]
        if expect is not None:
            where += " AND state = ?"
            tail.append(expect)
        return self._write(f"UPDATE sessions SET {', '.join(sets)} WHERE {where}", (*params, *tail)) == 1

    def sessions(self, limit: int = 100) -> list[dict[str, Any]]:
        """Session summaries (``id state created updated job program``), newest first."""
        rows = self._run("SELECT id, state, created, updated, job, program FROM sessions ORDER BY created DESC "
                         "LIMIT ?", (limit,))
        return [dict(r) for r in rows]

    def interrupt_sessions(self, message: str) -> list[str]:
        """Sessions left ``working`` by a previous server go back to ``asking`` (their stored state is
        the one before the answer), with ``message``; their ids."""
        keys = [r["id"] for r in self._run("SELECT id FROM sessions WHERE state = 'working'")]
        for key in keys:
            row = self.session(key)
            reply = {**row["reply"], "messages": [message], "understood": False}
            self.update_session(key, state="asking", reply=reply, expect="working")
        return keys
