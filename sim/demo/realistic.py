"""Realistic recordings: demonstrations as a VR rig, motion capture or another simulator
would write them, whose state changes do not line up to the frame.

``nrp record --realistic SEED`` (:func:`record_realistic`) draws a :class:`Profile` from the
seed and records the scenario with it. Some of it happens in the physics (the scripted
demonstrator's behaviour), some in the segmentation (how the recorder turns contacts into
states):

* in the physics: *pauses* (the hand stops for 0.3-1.2 s after a step), *several tasks*
  (hang, place: the product is put back and picked again), the VR convention for
  *support* (a held object resting on something is still supported by it, so a support
  ends when the object is lifted and its contact ends a little later);
* in the segmentation, applied to the detected states: *lags* (each state change is
  reported up to ``lag`` samples late, independently, so related changes no longer meet),
  *flicker* (a contact of the product or of the hand is lost for one or two samples while
  it slides or carries), a *regrasp* (the grasp is lost for 3-4 samples in mid-air while
  the fingers keep touching), and *jitter* (tracking noise on every moving frame);
* either *hand*: the demonstrating hand is the right or the left one (``Avatar_0_LeftHand``,
  frame ``left_hand``), the other hand is tracked idle at the avatar's side.

The profile's choices are in the trace's ``description``. Usage::

    from nrp.sim.demo.realistic import profile_for, record_realistic
    profile_for(7)                          # Profile(scenario='place', hand='left', ...)
    trace = record_realistic(7)             # an nrp-trace/1 dict
    trace = record_realistic(7, "hang")     # the scenario given, the rest drawn from the seed
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nrp.sim.demo import env as E
from nrp.sim.demo.record import SCENARIOS, record, save_trace
from nrp.sim.demo.recorder import SAMPLE_HZ, RecordingError

__all__ = ["Profile", "RecordingError", "main_realistic", "profile_for", "record_realistic", "segmentation_noise"]

SAMPLE_DT = 1.0 / SAMPLE_HZ
OTHER_HAND = {"right": ("Avatar_0_LeftHand", "left_hand"), "left": ("Avatar_0_RightHand", "right_hand")}


@dataclass(frozen=True)
class Profile:
    """What a realistic recording does differently (module docs); counts are in samples (30 Hz)."""

    scenario: str
    variant: str
    hand: str                  # "right" or "left"
    lag: int                   # state changes reported up to this many samples late
    flicker: int               # one- or two-sample gaps in each sliding or carrying contact, at most
    regrasp: bool              # the grasp is lost for 3-4 samples in mid-air
    jitter: float              # m, tracking noise (standard deviation) on the moving frames
    pauses: float              # chance of a pause after a step
    repeat: bool               # several tasks: put back and picked again
    support_while_grasped: bool

    def describe(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in asdict(self).items())


def profile_for(seed: int, scenario: str | None = None) -> Profile:
    """The profile of realistic seed ``seed`` (scenario drawn too unless given)."""
    rng = np.random.default_rng([int(seed), 4242])
    drawn = SCENARIOS[int(rng.integers(len(SCENARIOS)))]
    scenario = scenario or drawn
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {SCENARIOS}")
    variants = list(E.VARIANTS)
    return Profile(
        scenario=scenario,
        variant=variants[int(rng.integers(len(variants)))],
        hand="left" if rng.random() < 0.5 else "right",
        lag=int(rng.integers(0, 4)),
        flicker=int(rng.integers(0, 4)),
        regrasp=bool(rng.random() < 0.35),
        jitter=float(rng.choice([0.0, 0.0002, 0.0005])),
        pauses=float(rng.choice([0.0, 0.15, 0.3])),
        repeat=bool(scenario != "unhang" and rng.random() < 0.3),
        support_while_grasped=bool(rng.random() < 0.5),
    )


def record_realistic(seed: int, scenario: str | None = None, *, trace_id: str | None = None) -> dict:
    """Record realistic seed ``seed`` (module docs) and return the ``nrp-trace/1`` dict.

    Raises :class:`~nrp.sim.demo.recorder.RecordingError` if the demonstration fails in the
    physics (as :func:`nrp.sim.demo.record.record`)."""
    profile = profile_for(seed, scenario)
    rng = np.random.default_rng([int(seed), 4243, SCENARIOS.index(profile.scenario)])
    tid = trace_id or f"realistic_{profile.scenario}_{profile.variant}_s{int(seed):04d}"
    trace = record(profile.scenario, seed, variant=profile.variant, trace_id=tid, repeat=profile.repeat,
                   support_while_grasped=profile.support_while_grasped, pauses=profile.pauses, rng=rng)
    noise = np.random.default_rng([int(seed), 4244])
    trace["states"] = segmentation_noise(trace["states"], profile, noise)
    _jitter(trace, profile.jitter, noise)
    _hands(trace, profile.hand)
    trace["description"] = (f"Realistic scripted MuJoCo demonstration (seed {seed}; {profile.describe()}): "
                            + trace.get("description", ""))
    return trace


# ------------------------------------------------------------------ segmentation
def _hand_id(states: list[dict]) -> str | None:
    return next((s["gripper"] for s in states if s["type"] == "grasp"), None)


def segmentation_noise(states: list[dict], profile: Profile, rng: np.random.Generator) -> list[dict]:
    """The detected ``states`` as a less exact segmenter reports them (module docs): lags,
    flicker and a regrasp. Returns new state dicts, renumbered ``st0, st1, ...`` by start."""
    out = [dict(s) for s in states]
    hand = _hand_id(out)
    product = next((s["object"] for s in out if s["type"] == "grasp"), None)
    if profile.regrasp and hand is not None:
        out = _regrasp(out, product, hand, rng)
    if profile.flicker:
        out = _flicker(out, product, profile.flicker, rng)
    if profile.lag:
        for s in out:
            for key in ("start", "end"):
                t = s[key]
                if t is not None and t > 0:
                    s[key] = round(t + SAMPLE_DT * int(rng.integers(0, profile.lag + 1)), 5)
            if s["end"] is not None and s["end"] <= s["start"]:
                s["end"] = round(s["start"] + SAMPLE_DT, 5)
    out.sort(key=lambda s: (s["start"], s["type"], str(s)))
    return [{**s, "id": f"st{k}"} for k, s in enumerate(out)]


def _split(state: dict, t0: float, t1: float) -> list[dict]:
    """``state`` with a gap from ``t0`` to ``t1``."""
    return [{**state, "end": round(t0, 5)}, {**state, "start": round(t1, 5)}]


def _regrasp(states: list[dict], product: str, hand: str, rng: np.random.Generator) -> list[dict]:
    """The first grasp lost for 3-4 samples where the product touches nothing but the hand."""
    grasp = next(s for s in states if s["type"] == "grasp")
    end = grasp["end"] if grasp["end"] is not None else max(s["start"] for s in states)
    others = [s for s in states if s["type"] == "contact" and product in s["objects"] and hand not in s["objects"]]
    free = [t for t in np.arange(grasp["start"] + 0.5, end - 0.5, SAMPLE_DT)
            if not any(o["start"] - 0.2 <= t <= (o["end"] if o["end"] is not None else 1e9) + 0.2 for o in others)]
    if not free:
        return states
    t0 = float(free[len(free) // 2])
    t1 = t0 + SAMPLE_DT * int(rng.integers(3, 5))
    return [x for s in states for x in (_split(s, t0, t1) if s is grasp else [s])]


def _flicker(states: list[dict], product: str | None, most: int, rng: np.random.Generator) -> list[dict]:
    """Each contact of the product (with the hand, a bar, the basket...) longer than 0.5 s
    loses one or two samples up to ``most`` times, away from its ends."""
    out = []
    for s in states:
        if s["type"] != "contact" or product not in s["objects"] or s["end"] is None or s["end"] - s["start"] < 0.5:
            out.append(s)
            continue
        k = int(rng.integers(0, most + 1))
        times = sorted(rng.uniform(s["start"] + 0.2, s["end"] - 0.2, k)) if k else []
        pieces, cur = [], s
        for t in times:
            gap = SAMPLE_DT * int(rng.integers(1, 3))
            if t <= cur["start"] + SAMPLE_DT or t + gap >= (cur["end"] or 1e9) - SAMPLE_DT:
                continue
            a, b = _split(cur, t, t + gap)
            pieces.append(a)
            cur = b
        out.extend(pieces + [cur])
    return out


# ------------------------------------------------------------------ tracking
def _jitter(trace: dict, sigma: float, rng: np.random.Generator) -> None:
    """Tracking noise on the positions of every frame with more than two samples."""
    if sigma <= 0:
        return
    for track in trace["tf"].values():
        if len(track["t"]) > 2:
            track["pose"] = [[round(v + float(rng.normal(0, sigma)), 5) if i < 3 else v for i, v in enumerate(p)]
                             for p in track["pose"]]


def _hands(trace: dict, hand: str) -> None:
    """Make ``hand`` ("right"/"left") the demonstrating one; the other is tracked idle."""
    right_id, right_frame = E.HAND_PART_ID, E.HAND_FRAME
    if hand == "left":
        new_id, new_frame = "Avatar_0_LeftHand", "left_hand"
        text = json_replace(trace, {right_id: new_id})
        trace.clear()
        trace.update(text)
        trace["tf"][new_frame] = trace["tf"].pop(right_frame)
        for agent in trace["agents"]:
            for part in agent["parts"]:
                if part["id"] == new_id:
                    part["frame"] = new_frame
        if E.HAND_FRAME in trace.get("wrench", {}):
            trace["wrench"][new_frame] = trace["wrench"].pop(E.HAND_FRAME)
    idle_id, idle_frame = OTHER_HAND[hand]
    t = trace["tf"][next(iter(trace["tf"]))]["t"]
    side = 0.35 if hand == "left" else -0.35            # the idle hand hangs at the avatar's other side
    pose = [side, -0.95, 0.85, 0.0, 0.0, 0.0, 1.0]
    trace["tf"][idle_frame] = {"t": [t[0], t[-1]], "pose": [pose, pose]}
    trace["agents"][0]["parts"].append({"id": idle_id, "type": "soma:Hand", "frame": idle_frame})


def json_replace(value, names: dict[str, str]):
    """``value`` (JSON data) with every string equal to a key of ``names`` replaced."""
    if isinstance(value, dict):
        return {k: json_replace(v, names) for k, v in value.items()}
    if isinstance(value, list):
        return [json_replace(v, names) for v in value]
    if isinstance(value, str):
        return names.get(value, value)
    return value


def main_realistic(seed: int, out, scenario: str | None = None) -> dict:
    """Entry point of ``nrp record --realistic SEED -o demo.json [--scenario S]``."""
    trace = record_realistic(seed, scenario)
    save_trace(trace, out)
    return trace

