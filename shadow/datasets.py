"""Training data of shadow skills and programs, read from executions on disk as tensors.

:class:`SkillDataset` reads the executions of one skill from an ``nrp-trajectories/1`` file
(:mod:`nrp.shadow.collect`) as tensors: inputs ``x`` (N, P), start states (N, 22) and
trajectories (N, L, 22) (:mod:`nrp.shadow.tensors`). :class:`ProgramDataset` reads whole
executions for a :class:`nrp.shadow.program.ShadowProgram`, the training data of its
program-level adapter (:func:`nrp.shadow.train.train_adapter`): inputs in the program's layout
(N, P), start states (N, 22) and the executions' trajectories (N, L, 22) on the shadow's
steps, with the success token of the whole execution on every step::

    from nrp.shadow.datasets import ProgramDataset
    from nrp.shadow.program import ShadowProgram
    shadow = ShadowProgram.build(program, "out/models")
    data = ProgramDataset.load("out/spiral.npz", shadow)      # data.trajectories: (N, L, 22)
    data.ran[:3]                                               # (N, K) bool: which skills ran
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch

from nrp.formats.program import Program
from nrp.formats.skill_types import SKILL_TYPES
from nrp.formats.trajectories import TrajectoryBatch, load_trajectories
from nrp.shadow.params import ParamLayout, skill_params
from nrp.shadow.tensors import EOS, SUCCESS, pad

if TYPE_CHECKING:
    from nrp.shadow.program import ShadowProgram

__all__ = ["ProgramDataset", "SkillDataset", "data_hash", "split_indices"]


def data_hash(batch: TrajectoryBatch) -> str:
    """sha256 (hex, 16 digits) of a trajectory file's arrays and parameters."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(batch.trajectories).tobytes())
    h.update(np.ascontiguousarray(batch.lengths).tobytes())
    h.update(json.dumps(batch.params, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _vector(skill_type: str, params: Mapping[str, Any]) -> list[float]:
    spec = SKILL_TYPES[skill_type].params
    out: list[float] = []
    for name, size in skill_params(skill_type):
        value = params[name] if name in params else spec[name].default
        out += [float(v) for v in value] if size > 1 else [float(value)]
    return out


class _Executions:
    """What :class:`SkillDataset` and :class:`ProgramDataset` share: N executions with inputs
    ``x`` (N, P) and trajectories (N, L, 22)."""

    x: torch.Tensor
    trajectories: torch.Tensor

    def __len__(self) -> int:
        return len(self.x)

    @property
    def steps(self) -> int:
        """L."""
        return self.trajectories.shape[1]


@dataclass
class SkillDataset(_Executions):
    """The executions of one skill: ``x`` (N, P), ``start`` (N, 22), ``trajectories`` (N, L, 22).

    ``success`` (N,) bool, ``durations`` (N,) s; ``dt`` seconds per step (``stride`` rows of the
    recording at ``rate`` Hz); ``source`` the data hash of the file it came from.
    """

    skill_type: str
    x: torch.Tensor
    start: torch.Tensor
    trajectories: torch.Tensor
    success: np.ndarray
    durations: np.ndarray
    dt: float
    stride: int
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_batch(cls, batch: TrajectoryBatch, skill: str, steps: int, stride: int = 5,
                   source: str = "") -> SkillDataset:
        """The results of ``skill`` (a skill type, a skill name, or -- in data with per-row
        ``paths``, as executions in a scene have -- a ``subprogram/skill``) in ``batch``, padded or
        cut to ``steps`` steps of ``stride`` recorded rows."""
        paths = batch.meta.get("paths")
        if "/" in skill and paths is not None and len(paths) == len(batch):
            picked = [i for i in range(len(batch)) if paths[i] == skill]        # "subprogram/skill"
        else:
            picked = [i for i in range(len(batch)) if skill in (batch.skill_types[i], batch.skill_names[i])]
        if not picked:
            raise ValueError(f"no executions of {skill!r} in the data (skills: "
                             f"{', '.join(sorted(set(batch.skill_types) | set(batch.skill_names)))})")
        types = {batch.skill_types[i] for i in picked}
        if len(types) > 1:
            raise ValueError(f"{skill!r} names several skill types in the data: {', '.join(sorted(types))}")
        skill_type = types.pop()
        trajectories = [batch.trajectory(i) for i in picked]
        x = torch.tensor([_vector(skill_type, batch.params[i]) for i in picked], dtype=torch.float32)
        start = torch.tensor(np.array([t[0] for t in trajectories]), dtype=torch.float32)
        return cls(skill_type, x, start, pad(trajectories, steps, stride), np.asarray(batch.success)[picked],
                   np.asarray(batch.durations)[picked], stride / batch.rate, stride, source,
                   {"indices": picked, "rate": batch.rate})

    @classmethod
    def load(cls, path: str | Path, skill: str, steps: int, stride: int = 5) -> SkillDataset:
        """:meth:`from_batch` of the file ``path`` (:func:`save_executions`)."""
        batch = load_trajectories(path)
        return cls.from_batch(batch, skill, steps, stride, data_hash(batch))

    @classmethod
    def concat(cls, parts: Sequence[SkillDataset]) -> SkillDataset:
        """The executions of ``parts`` (one skill type, steps and stride) in one dataset."""
        first = parts[0]
        if any((p.skill_type, p.steps, p.stride, p.dt) != (first.skill_type, first.steps, first.stride, first.dt)
               for p in parts):
            raise ValueError("concat: the datasets differ in skill type, steps, stride or dt")
        return cls(first.skill_type, torch.cat([p.x for p in parts]), torch.cat([p.start for p in parts]),
                   torch.cat([p.trajectories for p in parts]), np.concatenate([p.success for p in parts]),
                   np.concatenate([p.durations for p in parts]), first.dt, first.stride,
                   "+".join(p.source for p in parts), dict(first.meta))

    def subset(self, index: np.ndarray | Sequence[int]) -> SkillDataset:
        """The executions at ``index``."""
        i = torch.as_tensor(np.asarray(index), dtype=torch.long)
        n = np.asarray(index)
        return SkillDataset(self.skill_type, self.x[i], self.start[i], self.trajectories[i], self.success[n],
                            self.durations[n], self.dt, self.stride, self.source, dict(self.meta))

    def split(self, held_out: float = 0.2, seed: int = 0) -> tuple[SkillDataset, SkillDataset]:
        """``(train, held-out)``, a random split with ``held_out`` of the executions in the second."""
        train, test = split_indices(len(self), held_out, seed)
        return self.subset(train), self.subset(test)


def _base_values(batch: TrajectoryBatch, shadow: ShadowProgram) -> np.ndarray:
    """(P,) the values of the program the data was collected with (meta ``program``, written by
    ``nrp shadow collect``) if it has the shadow's layout, else those of the shadow's program."""
    try:
        collected = Program.from_json(batch.meta["program"])
        layout = ParamLayout.of(collected)
        if layout.paths == shadow.layout.paths:
            return layout.values(collected)
    except (KeyError, TypeError, ValueError):
        pass
    return shadow.layout.values(shadow.program)


def split_indices(n: int, held_out: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted indices ``(train, held-out)`` of a random split of ``n`` with ``held_out`` in the second:
    the split of :meth:`SkillDataset.split` and :meth:`ProgramDataset.split`.

    >>> [i.tolist() for i in split_indices(5, 0.4, 0)]
    [[0, 1, 3], [2, 4]]
    """
    order = np.random.default_rng(seed).permutation(n)
    k = int(round(n * held_out))
    return np.sort(order[k:]), np.sort(order[:k])


@dataclass
class ProgramDataset(_Executions):
    """Whole executions of a program on its shadow's steps (module docs).

    ``x`` (N, P) the inputs in the program's :class:`nrp.shadow.params.ParamLayout`: the program's
    values, with each execution's varied values and its skills' recorded parameters filled in;
    ``start`` (N, 22) the first state of the first skill; ``trajectories`` (N, L, 22), L the sum
    of the shadow skills' steps: each executed skill's recording padded or cut to its shadow
    skill's steps (its rows subsampled to the skill's ``dt``, as :class:`SkillDataset` does), a
    skill that never ran (the program stops after a failing one) the last state before it
    repeated with EOS 1, and the success token of every step the execution's success (program-level
    semantics, seed 2.4.4.4); ``success`` (N,) bool, every skill ran and succeeded (and, for
    executions in a scene, meta ``task_success``, the goal held); ``ran`` (N, K)
    bool, which of the K skills ran; ``durations`` (N,) s of the executed skills; ``step_dt`` (L,) s;
    ``segments`` the shadow's ``("subprogram/skill", slice of L)``; ``source`` the data hash of the file.
    """

    program: str
    x: torch.Tensor
    start: torch.Tensor
    trajectories: torch.Tensor
    success: np.ndarray
    ran: np.ndarray
    durations: np.ndarray
    step_dt: torch.Tensor
    segments: list[tuple[str, slice]]
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_batch(cls, batch: TrajectoryBatch, shadow: ShadowProgram, source: str = "") -> ProgramDataset:
        """The executions in ``batch`` (a :func:`save_executions` file) of ``shadow``'s program; a
        ValueError naming what does not fit (no execution index, other skills, a ``dt`` that is
        not a whole number of recorded rows)."""
        name = shadow.program.name
        if "execution" not in batch.meta or len(batch.meta["execution"]) != len(batch):
            raise ValueError(f"the data has no execution index per row (meta 'execution'): not a file of "
                             f"save_executions / nrp shadow collect, cannot read whole executions of {name!r}")
        if not len(batch):
            raise ValueError(f"the data holds no executions of {name!r}")
        keys = list(shadow.keys)
        skills = {f"{sub.name}/{skill.name}": skill for sub, skill in shadow.program.skills()}
        strides = {}
        for key in keys:
            skill = shadow.skill(key)
            rows = skill.dt * batch.rate
            if abs(rows - round(rows)) > 1e-6 or round(rows) < 1:
                raise ValueError(f"{key}: its shadow skill's dt {skill.dt:g} s is not a whole number of the data's "
                                 f"{batch.rate:g} Hz rows")
            strides[key] = int(round(rows))
        runs: dict[int, list[int]] = {}
        for row, e in enumerate(batch.meta["execution"]):
            runs.setdefault(int(e), []).append(row)
        varied = batch.meta.get("values")
        task_success = batch.meta.get("task_success")
        base = _base_values(batch, shadow)
        xs, starts, trajectories, success, ran, durations, indices = [], [], [], [], [], [], []
        for e, rows in runs.items():
            if len(rows) > len(keys):
                raise ValueError(f"execution {e} has {len(rows)} skill results, program {name!r} only "
                                 f"{len(keys)} skills")
            x = base.copy()
            for path, value in (varied[e] if varied is not None and e < len(varied) else {}).items():
                if path in shadow.layout.slices:
                    x[shadow.layout.slices[path]] = np.ravel(np.asarray(value, float))
            for k, (key, row) in enumerate(zip(keys, rows)):
                skill = skills[key]
                if (batch.skill_types[row], batch.skill_names[row]) != (skill.type, skill.name):
                    raise ValueError(f"execution {e}, skill {k + 1}: the data has "
                                     f"{batch.skill_types[row]} {batch.skill_names[row]!r}, program {name!r} "
                                     f"{skill.type} {key!r} (data of another program?)")
                x[shadow.columns(key)] = _vector(skill.type, batch.params[row])
            ok = len(rows) == len(keys) and bool(np.all(np.asarray(batch.success)[rows]))
            if task_success is not None:        # executions in a scene: the goal must hold too
                ok = ok and bool(task_success[e])
            parts = []
            for k, key in enumerate(keys):
                steps = shadow.skill(key).steps
                if k < len(rows):
                    part = pad([batch.trajectory(rows[k])], steps, strides[key])[0]
                else:                            # never ran: the last state, ended
                    part = parts[-1][-1:].repeat(steps, 1)
                    part[:, EOS] = 1.0
                parts.append(part)
            theta = torch.cat(parts)
            theta[:, SUCCESS] = float(ok)
            xs.append(x)
            starts.append(batch.trajectory(rows[0])[0])
            trajectories.append(theta)
            success.append(ok)
            ran.append([k < len(rows) for k in range(len(keys))])
            durations.append(float(np.asarray(batch.durations)[rows].sum()))
            indices.append(e)
        return cls(name, torch.tensor(np.array(xs), dtype=torch.float32),
                   torch.tensor(np.array(starts), dtype=torch.float32), torch.stack(trajectories),
                   np.array(success, bool), np.array(ran, bool), np.array(durations), shadow.step_dt.clone(),
                   list(shadow.segments), source, {"executions": indices, "rate": batch.rate, "strides": strides})

    @classmethod
    def load(cls, path: str | Path, shadow: ShadowProgram) -> ProgramDataset:
        """:meth:`from_batch` of the file ``path`` (:func:`save_executions`)."""
        batch = load_trajectories(path)
        try:
            return cls.from_batch(batch, shadow, data_hash(batch))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def subset(self, index: np.ndarray | Sequence[int]) -> ProgramDataset:
        """The executions at ``index``."""
        i = torch.as_tensor(np.asarray(index), dtype=torch.long)
        n = np.asarray(index, dtype=int)
        meta = dict(self.meta, executions=[self.meta["executions"][j] for j in n]) if "executions" in self.meta \
            else dict(self.meta)
        return ProgramDataset(self.program, self.x[i], self.start[i], self.trajectories[i], self.success[n],
                              self.ran[n], self.durations[n], self.step_dt, list(self.segments), self.source, meta)

    def split(self, held_out: float = 0.2, seed: int = 0) -> tuple[ProgramDataset, ProgramDataset]:
        """``(train, held-out)``, a random split with ``held_out`` of the executions in the second."""
        train, test = split_indices(len(self), held_out, seed)
        return self.subset(train), self.subset(test)
