"""The work that runs in worker processes (:mod:`nrp.api.workers`): synthesis, optimisation and
the conversion of one trace file for ``nrp batch``.

Each function takes the worker's :class:`~nrp.api.workers.TaskContext` first and returns plain
JSON-able data, so results cross the process boundary and go into SQLite unchanged::

    from nrp.api.workers import WorkerPool
    from nrp.api import tasks

    with WorkerPool(1) as pool:
        out = pool.submit(tasks.synthesize_trace, trace=data, scene="lab").future.result()
        out["programs"][0]["program"]      # nrp-program/1 document (out["programs"] == [] if none)
        out["report"]                      # SynthesisReport.to_json()

A worker keeps the scenes it loaded (``ctx.cache``); after every task it drops the
demonstrations' graphs and TF tracks from its knowledge base, so a long-running worker does
not grow and one task's NEEM never influences the next.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from nrp.api.workers import TaskContext
from nrp.formats.errors import InputError
from nrp.kb import queries

__all__ = ["convert_trace", "optimize_program", "synthesize_trace", "warm_up"]


def _scene(ctx: TaskContext, name: str):
    """Scene ``name`` loaded into this worker's KB (once per worker), reset to its initial state."""
    from nrp.sim.scene import load_scene

    scenes = ctx.cache.setdefault("scenes", {})
    if name not in scenes:
        scenes[name] = load_scene(ctx.kb, name)
    scene = scenes[name]
    scene.reset()
    return scene


def warm_up(ctx: TaskContext) -> None:
    """Make a fresh worker as fast as a used one (``WorkerPool(warmup=warm_up)``): record one
    demonstration with the project's recorder and synthesize it for every scene, so that
    everything a synthesis touches (imports, scenes, kinematics, the knowledge base's
    predicates) has been used once. Takes a few seconds, while the worker starts."""
    from nrp.api.pipeline import SynthesisOptions, make_program
    from nrp.formats.trace_reader import load_trace
    from nrp.sim.demo.record import record
    from nrp.sim.scene import list_scenes
    from nrp.synth import neem

    trace = load_trace(record("hang", 0, variant="healingsalve"), "warm-up",
                       known_class=neem.known_class_checker(ctx.kb))
    try:
        for name in list_scenes():
            # without the physics verification, which would take as long as the program runs
            make_program(ctx.kb, trace, _scene(ctx, name), SynthesisOptions(verify=False))
            _forget_demonstrations(ctx.kb)
    finally:
        _forget_demonstrations(ctx.kb)


def _forget_demonstrations(kb) -> None:
    """Drop every graph but the ontologies and scenes, and every TF track."""
    for graph in kb.graphs():
        if not graph.startswith(("ontology/", "scene/")):
            kb.unload(graph)
    queries.unload_tracks(kb)


def _programs_json(programs) -> list[dict[str, Any]]:
    from nrp.formats.program_text import to_text

    return [{"program": p.to_json(), "text": to_text(p)} for p in programs]


# ------------------------------------------------------------------- synthesis
def synthesize_trace(ctx: TaskContext, *, trace: dict[str, Any], scene: str, source: str = "trace",
                     **options: Any) -> dict[str, Any]:
    """Synthesize from a trace document (already parsed JSON) for ``scene`` with ``options``
    (:class:`~nrp.api.pipeline.SynthesisOptions` fields: ``max_candidates``, ``all_programs``,
    ``plan``, ``demo_weight``).

    Returns ``{"programs": [{"program": doc, "text": str}, ...], "report": {...}, "reason": str}``;
    the list is empty when nothing grounds (``reason`` says why). Raises ``TraceError`` for an
    invalid trace (``source`` names it) and ``SceneError`` for an unknown scene.
    """
    from nrp.api.pipeline import SynthesisOptions, make_program
    from nrp.formats.trace_reader import load_trace
    from nrp.synth import neem

    kb = ctx.kb
    settings = SynthesisOptions(**options)
    ctx.progress(0, 3, f"loading scene {scene}")
    loaded = _scene(ctx, scene)
    ctx.progress(1, 3, "reading the trace")
    parsed = load_trace(trace, source=source, known_class=neem.known_class_checker(kb))
    ctx.progress(2, 3, "abstraction and grounding" + (", motion planning" if settings.plan != "straight" else ""))
    try:
        outcome = make_program(kb, parsed, loaded, settings)
    finally:
        _forget_demonstrations(kb)
    ctx.progress(3, 3, f"{len(outcome.programs)} program(s)")
    return {"programs": _programs_json(outcome.programs), "report": outcome.report.to_json(), "reason": outcome.reason}


