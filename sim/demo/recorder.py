"""Run a scripted demonstration in MuJoCo and detect its force-dynamic states.

The recorder steps the physics (600 Hz), drives the scripted hand, and samples at 30 Hz.
Between two samples it accumulates, over every physics step, which tracked things touch
(from MuJoCo's contact list, geom -> body -> thing), the contact forces between them, and
which fingers touch which object.  After the run, states are *detected* from those
series -- nothing in a trace's ``states`` is written by hand:

contact(X, Y)
    some MuJoCo contact between a geom of X and a geom of Y in the sample interval.
grasp(O, hand)
    both fingers touch O and squeeze it from opposite sides (each finger's contact force
    on O has at least ``SQUEEZE_FORCE`` N along the hand's closing axis, towards the
    other finger) during at least half of the interval's physics steps, and O
    moves with the hand: O's pose expressed in the hand frame changes by less than
    ``GRASP_LIN`` m/s and ``GRASP_ANG`` rad/s (finite differences between samples, mean
    over the last ``GRASP_WINDOW`` samples).
support(A, B)
    A touches B, A is not grasped, A is at rest relative to B -- its pose in B's frame
    changed by less than ``SUPPORT_LIN`` m/s and ``SUPPORT_ANG`` rad/s between every two
    samples of the last ``SUPPORT_WINDOW`` (so the turning point of a swing is not
    rest, and a state never ends before the motion that ends it) -- and B's contact force
    on A pushes upwards with at least ``SUPPORT_FORCE_FRACTION`` of A's weight (with
    ``support_while_grasped``, as in VR engines, a held object counts too) (so a side
    contact, e.g. leaning against a wall, is a contact but not a support; resting on and
    hanging from both carry weight).
containment(O, basket)
    O's frame origin (the centre of its bounding box) lies inside the basket's inner
    AABB, expressed in the basket frame.

Every raw boolean series is debounced: gaps shorter than ``MIN_GAP`` samples are
bridged, then runs shorter than ``MIN_RUN`` samples are dropped.  A state that is
interrupted for ``MIN_GAP`` samples or more becomes two states.  A state's ``start`` is
the time of its first sample, its ``end`` the time of the first sample at which it no
longer holds, or ``null`` when it still holds at the last sample.  A warm-up period
(the scene settles before the recording starts) is simulated and analysed, but only
``t >= 0`` is written; states already holding at ``t = 0`` start at 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator

import mujoco
import numpy as np

from nrp.formats.errors import NrpError
from nrp.sim.demo import env as E
from nrp.sim.demo.hand import ScriptedHand, Segment
from nrp.sim.geometry import quat_angle

SAMPLE_HZ = 30
SUPPORT_LIN = 0.02          # m/s
SUPPORT_ANG = 0.5           # rad/s
SUPPORT_WINDOW = 4          # samples: at rest = slow during the last 4 samples (0.13 s)
GRASP_WINDOW = 3            # samples: mean relative speed over the last 3 samples
SUPPORT_FORCE_FRACTION = 0.2
GRASP_LIN = 0.05            # m/s
GRASP_ANG = 1.0             # rad/s
GRASP_FINGER_FRACTION = 0.5
SQUEEZE_FORCE = 0.3         # N, per finger, along the hand's closing axis
MIN_RUN = 2                 # samples
MIN_GAP = 2                 # samples
ROUND = 5
G = 9.81


class RecordingError(NrpError):
    """A scripted demonstration did not do what it should have done in the physics."""

    def __init__(self, message: str):
        super().__init__("", message)


def debounce(x: np.ndarray, min_run: int = MIN_RUN, min_gap: int = MIN_GAP) -> np.ndarray:
    """Bridge gaps shorter than ``min_gap`` between True runs, then drop True runs
    shorter than ``min_run``."""
    x = np.asarray(x, bool).copy()
    n = len(x)
    runs = _runs(x)
    for (a0, a1), (b0, _b1) in zip(runs, runs[1:]):
        if b0 - a1 < min_gap:          # gap = samples in [a1, b0)
            x[a1:b0] = True
    for a0, a1 in _runs(x):
        if a1 - a0 < min_run:
            x[a0:a1] = False
    assert len(x) == n
    return x


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges [i, j) of True runs."""
    out = []
    i = 0
    n = len(x)
    while i < n:
        if x[i]:
            j = i
            while j < n and x[j]:
                j += 1
            out.append((i, j))
            i = j
        else:
            i += 1
    return out


