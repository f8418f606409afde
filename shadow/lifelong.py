"""Lifelong SPI (seed 3.2): keep a program optimal while its cell drifts.

Sequential transfer learning closed into a loop (seed Fig. 3.10):

1. **pretraining** (:func:`pretrain`): the program-level adapter of the program's shadow
   (:mod:`nrp.shadow.program`; the skills are their differentiable priors) is trained on a
   *source dataset*: executions with parameters drawn over a box, in many environments drawn
   from a declared :class:`EnvironmentFamily` (hole positions and scatters of the peg cell);
2. **finetuning** (:func:`nrp.shadow.train.finetune_adapter`): a copy of the pretrained adapter
   fitted on a small *target dataset* of the current environment, with its own lower learning
   rate; always from the pretrained weights, never from the last finetuned ones (the seed's
   guard against forgetting the priors);
3. the target dataset is a fixed-size :class:`RingBuffer` of the latest executions, so outdated
   ones drop out;
4. :class:`LifelongLoop`: every execution is recorded into the buffer; every ``refit_every``
   executions the pretrained model is finetuned on the buffer and SPI re-optimises the
   parameters the next executions use. The loop's state lives in a folder and survives a
   restart::

    from nrp.shadow.lifelong import LifelongLoop, LoopSettings, lifelong_program
    loop = LifelongLoop.create("out/loop", lifelong_program(), "out/pretrained", LoopSettings())
    values = loop.next_values()              # the parameters of the next execution
    # ... execute the program with them (simulator or robot): an Execution ...
    loop.record(execution)                   # into the ring buffer; finetune + SPI when due
    LifelongLoop.open("out/loop").values     # the current optimum, after a restart too

:class:`DriftProcess` is the nonstationary environment of the experiment (``bench/lifelong.py``):
the hole's mean follows a constant drift plus sudden jumps, with scatter around it.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from nrp.formats.errors import InputError
from nrp.formats.program import Program
from nrp.formats.trajectories import load_trajectories
from nrp.shadow.collect import Execution, HoleDistribution, load_executions, peg_search_program, save_executions
from nrp.shadow.datasets import ProgramDataset
from nrp.shadow.params import ParamLayout
from nrp.shadow.program import PROGRAM, ShadowProgram
from nrp.shadow.skills import ShadowSkill
from nrp.shadow.spi import optimize
from nrp.shadow.tensors import SUCCESS
from nrp.shadow.train import TrainConfig, evaluate_adapter, finetune_adapter, train_adapter
from nrp.sim.cells.peg import PLATE_TOP, TCP_ABOVE_PEG_BOTTOM
from nrp.sim.skills.outcome import SkillResult

__all__ = ["BOX", "GOAL_Z", "DriftProcess", "EnvironmentFamily", "LifelongLoop", "LoopSettings", "RingBuffer",
           "execution_from_json", "finetune", "lifelong_program", "pretrain", "sample_box", "shadow_of", "task_success"]

#: The box the source dataset's parameters are drawn from (and so SPI's domain): the touch's
#: direction (x, y in the TCP frame; z stays 1) sets where the spiral starts -- a lateral
#: offset of up to the 5 mm approach gap --, then the spiral's extents, winding distance and speed.
BOX: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "peg/touch.direction": ((-1.0, -1.0, 1.0), (1.0, 1.0, 1.0)),
    "peg/search.extents_x": ((0.001,), (0.010,)),
    "peg/search.extents_y": ((0.001,), (0.010,)),
    "peg/search.path_increment": ((0.0008,), (0.003,)),
    "peg/search.vel": ((0.01,), (0.04,)),
}
TOUCH_STEPS, TOUCH_DT = 20, 0.1        # the shadow's steps: 2 s of touch, 12 s of search
SEARCH_STEPS, SEARCH_DT = 60, 0.2


def lifelong_program() -> Program:
    """The peg cell's touch-and-search program (:func:`nrp.shadow.collect.peg_search_program`)
    with a faster touch that may go diagonally (its ``direction``): its declared defaults are
    the expert's parameters of the experiment.

    >>> lifelong_program().parameters()["peg/touch.vel"].value
    0.02
    """
    return peg_search_program().with_values({"peg/touch.vel": 0.02, "peg/touch.max_distance": 0.025})


#: The TCP height below which the peg's bottom is more than 1 mm below the plate's top: in the hole.
GOAL_Z = PLATE_TOP + TCP_ABOVE_PEG_BOTTOM - 0.001


def task_success(run: Execution) -> bool:
    """Whether the task's goal holds at the end of ``run``, read from its recorded trajectory (as
    a robot's recording has it too): the TCP ended below :data:`GOAL_Z`, so the grasped peg is in
    the hole -- whether the search found it or the touch already dropped in (the hole has 2 mm of
    clearance: a touch right above it goes straight in, and the spiral that follows finds no drop).
    The loop counts failures by this, not by the skills' outcomes."""
    if not run.results or not len(run.results[-1].trajectory):
        return False
    return bool(float(np.asarray(run.results[-1].trajectory)[-1, 4]) < GOAL_Z)


