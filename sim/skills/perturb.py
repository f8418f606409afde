"""Deterministic perturbations of a scene's initial world: the bars and products shift a little.

The same program then meets a slightly different world on every seed, as on the real cell
where the bar tip's position varied by up to 1 cm after each reset (seed, 4.1.7.1)::

    from nrp.sim.perturb import perturb, unperturb
    scene.reset()
    p = perturb(scene, seed=3)          # bars and products moved; p.offsets: body name -> (3,) shift (m)
    ...                                 # execute
    unperturb(scene)                    # the bars back at their nominal places (then scene.reset())

* every mounting bar (``shop:ShelfMountingBar``; its MJCF body, so the tip moves along) is
  shifted uniformly within a disc of radius ``bar_tip`` perpendicular to its axis;
* every free product lying somewhere is put at its initial pose (keyframe ``home``) shifted
  uniformly within a horizontal disc of radius ``product``; a product that initially hangs
  on a bar (the bar passes through its hole) moves with that bar.

Offsets depend only on the seed and the names of the things (sorted), not on the state.
Bars are shifted in the *model* (``body_pos``) relative to their nominal positions, which are
remembered per model, so perturbing twice does not accumulate; products are shifted in the
data, so call :func:`perturb` after ``scene.reset()`` (``sim.execute.run_program`` does).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import mujoco
import numpy as np

from nrp.sim.skills.goals import bar_through_hole

__all__ = ["Perturbation", "perturb", "unperturb"]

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


def perturb(scene, seed: int, bar_tip: float = 0.01, product: float = 0.01) -> Perturbation:
    """Shift the scene's bars (up to ``bar_tip`` m) and free products (up to ``product`` m),
    deterministically from ``seed`` (module docs); returns the shifts."""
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
        shift = _disc(rng, bar_tip, u, v)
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
