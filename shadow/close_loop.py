"""The closed loop for a synthesized program: executions in its scene -> shadow program -> SPI
(refined in rounds on its own executions) -> verification by re-execution.

:func:`train_models` builds and trains the shadow of any synthesized program from executions in
its scene (:mod:`nrp.shadow.scene_runs`): every skill gets its differentiable prior
(:data:`nrp.shadow.priors.PRIORS`: joint-space motion through FK for ``move_to_point``, lines
for ``move_linear``, the contact line, the spiral, the insertion line, the gripper profiles),
over as many steps of ``dt`` as the skill ran at most in the data; the skills named in
``skills`` get a GRU adapter of their own (``<subprogram>.<skill>.pt``); the program-level
adapter (``<program>._program.adapter.pt``, seed 2.4.4.4) learns what the skills' priors cannot
know, the world's variation: when the task succeeds (the goal holds) and when it ends::

    from nrp.shadow.close_loop import optimize_in_scene, train_models
    report = train_models("out/runs.npz", program, "out/models")
    with SceneRunner("lab") as runner:
        outcome = optimize_in_scene(program, runner, "out/models", data="out/runs.npz", rounds=2)
    outcome.accepted, outcome.reason, outcome.verification.before, outcome.verification.after
    outcome.program.save("out/optimized.json")          # only if accepted

**Refinement rounds** ("SPI, refined" of ``bench/spi_spiral.py``, the seed's finetuning on the
program's own executions, 3.2), a trust-region method: a shadow trained on a few dozen executions
is valid only near its data (the lifelong loop, :mod:`nrp.shadow.lifelong`, needed a local step
for the same reason), so SPI moves the inputs at most ``trust`` (a fraction of each input's box)
from the program it starts from (the *incumbent*: first the input). Each round executes SPI's step
and the incumbent on the same ``per_round // 2`` worlds (they share their beginnings); the step
becomes the incumbent if :func:`judge` finds it no worse (the trust region then grows by half),
else the incumbent stays and the region halves; the models are trained again on all executions so
far (``round_<k>/`` beside the models) and SPI takes the next step. The result is the last
incumbent: with no accepted step, the input unchanged. Measured (bench/close_loop.py, 24-36
executions): without the trust region and the measured step SPI followed the cycle term to
spirals that never reach the hole, 52 % -> 5 % task success.

**Verification** (:func:`verify`): the optimised program and its input run on the same
``verify_runs`` seeded worlds of the variation (seeds apart from training and held-out ones);
the optimised program is *refused* if its measured task success is lower than the input's, or
at equal task success its executions got less far or its measured objective (the objective's
``fail``, ``cycle`` and ``path`` terms, measured; others are not measurable and left out) is
higher (:func:`judge`). Before/after come from those runs, not the model.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from nrp.formats.errors import InputError, NrpError
from nrp.formats.program import Program
from nrp.formats.trajectories import load_trajectories
from nrp.shadow.datasets import ProgramDataset, SkillDataset, data_hash
from nrp.shadow.objectives import parse_objective
from nrp.shadow.params import ParamLayout
from nrp.shadow.program import PROGRAM, ShadowProgram
from nrp.shadow.scene_runs import (SceneRunner, collect_in_scene, load_scene_executions, measure,
                                   save_scene_executions, seeds_of)
from nrp.shadow.skills import ShadowSkill
from nrp.shadow.spi import optimize
from nrp.shadow.train import TrainConfig, evaluate, evaluate_adapter, train_adapter, train_skill
from nrp.sim.skills.perturb import Variation

__all__ = ["ModelsReport", "Outcome", "Verification", "judge", "measured_objective", "optimize_in_scene", "refine",
           "train_models", "trust_box", "verify", "PRIOR_DT"]

PRIOR_DT = 0.2          # seconds per step of a skill without an adapter of its own (10 rows at 50 Hz)
MANIFEST = "shadow.json"
Log = Callable[[str], None]


@dataclass
class ModelsReport:
    """What :func:`train_models` wrote: the checkpoints, the executions, the held-out metrics."""

    models: str
    program: str
    executions: int
    skills: dict[str, dict[str, float]] = field(default_factory=dict)
    adapter: dict[str, float] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    seconds: float = 0.0


def _config(config):
    return config or TrainConfig(hidden=32, layers=2, stride=5, epochs=60)


def _read(data) -> tuple[Any, Program, dict]:
    """A trajectories batch (path or batch), its program and metadata; InputError if it is not
    executions of a program in a scene."""
    batch = load_trajectories(data) if isinstance(data, (str, Path)) else data
    meta = batch.meta
    if "perturb_seed" not in meta or "program" not in meta:
        raise InputError(str(data), "not executions of a program in a scene (make them with "
                                    "nrp shadow collect PROGRAM --scene SCENE)")
    return batch, Program.from_json(meta["program"], source=f"{data} (meta 'program')"), meta


def train_models(data, program: Program | None, models: str | Path, *, skills: Sequence[str] | None = None,
                 config=None, held_out: float = 0.0, seed: int = 0, log: Log | None = None) -> ModelsReport:
    """Train the shadow of ``program`` (default: the one the data recorded) on executions in its
    scene (module docs) into the folder ``models``; ``skills`` (``subprogram/skill`` keys) get
    shadow skills of their own (default: none; ``["varied"]``: the skills whose parameters the
    data varied). ``held_out`` keeps that share of executions aside and reports the metrics on it."""
    t0 = time.perf_counter()
    say = log or (lambda _msg: None)
    batch, recorded, meta = _read(data)
    program = program or recorded
    if ParamLayout.of(program).paths != ParamLayout.of(recorded).paths:
        raise InputError(str(data), f"holds executions of {recorded.name!r}, whose parameters are not those of "
                                    f"{program.name!r}")
    config = _config(config)
    folder = Path(models)
    folder.mkdir(parents=True, exist_ok=True)
    keys = [f"{sub.name}/{skill.name}" for sub, skill in program.skills()]
    varied = sorted({p.split(".", 1)[0] for p in meta.get("vary", [])}, key=keys.index)
    wanted = varied if skills is not None and list(skills) == ["varied"] else list(skills or [])
    unknown = [k for k in wanted if k not in keys]
    if unknown:
        raise InputError(f"skills {unknown[0]}", f"no such skill of {program.name!r} (skills: {', '.join(keys)})")
    paths = batch.meta.get("paths", [])
    rate = batch.rate
    report = ModelsReport(str(folder), program.name, len(meta["perturb_seed"]))
    for stale in folder.glob("*.pt"):            # a folder holds the models of one training
        stale.unlink()
    rows_per_step = int(round(PRIOR_DT * rate))
    shadows = {}
    for key, (sub, skill) in zip(keys, program.skills()):
        rows = [i for i, p in enumerate(paths) if p == key]
        longest = max((int(batch.lengths[i]) for i in rows), default=rows_per_step)
        if key in wanted:
            stride = 5
            steps = min(300, math.ceil(float(np.percentile(batch.lengths[rows], 99)) / stride) + 2)
            sdata = SkillDataset.from_batch(batch, key, steps, stride, data_hash(batch))
            train, test = sdata.split(held_out, seed=seed) if held_out else (sdata, None)
            say(f"training the shadow skill of {key} ({skill.type}): {len(train)} executions, {steps} steps")
            trained, _ = train_skill(train, config)
            ev = evaluate(trained, test) if test is not None and len(test) else {}
            file = trained.save(folder / f"{sub.name}.{skill.name}.pt", skill_name=key, evaluation=ev, source=str(data))
            report.skills[key] = ev
            report.files.append(file.name)
            shadows[key] = trained
        else:
            shadows[key] = ShadowSkill(skill.type, max(1, math.ceil(longest / rows_per_step) + 1), PRIOR_DT)
    shadow = ShadowProgram(program, shadows)
    pdata = ProgramDataset.from_batch(batch, shadow, data_hash(batch))
    train, test = pdata.split(held_out, seed=seed) if held_out else (pdata, None)
    if len(train) < 2:
        raise InputError(str(data), f"{len(train)} executions to train on: collect at least 2")
    say(f"training the program adapter of {program.name}: {len(train)} executions, {pdata.steps} steps "
        f"over {len(keys)} shadow skills ({len(wanted)} with adapters of their own)")
    adaptation, losses = train_adapter(shadow, train, PROGRAM, config)
    shadow.set_adapter(PROGRAM, adaptation)
    ev = evaluate_adapter(shadow, test, PROGRAM) if test is not None and len(test) else {}
    file = shadow.save_adapter(folder, PROGRAM, data_hash=pdata.source, executions=len(train), train=asdict(config),
                               final_loss=losses[-1] if losses else None, evaluation=ev, source=str(data),
                               start=pdata.start.mean(dim=0).tolist())
    report.adapter, report.seconds = ev, time.perf_counter() - t0
    report.files.append(file.name)
    (folder / MANIFEST).write_text(json.dumps({"program": program.name, "data": str(data), "scene": meta.get("scene"),
                                               "variation": meta.get("variation"), "vary": meta.get("vary", []),
                                               "skills": wanted, "train": asdict(config), "files": report.files},
                                              indent=1) + "\n", encoding="utf-8")
    return report


def manifest(models: str | Path) -> dict[str, Any]:
    """The ``shadow.json`` :func:`train_models` wrote into ``models`` (``{}`` without one)."""
    path = Path(models) / MANIFEST
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def shadow_for(program: Program, models: str | Path):
    """The shadow of ``program`` from ``models``, or an :class:`InputError` that says what is
    missing or does not fit (no folder, no models of this program, a program the models were
    not trained for)."""
    folder = Path(models).expanduser()
    if not folder.is_dir():
        raise InputError(str(folder), "no shadow models here: train them with nrp shadow train RUNS.npz -o "
                                      f"{folder} (after nrp shadow collect PROGRAM --scene SCENE)")
    try:
        shadow = ShadowProgram.build(program, folder)
    except ValueError as exc:
        raise InputError(str(folder), f"the shadow models do not fit program {program.name!r}: {exc}") from None
    if PROGRAM not in shadow.adapters:
        # without the program adapter nothing knows when the task succeeds in the scene: shadow
        # skills alone (found by skill type, e.g. the peg cell's) do not fit a program of a scene
        names = sorted({p.name.split(".")[0] for p in folder.glob("*.adapter.pt")})
        owner = manifest(folder).get("program")
        skills = sorted(p.name for p in folder.glob("*.pt") if not p.name.endswith(".adapter.pt"))
        seen = (f" (the folder has those of {', '.join(names)})" if names else
                f" (the folder's models are of {owner!r})" if owner and owner != program.name else
                f" (the folder has shadow skills only: {', '.join(skills)}, not trained on this program in its scene)"
                if skills else "")
        raise InputError(str(folder), f"no shadow models of program {program.name!r}{seen}: collect executions of "
                         "it and train (nrp shadow collect PROGRAM --scene SCENE, nrp shadow train RUNS.npz)")
    return shadow


# --------------------------------------------------------------------------- verification

def measured_objective(objective: str, row: Mapping[str, float]) -> float:
    """The objective's ``fail``, ``cycle`` and ``path`` terms on a :func:`nrp.shadow.scene_runs.measure` row."""
    terms = parse_objective(objective).terms
    value = {"fail": 1 - row["task_success"], "cycle": row["cycle_time"], "path": row["path_length"]}
    return float(sum(w * value[name] for w, name in terms if name in value))


