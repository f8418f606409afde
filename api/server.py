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
- ``POST /v1/query``: a Prolog goal, answered under the sandbox;
- ``POST /v1/assist/sessions``: a dialogue with the interactive assistant (a sanding or polishing
  program for the blade cell); ``GET /v1/assist/sessions``, ``GET /v1/assist/sessions/{id}``
  (state, question, messages, transcript, runs, program); ``POST /v1/assist/sessions/{id}/answers``
  ``{"text": ..., "wait": s}``: the answer is worked on in a worker (perception, planning,
  simulation and execution are long), the session ``working`` meanwhile; ``wait`` seconds (at most
  60) the request waits for the next question.
- for the workbench page (:mod:`nrp.api.workbench`, served at ``/``):
  ``GET /v1/examples``, ``POST /v1/examples/{name}``: the bundled demonstrations, stored as traces;
  ``GET /v1/traces/{id}/timeline`` and ``/poses``: a trace's states, actions and objects, its
  tracked positions; ``GET /v1/traces/{id}/abstraction``: the candidate task sequences with
  their proofs (or why there is none); ``POST /v1/programs/validate``: parse edited program text;
  ``POST /v1/programs/{id}/edits``: store it as a new program; ``POST /v1/runs``: execute a
  stored program in its scene as a job (kind ``run``), its frames at
  ``GET /v1/jobs/{id}/frames/{n}``.
- ``POST /v1/lifelong``, ``GET /v1/lifelong/{id}``, ``POST /v1/lifelong/{id}/executions``:
  lifelong-SPI loops, executions posted one by one, current parameters read back (:mod:`nrp.api.lifelong_routes`).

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
  (``--token`` or ``NRP_API_TOKEN``) every endpoint but ``/v1/health``, the API docs
  (``/docs``, ``/openapi.json``) and the workbench's page and static files (``/``,
  ``/static/...``: no data in them) needs ``Authorization: Bearer <token>`` (the scheme in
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
import uuid
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from pydantic import BaseModel, Field, ValidationError, field_validator
from starlette.exceptions import HTTPException as StarletteHTTPException
from uvicorn.protocols.http.h11_impl import H11Protocol

from nrp.api import tasks, views, workbench
from nrp.api.jobs import JobRunner
from nrp.api.lifelong_routes import lifelong_router
from nrp.api.store import Store, check_id
from nrp.api.workers import TaskCancelled, TaskFailed, WorkerCrashed, WorkerPool
from nrp.formats.errors import InputError, NrpError, Unavailable
from nrp.formats.json_text import parse_json
from nrp.formats.program import Program, diff
from nrp.formats.program_text import from_text, outline, to_text
from nrp.formats.values import ProgramError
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
#: Paths answered without the token: liveness, the API's own description and the workbench page.
OPEN_PATHS = frozenset({"/v1/health", "/docs", "/docs/oauth2-redirect", "/openapi.json", "/", "/favicon.ico"})
#: Path prefixes answered without the token: the workbench's and the API docs' static files.
OPEN_PREFIXES = ("/static/",)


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
    """ASGI middleware: with a token set, every path but :data:`OPEN_PATHS` (and those under
    :data:`OPEN_PREFIXES`) needs
    ``Authorization: Bearer <token>`` (the scheme in any case, RFC 7235); checked before
    anything of the request body is read, so a client without the token learns nothing
    from how its body would have been parsed."""

    def __init__(self, app: Any, token: str):
        self.app = app
        self.expected = token.encode("utf-8")

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        path = scope.get("path", "")
        if scope["type"] != "http" or path in OPEN_PATHS or path.startswith(OPEN_PREFIXES) or self._authorized(scope):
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


class PerturbationSpec(BaseModel):
    """The worlds' variation (``nrp.sim.skills.perturb.Variation``), in metres."""

    bar_tip: float = Field(0.01, ge=0, le=0.1, description="radius of the bars' random offset")
    product: float = Field(0.01, ge=0, le=0.1, description="radius of the products' random offset")
    bar_shift: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3,
                                   description="offset every bar shares (x, y, z), e.g. [0, 0, -0.008]: 8 mm low")

    @field_validator("bar_shift")
    @classmethod
    def _small(cls, shift: list[float]) -> list[float]:
        if any(not -0.1 <= v <= 0.1 for v in shift):
            raise ValueError("each component between -0.1 and 0.1 m")
        return shift


