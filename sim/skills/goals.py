"""Postconditions of tasks, checked in the physics: does a product hang on a bar, lie in a basket,
stand on a surface?

Each check returns a :class:`GoalCheck`, true when the relation holds, with the reason::

    from nrp.sim.goals import check_goal, product_hangs_on_bar
    ok = product_hangs_on_bar(scene, scene.iri("HealingSalve_0"), scene.iri("ShelfMountingBar_0"))
    bool(ok), ok.reason          # (True, 'the bar passes through the hole 82 mm from the tip; ...')
    check_goal(scene, {"relation": "hangs_on", "object": salve_iri, "target": bar_iri})

Things are named by their IRIs in a :class:`nrp.sim.scene.Scene` (or, for a bare ``model``/``data``
holder, by MJCF body names; features are then the sites ``<body>_hole`` / ``<body>_tip``).

All relations require the product to be **at rest** (< 1 cm/s, < 0.3 rad/s), **not touching
the robot**, and **stable**: a scratch copy of the physics is run on for ``settle`` seconds
(the robot holding its targets) and the relation must still hold, the product having moved
less than 5 mm. The relation-specific parts:

``hangs_on`` (:func:`product_hangs_on_bar`)
    the bar's axis (root to tip) crosses the plane of the product's tab inside the hole
    (its 20 x 16 mm rectangle around the ``nrp:Hole`` site), between the bar's root and tip
    (:func:`bar_through_hole`), and the product touches the bar (in contact, or closer than 1 mm).
``in`` (:func:`product_in_basket`)
    the product's centre is inside the basket's interior box (site ``<basket>_interior``,
    else the box spanned by the basket's geoms).
``on`` (:func:`product_on`)
    the product touches the surface's geoms (in contact, or closer than 1 mm) with the normal
    within 45 deg of vertical (supported from below).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import mujoco
import numpy as np

from nrp.formats.namespaces import NRP
from nrp.sim import robot as R
from nrp.sim.demo.env import HOLE_H, HOLE_W
from nrp.sim.geometry import robot_bodies

__all__ = ["GoalCheck", "RELATIONS", "bar_through_hole", "check_goal", "product_hangs_on_bar", "product_in_basket",
           "product_on"]

REST_LIN = 0.01          # m/s
REST_ANG = 0.3           # rad/s
STABLE_MOVE = 0.005      # m
TOUCH = 0.001            # m: closer than this counts as touching


@dataclass(frozen=True)
class GoalCheck:
    """The outcome of a goal check: truthy when the relation holds."""

    holds: bool
    reason: str

    def __bool__(self) -> bool:
        return self.holds


# --------------------------------------------------------------------------- lookups


def _body(scene, thing: str) -> int:
    """Body id of a thing (IRI in a Scene, else a body name)."""
    m = scene.model
    individuals = getattr(scene, "individuals", None)
    if individuals:
        iri = scene.iri(thing)
        if iri in individuals:
            return m.body(individuals[iri].frame).id
    try:
        return m.body(thing.rsplit("#", 1)[-1]).id
    except KeyError:
        raise KeyError(f"{thing!r} is neither an individual of the scene nor a body") from None


def _feature_site(scene, thing: str, local_type: str, suffix: str) -> int:
    """Site id of a thing's feature of type ``nrp:<local_type>`` (else site ``<body>_<suffix>``)."""
    m = scene.model
    features = getattr(scene, "features", None)
    if features:
        iri = scene.iri(thing)
        for feature, owner in features.items():
            if owner == iri and NRP + local_type in scene.individuals[feature].types:
                return m.site(scene.individuals[feature].frame).id
    return m.site(m.body(_body(scene, thing)).name + "_" + suffix).id


def _geoms(m: mujoco.MjModel, body: int) -> set[int]:
    return {g for g in range(m.ngeom) if m.geom_bodyid[g] == body}


def _contacts(m: mujoco.MjModel, d: mujoco.MjData, body: int, others: set[int]) -> list[int]:
    """Indices of the contacts between ``body`` and any of the bodies ``others``."""
    out = []
    for i, c in enumerate(d.contact[:d.ncon]):
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        if (b1 == body and b2 in others) or (b2 == body and b1 in others):
            out.append(i)
    return out


def _outward_normal(m: mujoco.MjModel, d: mujoco.MjData, geom: int, point: np.ndarray) -> np.ndarray:
    """(3,) outward normal of a geom's surface at ``point`` (boxes: the nearest face's; other
    shapes: away from the geom's centre)."""
    Rg = d.geom_xmat[geom].reshape(3, 3)
    local = Rg.T @ (point - d.geom_xpos[geom])
    if m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX:
        k = int(np.argmax(np.abs(local) / m.geom_size[geom]))
        axis = np.zeros(3)
        axis[k] = np.sign(local[k]) or 1.0
        return Rg @ axis
    v = point - d.geom_xpos[geom]
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _velocity(m: mujoco.MjModel, d: mujoco.MjData, body: int) -> tuple[float, float]:
    v = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, body, v, 0)
    return float(np.linalg.norm(v[3:])), float(np.linalg.norm(v[:3]))