# ---------------------------------------------------------------- optimisation
def optimize_program(ctx: TaskContext, *, program: dict[str, Any], objective: str = "fail+cycle",
                     iterations: int = 200, starts: int = 16, freeze: list[str] | None = None,
                     lr: float = 0.01, seed: int = 0) -> dict[str, Any]:
    """Shadow Program Inversion of an ``nrp-program/1`` document (``shadow.spi.optimize``).

    The shadow skills are the default models (``$NRP_SHADOW_MODELS`` or ``~/.cache/nrp/shadow``;
    priors only without them). Progress is the iteration count; ``ctx.should_stop()`` ends the
    optimisation early with what it has. Returns ``{"program": doc, "text": str, "spi":
    SPIResult.to_json() without the program}``.
    """
    from nrp.formats.program import Program
    from nrp.formats.program_text import to_text
    from nrp.shadow.spi import optimize

    source = Program.from_json(program, source="program")

    def progress(i: int, n: int, loss: float) -> None:
        ctx.progress(i, n, f"iteration {i}/{n}, loss {loss:.4g}")

    result = optimize(source, objective, iterations=iterations, starts=starts, freeze=tuple(freeze or ()),
                      lr=lr, seed=seed, progress=progress, should_stop=ctx.should_stop)
    spi = {k: v for k, v in result.to_json().items() if k != "program"}
    return {"program": result.program.to_json(), "text": to_text(result.program), "spi": spi}


# ---------------------------------------------------------------------- batch
RESULT_FILE = "result.json"


def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes: how ``nrp batch`` knows a finished trace is unchanged."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def convert_trace(ctx: TaskContext, *, path: str, scene: str, out_dir: str, simulate: bool = False,
                  perturb_seeds: int = 0, max_candidates: int = 4,
                  settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """Convert one trace file into the folder ``out_dir`` (written atomically), for ``nrp batch``.

    The folder holds ``result.json`` (``status`` ``ok``, ``no_program`` or ``error``, the
    input's ``sha256``, the ``error`` message, timings) and, once the trace was read, what
    ``nrp synth`` writes (:func:`nrp.api.pipeline.write_outcome`). With ``simulate`` the
    demonstration is also evaluated in MuJoCo (:func:`nrp.synth.evaluate.evaluate_demo`: all
    programs of the first ``max_candidates`` candidates, unperturbed and ``perturb_seeds``
    perturbed runs each) and ``result.json`` gets its row under ``"evaluation"``. The folder
    is complete or absent. Any exception becomes an ``error`` entry. ``settings`` are copied
    into ``result.json`` (how ``nrp batch`` recognises work done with other settings).
    Returns the ``result.json`` content.
    """
    from dataclasses import asdict

    from nrp.api.pipeline import make_program, write_outcome
    from nrp.synth.evaluate import evaluate_demo
    from nrp.synth.neem import read_demonstration

    src, out = Path(path), Path(out_dir)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"trace": src.name, "sha256": file_digest(src), "scene": scene, "status": "error",
                              "error": None, "trace_id": None, "program": None, "settings": settings}
    outcome = None
    try:
        kb = ctx.kb
        loaded = _scene(ctx, scene)
        trace = read_demonstration(kb, src)
        result["trace_id"] = trace.id
        outcome = make_program(kb, trace, loaded)
        report = outcome.report
        result.update(candidates=report.candidates, attempts=len(report.attempts),
                      synth_time=round(report.timings["total"], 3))
        if outcome.program is None:
            result["status"] = "no_program"
            result["error"] = outcome.reason
        else:
            program = outcome.program
            result["status"] = "ok"
            result["program"] = {"name": program.name, "subprograms": [sub.name for sub in program.subprograms]}
        if simulate:
            _forget_demonstrations(kb)
            row = evaluate_demo(kb, src, loaded, perturb_seeds=perturb_seeds, max_candidates=max_candidates)
            result["evaluation"] = asdict(row)
    except Exception as exc:  # every failure is an entry of the error report, never the end of the batch
        result["status"] = "error"
        result["error"] = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    finally:
        _forget_demonstrations(ctx.kb)
    result["time"] = round(time.perf_counter() - t0, 3)
    write_outcome(outcome, out, atomic=True, extra={RESULT_FILE: json.dumps(result, indent=2) + "\n"})
    return result
