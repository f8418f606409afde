"""Program parameters as one flat tensor, mapped both ways by name (``subprogram/skill.param``).

The flat vector ``x`` (P,) of a program holds every numeric parameter of every skill, in
execution order, each over its components (a scalar or int 1, a vector3 3, a pose 7, a bool
1). :class:`ParamLayout` knows where each path lives, its declared domain (the box of
:data:`nrp.formats.skill_types.SKILL_TYPES`) and which components SPI may move; it reads ``x`` from a
:class:`nrp.formats.program.Program` and writes optimised values back into a new one::

    from nrp.shadow.params import ParamLayout
    layout = ParamLayout.of(program)
    x = layout.values(program)                       # (P,) float64
    layout.slices["peg/search.extents_x"]            # slice(12, 13)
    better = layout.write_back(program, x_opt)       # a Program; ints rounded, domains kept

Poses, strings and booleans have no domain and are never optimised; ints are optimised as
reals and rounded on write-back.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from nrp.formats.program import Program
from nrp.formats.skill_types import SKILL_TYPES
from nrp.formats.values import ProgramError

__all__ = ["ParamLayout", "skill_params"]

_SIZES = {"scalar": 1, "int": 1, "bool": 1, "vector3": 3, "pose": 7}


def skill_params(skill_type: str) -> list[tuple[str, int]]:
    """The numeric parameters of a skill type with their sizes, in declaration order.

    >>> skill_params("grasp")
    [('width', 1), ('force', 1)]
    """
    if skill_type not in SKILL_TYPES:
        raise ValueError(f"unknown skill type {skill_type!r} (known: {', '.join(SKILL_TYPES)})")
    return [(name, _SIZES[spec.kind]) for name, spec in SKILL_TYPES[skill_type].params.items() if spec.kind in _SIZES]


def _components(value) -> list[float]:
    if isinstance(value, tuple):
        return [float(v) for v in value]
    return [float(value)]


@dataclass(frozen=True)
class ParamLayout:
    """Where each parameter path lives in the flat vector, with its box.

    ``paths`` in execution order; ``slices[path]`` its components; ``kinds[path]`` its kind;
    ``lower`` / ``upper`` (P,) the declared domain (``-inf`` / ``inf`` without one);
    ``optimisable`` (P,) bool: the components that have a finite domain.
    """

    paths: tuple[str, ...]
    slices: Mapping[str, slice]
    kinds: Mapping[str, str]
    skill_of: Mapping[str, str]          # path -> "subprogram/skill"
    lower: np.ndarray
    upper: np.ndarray
    optimisable: np.ndarray
    ordered: tuple[tuple[str, str], ...]   # (low path, high path) of the ordering constraints

    @classmethod
    def of(cls, program: Program) -> ParamLayout:
        """The layout of ``program``'s numeric parameters."""
        paths, slices, kinds, skill_of, lower, upper, ordered = [], {}, {}, {}, [], [], []
        at = 0
        for sub, skill in program.skills():
            spec = SKILL_TYPES[skill.type]
            for name, size in skill_params(skill.type):
                path = f"{sub.name}/{skill.name}.{name}"
                pspec = spec.params[name]
                paths.append(path)
                slices[path] = slice(at, at + size)
                kinds[path] = pspec.kind
                skill_of[path] = f"{sub.name}/{skill.name}"
                lo, hi = pspec.domain if pspec.domain is not None and pspec.kind != "bool" else (-np.inf, np.inf)
                lower += [lo] * size
                upper += [hi] * size
                at += size
            ordered += [(f"{sub.name}/{skill.name}.{a}", f"{sub.name}/{skill.name}.{b}") for a, b in spec.ordered]
        lower, upper = np.array(lower, float), np.array(upper, float)
        return cls(tuple(paths), slices, kinds, skill_of, lower, upper,
                   np.isfinite(lower) & np.isfinite(upper), tuple(ordered))

    @property
    def size(self) -> int:
        """P, the length of the flat vector."""
        return len(self.lower)

    def values(self, program: Program) -> np.ndarray:
        """(P,) the program's parameter values."""
        params = program.parameters()
        x = np.zeros(self.size)
        for path in self.paths:
            if path not in params:
                raise ProgramError(path, "the program has no such parameter (was the layout made for another program?)")
            x[self.slices[path]] = _components(params[path].value)
        return x

    def mask(self, paths: Sequence[str]) -> np.ndarray:
        """(P,) bool: the components of ``paths`` (a path may also name a whole skill
        ``subprogram/skill`` or a subprogram ``subprogram``)."""
        m = np.zeros(self.size, bool)
        for given in paths:
            hits = [p for p in self.paths if p == given or self.skill_of[p] == given
                    or self.skill_of[p].split("/")[0] == given]
            if not hits:
                raise ProgramError(given, f"no such parameter, skill or subprogram (parameters: {', '.join(self.paths)})")
            for p in hits:
                m[self.slices[p]] = True
        return m

    def project(self, x: np.ndarray) -> np.ndarray:
        """``x`` (..., P) clamped to the domains, ordered pairs (``min_force <= max_force``) repaired."""
        x = np.clip(np.asarray(x, float), self.lower, self.upper)
        for low, high in self.ordered:
            a, b = self.slices[low].start, self.slices[high].start
            bad = x[..., a] > x[..., b]
            mid = (x[..., a] + x[..., b]) / 2
            x[..., a] = np.where(bad, mid, x[..., a])
            x[..., b] = np.where(bad, mid, x[..., b])
        return x

    def to_values(self, x: np.ndarray) -> dict[str, object]:
        """``{path: value}`` of the flat vector ``x`` (P,) in the parameters' own kinds."""
        x = self.project(np.asarray(x, float).reshape(self.size))
        out: dict[str, object] = {}
        for path in self.paths:
            part = x[self.slices[path]]
            kind = self.kinds[path]
            if kind == "int":
                out[path] = int(round(float(part[0])))
            elif kind == "bool":
                out[path] = bool(part[0] > 0.5)
            elif kind == "scalar":
                out[path] = float(part[0])
            elif kind == "pose":
                q = part[3:] / max(np.linalg.norm(part[3:]), 1e-12)
                out[path] = tuple(float(v) for v in (*part[:3], *q))
            else:
                out[path] = tuple(float(v) for v in part)
        return out

    def write_back(self, program: Program, x: np.ndarray, only: np.ndarray | None = None,
                   digits: int = 6) -> Program:
        """A copy of ``program`` with the values of ``x`` (P,), rounded to ``digits`` significant
        digits; ``only`` (P,) bool restricts it to those components' parameters."""
        values = self.to_values(x)
        current = program.parameters()
        changes = {}
        for path, value in values.items():
            if only is not None and not only[self.slices[path]].any():
                continue
            if self.kinds[path] == "scalar":
                value = float(f"{value:.{digits}g}")
                lo, hi = self.lower[self.slices[path]][0], self.upper[self.slices[path]][0]
                value = min(max(value, lo), hi)
            if value != current[path].value:
                changes[path] = value
        return program.with_values(changes) if changes else program
