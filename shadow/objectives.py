"""Differentiable task objectives over posterior trajectories (seed 3.1.2), and their weighted sums.

Each objective maps a trajectory batch ``theta`` (B, L, 22) and the seconds per step ``dt``
(L,) to a cost (B,):

``fail``     mean over the steps of ``1 - success`` token (Eq. 3.6, as a failure cost), in [0, 1]
``cycle``    ``sum (1 - eos) dt``: the time before the EOS token, in seconds (Eq. 3.5; the
             tokens are already probabilities here, so the seed's sharpening is not needed)
``path``     Cartesian path length: ``sum |p_{n+1} - p_n| + d_q(q_{n+1}, q_n)`` in m (+ rad) (Eq. 3.7
             without its 1/L factor)
``wrench``   the largest force magnitude on the trajectory, in N (Eq. 3.9 over the force norm)
``contact``  MSE of the last wrench from a setpoint (Eq. 3.10; default setpoint 0)
``demo``     mean distance to a demonstration trajectory: position (m) + quaternion distance
             (rad) + gripper opening (m) per step (Eq. 3.12 as a mean)

:func:`parse_objective` reads weighted sums such as ``"fail+cycle"`` or ``"fail + 0.02*cycle"``::

    objective = parse_objective("fail+0.02*cycle")
    cost = objective(theta, shadow.step_dt)        # (B,)
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Callable

import torch
from torch import Tensor

from nrp.shadow.rotations import quaternion_angle
from nrp.shadow.tensors import EOS, FORCE, GRIPPER, POS, QUAT, SUCCESS, WIDTH, WRENCH

__all__ = ["OBJECTIVES", "Objective", "parse_objective", "quaternion_distance"]


def quaternion_distance(q1: Tensor, q2: Tensor) -> Tensor:
    """Eq. 3.8, ``acos(2 <q1, q2>^2 - 1)`` of (..., 4) unit quaternions, computed as
    :func:`nrp.shadow.rotations.quaternion_angle` does (exactly 0 for equal rotations, finite gradients)::

        quaternion_distance(theta[:, 1:, QUAT], theta[:, :-1, QUAT])     # (B, L-1) rad
    """
    return quaternion_angle(q1, q2)


def fail(theta: Tensor, dt: Tensor) -> Tensor:
    return (1 - theta[..., SUCCESS]).mean(dim=-1)


def cycle(theta: Tensor, dt: Tensor) -> Tensor:
    return ((1 - theta[..., EOS]) * dt.to(theta)).sum(dim=-1)


def path(theta: Tensor, dt: Tensor) -> Tensor:
    dp = theta[:, 1:, POS] - theta[:, :-1, POS]
    step = torch.sqrt((dp * dp).sum(-1) + 1e-12)
    turn = quaternion_distance(theta[:, 1:, QUAT], theta[:, :-1, QUAT])
    return (step + turn).sum(dim=-1)


def wrench(theta: Tensor, dt: Tensor) -> Tensor:
    force = theta[..., FORCE]
    return torch.sqrt((force * force).sum(-1) + 1e-12).amax(dim=-1)


def _contact(setpoint: Tensor | None) -> Callable[[Tensor, Tensor], Tensor]:
    def contact(theta: Tensor, dt: Tensor) -> Tensor:
        goal = torch.zeros(6) if setpoint is None else torch.as_tensor(setpoint, dtype=theta.dtype)
        return ((theta[:, -1, WRENCH] - goal.to(theta)) ** 2).mean(dim=-1)
    return contact


def _demo(demonstration: Tensor | None) -> Callable[[Tensor, Tensor], Tensor]:
    def demo(theta: Tensor, dt: Tensor) -> Tensor:
        if demonstration is None:
            raise ValueError("objective 'demo' needs a demonstration trajectory (L, 22)")
        d = torch.as_tensor(demonstration, dtype=theta.dtype)
        if d.ndim != 2 or d.shape[1] != WIDTH:
            raise ValueError(f"a demonstration must be (L, {WIDTH}), got {tuple(d.shape)}")
        L = theta.shape[1]
        d = d[:L] if len(d) >= L else torch.cat([d, d[-1:].expand(L - len(d), -1)])     # pad with its last state
        dp = theta[..., POS] - d[None, :, POS]
        dist = torch.sqrt((dp * dp).sum(-1) + 1e-12) + quaternion_distance(theta[..., QUAT], d[None, :, QUAT])
        return (dist + (theta[..., GRIPPER] - d[None, :, GRIPPER]).abs()).mean(dim=-1)
    return demo


#: The objectives that need no extra data, by name.
OBJECTIVES: dict[str, Callable[[Tensor, Tensor], Tensor]] = {"fail": fail, "cycle": cycle, "path": path,
                                                             "wrench": wrench}
_NAMES = (*OBJECTIVES, "contact", "demo")
_TERM = re.compile(r"\s*(?:([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*\*\s*)?([a-z_]+)\s*")


@dataclass
class Objective:
    """A weighted sum of objectives: ``terms`` are ``(weight, name)``; call it on (B, L, 22), (L,)."""

    text: str
    terms: list[tuple[float, str]]
    functions: dict[str, Callable[[Tensor, Tensor], Tensor]] = field(repr=False, default_factory=dict)

    def __call__(self, theta: Tensor, dt: Tensor) -> Tensor:
        return sum(w * self.functions[name](theta, dt) for w, name in self.terms)

    def parts(self, theta: Tensor, dt: Tensor) -> dict[str, Tensor]:
        """Each term's unweighted value (B,), by name."""
        return {name: self.functions[name](theta, dt) for _, name in self.terms}


def parse_objective(text: str, *, demonstration: Tensor | None = None,
                    setpoint: Tensor | None = None) -> Objective:
    """The objective written as ``[w*]name + [w*]name ...`` (names: module docs).

    >>> parse_objective("fail + 0.02*cycle").terms
    [(1.0, 'fail'), (0.02, 'cycle')]
    >>> parse_objective("fail+speed")
    Traceback (most recent call last):
    ...
    ValueError: objective 'fail+speed': unknown term 'speed' (known: fail, cycle, path, wrench, contact, demo)
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError("objective: expected terms like 'fail+cycle', got an empty text")
    functions = dict(OBJECTIVES, contact=_contact(setpoint), demo=_demo(demonstration))
    terms = []
    for part in text.split("+"):
        m = _TERM.fullmatch(part)
        if not m:
            raise ValueError(f"objective {text!r}: cannot read the term {part.strip()!r} (expected [weight*]name)")
        weight, name = float(m[1]) if m[1] else 1.0, m[2]
        if name not in functions:
            raise ValueError(f"objective {text!r}: unknown term {name!r} (known: {', '.join(_NAMES)})")
        terms.append((weight, name))
    return Objective(text, terms, functions)
