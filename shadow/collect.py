"""Executions for shadow-program training: a program run in a simulator cell many times, with
sampled parameters and world perturbations, saved as they finish.

:func:`peg_search_program` is the source program of the spiral-search experiment (seed
3.1.3.2): from 5 mm above the hole plate, a contact move down (``touch``), then a spiral search
(``search``). :func:`collect` executes a program in :class:`nrp.sim.cells.peg.PegCell` ``n`` times,
each with the parameters in ``vary`` sampled uniformly over their declared domains (or a
narrower box) and the hole moved by an offset drawn from :class:`HoleDistribution` (the world
perturbation: it is not an input of the program), optionally in worker processes::

    from nrp.shadow.collect import HoleDistribution, collect, peg_search_program, save_executions
    program = peg_search_program()
    runs = collect(program, 200, vary=["peg/search.extents_x", "peg/search.vel"], seed=0)
    save_executions("out/spiral.npz", runs)            # an nrp-trajectories/1 file

The datasets training reads from such files are :mod:`nrp.shadow.datasets`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from nrp.formats.namespaces import NRP
from nrp.formats.program import Program, Skill, Subprogram
from nrp.formats.trajectories import load_trajectories, save_trajectories
from nrp.shadow.params import ParamLayout
from nrp.sim.cells.peg import PegCell
from nrp.sim.skills import execute_skill
from nrp.sim.skills.outcome import SkillResult

__all__ = ["Checkpoint", "Execution", "HoleDistribution", "SEARCH_PARAMS", "collect", "execute", "load_executions",
           "peg_search_program", "sample_values", "save_executions", "summarize", "worker_pool"]


SEARCH_PARAMS = ("peg/search.extents_x", "peg/search.extents_y", "peg/search.path_increment",
                 "peg/search.vel", "peg/search.acc")


def peg_search_program(**search: float) -> Program:
    """The touch-and-search program of the peg cell; ``search`` overrides spiral parameters.

    >>> [s.name for _, s in peg_search_program().skills()]
    ['touch', 'search']
    """
    return Program("peg_search", "Find the hole with the grasped peg: touch the plate, then a spiral search.",
                   subprograms=[Subprogram("peg", NRP + "Insert", skills=[
                       Skill("move_linear_relative_contact", "touch",
                             {"direction": (0.0, 0.0, 1.0), "max_distance": 0.02, "force_threshold": 5.0,
                              "vel": 0.01, "acc": 0.1}),
                       Skill("spiral_search_relative", "search", dict(search))])])


@dataclass(frozen=True)
class HoleDistribution:
    """Gaussian hole offsets (world x, y, metres): ``mean`` (2,) and ``sigma`` (2,).

    The default is a fixture placed 4, 3 mm off the nominal hole with 0.25 mm of scatter (the
    seed's process noise is "often at submillimeter scale", 3.1.3.2): the peg never drops in
    straight away (2 mm clearance) and the default 5 mm spiral is too small. The scatter bounds
    how well any model of the program can predict success, as the program never sees the
    offset: ``bench/spiral_noise.py`` measures that ceiling (0.95 at 0.25 mm, 0.78 at 1.5 mm).
    """

    mean: tuple[float, float] = (0.004, 0.003)
    sigma: tuple[float, float] = (0.00025, 0.00025)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 2) offsets."""
        return rng.normal(self.mean, self.sigma, size=(n, 2))


def sample_values(program: Program, vary: Sequence[str], rng: np.random.Generator,
                  box: Mapping[str, tuple[float, float]] | None = None) -> dict[str, Any]:
    """One uniform sample of the parameters ``vary`` (paths) over their declared domains, or over
    the narrower ``box[path]``; a sample breaking an ordering constraint (``min_force <= max_force``)
    is drawn again, so the values are uniform over the admissible part of the box."""
    layout = ParamLayout.of(program)
    params = program.parameters()
    ranges = {}
    for path in vary:
        if path not in layout.slices:
            raise ValueError(f"vary: no numeric parameter {path!r} (parameters: {', '.join(layout.paths)})")
        cols = layout.slices[path]
        lo, hi = layout.lower[cols], layout.upper[cols]
        if not np.all(np.isfinite(lo) & np.isfinite(hi)):
            raise ValueError(f"vary: {path} has no domain to sample from (a {layout.kinds[path]})")
        if box and path in box:
            blo, bhi = box[path]
            if not (lo[0] <= blo <= bhi <= hi[0]):
                raise ValueError(f"box of {path}: [{blo}, {bhi}] is not inside its domain [{lo[0]}, {hi[0]}]")
            lo, hi = np.full_like(lo, blo), np.full_like(hi, bhi)
        ranges[path] = (lo, hi)

    def draw(path: str) -> Any:
        v = rng.uniform(*ranges[path])
        kind = layout.kinds[path]
        return int(round(v[0])) if kind == "int" else float(v[0]) if kind == "scalar" else tuple(map(float, v))

    values = {path: draw(path) for path in vary}
    for low, high in layout.ordered:
        if low not in values and high not in values:
            continue
        for _ in range(1000):
            if values.get(low, params[low].value) <= values.get(high, params[high].value):
                break
            for path in (low, high):
                if path in values:
                    values[path] = draw(path)
        else:
            raise ValueError(f"vary: no sample of {low} <= {high} in their boxes")
    return values


@dataclass
class Execution:
    """One execution: the parameter values it varied, the hole offset, the skills' results."""

    values: dict[str, Any]
    offset: np.ndarray
    results: list[SkillResult]

    @property
    def success(self) -> bool:
        """Whether every skill of the program ran and succeeded."""
        return bool(self.results) and all(r.success for r in self.results) and self.complete

    complete: bool = True

    @property
    def duration(self) -> float:
        """Simulated seconds of the executed skills."""
        return float(sum(r.duration for r in self.results))

    @property
    def path_length(self) -> float:
        """TCP path length (m) of the executed skills."""
        return float(sum(np.linalg.norm(np.diff(r.trajectory[:, 2:5], axis=0), axis=1).sum()
                         for r in self.results if len(r.trajectory) > 1))


def execute(cell, program: Program, offset: Sequence[float]) -> list[SkillResult]:
    """Run ``program``'s skills in order from :meth:`nrp.sim.cells.PegCell.at_hole` with the hole
    moved by ``offset``; stops after the first failing skill."""

    ctl = cell.at_hole(offset)
    results = []
    for _, skill in program.skills():
        results.append(execute_skill(ctl, skill))
        if not results[-1].success:
            break
    return results


_WORKER_CELL = None     # a worker process's peg cell, built by its first execution


def _ignore_sigint() -> None:
    """Pool initializer: workers ignore Ctrl-C (the terminal sends it to the whole process
    group); the parent stops them, so an interrupt prints no worker tracebacks."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_one(job: tuple[int, dict, dict, list[float]]) -> tuple[int, list[dict]]:
    """Worker: execute the program of ``job = (index, program, values, offset)`` in this
    process's peg cell; returns ``(index, skill results as plain dicts)``."""
    global _WORKER_CELL

    index, program_json, values, offset = job
    if _WORKER_CELL is None:
        _WORKER_CELL = PegCell()
    results = execute(_WORKER_CELL, Program.from_json(program_json).with_values(values), offset)
    return index, [r.__dict__ for r in results]


def collect(program: Program, n: int, *, vary: Sequence[str] = SEARCH_PARAMS,
            box: Mapping[str, tuple[float, float]] | None = None, holes: HoleDistribution = HoleDistribution(),
            seed: int = 0, workers: int = 1, values: Sequence[Mapping[str, Any]] | None = None,
            progress: Callable[[int, int], None] | None = None, cell=None, pool=None,
            done: Mapping[int, Execution] | None = None,
            finished: Callable[[int, Execution], None] | None = None) -> list[Execution]:
    """``n`` executions of ``program`` in the peg cell (module docs), in order.

    ``values`` gives the varied parameters of each execution explicitly (then ``vary`` and
    ``box`` are unused); ``workers`` > 1 runs executions in that many processes (each builds its
    own cell once); ``progress(done, n)`` is called as executions finish; ``cell`` reuses a
    :class:`nrp.sim.cells.PegCell` in this process (with one worker); ``pool`` reuses a
    ``multiprocessing`` pool of ``workers`` processes (:func:`worker_pool`) across many calls,
    saving each call the workers' start-up (seconds: they import torch and MuJoCo).

    Resuming: the parameters and hole offsets of all ``n`` executions are drawn from ``seed``
    first, so execution ``i`` is the same whichever others ran. ``done`` maps indices to
    executions finished before (they are not run again) and ``finished(i, execution)`` is called
    for each new one as it finishes (:class:`Checkpoint` saves them)::

        runs = collect(program, 200, done=checkpoint.load(), finished=checkpoint.add)
    """
    if n < 1:
        raise ValueError(f"collect: n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    offsets = holes.sample(rng, n)
    if values is None:
        values = [sample_values(program, vary, rng, box) for _ in range(n)]
    elif len(values) != n:
        raise ValueError(f"collect: {len(values)} value sets for {n} executions")
    jobs_values = [dict(v) for v in values]
    runs: dict[int, Execution] = dict(done or {})
    if any(not 0 <= i < n for i in runs):
        raise ValueError(f"collect: finished executions {sorted(i for i in runs if not 0 <= i < n)} outside 0..{n - 1}")
    skills = len(list(program.skills()))

    def take(i: int, results: list[SkillResult]) -> None:
        runs[i] = Execution(jobs_values[i], np.asarray(offsets[i]), results, complete=len(results) == skills)
        if finished is not None:
            finished(i, runs[i])
        if progress is not None:
            progress(len(runs), n)

    todo = [i for i in range(n) if i not in runs]
    if workers <= 1:

        cell = cell or PegCell()
        for i in todo:
            take(i, execute(cell, program.with_values(jobs_values[i]), offsets[i]))
        return [runs[i] for i in range(n)]
    jobs = [(i, program.to_json(), jobs_values[i], offsets[i].tolist()) for i in todo]

    def run_on(p) -> None:
        for i, results in p.imap_unordered(_run_one, jobs):
            take(i, [SkillResult(**r) for r in results])

    if pool is not None:
        run_on(pool)
    else:
        with worker_pool(workers) as own:
            run_on(own)
    return [runs[i] for i in range(n)]


def worker_pool(workers: int):
    """A pool of ``workers`` fresh (spawned) processes for :func:`collect`'s ``pool``, which
    ignore Ctrl-C (the parent handles it); use it as a context manager::

        with worker_pool(2) as pool:
            for generation in range(20):
                runs = collect(program, 40, values=candidates, workers=2, pool=pool)
    """
    import multiprocessing as mp

    return mp.get_context("spawn").Pool(workers, initializer=_ignore_sigint)


def save_executions(path: str | Path, runs: Sequence[Execution], **meta: Any) -> Path:
    """Write executions as an ``nrp-trajectories/1`` file; the meta holds, per skill result, its
    execution index (``execution``) and hole offset (``hole_offset``), and per execution the
    values it varied (``values``: also those of skills that never ran)."""
    results, execution, offsets = [], [], []
    for i, run in enumerate(runs):
        for r in run.results:
            results.append(r)
            execution.append(i)
            offsets.append([float(v) for v in run.offset])
    values = [{k: list(v) if isinstance(v, tuple) else v for k, v in run.values.items()} for run in runs]
    return save_trajectories(path, results, meta={"execution": execution, "hole_offset": offsets,
                                                  "values": values, **meta})


def load_executions(path: str | Path, program: Program) -> list[Execution]:
    """The executions of a :func:`save_executions` file of ``program``, in order: the inverse of
    :func:`save_executions` for what :func:`summarize` measures (values, offsets, skill results)."""
    batch = load_trajectories(path)
    rows: dict[int, list[int]] = {}
    for row, e in enumerate(batch.meta["execution"]):
        rows.setdefault(int(e), []).append(row)
    skills = len(list(program.skills()))
    values = batch.meta.get("values")
    runs = []
    for e, picked in rows.items():
        results = [SkillResult(bool(batch.success[i]), batch.reasons[i], float(batch.durations[i]),
                               batch.trajectory(i), batch.skill_types[i], batch.skill_names[i], batch.params[i])
                   for i in picked]
        runs.append(Execution(dict(values[e]) if values else {}, np.asarray(batch.meta["hole_offset"][picked[0]]),
                              results, complete=len(picked) == skills))
    return runs


class Checkpoint:
    """The finished executions of one :func:`collect` run, one file each in ``folder``, saved as
    they finish, so that an interrupted run resumes where it stopped.

    ``settings`` (JSON-able: the program, ``n``, seed, what is varied, the holes) is written to
    ``folder/settings.json`` by the first :meth:`load`; a later :meth:`load` with other settings
    raises ``ValueError`` (those executions belong to another run)::

        checkpoint = Checkpoint(Path("out/spiral.npz.partial"), settings, program)
        runs = collect(program, n, seed=seed, done=checkpoint.load(), finished=checkpoint.add)
        save_executions("out/spiral.npz", runs)
        checkpoint.clear()
    """

    def __init__(self, folder: str | Path, settings: Mapping[str, Any], program: Program,
                 save: Callable[[Path, Sequence[Any]], Path] | None = None,
                 load: Callable[[Path], list[Any]] | None = None) -> None:
        self.folder, self.program = Path(folder), program
        self.settings = json.loads(json.dumps(dict(settings)))
        # how one execution is written and read (default: peg-cell executions; the scene's are
        # nrp.shadow.scene_runs.save_scene_executions / load_scene_executions)
        self._save = save or (lambda path, runs: save_executions(path, runs))
        self._load = load or (lambda path: load_executions(path, program))

    def load(self) -> dict[int, Execution]:
        """The executions finished so far, by index (creates the folder on first use)."""
        manifest = self.folder / "settings.json"
        if manifest.exists():
            saved = json.loads(manifest.read_text(encoding="utf-8"))
            if saved != self.settings:
                other = sorted(k for k in set(saved) | set(self.settings) if saved.get(k) != self.settings.get(k))
                raise ValueError(f"{self.folder}: holds executions of a run with other settings "
                                 f"({', '.join(other)}); rerun that command or delete the folder")
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            manifest.write_text(json.dumps(self.settings, indent=1) + "\n", encoding="utf-8")
        return {int(p.stem): self._load(p)[0] for p in sorted(self.folder.glob("*.npz")) if p.stem.isdigit()}

    def add(self, index: int, run: Execution) -> None:
        """Save execution ``index`` (atomically: an interrupted write leaves no half file)."""
        tmp = self._save(self.folder / f"{index:06d}.part.npz", [run])
        tmp.replace(self.folder / f"{index:06d}.npz")

    def count(self) -> int:
        """How many executions are saved."""
        return sum(1 for p in self.folder.glob("*.npz") if p.stem.isdigit())

    def clear(self) -> None:
        """Delete the folder (once the whole run is saved elsewhere)."""
        import shutil

        shutil.rmtree(self.folder, ignore_errors=True)


def summarize(runs: Sequence[Execution]) -> dict[str, float]:
    """Measured metrics of executions: ``failure_rate``, mean ``cycle_time`` (s) and mean
    ``path_length`` (mm), with the standard error of the failure rate."""
    if not runs:
        raise ValueError("summarize: no executions")
    fail = np.array([not r.success for r in runs], float)
    return {"executions": len(runs), "failure_rate": float(fail.mean()),
            "failure_se": float(fail.std(ddof=1) / np.sqrt(len(runs))) if len(runs) > 1 else 0.0,
            "cycle_time": float(np.mean([r.duration for r in runs])),
            "path_length": float(np.mean([r.path_length for r in runs]) * 1000)}
