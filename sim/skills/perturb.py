"""Deterministic perturbations of a scene's initial world: the bars and products shift a little.

The same program then meets a slightly different world on every seed, as on the real cell
where the bar tip's position varied by up to 1 cm after each reset (seed, 4.1.7.1)::

    from nrp.sim.perturb import perturb, unperturb
    scene.reset()
    p = perturb(scene, seed=3)          # bars and products moved; p.offsets: body name -> (3,) shift (m)
    ...                                 # execute
    unperturb(scene)                    # the bars back at their nominal places (then scene.reset())

* every mounting bar (``shop:ShelfMountingBar``; its MJCF body, so the tip moves along) is
  shifted by ``bar_shift`` (a world offset every seed shares: a fixture that sits 8 mm low is
  ``(0, 0, -0.008)``) plus a shift uniform within a disc of radius ``bar_tip`` perpendicular to
  its axis;
* every free product lying somewhere is put at its initial pose (keyframe ``home``) shifted
  uniformly within a horizontal disc of radius ``product``; a product that initially hangs
  on a bar (the bar passes through its hole) moves with that bar.

:class:`Variation` is such a distribution as data (a JSON file or ``key=value`` options, written
into the metadata of the executions collected under it)::

    v = Variation.parse("bar_tip=0.01,product=0.005,bar_shift=0:0:-0.008")
    perturb(scene, seed=3, **v.kwargs())
    v.to_json()        # {'bar_tip': 0.01, 'product': 0.005, 'bar_shift': [0.0, 0.0, -0.008]}

Offsets depend only on the seed and the names of the things (sorted), not on the state.
Bars are shifted in the *model* (``body_pos``) relative to their nominal positions, which are
remembered per model, so perturbing twice does not accumulate; products are shifted in the
data, so call :func:`perturb` after ``scene.reset()`` (``sim.execute.run_program`` does).
"""
from __future__ import annotations

import json
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import mujoco
import numpy as np

from nrp.formats.errors import InputError
from nrp.sim.skills.goals import bar_through_hole

__all__ = ["Perturbation", "Variation", "perturb", "unperturb"]

SHOP = "http://w3id.org/nrp/shop#"
_NOMINAL: "weakref.WeakKeyDictionary[mujoco.MjModel, dict[int, np.ndarray]]" = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class Perturbation:
    """The shifts applied by :func:`perturb`: ``offsets`` maps MJCF body names to (3,) world shifts."""

    seed: int
    offsets: dict[str, np.ndarray] = field(default_factory=dict)

    def magnitude(self, body: str) -> float:
        """Length of a body's shift (m)."""
        return float(np.linalg.norm(self.offsets.get(body, np.zeros(3))))


@dataclass(frozen=True)
class Variation:
    """A seeded distribution of scene variation for :func:`perturb` (module docs): the radius of
    the bars' disc ``bar_tip`` (m), of the products' disc ``product`` (m), and the bars' common
    world offset ``bar_shift`` (3,) (m). Seed ``s`` of it is ``perturb(scene, s, **kwargs())``."""

    bar_tip: float = 0.01
    product: float = 0.01
    bar_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        shift = tuple(float(v) for v in self.bar_shift)
        if len(shift) != 3 or not all(np.isfinite(shift)):
            raise InputError("bar_shift", f"expected 3 finite numbers (x, y, z in m), got {self.bar_shift!r}")
        object.__setattr__(self, "bar_shift", shift)
        for name in ("bar_tip", "product"):
            value = float(getattr(self, name))
            if not 0.0 <= value <= 0.1:
                raise InputError(name, f"{value} m: a radius between 0 and 0.1 m")
            object.__setattr__(self, name, value)
        if max(abs(v) for v in shift) > 0.1:
            raise InputError("bar_shift", f"{shift}: at most 0.1 m along each axis")

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :func:`perturb` (and of ``run_program``'s ``perturbation``)."""
        return {"bar_tip": self.bar_tip, "product": self.product, "bar_shift": self.bar_shift}

    def to_json(self) -> dict[str, Any]:
        return {"bar_tip": self.bar_tip, "product": self.product, "bar_shift": list(self.bar_shift)}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any], source: str = "variation") -> Variation:
        """The variation of a :meth:`to_json` document; an :class:`InputError` naming ``source``
        and the key for anything else."""
        if not isinstance(doc, Mapping):
            raise InputError(source, f"expected an object with bar_tip, product, bar_shift, got {type(doc).__name__}")
        unknown = sorted(set(doc) - {"bar_tip", "product", "bar_shift"})
        if unknown:
            raise InputError(f"{source}.{unknown[0]}", "unknown key (expected bar_tip, product, bar_shift)")
        try:
            return cls(**{k: tuple(v) if k == "bar_shift" else v for k, v in doc.items()})
        except InputError as exc:
            raise InputError(f"{source}.{exc.place}", exc.message) from None
        except (TypeError, ValueError) as exc:
            raise InputError(source, str(exc)) from None

    @classmethod
    def parse(cls, text: str) -> Variation:
        """A JSON file's variation (a path ending in ``.json``), or ``key=value`` pairs joined by
        commas, vectors with colons: ``bar_tip=0.01,bar_shift=0:0:-0.008`` (the rest defaults)."""
        if text.endswith(".json"):
            try:
                return cls.from_json(json.loads(Path(text).read_text(encoding="utf-8")), text)
            except OSError as exc:
                raise InputError(text, f"cannot read the variation file ({exc.strerror})") from None
            except json.JSONDecodeError as exc:
                raise InputError(text, f"not JSON ({exc})") from None
        doc: dict[str, Any] = {}
        for item in filter(None, (t.strip() for t in text.split(","))):
            key, sep, value = item.partition("=")
            try:
                if not sep:
                    raise ValueError
                doc[key.strip()] = [float(v) for v in value.split(":")] if key.strip() == "bar_shift" else float(value)
            except ValueError:
                raise InputError("perturb", f"{item!r}: expected KEY=VALUE, e.g. bar_tip=0.01 or bar_shift=0:0:-0.008"
                                 ) from None
        return cls.from_json(doc, "perturb")


