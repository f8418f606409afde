"""Shadow programs: the differentiable twin of a source program (seed 2.4.4, Listing 2.4).

:meth:`ShadowProgram.build` walks a :class:`synth.program.Program` and gives every skill its
shadow skill: a trained checkpoint from the ``models`` folder if there is one
(``<subprogram>.<skill>.pt`` for that very skill, else ``<skill_type>.pt``), else the prior
alone. Parameters map both ways by name through :class:`shadow.params.ParamLayout`. The
forward pass runs the skills in order, each starting at the last state of the previous one,
concatenates their trajectories along time, and applies the optional adapters of the
subprograms and of the whole program to the concatenations::

    from shadow.program import ShadowProgram
    shadow = ShadowProgram.build(program, models="out/models")
    x = torch.as_tensor(shadow.layout.values(program))[None]       # (1, P)
    theta = shadow(x, shadow.start_state()[None])                  # (1, L, 22), L = sum of the skills' steps
    shadow.segments                                                # [("peg/touch", slice(0, 40)), ...]
    shadow.step_dt                                                 # (L,) seconds per step

The default ``models`` folder is ``$NRP_SHADOW_MODELS`` or ``~/.cache/nrp/shadow``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from torch import Tensor, nn

from shadow.adapters import Adaptation
from shadow.params import ParamLayout
from shadow.skills import ShadowSkill
from shadow.tensors import WIDTH
from synth.program import Program

__all__ = ["DEFAULT_DT", "DEFAULT_STEPS", "ShadowProgram", "default_models_dir"]

DEFAULT_STEPS = 100       # steps and dt of a skill without a checkpoint (its prior alone)
DEFAULT_DT = 0.1


def default_models_dir() -> Path:
    """``$NRP_SHADOW_MODELS`` if set, else ``~/.cache/nrp/shadow``."""
    env = os.environ.get("NRP_SHADOW_MODELS")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nrp" / "shadow"


def _checkpoint(models: Path | None, sub: str, skill: str, skill_type: str) -> Path | None:
    if models is None:
        return None
    for name in (f"{sub}.{skill}.pt", f"{skill_type}.pt"):
        if (models / name).is_file():
            return models / name
    return None


class ShadowProgram(nn.Module):
    """The shadow of ``program`` (module docs).

    Args:
        program: the source program.
        skills: the shadow skill of every ``"subprogram/skill"``.
        adapters: optional :class:`shadow.adapters.Adaptation` s by subprogram name, and ``""``
            for the whole program; their inputs are the subprogram's (program's) flat inputs.
    """

    def __init__(self, program: Program, skills: Mapping[str, ShadowSkill],
                 adapters: Mapping[str, Adaptation] | None = None) -> None:
        super().__init__()
        self.program = program
        self.layout = ParamLayout.of(program)
        keys = [f"{sub.name}/{skill.name}" for sub, skill in program.skills()]
        missing = [k for k in keys if k not in skills]
        if missing:
            raise ValueError(f"no shadow skill for {', '.join(missing)}")
        for (sub, skill) in program.skills():
            shadow = skills[f"{sub.name}/{skill.name}"]
            if shadow.skill_type != skill.type:
                raise ValueError(f"{sub.name}/{skill.name}: a {skill.type} cannot have a {shadow.skill_type} shadow")
        self.skills = nn.ModuleDict({k.replace("/", "__"): skills[k] for k in keys})
        self.keys = keys
        self.adapters = nn.ModuleDict({(k or "_program"): a for k, a in (adapters or {}).items()})
        unknown = [k for k in (adapters or {}) if k and k not in {sub.name for sub in program.subprograms}]
        if unknown:
            raise ValueError(f"adapters for unknown subprograms: {', '.join(unknown)}")
        self._columns = {k: self._skill_columns(k) for k in keys}
        segments, dts, at = [], [], 0
        for k in keys:
            s = self.skill(k)
            segments.append((k, slice(at, at + s.steps)))
            dts += [s.dt] * s.steps
            at += s.steps
        self.segments: list[tuple[str, slice]] = segments
        self.step_dt = torch.tensor(dts)

    @classmethod
    def build(cls, program: Program, models: str | Path | None = None, *, steps: int = DEFAULT_STEPS,
              dt: float = DEFAULT_DT, planner=None) -> ShadowProgram:
        """The shadow of ``program`` with the checkpoints in ``models`` (module docs); skills
        without one get their prior alone over ``steps`` steps of ``dt`` seconds. With a
        :class:`shadow.planner.Planner`, every ``move_to_point`` has the planner as its prior
        (:func:`shadow.planned_motion.planned_prior`): collision-free planned motions."""
        planned = None
        if planner is not None:
            from shadow.planned_motion import planned_prior

            planned = planned_prior(planner)
        folder = None if models is None else Path(models).expanduser()
        if folder is not None and not folder.is_dir():
            raise ValueError(f"shadow models: {folder} is not a folder")
        skills = {}
        for sub, skill in program.skills():
            path = _checkpoint(folder, sub.name, skill.name, skill.type)
            shadow = ShadowSkill.load(path) if path else ShadowSkill(skill.type, steps, dt)
            if planned is not None and skill.type == "move_to_point":
                shadow.prior_fn = planned
            skills[f"{sub.name}/{skill.name}"] = shadow
        return cls(program, skills)

    def skill(self, key: str) -> ShadowSkill:
        """The shadow skill of ``"subprogram/skill"``."""
        return self.skills[key.replace("/", "__")]

    def _skill_columns(self, key: str) -> list[int]:
        cols: list[int] = []
        for path in self.layout.paths:
            if self.layout.skill_of[path] == key:
                cols += list(range(self.layout.slices[path].start, self.layout.slices[path].stop))
        return cols

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(P,) the box SPI keeps the inputs in: the declared domains, narrowed to the data
        domain of each trained shadow skill (its model is valid only there)."""
        lo, hi = self.layout.lower.copy(), self.layout.upper.copy()
        for key in self.keys:
            s, cols = self.skill(key), self._columns[key]
            lo[cols] = np.maximum(lo[cols], s.domain[0])
            hi[cols] = np.minimum(hi[cols], s.domain[1])
        return lo, np.maximum(hi, lo)

    def start_state(self) -> Tensor:
        """(22,) the start state of the first skill with a trained one (its data's mean)."""
        for key in self.keys:
            if self.skill(key).start is not None:
                return torch.as_tensor(self.skill(key).start, dtype=torch.float32)
        raise ValueError("no shadow skill of this program knows a start state: pass one "
                         "(a (22,) row, see shadow.tensors)")

    def forward(self, x: Tensor, start: Tensor) -> Tensor:
        """Program inputs (B, P) and start states (B, 22) -> the posterior trajectory (B, L, 22)."""
        return self.forward_with_priors(x, start)[0]

    def forward_with_priors(self, x: Tensor, start: Tensor) -> tuple[Tensor, Tensor]:
        """The posterior (B, L, 22) and the concatenated skill priors (B, L, 22) (each skill's
        prior from where the posterior of the one before ended)."""
        if x.ndim != 2 or x.shape[1] != self.layout.size:
            raise ValueError(f"program inputs must be (B, {self.layout.size}), got {tuple(x.shape)}")
        if start.ndim != 2 or start.shape != (x.shape[0], WIDTH):
            raise ValueError(f"start states must be ({x.shape[0]}, {WIDTH}), got {tuple(start.shape)}")
        state, parts, priors = start, [], []
        for sub in self.program.subprograms:
            pieces = []
            for skill in sub.skills:
                key = f"{sub.name}/{skill.name}"
                shadow, inputs = self.skill(key), x[:, self._columns[key]]
                prior = shadow.prior(inputs, state)
                theta = prior if shadow.adaptation is None else shadow.adaptation(inputs, prior)
                state = theta[:, -1]
                pieces.append(theta)
                priors.append(prior)
            if not pieces:
                continue
            theta_sub = torch.cat(pieces, dim=1)
            if sub.name in self.adapters:
                cols = sum((self._columns[f"{sub.name}/{s.name}"] for s in sub.skills), [])
                theta_sub = self.adapters[sub.name](x[:, cols], theta_sub)
                state = theta_sub[:, -1]
            parts.append(theta_sub)
        theta = torch.cat(parts, dim=1)
        if "_program" in self.adapters:
            theta = self.adapters["_program"](x, theta)
        return theta, torch.cat(priors, dim=1)