def _checked(scene, product: str, relation: Callable[[mujoco.MjData], GoalCheck], settle: float,
             data: mujoco.MjData | None) -> GoalCheck:
    """The common part: at rest, not touching the robot, ``relation`` now and after ``settle`` s."""
    m = scene.model
    d = scene.data if data is None else data
    mujoco.mj_forward(m, d)
    body = _body(scene, product)
    now = relation(d)
    if not now:
        return now
    if _contacts(m, d, body, robot_bodies(m, R.BASE_BODY)):
        return GoalCheck(False, f"{now.reason}; but it touches the robot")
    lin, ang = _velocity(m, d, body)
    if lin > REST_LIN or ang > REST_ANG:
        return GoalCheck(False, f"{now.reason}; but it is not at rest ({lin * 100:.1f} cm/s, {ang:.2f} rad/s)")
    if settle > 0:
        scratch = mujoco.MjData(m)
        mujoco.mj_copyData(scratch, m, d)
        start = scratch.xpos[body].copy()
        steps = int(round(settle / m.opt.timestep))
        if steps:
            mujoco.mj_step(m, scratch, steps)
        mujoco.mj_forward(m, scratch)
        moved = float(np.linalg.norm(scratch.xpos[body] - start))
        later = relation(scratch)
        if not later:
            return GoalCheck(False, f"{now.reason}; but not after {settle:.1f} s: {later.reason}")
        if moved > STABLE_MOVE:
            return GoalCheck(False, f"{now.reason}; but it moved {moved * 1000:.0f} mm in {settle:.1f} s")
    return now


# --------------------------------------------------------------------------- relations


def _touching(m: mujoco.MjModel, d: mujoco.MjData, body: int, other: int) -> bool:
    """Whether two bodies are in contact or closer than :data:`TOUCH`."""
    if _contacts(m, d, body, {other}):
        return True
    fromto = np.zeros(6)
    return any(mujoco.mj_geomDistance(m, d, g, h, TOUCH, fromto) < TOUCH
               for g in _geoms(m, body) for h in _geoms(m, other))


def bar_through_hole(scene, product: str, bar: str, data: mujoco.MjData | None = None) -> GoalCheck:
    """The geometric part of hanging: the bar's axis passes through ``product``'s hole between
    the bar's root and tip (no physics: no contact, rest or stability checks)."""
    d = scene.data if data is None else data
    bb = _body(scene, bar)
    hole, tip = _feature_site(scene, product, "Hole", "hole"), _feature_site(scene, bar, "Tip", "tip")
    return _threaded(d, bb, hole, tip)


def _threaded(d: mujoco.MjData, bb: int, hole: int, tip: int) -> GoalCheck:
    root, end = d.xpos[bb], d.site_xpos[tip]
    length = float(np.linalg.norm(end - root))
    u = (end - root) / length
    H = d.site_xmat[hole].reshape(3, 3)
    c, n = d.site_xpos[hole], H[:, 1]              # tab plane: through the hole, normal = hole axis
    un = float(u @ n)
    if abs(un) < 0.3:
        return GoalCheck(False, "the tab is not across the bar")
    s = float((c - root) @ n) / un
    local = H.T @ (root + s * u - c)
    inside = abs(local[0]) < HOLE_W / 2 and abs(local[2]) < HOLE_H / 2
    if not inside or not 0.0 <= s <= length:
        where = "beyond the tip" if s > length else "behind the root" if s < 0 else \
            f"{local[0] * 1000:+.0f}, {local[2] * 1000:+.0f} mm off the hole's centre"
        return GoalCheck(False, f"the bar does not pass through the hole (its axis meets the tab plane {where})")
    return GoalCheck(True, f"the bar passes through the hole {(length - s) * 1000:.0f} mm from the tip")


def product_hangs_on_bar(scene, product: str, bar: str, settle: float = 0.5,
                         data: mujoco.MjData | None = None) -> GoalCheck:
    """Whether ``product`` hangs on ``bar``: the bar passes through its tab's hole, it touches the
    bar, is at rest, does not touch the robot and stays so for ``settle`` s (module docs)."""
    m = scene.model
    pb, bb = _body(scene, product), _body(scene, bar)
    hole, tip = _feature_site(scene, product, "Hole", "hole"), _feature_site(scene, bar, "Tip", "tip")

    def relation(d: mujoco.MjData) -> GoalCheck:
        threaded = _threaded(d, bb, hole, tip)
        if not threaded:
            return threaded
        if not _touching(m, d, pb, bb):
            return GoalCheck(False, "the bar passes through the hole but does not touch the product")
        return threaded

    return _checked(scene, product, relation, settle, data)


