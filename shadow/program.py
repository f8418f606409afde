"""Shadow programs: the differentiable twin of a source program (seed 2.4.4, Listing 2.4).

:meth:`ShadowProgram.build` walks a :class:`nrp.formats.program.Program` and gives every skill its
shadow skill: a trained checkpoint from the ``models`` folder if there is one
(``<subprogram>.<skill>.pt`` for that very skill, else ``<skill_type>.pt``), else the prior
alone. Parameters map both ways by name through :class:`nrp.shadow.params.ParamLayout`. The
forward pass runs the skills in order, each starting at the last state of the previous one,
concatenates their trajectories along time, and applies the optional adapters of the
subprograms and of the whole program to the concatenations::

    from nrp.shadow.program import ShadowProgram
    shadow = ShadowProgram.build(program, models="out/models")
    x = torch.as_tensor(shadow.layout.values(program))[None]       # (1, P)
    theta = shadow(x, shadow.start_state()[None])                  # (1, L, 22), L = sum of the skills' steps
    shadow.segments                                                # [("peg/touch", slice(0, 40)), ...]
    shadow.step_dt                                                 # (L,) seconds per step

Adapters (the seed's task-level adapters, 2.4.4.4) have a *scope*: ``"_program"`` for the whole
program, else a subprogram's name. The adapter of a scope reads the scope's inputs
(:meth:`ShadowProgram.columns`) and the concatenated posteriors of its parts
(:meth:`ShadowProgram.adapter_input`, (B, L_scope, 22)) and replaces the steps
:meth:`ShadowProgram.span` of the program's trajectory. :func:`nrp.shadow.train.train_adapter` trains
one; its checkpoint is ``<program>.<scope>.adapter.pt`` in the models folder (so one folder holds
the adapters of many programs), and :meth:`ShadowProgram.build` loads the program's ones that are
there (refusing one made for other skills, steps or inputs)::

    shadow.set_adapter("_program", adaptation)                     # from shadow.train.train_adapter
    shadow.save_adapter("out/models", "_program", data_hash=data.source)   # out/models/peg_search._program.adapter.pt
    ShadowProgram.build(program, "out/models").adapters            # ModuleDict(_program: Adaptation)

The default ``models`` folder is ``$NRP_SHADOW_MODELS`` or ``~/.cache/nrp/shadow``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from nrp.formats.program import Program
from nrp.shadow.adapters import Adaptation
from nrp.shadow.params import ParamLayout
from nrp.shadow.planned_motion import planned_prior
from nrp.shadow.skills import ShadowSkill, read_checkpoint
from nrp.shadow.tensors import WIDTH

__all__ = ["ADAPTER_FORMAT", "DEFAULT_DT", "DEFAULT_STEPS", "PROGRAM", "ShadowProgram", "default_models_dir"]

ADAPTER_FORMAT = "nrp-shadow-adapter/1"
PROGRAM = "_program"      # the scope of the whole program's adapter

DEFAULT_STEPS = 100       # steps and dt of a skill without a checkpoint (its prior alone)
DEFAULT_DT = 0.1


def default_models_dir() -> Path:
    """``$NRP_SHADOW_MODELS`` if set, else ``~/.cache/nrp/shadow``."""
    env = os.environ.get("NRP_SHADOW_MODELS")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nrp" / "shadow"


def _adapter_fit(models: Path, program: str) -> dict[str, tuple[int, float]]:
    """``{"subprogram/skill": (steps, dt)}`` the program adapter in ``models`` was trained over
    (empty without a readable one): a skill without a checkpoint gets these steps, so the
    shadow matches its adapter."""
    path = models / f"{program}.{PROGRAM}.adapter.pt"
    if not path.is_file():
        return {}
    try:
        ck = read_checkpoint(path, ADAPTER_FORMAT, "shadow-adapter")
        return {str(k): (int(steps), float(dt)) for k, _, steps, dt in ck["skills"]}
    except (ValueError, KeyError, TypeError):
        return {}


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
        adapters: optional :class:`nrp.shadow.adapters.Adaptation` s by scope: a subprogram name, or
            ``"_program"`` (also ``""``) for the whole program; their inputs are the scope's flat
            inputs (:meth:`columns`).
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
        unknown = [k for k in (adapters or {}) if k not in ("", PROGRAM, *(sub.name for sub in program.subprograms))]
        if unknown:
            raise ValueError(f"adapters for unknown subprograms: {', '.join(unknown)}")
        self.adapters = nn.ModuleDict({(k or PROGRAM): a for k, a in (adapters or {}).items()})
        self.start: np.ndarray | None = None     # the program's start state, if an adapter knows it
        self._columns = {k: self._skill_columns(k) for k in keys}
        segments, dts, at = [], [], 0
        for k in keys:
            s = self.skill(k)
            segments.append((k, slice(at, at + s.steps)))
            dts += [s.dt] * s.steps
            at += s.steps
        self.segments: list[tuple[str, slice]] = segments
        self.step_dt = torch.tensor(dts)
        for scope, adaptation in list(self.adapters.items()):
            self._check_adapter(scope, adaptation)

    @classmethod
    def build(cls, program: Program, models: str | Path | None = None, *, steps: int = DEFAULT_STEPS,
              dt: float = DEFAULT_DT, planner=None, skip_adapters: Sequence[str] = ()) -> ShadowProgram:
        """The shadow of ``program`` with the checkpoints in ``models`` (module docs); skills
        without one get their prior alone over ``steps`` steps of ``dt`` seconds. With a
        :class:`nrp.shadow.planner.Planner`, every ``move_to_point`` has the planner as its prior
        (:func:`nrp.shadow.planned_motion.planned_prior`): collision-free planned motions.

        The adapters ``<program>.<scope>.adapter.pt`` in ``models`` are loaded (:meth:`load_adapter`: a
        ValueError if one does not fit), but those of the scopes ``skip_adapters`` (e.g. the
        one about to be trained again). A skill without a checkpoint gets the steps and ``dt``
        the program adapter there was trained over (so ``steps`` and ``dt`` matter only without one)."""
        planned = None
        if planner is not None:

            planned = planned_prior(planner)
        folder = None if models is None else Path(models).expanduser()
        if folder is not None and not folder.is_dir():
            raise ValueError(f"shadow models: {folder} is not a folder")
        fitted = {} if folder is None or PROGRAM in skip_adapters else _adapter_fit(folder, program.name)
        skills = {}
        for sub, skill in program.skills():
            path = _checkpoint(folder, sub.name, skill.name, skill.type)
            key = f"{sub.name}/{skill.name}"
            shadow = ShadowSkill.load(path) if path else ShadowSkill(skill.type, *fitted.get(key, (steps, dt)))
            if planned is not None and skill.type == "move_to_point":
                shadow.prior_fn = planned
            skills[key] = shadow
        built = cls(program, skills)
        for scope in built.scopes():
            path = None if folder is None else built.adapter_path(folder, scope)
            if path is not None and scope not in skip_adapters and path.is_file():
                built.load_adapter(path, scope)
        return built

    def skill(self, key: str) -> ShadowSkill:
        """The shadow skill of ``"subprogram/skill"``."""
        return self.skills[key.replace("/", "__")]

    def _skill_columns(self, key: str) -> list[int]:
        cols: list[int] = []
        for path in self.layout.paths:
            if self.layout.skill_of[path] == key:
                cols += list(range(self.layout.slices[path].start, self.layout.slices[path].stop))
        return cols

    # ------------------------------------------------------------------ scopes and adapters

    def scopes(self) -> list[str]:
        """The scopes an adapter can have: ``"_program"`` and the subprograms with skills."""
        return [PROGRAM] + [sub.name for sub in self.program.subprograms if sub.skills]

    def check_scope(self, scope: str) -> str:
        """``scope`` (``""`` read as ``"_program"``) if it is one of :meth:`scopes`, else a ValueError."""
        scope = scope or PROGRAM
        if scope not in self.scopes():
            raise ValueError(f"no adapter scope {scope!r} in program {self.program.name!r} "
                             f"(scopes: {', '.join(self.scopes())})")
        return scope

    def _keys(self, scope: str) -> list[str]:
        """The ``"subprogram/skill"`` keys of the skills in ``scope``."""
        scope = self.check_scope(scope)
        return list(self.keys) if scope == PROGRAM else [k for k in self.keys if k.split("/")[0] == scope]

    def columns(self, scope: str) -> list[int]:
        """The columns of the flat inputs (P,) that the adapter of ``scope`` reads (all for the
        program, a subprogram's skills' inputs in execution order), or those of a skill
        ``"subprogram/skill"``."""
        if scope in self._columns:
            return list(self._columns[scope])
        if self.check_scope(scope) == PROGRAM:
            return list(range(self.layout.size))
        return sum((self._columns[k] for k in self._keys(scope)), [])

    def span(self, scope: str) -> slice:
        """The steps (a slice of L) of ``scope`` (``"_program"``, a subprogram) or of a skill
        ``"subprogram/skill"`` in the program's trajectory (B, L, 22)."""
        parts = dict(self.segments)
        if scope in parts:
            return parts[scope]
        keys = self._keys(scope)
        return slice(parts[keys[0]].start, parts[keys[-1]].stop)

    def adapter_input(self, x: Tensor, start: Tensor, scope: str = PROGRAM) -> Tensor:
        """(B, L_scope, 22): the concatenated posteriors the adapter of ``scope`` adapts (its
        prior), of program inputs (B, P) from start states (B, 22); the adapter of ``scope``
        itself has no part in it, the adapters before it have."""
        return self._run(x, start, until=self.check_scope(scope))[0]

    def _fit_of(self, scope: str) -> dict[str, Any]:
        """What an adapter of ``scope`` was trained for: steps, inputs, skills (checkpoint keys)."""
        span = self.span(scope)
        return {"steps": span.stop - span.start, "inputs": len(self.columns(scope)),
                "skills": [[k, self.skill(k).skill_type, self.skill(k).steps, self.skill(k).dt]
                           for k in self._keys(scope)]}

    def _check_adapter(self, scope: str, adaptation: Adaptation) -> None:
        scope = self.check_scope(scope)
        if not isinstance(adaptation, Adaptation):
            raise ValueError(f"adapter {scope!r}: expected an Adaptation, got {type(adaptation).__name__}")
        inputs = len(self.columns(scope))
        if adaptation.adapter.params != inputs:
            raise ValueError(f"adapter {scope!r}: it takes {adaptation.adapter.params} inputs, "
                             f"{scope} of {self.program.name!r} has {inputs}")

    def set_adapter(self, scope: str, adaptation: Adaptation | None) -> None:
        """Use ``adaptation`` as the adapter of ``scope`` (``None``: remove it)."""
        scope = self.check_scope(scope)
        if adaptation is None:
            if scope in self.adapters:
                del self.adapters[scope]
            return
        self._check_adapter(scope, adaptation)
        self.adapters[scope] = adaptation.eval()

    def adapter_path(self, models: str | Path, scope: str = PROGRAM) -> Path:
        """``<models>/<program>.<scope>.adapter.pt``, where the adapter of ``scope`` is saved and found."""
        return Path(models).expanduser() / f"{self.program.name}.{self.check_scope(scope)}.adapter.pt"

    def save_adapter(self, models: str | Path, scope: str = PROGRAM, **meta: Any) -> Path:
        """Write the adapter of ``scope`` to :meth:`adapter_path`: the
        :meth:`nrp.shadow.adapters.Adaptation.to_checkpoint` dict with ``format``, ``scope``,
        ``program`` (its name), what it fits (``steps``, ``inputs``, the scope's ``skills`` as
        ``[key, type, steps, dt]``) and ``meta`` (e.g. ``data_hash``, training settings, evaluation)."""
        scope = self.check_scope(scope)
        if scope not in self.adapters:
            raise ValueError(f"no adapter {scope!r} to save (set_adapter first)")
        path = self.adapter_path(models, scope)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"format": ADAPTER_FORMAT, "scope": scope, "program": self.program.name, **self._fit_of(scope),
                    "adaptation": self.adapters[scope].to_checkpoint(), "meta": dict(meta)}, path)
        return path

    def load_adapter(self, path: str | Path, scope: str | None = None) -> str:
        """Read an adapter checkpoint of :meth:`save_adapter`, check that it fits this shadow
        (program, scope -- ``scope`` if given --, the scope's skills with their steps and dt,
        inputs) and use it; returns its scope. A ValueError naming the file and the difference
        if it does not fit."""
        ck = read_checkpoint(path, ADAPTER_FORMAT, "shadow-adapter")
        if scope is not None and ck["scope"] != (scope or PROGRAM):
            raise ValueError(f"{path}: holds the adapter of {ck['scope']!r}, not of {scope!r}")
        scope, name = ck["scope"], self.program.name
        if ck["program"] != name:
            raise ValueError(f"{path}: an adapter of program {ck['program']!r}, not of {name!r} "
                             f"(move it out of the models folder or train one for {name!r})")
        if scope not in self.scopes():
            raise ValueError(f"{path}: an adapter of subprogram {scope!r}, which {name!r} does not have "
                             f"(scopes: {', '.join(self.scopes())})")
        fit = self._fit_of(scope)
        theirs = [tuple(s) for s in ck["skills"]]
        ours = [tuple(s) for s in fit["skills"]]
        if theirs != ours:
            diff = "; ".join(f"{a[0]}: trained on a {a[1]} of {a[2]} steps of {a[3]:g} s, here a {b[1]} of "
                             f"{b[2]} steps of {b[3]:g} s" for a, b in zip(theirs, ours) if a != b)
            if len(theirs) != len(ours) or not diff:
                diff = (f"trained on the skills {', '.join(s[0] for s in theirs)}, here "
                        f"{', '.join(s[0] for s in ours)}")
            raise ValueError(f"{path}: the {scope} adapter does not fit this shadow program: {diff} "
                             f"(train the adapter again after the skills)")
        if (ck["steps"], ck["inputs"]) != (fit["steps"], fit["inputs"]):
            raise ValueError(f"{path}: the {scope} adapter takes {ck['inputs']} inputs over {ck['steps']} steps, "
                             f"{scope} has {fit['inputs']} over {fit['steps']}")
        try:
            adaptation = Adaptation.from_checkpoint(ck["adaptation"])
        except (KeyError, RuntimeError, TypeError) as exc:
            raise ValueError(f"{path}: a broken adapter ({exc})") from None
        self.set_adapter(scope, adaptation)
        start = ck.get("meta", {}).get("start")
        if scope == PROGRAM and start is not None and len(start) == WIDTH:
            self.start = np.asarray(start, float)
        return scope

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(P,) the box SPI keeps the inputs in: the declared domains, narrowed to the data
        domain of each trained shadow skill and of each adapter (a model is valid only there)."""
        lo, hi = self.layout.lower.copy(), self.layout.upper.copy()
        domains = [(self._columns[k], *self.skill(k).domain) for k in self.keys]
        domains += [(self.columns(scope), a.x_norm.lo.numpy(), a.x_norm.hi.numpy()) for scope, a in self.adapters.items()]
        for cols, low, high in domains:
            lo[cols] = np.maximum(lo[cols], low)
            hi[cols] = np.minimum(hi[cols], high)
        return lo, np.maximum(hi, lo)

    def start_state(self) -> Tensor:
        """(22,) the program's start state: the one its program adapter was trained from (meta
        ``start`` of :meth:`save_adapter`), else that of the first skill with a trained one (its
        data's mean)."""
        if self.start is not None:
            return torch.as_tensor(self.start, dtype=torch.float32)
        for key in self.keys:
            if self.skill(key).start is not None:
                return torch.as_tensor(self.skill(key).start, dtype=torch.float32)
        raise ValueError(f"no shadow model of program {self.program.name!r} knows its start state: it has no "
                         f"trained shadow skills or adapter (collect executions and train: nrp shadow collect "
                         f"PROGRAM --scene SCENE, nrp shadow train)")

    def forward(self, x: Tensor, start: Tensor) -> Tensor:
        """Program inputs (B, P) and start states (B, 22) -> the posterior trajectory (B, L, 22)."""
        return self.forward_with_priors(x, start)[0]

    def forward_with_priors(self, x: Tensor, start: Tensor) -> tuple[Tensor, Tensor]:
        """The posterior (B, L, 22) and the concatenated skill priors (B, L, 22) (each skill's
        prior from where the posterior of the one before ended)."""
        return self._run(x, start)

    def _run(self, x: Tensor, start: Tensor, until: str | None = None) -> tuple[Tensor, Tensor | None]:
        """:meth:`forward_with_priors`; with a scope ``until``, ``(adapter_input, None)`` instead."""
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
            if until == sub.name:
                return theta_sub, None
            if sub.name in self.adapters:
                theta_sub = self.adapters[sub.name](x[:, self.columns(sub.name)], theta_sub)
                state = theta_sub[:, -1]
            parts.append(theta_sub)
        theta = torch.cat(parts, dim=1)
        if until == PROGRAM:
            return theta, None
        if PROGRAM in self.adapters:
            theta = self.adapters[PROGRAM](x, theta)
        return theta, torch.cat(priors, dim=1)
