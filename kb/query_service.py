"""Sandboxed queries from untrusted clients, answered by a SWI-Prolog process of their own.

The HTTP service answers ``POST /v1/query`` with this: a child ``swipl`` running
``kb/prolog/query_server.pl`` on a snapshot of the service's knowledge base. Every goal
is checked by ``kb/prolog/safe_query.pl`` and runs in a Prolog thread created for it,
with its own time, inference and stack limits, so a slow query cannot stall a cheap
one, and no query can reach the service's own knowledge base. At most ``threads``
queries run at once and ``backlog`` more wait; beyond that :meth:`QueryService.ask`
raises :class:`QueryBusy` at once. If the process dies (or its tripwire finds that a
query changed it), the queries in flight fail with :class:`QueryServiceDown` and the
next query starts a fresh process.

Usage, inside an asyncio program::

    from nrp.kb.query_service import QueryService

    service = QueryService(snapshot)            # a file written by KnowledgeBase.save()
    await service.start()
    reply = await service.ask("subclass_of(shop:'HealingSalve', C)", max_answers=10)
    # {'answers': [{'C': 'http://w3id.org/nrp/shop#HealingSalve'}, ...], 'truncated': True}
    # or {'error': {'type': 'permission_error', 'stage': 'check', 'message': ..., 'term': ...}}
    await service.close()

The child runs at a lower CPU priority than its parent and under an address-space limit
(``memory`` bytes), so what no Prolog limit bounds (atoms) is bounded by the OS.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

from nrp.formats.errors import Unavailable
from nrp.kb.bridge import PROLOG_DIR

__all__ = ["QueryBusy", "QueryService", "QueryServiceDown"]

#: Python's own limit on the digits of an integer read from JSON.
MAX_INT_DIGITS = 4300


class QueryBusy(Unavailable):
    """Every query thread is busy and the backlog is full: try again in a moment."""

    def __init__(self, message: str):
        super().__init__("", message)


class QueryServiceDown(Unavailable):
    """The query process is not answering (it died, or is starting again)."""

    def __init__(self, message: str):
        super().__init__("", message)


class _IntegerTooLong(ValueError):
    pass


def _int_or_refuse(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _IntegerTooLong(f"an answer holds an integer of {len(text.lstrip('-'))} digits; "
                         f"answers carry integers of at most {MAX_INT_DIGITS} digits")
    return int(text)


class QueryService:
    """A child SWI-Prolog answering sandboxed goals concurrently (see the module docstring).

    Args:
        snapshot: the knowledge base to answer from, saved with ``KnowledgeBase.save``.
        threads: queries running at once.
        backlog: queries waiting beyond those.
        memory: the child's address-space limit in bytes.
        nice: how much lower the child's CPU priority is.
        grace: seconds past a query's own time limit before it is given up as unanswered;
            a query that overran so far has a thread stuck outside every limit, so the
            process is then replaced (the queries in flight get :class:`QueryServiceDown`).
    """

    def __init__(self, snapshot: str | Path, *, threads: int = 16, backlog: int = 64,
                 memory: int = 4 << 30, nice: int = 5, grace: float = 5.0):
        self.snapshot = Path(snapshot)
        self.threads = threads
        self.backlog = backlog
        self.memory = memory
        self.nice = nice
        self.grace = grace
        self.restarts = 0
        self.overruns = 0
        self._process: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task | None = None
        self._pending: dict[int, asyncio.Future] = {}
        self._ids = itertools.count(1)
        self._starting: asyncio.Lock | None = None
        self._closed = False

    # ------------------------------------------------------------ lifecycle
    async def start(self, timeout: float = 60.0) -> None:
        """Start the child and wait until it has loaded the knowledge base."""
        if self._starting is None:
            self._starting = asyncio.Lock()
        async with self._starting:
            if self.running:
                return
            swipl = shutil.which("swipl")
            if swipl is None:
                raise QueryServiceDown("swipl is not installed (see scripts/install.sh)")
            argv = [swipl, "-q", "-g", "query_server:query_server_main", "-t", "halt(1)",
                    str(PROLOG_DIR / "query_server.pl"), "--", f"--snapshot={self.snapshot}",
                    f"--threads={self.threads}", f"--backlog={self.backlog}"]
            env = {k: v for k, v in os.environ.items() if not k.startswith("NRP_API")}   # no secrets
            process = await asyncio.create_subprocess_exec(
                *argv, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=None, env=env,
                limit=64 << 20, start_new_session=True, preexec_fn=self._limits)
            try:
                key, ready = _reply(await asyncio.wait_for(process.stdout.readline(), timeout))
            except (asyncio.TimeoutError, ValueError):
                key, ready = None, {}
            if key != 0 or not ready.get("ready"):
                process.kill()
                await process.wait()
                raise QueryServiceDown(f"the query process did not start (exit code {process.returncode})")
            self._process = process
            self._reader = asyncio.create_task(self._read(process))

    def _limits(self) -> None:  # runs in the child before exec
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (self.memory, self.memory))
        os.nice(self.nice)

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.returncode is None

    def status(self) -> dict[str, Any]:
        """For health checks: running, threads, backlog, queries in flight, restarts, overruns."""
        return {"running": self.running, "threads": self.threads, "backlog": self.backlog,
                "in_flight": len(self._pending), "restarts": self.restarts, "overruns": self.overruns}

    async def close(self) -> None:
        """Stop the child (end of its input) and fail what is still in flight."""
        self._closed = True
        process = self._process
        if process is not None and process.returncode is None:
            process.stdin.close()
            try:
                await asyncio.wait_for(process.wait(), 5)
            except asyncio.TimeoutError:
                process.kill()
                await process.wait()
        if self._reader is not None:
            await asyncio.gather(self._reader, return_exceptions=True)
        self._fail_pending("the query service stopped")

    async def kill(self) -> None:
        """Kill the child at once (what a crash looks like); the next query starts a new one."""
        if self.running:
            self._process.kill()
            await self._process.wait()
        if self._reader is not None:
            await asyncio.gather(self._reader, return_exceptions=True)

    # -------------------------------------------------------------- queries
    async def ask(self, goal: str, *, max_answers: int = 100, time_limit: float = 5.0,
                  inference_limit: int = 10_000_000) -> dict[str, Any]:
        """The reply to ``goal``: ``{"answers": [...], "truncated": bool}`` or ``{"error": {...}}``.

        Raises :class:`QueryBusy` when ``threads + backlog`` queries are in flight and
        :class:`QueryServiceDown` when the child does not answer.
        """
        if self._closed:
            raise QueryServiceDown("the query service has stopped")
        if len(self._pending) >= self.threads + self.backlog:
            raise QueryBusy(f"{len(self._pending)} queries are running or waiting: try again in a moment")
        if not self.running:
            self.restarts += self._process is not None
            await self.start()
        key = next(self._ids)
        future = asyncio.get_running_loop().create_future()
        self._pending[key] = future
        request = {"id": key, "goal": goal, "max_answers": int(max_answers),
                   "time_limit": float(time_limit), "inference_limit": int(inference_limit)}
        try:
            self._process.stdin.write(json.dumps(request, ensure_ascii=True).encode() + b"\n")
            await self._process.stdin.drain()
            reply = await asyncio.wait_for(future, time_limit + self.grace)
        except asyncio.TimeoutError:
            print(f"query service: a query overran its time limit of {time_limit:g} s by {self.grace:g} s; "
                  "replacing the query process", file=sys.stderr)
            self.overruns += 1
            await self.kill()
            raise QueryServiceDown(f"the query was not answered within {time_limit + self.grace:g} s") from None
        except (ConnectionError, BrokenPipeError):
            raise QueryServiceDown("the query process stopped; try again") from None
        finally:
            self._pending.pop(key, None)
        if reply.get("error", {}).get("type") == "busy":
            raise QueryBusy(reply["error"]["message"])
        return reply

    async def _read(self, process: asyncio.subprocess.Process) -> None:
        """Hand each reply line to the query waiting for it, until the child's output ends."""
        while True:
            line = await process.stdout.readline()
            if not line:
                break
            try:
                key, reply = _reply(line)
            except ValueError as exc:
                print(f"query service: ignored output {line[:200]!r} ({exc})", file=sys.stderr)
                continue
            future = self._pending.get(key)
            if future is not None and not future.done():
                future.set_result(reply)
        await process.wait()
        self._fail_pending(f"the query process stopped (exit code {process.returncode}); try again")

    def _fail_pending(self, message: str) -> None:
        for future in self._pending.values():
            if not future.done():
                future.set_exception(QueryServiceDown(message))


def _reply(line: bytes) -> tuple[int, dict[str, Any]]:
    """``(id, reply)`` of one output line ``<id> <json>``; an answer integer too long for
    Python becomes an ``answer_too_large`` error. Raises ``ValueError`` for other lines."""
    head, _, body = line.partition(b" ")
    key = int(head)
    try:
        return key, json.loads(body, parse_int=_int_or_refuse)
    except RecursionError:
        raise ValueError("a reply nested too deeply") from None
    except _IntegerTooLong as exc:
        return key, {"error": {"type": "answer_too_large", "stage": "run", "message": str(exc), "term": ""}}
