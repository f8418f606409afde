"""Scripted demonstrations in the ``vr-supermarket`` environment, recorded as
``nrp-trace/1`` traces.

    record(scenario, seed, *, interrupt=False, glitch=False) -> dict
    save_trace(trace, path)                # .json, or .json.gz
    main_record(scenario, seed, out, interrupt=False, glitch=False)   # for `nrp record`

Scenarios (each randomised by the seed: product variant unless given, bar, start and goal
poses, timing, small path noise):

``hang``    the product lies in the basket; the hand grasps it from above, lifts it out,
            turns it upright, threads its hole onto a bar's tip, slides it on, lets go and
            retracts.  Goal: the product is supported by (hangs from) the bar.
``unhang``  the product hangs on a bar; the hand grasps it from the front, lifts it off
            the bar, pulls it over the tip, turns it flat and puts it into the basket.
            Goal: supported by and contained in the basket.
``place``   the product lies on the table; picked from above and put on the shelf board.
            Goal: supported by the board.

``interrupt=True``: before grasping, the hand bumps the product: a product lying flat is
pushed and slides ~3 cm; a hanging product is nudged up from below, so that its hole
leaves the bar for a moment (it then rests on the fingertips: support by the hand) and
drops back.  Either way the initial support is interrupted and resumed: two states.
``glitch=True``: mid-transport the grip loosens, the product falls to the floor, and
the hand picks it up again from the floor before finishing the task.

The script is closed loop between segments (it looks at the simulated product, as a
person would); it never moves the product except through the physics.  After the run
the goal is checked on the *detected* states; a failed demonstration raises
:class:`RecordingError`.
"""
from __future__ import annotations

import gzip
import json
import math
from pathlib import Path
from typing import Iterator

import mujoco
import numpy as np

from nrp.sim.demo import env as E
from nrp.sim.demo.hand import FINGER_OPEN, FINGERTIP_Y, GRIP_SQUEEZE, ScriptedHand, Segment
from nrp.sim.demo.recorder import Recorder, RecordingError
from nrp.sim.geometry import axis_angle_quat, matrix_to_quat, quat_mul, quat_to_matrix

SCENARIOS = ("hang", "unhang", "place")
TASKS = {"hang": "nrp:HangingTask", "unhang": "nrp:UnhangingTask", "place": "nrp:PickAndPlaceTask"}
GRIP_CLOSE = -0.03            # finger target for a closed, empty hand (pushing, poking)
HAND_HOME = np.array([0.0, -0.85, 1.05])
Q_UPRIGHT = np.array([1.0, 0.0, 0.0, 0.0])             # fingers along +y
Q_DOWN = axis_angle_quat([1, 0, 0], -math.pi / 2)      # fingers pointing down, tab -> +y

__all__ = ["record", "save_trace", "main_record", "SCENARIOS", "RecordingError"]


def grasp_depth(v: E.Variant) -> float:
    """Distance along the hand's finger axis from the palm origin to the grasp point:
    fingertips end 4 mm beyond the bottom face of a product lying flat."""
    return FINGERTIP_Y + 0.004 - v.box[1] / 2