class OptimizationRequest(BaseModel):
    """Optimise a stored program with Shadow Program Inversion (``shadow.spi.optimize``). With
    ``scene``, the closed loop for a synthesized program (``api.tasks.close_loop_program``):
    ``executions`` executions in that scene under ``perturb``, its shadow trained on them, SPI
    refined in ``rounds``, and the result executed on ``verify`` seeded worlds next to its input;
    a program that does worse than its input is refused (the job fails with the reason)."""

    program: str | dict[str, Any] = Field(description="a program id (p-...) or an nrp-program/1 document")
    scene: str | None = Field(None, max_length=100, description="run the closed loop in this scene (lab, supermarket)")
    executions: int = Field(60, ge=4, le=5000, description="with scene: executions to train the shadow on")
    vary: list[str] = Field(default_factory=list, max_length=1000,
                            description="with scene: parameters, skills or subprograms varied (default: all not frozen)")
    perturb: PerturbationSpec = Field(default_factory=PerturbationSpec)
    rounds: int = Field(1, ge=0, le=10, description="with scene: refinement rounds")
    per_round: int = Field(20, ge=1, le=1000, description="with scene: executions per refinement round")
    verify: int = Field(10, ge=1, le=1000, description="seeded executions in the program's scene of input and result "
                                                       "each before the result is stored (refused if it does worse)")
    epochs: int = Field(60, ge=1, le=1000, description="with scene: training epochs")
    objective: str | None = Field(None, max_length=100,
                                  description="default fail+cycle; with scene fail+0.02*cycle (a failure weighs "
                                              "as much as 50 s of cycle time)")
    iterations: int = Field(200, ge=1, le=100_000)
    starts: int = Field(16, ge=1, le=1024)
    freeze: list[str] = Field(default_factory=list, max_length=1000,
                              description="parameter paths subprogram/skill.param kept fixed")
    lr: float = Field(0.01, gt=0, le=10)
    seed: int = 0
    models: str | None = Field(None, description="a finished training job (j-..., POST /v1/shadow-models) whose "
                               "shadow skill to use; null: the default models")


class TrainingRequest(BaseModel):
    """The SPI wizard's dataset, training and evaluation of one skill of a stored program in its scene."""

    program: str = Field(description="a program id (p-...)")
    skill: str = Field(max_length=200, description="the skill to learn, subprogram/skill (its numeric parameters "
                       "are drawn over their domains)")
    executions: int = Field(24, ge=3, le=1000, description="executions in the scene (seeded perturbations)")
    held_out: float = Field(0.25, gt=0, lt=1, description="share of the executions held out for evaluation")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="first perturbation seed and the sampling seed")
    hidden: int = Field(128, ge=1, le=1024, description="GRU width of the adapter")
    layers: int = Field(4, ge=1, le=8, description="GRU layers")
    epochs: int = Field(100, ge=1, le=10_000)
    lr: float = Field(1e-3, gt=0, le=1, description="AdamW learning rate (linear decay)")
    stride: int = Field(10, ge=1, le=100, description="the adapter's temporal stride (steps)")


class AssistSessionRequest(BaseModel):
    """A new dialogue with the assistant over the blade cell."""

    seed: int = Field(0, ge=0, le=1_000_000, description="the cell's seed: where its defects are")
    defects: int = Field(6, ge=1, le=8, description="defects on the blade section")


class AssistAnswer(BaseModel):
    """The user's answer to the session's pending question, in free text."""

    text: str = Field(max_length=2000, description="e.g. 'point two millimetres', 'Use an orbital sander.'")
    wait: float = Field(0.0, ge=0, le=60, description="seconds to wait for the assistant's reply (0: answer at once)")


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