def _measured(runs, objective: str) -> dict[str, float]:
    """:func:`nrp.shadow.scene_runs.measure` of ``runs`` with its ``objective`` (what :func:`judge` compares)."""
    row = measure(runs)
    row["objective"] = measured_objective(objective, row)
    return row


@dataclass
class Verification:
    """The input and the optimised program measured on the same seeded worlds."""

    seeds: list[int]
    before: dict[str, float]
    after: dict[str, float]
    objective: str
    accepted: bool
    reason: str
    nominal: dict[str, bool] = field(default_factory=dict)   # task success in the unperturbed scene

    def to_json(self) -> dict[str, Any]:
        """As JSON (a figure that was not measured, as the path length of unrecorded runs, is ``null``)."""
        doc = asdict(self)
        for side in ("before", "after"):
            doc[side] = {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in doc[side].items()}
        return doc

    def summary(self) -> str:
        b, a = self.before, self.after
        return (f"measured on {len(self.seeds)} seeded worlds: task success {b['task_success']:.0%} -> "
                f"{a['task_success']:.0%}, cycle time {b['cycle_time']:.2f} -> {a['cycle_time']:.2f} s, "
                f"{self.objective} {b['objective']:.4g} -> {a['objective']:.4g}")


def verify(runner: SceneRunner, program: Program, optimised: Program, *, runs: int = 10, seed: int = 0,
           variation: Variation = Variation(), objective: str = "fail+0.02*cycle",
           seeds: Sequence[int] | None = None) -> Verification:
    """Execute ``program`` and ``optimised`` on the same ``runs`` seeded worlds (module docs)."""
    if runs < 1:
        raise InputError("verify", f"{runs} runs: at least 1")
    seeds = list(seeds) if seeds is not None else seeds_of(seed, runs, stream=2)
    layout = ParamLayout.of(program)
    if ParamLayout.of(optimised).paths != layout.paths:
        raise InputError("optimised", "is not the input program with other parameter values")
    before, after = program.parameters(), optimised.parameters()
    # every changed value, numeric or not (SPI-DP changes planned paths together with their goals)
    changes = {p: after[p].value for p in after if p not in before or after[p] != before[p]}
    if program.with_values(changes).to_json() != optimised.to_json():
        raise InputError("optimised", "is not the input program with other parameter values")
    recorded = any(name == "path" for _, name in parse_objective(objective).terms)    # path lengths need trajectories
    base, new = runner.evaluate(program, [{}, changes], seeds, variation, record=recorded)
    b, a = _measured(base, objective), _measured(new, objective)
    accepted, reason = judge(b, a, len(seeds))
    # the scene as it is (what `nrp run` executes): a result that fails there where its input
    # succeeds is refused, whatever it does in the varied worlds
    plain, result = (runs_[0] for runs_ in runner.evaluate(program, [{}, changes], [None], variation))
    nominal = {"before": plain.success, "after": result.success}
    if accepted and plain.success and not result.success:
        failed = next((r for r in result.results if not r.success), None)
        accepted, reason = False, ("refused: it fails in the scene as it is (unperturbed), where its input succeeds"
                                   + (f" ({failed.name}: {failed.reason})" if failed is not None else
                                      " (the goal does not hold)"))
    return Verification(seeds, b, a, objective, accepted, reason, nominal)


