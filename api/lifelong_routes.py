"""The service's lifelong-SPI resource (:mod:`nrp.shadow.lifelong`): loops whose executions are
posted one by one -- from a real robot or the simulator -- and whose current parameters are read back.

- ``POST /v1/lifelong`` ``{"models": NAME, "settings": {...}}``: a new loop from the pretrained
  models in ``<data>/models/NAME`` (made by ``nrp lifelong pretrain -o <data>/models/NAME``);
  ``settings`` are :class:`nrp.shadow.lifelong.LoopSettings`; answers 201 with the loop's id and status;
- ``GET /v1/lifelong``: the loops; ``GET /v1/lifelong/{id}``: one loop's status -- ``values``
  (the current optimum), ``next_values`` (what the next execution should use), the buffer, the last refit;
- ``POST /v1/lifelong/{id}/executions`` with one execution (:func:`nrp.shadow.lifelong.execution_from_json`):
  recorded into the ring buffer; when a refit is due the pretrained model is finetuned and SPI
  re-optimises before the answer (seconds), which holds ``next_values``.

Each loop is the folder ``<data>/lifelong/<id>/`` (its state survives a restart); posts to one
loop are taken one at a time. Ids are ``l-`` and 32 hex digits, made by the server; a models
name must match ``[A-Za-z0-9_.-]{1,64}`` and never leaves ``<data>/models/``.
"""
from __future__ import annotations

import re
import threading
import uuid
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool

from nrp.formats.errors import InputError
from nrp.formats.json_text import parse_json

__all__ = ["LOOP_ID", "lifelong_router"]

LOOP_ID = re.compile(r"l-[0-9a-f]{32}")
_MODELS_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def _json(raw: bytes) -> Any:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"body: byte {exc.start}", "not valid UTF-8") from None
    return parse_json(text, "body")


def lifelong_router(data: Path) -> APIRouter:
    """The routes (module docs) over the data folder ``data``."""
    from nrp.shadow.lifelong import LifelongLoop, LoopSettings, execution_from_json, lifelong_program

    routes = APIRouter(prefix="/v1")
    root = data / "lifelong"
    locks: dict[str, threading.Lock] = {}
    guard = threading.Lock()

    def lock(loop_id: str) -> threading.Lock:
        with guard:
            return locks.setdefault(loop_id, threading.Lock())

    def folder(loop_id: str) -> Path:
        if not LOOP_ID.fullmatch(loop_id):
            raise HTTPException(404, f"no lifelong loop {loop_id!r} (ids are l- and 32 hex digits)")
        path = root / loop_id
        if not (path / "settings.json").is_file():
            raise HTTPException(404, f"no lifelong loop {loop_id}")
        return path

    def create(body: Any) -> dict[str, Any]:
        if not isinstance(body, dict):
            raise InputError("body", "expected an object {\"models\": NAME, \"settings\": {...}}")
        unknown = sorted(set(body) - {"models", "settings"})
        if unknown:
            raise InputError(f"body.{unknown[0]}", "unknown field (fields: models, settings)")
        name = body.get("models")
        if not isinstance(name, str) or not _MODELS_NAME.fullmatch(name):
            raise InputError("body.models", "expected the name of a folder of <data>/models/ ([A-Za-z0-9_.-]{1,64})")
        models = data / "models" / name
        if not models.is_dir():
            raise InputError("body.models", f"no pretrained models {name!r} on the server "
                                            f"(nrp lifelong pretrain SOURCE -o <data>/models/{name})")
        settings = body.get("settings", {})
        if not isinstance(settings, dict):
            raise InputError("body.settings", "expected an object")
        loop_id = f"l-{uuid.uuid4().hex}"
        try:
            loop = LifelongLoop.create(root / loop_id, lifelong_program(), models, LoopSettings.from_json(settings))
        except InputError as exc:
            if exc.place.startswith("settings"):
                raise InputError(f"body.{exc.place}", exc.message) from None
            raise InputError("body.models", exc.message) from None
        except TypeError as exc:
            raise InputError("body.settings", str(exc)) from None
        return {"id": loop_id, **loop.status()}

    def post(loop_id: str, body: Any) -> dict[str, Any]:
        path = folder(loop_id)
        with lock(loop_id):
            loop = LifelongLoop.open(path)
            rec = loop.record(execution_from_json(body, loop.program, "body"))
            status = loop.status()
        return {"id": loop_id, "index": rec.index, "success": rec.success, "refit": rec.refit or None,
                "values": status["values"], "next_values": status["next_values"], "executions": status["executions"]}

    def status(loop_id: str) -> dict[str, Any]:
        path = folder(loop_id)
        with lock(loop_id):
            return {"id": loop_id, **LifelongLoop.open(path).status()}

    def listing() -> dict[str, Any]:
        found = sorted(p.name for p in root.glob("l-*") if LOOP_ID.fullmatch(p.name) and (p / "state.json").is_file())
        return {"loops": [status(i) for i in found]}

    @routes.post("/lifelong", status_code=201, tags=["lifelong"])
    async def create_loop(request: Request) -> dict[str, Any]:
        """A new lifelong-SPI loop from pretrained models (module docs)."""
        body = _json(await request.body())
        return await run_in_threadpool(create, body)

    @routes.get("/lifelong", tags=["lifelong"])
    async def list_loops() -> dict[str, Any]:
        """Every loop's status."""
        return await run_in_threadpool(listing)

    @routes.get("/lifelong/{loop_id}", tags=["lifelong"])
    async def get_loop(loop_id: str) -> dict[str, Any]:
        """A loop's current parameters (``values``, ``next_values``), buffer and last refit."""
        return await run_in_threadpool(status, loop_id)

    @routes.post("/lifelong/{loop_id}/executions", tags=["lifelong"])
    async def post_execution(loop_id: str, request: Request) -> dict[str, Any]:
        """Record one execution; finetune and re-optimise when due; the parameters to use next."""
        body = _json(await request.body())
        return await run_in_threadpool(post, loop_id, body)

    return routes