def sample_box(box: Mapping[str, tuple[Sequence[float], Sequence[float]]], rng: np.random.Generator,
               n: int) -> list[dict[str, Any]]:
    """``n`` parameter sets drawn uniformly over ``box`` (path -> (lower, upper) components);
    a scalar path gets a float, a vector a tuple.

    >>> sample_box({"peg/search.vel": ((0.01,), (0.02,))}, np.random.default_rng(0), 1)[0]["peg/search.vel"] < 0.02
    True
    """
    out = []
    for _ in range(n):
        values = {}
        for path, (lo, hi) in box.items():
            v = rng.uniform(np.asarray(lo, float), np.asarray(hi, float))
            values[path] = float(v[0]) if len(v) == 1 else tuple(float(c) for c in v)
        out.append(values)
    return out


@dataclass(frozen=True)
class EnvironmentFamily:
    """A declared family of environment distributions: hole offsets Gaussian with a mean drawn
    uniformly in a disc of ``radius`` (m) around ``center`` and a scatter (both axes) drawn
    uniformly in ``sigma`` (m)."""

    radius: float = 0.006
    sigma: tuple[float, float] = (0.0002, 0.001)
    center: tuple[float, float] = (0.0, 0.0)

    def sample(self, rng: np.random.Generator) -> HoleDistribution:
        r = self.radius * np.sqrt(rng.uniform())
        a = rng.uniform(0, 2 * np.pi)
        s = float(rng.uniform(*self.sigma))
        return HoleDistribution((self.center[0] + r * np.cos(a), self.center[1] + r * np.sin(a)), (s, s))


