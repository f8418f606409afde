"""Shadow skills: a skill's differentiable prior, optionally adapted by a neural network.

A :class:`ShadowSkill` maps the skill's inputs ``x`` (B, P) (its numeric parameters in
declaration order, :func:`nrp.shadow.params.skill_params`) and the start state (B, 22) to the
posterior trajectory (B, L, 22) -- the seed's Listing 2.2: the prior of
:data:`nrp.shadow.priors.PRIORS`, then, if the skill has an :class:`nrp.shadow.adapters.Adaptation`
(a neural adapter with its normalisations), normalise, adapt, denormalise. ``L`` (``steps``) and the time step ``dt`` are fixed per skill::

    from nrp.shadow.skills import ShadowSkill
    free = ShadowSkill("move_linear", steps=100, dt=0.1)            # a free-space skill: its prior alone
    search = ShadowSkill.load("models/spiral_search_relative.pt")   # trained (see shadow.train)
    theta = search(x, start)                                        # (B, L, 22), tokens in [0, 1]

Checkpoints (:meth:`ShadowSkill.save`) are ``torch.save`` dicts: ``format``, the skill type,
``steps``, ``dt``, the adapter's configuration, weights and normalisations, the data
domain ``domain_lo`` / ``domain_hi`` (P,) (the box of inputs the training data covered), the
mean start state and free-form metadata (data hash, training settings, evaluation).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from nrp.shadow.adapters import Adaptation
from nrp.shadow.params import skill_params
from nrp.shadow.priors import PRIORS, Prior
from nrp.shadow.tensors import WIDTH

__all__ = ["CHECKPOINT_FORMAT", "ShadowSkill", "read_checkpoint"]

CHECKPOINT_FORMAT = "nrp-shadow-skill/1"


class ShadowSkill(nn.Module):
    """The shadow of one skill type (module docs).

    Args:
        skill_type: a key of :data:`nrp.formats.skill_types.SKILL_TYPES`.
        steps: L, the trajectory length it predicts.
        dt: seconds per step.
        adaptation: the neural adapter with its normalisations, or ``None`` for the prior alone.
        domain: ``(lo, hi)`` (P,) the inputs the adapter was trained on (default: unbounded).
        start: (22,) a typical start state (the training data's mean), for programs without one.
        meta: free-form metadata kept in the checkpoint.
        prior: replaces the skill type's prior of :data:`nrp.shadow.priors.PRIORS` (not saved in
            checkpoints), e.g. :func:`nrp.shadow.planned_motion.planned_prior` for Move to Point.
    """

    def __init__(self, skill_type: str, steps: int, dt: float, adaptation: Adaptation | None = None,
                 domain: tuple[np.ndarray, np.ndarray] | None = None, start: np.ndarray | None = None,
                 meta: Mapping[str, Any] | None = None, prior: Prior | None = None) -> None:
        super().__init__()
        if skill_type not in PRIORS:
            raise ValueError(f"no prior for skill type {skill_type!r} (known: {', '.join(PRIORS)})")
        if steps < 1 or not dt > 0:
            raise ValueError(f"a shadow skill needs steps >= 1 and dt > 0, got {steps} and {dt}")
        self.skill_type, self.steps, self.dt = skill_type, int(steps), float(dt)
        self.inputs = skill_params(skill_type)
        self.size = sum(n for _, n in self.inputs)
        if adaptation is not None and adaptation.adapter.params != self.size:
            raise ValueError(f"the adapter takes {adaptation.adapter.params} inputs, {skill_type} has {self.size}")
        self.adaptation = adaptation
        lo, hi = domain if domain is not None else (np.full(self.size, -np.inf), np.full(self.size, np.inf))
        self.domain = (np.asarray(lo, float), np.asarray(hi, float))
        self.start = None if start is None else np.asarray(start, float)
        self.meta = dict(meta or {})
        self.prior_fn: Prior = PRIORS[skill_type] if prior is None else prior

    def split(self, x: Tensor) -> dict[str, Tensor]:
        """The inputs (B, P) by parameter name: (B,) scalars, (B, k) vectors and poses."""
        if x.ndim != 2 or x.shape[1] != self.size:
            raise ValueError(f"{self.skill_type}: inputs must be (B, {self.size}), got {tuple(x.shape)}")
        out, at = {}, 0
        for name, n in self.inputs:
            out[name] = x[:, at] if n == 1 else x[:, at:at + n]
            at += n
        return out

    def prior(self, x: Tensor, start: Tensor) -> Tensor:
        """The prior trajectory (B, L, 22) of inputs (B, P) from start states (B, 22)."""
        if start.ndim != 2 or start.shape[1] != WIDTH:
            raise ValueError(f"{self.skill_type}: start states must be (B, {WIDTH}), got {tuple(start.shape)}")
        return self.prior_fn(self.split(x), start, self.steps, self.dt)

    def forward(self, x: Tensor, start: Tensor) -> Tensor:
        """Inputs (B, P), start states (B, 22) -> the posterior trajectory (B, L, 22)."""
        prior = self.prior(x, start)
        return prior if self.adaptation is None else self.adaptation(x, prior)

    # ------------------------------------------------------------------ checkpoints

    def save(self, path: str | Path, **meta: Any) -> Path:
        """Write the checkpoint (module docs); ``meta`` is added to :attr:`meta`."""
        self.meta.update(meta)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({
            "format": CHECKPOINT_FORMAT, "skill_type": self.skill_type, "steps": self.steps, "dt": self.dt,
            "inputs": [list(i) for i in self.inputs],
            "adaptation": None if self.adaptation is None else self.adaptation.to_checkpoint(),
            "domain_lo": self.domain[0].tolist(), "domain_hi": self.domain[1].tolist(),
            "start": None if self.start is None else self.start.tolist(), "meta": self.meta}, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> ShadowSkill:
        """A shadow skill from a checkpoint written by :meth:`save` (in eval mode)."""
        ck = read_checkpoint(path, CHECKPOINT_FORMAT, "shadow-skill")
        adaptation = None if ck["adaptation"] is None else Adaptation.from_checkpoint(ck["adaptation"])
        skill = cls(ck["skill_type"], ck["steps"], ck["dt"], adaptation,
                    (np.array(ck["domain_lo"]), np.array(ck["domain_hi"])),
                    None if ck["start"] is None else np.array(ck["start"]), ck["meta"])
        if [tuple(i) for i in ck["inputs"]] != skill.inputs:
            raise ValueError(f"{path}: its inputs {ck['inputs']} are not those of {skill.skill_type} {skill.inputs}")
        return skill.eval()


def read_checkpoint(path: str | Path, fmt: str, kind: str) -> dict[str, Any]:
    """The dict of a checkpoint file of format ``fmt`` (tensors only, on the CPU); a ValueError
    naming ``path`` if it cannot be read or is no ``fmt`` checkpoint (``kind`` names what was expected)."""
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:        # noqa: BLE001 - torch raises many kinds
        raise ValueError(f"{path}: not a readable {kind} checkpoint ({exc})") from None
    if not isinstance(ck, dict) or ck.get("format") != fmt:
        raise ValueError(f"{path}: not an {fmt} checkpoint")
    return ck