class ProgramTextRequest(BaseModel):
    """Program text (the ``nrp-program/1`` text form) to parse; with ``base``, the changes from that
    stored program."""

    text: str = Field(description="the program as text (GET /v1/programs/{id}/text), edited")
    base: str | None = Field(None, description="a program id (p-...) to compare with")


class EditRequest(BaseModel):
    """Edited program text, stored as a new program whose parent is the program edited."""

    text: str = Field(description="the program as text, edited")


class RunRequest(BaseModel):
    """Execute a stored program in its scene's physics (``nrp run``), filmed."""

    program: str = Field(description="a program id (p-...)")
    perturb_seed: int | None = Field(None, ge=0, le=2**31 - 1, description="perturb the scene with this seed "
                                     "(bars and products shifted by up to 1 cm); null: the nominal scene")
    render: bool = Field(True, description="render frames of the execution (workcell | close-up on the product)")
    fps: float = Field(2.0, gt=0, le=10, description="frames per simulated second")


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
        state.store.interrupt_sessions("The server restarted before I finished with your last answer: "
                                       "please answer again.")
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

    app = FastAPI(title="nrp", version="1", lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Knowledge-driven robot program synthesis: traces, programs, jobs, queries. "
                              "The workbench page is at /.")
    workbench.mount(app)        # /, /static/..., /docs from the package's own files (no CDN)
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
        """A stored program: the nrp-program/1 document, its text form, the synthesis report and the
        text's ``outline`` (each program part's lines and provenance)."""
        row = await _program(request.app.state, program_id)
        return {**_program_view(row), "outline": await run_in_threadpool(_outline_of, row["program"])}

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
        result: objective per iteration (``history``), ``initial``/``final``, each term's
        ``parts`` before and after, the parameter ``changes`` and ``diff``, and the shadow's
        ``predicted`` trajectories (prior, initial, optimised). The shadow program starts at the
        robot's state in the program's scene."""
        from nrp.shadow.objectives import parse_objective

        state = request.app.state
        closed = body.scene is not None or isinstance(body.program, dict)
        if body.objective is None:
            body.objective = "fail+0.02*cycle" if closed else "fail+cycle"
        try:
            parse_objective(body.objective)
        except ValueError as exc:
            raise ApiError(422, "invalid_request", f"body.objective: {exc}", place="body.objective") from None
        if closed:
            return await _close_loop(state, body)
        parent = await _program(state, body.program, place="body.program")
        params = body.model_dump(include={"program", "objective", "iterations", "starts", "freeze", "lr", "seed",
                                           "verify", "models"})

        def finish(output: dict[str, Any]) -> tuple[Any, dict | None]:
            summary = {k: output[k] for k in ("spi", "accepted", "reason", "verification")}
            if not output["accepted"]:
                return summary, {"type": "refused", "message": output["reason"]}
            pid = state.store.add_program(trace=parent["trace"], scene=parent["scene"], options=params,
                                          program=output["program"], text=output["text"], report=output["spi"],
                                          source="optimization", parent=parent["id"])
            return {"program": pid, **summary}, None

        kwargs = {k: v for k, v in params.items() if k not in ("program", "models")}
        if body.models is not None:
            kwargs["models"] = str(await _trained_models(state, body.models, parent))
        if parent["scene"] in state.scenes:           # the shadow program starts where the program does
            kwargs["scene"] = parent["scene"]
        job = state.runner.start("optimize", params, tasks.optimize_program,
                                 dict(program=parent["program"], **kwargs), finish)
        return await run_in_threadpool(state.store.job, job)

    @routes.post("/shadow-models", status_code=202, tags=["jobs"], openapi_extra=_body_schema(TrainingRequest))
    async def start_training(request: Request,
                             body: TrainingRequest = Depends(_json_body(TrainingRequest))) -> dict[str, Any]:
        """Dataset, training and evaluation of the shadow skill of one skill of a stored program
        (job kind ``train``, :func:`nrp.api.tasks.train_shadow_skill`): the program executed in its
        scene with seeded perturbations and the skill's parameters drawn over their domains, the
        skill's shadow trained on all but the held-out share, then evaluated on those. Its result:
        the executions (varied values, outcome, cycle time, peak force), the loss per epoch, the
        held-out metrics and held-out executions against their prediction. Pass the job's id as
        ``models`` to POST /v1/optimizations to optimise with the trained skill."""
        state = request.app.state
        row = await _program(state, body.program, place="body.program")
        scene = _checked_scene(state, row["scene"])
        skills = [f"{sub['name']}/{skill['name']}" for sub in row["program"]["subprograms"] for skill in sub["skills"]]
        if body.skill not in skills:
            raise ApiError(422, "invalid_request", f"body.skill: program {row['id']} has no skill {body.skill!r} "
                           f"(skills: {', '.join(skills)})", place="body.skill")
        params = body.model_dump()
        folder = data / "shadow" / f"training-{uuid.uuid4().hex}"

        def finish(output: dict[str, Any], job: str) -> tuple[Any, dict | None]:
            os.replace(folder, data / "shadow" / job)      # where POST /v1/optimizations finds it
            return {"program": row["id"], "scene": scene, **output}, None

        job = state.runner.start("train", {**params, "scene": scene}, tasks.train_shadow_skill,
                                 dict(program=row["program"], scene=scene, models=str(folder),
                                      **{k: v for k, v in params.items() if k != "program"}),
                                 finish, finish_with_key=True)
        return await run_in_threadpool(state.store.job, job)

    async def _trained_models(state: Any, job_id: str, parent: dict[str, Any]) -> Path:
        """The shadow-models folder of a finished training job, for programs of its skill layout."""
        key = _checked_id(job_id, "j", "body.models")
        job = await run_in_threadpool(state.store.job, key)
        if job is None or job["kind"] != "train":
            raise ApiError(404, "not_found", f"no training job {key} (POST /v1/shadow-models)", place="body.models")
        if job["state"] != "done":
            raise ApiError(409, "conflict", f"training job {key} is {job['state']}, not done", place="body.models")
        folder = data / "shadow" / key
        if not folder.is_dir():
            raise ApiError(404, "not_found", f"the models of training job {key} are gone", place="body.models")
        return folder

    async def _close_loop(state: Any, body: OptimizationRequest) -> dict[str, Any]:
        """``POST /v1/optimizations`` with a scene: the closed-loop job (kind ``close_loop``)."""
        from nrp.formats.program import Program
        from nrp.formats.values import ProgramError
        from nrp.sim.scene import list_scenes

        if isinstance(body.program, dict):
            try:
                document = Program.from_json(body.program, source="body.program").to_json()
            except ProgramError as exc:
                raise ApiError(422, "invalid_program", str(exc), place="body.program") from None
            parent = {"id": None, "trace": None, "scene": document.get("scene") or body.scene}
        else:
            parent = await _program(state, body.program, place="body.program")
            document = parent["program"]
        scene = body.scene or parent["scene"]
        if scene not in list_scenes():
            raise ApiError(422, "invalid_request", f"unknown scene {scene!r} (scenes: {', '.join(list_scenes())})",
                           place="body.scene")
        if document.get("scene") and document["scene"] != scene:
            raise ApiError(422, "invalid_request", f"the program is for scene {document['scene']!r}, not {scene!r}",
                           place="body.scene")
        params = body.model_dump()
        params["scene"] = scene
        kwargs = {k: v for k, v in params.items() if k in ("executions", "vary", "freeze", "perturb", "objective",
                                                             "rounds", "per_round", "verify", "iterations", "starts",
                                                             "lr", "seed", "epochs")}

        def finish(output: dict[str, Any]) -> tuple[Any, dict | None]:
            summary = {k: output[k] for k in ("accepted", "reason", "verification", "spi", "rounds", "executions")}
            if not output["accepted"]:
                return summary, {"type": "refused", "message": output["reason"]}
            pid = state.store.add_program(trace=parent["trace"], scene=scene, options=params,
                                          program=output["program"], text=output["text"], report=summary,
                                          source="optimization", parent=parent["id"])
            return {"program": pid, **summary}, None

        job = state.runner.start("close_loop", params, tasks.close_loop_program,
                                 dict(program=document, scene=scene, **kwargs), finish)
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

    # ---------------------------------------------------------- workbench
    @routes.get("/examples", tags=["workbench"])
    async def list_examples() -> dict[str, Any]:
        """The bundled demonstrations (``examples/demos``) the workbench offers to pick from."""
        return {"examples": workbench.examples()}

    @routes.post("/examples/{name}", status_code=201, tags=["workbench"])
    async def store_example(request: Request, name: str) -> JSONResponse:
        """Store a bundled demonstration as a trace (as POST /v1/traces with its file); 201 if new."""
        path = workbench.example_path(name)
        if path is None:
            raise ApiError(404, "not_found", f"no bundled demonstration {name!r}: see GET /v1/examples",
                           place="path.name")
        data = _parse_trace_text(await run_in_threadpool(path.read_bytes))
        key, created, summary = await _store_trace(request.app.state, data)
        return JSONResponse({"id": key, "created": created, **summary}, status_code=201 if created else 200)

    @routes.get("/traces/{trace_id}/timeline", tags=["workbench"])
    async def trace_timeline(request: Request, trace_id: str) -> dict[str, Any]:
        """A stored trace laid out in time: objects and agents (types as CURIEs), states (relations
        with their roles, start and end in s) and the NEEM's actions (recorded and anonymous) with
        the trace states of their initial, runtime and terminal situations."""
        data = await _trace_document(request.app.state, trace_id)
        return {"id": trace_id, **await run_in_threadpool(views.trace_timeline, data)}

    @routes.get("/traces/{trace_id}/poses", tags=["workbench"])
    async def trace_poses(request: Request, trace_id: str,
                          max_samples: int = Query(300, ge=2, le=10_000)) -> dict[str, Any]:
        """The tracked positions (m) of every frame of a stored trace over time (s), thinned to
        ``max_samples`` per track."""
        data = await _trace_document(request.app.state, trace_id)
        return {"id": trace_id, **await run_in_threadpool(views.trace_poses, data, max_samples)}

    @routes.get("/traces/{trace_id}/abstraction", tags=["workbench"])
    async def trace_abstraction(request: Request, trace_id: str,
                                max_candidates: int = Query(20, ge=1, le=200)) -> dict[str, Any]:
        """Why these tasks: the trace's candidate task sequences, most specific first, each task with
        its action, parameters and proof (which condition held in which situation, from which trace
        states), as ``nrp abstract --json``; or ``failure``: the action no task fits and, per task
        type, the condition that failed. ``descriptions`` says what each task type does. Computed
        by a worker (it needs a knowledge base with the trace's NEEM)."""
        state = request.app.state
        data = await _trace_document(state, trace_id)
        result = await _in_pool(state, tasks.abstract_trace, trace=data, max_candidates=max_candidates)
        return {"id": trace_id, **result}

    @routes.post("/programs/validate", tags=["workbench"], openapi_extra=_body_schema(ProgramTextRequest))
    async def validate_program(request: Request,
                               body: ProgramTextRequest = Depends(_json_body(ProgramTextRequest))) -> dict[str, Any]:
        """Parse program text (``nrp.formats.program_text.from_text``): 200 with the program, its
        canonical text, outline and (with ``base``) the changed parameters; 422 ``invalid_program``
        naming the line and column (``place`` ``body.text: line L column C``, ``line``, ``column``)
        and the program part (``where``, e.g. ``hang/search.vel``)."""
        base = await _program(request.app.state, body.base, place="body.base") if body.base else None
        program = await run_in_threadpool(_parse_program_text, body.text)
        return await run_in_threadpool(_program_check, program, base)

    @routes.post("/programs/{program_id}/edits", status_code=201, tags=["workbench"],
                 openapi_extra=_body_schema(EditRequest))
    async def edit_program(request: Request, program_id: str,
                           body: EditRequest = Depends(_json_body(EditRequest))) -> dict[str, Any]:
        """Store edited program text as a new program (``source: edit``, ``parent``: the program
        edited, same trace and scene); its text is stored in canonical form. 422 as
        ``/programs/validate`` for text that does not parse."""
        state = request.app.state
        parent = await _program(state, program_id)
        program = await run_in_threadpool(_parse_program_text, body.text)
        check = await run_in_threadpool(_program_check, program, parent)
        pid = await run_in_threadpool(lambda: state.store.add_program(
            trace=parent["trace"], scene=parent["scene"], options={"edited": parent["id"]}, program=program.to_json(),
            text=check["text"], report={"edited_from": parent["id"], "diff": check["diff"]}, source="edit",
            parent=parent["id"]))
        return {**_program_view(await _program(state, pid)), "outline": check["outline"], "diff": check["diff"]}

    @routes.post("/runs", status_code=202, tags=["workbench"], openapi_extra=_body_schema(RunRequest))
    async def start_run(request: Request, body: RunRequest = Depends(_json_body(RunRequest))) -> dict[str, Any]:
        """Execute a stored program in its scene as a background job (kind ``run``): the goal is
        inferred as by ``nrp run``. Its result: success, task success and the goal's check, the
        per-skill table (path, skill type, outcome, start and duration in s, parameters), the
        trace (``t`` s, TCP ``x y z`` m, ``gripper`` m, ``fx fy fz`` N, ``tx ty tz`` N m at
        50 Hz, ``skill`` index per row) and ``frames`` ``[{number, time}]``, each a JPEG at
        ``GET /v1/jobs/{id}/frames/{number}``."""
        state = request.app.state
        row = await _program(state, body.program, place="body.program")
        scene = _checked_scene(state, row["scene"])
        params = body.model_dump()

        def finish(output: dict[str, Any], job: str) -> tuple[Any, dict | None]:
            frames = output.pop("frames")
            state.store.add_frames(job, frames)
            output["frames"] = [{"number": i, "time": round(t, 4)} for i, (t, _) in enumerate(frames)]
            return {"program": row["id"], **output}, None

        job = state.runner.start("run", {**params, "scene": scene}, tasks.execute_program,
                                 dict(program=row["program"], scene=scene, perturb_seed=body.perturb_seed,
                                      render=body.render, fps=body.fps), finish, finish_with_key=True)
        return await run_in_threadpool(state.store.job, job)

    @routes.get("/jobs/{job_id}/frames/{number}", tags=["workbench"],
                responses={200: {"content": {"image/jpeg": {}}, "description": "the frame"}})
    async def get_frame(request: Request, job_id: str, number: int) -> Response:
        """Frame ``number`` of a run job: workcell overview | close-up on the product (JPEG)."""
        state = request.app.state
        job = await _job(state, job_id)
        frame = await run_in_threadpool(state.store.frame, job["id"], number)
        if frame is None:
            raise ApiError(404, "not_found", f"job {job['id']} has no frame {number}", place="path.number")
        return Response(frame["body"], media_type=frame["type"],
                        headers={"X-Frame-Time": str(frame["time"]), "Cache-Control": "private, max-age=3600"})

    # -------------------------------------------------------------- query
    @routes.post("/query", tags=["knowledge base"], openapi_extra=_body_schema(QueryRequest))
    async def query(request: Request,
                    body: QueryRequest = Depends(_json_body(QueryRequest))) -> dict[str, Any]:
        """Answer a Prolog goal against the knowledge base (ontologies and scene maps), read-only,
        under library(sandbox) and the limits given."""
        return await _safe_query(request.app.state, body)

    # ---------------------------------------------------------- assistant
    @routes.post("/assist/sessions", status_code=201, tags=["assistant"],
                 openapi_extra=_body_schema(AssistSessionRequest))
    async def start_session(request: Request,
                            body: AssistSessionRequest = Depends(_json_body(AssistSessionRequest))) -> dict[str, Any]:
        """A new dialogue: the session with the assistant's first question."""
        state = request.app.state
        key = state.store.new_session_id()
        output = await _in_worker(state, tasks.assist_start, session_id=key, seed=body.seed, defects=body.defects)
        await run_in_threadpool(state.store.add_session, key, data=output["session"], reply=output["reply"],
                                state=output["session"]["state"])
        return await _session_view(state, key)

    @routes.get("/assist/sessions", tags=["assistant"])
    async def list_sessions(request: Request, limit: int = Query(100, ge=1, le=1000)) -> dict[str, Any]:
        return {"sessions": await run_in_threadpool(request.app.state.store.sessions, limit)}

    @routes.get("/assist/sessions/{session_id}", tags=["assistant"])
    async def get_session(request: Request, session_id: str) -> dict[str, Any]:
        """A session: state (asking, working, done, failed), question, last messages, transcript, runs,
        program id."""
        return await _session_view(request.app.state, _checked_id(session_id, "s", "path.session_id"))

    @routes.post("/assist/sessions/{session_id}/answers", status_code=202, tags=["assistant"],
                 openapi_extra=_body_schema(AssistAnswer))
    async def answer_session(request: Request, session_id: str,
                             body: AssistAnswer = Depends(_json_body(AssistAnswer))) -> JSONResponse:
        """Answer the pending question; 202 while the assistant works on it (poll the session), 200
        with the next question when it finished within ``wait`` seconds; 409 if the session is
        working on an answer already or is over."""
        state = request.app.state
        key = _checked_id(session_id, "s", "path.session_id")
        view = await _session_view(state, key)
        if view["state"] != "asking":
            raise ApiError(409, "session_busy" if view["state"] == "working" else "session_over",
                           f"session {key} is {view['state']}: it takes no answer now", place="path.session_id")
        row = await run_in_threadpool(state.store.session, key)
        if not await run_in_threadpool(state.store.update_session, key, state="working", expect="asking"):
            raise ApiError(409, "session_busy", f"session {key} is working on another answer", place="path.session_id")

        def finish(output: dict[str, Any]) -> tuple[Any, dict | None]:
            return _finish_answer(state.store, key, row, output)

        job = state.runner.start("assist", {"session": key}, tasks.assist_answer,
                                 dict(session=row["data"], text=body.text), finish)
        await run_in_threadpool(state.store.update_session, key, job=job)     # the state is the job's to set now
        deadline = time.monotonic() + body.wait
        view = await _session_view(state, key)
        while view["state"] == "working" and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
            view = await _session_view(state, key)
        return JSONResponse(view, status_code=202 if view["state"] == "working" else 200)

    app.include_router(open_routes)
    app.include_router(routes)
    app.include_router(lifelong_router(data))      # /v1/lifelong: api/lifelong_routes.py
    return app


async def _in_worker(state: Any, func: Any, **kwargs: Any) -> Any:
    """Run ``func`` in the worker pool and wait for its result (a failure as an API error)."""
    task = state.pool.submit(func, **kwargs)
    try:
        return await asyncio.wrap_future(task.future)
    except TaskFailed as exc:
        raise ApiError(500, exc.type, exc.message) from None
    except (WorkerCrashed, TaskCancelled) as exc:
        raise ApiError(503, "worker_unavailable", str(exc)) from None


def _finish_answer(store: Store, key: str, before: dict[str, Any], output: dict[str, Any]) -> tuple[Any, dict | None]:
    """Store what the worker made of an answer: the new state and reply, the program (as a stored
    program of source ``assistant`` when it changed); an error leaves the session as it was."""
    if "error" in output:
        reply = {**before["reply"], "messages": [f"I could not go on: {output['error']['message']}"],
                 "understood": False}
        store.update_session(key, state="asking", reply=reply)
        return None, output["error"]
    data = output["session"]
    program_id = None
    if data.get("program") and data["program"] != before["data"].get("program"):
        doc = data["program"]
        program_id = store.add_program(trace=None, scene="blade", options={"session": key}, program=doc["program"],
                                       text=doc["text"], report={"runs": data.get("runs", [])}, source="assistant")
    store.update_session(key, state=data["state"], data=data, reply=output["reply"], program=program_id)
    return {"session": key, "state": data["state"], "program": program_id}, None


async def _session_view(state: Any, key: str) -> dict[str, Any]:
    row = await run_in_threadpool(state.store.session, key)
    if row is None:
        raise ApiError(404, "not_found", f"no session {key}", place="path.session_id")
    if row["state"] == "working" and row["job"]:                # a job that ended without finishing the answer
        job = await run_in_threadpool(state.store.job, row["job"])
        if job is not None and job["state"] in ("failed", "cancelled", "interrupted"):
            reply = {**row["reply"], "messages": [f"The work on your answer stopped ({job['message']}): please "
                                                  "answer again."], "understood": False}
            await run_in_threadpool(state.store.update_session, key, state="asking", reply=reply, expect="working")
            row = await run_in_threadpool(state.store.session, key)
    data, reply = row["data"], row["reply"]
    return {"id": row["id"], "state": row["state"], "question": reply.get("question") if row["state"] != "done" else None,
            "messages": reply.get("messages", []), "understood": reply.get("understood", True),
            "transcript": data.get("transcript", []), "runs": data.get("runs", []), "program": row["program"],
            "job": row["job"], "created": row["created"], "updated": row["updated"]}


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


async def _trace_document(state: Any, trace_id: str) -> Any:
    """The parsed JSON of a stored trace (404 if there is none)."""
    key = _checked_id(trace_id, "t", "path.trace_id")
    row = await run_in_threadpool(state.store.trace, key, body=True)
    if row is None:
        raise ApiError(404, "not_found", f"no trace {key}", place="path.trace_id")
    return json.loads(row["body"])


async def _in_pool(state: Any, func: Any, **kwargs: Any) -> Any:
    """Run ``func(ctx, **kwargs)`` in the worker pool and wait for it, failures mapped to answers:
    an ``InputError`` of the task 422, a crashed or cancelled worker 503, anything else 500."""
    task = state.pool.submit(func, **kwargs)
    try:
        return await asyncio.wrap_future(task.future)
    except TaskFailed as exc:
        status = 422 if isinstance(exc.cause, InputError) else 500
        place = getattr(exc.cause, "place", "") or ""
        raise ApiError(status, "task_failed", f"{exc.type}: {exc.message}", **({"place": place} if place else {})
                       ) from None
    except (TaskCancelled, WorkerCrashed) as exc:
        raise ApiError(503, "unavailable", str(exc), retry_after=1) from None


def _parse_program_text(text: str) -> Program:
    """``from_text`` of edited text; 422 ``invalid_program`` with the line and column."""
    try:
        return from_text(text, source="text")
    except ProgramError as exc:
        where = f": line {exc.line} column {exc.column}" if exc.line is not None else ""
        head = f"line {exc.line}, column {exc.column}: " if exc.line is not None else ""
        raise ApiError(422, "invalid_program", head + (f"{exc.place}: " if exc.place else "") + exc.message,
                       place="body.text" + where, line=exc.line, column=exc.column, where=exc.place) from None
    except ValueError as exc:
        raise ApiError(422, "invalid_program", str(exc), place="body.text") from None


def _program_check(program: Program, base: dict[str, Any] | None) -> dict[str, Any]:
    """What ``/programs/validate`` answers for a parsed program (``base``: a stored program's row)."""
    changes = diff(Program.from_json(base["program"]), program) if base is not None else []
    return {"valid": True, "program": program.to_json(), "text": to_text(program), "outline": outline(program),
            "skills": sum(1 for _ in program.skills()), "base": base["id"] if base else None, "diff": changes}


def _outline_of(document: dict[str, Any]) -> list[dict[str, Any]]:
    return outline(Program.from_json(document))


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

    os.environ.setdefault("MUJOCO_GL", "osmesa")              # the workers render run frames offscreen
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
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
