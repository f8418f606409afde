"""The work that runs in worker processes (:mod:`nrp.api.workers`): synthesis, optimisation, the
abstraction of a trace and the execution of a program in its scene (for the workbench), and the
conversion of one trace file for ``nrp batch``.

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

__all__ = ["RUN_COLUMNS", "abstract_trace", "assist_answer", "assist_start", "close_loop_program", "convert_trace",
           "evaluate_trace", "execute_program", "optimize_program", "synthesize_trace", "train_shadow_skill", "warm_up"]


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


# ----------------------------------------------------------------- abstraction
def abstract_trace(ctx: TaskContext, *, trace: dict[str, Any], max_candidates: int = 20) -> dict[str, Any]:
    """The candidate task sequences of a trace document with their proofs
    (:func:`nrp.synth.abstraction.abstract`, as ``nrp abstract --json``), or its failure; plus
    ``descriptions``: each task type named (CURIE) -> its one-line ``nrp:taskDescription``."""
    from nrp.formats.namespaces import NRP, expand
    from nrp.formats.trace_reader import load_trace
    from nrp.synth import neem
    from nrp.synth.abstraction import abstract

    kb = ctx.kb
    ctx.progress(0, 2, "building the NEEM")
    parsed = load_trace(trace, source="trace", known_class=neem.known_class_checker(kb))
    try:
        neem.ingest(kb, parsed)
        ctx.progress(1, 2, "abstraction")
        result = abstract(kb, parsed.id, max_candidates=max_candidates)
        types = {t.type for c in result.candidates for t in c}
        if result.failure is not None:
            types |= {r.task_type for r in result.failure.reasons}
        descriptions = {t: queries.value(kb, expand(t), NRP + "taskDescription") for t in sorted(types)}
    finally:
        _forget_demonstrations(kb)
    ctx.progress(2, 2, f"{len(result.candidates)} candidate(s)")
    return {**result.to_json(), "descriptions": {t: d for t, d in descriptions.items() if d}}


# -------------------------------------------------------------------- execution
#: The columns of an execution's trace in :func:`execute_program`'s answer (``t`` in s from the
#: start, TCP position in m, gripper opening in m, tared wrench in N and N m).
RUN_COLUMNS = ("t", "x", "y", "z", "gripper", "fx", "fy", "fz", "tx", "ty", "tz")


def execute_program(ctx: TaskContext, *, program: dict[str, Any], scene: str, perturb_seed: int | None = None,
                    render: bool = True, fps: float = 2.0) -> dict[str, Any]:
    """Run an ``nrp-program/1`` document in ``scene``'s physics
    (:func:`nrp.sim.skills.execute.run_program`, the goal inferred as ``nrp run`` does) and, with
    ``render``, film it: ``fps`` pictures per simulated second (workcell | close-up on the product,
    :mod:`nrp.sim.render`), rendered after the run.

    Returns ``{"success", "task_success", "failed", "goal", "sim_time", "wall_time", "skills": [{"path",
    "skill", "success", "reason", "start", "duration", "params", "info"}], "trace": {column: [...]}`` (the
    :data:`RUN_COLUMNS` at the 50 Hz of the recording, and ``skill``: each row's skill index),
    ``"frames": [(time, jpeg bytes), ...]}`` (empty without ``render``). Progress: the skills, then
    the frames.
    """
    import numpy as np

    from nrp.formats.program import Program
    from nrp.formats.trajectories import COLUMNS
    from nrp.sim.control import Controller
    from nrp.sim.render import FilmedController, render_frames
    from nrp.sim.skills.execute import run_program
    from nrp.sim.skills.perturb import perturb, unperturb
    from nrp.synth.evaluate import goal_for

    source = Program.from_json(program, source="program")
    loaded = _scene(ctx, scene)
    if source.scene and source.scene != loaded.name:
        raise InputError("program.scene", f"the program is for scene {source.scene!r}, not {loaded.name!r}")
    planned = len(list(source.skills()))
    steps = planned * (2 if render else 1)          # the skills, then the rendering (about as long)
    unperturb(loaded)
    loaded.reset()
    applied = perturb(loaded, perturb_seed) if perturb_seed is not None else None
    ctl = FilmedController(loaded, interval=1.0 / fps) if render else Controller(loaded)
    goal = goal_for(source, loaded)
    t0 = ctl.time
    try:
        report = run_program(source, loaded, reset=False, controller=ctl, goal=goal,
                             progress=lambda i, n, path: ctx.progress(i, steps, f"skill {path}"))
        frames = []
        if render:
            frames = render_frames(loaded, ctl.finish(), goal["object"] if goal else None,
                                   progress=lambda k, n: ctx.progress(planned * (1 + k / n), steps,
                                                                      f"rendering frame {k}/{n}"))
    finally:
        unperturb(loaded)
        loaded.reset()
    results, paths = report.skill_results, report.paths
    keep = [COLUMNS.index(c) for c in RUN_COLUMNS[1:]]
    columns: dict[str, list] = {c: [] for c in (*RUN_COLUMNS, "skill")}
    for i, r in enumerate(results):
        traj = np.asarray(r.trajectory, float).reshape(-1, len(COLUMNS))
        if not len(traj):
            continue
        t = r.start_time - t0 + np.arange(len(traj)) / ctl.rate
        columns["t"] += np.round(t, 4).tolist()
        for name, k in zip(RUN_COLUMNS[1:], keep):
            columns[name] += np.round(traj[:, k], 6).tolist()
        columns["skill"] += [i] * len(traj)
    short = lambda iri: iri.rsplit("#", 1)[-1]  # noqa: E731
    return {
        "scene": loaded.name, "perturb_seed": perturb_seed,
        "perturbation": {k: np.round(v, 5).tolist() for k, v in applied.offsets.items()} if applied else None,
        "success": report.success, "task_success": report.task_success, "failed": report.failed,
        "goal": None if goal is None else {"relation": goal["relation"], "object": short(goal["object"]),
                                           "target": short(goal["target"]), "holds": bool(report.goal),
                                           "reason": report.goal.reason},
        "sim_time": round(report.sim_time, 4), "wall_time": round(report.wall_time, 3),
        "skills": [{"path": p, "skill": r.skill, "success": bool(r.success), "reason": r.reason,
                    "start": round(r.start_time - t0, 4), "duration": round(r.duration, 4),
                    "params": _plain(r.params), "info": _plain(r.info)} for p, r in zip(paths, results)],
        "planned": planned, "trace": columns, "rate": ctl.rate,
        "frames": frames, "views": ["workcell", f"close-up on {short(goal['object'])}" if goal else "close-up on the gripper"],
    }


def _plain(value: Any) -> Any:
    """JSON-able: numpy numbers and arrays as Python numbers and lists, NaN/inf as None."""
    import math

    import numpy as np

    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


# ------------------------------------------------------------- shadow training
def train_shadow_skill(ctx: TaskContext, *, program: dict[str, Any], scene: str, skill: str, models: str,
                       executions: int = 24, held_out: float = 0.25, seed: int = 0, hidden: int = 128,
                       layers: int = 4, epochs: int = 100, lr: float = 1e-3, stride: int = 10,
                       max_steps: int = 300, samples: int = 4) -> dict[str, Any]:
    """The SPI wizard's dataset, training and evaluation for one skill of a program in its scene
    (seed 5.1.2): execute ``program`` ``executions`` times in ``scene``'s physics, execution ``i``
    with the scene perturbed by seed ``seed + i`` (bars and products shifted up to 1 cm) and the
    numeric parameters of ``skill`` (``subprogram/skill``) drawn uniformly over their declared
    domains (:func:`nrp.shadow.collect.sample_values`); train its shadow skill
    (:func:`nrp.shadow.train.train_skill`, the adapter's ``hidden``/``layers``/``epochs``/``lr``/
    ``stride``) on all but the ``held_out`` share, evaluate it on those
    (:func:`nrp.shadow.train.evaluate`) and save it as ``<models>/<subprogram>.<skill>.pt`` with the
    executions beside it (``executions.npz``, ``nrp-trajectories/1``), where
    :func:`optimize_program` (``models=``) finds it.

    Returns ``{"skill", "skill_type", "executions": [{"index", "perturb_seed", "values", "success",
    "reached", "duration", "peak_force"}], "steps", "dt", "train": [indices], "held_out": [indices],
    "losses": [per epoch], "metrics": evaluate(...), "samples": [{"index", "success", "executed":
    {t, x, y, z, fx, fy, fz}, "predicted": {... and "success"}}]}``: ``samples`` held-out
    executions, the skill's recorded steps against its shadow's prediction (t in s from the
    skill's start, positions in m, forces in N). Progress: the executions, then the epochs.
    """
    import math
    import shutil

    import numpy as np
    import torch

    from nrp.formats.program import Program
    from nrp.formats.trajectories import load_trajectories
    from nrp.shadow.collect import Execution, sample_values, save_executions
    from nrp.shadow.datasets import SkillDataset, data_hash, split_indices
    from nrp.shadow.params import ParamLayout
    from nrp.shadow.train import TrainConfig, evaluate, train_skill
    from nrp.sim.control import Controller
    from nrp.sim.skills.execute import run_program
    from nrp.sim.skills.perturb import perturb, unperturb
    from nrp.synth.evaluate import goal_for

    source = Program.from_json(program, source="program")
    paths = {f"{sub.name}/{s.name}": s for sub, s in source.skills()}
    if skill not in paths:
        raise InputError("skill", f"no skill {skill!r} in program {source.name!r} (skills: {', '.join(paths)})")
    layout = ParamLayout.of(source)
    vary = [p for p in layout.paths if p.startswith(skill + ".")
            and np.all(np.isfinite(layout.lower[layout.slices[p]]) & np.isfinite(layout.upper[layout.slices[p]]))]
    if not vary:
        raise InputError("skill", f"{skill} has no numeric parameter with a declared domain to vary")
    if executions < 3:
        raise InputError("executions", f"need at least 3 executions (2 to train, 1 held out), got {executions}")
    loaded = _scene(ctx, scene)
    goal = goal_for(source, loaded)
    rng = np.random.default_rng(seed)
    total = executions + epochs
    runs, rows = [], []
    for i in range(executions):
        values = sample_values(source, vary, rng)
        ctx.progress(i, total, f"execution {i + 1}/{executions}")
        unperturb(loaded)
        loaded.reset()
        perturb(loaded, seed + i)
        try:
            report = run_program(source.with_values(values), loaded, reset=False, controller=Controller(loaded),
                                 goal=goal)
        finally:
            unperturb(loaded)
            loaded.reset()
        results = report.skill_results
        runs.append(Execution(values, np.zeros(2), results, complete=len(results) == len(paths)))
        mine = [r for p, r in zip(report.paths, results) if p == skill]
        wrench = [np.abs(np.asarray(r.trajectory, float)[:, 16:19]).max() for r in results if len(r.trajectory)]
        rows.append({"index": i, "perturb_seed": seed + i, "values": _plain(values),
                     "success": bool(report.success and report.task_success is not False),
                     "reached": bool(mine), "skill_success": bool(mine and mine[0].success),
                     "failed": report.failed, "duration": round(report.sim_time, 4),
                     "peak_force": round(float(max(wrench, default=0.0)), 3)})
    name = paths[skill].name
    reached = [r["index"] for r in rows if r["reached"]]
    if len(reached) < 3:
        raise InputError("executions", f"only {len(reached)} of {executions} executions reached {skill}: "
                         "too few to train and hold out (more executions, or a program that gets there)")
    folder = Path(models)
    folder.mkdir(parents=True, exist_ok=True)
    try:                           # a failed training leaves no folder behind
        data_file = save_executions(folder / "executions.npz", [runs[i] for i in reached],
                                    program=source.to_json(), scene=loaded.name, vary=vary,
                                    perturb_seeds=[seed + i for i in reached])
        batch = load_trajectories(data_file)
        picked = [k for k in range(len(batch)) if batch.skill_names[k] == name]
        data_stride = 5                                         # 50 Hz rows per step: 10 Hz
        longest = max(len(batch.trajectory(k)) for k in picked)
        steps = min(max_steps, math.ceil(longest / data_stride) + 1)
        data = SkillDataset.from_batch(batch, name, steps, data_stride, data_hash(batch))
        train, test = data.split(held_out, seed)
        if len(train) < 2 or not len(test):
            raise InputError("held_out", f"a held-out share of {held_out} of {len(data)} executions leaves "
                             f"{len(train)} to train and {len(test)} to evaluate")
        config = TrainConfig(hidden=hidden, layers=layers, epochs=epochs, lr=lr, stride=stride, seed=seed)
        shadow, losses = train_skill(train, config, progress=lambda e, n, loss: ctx.progress(
            executions + e, total, f"epoch {e}/{n}, loss {loss:.4g}"))
        metrics = evaluate(shadow, test)
        sub = skill.split("/", 1)[0]
        shadow.save(folder / f"{sub}.{name}.pt", evaluation=metrics, scene=loaded.name, program=source.name)
        train_ids, test_ids = split_indices(len(data), held_out, seed)
        with torch.no_grad():
            predicted = shadow(test.x[:samples], test.start[:samples]).numpy()
        t = np.arange(steps) * data.dt
        shown = []
        for k in range(min(samples, len(test))):
            executed = test.trajectories[k].numpy()
            ended = np.flatnonzero(executed[:, 0] > 0.5)
            stop = int(ended[0]) + 1 if len(ended) else steps
            cut = lambda a, c: np.round(a[:stop, c], 6).tolist()  # noqa: E731
            shown.append({"index": reached[int(test_ids[k])], "success": bool(test.success[k]),
                          "executed": {"t": np.round(t[:stop], 4).tolist(), **{c: cut(executed, j) for c, j in _XYZF}},
                          "predicted": {"t": np.round(t[:stop], 4).tolist(),
                                        **{c: cut(predicted[k], j) for c, j in _XYZF},
                                        "success": cut(predicted[k], 1)}})
        ctx.progress(total, total, f"trained {skill}: held-out position RMSE {metrics['position_rmse_mm']:.1f} mm")
        return {"skill": skill, "skill_type": data.skill_type, "vary": vary, "executions": rows,
                "steps": steps, "dt": data.dt, "train": [reached[int(i)] for i in train_ids],
                "held_out": [reached[int(i)] for i in test_ids], "losses": [round(v, 6) for v in losses],
                "metrics": _plain(metrics), "samples": shown, "config": _plain(config.__dict__)}
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


#: Trajectory columns shown of a shadow skill's prediction (:data:`nrp.formats.trajectories.COLUMNS`).
_XYZF = (("x", 2), ("y", 3), ("z", 4), ("fx", 16), ("fy", 17), ("fz", 18))


# ---------------------------------------------------------------- optimisation
def optimize_program(ctx: TaskContext, *, program: dict[str, Any], objective: str = "fail+cycle",
                     iterations: int = 200, starts: int = 16, freeze: list[str] | None = None,
                     lr: float = 0.01, seed: int = 0, scene: str | None = None, models: str | None = None,
                     verify: int = 10) -> dict[str, Any]:
    """Shadow Program Inversion of an ``nrp-program/1`` document (``shadow.spi.optimize``).

    The shadow skills are those in the folder ``models`` (:func:`train_shadow_skill` writes one),
    else the default models (``$NRP_SHADOW_MODELS`` or ``~/.cache/nrp/shadow``; priors only without
    them). With ``scene`` (the program's scene), the shadow program starts
    where the program does: the robot's state in the scene's initial state (home keyframe), so
    a program whose skills have no trained model can be optimised too; without it, the start
    is the first trained skill's. Progress is the iteration count; ``ctx.should_stop()`` ends
    the optimisation early with what it has. A program of a scene is then executed there next to
    its input on ``verify`` seeded worlds (``shadow.close_loop.verify``; 0: not verified).
    Returns ``{"program": doc, "text": str, "spi": SPIResult.to_json() without the program, plus
    "predicted": the shadow's trajectories (:func:`_predicted`), "accepted", "reason",
    "verification"}``.
    """
    from nrp.formats.program import Program
    from nrp.formats.program_text import to_text
    from nrp.shadow.spi import optimize

    source = Program.from_json(program, source="program")
    start = _start_row(_scene(ctx, scene)) if scene else None

    def progress(i: int, n: int, loss: float) -> None:
        ctx.progress(i, n, f"iteration {i}/{n}, loss {loss:.4g}")

    result = optimize(source, objective, iterations=iterations, starts=starts, freeze=tuple(freeze or ()),
                      lr=lr, seed=seed, progress=progress, should_stop=ctx.should_stop, start_state=start,
                      models=models)
    spi = {k: v for k, v in result.to_json().items() if k != "program"}
    spi["predicted"] = _predicted(result, models)
    spi["start"] = "scene" if start is not None else "models"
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


def _start_row(scene) -> Any:
    """(22,) the robot's state in ``scene``'s initial state, as a trajectory row
    (:data:`nrp.formats.trajectories.COLUMNS`: no tokens, no wrench)."""
    import numpy as np

    from nrp.formats.trajectories import COLUMNS
    from nrp.sim.control import Controller

    ctl = Controller(scene, record=False)
    row = np.zeros(len(COLUMNS))
    row[2:9] = ctl.tcp_pose()
    row[9:15] = scene.data.qpos[ctl.arm_qpos]
    row[15] = ctl.gripper_opening()
    return row


def _predicted(result, models: str | None = None, max_rows: int = 400) -> dict[str, Any]:
    """The shadow program's trajectories of an SPI result (``prior``, ``initial``, ``optimised``)
    for plotting: per trajectory ``t`` (s, the predicted time: the steps' durations summed while
    the skill runs, EOS padding dropped), TCP ``x y z`` (m), ``fx fy fz`` (N), ``success``
    (the token), thinned to ``max_rows``."""
    import numpy as np

    from nrp.shadow.program import ShadowProgram

    try:
        dt = ShadowProgram.build(result.program, models).step_dt.numpy()
    except Exception:            # no models folder that fits: a uniform step is still a picture
        dt = None
    out = {}
    for key, trajectory in result.trajectories.items():
        traj = np.asarray(trajectory, float)
        steps = dt if dt is not None and len(dt) == len(traj) else np.full(len(traj), 0.1)
        eos = traj[:, 0] > 0.5
        first_eos = eos & ~np.concatenate([[False], eos[:-1]])
        keep = ~eos | first_eos                      # a skill's last state, not its padding
        t = np.concatenate([[0.0], np.cumsum(np.where(eos, 0.0, steps))[:-1]])
        index = np.flatnonzero(keep)
        if len(index) > max_rows:
            index = index[np.unique(np.linspace(0, len(index) - 1, max_rows).round().astype(int))]
        out[key] = {"t": np.round(t[index], 4).tolist(),
                    **{c: np.round(traj[index, k], 6).tolist()
                       for c, k in (("x", 2), ("y", 3), ("z", 4), ("fx", 16), ("fy", 17), ("fz", 18), ("success", 1))}}
    return out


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


# ------------------------------------------------------------------- the assistant
def assist_start(ctx: TaskContext, *, session_id: str, seed: int = 0, defects: int = 6) -> dict[str, Any]:
    """A new assistant session ``session_id``: ``{"session": state, "reply": first reply}``."""
    from nrp.synth.assist import Assistant

    assistant = Assistant(ctx.kb, seed=seed, defects=defects)
    session, reply = assistant.start(session_id)
    state = session.to_json()
    assistant.close(session)
    return {"session": state, "reply": reply.to_json()}


def assist_answer(ctx: TaskContext, *, session: dict[str, Any], text: str) -> dict[str, Any]:
    """Restore the session, take the answer (perception, planning, simulation and execution run
    here when the workflow reaches them), and return ``{"session": new state, "reply": ...}``, or
    ``{"error": {...}}`` with the state unchanged if nrp could not go on."""
    from nrp.synth.assist import Assistant

    assistant = Assistant(ctx.kb, seed=session.get("seed", 0), defects=session.get("defects", 6))
    ctx.progress(0, 1, "working on the answer")
    restored = assistant.restore(session)
    try:
        reply = assistant.answer(restored, text)
        return {"session": restored.to_json(), "reply": reply.to_json()}
    except Exception as exc:  # any failure: report it, keep the session as it was
        return {"session": session, "error": {"type": type(exc).__name__, "message": str(exc)}}
    finally:
        assistant.close(restored)
