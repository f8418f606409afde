"""Executions of a synthesized program in its own scene: under a seeded scene variation, with
sampled parameters, in worker processes, saved as they finish.

A program that ``nrp synth`` wrote runs in its scene's physics (:func:`nrp.sim.skills.execute.run_program`)
with the goal :func:`nrp.synth.evaluate.goal_for` infers, in a world perturbed by a declared
distribution (:class:`nrp.sim.skills.perturb.Variation`: bar offsets, a common bar shift, product
offsets). Execution ``i`` of a collection gets its own perturbation seed and, for the parameters
``vary``, values drawn uniformly over their declared domains (:func:`nrp.shadow.collect.sample_values`);
both follow from ``seed`` alone, so an interrupted collection resumes with the same executions::

    from nrp.shadow.scene_runs import SceneRunner, collect_in_scene, default_vary, save_scene_executions
    from nrp.sim.skills.perturb import Variation
    with SceneRunner("lab", workers=2) as runner:
        runs = collect_in_scene(runner, program, 200, vary=["insert_hole_onto_peg/search"],
                                variation=Variation(bar_tip=0.01), seed=0)
        save_scene_executions("out/runs.npz", runs, program, "lab", Variation(bar_tip=0.01), seed=0)
        outcomes = runner.evaluate(program, [{}, better_values], seeds=range(1000, 1200))   # (2, 200)

:meth:`SceneRunner.evaluate` runs several parameter sets of one program on the same seeded
worlds; parameter sets that differ only in later skills share the identical beginning of the run
(:func:`nrp.sim.skills.execute.run_prefix`), which is executed once per world.

The saved file is an ``nrp-trajectories/1`` file as :func:`nrp.shadow.collect.save_executions`
writes it, with per row its ``execution`` and skill ``path`` (``subprogram/skill``), per execution
its ``perturb_seed``, ``values`` and ``task_success``, and the ``program``, ``scene``,
``variation``, ``vary`` and ``seed`` of the collection.
"""
from __future__ import annotations

import math
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from nrp.formats.errors import InputError
from nrp.formats.program import Program
from nrp.formats.trajectories import load_trajectories, save_trajectories
from nrp.kb.bridge import KnowledgeBase
from nrp.shadow.collect import sample_values
from nrp.shadow.params import ParamLayout
from nrp.sim.scene import load_scene
from nrp.sim.skills.execute import run_prefix, run_program
from nrp.sim.skills.outcome import SkillResult
from nrp.sim.skills.perturb import Variation
from nrp.synth.evaluate import goal_for

__all__ = ["SceneExecution", "SceneRunner", "collect_in_scene", "default_vary", "load_scene_executions",
           "measure", "save_scene_executions", "scene_task", "seeds_of", "vary_paths"]


@dataclass
class SceneExecution:
    """One execution in a scene: the values it varied, its perturbation seed, the skills'
    results, whether the goal held afterwards (``task_success``) and the offset of the goal's
    bar (3,) (m, world; zeros without one)."""

    values: dict[str, Any]
    seed: int
    results: list[SkillResult]
    task_success: bool
    complete: bool = True
    bar_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def success(self) -> bool:
        """Every skill ran and succeeded, and the goal holds."""
        return bool(self.task_success) and self.complete and all(r.success for r in self.results)

    @property
    def duration(self) -> float:
        """Simulated seconds of the executed skills (the cycle time)."""
        return float(sum(r.duration for r in self.results))

    @property
    def path_length(self) -> float:
        """TCP path length (m) of the executed skills (NaN for an unrecorded execution)."""
        if self.results and not any(len(r.trajectory) for r in self.results):
            return math.nan
        return float(sum(np.linalg.norm(np.diff(r.trajectory[:, 2:5], axis=0), axis=1).sum()
                         for r in self.results if len(r.trajectory) > 1))


def vary_paths(program: Program, vary: Sequence[str]) -> list[str]:
    """The numeric parameter paths named by ``vary`` (paths, skills ``sub/skill`` or subprograms)
    that have a domain to sample from; an :class:`InputError` for a name that is none of them."""
    layout = ParamLayout.of(program)
    out: list[str] = []
    for given in vary:
        hits = [p for p in layout.paths if p == given or layout.skill_of[p] == given
                or layout.skill_of[p].split("/")[0] == given]
        if not hits:
            raise InputError(f"vary {given}", f"no such parameter, skill or subprogram of {program.name!r} "
                             f"(skills: {', '.join(dict.fromkeys(layout.skill_of.values()))})")
        hits = [p for p in hits if layout.optimisable[layout.slices[p]].all()]
        if not hits:
            raise InputError(f"vary {given}", "has no numeric parameter with a domain (poses and flags are never varied)")
        out += [p for p in hits if p not in out]
    return out


