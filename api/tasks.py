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

import gzip
import hashlib
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from nrp.api.workers import TaskContext
from nrp.formats.errors import InputError
from nrp.kb import queries

__all__ = ["close_loop_program", "convert_trace", "optimize_program", "synthesize_trace", "warm_up"]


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
    from nrp.api.pipeline import make_program
    from nrp.formats.trace_reader import load_trace
    from nrp.sim.demo.record import record
    from nrp.sim.scene import list_scenes
    from nrp.synth import neem

    trace = load_trace(record("hang", 0, variant="healingsalve"), "warm-up",
                       known_class=neem.known_class_checker(ctx.kb))
    try:
        for name in list_scenes():
            make_program(ctx.kb, trace, _scene(ctx, name))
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
                     lr: float = 0.01, seed: int = 0, verify: int = 10) -> dict[str, Any]:
    """Shadow Program Inversion of an ``nrp-program/1`` document (``shadow.spi.optimize``).

    The shadow skills are the default models (``$NRP_SHADOW_MODELS`` or ``~/.cache/nrp/shadow``;
    priors only without them). Progress is the iteration count; ``ctx.should_stop()`` ends the
    optimisation early with what it has. A program of a scene is then executed there next to
    its input on ``verify`` seeded worlds (``shadow.close_loop.verify``; 0: not verified).
    Returns ``{"program": doc, "text": str, "spi": SPIResult.to_json() without the program,
    "accepted", "reason", "verification"}``.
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
    checked = None
    if source.scene and verify and not ctx.should_stop():
        from nrp.shadow.close_loop import verify as verify_in_scene
        from nrp.shadow.scene_runs import SceneRunner

        ctx.progress(iterations, iterations, f"executing input and result on {verify} seeded worlds in {source.scene}")
        with SceneRunner(source.scene, loaded=_scene(ctx, source.scene)) as runner:
            checked = verify_in_scene(runner, source, result.program, runs=verify, seed=seed, objective=objective)
    return {"program": result.program.to_json(), "text": to_text(result.program), "spi": spi,
            "accepted": checked is None or checked.accepted, "reason": "not verified" if checked is None else
            checked.reason, "verification": None if checked is None else checked.to_json()}


def close_loop_program(ctx: TaskContext, *, program: dict[str, Any], scene: str, executions: int = 60,
                       vary: list[str] | None = None, freeze: list[str] | None = None,
                       perturb: dict[str, Any] | None = None, objective: str = "fail+0.02*cycle",
                       rounds: int = 1, per_round: int = 20, verify: int = 10, iterations: int = 200,
                       starts: int = 16, lr: float = 0.01, seed: int = 0, epochs: int = 60) -> dict[str, Any]:
    """The closed loop for a synthesized program in its scene, in this worker: ``executions``
    executions under the variation ``perturb`` (:class:`nrp.sim.skills.perturb.Variation` fields)
    with ``vary`` sampled (default: every numeric parameter not in ``freeze``), the shadow trained
    on them, SPI refined in ``rounds`` of ``per_round`` executions, then verified on ``verify``
    seeded worlds (``shadow.close_loop``). Progress names the stage; ``ctx.should_stop()`` ends
    it between executions and SPI iterations. Returns ``{"program", "text", "accepted", "reason",
    "verification", "spi", "rounds", "executions"}`` (``program`` is ``None`` when refused)."""
    import tempfile

    from nrp.formats.program import Program
    from nrp.formats.program_text import to_text
    from nrp.shadow.close_loop import optimize_in_scene, train_models
    from nrp.shadow.scene_runs import SceneRunner, collect_in_scene, default_vary, save_scene_executions, vary_paths
    from nrp.shadow.train import TrainConfig
    from nrp.sim.skills.perturb import Variation

    source = Program.from_json(program, source="program")
    if source.scene and source.scene != scene:
        raise InputError("scene", f"{scene!r}: the program is for scene {source.scene!r}")
    variation = Variation.from_json(perturb or {}, "perturb")
    paths = vary_paths(source, vary) if vary else default_vary(source, freeze or ())
    if not paths:
        raise InputError("vary", "no numeric parameter to vary")
    loaded = _scene(ctx, scene)
    total = executions + rounds * per_round + 2 * verify
    done = [0]

    def stage(message: str) -> None:
        ctx.progress(min(done[0], total), total, message)

    with tempfile.TemporaryDirectory(prefix="nrp-close-loop-") as tmp, \
            SceneRunner(scene, loaded=loaded) as runner:
        def collected(d: int, n: int) -> None:
            done[0] = d
            stage(f"collecting executions in {scene}: {d}/{n}")
            if ctx.should_stop():
                raise InterruptedError("stopped")

        try:
            runs = collect_in_scene(runner, source, executions, vary=paths, variation=variation, seed=seed,
                                    progress=collected)
        except InterruptedError:
            return {"program": None, "text": "", "accepted": False, "reason": "stopped while collecting",
                    "verification": None, "spi": None, "rounds": [], "executions": runner.executions}
        data = save_scene_executions(Path(tmp) / "runs.npz", runs, source, scene, variation, vary=paths, seed=seed)
        stage("training the shadow program")
        train_models(data, source, Path(tmp) / "models", config=TrainConfig(hidden=32, layers=2, stride=5,
                                                                              epochs=epochs, seed=seed))

        def log(message: str) -> None:
            done[0] = runner.executions
            stage(message)

        stage("SPI" + (f", refined in {rounds} rounds" if rounds else ""))
        outcome = optimize_in_scene(source, runner, Path(tmp) / "models", objective=objective, data=data, rounds=rounds,
                                    per_round=per_round, verify_runs=verify, seed=seed, variation=variation,
                                    freeze=tuple(freeze or ()), spi=dict(iterations=iterations, starts=starts, lr=lr),
                                    log=log, should_stop=ctx.should_stop)
        done[0] = total
        stage(outcome.reason)
    summary = outcome.to_json()
    accepted = outcome.accepted and outcome.verification is not None
    return {"program": outcome.program.to_json() if accepted else None,
            "text": to_text(outcome.program) if accepted else "", "accepted": accepted, "reason": outcome.reason,
            "verification": summary["verification"], "spi": summary["spi"], "rounds": summary["rounds"],
            "executions": summary["executions"]}


# ------------------------------------------------------------------ evaluation
def evaluate_trace(ctx: TaskContext, *, name: str, data: bytes, scene: str, perturb_seeds: int = 0,
                   max_candidates: int = 4) -> dict[str, Any]:
    """One demonstration's row of ``nrp eval`` (:func:`nrp.synth.evaluate.evaluate_demo`) from
    its file's bytes (``data``, the file ``name``), as a dict of
    :class:`~nrp.synth.evaluate.DemoResult`'s fields: a worker needs no shared disk."""
    from dataclasses import asdict

    from nrp.synth.evaluate import evaluate_demo

    loaded = _scene(ctx, scene)
    try:
        with tempfile.TemporaryDirectory(prefix="nrp-eval-") as tmp:     # evaluate_demo reads a file
            path = Path(tmp) / name
            path.write_bytes(data)
            return asdict(evaluate_demo(ctx.kb, path, loaded, perturb_seeds=perturb_seeds,
                                        max_candidates=max_candidates))
    finally:
        _forget_demonstrations(ctx.kb)