def judge(before: Mapping[str, float], after: Mapping[str, float], worlds: int) -> tuple[bool, str]:
    """Whether the optimised program's measured row ``after`` is no worse than its input's
    ``before`` (:func:`nrp.shadow.scene_runs.measure` rows with ``objective``): refused if its task
    success is lower, accepted if it is higher (task success comes first, whatever the weights of
    the objective); at equal task success refused if its executions got less far (fewer skills
    succeeded on average: a program that fails at once is not better for its short cycle), else
    if its measured objective is higher."""
    b, a = before, after
    if a["task_success"] < b["task_success"]:
        return False, (f"refused: task success {a['task_success']:.0%} is below the input's "
                       f"{b['task_success']:.0%} on the same {worlds} worlds")
    if a["task_success"] > b["task_success"]:
        return True, (f"accepted: task success {a['task_success']:.0%} against the input's "
                      f"{b['task_success']:.0%} on the same {worlds} worlds")
    if a["task_success"] == b["task_success"] and a["skills_done"] < b["skills_done"] - 1e-9:
        return False, (f"refused: at the same task success ({a['task_success']:.0%}) its executions got less far, "
                       f"{a['skills_done']:.2g} skills succeeded on average against the input's "
                       f"{b['skills_done']:.2g}, on the same {worlds} worlds")
    if a["objective"] > b["objective"] + 1e-9:
        return False, (f"refused: the measured objective {a['objective']:.4g} is worse than the "
                       f"input's {b['objective']:.4g} on the same {worlds} worlds")
    return True, "accepted: no worse than the input on the same worlds"


