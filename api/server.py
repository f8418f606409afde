"""The nrp HTTP service: FastAPI under uvicorn (``nrp serve``), versioned under ``/v1``.

::

    nrp serve --data ~/.local/share/nrp --workers 2            # http://127.0.0.1:8000/docs
    curl -s localhost:8000/v1/health
    curl -s -X POST localhost:8000/v1/traces --data-binary @examples/demos/hang_healingsalve_00.json
    curl -s -X POST localhost:8000/v1/programs -d '{"trace": "t-...", "scene": "lab"}'
    curl -s -X POST localhost:8000/v1/query -d '{"goal": "subclass_of(shop:'"'"'HealingSalve'"'"', C)"}'

Endpoints (OpenAPI at ``/docs`` and ``/openapi.json``):

- ``GET /v1/health``: liveness, workers, jobs (never needs the token);
- ``GET /v1/scenes``: the scenes programs can be made for;
- ``POST /v1/traces``: submit an ``nrp-trace/1`` document, validated and stored;
  ``GET /v1/traces``, ``GET /v1/traces/{id}``: stored traces;
- ``POST /v1/programs``: synthesize now, ``{"trace": id or document, "scene": name}``;
  ``GET /v1/programs``, ``/v1/programs/{id}``, ``/v1/programs/{id}/text``: stored programs
  (document, text form, report);
- ``POST /v1/syntheses``: the same synthesis as a background job;
  ``POST /v1/optimizations``: optimise a stored program (SPI) as a background job;
  ``GET /v1/jobs``, ``GET /v1/jobs/{id}``: jobs with state and progress;
  ``POST /v1/jobs/{id}/cancel``;
- ``POST /v1/query``: a Prolog goal, answered under the sandbox.

How it holds up:

- **Concurrency.** The server process owns one knowledge base (the ontologies and every
  scene's map), used for trace validation; requests wait for it in a thread pool, never
  in the event loop. Queries are answered by a :class:`~nrp.kb.query_service.QueryService`:
  a SWI-Prolog process of its own, started from a snapshot of that knowledge base, where
  each goal runs in a thread of its own (``query_threads`` at once, ``query_backlog``
  more waiting, then 429). Synthesis, simulation and optimisation run in a
  :class:`~nrp.api.workers.WorkerPool` of spawned processes with their own knowledge bases
  and a lower CPU priority, so health checks are answered while they work.
- **Caching.** ``POST /v1/programs`` first looks for programs already synthesized from the
  same trace (same content) for the same scene and options, and answers with them
  (``"cache": "hit"``); identical requests arriving while one is being synthesized wait
  for it (``"joined"``); otherwise it synthesizes (``"miss"``). Only that synthesis
  result is cached; queries, validation and jobs are always computed. Results are stored
  even if the client gave up waiting.
- **Persistence.** Traces, programs and jobs live in ``<data>/nrp.sqlite3``
  (:mod:`nrp.api.store`); on start, jobs left unfinished by the previous server become
  ``interrupted``.
- **Safety.** Queries run under ``kb/prolog/safe_query.pl`` (library(sandbox), narrowed:
  read and compute only; time, inference, stack and answer-size limits) in the query
  process, which cannot reach the server's knowledge base. Request bodies larger than
  ``max_body`` bytes get 413; a connection that has not sent its request head within
  ``header_timeout`` seconds is closed. Ids are made by the server and checked against
  a strict pattern before use; no client string becomes a file path. With a token
  (``--token`` or ``NRP_API_TOKEN``) every endpoint but ``/v1/health`` and the API docs
  (``/docs``, ``/openapi.json``) needs ``Authorization: Bearer <token>`` (the scheme in
  any case, the token compared in constant time), checked before the body is read.
- **Errors** are JSON ``{"error": {"type", "message", ...}}``, with ``place`` naming the
  part of the request that is wrong where there is one (``"body.scene"``,
  ``"trace: states[3].supporter"``). Query errors add the Prolog ``stage``:
  ``parse`` and ``run`` errors are 400, a goal the sandbox refuses (``check``) 403, a goal
  that exceeds a limit 422, a full query queue 429 (with ``Retry-After``), a query
  process that is not answering 503.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse
from pydantic import BaseModel, Field, ValidationError, field_validator
from starlette.exceptions import HTTPException as StarletteHTTPException
from uvicorn.protocols.http.h11_impl import H11Protocol

from nrp.api import tasks
from nrp.api.jobs import JobRunner
from nrp.api.store import Store, check_id
from nrp.api.workers import TaskCancelled, TaskFailed, WorkerCrashed, WorkerPool
from nrp.formats.errors import InputError, NrpError, Unavailable
from nrp.formats.json_text import parse_json
from nrp.formats.trace import TraceError
from nrp.formats.trace_reader import load_trace
from nrp.kb.bridge import KnowledgeBase
from nrp.kb.query_service import QueryBusy, QueryService, QueryServiceDown
from nrp.sim.scene import list_scenes, load_scene
from nrp.synth import neem

__all__ = ["ApiError", "HeaderDeadline", "ServerProcess", "create_app", "default_data_dir", "http_status", "serve"]

DEFAULT_MAX_BODY = 16 * 1024 * 1024
MAX_GOAL_LENGTH = 10_000
DEFAULT_HEADER_TIMEOUT = 10.0
#: Paths answered without the token: liveness and the API's own description.
OPEN_PATHS = frozenset({"/v1/health", "/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"})


def default_data_dir() -> Path:
    """``$NRP_DATA_DIR``, else ``$XDG_DATA_HOME/nrp`` (``~/.local/share/nrp``)."""
    if os.environ.get("NRP_DATA_DIR"):
        return Path(os.environ["NRP_DATA_DIR"])
    return Path(os.environ.get("XDG_DATA_HOME", Path.home() / ".local" / "share")) / "nrp"


class ApiError(NrpError):
    """An error answered as ``{"error": {"type": ..., "message": ..., **extra}}`` with ``status``."""

    def __init__(self, status: int, type: str, message: str, **extra: Any):
        super().__init__(str(extra.get("place", "")), message)
        self.status = status
        self.body = {"type": type, "message": message, **extra}


def http_status(error: NrpError) -> int:
    """The HTTP status of an error that reaches the boundary: its class decides.

    >>> http_status(InputError("body.scene", "no scene 'moon'")), http_status(Unavailable("", "restarting"))
    (422, 503)
    """
    if isinstance(error, ApiError):
        return error.status
    if isinstance(error, InputError):
        return 422
    if isinstance(error, Unavailable):
        return 503
    return 500


class _BodyTooLarge(Exception):
    pass


class _BodyLimit:
    """ASGI middleware: a request body over ``max_bytes`` gets 413, whether it declares its
    length (refused before reading) or streams it (refused once the limit is passed)."""

    def __init__(self, app: Any, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_bytes):
            await _too_large(self.max_bytes)(scope, receive, send)
            return
        seen = 0

        async def limited() -> dict:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise _BodyTooLarge()
            return message

        await self.app(scope, limited, send)


class _TokenCheck:
    """ASGI middleware: with a token set, every path but :data:`OPEN_PATHS` needs
    ``Authorization: Bearer <token>`` (the scheme in any case, RFC 7235); checked before
    anything of the request body is read, so a client without the token learns nothing
    from how its body would have been parsed."""

    def __init__(self, app: Any, token: str):
        self.app = app
        self.expected = token.encode("utf-8")

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["path"] in OPEN_PATHS or self._authorized(scope):
            await self.app(scope, receive, send)
            return
        response = JSONResponse({"error": {"type": "unauthorized", "place": "header.authorization",
                                           "message": "missing or wrong API token: send 'Authorization: Bearer <token>'"}},
                                status_code=401, headers={"WWW-Authenticate": 'Bearer realm="nrp"'})
        await response(scope, receive, send)

    def _authorized(self, scope: dict) -> bool:
        sent = b""
        for name, value in scope["headers"]:
            if name == b"authorization":
                sent = value
        scheme, _, credentials = sent.strip().partition(b" ")
        return scheme.lower() == b"bearer" and hmac.compare_digest(credentials.strip(), self.expected)


class HeaderDeadline(H11Protocol):
    """uvicorn's h11 protocol with a deadline for each request head.

    A connection that has not sent a complete request line and headers within
    ``header_timeout`` seconds of connecting, or of the end of its previous response
    (keep-alive), is closed, so slow clients cannot hold connections open (slowloris).
    Used as ``uvicorn.Config(app, http=HeaderDeadline.with_timeout(10))``.
    """

    header_timeout = DEFAULT_HEADER_TIMEOUT

    @classmethod
    def with_timeout(cls, seconds: float) -> type["HeaderDeadline"]:
        return type("HeaderDeadline", (cls,), {"header_timeout": float(seconds)})

    def connection_made(self, transport: Any) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._deadline = self.loop.call_later(self.header_timeout, self._head_too_slow)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        waiting = self.cycle is None or self.cycle.response_complete
        if waiting and self._deadline is None and not self.transport.is_closing():
            self._deadline = self.loop.call_later(self.header_timeout, self._head_too_slow)
        elif not waiting and self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def connection_lost(self, exc: Exception | None) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None
        super().connection_lost(exc)

    def _head_too_slow(self) -> None:
        self._deadline = None
        if self.cycle is None or self.cycle.response_complete:
            self.transport.close()


def _too_large(limit: int) -> JSONResponse:
    return JSONResponse({"error": {"type": "body_too_large", "place": "body",
                                   "message": f"the request body is larger than the limit of {limit} bytes"}},
                        status_code=413)


# ---------------------------------------------------------------- request models
class SynthesisRequest(BaseModel):
    """Synthesize programs for ``scene`` from a stored trace (its id) or a trace document."""

    trace: str | dict[str, Any] = Field(description="a trace id (t-...) or an nrp-trace/1 document")
    scene: str = Field(description="a scene name, see GET /v1/scenes", max_length=100)
    max_candidates: int = Field(200, ge=1, le=200, description="candidate task sequences to try at most")
    all_programs: bool = Field(False, description="one program per candidate that grounds, not just the first")
    plan: Literal["straight", "dgpmp2"] = Field("straight", description="dgpmp2: plan every move_to_point around "
                                                "the obstacles (DGPMP2-ND), as nrp synth --plan dgpmp2")
    demo_weight: float = Field(0.0, ge=0, le=100, description="with dgpmp2: how strongly the plans follow the "
                               "demonstrated hand paths (0: not at all)")
    verify: bool = Field(True, description="emit a program only once it succeeds in the scene's physics "
                         "(false: as nrp synth --no-verify)")
    verify_seeds: int = Field(0, ge=0, le=10, description="the verified program must also succeed perturbed by "
                              "seeds 0..N-1")

    def options(self) -> dict[str, Any]:
        """The synthesis options (``nrp.api.pipeline.SynthesisOptions`` fields)."""
        return {"max_candidates": self.max_candidates, "all_programs": self.all_programs, "plan": self.plan,
                "demo_weight": self.demo_weight, "verify": self.verify, "verify_seeds": self.verify_seeds}


class OptimizationRequest(BaseModel):
    """Optimise a stored program with Shadow Program Inversion (``shadow.spi.optimize``)."""

    program: str = Field(description="a program id (p-...)")
    objective: str = Field("fail+cycle", max_length=100)
    iterations: int = Field(200, ge=1, le=100_000)
    starts: int = Field(16, ge=1, le=1024)
    freeze: list[str] = Field(default_factory=list, max_length=1000,
                              description="parameter paths subprogram/skill.param kept fixed")
    lr: float = Field(0.01, gt=0, le=10)
    seed: int = 0


class QueryRequest(BaseModel):
    """A Prolog goal for the knowledge base, answered under the sandbox."""

    goal: str = Field(max_length=MAX_GOAL_LENGTH, description="e.g. subclass_of(shop:'HealingSalve', C)")
    max_answers: int = Field(100, ge=1, le=1000)
    time_limit: float = Field(5.0, gt=0, le=30, description="seconds")
    inference_limit: int = Field(10_000_000, ge=1000, le=200_000_000)

    @field_validator("goal")
    @classmethod
    def _no_nul(cls, goal: str) -> str:
        if "\x00" in goal:
            raise ValueError(f"the goal contains a NUL character (at {goal.index(chr(0))})")
        return goal


def _json_body(model: type[BaseModel]) -> Any:
    """A dependency giving the request body as ``model``: the JSON read as strictly as a trace
    (``nrp.formats.json_text.parse_json``: no duplicate keys, NaN, over-long integers or deep nesting),
    then validated; every problem is a 422 that names its place (``body.scene``)."""

    async def parse(request: Request) -> BaseModel:
        data = _parse_json_text(await request.body(), "body")
        try:
            return model.model_validate(data)
        except ValidationError as exc:
            raise _invalid_request(exc.errors(), prefix="body") from None

    return parse


def _body_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The OpenAPI request body of an endpoint whose body :func:`_json_body` reads."""
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": model.model_json_schema()}}}}