def default_vary(program: Program, freeze: Sequence[str] = ()) -> list[str]:
    """Every numeric input with a domain that ``freeze`` (paths, skills, subprograms) does not name."""
    layout = ParamLayout.of(program)
    frozen = layout.mask(list(freeze)) if freeze else np.zeros(layout.size, bool)
    return [p for p in layout.paths if layout.optimisable[layout.slices[p]].all() and not frozen[layout.slices[p]].any()]


def seeds_of(seed: int, n: int, stream: int = 0) -> list[int]:
    """``n`` perturbation seeds drawn from ``seed`` (stream 0: training, 1: held out, 2: verification)."""
    return [int(s) for s in np.random.default_rng([int(seed), int(stream)]).integers(0, 2**31 - 1, n)]


# --------------------------------------------------------------------------- execution in a worker

_WORKER: dict[str, Any] = {}       # a process's knowledge base and scenes, built by its first job


def _scene(name: str, kb=None):
    """Scene ``name`` of this process (loaded once, with a knowledge base of its own unless ``kb``)."""
    scenes = _WORKER.setdefault("scenes", {})
    if name not in scenes:
        if kb is None:
            if "kb" not in _WORKER:
                _WORKER["kb"] = KnowledgeBase()
            kb = _WORKER["kb"]
        scenes[name] = load_scene(kb, name)
    return scenes[name]


def _first_varied(program: Program, value_sets: Sequence[Mapping[str, Any]]) -> int:
    """Index of the first skill whose parameters any of ``value_sets`` changes (the skills before
    it are the same in every set)."""
    keys = [f"{sub.name}/{skill.name}" for sub, skill in program.skills()]
    touched = {path.split(".", 1)[0] for values in value_sets for path in values}
    for i, key in enumerate(keys):
        if key in touched:
            return i
    return len(keys)


def _bar_offset(report, goal) -> list[float]:
    if report.perturbation is None or goal is None:
        return [0.0, 0.0, 0.0]
    frame = goal["target"].rsplit("#", 1)[-1]
    return [float(v) for v in report.perturbation.offsets.get(frame, np.zeros(3))]


def run_job(job: Mapping[str, Any], scene=None) -> tuple[int, list[dict]]:
    """Execute one world of a job: ``{"index", "scene", "program", "seed", "values": [..],
    "variation", "record"}``; every value set runs on the world of ``seed``, those beyond the
    first sharing the run's beginning. Returns ``(index, one plain dict per value set)``."""
    scene = scene if scene is not None else _scene(job["scene"])
    program = Program.from_json(job["program"])
    value_sets = [dict(v) for v in job["values"]]
    variation = Variation.from_json(job["variation"]).kwargs()
    goal = goal_for(program, scene)
    record = bool(job.get("record", True))
    prefix = None
    if len(value_sets) > 1:
        count = _first_varied(program, value_sets)
        prefix = run_prefix(program, scene, count, perturb_seed=job["seed"], record=record, perturbation=variation)
    out = []
    for values in value_sets:
        variant = program.with_values(values) if values else program
        if prefix is not None:
            report = run_program(variant, scene, goal=goal, record=record, resume=prefix)
        else:
            report = run_program(variant, scene, perturb_seed=job["seed"], goal=goal, record=record,
                                 perturbation=variation)
        out.append({"results": [r.__dict__ for r in report.skill_results], "task_success": bool(report.task_success),
                    "complete": len(report.skill_results) == len(list(program.skills())),
                    "bar_offset": _bar_offset(report, goal)})
    return int(job["index"]), out


def scene_task(ctx: Any, *, job: Mapping[str, Any]) -> tuple[int, list[dict]]:
    """:func:`run_job` as a task of a worker pool (:class:`nrp.api.workers.WorkerPool`, or
    :class:`nrp.api.cluster.RayPool` on a cluster): the job's scene is loaded once per worker,
    with the worker's knowledge base (``ctx.kb``), and kept in its cache (``ctx.cache``, the
    same place :mod:`nrp.api.tasks` keeps its scenes)."""
    scenes = ctx.cache.setdefault("scenes", {})
    if job["scene"] not in scenes:
        scenes[job["scene"]] = load_scene(ctx.kb, job["scene"])
    return run_job(job, scenes[job["scene"]])