# --------------------------------------------------------------------------- SPI, refined, verified

@dataclass
class Outcome:
    """What :func:`optimize_in_scene` did: the SPI result (its ``program`` the optimised one),
    the refinement rounds, the verification and whether the program was accepted."""

    spi: Any
    rounds: list[dict[str, Any]]
    verification: Verification | None
    executions: int

    @property
    def program(self) -> Program:
        return self.spi.program

    @property
    def accepted(self) -> bool:
        return self.verification is None or self.verification.accepted

    @property
    def reason(self) -> str:
        return self.verification.reason if self.verification is not None else "not verified"

    def to_json(self) -> dict[str, Any]:
        return {"spi": {k: v for k, v in self.spi.to_json().items() if k != "program"}, "rounds": self.rounds,
                "verification": None if self.verification is None else self.verification.to_json(),
                "accepted": self.accepted, "reason": self.reason, "executions": self.executions}


def _free_paths(shadow, freeze: Sequence[str]) -> list[str]:
    lo, hi = shadow.bounds()
    layout = shadow.layout
    frozen = layout.mask(list(freeze)) if freeze else np.zeros(layout.size, bool)
    return [p for p in layout.paths if layout.optimisable[layout.slices[p]].all()
            and (hi > lo)[layout.slices[p]].any() and not frozen[layout.slices[p]].any()]