# --------------------------------------------------------------------- the app
def create_app(data_dir: str | Path | None = None, *, workers: int = 2, token: str | None = None,
               max_body: int = DEFAULT_MAX_BODY, query_threads: int = 16, query_backlog: int = 64,
               warm_up: bool = True) -> FastAPI:
    """The FastAPI application; the knowledge base, query service, store and workers start
    with its lifespan.

    ``token`` (default ``$NRP_API_TOKEN``) protects everything but :data:`OPEN_PATHS`.
    """
    data = Path(data_dir) if data_dir is not None else default_data_dir()
    token = token if token is not None else (os.environ.get("NRP_API_TOKEN") or None)

    @asynccontextmanager
    async def lifespan(app: FastAPI):

        state = app.state
        state.started = time.time()
        state.store = Store(data / "nrp.sqlite3")
        state.pool = WorkerPool(workers, warmup=tasks.warm_up if warm_up else None)   # fresh workers as fast as used ones
        state.runner = JobRunner(state.store, state.pool)
        state.kb = await run_in_threadpool(KnowledgeBase)
        state.scenes = list_scenes()
        for name in state.scenes:
            await run_in_threadpool(load_scene, state.kb, name)
        snapshot_dir = Path(tempfile.mkdtemp(prefix="nrp-queries-"))
        await run_in_threadpool(state.kb.save, snapshot_dir / "kb.snapshot")
        state.queries = QueryService(snapshot_dir / "kb.snapshot", threads=query_threads, backlog=query_backlog)
        await state.queries.start()
        state.inflight = {}
        try:
            yield
        finally:
            await state.queries.close()
            shutil.rmtree(snapshot_dir, ignore_errors=True)
            state.runner.close()
            state.kb.close()
            state.store.close()

    app = FastAPI(title="nrp", version="1", lifespan=lifespan,
                  description="Knowledge-driven robot program synthesis: traces, programs, jobs, queries.")
    app.add_middleware(_BodyLimit, max_bytes=max_body)
    if token is not None:
        app.add_middleware(_TokenCheck, token=token)      # outermost: before the body is read
    _add_error_handlers(app, max_body)

    open_routes = APIRouter(prefix="/v1")
    routes = APIRouter(prefix="/v1")

    @open_routes.get("/health", tags=["service"])
    async def health(request: Request) -> dict[str, Any]:
        """Liveness: answered from the event loop, without the knowledge base or the workers."""
        state = request.app.state
        return {"status": "ok", "uptime": round(time.time() - state.started, 3), "workers": state.pool.status(),
                "jobs_active": state.runner.running(), "queries": state.queries.status()}

    @routes.get("/scenes", tags=["service"])
    async def scenes(request: Request) -> dict[str, Any]:
        """The scene names synthesis accepts."""
        return {"scenes": [{"name": name} for name in request.app.state.scenes]}

    # ------------------------------------------------------------- traces
    @routes.post("/traces", status_code=201, tags=["traces"], openapi_extra=_JSON_BODY)
    async def submit_trace(request: Request) -> JSONResponse:
        """Validate an nrp-trace/1 document and store it; 201 if new, 200 if it was stored already.
        An invalid trace is refused with 422 and the place of the first problem."""
        data = _parse_trace_text(await request.body())
        key, created, summary = await _store_trace(request.app.state, data)
        return JSONResponse({"id": key, "created": created, **summary}, status_code=201 if created else 200)

    @routes.get("/traces", tags=["traces"])
    async def list_traces(request: Request, limit: int = Query(100, ge=1, le=1000)) -> dict[str, Any]:
        return {"traces": await run_in_threadpool(request.app.state.store.traces, limit)}

    @routes.get("/traces/{trace_id}", tags=["traces"])
    async def get_trace(request: Request, trace_id: str) -> dict[str, Any]:
        key = _checked_id(trace_id, "t", "path.trace_id")
        row = await run_in_threadpool(request.app.state.store.trace, key)
        if row is None:
            raise ApiError(404, "not_found", f"no trace {key}", place="path.trace_id")
        return row

    # ----------------------------------------------------------- programs
    @routes.post("/programs", status_code=201, tags=["programs"], openapi_extra=_body_schema(SynthesisRequest))
    async def synthesize_now(request: Request,
                             body: SynthesisRequest = Depends(_json_body(SynthesisRequest))) -> JSONResponse:
        """Synthesize (or find the stored result): the first program, its text form, the report
        and the ids of all programs found; 201 when synthesized now, 200 from the cache, 422
        with the report when nothing grounds."""
        state = request.app.state
        key, data = await _resolve_trace(state, body.trace)
        scene = _checked_scene(state, body.scene)
        options = body.options()
        stored = await run_in_threadpool(state.store.find_programs, trace=key, scene=scene, options=options)
        cache = "hit"
        if not stored:
            request_key = json.dumps([key, scene, options], sort_keys=True)
            future = state.inflight.get(request_key)
            cache = "joined" if future is not None else "miss"
            if future is None:
                future = state.inflight[request_key] = _synthesis_future(state, key, data, scene, options)
                future.add_done_callback(lambda _: state.inflight.pop(request_key, None))
            ids, output = await asyncio.shield(future)
            if not ids:
                report = output["report"]
                raise ApiError(422, "no_program", f"no program: {output['reason']}", report=report)
            stored = [await run_in_threadpool(state.store.program, pid) for pid in ids]
        first = stored[0]
        return JSONResponse({**_program_view(first), "programs": [p["id"] for p in stored], "cache": cache},
                            status_code=201 if cache == "miss" else 200)

    @routes.get("/programs", tags=["programs"])
    async def list_programs(request: Request, trace: str | None = None, scene: str | None = None,
                            limit: int = Query(100, ge=1, le=1000)) -> dict[str, Any]:
        if trace is not None:
            _checked_id(trace, "t", "query.trace")
        rows = await run_in_threadpool(request.app.state.store.programs, trace=trace, scene=scene, limit=limit)
        return {"programs": rows}

    @routes.get("/programs/{program_id}", tags=["programs"])
    async def get_program(request: Request, program_id: str) -> dict[str, Any]:
        """A stored program: the nrp-program/1 document, its text form and the synthesis report."""
        return _program_view(await _program(request.app.state, program_id))

    @routes.get("/programs/{program_id}/text", tags=["programs"], response_class=PlainTextResponse)
    async def get_program_text(request: Request, program_id: str) -> str:
        """The program's text form."""
        return (await _program(request.app.state, program_id))["text"]

    # --------------------------------------------------------------- jobs
    @routes.post("/syntheses", status_code=202, tags=["jobs"], openapi_extra=_body_schema(SynthesisRequest))
    async def start_synthesis(request: Request,
                              body: SynthesisRequest = Depends(_json_body(SynthesisRequest))) -> dict[str, Any]:
        """Synthesis as a background job (kind ``synthesize``): poll GET /v1/jobs/{id}; its
        result lists the programs' ids."""
        state = request.app.state
        key, data = await _resolve_trace(state, body.trace)
        scene = _checked_scene(state, body.scene)
        options = body.options()

        def finish(output: dict[str, Any]) -> tuple[Any, dict | None]:
            ids = state.store.add_synthesis(trace=key, scene=scene, options=options, output=output)
            result = {"programs": ids, "report": output["report"]}
            return result, None if ids else {"type": "no_program", "message": f"no program: {output['reason']}"}

        job = state.runner.start("synthesize", {"trace": key, "scene": scene, **options}, tasks.synthesize_trace,
                                 dict(trace=data, scene=scene, source=key, **options), finish)
        return await run_in_threadpool(state.store.job, job)

    @routes.post("/optimizations", status_code=202, tags=["jobs"], openapi_extra=_body_schema(OptimizationRequest))
    async def start_optimization(request: Request,
                                 body: OptimizationRequest = Depends(_json_body(OptimizationRequest))) -> dict[str, Any]:
        """Optimise a stored program as a background job (kind ``optimize``); its result is the
        optimised program's id (stored with ``source: optimization`` and ``parent``) and the SPI
        result."""
        from nrp.shadow.objectives import parse_objective

        state = request.app.state
        parent = await _program(state, body.program, place="body.program")
        try:
            parse_objective(body.objective)
        except ValueError as exc:
            raise ApiError(422, "invalid_request", f"body.objective: {exc}", place="body.objective") from None
        params = body.model_dump()

        def finish(output: dict[str, Any]) -> tuple[Any, dict | None]:
            pid = state.store.add_program(trace=parent["trace"], scene=parent["scene"], options=params,
                                          program=output["program"], text=output["text"], report=output["spi"],
                                          source="optimization", parent=parent["id"])
            return {"program": pid, "spi": output["spi"]}, None

        kwargs = {k: v for k, v in params.items() if k != "program"}
        job = state.runner.start("optimize", params, tasks.optimize_program,
                                 dict(program=parent["program"], **kwargs), finish)
        return await run_in_threadpool(state.store.job, job)

    @routes.get("/jobs", tags=["jobs"])
    async def list_jobs(request: Request, state: Literal["queued", "running", "done", "failed", "cancelled",
                                                         "interrupted"] | None = None,
                        limit: int = Query(100, ge=1, le=1000)) -> dict[str, Any]:
        return {"jobs": await run_in_threadpool(request.app.state.store.jobs, state=state, limit=limit)}

    @routes.get("/jobs/{job_id}", tags=["jobs"])
    async def get_job(request: Request, job_id: str) -> dict[str, Any]:
        """A job: kind, state, progress (0..1) and message, params, result or error, times."""
        return await _job(request.app.state, job_id)

    @routes.post("/jobs/{job_id}/cancel", status_code=202, tags=["jobs"])
    async def cancel_job(request: Request, job_id: str) -> dict[str, Any]:
        """Cancel a queued or running job; 409 if it has finished already."""
        state = request.app.state
        job = await _job(state, job_id)
        if not state.runner.cancel(job["id"]):
            raise ApiError(409, "job_finished", f"job {job['id']} is {job['state']}: nothing to cancel",
                           place="path.job_id")
        return await run_in_threadpool(state.store.job, job["id"])

    # -------------------------------------------------------------- query
    @routes.post("/query", tags=["knowledge base"], openapi_extra=_body_schema(QueryRequest))
    async def query(request: Request,
                    body: QueryRequest = Depends(_json_body(QueryRequest))) -> dict[str, Any]:
        """Answer a Prolog goal against the knowledge base (ontologies and scene maps), read-only,
        under library(sandbox) and the limits given."""
        return await _safe_query(request.app.state, body)

    app.include_router(open_routes)
    app.include_router(routes)
    return app