def _interior(scene, basket: int, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre (3,), rotation (3, 3) and half extents (3,) of a basket's interior box."""
    m = scene.model
    name = m.body(basket).name + "_interior"
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
    if sid >= 0:
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy(), m.site_size[sid].copy()
    Rb = d.xmat[basket].reshape(3, 3)
    pts = []
    for g in _geoms(m, basket):
        local = Rb.T @ (d.geom_xpos[g] - d.xpos[basket])
        pts += [local - m.geom_aabb[g][3:], local + m.geom_aabb[g][3:]]
    pts = np.array(pts)
    lo, hi = pts.min(0), pts.max(0)
    return d.xpos[basket] + Rb @ ((lo + hi) / 2), Rb.copy(), (hi - lo) / 2


def product_in_basket(scene, product: str, basket: str, settle: float = 0.5,
                      data: mujoco.MjData | None = None) -> GoalCheck:
    """Whether ``product``'s centre lies inside ``basket``'s interior, at rest, untouched by the
    robot, and stays there for ``settle`` s."""
    pb, bb = _body(scene, product), _body(scene, basket)

    def relation(d: mujoco.MjData) -> GoalCheck:
        centre, Rb, half = _interior(scene, bb, d)
        local = Rb.T @ (d.xpos[pb] - centre)
        if np.all(np.abs(local) <= half + 1e-6):
            return GoalCheck(True, "its centre is inside the basket")
        return GoalCheck(False, f"its centre is outside the basket's interior (by {np.round(local * 1000)} mm "
                                f"from the interior's centre)")

    return _checked(scene, product, relation, settle, data)


def product_on(scene, product: str, surface: str, settle: float = 0.5,
               data: mujoco.MjData | None = None) -> GoalCheck:
    """Whether ``product`` rests on ``surface`` (a contact with an upward normal), at rest,
    untouched by the robot, and stays so for ``settle`` s."""
    m = scene.model
    pb, sb = _body(scene, product), _body(scene, surface)

    mine, theirs = _geoms(m, pb), _geoms(m, sb)

    def relation(d: mujoco.MjData) -> GoalCheck:
        for i in _contacts(m, d, pb, {sb}):
            c = d.contact[i]
            normal = c.frame[:3]                       # from geom1 to geom2
            up = normal[2] if m.geom_bodyid[c.geom1] == sb else -normal[2]
            if up > 0.7:
                return GoalCheck(True, f"it rests on {m.body(sb).name}")
        fromto = np.zeros(6)                           # not (yet) in contact, but within TOUCH
        for g in mine:
            for h in theirs:
                if mujoco.mj_geomDistance(m, d, h, g, TOUCH, fromto) < TOUCH:
                    v = fromto[3:] - fromto[:3]        # from the surface to the product
                    n = float(np.linalg.norm(v))
                    normal = v / n if n > 1e-6 else _outward_normal(m, d, h, fromto[:3])
                    if normal[2] > 0.7:
                        return GoalCheck(True, f"it rests on {m.body(sb).name}")
        return GoalCheck(False, f"it does not rest on {m.body(sb).name}")

    return _checked(scene, product, relation, settle, data)


#: The goal relations of :func:`check_goal` and their checks.
RELATIONS: Mapping[str, Callable[..., GoalCheck]] = {
    "hangs_on": product_hangs_on_bar,
    "in": product_in_basket,
    "on": product_on,
}


def check_goal(scene, goal: Mapping[str, Any] | Sequence[Mapping[str, Any]], settle: float = 0.5,
               data: mujoco.MjData | None = None) -> GoalCheck:
    """Check a goal ``{"relation": "hangs_on" | "in" | "on", "object": iri, "target": iri}`` (or a
    list of them, all of which must hold).

    >>> check_goal(scene, {"relation": "in", "object": salve, "target": basket})   # doctest: +SKIP
    GoalCheck(holds=True, reason='HealingSalve_0 in ShoppingBasket_0: its centre is inside the basket')
    """
    if not isinstance(goal, Mapping):
        checks = [check_goal(scene, g, settle, data) for g in goal]
        failed = [c for c in checks if not c]
        return GoalCheck(not failed, "; ".join(c.reason for c in (failed or checks)))
    missing = {"relation", "object", "target"} - set(goal)
    if missing:
        raise ValueError(f"goal {dict(goal)} lacks {', '.join(sorted(missing))}")
    relation = goal["relation"]
    if relation not in RELATIONS:
        raise ValueError(f"unknown goal relation {relation!r} (known: {', '.join(RELATIONS)})")
    result = RELATIONS[relation](scene, goal["object"], goal["target"], settle=settle, data=data)
    short = lambda iri: str(iri).rsplit("#", 1)[-1]  # noqa: E731
    return GoalCheck(result.holds, f"{short(goal['object'])} {relation} {short(goal['target'])}: {result.reason}")