def trust_box(shadow, centre: np.ndarray, radius: float | None) -> tuple[np.ndarray, np.ndarray]:
    """SPI's box ``(lower, upper)`` (P,) within ``radius`` (a fraction of each input's span in the
    shadow's box, :meth:`ShadowProgram.bounds`) of ``centre`` (P,); ``None``: the whole box."""
    lo, hi = shadow.bounds()
    if radius is None:
        return lo, hi
    c = np.clip(centre, lo, hi)
    half = float(radius) * (hi - lo)
    return np.maximum(lo, c - half), np.minimum(hi, c + half)


def _spi(program: Program, objective: str, shadow, centre: np.ndarray, radius: float | None, *,
         freeze: Sequence[str], seed: int, should_stop, spi: Mapping[str, Any]):
    """SPI of ``program`` within ``radius`` of ``centre`` (:func:`trust_box`)."""
    return optimize(program, objective, shadow=shadow, freeze=freeze, seed=seed, should_stop=should_stop,
                    bounds=trust_box(shadow, centre, radius), **spi)


def refine(program: Program, runner: SceneRunner, models: str | Path, *, data: str | Path, rounds: int = 2,
           per_round: int = 30, trust: float | None = 0.25, objective: str = "fail+0.02*cycle", seed: int = 0,
           variation: Variation | None = None, freeze: Sequence[str] = (), spi: Mapping[str, Any] | None = None,
           config=None, skills: Sequence[str] | None = None, log: Log | None = None,
           should_stop: Callable[[], bool] | None = None):
    """SPI refined in ``rounds`` on the program's own executions, a trust-region step each
    (module docs); returns the SPI result of the program it ends with (the input, unchanged, if no
    step was accepted) and one dict per round (the step, both programs' measured rows, whether it
    was accepted). The rounds' executions and models are written beside ``models``
    (``<models>.round_<k>/``)."""
    say = log or (lambda _msg: None)
    spi = dict(spi or {})
    meta = _read(data)[2]
    variation = variation or Variation.from_json(meta.get("variation") or {})
    models = Path(models)
    shadow = shadow_for(program, models)
    layout = shadow.layout
    paths = _free_paths(shadow, freeze)
    incumbent = layout.values(program)
    accepted_result = None                 # the SPI result of the incumbent (None: the input itself)
    radius = trust
    result = _spi(program, objective, shadow, incumbent, radius, freeze=freeze, seed=seed, should_stop=should_stop,
                  spi=spi)
    history: list[dict[str, Any]] = []
    runs = load_scene_executions(data) if rounds else []
    for k in range(1, rounds + 1):
        if should_stop is not None and should_stop():
            break
        before = layout.to_values(incumbent)
        after = layout.to_values(layout.values(result.program))
        sets = [{p: before[p] for p in paths}, {p: after[p] for p in paths}]
        worlds = seeds_of(seed, max(1, per_round // 2), stream=100 + k)
        pair = runner.evaluate(program, sets, worlds, variation, record=True)      # [incumbent, step][world]
        rows = [_measured(side, objective) for side in pair]
        ok, why = judge(rows[0], rows[1], len(worlds))
        if ok:
            incumbent, accepted_result = layout.values(result.program), result
            radius = None if radius is None else min(1.0, 1.5 * radius)
        elif radius is not None:
            radius = radius / 2
        runs = runs + pair[0] + pair[1]
        folder = models.with_name(f"{models.name}.round_{k}")
        folder.mkdir(parents=True, exist_ok=True)
        merged = save_scene_executions(folder / "runs.npz", runs, program, meta.get("scene"), variation,
                                       vary=meta.get("vary", []), seed=meta.get("seed"))
        say(f"round {k}: SPI's step and the program it starts from on the same {len(worlds)} worlds: task success "
            f"{rows[0]['task_success']:.0%} -> {rows[1]['task_success']:.0%}, cycle {rows[0]['cycle_time']:.1f} -> "
            f"{rows[1]['cycle_time']:.1f} s: {why.replace('input', 'incumbent')}")
        history.append({"round": k, "executions": 2 * len(worlds), "task_success": rows[1]["task_success"],
                        "incumbent_success": rows[0]["task_success"], "accepted": ok, "reason": why,
                        "models": str(folder), "centre": {p: before[p] for p in paths},
                        "step": {p: after[p] for p in paths}, "predicted": result.final,
                        "trust": radius})
        if k < rounds:                     # the next step, on models trained on every execution so far
            train_models(merged, program, folder, skills=skills, config=config, seed=seed)
            shadow = shadow_for(program, folder)
            result = _spi(program, objective, shadow, incumbent, radius, freeze=freeze, seed=seed,
                          should_stop=should_stop, spi=spi)
    if not rounds:
        return result, history
    if accepted_result is None:            # no step held up in the scene: the input, unchanged
        accepted_result = _spi(program, objective, shadow, incumbent, 0.0, freeze=freeze, seed=seed,
                               should_stop=should_stop, spi={**spi, "iterations": 0, "starts": 1})
    return accepted_result, history


def optimize_in_scene(program: Program, runner: SceneRunner, models: str | Path, *, objective: str = "fail+0.02*cycle",
                      data: str | Path | None = None, rounds: int = 0, per_round: int = 30,
                      trust: float | None = 0.25, verify_runs: int = 10,
                      seed: int = 0, variation: Variation | None = None, freeze: Sequence[str] = (),
                      spi: Mapping[str, Any] | None = None, config=None, skills: Sequence[str] | None = None,
                      log: Log | None = None, should_stop: Callable[[], bool] | None = None) -> Outcome:
    """SPI of a synthesized program over its shadow in ``models`` (refined in ``rounds`` on
    executions in ``runner``'s scene, which need the ``data`` the models were trained on), within
    ``trust`` of the input (:func:`trust_box`; ``None``: anywhere in the models' box), then
    verified on ``verify_runs`` seeded worlds (module docs; 0: not verified)."""
    parse_objective(objective)
    if rounds and data is None:
        data = manifest(models).get("data")
        if not data or not Path(data).is_file():
            raise InputError("data", "refinement rounds retrain on the executions the models were trained on: "
                                     "give them (--data RUNS.npz)")
    if variation is None:
        source = manifest(models).get("variation") or (load_trajectories(data).meta.get("variation") if data else None)
        variation = Variation.from_json(source or {})
    start = runner.executions
    if rounds:
        result, history = refine(program, runner, models, data=data, rounds=rounds, per_round=per_round, trust=trust,
                                 objective=objective, seed=seed, variation=variation, freeze=freeze, spi=spi,
                                 config=config, skills=skills, log=log, should_stop=should_stop)
    else:
        shadow = shadow_for(program, models)
        result = _spi(program, objective, shadow, shadow.layout.values(program), trust, freeze=freeze, seed=seed,
                      should_stop=should_stop, spi=dict(spi or {}))
        history = []
    if not all(np.isfinite(v) for v in (result.initial, result.final)):
        raise NrpError("optimize", f"the shadow models of {program.name!r} predict no finite objective "
                                   f"({result.initial} -> {result.final}): they do not fit this program")
    checked = None
    if verify_runs:
        checked = verify(runner, program, result.program, runs=verify_runs, seed=seed, variation=variation,
                         objective=objective)
        if log:
            log(checked.summary() + "; " + checked.reason)
    return Outcome(result, history, checked, runner.executions - start)