def _ignore_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


class SceneRunner:
    """Runs jobs of one scene in this process (``workers=1``; with ``kb``, that knowledge base;
    with ``loaded``, that already loaded :class:`nrp.sim.scene.Scene`) or in ``workers`` spawned
    processes, each with its own knowledge base and scene, or as tasks (:func:`scene_task`) of
    ``pool``: anything with ``submit(func, **kwargs).future``, e.g. a
    :class:`nrp.api.cluster.RayPool` of warm workers on a cluster (the caller owns and closes it).
    A context manager (it closes its own process pool)."""

    def __init__(self, scene: str, workers: int = 1, kb=None, loaded=None, pool: Any = None) -> None:
        if workers < 1:
            raise InputError("workers", f"{workers}: at least 1")
        self.scene_name, self.workers, self._kb, self._loaded = str(scene), int(workers), kb, loaded
        self._pool = None
        self._tasks = pool
        self.executions = 0          # value sets executed so far (the budget spent)

    def __enter__(self) -> SceneRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def scene(self):
        """The scene in this process (loaded on first use)."""
        return self._loaded if self._loaded is not None else _scene(self.scene_name, self._kb)

    def run(self, jobs: Sequence[Mapping[str, Any]], done: Callable[[int, list[dict]], None]) -> None:
        """Execute ``jobs`` (:func:`run_job`), calling ``done(index, outcomes)`` as each finishes."""
        jobs = [dict(job, scene=self.scene_name) for job in jobs]
        if self._tasks is not None:                 # tasks of a worker pool (a Ray cluster): as they finish
            futures = [self._tasks.submit(scene_task, job=job).future for job in jobs]
            for future in as_completed(futures):
                index, out = future.result()
                self.executions += len(out)
                done(index, out)
            return
        if self.workers <= 1 or len(jobs) <= 1:
            scene = self.scene()
            for job in jobs:
                index, out = run_job(job, scene)
                self.executions += len(out)
                done(index, out)
            return
        if self._pool is None:
            import multiprocessing as mp

            self._pool = mp.get_context("spawn").Pool(self.workers, initializer=_ignore_sigint)
        for index, out in self._pool.imap_unordered(run_job, jobs):
            self.executions += len(out)
            done(index, out)

    def evaluate(self, program: Program, value_sets: Sequence[Mapping[str, Any]], seeds: Iterable[int],
                 variation: Variation = Variation(), progress: Callable[[int, int], None] | None = None,
                 record: bool = False) -> list[list[SceneExecution]]:
        """Each of ``value_sets`` (changes of ``program``'s parameters; ``{}`` the program itself)
        executed once on each world of ``seeds`` (``None``: the scene as it is, unperturbed; its
        executions have seed -1): ``[set][seed]`` executions, unrecorded unless
        ``record`` (then with trajectories, and path lengths)."""
        seeds = list(seeds)
        doc = program.to_json()
        out: list[list[SceneExecution | None]] = [[None] * len(seeds) for _ in value_sets]
        jobs = [{"index": k, "program": doc, "seed": s, "values": [dict(v) for v in value_sets],
                 "variation": variation.to_json(), "record": bool(record)} for k, s in enumerate(seeds)]
        finished = [0]

        def done(k: int, outcomes: list[dict]) -> None:
            for j, o in enumerate(outcomes):
                out[j][k] = _execution(dict(value_sets[j]), seeds[k], o)
            finished[0] += 1
            if progress is not None:
                progress(finished[0], len(seeds))

        self.run(jobs, done)
        return out      # type: ignore[return-value]


def _execution(values: dict, seed: int, o: Mapping[str, Any]) -> SceneExecution:
    return SceneExecution(values, -1 if seed is None else int(seed), [SkillResult(**r) for r in o["results"]],
                          bool(o["task_success"]),
                          bool(o["complete"]), np.asarray(o["bar_offset"], float))