_JSON_BODY = {"requestBody": {"required": True, "content": {"application/json": {
    "schema": {"type": "object", "description": "an nrp-trace/1 document (spec/demonstration-trace.md)"}}}}}


def _add_error_handlers(app: FastAPI, max_body: int) -> None:
    @app.exception_handler(ApiError)
    async def api_error(request: Request, exc: ApiError) -> JSONResponse:
        retry = exc.body.get("retry_after")
        headers = {"Retry-After": str(retry)} if retry is not None else None
        return JSONResponse({"error": exc.body}, status_code=exc.status, headers=headers)

    @app.exception_handler(NrpError)
    async def nrp_error(request: Request, exc: NrpError) -> JSONResponse:   # one that no route mapped itself
        return JSONResponse({"error": exc.to_json()}, status_code=http_status(exc))

    @app.exception_handler(_BodyTooLarge)
    async def body_too_large(request: Request, exc: _BodyTooLarge) -> JSONResponse:
        return _too_large(max_body)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        error = _invalid_request(exc.errors())
        return JSONResponse({"error": error.body}, status_code=error.status)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if isinstance(exc.__cause__, _BodyTooLarge):  # FastAPI wraps errors while reading a body
            return _too_large(max_body)
        kind = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return JSONResponse({"error": {"type": kind, "message": str(exc.detail)}}, status_code=exc.status_code)