def _smooth(v: np.ndarray, width: int = 3) -> np.ndarray:
    """Centred moving average over ``width`` (odd) samples, edges padded."""
    v = np.asarray(v, float)
    h = width // 2
    if h == 0 or len(v) == 0:
        return v
    p = np.concatenate([np.full(h, v[0]), v, np.full(h, v[-1])])
    return np.convolve(p, np.ones(width) / width, mode="valid")


def _trailing(v: np.ndarray, width: int, how: str = "mean") -> np.ndarray:
    """Mean or max over the last ``width`` samples (causal: a change between samples
    k-1 and k shows first at sample k, never earlier)."""
    v = np.asarray(v, float)
    if width <= 1 or len(v) == 0:
        return v
    p = np.concatenate([np.full(width - 1, v[0]), v])
    win = np.lib.stride_tricks.sliding_window_view(p, width)
    return win.max(axis=1) if how == "max" else win.mean(axis=1)


def _mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def _pose_out(pos: np.ndarray, quat_wxyz: np.ndarray, prev: list | None = None) -> list:
    """MuJoCo pose -> [x, y, z, qx, qy, qz, qw] (scalar last), unit, sign-continuous."""
    q = np.asarray(quat_wxyz, float)
    q = q / np.linalg.norm(q)
    xyzw = np.array([q[1], q[2], q[3], q[0]])
    if prev is not None:
        if float(np.dot(xyzw, prev[3:7])) < 0:
            xyzw = -xyzw
    elif xyzw[3] < 0:
        xyzw = -xyzw
    return [_r(v) for v in pos] + [_r(v) for v in xyzw]


def _r(v, nd: int = ROUND) -> float:
    """Round for the file; ``+ 0.0`` turns -0.0 into 0.0."""
    return round(float(v), nd) + 0.0


@dataclass
class Samples:
    t: list = field(default_factory=list)                  # recording time (warm-up < 0)
    pos: dict = field(default_factory=dict)                # thing index -> list of xyz
    quat: dict = field(default_factory=dict)               # thing index -> list of wxyz
    contact: dict = field(default_factory=dict)            # (i, j) i<j -> list of fraction
    force: dict = field(default_factory=dict)              # (a, b) -> list of world force on a from b
    fingers: dict = field(default_factory=dict)            # obj index -> list of both-finger fraction
    wrench: list = field(default_factory=list)             # hand contact wrench