@dataclass(frozen=True)
class DriftProcess:
    """A nonstationary hole process {H_k} (seed 3.2.3.3's drift and shift together): the mean
    starts at ``start`` (m), moves by ``drift`` (m) every execution, and with probability
    ``jump_prob`` jumps by an offset uniform in +-``jump`` (m, per axis); it stays within
    +-``limit`` (m, per axis; it is reflected at the border). Each execution's hole is its mean
    plus Gaussian scatter ``sigma`` (m)::

        means, holes = DriftProcess().sample(150, seed=0)      # (150, 2), (150, 2)
    """

    start: tuple[float, float] = (0.0015, 0.001)
    drift: tuple[float, float] = (0.00004, 0.00002)
    jump_prob: float = 0.03
    jump: float = 0.003
    sigma: float = 0.0004
    limit: float = 0.006

    def sample(self, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        mean = np.asarray(self.start, float)
        step = np.asarray(self.drift, float)
        means = np.zeros((n, 2))
        for k in range(n):
            means[k] = mean
            mean = mean + step
            if rng.uniform() < self.jump_prob:
                mean = mean + rng.uniform(-self.jump, self.jump, 2)
            for i in range(2):                        # reflect at the border (the drift turns round)
                if abs(mean[i]) > self.limit:
                    mean[i] = np.sign(mean[i]) * (2 * self.limit - abs(mean[i]))
                    step[i] = -step[i]
        return means, means + rng.normal(0, self.sigma, (n, 2))


# ------------------------------------------------------------------ the shadow, pretraining, finetuning

def shadow_of(program: Program) -> ShadowProgram:
    """The shadow the loop trains: every skill its prior (touch 20 x 0.1 s, search 60 x 0.2 s), no adapter yet."""
    steps = {"move_linear_relative_contact": (TOUCH_STEPS, TOUCH_DT), "spiral_search_relative": (SEARCH_STEPS, SEARCH_DT)}
    skills = {f"{sub.name}/{s.name}": ShadowSkill(s.type, *steps.get(s.type, (TOUCH_STEPS, TOUCH_DT)))
              for sub, s in program.skills()}
    return ShadowProgram(program, skills)


def _dataset(runs: Sequence[Execution], shadow: ShadowProgram) -> ProgramDataset:
    """Executions as the shadow's training data (through an ``nrp-trajectories/1`` file, as on disk)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = save_executions(Path(tmp) / "runs.npz", runs, program=shadow.program.to_json())
        data = ProgramDataset.from_batch(load_trajectories(path), shadow)
    goal = np.array([task_success(runs[e]) for e in data.meta["executions"]], bool)
    data.success = goal                           # the task's success, on every step (program-level tokens)
    data.trajectories[:, :, SUCCESS] = torch.as_tensor(goal, dtype=data.trajectories.dtype)[:, None]
    return data


def pretrain(source: Sequence[Execution] | str | Path, program: Program, models: str | Path,
             config: TrainConfig = TrainConfig(hidden=64, layers=2, stride=5, epochs=40, lr=2e-3),
             held_out: float = 0.1, seed: int = 0) -> dict[str, Any]:
    """Pretrain the program adapter of :func:`shadow_of` (``program``) on the source dataset
    ``source`` (executions, or a file of :func:`nrp.shadow.collect.save_executions`) into the
    folder ``models`` (``<program>._program.adapter.pt``); returns the held-out metrics."""
    runs = load_executions(source, program) if isinstance(source, (str, Path)) else list(source)
    if len(runs) < 4:
        raise InputError(str(source) if isinstance(source, (str, Path)) else "source",
                         f"{len(runs)} executions: pretraining needs at least 4")
    shadow = shadow_of(program)
    data = _dataset(runs, shadow)
    train, test = data.split(held_out, seed=seed) if held_out else (data, None)
    t0 = time.perf_counter()
    adaptation, losses = train_adapter(shadow, train, PROGRAM, TrainConfig(**{**asdict(config), "seed": seed}))
    shadow.set_adapter(PROGRAM, adaptation)
    ev = evaluate_adapter(shadow, test) if test is not None and len(test) else {}
    shadow.save_adapter(models, PROGRAM, executions=len(train), train=asdict(config), evaluation=ev,
                        start=data.start.mean(dim=0).tolist(), seconds=time.perf_counter() - t0)
    return {"executions": len(train), "held_out": ev, "final_loss": losses[-1], "seconds": time.perf_counter() - t0}


def finetune(pretrained: ShadowProgram, runs: Sequence[Execution],
             config: TrainConfig = TrainConfig(lr=1e-3, epochs=30)) -> tuple[ShadowProgram, list[float]]:
    """A new shadow whose program adapter is the pretrained one finetuned on ``runs`` (the
    pretrained shadow is left as it was)."""
    if PROGRAM not in pretrained.adapters:
        raise ValueError(f"the shadow of {pretrained.program.name!r} has no pretrained program adapter")
    data = _dataset(runs, pretrained)
    tuned, losses = finetune_adapter(pretrained, data, pretrained.adapters[PROGRAM], PROGRAM, config)
    shadow = ShadowProgram(pretrained.program, {k: pretrained.skill(k) for k in pretrained.keys}, {PROGRAM: tuned})
    shadow.start = pretrained.start
    return shadow, losses


# ------------------------------------------------------------------ the ring buffer

class RingBuffer:
    """The target dataset: the latest ``size`` executions, one ``nrp-trajectories/1`` file each in
    ``folder`` named by execution index; adding one beyond ``size`` deletes the oldest."""

    def __init__(self, folder: str | Path, size: int, program: Program) -> None:
        if size < 1:
            raise ValueError(f"ring buffer: size must be >= 1, got {size}")
        self.folder, self.size, self.program = Path(folder), int(size), program
        self.folder.mkdir(parents=True, exist_ok=True)

    def _files(self) -> list[Path]:
        return sorted(p for p in self.folder.glob("*.npz") if p.stem.isdigit())

    def __len__(self) -> int:
        return len(self._files())

    def indices(self) -> list[int]:
        """The execution indices held, oldest first."""
        return [int(p.stem) for p in self._files()]

    def add(self, index: int, run: Execution) -> None:
        """Keep execution ``index`` (written atomically), dropping the oldest beyond ``size``."""
        tmp = save_executions(self.folder / f"{index:08d}.part.npz", [run])
        tmp.replace(self.folder / f"{index:08d}.npz")
        for old in self._files()[:-self.size]:
            old.unlink()

    def executions(self) -> list[Execution]:
        """The executions held, oldest first."""
        return [load_executions(p, self.program)[0] for p in self._files()]


# ------------------------------------------------------------------ the loop

@dataclass
class LoopSettings:
    """How the loop learns and optimises.

    ``buffer`` the ring buffer's size; ``min_buffer`` executions before the first finetuning;
    ``refit_every`` executions between finetunings (1: after every execution, as in the seed);
    ``refit_on_failure`` also finetune and re-optimise right after a failed execution (off by
    default: in bench/lifelong.py's full run it did not lower the failure rate, 0.105 against
    0.102 over 3 seeds, for about twice the refits);
    ``refits`` how many refits at most (``None``: forever; 1 is "SPI optimised once");
    ``vary`` the parameters SPI may change (the others are frozen); ``scatter`` the exploration:
    each execution's parameters are the optimum plus Gaussian noise of that share of the box
    (0: none); ``objective`` SPI's; ``lr``, ``epochs`` of finetuning; ``iterations``,
    ``starts``, ``spi_lr`` of SPI -- by default a local step from the current optimum (one start,
    50 Adam steps of 1 % of the box: at most about half the box per refit), a trust region
    against the finetuned model's errors far from the data, which drove random starts into the
    box's corners; ``seed`` of the exploration and SPI's starts.
    """

    buffer: int = 64
    min_buffer: int = 32
    refit_every: int = 5
    refit_on_failure: bool = False
    refits: int | None = None
    vary: tuple[str, ...] = tuple(BOX)
    scatter: float = 0.03
    objective: str = "fail+0.02*cycle"
    lr: float = 1e-3
    epochs: int = 30
    iterations: int = 50
    starts: int = 1
    spi_lr: float = 0.01
    seed: int = 0

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LoopSettings:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"settings.{unknown[0]}", f"unknown setting (known: {', '.join(sorted(known))})")
        out = cls(**{k: (tuple(v) if k == "vary" else v) for k, v in data.items()})
        for name in ("buffer", "min_buffer", "refit_every", "epochs", "iterations", "starts"):
            if not isinstance(getattr(out, name), int) or getattr(out, name) < 1:
                raise InputError(f"settings.{name}", f"expected an integer >= 1, got {getattr(out, name)!r}")
        if not isinstance(out.refit_on_failure, bool):
            raise InputError("settings.refit_on_failure", f"expected true or false, got {out.refit_on_failure!r}")
        if out.min_buffer > out.buffer:
            raise InputError("settings.min_buffer", f"{out.min_buffer} exceeds the buffer size {out.buffer}")
        if not (0 <= out.scatter <= 0.5) or not out.lr > 0 or not out.spi_lr > 0:
            raise InputError("settings", "scatter must be in [0, 0.5], lr and spi_lr > 0")
        return out


@dataclass
class Record:
    """What the loop did at one execution."""

    index: int
    success: bool
    duration: float
    values: dict[str, Any]
    refit: dict[str, Any] = field(default_factory=dict)


class LifelongLoop:
    """The lifelong loop over a folder (module docs):

    ``settings.json`` (program, settings), ``pretrained/`` (the pretrained adapter), ``buffer/``
    (the ring buffer), ``state.json`` (executions so far, the current optimum, the log of
    refits), ``current/`` (the latest finetuned adapter). Every method leaves the folder
    consistent, so a restarted process continues where the last stopped (:meth:`open`).
    """

    def __init__(self, folder: Path, program: Program, settings: LoopSettings, state: dict[str, Any]) -> None:
        self.folder, self.program, self.settings, self.state = folder, program, settings, state
        self.buffer = RingBuffer(folder / "buffer", settings.buffer, program)
        self.layout = ParamLayout.of(program)
        unknown = [p for p in settings.vary if p not in self.layout.slices]
        if unknown:
            raise InputError(f"settings.vary {unknown[0]}", f"no numeric parameter of {program.name!r}")
        self._pretrained: ShadowProgram | None = None

    # -- creation and persistence

    @classmethod
    def create(cls, folder: str | Path, program: Program, pretrained: str | Path,
               settings: LoopSettings = LoopSettings()) -> LifelongLoop:
        """A new loop in ``folder`` (which must not hold one) from the pretrained models folder ``pretrained``."""
        folder = Path(folder)
        if (folder / "settings.json").exists():
            raise InputError(str(folder), "holds a lifelong loop already (open it, or use another folder)")
        shadow = shadow_of(program)
        source = shadow.adapter_path(pretrained)
        if not source.is_file():
            raise InputError(str(pretrained), f"no pretrained adapter {source.name} (nrp lifelong pretrain)")
        shadow.load_adapter(source)                        # checks that it fits the program
        (folder / "pretrained").mkdir(parents=True, exist_ok=True)
        shutil.copy(source, folder / "pretrained" / source.name)
        values = {p: _plain(program.parameters()[p].value) for p in settings.vary}
        loop = cls(folder, program, settings, {"executions": 0, "values": values, "refits": [], "last_refit": None})
        (folder / "settings.json").write_text(json.dumps({"program": program.to_json(),
                                                          "settings": _plain(asdict(settings))}, indent=1))
        loop._save()
        return loop

    @classmethod
    def open(cls, folder: str | Path) -> LifelongLoop:
        """The loop saved in ``folder``."""
        folder = Path(folder)
        try:
            saved = json.loads((folder / "settings.json").read_text(encoding="utf-8"))
            state = json.loads((folder / "state.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputError(str(folder), "holds no lifelong loop (nrp lifelong start)") from None
        return cls(folder, Program.from_json(saved["program"]), LoopSettings.from_json(saved["settings"]), state)

    def _save(self) -> None:
        tmp = self.folder / "state.json.part"
        tmp.write_text(json.dumps(self.state, indent=1))
        tmp.replace(self.folder / "state.json")

    # -- the loop

    @property
    def values(self) -> dict[str, Any]:
        """The current optimum (the varied parameters)."""
        return {k: tuple(v) if isinstance(v, list) else v for k, v in self.state["values"].items()}

    @property
    def executions(self) -> int:
        return int(self.state["executions"])

    def program_now(self) -> Program:
        """The program with the current optimum."""
        return self.program.with_values(self.values)

    def next_values(self) -> dict[str, Any]:
        """The parameters of the next execution: the optimum, scattered for exploration after
        the first refit (seeded by the loop's seed and the execution index, so reproducible)."""
        values = self.values
        if not self.settings.scatter or not self.state["refits"]:
            return values
        rng = np.random.default_rng([self.settings.seed, self.executions])
        x = self.layout.values(self.program.with_values(values))
        lo, hi = self._bounds()
        free = (hi > lo) & self.layout.mask(list(self.settings.vary))
        x = np.where(free, np.clip(x + rng.normal(0, self.settings.scatter, len(x)) * (hi - lo), lo, hi), x)
        scattered = self.layout.write_back(self.program, self.layout.project(x), only=free)
        return {p: scattered.parameters()[p].value for p in self.settings.vary}

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pretrained().bounds()

    def pretrained(self) -> ShadowProgram:
        """The pretrained shadow (loaded once)."""
        if self._pretrained is None:
            self._pretrained = ShadowProgram.build(self.program, self.folder / "pretrained")
        return self._pretrained

    def due(self) -> bool:
        """Whether the next :meth:`record` finetunes and re-optimises whatever its outcome (with
        ``refit_on_failure`` a failed execution also does)."""
        if not self._may_refit():
            return False
        last = self.state["last_refit"]
        return last is None or self.executions - last >= self.settings.refit_every

    def _may_refit(self) -> bool:
        s = self.settings
        return len(self.buffer) >= s.min_buffer and (s.refits is None or len(self.state["refits"]) < s.refits)

    def record(self, run: Execution) -> Record:
        """Add execution ``run`` (of the program with :meth:`next_values`' parameters) to the
        buffer; finetune and re-optimise when :meth:`due`. Returns what was done."""
        index = self.executions
        self.buffer.add(index, run)
        self.state["executions"] = index + 1
        self._save()
        rec = Record(index, task_success(run), run.duration, dict(run.values))
        if self.due() or (self.settings.refit_on_failure and not rec.success and self._may_refit()):
            rec.refit = self.refit()
        return rec

    def refit(self) -> dict[str, Any]:
        """Finetune the pretrained model on the buffer, re-optimise with SPI; saves the new optimum."""
        s = self.settings
        t0 = time.perf_counter()
        runs = self.buffer.executions()
        shadow, losses = finetune(self.pretrained(), runs, TrainConfig(**{**asdict(TrainConfig()),
                                                                        **_ADAPTER, "lr": s.lr, "epochs": s.epochs,
                                                                        "seed": s.seed}))
        t1 = time.perf_counter()
        frozen = [p for p in self.layout.paths if p not in s.vary]
        result = optimize(self.program_now(), s.objective, shadow=shadow, iterations=s.iterations, starts=s.starts,
                          freeze=frozen, lr=s.spi_lr, seed=s.seed + self.executions)
        values = {p: _plain(result.program.parameters()[p].value) for p in s.vary}
        shadow.save_adapter(self.folder / "current", PROGRAM, finetuned_on=self.buffer.indices())
        info = {"at": self.executions, "buffer": len(runs), "finetune_seconds": t1 - t0,
                "spi_seconds": time.perf_counter() - t1, "loss": [losses[0], losses[-1]] if losses else [],
                "predicted": [result.initial, result.final], "values": values}
        self.state["values"] = values
        self.state["last_refit"] = self.executions
        self.state["refits"].append(info)
        self._save()
        return info

    def status(self) -> dict[str, Any]:
        """A JSON-able summary: executions, buffer, current parameters, the last refit."""
        return {"executions": self.executions, "buffer": {"size": self.settings.buffer, "held": len(self.buffer)},
                "values": self.state["values"], "next_values": _plain(self.next_values()),
                "refits": len(self.state["refits"]),
                "last_refit": self.state["refits"][-1] if self.state["refits"] else None,
                "due": self.due(), "settings": _plain(asdict(self.settings)), "program": self.program.name}


#: The pretrained adapter's architecture (pretrain's default config), which finetuning keeps.
_ADAPTER = {"hidden": 64, "layers": 2, "stride": 5}


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def execution_from_json(data: Any, program: Program, where: str = "execution") -> Execution:
    """An execution posted as JSON (from a robot or the simulator): ``{"values": {path: value},
    "skills": [{"skill", "name", "success", "duration", "params", "trajectory": [[22 numbers]...],
    "reason"}]}``, one entry per skill that ran, in order. InputError naming the place otherwise."""
    if not isinstance(data, Mapping):
        raise InputError(where, f"expected an object, got {type(data).__name__}")
    skills = data.get("skills")
    if not isinstance(skills, list) or not skills:
        raise InputError(f"{where}.skills", "expected a non-empty list of skill results")
    keys = [(s.type, s.name) for _, s in program.skills()]
    if len(skills) > len(keys):
        raise InputError(f"{where}.skills", f"{len(skills)} skill results, program {program.name!r} has {len(keys)} skills")
    results = []
    for i, (item, (stype, sname)) in enumerate(zip(skills, keys)):
        at = f"{where}.skills[{i}]"
        if not isinstance(item, Mapping):
            raise InputError(at, "expected an object")
        if item.get("skill", stype) != stype or item.get("name", sname) != sname:
            raise InputError(at, f"expected skill {stype} {sname!r}, got {item.get('skill')} {item.get('name')!r}")
        try:
            traj = np.asarray(item["trajectory"], float)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{at}.trajectory", "expected rows of 22 numbers") from None
        if traj.ndim != 2 or traj.shape[1] != 22 or len(traj) < 1 or not np.all(np.isfinite(traj)):
            raise InputError(f"{at}.trajectory", f"expected rows of 22 finite numbers, got shape {traj.shape}")
        success, duration = item.get("success"), item.get("duration")
        if not isinstance(success, bool):
            raise InputError(f"{at}.success", "expected true or false")
        if not isinstance(duration, (int, float)) or isinstance(duration, bool) or not duration >= 0:
            raise InputError(f"{at}.duration", "expected seconds >= 0")
        params = item.get("params", {})
        if not isinstance(params, Mapping):
            raise InputError(f"{at}.params", "expected an object")
        results.append(SkillResult(success, str(item.get("reason", "")), float(duration), traj, stype, sname,
                                   dict(params)))
    values = data.get("values", {})
    if not isinstance(values, Mapping):
        raise InputError(f"{where}.values", "expected an object of parameter values")
    bad = [k for k in values if k not in ParamLayout.of(program).slices]
    if bad:
        raise InputError(f"{where}.values.{bad[0]}", f"no numeric parameter of {program.name!r}")
    complete = len(results) == len(keys)
    return Execution({k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}, np.zeros(2), results,
                     complete=complete)


def execution_to_json(run: Execution) -> dict[str, Any]:
    """The JSON form :func:`execution_from_json` reads (e.g. to post a simulated execution to the service)."""
    return {"values": _plain(dict(run.values)),
            "skills": [{"skill": r.skill, "name": r.name, "success": bool(r.success), "duration": float(r.duration),
                        "reason": r.reason, "params": _plain(dict(r.params)),
                        "trajectory": np.asarray(r.trajectory, float).tolist()} for r in run.results]}


def run_loop(loop: LifelongLoop, execute: Callable[[Program, int], Execution], n: int,
             log: Callable[[str], None] | None = None) -> list[Record]:
    """``n`` more executions of ``loop`` (``execute(program, index)`` runs one), recorded as they finish."""
    records = []
    for _ in range(n):
        values = loop.next_values()
        run = execute(loop.program.with_values(values), loop.executions)
        run.values = values
        rec = loop.record(run)
        records.append(rec)
        if log is not None and rec.refit:
            log(f"execution {rec.index}: refit on {rec.refit['buffer']} executions "
                f"({rec.refit['finetune_seconds']:.1f} + {rec.refit['spi_seconds']:.1f} s), predicted "
                f"{rec.refit['predicted'][0]:.3f} -> {rec.refit['predicted'][1]:.3f}")
    return records


__all__ += ["Record", "execution_to_json", "run_loop"]