# ------------------------------------------------------------------- helpers
def _checked_id(value: str, kind: str, place: str) -> str:
    try:
        return check_id(value, kind)
    except ValueError as exc:
        raise ApiError(400, "invalid_id", str(exc), place=place) from None


def _checked_scene(state: Any, name: str) -> str:
    if name not in state.scenes:
        raise ApiError(404, "unknown_scene", f"no scene {name!r}; known: {', '.join(state.scenes)}",
                       place="body.scene")
    return name


def _invalid_request(errors: list[dict[str, Any]], prefix: str = "") -> ApiError:
    """422 ``invalid_request`` for pydantic's errors, the first one's place named."""
    problems = [{"place": ".".join(str(p) for p in (prefix, *e.get("loc", ())) if p != ""), "message": e.get("msg", "")}
                for e in errors]
    first = problems[0] if problems else {"place": prefix, "message": "invalid request"}
    return ApiError(422, "invalid_request", f"{first['place']}: {first['message']}", place=first["place"],
                    problems=problems)


def _parse_json_text(raw: bytes, what: str) -> Any:
    """JSON text read as strictly as a trace (``nrp.formats.json_text.parse_json``); 422 naming the place."""

    kind = "invalid_trace" if what == "trace" else "invalid_request"
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ApiError(422, kind, f"{what}: byte {exc.start}: not valid UTF-8", place=f"{what}: byte {exc.start}") from None
    try:
        return parse_json(text, what)
    except InputError as exc:
        if what == "trace":
            raise _trace_error(exc) from None
        raise ApiError(422, kind, f"{what}: {exc.place}: {exc.message}", place=f"{what}: {exc.place}") from None