class Recorder:
    """Runs one scripted episode in one environment and turns it into a trace."""

    def __init__(self, env: E.DemoEnv, data: mujoco.MjData, hand: ScriptedHand,
                 sample_hz: int = SAMPLE_HZ, support_while_grasped: bool = False):
        self.env = env
        self.m = env.model
        self.d = data
        self.hand = hand
        self.dt = self.m.opt.timestep
        self.substeps = int(round(1.0 / (sample_hz * self.dt)))
        if abs(self.substeps * self.dt * sample_hz - 1.0) > 1e-6:
            raise ValueError("physics rate must be a multiple of the sample rate")
        self.sample_dt = self.substeps * self.dt
        self.support_while_grasped = support_while_grasped
        self.body_of = [mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, th.body)
                        if th.body != "world" else 0 for th in env.things]
        self.dynamic = [i for i, th in enumerate(env.things) if th.dynamic]
        self.objects = [i for i, th in enumerate(env.things) if th.dynamic and not th.is_agent_part]
        self.S = Samples()
        self._k = 0            # physics steps done
        self.t_offset = 0.0    # recording time = k*dt - t_offset
        self._reset_acc()
        self.segments: list[tuple[float, float, str]] = []

    # ------------------------------------------------------------------ stepping
    def _reset_acc(self) -> None:
        self._acc_contact: dict = {}
        self._acc_force: dict = {}
        self._acc_fing: dict = {}
        self._acc_wrench = np.zeros(6)
        self._acc_n = 0

    def _accumulate(self) -> None:
        m, d, env = self.m, self.d, self.env
        n = d.ncon
        self._acc_n += 1
        if n == 0:
            return
        geoms = d.contact.geom[:n]
        things = env.thing_of_geom[geoms]
        seen = set()
        left: dict[int, np.ndarray] = {}      # object -> force of the left finger on it
        right: dict[int, np.ndarray] = {}
        f6 = np.zeros(6)
        hb = self.body_of[env.hand_index]
        hand_pos = d.xpos[hb]
        for c in range(n):
            ti, tj = int(things[c, 0]), int(things[c, 1])
            if ti < 0 or tj < 0 or ti == tj:
                continue
            key = (ti, tj) if ti < tj else (tj, ti)
            seen.add(key)
            g1, g2 = int(geoms[c, 0]), int(geoms[c, 1])
            mujoco.mj_contactForce(m, d, c, f6)
            fr = d.contact.frame[c].reshape(3, 3)
            f_on_2 = fr.T @ f6[:3]             # force of geom1 on geom2, world frame
            self._acc_force[(tj, ti)] = self._acc_force.get((tj, ti), 0) + f_on_2
            self._acc_force[(ti, tj)] = self._acc_force.get((ti, tj), 0) - f_on_2
            # g1's finger pushes the object (geom2) with f_on_2; g2's with -f_on_2
            for g, other, f_obj in ((g1, tj, f_on_2), (g2, ti, -f_on_2)):
                if g == env.left_finger_geom:
                    left[other] = left.get(other, 0) + f_obj
                elif g == env.right_finger_geom:
                    right[other] = right.get(other, 0) + f_obj
            if ti == env.hand_index or tj == env.hand_index:
                f_hand = f_on_2 if tj == env.hand_index else -f_on_2
                rx, ry, rz = d.contact.pos[c] - hand_pos
                fx, fy, fz = f_hand
                w = self._acc_wrench
                w[0] += fx
                w[1] += fy
                w[2] += fz
                w[3] += ry * fz - rz * fy
                w[4] += rz * fx - rx * fz
                w[5] += rx * fy - ry * fx
        for key in seen:
            self._acc_contact[key] = self._acc_contact.get(key, 0) + 1
        # squeeze: the left finger (hand -x side) pushes the object towards +x, the right
        # finger towards -x, each with at least SQUEEZE_FORCE
        x_h = d.xmat[hb].reshape(3, 3)[:, 0]
        for o, fl in left.items():
            fr_ = right.get(o)
            if fr_ is not None and float(fl @ x_h) >= SQUEEZE_FORCE and float(fr_ @ x_h) <= -SQUEEZE_FORCE:
                self._acc_fing[o] = self._acc_fing.get(o, 0) + 1

    def _sample(self) -> None:
        S, d = self.S, self.d
        n = max(self._acc_n, 1)
        idx = len(S.t)
        S.t.append(self._k * self.dt - self.t_offset)
        for i in self.dynamic:
            b = self.body_of[i]
            S.pos.setdefault(i, []).append(d.xpos[b].copy())
            S.quat.setdefault(i, []).append(d.xquat[b].copy())
        for key in set(S.contact) | set(self._acc_contact):
            S.contact.setdefault(key, [0.0] * idx).append(self._acc_contact.get(key, 0) / n)
        for key in set(S.force) | set(self._acc_force):
            S.force.setdefault(key, [np.zeros(3)] * idx).append(
                np.asarray(self._acc_force.get(key, np.zeros(3))) / n)
        for o in self.objects:
            S.fingers.setdefault(o, []).append(self._acc_fing.get(o, 0) / n)
        S.wrench.append(self._acc_wrench / n)
        self._reset_acc()

    def step(self) -> None:
        self.hand.apply(self._k * self.dt)
        mujoco.mj_step(self.m, self.d)
        self._k += 1
        self._accumulate()
        if self._k % self.substeps == 0:
            self._sample()

    @property
    def time(self) -> float:
        """Recording time now (negative during warm-up)."""
        return self._k * self.dt - self.t_offset

    def run_segment(self, seg: Segment) -> None:
        t0 = self._k * self.dt
        self.hand.begin(seg, t0)
        nsteps = max(1, int(round(seg.duration / self.dt)))
        start = self.time
        for _ in range(nsteps):
            self.step()
        if seg.label:
            self.segments.append((start, self.time, seg.label))

    def run(self, script: Iterable[Segment] | Iterator[Segment], warmup: float = 0.5,
            max_time: float = 30.0) -> None:
        """Warm up (scene settles, sampled but not written), then run the script.  The
        script is a generator: it runs between segments, so it can read the simulation
        state to plan the next segment (closed loop, like a human watching the scene)."""
        mujoco.mj_forward(self.m, self.d)
        self.t_offset = warmup
        n_warm = int(round(warmup / self.sample_dt)) * self.substeps
        self.hand.begin(Segment(duration=warmup), 0.0)
        for _ in range(n_warm):
            self.step()
        for seg in script:
            self.run_segment(seg)
            if self.time > max_time:
                raise RecordingError(f"script exceeded {max_time} s")
        # make sure the last segment ends on a sample
        while self._k % self.substeps:
            self.step()

    # ------------------------------------------------------------------ detection
    def _rel_motion(self, a: int, b: int | None, width: int = 3,
                    how: str = "mean") -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular speed of thing a relative to thing b (None/static: world),
        per sample, from finite differences of a's pose in b's frame, averaged over
        ``width`` samples."""
        S = self.S
        n = len(S.t)
        pa = np.array(S.pos[a])
        qa = np.array(S.quat[a])
        if b is not None and b in S.pos:
            pb = np.array(S.pos[b])
            qb = np.array(S.quat[b])
            rel_p = np.empty_like(pa)
            rel_q = np.empty_like(qa)
            for k in range(n):
                R = _mat(qb[k])
                rel_p[k] = R.T @ (pa[k] - pb[k])
                qc = np.array([qb[k][0], -qb[k][1], -qb[k][2], -qb[k][3]])
                out = np.zeros(4)
                mujoco.mju_mulQuat(out, qc, qa[k])
                rel_q[k] = out
        else:
            rel_p, rel_q = pa, qa
        lin = np.zeros(n)
        ang = np.zeros(n)
        if n > 1:
            lin[1:] = np.linalg.norm(np.diff(rel_p, axis=0), axis=1) / self.sample_dt
            ang[1:] = [quat_angle(rel_q[k - 1], rel_q[k]) / self.sample_dt for k in range(1, n)]
            lin[0], ang[0] = lin[1], ang[1]
        return _trailing(lin, width, how), _trailing(ang, width, how)

    def detect(self) -> dict[tuple, np.ndarray]:
        """Debounced boolean series per state key:
        ("contact", i, j) i<j, ("grasp", obj, hand), ("support", a, b), ("containment", o, c)."""
        env, S = self.env, self.S
        n = len(S.t)
        out: dict[tuple, np.ndarray] = {}
        contact_raw = {k: np.array(v) > 0 for k, v in S.contact.items()}
        for (i, j), x in contact_raw.items():
            out[("contact", i, j)] = debounce(x)
        h = env.hand_index
        grasp = {}
        for o in self.objects:
            lin, ang = self._rel_motion(o, h, GRASP_WINDOW)
            both = np.array(S.fingers[o]) >= GRASP_FINGER_FRACTION
            g = debounce(both & (lin < GRASP_LIN) & (ang < GRASP_ANG))
            grasp[o] = g
            out[("grasp", o, h)] = g
        for a in self.objects:
            mass = float(self.m.body_subtreemass[self.body_of[a]])
            for (i, j), x in contact_raw.items():
                if a not in (i, j):
                    continue
                b = j if i == a else i
                lin, ang = self._rel_motion(a, b if env.things[b].dynamic else None,
                                            SUPPORT_WINDOW, "max")
                fz = np.array([f[2] for f in S.force.get((a, b), [np.zeros(3)] * n)])
                carries = _smooth(fz, 3) >= SUPPORT_FORCE_FRACTION * mass * G
                # a held object is never supported by the hand that holds it
                free = np.ones(n, bool) if self.support_while_grasped and b != h else ~grasp[a]
                raw = x & free & (lin < SUPPORT_LIN) & (ang < SUPPORT_ANG) & carries
                out[("support", a, b)] = debounce(raw)
        lo, hi = E.basket_interior()
        c = env.basket_index
        bb = self.body_of[c]
        Rb = self.d.xmat[bb].reshape(3, 3).copy()
        pb = self.d.xpos[bb].copy()
        for o in self.objects:
            P = (np.array(S.pos[o]) - pb) @ Rb        # into the basket frame
            inside = np.all((P >= lo) & (P <= hi), axis=1)
            out[("containment", o, c)] = debounce(inside)
        return out

    def states(self) -> list[dict]:
        """The detected states as nrp-trace/1 state dicts (t >= 0 only)."""
        env, S = self.env, self.S
        t = np.array(S.t)
        i0 = int(np.searchsorted(t, -1e-9))
        n = len(t)
        ids = [th.id for th in env.things]
        rows = []
        for key, x in self.detect().items():
            kind = key[0]
            for a0, a1 in _runs(x):
                if a1 <= i0:
                    continue
                start = max(0.0, float(t[a0]))
                end = None if a1 >= n else float(t[a1])
                if kind == "contact":
                    roles = {"objects": [ids[key[1]], ids[key[2]]]}
                elif kind == "grasp":
                    roles = {"object": ids[key[1]], "gripper": ids[key[2]]}
                elif kind == "support":
                    roles = {"supported": ids[key[1]], "supporter": ids[key[2]]}
                else:
                    roles = {"contained": ids[key[1]], "container": ids[key[2]]}
                rows.append((start, {"type": kind, **roles, "start": round(start, ROUND),
                                     "end": None if end is None else round(end, ROUND)}))
        order = {"contact": 0, "support": 1, "containment": 2, "grasp": 3}
        rows.sort(key=lambda r: (r[0], order[r[1]["type"]], str(r[1])))
        out = []
        for k, (_, st) in enumerate(rows):
            out.append({"id": f"st{k}", **st})
        return out

    # ------------------------------------------------------------------ output
    def trace(self, trace_id: str, *, task: str | None = None, description: str | None = None,
              full_static_tf: bool = False) -> dict:
        env, S, d = self.env, self.S, self.d
        t = np.array(S.t)
        i0 = int(np.searchsorted(t, -1e-9))
        ts = [_r(x) for x in t[i0:]]
        tf = {}
        for i, th in enumerate(env.things):
            if th.dynamic:
                poses = []
                prev = None
                for k in range(i0, len(t)):
                    prev = _pose_out(S.pos[i][k], S.quat[i][k], prev)
                    poses.append(prev)
                tf[th.frame] = {"t": list(ts), "pose": poses}
            else:
                b = self.body_of[i]
                pose = _pose_out(d.xpos[b], d.xquat[b])
                tt = list(ts) if full_static_tf else [ts[0], ts[-1]]
                tf[th.frame] = {"t": tt, "pose": [list(pose) for _ in tt]}
        wrench = {E.HAND_FRAME: {"t": list(ts),
                                 "wrench": [[_r(v, 4) for v in w] for w in S.wrench[i0:]]}}
        objects = []
        for th in env.things:
            if th.is_agent_part:
                continue
            o = {"id": th.id, "type": th.type, "frame": th.frame}
            if th.size is not None:
                o["size"] = list(th.size)
            if th.features:
                o["features"] = [{"id": f.id, "type": f.type, "pose": list(f.pose)}
                                 for f in th.features]
            objects.append(o)
        hand = env.things[env.hand_index]
        trace = {
            "format": "nrp-trace/1",
            "id": trace_id,
        }
        if description:
            trace["description"] = description
        trace["environment"] = "vr-supermarket"
        if task:
            trace["task"] = task
        trace.update({
            "agents": [{"id": E.AGENT_ID, "type": "dul:Person",
                        "parts": [{"id": hand.id, "type": hand.type, "frame": hand.frame}]}],
            "objects": objects,
            "states": self.states(),
            "actions": [],
            "tf": tf,
            "wrench": wrench,
        })
        return trace