def _disc(rng: np.random.Generator, radius: float, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A point uniform in the disc of ``radius`` spanned by unit vectors ``u``, ``v``."""
    r = radius * np.sqrt(rng.random())
    a = 2 * np.pi * rng.random()
    return r * (np.cos(a) * u + np.sin(a) * v)


def _bars(scene) -> list[int]:
    m = scene.model
    if getattr(scene, "individuals", None):
        frames = [scene.individuals[i].frame for i in scene.of_type(SHOP + "ShelfMountingBar")]
        return sorted(m.body(f).id for f in frames)
    tips = [m.site(s).name for s in range(m.nsite) if (m.site(s).name or "").endswith("_tip")]
    return sorted(m.body(t[:-4]).id for t in tips if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, t[:-4]) >= 0)


def _free_products(scene) -> list[int]:
    """Bodies with a free joint (the products, in our scenes)."""
    m = scene.model
    out = []
    for b in range(1, m.nbody):
        j = m.body_jntadr[b]
        if j < 0 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            continue
        out.append(b)
    return sorted(out)


def _hangs_on(scene, d: mujoco.MjData, product: int, bars: list[int]) -> int | None:
    """The bar that passes through ``product``'s hole in ``d`` (a hanging product), if any."""

    m = scene.model
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, m.body(product).name + "_hole") < 0:
        return None
    for bar in bars:
        try:
            if bar_through_hole(scene, m.body(product).name, m.body(bar).name, data=d):
                return bar
        except KeyError:            # no tip site
            continue
    return None


def unperturb(scene) -> None:
    """Put every bar shifted by :func:`perturb` back at its nominal position (model only)."""
    m = scene.model
    for body, pos in _NOMINAL.get(m, {}).items():
        m.body_pos[body] = pos
    mujoco.mj_forward(m, scene.data)


def perturb(scene, seed: int, bar_tip: float = 0.01, product: float = 0.01,
            bar_shift=(0.0, 0.0, 0.0)) -> Perturbation:
    """Shift the scene's bars (by ``bar_shift`` (3,) and up to ``bar_tip`` m more) and free
    products (up to ``product`` m), deterministically from ``seed`` (module docs); returns the shifts."""
    m, d = scene.model, scene.data
    rng = np.random.default_rng(int(seed))
    nominal = _NOMINAL.setdefault(m, {})
    bars = _bars(scene)
    offsets: dict[str, np.ndarray] = {}
    products = _free_products(scene)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    # which products hang where, in the initial state
    if key >= 0:
        probe = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, probe, key)
    else:
        probe = mujoco.MjData(m)
        mujoco.mj_copyData(probe, m, d)
    for b in bars:
        nominal.setdefault(b, m.body_pos[b].copy())
        m.body_pos[b] = nominal[b]
    mujoco.mj_forward(m, probe)
    hanging = {p: _hangs_on(scene, probe, p, bars) for p in products}
    for b in bars:
        axis = probe.xmat[b].reshape(3, 3)[:, 1]                 # a bar extends along its frame's -y
        u = np.cross(axis, [0.0, 0.0, 1.0])
        u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-6 else np.array([1.0, 0.0, 0.0])
        v = np.cross(axis, u)
        shift = _disc(rng, bar_tip, u, v) + np.asarray(bar_shift, float)
        parent = m.body_parentid[b]
        local = probe.xmat[parent].reshape(3, 3).T @ shift if parent > 0 else shift
        m.body_pos[b] = nominal[b] + local
        offsets[m.body(b).name] = shift
    for p in products:
        shift = _disc(rng, product, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        if hanging[p] is not None:
            shift = offsets[m.body(hanging[p]).name]
        adr = m.jnt_qposadr[m.body_jntadr[p]]
        dof = m.jnt_dofadr[m.body_jntadr[p]]
        d.qpos[adr:adr + 7] = probe.qpos[adr:adr + 7]
        d.qpos[adr:adr + 3] += shift
        d.qvel[dof:dof + 6] = 0.0
        offsets[m.body(p).name] = shift
    mujoco.mj_forward(m, d)
    return Perturbation(int(seed), offsets)