def _parse_trace_text(raw: bytes) -> Any:
    """The JSON of an uploaded trace (duplicate keys and NaN refused, errors with line and column)."""
    return _parse_json_text(raw, "trace")


def _trace_error(exc: Exception) -> ApiError:
    place = getattr(exc, "place", "")
    message = getattr(exc, "message", str(exc))
    return ApiError(422, "invalid_trace", f"trace: {place}: {message}" if place else f"trace: {message}",
                    place=f"trace: {place}" if place else "trace")


async def _store_trace(state: Any, data: Any) -> tuple[str, bool, dict[str, Any]]:
    """Validate a parsed trace with the server's KB (known classes) and store it."""

    def validate() -> Any:
        return load_trace(data, source="trace", known_class=neem.known_class_checker(state.kb))

    try:
        trace = await run_in_threadpool(validate)
    except TraceError as exc:
        raise _trace_error(exc) from None
    key, created = await run_in_threadpool(state.store.add_trace, data, trace_id=trace.id)
    summary = {"trace_id": trace.id, "objects": len(trace.objects), "states": len(trace.states),
               "actions": len(trace.actions), "duration": trace.duration}
    return key, created, summary


async def _resolve_trace(state: Any, trace: str | dict[str, Any]) -> tuple[str, Any]:
    """``(id, document)`` of a synthesis request's trace: a stored one, or one submitted inline."""
    if isinstance(trace, dict):
        key, _, _ = await _store_trace(state, trace)
        return key, trace
    key = _checked_id(trace, "t", "body.trace")
    row = await run_in_threadpool(state.store.trace, key, body=True)
    if row is None:
        raise ApiError(404, "not_found", f"no trace {key}: submit it to POST /v1/traces first", place="body.trace")
    return key, json.loads(row["body"])