class Ctx:
    """What the scripted demonstrator can see and compute."""

    def __init__(self, env: E.DemoEnv, data: mujoco.MjData, hand: ScriptedHand,
                 rng: np.random.Generator, rec: Recorder):
        self.env, self.d, self.hand, self.rng, self.rec = env, data, hand, rng, rec
        self.m = env.model
        self.v = env.variant
        self.pid = env.product_id
        self.pbody = env.body_id(self.pid)
        self.hole_site = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, f"{self.pid}_hole")
        self.grasp_site = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, f"{self.pid}_grasp")
        self.depth = grasp_depth(self.v)
        self.events: dict[str, float] = {}

    # -- perception
    def p_pos(self) -> np.ndarray:
        return self.d.xpos[self.pbody].copy()

    def p_mat(self) -> np.ndarray:
        return self.d.xmat[self.pbody].reshape(3, 3).copy()

    def hole(self) -> np.ndarray:
        return self.d.site_xpos[self.hole_site].copy()

    def grasp_point(self) -> np.ndarray:
        return self.d.site_xpos[self.grasp_site].copy()

    def grip_closed(self) -> float:
        """Finger target for holding the product: a little inside its side faces."""
        return self.v.box[0] / 2 - GRIP_SQUEEZE

    def dur(self, base: float) -> float:
        return base * float(self.rng.uniform(0.92, 1.08))

    def mark(self, name: str) -> None:
        self.events[name] = self.rec.time

    # -- planning
    def top_grasp(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand pose grasping a product that lies flat, from above: fingers down, the
        hand's z axis along the product's tab direction (so turning the hand upright
        later brings the tab up), pinching across the product's width."""
        R = self.p_mat()
        if abs(R[2, 1]) < 0.9:
            raise RecordingError(f"{self.pid} does not lie flat (thickness axis z-component "
                                 f"{R[2, 1]:.2f}); cannot grasp it from above")
        y = np.array([0.0, 0.0, -1.0])
        z = R[:, 2].copy()
        z[2] = 0.0
        z /= np.linalg.norm(z)
        x = np.cross(y, z)
        q = matrix_to_quat(np.column_stack([x, y, z]))
        g = self.grasp_point()
        return g - self.depth * y, q

    def front_grasp(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand pose grasping an upright (hanging) product from the front (-y side)."""
        R = self.p_mat()
        if R[2, 2] < 0.9:
            raise RecordingError(f"{self.pid} is not upright; cannot grasp it from the front")
        y = R[:, 1].copy()
        y[2] = 0.0
        y /= np.linalg.norm(y)
        if y[1] < 0:
            y = -y
        z = np.array([0.0, 0.0, 1.0])
        x = np.cross(y, z)
        q = matrix_to_quat(np.column_stack([x, y, z]))
        g = self.grasp_point()
        return g - self.depth * y, q

    def hand_target_for(self, point_now: np.ndarray, point_goal: np.ndarray,
                        quat_goal: np.ndarray) -> np.ndarray:
        """Mocap position that brings a point rigidly attached to the hand (now at
        ``point_now``) to ``point_goal`` when the hand has orientation ``quat_goal``."""
        R_now = quat_to_matrix(self.hand.quat)
        local = R_now.T @ (point_now - self.hand.pos)
        lag = self.hand.target_pos - self.hand.pos     # weld offset, kept as is
        return point_goal - quat_to_matrix(quat_goal) @ local + lag

    def shift(self, delta: np.ndarray) -> np.ndarray:
        return self.hand.target_pos + np.asarray(delta, float)

    # -- reusable pieces
    def align(self, site_fn, goal: np.ndarray, times: int = 2, dur: float = 0.25,
              tol: float = 0.0005) -> Iterator[Segment]:
        """Closed-loop correction: move the hand so that a point it holds reaches ``goal``."""
        for _ in range(times):
            err = goal - site_fn()
            if np.linalg.norm(err) < tol:
                break
            yield Segment(dur, pos=self.shift(err), label="align")
            yield Segment(0.1)

    def pick_from_above(self, clear_z: float | None = None, lift_to: float | None = None,
                        approach_noise: float = 0.004) -> Iterator[Segment]:
        """Approach a product lying flat from above (fingertips 4 cm above ``clear_z``, e.g.
        the basket's rim, before descending vertically), grasp it and lift it."""
        p, q = self.top_grasp()
        hz = p[2] + 0.10
        if clear_z is not None:
            hz = max(hz, clear_z + FINGERTIP_Y + 0.04)
        yield Segment(self.dur(1.3), pos=[p[0], p[1], hz], quat=q, grip=FINGER_OPEN,
                      noise=approach_noise, label="approach")
        p, q = self.top_grasp()                   # re-look: the product may have moved
        yield Segment(self.dur(0.5), pos=[p[0], p[1], p[2] + 0.03], quat=q, label="descend")
        yield Segment(self.dur(0.4), pos=p, quat=q, label="descend")
        yield Segment(self.dur(0.45), grip=self.grip_closed(), label="close")
        yield Segment(0.15)
        self.mark("grasped")
        top = lift_to if lift_to is not None else hz
        yield Segment(self.dur(0.8), pos=self.shift([0, 0, top - self.hand.target_pos[2]]),
                      label="lift")

    def support_force(self, thing_id: str) -> float:
        """Upward contact force (N) that ``thing_id`` exerts on the product right now."""
        m, d, env = self.m, self.d, self.env
        k = env.index(thing_id)
        pi = env.index(self.pid)
        f6 = np.zeros(6)
        fz = 0.0
        for c in range(d.ncon):
            g1, g2 = d.contact.geom[c]
            t1, t2 = env.thing_of_geom[g1], env.thing_of_geom[g2]
            if {t1, t2} != {k, pi}:
                continue
            mujoco.mj_contactForce(m, d, c, f6)
            f = d.contact.frame[c].reshape(3, 3).T @ f6[:3]      # on geom2
            fz += f[2] if t2 == pi else -f[2]
        return fz

    def weight(self) -> float:
        return float(self.m.body_subtreemass[self.pbody]) * 9.81

    def lower_until_supported(self, supporter: str, step: float = 0.0005,
                              max_steps: int = 30) -> Iterator[Segment]:
        """Lower the held product in small steps until ``supporter`` carries most of it."""
        for _ in range(max_steps):
            if self.support_force(supporter) >= 0.6 * self.weight():
                break
            yield Segment(0.04, pos=self.shift([0, 0, -step]), label="lower")
        yield Segment(0.1)

    def release(self) -> Iterator[Segment]:
        """Open the hand briskly: both fingers let go at once, which does not push the
        product sideways (a slow opening re-centres it between the fingers)."""
        yield Segment(0.04, grip=FINGER_OPEN, label="release")
        yield Segment(self.dur(0.35), label="release")

    def put_down_at(self, spot: np.ndarray, clear_z: float | None = None) -> Iterator[Segment]:
        """Carry the held product (lying flat) over ``spot``, lower it there (its centre to
        ``spot``), let go and lift the hand clear of ``clear_z``."""
        q = self.hand.target_quat
        above = spot.copy()
        above[2] = max(spot[2] + 0.08, (clear_z or 0.0) + 0.06)
        yield Segment(self.dur(0.8), pos=self.hand_target_for(self.p_pos(), above, q), noise=0.003, label="transport")
        yield Segment(self.dur(0.7), pos=self.shift([0, 0, spot[2] - self.p_pos()[2]]), label="lower")
        self.mark("put_back")
        yield from self.release()
        top = max(self.hand.target_pos[2] + 0.08, (clear_z or 0.0) + FINGERTIP_Y + 0.04)
        yield Segment(self.dur(0.6), pos=self.shift([0, 0, top - self.hand.target_pos[2]]), label="retract")
        yield Segment(0.2)

    def bump_flat(self, clear_z: float | None = None) -> Iterator[Segment]:
        """Push a product lying flat by its bottom end along its length (+tab direction)
        with the closed fingers: it slides ~3 cm, interrupting its support."""
        R = self.p_mat()
        z = R[:, 2].copy()
        z[2] = 0
        z /= np.linalg.norm(z)
        end = self.p_pos() - z * self.v.half_height
        surface = self.p_pos()[2] - self.v.box[1] / 2
        tip_z = surface + max(0.005, self.v.box[1] / 2 - 0.003)
        _, q = self.top_grasp()
        start = end - z * (0.015 + 0.012)
        start[2] = tip_z + FINGERTIP_Y
        hz = start[2] + 0.08
        if clear_z is not None:
            hz = max(hz, clear_z + FINGERTIP_Y + 0.04)
        yield Segment(self.dur(1.2), pos=[start[0], start[1], hz], quat=q, grip=GRIP_CLOSE,
                      noise=0.004, label="approach_bump")
        yield Segment(self.dur(0.7), pos=start, label="descend_bump")
        push = float(self.rng.uniform(0.025, 0.035))
        self.mark("bump")
        yield Segment(self.dur(0.5), pos=start + z * (0.012 + push), label="bump")
        # back off horizontally first, so the fingertip does not drag the product along
        yield Segment(self.dur(0.25), pos=self.shift(-z * 0.012), label="withdraw_bump")
        yield Segment(self.dur(0.5), pos=self.shift([0, 0, max(0.08, hz - start[2])]),
                      grip=FINGER_OPEN, label="withdraw_bump")
        yield Segment(0.3)

    def bump_hanging(self) -> Iterator[Segment]:
        """Nudge a hanging product up from below with the closed fingers: the hole's top
        edge leaves the bar for a moment (contact lost), then the product drops back."""
        _, q = self.front_grasp()
        R = quat_to_matrix(q)
        y = R[:, 1]
        p = self.p_pos()
        bottom = p[2] - self.v.half_height
        under = p - y * 0.04
        under[2] = bottom - 0.03
        yield Segment(self.dur(1.2), pos=under - y * 0.09, quat=q, grip=GRIP_CLOSE, noise=0.004,
                      label="approach_bump")
        yield Segment(self.dur(0.5), pos=under, label="approach_bump")
        self.mark("bump")
        lift = float(self.rng.uniform(0.004, 0.006))
        top_of_fingers = 0.015
        yield Segment(self.dur(0.4), pos=under + [0, 0, 0.03 - top_of_fingers + lift], label="bump")
        yield Segment(self.dur(0.25), label="bump")
        yield Segment(0.08, pos=under, label="withdraw_bump")
        yield Segment(self.dur(0.4), pos=under - y * 0.09, label="withdraw_bump")
        yield Segment(self.dur(0.4))

    def drop_and_regrasp(self, quat: np.ndarray | None = None) -> Iterator[Segment]:
        """Glitch: over the floor, the grip loosens, the product falls; pick it up again.
        The product must be held flat (``quat``: hand orientation, fingers down)."""
        drop = np.array([self.rng.uniform(-0.1, 0.1), self.rng.uniform(0.22, 0.32),
                         self.rng.uniform(0.30, 0.38)])
        q = self.hand.target_quat if quat is None else quat
        # clear of the table first (at height), then down over the floor
        high = drop.copy()
        high[2] = max(self.p_pos()[2], E.BASKET_FLOOR_Z + E.BASKET_WALL_H + 0.06)
        yield Segment(self.dur(1.0), pos=self.hand_target_for(self.p_pos(), high, q), quat=q,
                      noise=0.004, label="transport")
        yield Segment(self.dur(0.7), pos=self.hand_target_for(self.p_pos(), drop, q),
                      noise=0.002, label="transport")
        self.mark("slip")
        # the grip relaxes until friction no longer carries the product: it slides out
        # between the fingertips (the fingers still touch it) and falls
        yield Segment(0.5, grip=self.v.box[0] / 2 - 0.0001, label="slip")
        yield Segment(1.0, pos=self.shift([0, 0, 0.06]), label="watch")
        self.mark("regrasp")
        yield from self.pick_from_above(lift_to=1.0)


# ============================================================================ scenarios
def _yaw(q_wxyz: np.ndarray, yaw: float) -> np.ndarray:
    return quat_mul(axis_angle_quat([0, 0, 1], yaw), q_wxyz)


def _lying_quat(yaw: float) -> np.ndarray:
    """Product lying flat on its back (thickness axis down), tab towards +y, yawed."""
    return _yaw(axis_angle_quat([1, 0, 0], -math.pi / 2), yaw)


def _set_product(ctx: Ctx, pos, quat) -> None:
    m, d = ctx.m, ctx.d
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{ctx.pid}_free")
    a = m.jnt_qposadr[jid]
    d.qpos[a:a + 3] = pos
    d.qpos[a + 3:a + 7] = np.asarray(quat) / np.linalg.norm(quat)
    d.qvel[m.jnt_dofadr[jid]:m.jnt_dofadr[jid] + 6] = 0


def setup_in_basket(ctx: Ctx) -> None:
    v = ctx.v
    c = np.array(E.BASKET_POS)
    pos = [c[0] + ctx.rng.uniform(-0.04, 0.04), c[1] + ctx.rng.uniform(-0.03, 0.0),
           E.BASKET_FLOOR_Z + v.box[1] / 2 + 0.0005]
    _set_product(ctx, pos, _lying_quat(math.radians(ctx.rng.uniform(-15, 15))))


def setup_on_table(ctx: Ctx) -> None:
    v = ctx.v
    pos = [ctx.rng.uniform(0.18, 0.32), ctx.rng.uniform(-0.36, -0.24),
           E.TABLE_TOP_Z + v.box[1] / 2 + 0.0005]
    _set_product(ctx, pos, _lying_quat(math.radians(ctx.rng.uniform(-20, 20))))


def setup_hanging(ctx: Ctx, bar: int, s: float) -> None:
    v = ctx.v
    p = E.bar_point(bar, s)
    top_of_hole = v.hole_z + E.HOLE_H / 2
    pos = p + np.array([0.0, 0.0, E.BAR_RADIUS - top_of_hole + 0.0003])
    _set_product(ctx, pos, [1, 0, 0, 0])


def script_hang(ctx: Ctx, bar: int, s_goal: float, interrupt: bool, glitch: bool, repeat: bool = False):
    yield Segment(ctx.dur(0.3))
    rim = E.BASKET_FLOOR_Z + E.BASKET_WALL_H
    if interrupt:
        yield from ctx.bump_flat(clear_z=rim)
    yield from ctx.pick_from_above(clear_z=rim, lift_to=rim + 0.13)
    if repeat:      # second thoughts: back into the basket, a little aside, and picked again
        c = np.array(E.BASKET_POS)
        spot = np.array([c[0] + ctx.rng.uniform(-0.05, 0.05), c[1] + ctx.rng.uniform(-0.04, 0.02),
                         E.BASKET_FLOOR_Z + ctx.v.box[1] / 2 + 0.006])
        yield from ctx.put_down_at(spot, clear_z=rim)
        yield from ctx.pick_from_above(clear_z=rim, lift_to=rim + 0.13)
    if glitch:
        yield from ctx.drop_and_regrasp()
    # transport, turning upright, to 5 cm in front of the bar's tip, hole on the bar axis
    pre = E.bar_point(bar, E.BAR_LENGTH + 0.05)
    q_up = _yaw(Q_UPRIGHT, math.radians(ctx.rng.uniform(-3, 3)))
    via = ctx.hand_target_for(ctx.hole(), pre + np.array([0, -0.10, 0.02]), q_up)
    mid = 0.5 * (ctx.hand.target_pos + via) + np.array([0, 0, 0.05])
    yield Segment(ctx.dur(1.0), pos=mid, noise=0.005, label="transport")
    yield Segment(ctx.dur(1.0), pos=ctx.hand_target_for(ctx.hole(), pre + np.array([0, -0.10, 0.02]), q_up),
                  quat=q_up, noise=0.004, label="transport")
    yield Segment(ctx.dur(0.6), pos=ctx.hand_target_for(ctx.hole(), pre, q_up), label="pre_thread")
    yield Segment(0.15)
    yield from ctx.align(ctx.hole, pre)
    # thread: along the bar axis, the bar passes through the middle of the hole
    ctx.mark("thread")
    goal = E.bar_point(bar, s_goal)
    yield Segment(ctx.dur(0.5), pos=ctx.shift((E.bar_point(bar, E.BAR_LENGTH - 0.01) - ctx.hole())),
                  noise=0.0003, label="thread")
    yield Segment(ctx.dur(0.7), pos=ctx.shift(goal - ctx.hole()), noise=0.0003, label="slide_on")
    # let the top edge of the hole come down onto the bar (until the bar takes the
    # product's weight: felt, not computed), then let go
    yield Segment(ctx.dur(0.25), pos=ctx.shift([0, 0, -(E.HOLE_H / 2 - E.BAR_RADIUS) + 0.001]),
                  label="lower_onto_bar")
    yield from ctx.lower_until_supported(f"ShelfMountingBar_{bar}")
    ctx.mark("release")
    yield from ctx.release()
    y = quat_to_matrix(ctx.hand.target_quat)[:, 1]
    yield Segment(ctx.dur(0.7), pos=ctx.shift(-y * 0.13), label="retract")
    yield Segment(ctx.dur(0.8), pos=HAND_HOME + ctx.rng.uniform(-0.05, 0.05, 3), quat=Q_UPRIGHT,
                  noise=0.004, label="retract")
    yield Segment(ctx.dur(0.6))


def script_unhang(ctx: Ctx, bar: int, interrupt: bool, glitch: bool, basket_goal: np.ndarray):
    v = ctx.v
    yield Segment(ctx.dur(0.3))
    if interrupt:
        yield from ctx.bump_hanging()
    p, q = ctx.front_grasp()
    y = quat_to_matrix(q)[:, 1]
    yield Segment(ctx.dur(1.2), pos=p - y * 0.10, quat=q, grip=FINGER_OPEN, noise=0.004,
                  label="approach")
    p, q = ctx.front_grasp()
    yield Segment(ctx.dur(0.7), pos=p, quat=q, label="approach")
    yield Segment(ctx.dur(0.45), grip=ctx.grip_closed(), label="close")
    yield Segment(0.15)
    # lift the hole's top edge off the bar: bar axis through the hole centre
    d = E.bar_direction(E.BAR_LAYOUT[bar][2])
    s_now = float(np.dot(ctx.hole() - E.bar_root(bar), d))
    yield Segment(ctx.dur(0.3), pos=ctx.shift(E.bar_point(bar, s_now) - ctx.hole()), label="lift_off")
    yield Segment(ctx.dur(0.9), pos=ctx.shift(E.bar_point(bar, E.BAR_LENGTH + 0.06) - ctx.hole()),
                  noise=0.0003, label="pull_off")
    yield Segment(ctx.dur(0.4), pos=ctx.shift([0, -0.08, 0.03]), label="pull_off")
    if glitch:
        yield from ctx.drop_and_regrasp(_yaw(Q_DOWN, math.radians(ctx.rng.uniform(-12, 12))))
    # transport over the basket, turning flat
    q_flat = _yaw(Q_DOWN, math.radians(ctx.rng.uniform(-12, 12)))
    above = basket_goal + np.array([0, 0, 0.22])
    yield Segment(ctx.dur(1.6), pos=ctx.hand_target_for(ctx.p_pos(), above, q_flat), quat=q_flat,
                  noise=0.005, label="transport")
    yield Segment(0.15)
    low = E.BASKET_FLOOR_Z + v.box[1] / 2 + 0.008
    yield Segment(ctx.dur(0.8), pos=ctx.shift([0, 0, low - ctx.p_pos()[2]]), label="lower")
    ctx.mark("release")
    yield from ctx.release()
    yield Segment(ctx.dur(0.7), pos=ctx.shift([0, 0, 0.18]), label="retract")
    yield Segment(ctx.dur(0.8), pos=HAND_HOME + ctx.rng.uniform(-0.05, 0.05, 3), quat=Q_UPRIGHT,
                  noise=0.004, label="retract")
    yield Segment(ctx.dur(0.6))


def script_place(ctx: Ctx, interrupt: bool, glitch: bool, goal: np.ndarray, yaw: float, repeat: bool = False):
    v = ctx.v
    yield Segment(ctx.dur(0.3))
    rim = E.BASKET_FLOOR_Z + E.BASKET_WALL_H     # keep the fingers above the basket
    if interrupt:
        yield from ctx.bump_flat(clear_z=rim)
    yield from ctx.pick_from_above(clear_z=rim, lift_to=E.TABLE_TOP_Z + 0.25)
    if repeat:      # put it down on the table a little further on, and pick it again
        spot = ctx.p_pos() + np.array([ctx.rng.uniform(0.03, 0.08), ctx.rng.uniform(-0.03, 0.03), 0.0])
        spot[2] = E.TABLE_TOP_Z + v.box[1] / 2 + 0.006
        yield from ctx.put_down_at(spot, clear_z=rim)
        yield from ctx.pick_from_above(clear_z=rim, lift_to=E.TABLE_TOP_Z + 0.25)
    if glitch:
        yield from ctx.drop_and_regrasp()
    q = _yaw(Q_DOWN, yaw)
    front = np.array([goal[0], E.BOARD_POS[1] - E.BOARD_HALF[1] - 0.15, E.BOARD_TOP_Z + 0.12])
    yield Segment(ctx.dur(1.3), pos=ctx.hand_target_for(ctx.p_pos(), front, q), quat=q,
                  noise=0.005, label="transport")
    above = np.array([goal[0], goal[1], E.BOARD_TOP_Z + 0.05])
    yield Segment(ctx.dur(0.9), pos=ctx.hand_target_for(ctx.p_pos(), above, q), noise=0.002,
                  label="transport")
    low = E.BOARD_TOP_Z + v.box[1] / 2 + 0.006
    yield Segment(ctx.dur(0.7), pos=ctx.shift([0, 0, low - ctx.p_pos()[2]]), label="lower")
    ctx.mark("release")
    yield from ctx.release()
    yield Segment(ctx.dur(0.5), pos=ctx.shift([0, 0, 0.06]), label="retract")
    yield Segment(ctx.dur(0.6), pos=ctx.shift([0, -0.30, 0.0]), label="retract")
    yield Segment(ctx.dur(0.5), pos=ctx.shift([0, -0.05, 1.05 - ctx.hand.target_pos[2]]),
                  label="retract")
    yield Segment(ctx.dur(0.8), pos=HAND_HOME + ctx.rng.uniform(-0.05, 0.05, 3), quat=Q_UPRIGHT,
                  noise=0.004, label="retract")
    yield Segment(ctx.dur(0.5))


def _with_pauses(script, rng: np.random.Generator, chance: float):
    """The script with a pause (the hand stays, 0.3-1.2 s) after a labelled step, by ``chance``."""
    for seg in script:
        yield seg
        if seg.label in ("close", "lift", "transport", "lower", "release", "slide_on", "pull_off") \
                and rng.random() < chance:
            yield Segment(float(rng.uniform(0.3, 1.2)), label="pause")


# ============================================================================ API
def _check(trace: dict, scenario: str, pid: str, goal_supporter: str, extra: dict) -> None:
    """The goal must hold at the end on the detected states."""
    def holds(st):
        return st["end"] is None
    final = [s for s in trace["states"] if holds(s)]
    sup = [s for s in final if s["type"] == "support" and s["supported"] == pid]
    if not any(s["supporter"] == goal_supporter for s in sup):
        raise RecordingError(
            f"{trace['id']}: at the end {pid} is not supported by {goal_supporter} "
            f"(final supports: {[s['supporter'] for s in sup] or 'none'}; "
            f"product at {extra.get('final_pos')})")
    if any(s["type"] == "grasp" for s in final):
        raise RecordingError(f"{trace['id']}: the product is still grasped at the end")
    if scenario == "unhang" and not any(
            s["type"] == "containment" and s["contained"] == pid for s in final):
        raise RecordingError(f"{trace['id']}: {pid} is not in the basket at the end")
    if scenario == "hang":
        on_bar = [s for s in final if s["type"] == "support" and s["supported"] == pid
                  and s["supporter"].startswith("ShelfMountingBar_")]
        if len(on_bar) != 1:
            raise RecordingError(f"{trace['id']}: product hangs from {len(on_bar)} bars")


def _check_options(trace: dict, pid: str, interrupt: bool, glitch: bool, repeat: bool = False) -> None:
    """The physics must really have done what the options ask for."""
    sts = trace["states"]
    grasps = [s for s in sts if s["type"] == "grasp" and s["object"] == pid]
    if repeat:
        if len(grasps) != 2:
            raise RecordingError(f"{trace['id']}: {len(grasps)} grasps, not 2 (put back and picked again)")
        return
    if interrupt:
        first = next(s for s in sts if s["type"] == "support" and s["supported"] == pid)
        same = [s for s in sts if s["type"] == "support" and s["supported"] == pid
                and s["supporter"] == first["supporter"]
                and (not grasps or s["start"] < grasps[0]["start"])]
        if len(same) != 2:
            raise RecordingError(f"{trace['id']}: the bump gave {len(same)} support states over "
                                 f"({pid}, {first['supporter']}) before the grasp, not 2")
    if glitch:
        if len(grasps) != 2:
            raise RecordingError(f"{trace['id']}: {len(grasps)} grasps, not 2 (slip and re-grasp)")
        floor = [s for s in sts if s["type"] == "contact" and set(s["objects"]) == {pid, "Floor_0"}
                 and grasps[0]["end"] <= s["start"] < grasps[1]["start"]]
        if not floor:
            raise RecordingError(f"{trace['id']}: the product did not touch the floor between grasps")
    elif len(grasps) != 1:
        raise RecordingError(f"{trace['id']}: {len(grasps)} grasps, expected 1")


def record(scenario: str, seed: int, *, interrupt: bool = False, glitch: bool = False,
           variant: str | None = None, trace_id: str | None = None,
           full_static_tf: bool = False, return_recorder: bool = False, repeat: bool = False,
           support_while_grasped: bool = False, pauses: float = 0.0, rng: np.random.Generator | None = None):
    """Record one scripted demonstration and return its ``nrp-trace/1`` dict.

    ``variant`` (``healingsalve``, ``hangingdummy``, ``batterypack``) is drawn from the
    seed unless given.  Raises :class:`RecordingError` when the demonstration fails in
    the physics (the goal does not hold on the detected states at the end).

    For realistic recordings (:mod:`nrp.sim.demo.realistic`): ``repeat`` puts the product
    back where it was picked from and picks it again (hang, place: several tasks);
    ``support_while_grasped`` detects support as a VR engine does, also while the hand holds
    the object (so a support ends when the object is lifted, before its contact ends);
    ``pauses`` is the chance that the demonstrator stops for a moment (0.3-1.2 s) after a
    step; ``rng`` replaces the seed's random numbers."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {SCENARIOS}")
    if repeat and scenario == "unhang":
        raise ValueError("repeat: hang and place only")
    if rng is None:
        rng = np.random.default_rng([int(seed), SCENARIOS.index(scenario), int(interrupt), int(glitch)])
    keys = list(E.VARIANTS)
    vkey = variant if variant is not None else keys[int(rng.integers(len(keys)))]
    if vkey not in E.VARIANTS:
        raise ValueError(f"unknown variant {vkey!r}; expected one of {keys}")
    env = E.build_env(vkey)
    data = mujoco.MjData(env.model)
    hand = ScriptedHand(env.model, data, rng)
    rec = Recorder(env, data, hand, support_while_grasped=support_while_grasped)
    ctx = Ctx(env, data, hand, rng, rec)
    home = HAND_HOME + rng.uniform(-0.05, 0.05, 3)
    hand.reset(home, Q_UPRIGHT, FINGER_OPEN)

    bar = int(rng.integers(len(E.BAR_LAYOUT)))
    goal_supporter = {"hang": f"ShelfMountingBar_{bar}", "unhang": "ShoppingBasket_0",
                      "place": "ShelfBoard_0"}[scenario]
    if scenario == "hang":
        setup_in_basket(ctx)
        script = script_hang(ctx, bar, float(rng.uniform(0.075, 0.12)), interrupt, glitch, repeat)
        what = f"{env.product_id} from the basket onto a mounting bar"
    elif scenario == "unhang":
        setup_hanging(ctx, bar, float(rng.uniform(0.075, 0.12)))
        c = np.array(E.BASKET_POS)
        bgoal = np.array([c[0] + rng.uniform(-0.04, 0.04), c[1] + rng.uniform(-0.04, 0.02), 0.0])
        bgoal[2] = E.BASKET_FLOOR_Z
        script = script_unhang(ctx, bar, interrupt, glitch, bgoal)
        what = f"{env.product_id} from a mounting bar into the basket"
    else:
        goal = np.array([rng.uniform(-0.35, 0.35), rng.uniform(0.77, 0.81), 0.0])
        setup_on_table(ctx)
        script = script_place(ctx, interrupt, glitch, goal, math.radians(rng.uniform(-15, 15)), repeat)
        what = f"{env.product_id} from the table onto the shelf board"
    mujoco.mj_forward(env.model, data)
    rec.run(_with_pauses(script, rng, pauses) if pauses > 0 else script)

    flags = "".join(["_interrupted" if interrupt else "", "_glitch" if glitch else ""])
    tid = trace_id or f"{scenario}{flags}_{vkey}_s{int(seed):04d}"
    desc = (f"Scripted MuJoCo demonstration ({scenario}{', interrupted' if interrupt else ''}"
            f"{', with a slip' if glitch else ''}, seed {seed}): {what}.")
    trace = rec.trace(tid, task=TASKS[scenario], description=desc, full_static_tf=full_static_tf)
    _check(trace, scenario, env.product_id, goal_supporter,
           {"final_pos": np.round(ctx.p_pos(), 3).tolist()})
    _check_options(trace, env.product_id, interrupt, glitch, repeat)
    if return_recorder:
        return trace, rec, ctx
    return trace


def save_trace(trace: dict, path: str | Path) -> Path:
    """Write a trace as compact JSON (gzip-compressed when the name ends ``.gz``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(trace, separators=(",", ":"), allow_nan=False)
    if path.name.endswith(".gz"):
        with gzip.open(path, "wt", encoding="utf-8") as f:
            f.write(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def main_record(scenario: str, seed: int, out: str | Path, interrupt: bool = False,
                glitch: bool = False) -> dict:
    """Entry point for ``nrp record --scenario hang --seed 7 -o demo.json``: record and
    save one demonstration; returns the trace (raises RecordingError on failure)."""
    trace = record(scenario, int(seed), interrupt=interrupt, glitch=glitch)
    save_trace(trace, out)
    return trace