def collect_in_scene(runner: SceneRunner, program: Program, n: int, *, vary: Sequence[str],
                     variation: Variation = Variation(), seed: int = 0,
                     box: Mapping[str, tuple[float, float]] | None = None, stream: int = 0,
                     values: Sequence[Mapping[str, Any]] | None = None,
                     done: Mapping[int, SceneExecution] | None = None,
                     finished: Callable[[int, SceneExecution], None] | None = None,
                     progress: Callable[[int, int], None] | None = None) -> list[SceneExecution]:
    """``n`` recorded executions of ``program`` in the runner's scene (module docs), in order:
    execution ``i`` in the world of ``seeds_of(seed, n, stream)[i]`` with ``vary`` drawn over
    the declared domains (or ``box``), or with ``values[i]``. ``done`` maps indices finished
    before (not run again, as :class:`nrp.shadow.collect.Checkpoint` keeps them); ``finished(i,
    execution)`` is called for each new one."""
    if n < 1:
        raise InputError("n", f"{n}: at least 1 execution")
    worlds = seeds_of(seed, n, stream)
    if values is None:
        paths = vary_paths(program, vary)
        rng = np.random.default_rng([int(seed), int(stream), 7])
        values = [sample_values(program, paths, rng, box) for _ in range(n)]
    elif len(values) != n:
        raise ValueError(f"collect: {len(values)} value sets for {n} executions")
    runs: dict[int, SceneExecution] = dict(done or {})
    doc = program.to_json()
    jobs = [{"index": i, "program": doc, "seed": worlds[i], "values": [dict(values[i])],
             "variation": variation.to_json(), "record": True} for i in range(n) if i not in runs]

    def take(i: int, outcomes: list[dict]) -> None:
        runs[i] = _execution(dict(values[i]), worlds[i], outcomes[0])
        if finished is not None:
            finished(i, runs[i])
        if progress is not None:
            progress(len(runs), n)

    runner.run(jobs, take)
    return [runs[i] for i in range(n)]


def save_scene_executions(path: str | Path, runs: Sequence[SceneExecution], program: Program | None = None,
                          scene: str | None = None, variation: Variation | None = None, **meta: Any) -> Path:
    """Write executions as an ``nrp-trajectories/1`` file (module docs for the metadata)."""
    results, execution, paths = [], [], []
    keys = [f"{sub.name}/{skill.name}" for sub, skill in program.skills()] if program is not None else []
    for i, run in enumerate(runs):
        for k, r in enumerate(run.results):
            results.append(r)
            execution.append(i)
            paths.append(keys[k] if k < len(keys) else r.name)
    values = [{k: list(v) if isinstance(v, tuple) else v for k, v in run.values.items()} for run in runs]
    doc = {"execution": execution, "paths": paths, "values": values,
           "perturb_seed": [run.seed for run in runs], "task_success": [bool(run.task_success) for run in runs],
           "bar_offset": [[float(v) for v in run.bar_offset] for run in runs], **meta}
    if program is not None:
        doc["program"] = program.to_json()
    if scene is not None:
        doc["scene"] = scene
    if variation is not None:
        doc["variation"] = variation.to_json()
    return save_trajectories(path, results, meta=doc)


def load_scene_executions(path: str | Path) -> list[SceneExecution]:
    """The executions of a :func:`save_scene_executions` file, in order."""
    batch = load_trajectories(path)
    meta = batch.meta
    if "perturb_seed" not in meta:
        raise InputError(str(path), "not a file of executions in a scene (nrp shadow collect PROGRAM --scene)")
    rows: dict[int, list[int]] = {}
    for row, e in enumerate(meta["execution"]):
        rows.setdefault(int(e), []).append(row)
    skills = len(list(Program.from_json(meta["program"]).skills())) if "program" in meta else None
    runs = []
    for e in range(len(meta["perturb_seed"])):
        picked = rows.get(e, [])
        results = [SkillResult(bool(batch.success[i]), batch.reasons[i], float(batch.durations[i]),
                               batch.trajectory(i), batch.skill_types[i], batch.skill_names[i], batch.params[i])
                   for i in picked]
        runs.append(SceneExecution(dict(meta["values"][e]), int(meta["perturb_seed"][e]), results,
                                   bool(meta["task_success"][e]), skills is None or len(picked) == skills,
                                   np.asarray(meta["bar_offset"][e], float)))
    return runs


def measure(runs: Sequence[SceneExecution]) -> dict[str, float]:
    """Measured task success rate (with its standard error), mean cycle time (s), mean number of
    skills that succeeded, and path length (m; NaN for unrecorded executions)."""
    if not runs:
        raise ValueError("measure: no executions")
    ok = np.array([r.success for r in runs], float)
    return {"executions": len(runs), "task_success": float(ok.mean()),
            "task_success_se": float(ok.std(ddof=1) / np.sqrt(len(runs))) if len(runs) > 1 else 0.0,
            "cycle_time": float(np.mean([r.duration for r in runs])),
            "skills_done": float(np.mean([sum(1 for x in r.results if x.success) for r in runs])),
            "path_length": float(np.mean([r.path_length for r in runs]))}