def _synthesis_future(state: Any, key: str, data: Any, scene: str, options: dict[str, Any]) -> asyncio.Future:
    """Run a synthesis in the pool and store its programs; a future of ``(ids, output)``.

    Storing happens on the pool's thread when the task ends, so the result is kept even if
    every waiting client went away."""
    loop = asyncio.get_running_loop()
    done: asyncio.Future = loop.create_future()
    task = state.pool.submit(tasks.synthesize_trace, trace=data, scene=scene, source=key, **options)

    def settle(result: Any = None, exc: BaseException | None = None) -> None:
        if done.done():
            return
        if exc is not None:
            done.set_exception(exc)
        else:
            done.set_result(result)

    def on_done(future: Any) -> None:
        try:
            output = future.result()
            ids = state.store.add_synthesis(trace=key, scene=scene, options=options, output=output)
            loop.call_soon_threadsafe(settle, (ids, output))
        except TaskFailed as exc:
            status = 422 if isinstance(exc.cause, InputError) else 500
            loop.call_soon_threadsafe(settle, None, ApiError(status, "synthesis_failed", f"{exc.type}: {exc.message}"))
        except (TaskCancelled, WorkerCrashed) as exc:
            loop.call_soon_threadsafe(settle, None, ApiError(503, "synthesis_failed", str(exc)))
        except Exception as exc:
            loop.call_soon_threadsafe(settle, None, ApiError(500, "internal_error", f"{type(exc).__name__}: {exc}"))

    task.future.add_done_callback(on_done)
    return done