# ---------------------------------------------------------------------- batch
RESULT_FILE = "result.json"


def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes: how ``nrp batch`` knows a finished trace is unchanged."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def convert_trace(ctx: TaskContext, *, name: str, data: bytes, scene: str, simulate: bool = False,
                  perturb_seeds: int = 0, max_candidates: int = 4, settings: dict[str, Any] | None = None,
                  source: str | None = None) -> dict[str, Any]:
    """Convert one trace file's bytes (``data``, the file ``name``; errors name it ``source``,
    e.g. its path), for ``nrp batch``.

    Returns ``{"result": ..., "files": {file name: text}}``: the folder's content, which the
    caller writes (so a worker on another machine needs no shared disk). ``result`` (also the
    folder's ``result.json``) has ``status`` ``ok``, ``no_program`` or ``error``, the input's
    ``sha256``, the ``error`` message and timings; the other files are what ``nrp synth``
    writes (:func:`nrp.api.pipeline.outcome_files`), once the trace was read. With
    ``simulate`` the demonstration is also evaluated in MuJoCo
    (:func:`nrp.synth.evaluate.evaluate_demo`: all programs of the first ``max_candidates``
    candidates, unperturbed and ``perturb_seeds`` perturbed runs each) and ``result`` gets its
    row under ``"evaluation"``. Any exception becomes an ``error`` result. ``settings`` are
    copied into ``result`` (how ``nrp batch`` recognises work done with other settings).
    """
    from nrp.api.pipeline import make_program, outcome_files
    from nrp.formats.trace_reader import load_trace, parse_trace_json
    from nrp.synth import neem

    t0 = time.perf_counter()
    result: dict[str, Any] = {"trace": name, "sha256": hashlib.sha256(data).hexdigest(), "scene": scene,
                              "status": "error", "error": None, "trace_id": None, "program": None,
                              "settings": settings}
    outcome = None
    try:
        kb = ctx.kb
        loaded = _scene(ctx, scene)
        text = (gzip.decompress(data) if name.endswith(".gz") else data).decode("utf-8")
        where = source or name
        trace = load_trace(parse_trace_json(text, where), where, known_class=neem.known_class_checker(kb))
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
            result["evaluation"] = evaluate_trace(ctx, name=name, data=data, scene=scene, perturb_seeds=perturb_seeds,
                                                  max_candidates=max_candidates)
    except Exception as exc:  # every failure is an entry of the error report, never the end of the batch
        result["status"] = "error"
        result["error"] = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    finally:
        _forget_demonstrations(ctx.kb)
    result["time"] = round(time.perf_counter() - t0, 3)
    files = {**outcome_files(outcome), RESULT_FILE: json.dumps(result, indent=2) + "\n"}
    return {"result": result, "files": files}