async def _program(state: Any, program_id: str, place: str = "path.program_id") -> dict[str, Any]:
    key = _checked_id(program_id, "p", place)
    row = await run_in_threadpool(state.store.program, key)
    if row is None:
        raise ApiError(404, "not_found", f"no program {key}", place=place)
    return row


def _program_view(row: dict[str, Any]) -> dict[str, Any]:
    return {k: row[k] for k in ("id", "trace", "scene", "source", "parent", "created", "name", "options",
                                "program", "text", "report")}


async def _job(state: Any, job_id: str) -> dict[str, Any]:
    key = _checked_id(job_id, "j", "path.job_id")
    row = await run_in_threadpool(state.store.job, key)
    if row is None:
        raise ApiError(404, "not_found", f"no job {key}", place="path.job_id")
    return row


_LIMIT_ERRORS = {"time_limit_exceeded", "inference_limit_exceeded", "resource_error", "answer_too_large"}


async def _safe_query(state: Any, body: QueryRequest) -> dict[str, Any]:
    """Answer the goal in the query process (``kb/prolog/safe_query.pl``) and map its errors."""
    t0 = time.perf_counter()
    try:
        reply = await state.queries.ask(body.goal, max_answers=body.max_answers, time_limit=body.time_limit,
                                        inference_limit=body.inference_limit)
    except QueryBusy as exc:
        raise ApiError(429, "busy", str(exc), place="body.goal", retry_after=1) from None
    except QueryServiceDown as exc:
        raise ApiError(503, "unavailable", str(exc), place="body.goal", retry_after=1) from None
    if "error" in reply:
        err = reply["error"]
        status = 403 if err.get("stage") == "check" else 422 if err.get("type") in _LIMIT_ERRORS else 400
        raise ApiError(status, err.get("type", "error"), err.get("message", ""), stage=err.get("stage"),
                       term=err.get("term", ""), place="body.goal")
    return {**reply, "time": round(time.perf_counter() - t0, 4)}


# --------------------------------------------------------------------- serving
def serve(host: str = "127.0.0.1", port: int = 8000, *, data_dir: str | Path | None = None, workers: int = 2,
          token: str | None = None, max_body: int = DEFAULT_MAX_BODY, access_log: bool = False,
          header_timeout: float = DEFAULT_HEADER_TIMEOUT, query_threads: int = 16, query_backlog: int = 64,
          warm_up: bool = True) -> None:
    """Run the service under uvicorn until interrupted (SIGINT/SIGTERM shut it down cleanly)."""
    import resource

    import uvicorn

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)   # room for many connections
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    app = create_app(data_dir, workers=workers, token=token, max_body=max_body, query_threads=query_threads,
                     query_backlog=query_backlog, warm_up=warm_up)
    config = uvicorn.Config(app, host=host, port=port, access_log=access_log, log_level="info",
                            timeout_graceful_shutdown=10, http=HeaderDeadline.with_timeout(header_timeout))
    uvicorn.Server(config).run()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """``nrp serve`` in a subprocess on a free loopback port, for tests and benchmarks.

    ::

        with ServerProcess(tmp_path, workers=1, token="s3cret") as server:
            httpx.get(server.url + "/v1/health")
            server.kill(); server.start()          # a restart on the same data and port

    Its output goes to ``<data_dir>/server.log``.
    """

    def __init__(self, data_dir: str | Path, *, workers: int = 1, token: str | None = None,
                 max_body: int | None = None, port: int | None = None, options: tuple[str, ...] = (),
                 warm_up: bool = False):
        # more ``nrp serve`` options, e.g. ("--header-timeout", "2"); workers are not warmed up
        # unless asked (tests and benchmarks start many servers)
        self.options = tuple(options) + (() if warm_up else ("--no-warm-up",))
        self.data_dir = Path(data_dir)
        self.workers = workers
        self.token = token
        self.max_body = max_body
        self.port = port or _free_port()
        self.process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 120.0) -> ServerProcess:
        """Start the server and wait until ``/v1/health`` answers."""
        import httpx

        self.data_dir.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, "-m", "nrp.api.cli", "serve", "--port", str(self.port), "--data", str(self.data_dir),
                "--workers", str(self.workers)]
        if self.max_body is not None:
            argv += ["--max-body", str(self.max_body)]
        argv += self.options
        env = {k: v for k, v in os.environ.items() if k != "NRP_API_TOKEN"}
        if self.token:
            env["NRP_API_TOKEN"] = self.token
        log = open(self.data_dir / "server.log", "ab")
        root = Path(__file__).resolve().parents[1]
        self.process = subprocess.Popen(argv, cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"the server exited with {self.process.returncode}; see {self.data_dir}/server.log")
            try:
                if httpx.get(self.url + "/v1/health", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.kill()
        raise RuntimeError(f"the server did not answer within {timeout:.0f} s; see {self.data_dir}/server.log")

    def stop(self, timeout: float = 30.0) -> int | None:
        """SIGTERM (a clean shutdown) and wait; the exit code."""
        if self.process is None or self.process.poll() is not None:
            return None if self.process is None else self.process.returncode
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()

    def kill(self) -> None:
        """SIGKILL: the server stops without any clean-up (its workers notice and exit)."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
