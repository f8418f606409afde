"""Hybrid force-position control along a planned Cartesian path: ``follow_path_force`` (the seed's
Path Loader Force skill, section 4.2.4.1); described in :mod:`nrp.sim.skills`."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from nrp.sim import robot as R
from nrp.sim.control import Controller, trapezoid
from nrp.sim.geometry import rotation_error, rotvec_matrix
from nrp.sim.skills.outcome import POS_TOL, ROT_LENGTH, SkillResult, control_period, fail, run_skill, succeed

__all__ = ["FORCE_GAIN", "LOST_CONTACT_TIME", "PathProfile", "follow_path_force"]

#: Admittance along the tool axis (m/s of offset per N of force error).
FORCE_GAIN = 0.0015
#: Seconds the force may stay below a fifth of the set-point with the offset at its bound before the
#: skill fails (contact lost).
LOST_CONTACT_TIME = 0.5
#: Seconds after the start during which the force is building up and not counted in the tracking error.
SETTLE_TIME = 0.3


class PathProfile:
    """A Cartesian path of poses (N, 4, 4), parameterised by arc length (rotation counts
    :data:`ROT_LENGTH` m per rad); :meth:`at` interpolates position linearly and rotation about
    the constant axis between neighbouring poses."""

    def __init__(self, poses: Sequence[Sequence[float]]) -> None:
        self.T = np.array([R.pose_to_matrix(np.asarray(p, float)) for p in poses])
        steps = [max(float(np.linalg.norm(b[:3, 3] - a[:3, 3])),
                     float(np.linalg.norm(rotation_error(b[:3, :3], a[:3, :3]))) * ROT_LENGTH)
                 for a, b in zip(self.T[:-1], self.T[1:])]
        self.s = np.concatenate([[0.0], np.cumsum(steps)])
        self.length = float(self.s[-1])

    def at(self, s: float) -> np.ndarray:
        """(4, 4) pose at arc length ``s`` (clamped to the path)."""
        s = min(max(s, 0.0), self.length)
        i = int(min(np.searchsorted(self.s, s, side="right") - 1, len(self.T) - 2))
        span = self.s[i + 1] - self.s[i]
        u = 0.0 if span <= 0 else (s - self.s[i]) / span
        a, b = self.T[i], self.T[i + 1]
        T = np.eye(4)
        T[:3, :3] = rotvec_matrix(u * rotation_error(b[:3, :3], a[:3, :3])) @ a[:3, :3]
        T[:3, 3] = a[:3, 3] + u * (b[:3, 3] - a[:3, 3])
        return T


def follow_path_force(ctl: Controller, path: Sequence[Sequence[float]], force: float = 10.0,
                      max_deviation: float = 0.005, max_force: float = 30.0, vel: float = 0.02, acc: float = 0.1,
                      *, name: str | None = None) -> SkillResult:
    """Follow ``path`` (N, 7) world TCP poses with a trapezoidal profile in arc length while an
    admittance law along each pose's z axis keeps the force the tool exerts at ``force``: the
    commanded pose is the planned one moved along its z axis by an offset bounded by
    ``max_deviation``. The TCP must start within ``max_deviation`` of the first pose along its z
    axis and 2 mm across it (e.g. after a contact move). Fails when the force exceeds
    ``max_force`` or contact is lost (force below a fifth of the set-point for
    :data:`LOST_CONTACT_TIME` s with the offset at its bound). ``info``: force error mean, RMS
    and max against the set-point (after the first :data:`SETTLE_TIME` s), the largest offset."""
    params = {"path": path, "force": force, "max_deviation": max_deviation, "max_force": max_force,
              "vel": vel, "acc": acc}

    def body() -> None:
        plan = PathProfile(path)
        ctl.tare()                       # tares only if the tool touches nothing
        T_first = plan.at(0.0)
        start = ctl.tcp_matrix()[:3, 3] - T_first[:3, 3]
        axis = T_first[:3, 2]
        along = float(start @ axis)
        across = float(np.linalg.norm(start - along * axis))
        if across > POS_TOL or abs(along) > max_deviation:
            raise fail(f"the TCP is {across * 1000:.1f} mm across and {along * 1000:.1f} mm along the tool axis "
                       f"from the path's start (at most {POS_TOL * 1000:.0f} and {max_deviation * 1000:.1f} mm)")
        profile = trapezoid(plan.length, vel, acc)
        tick, t = control_period(ctl), 0.0
        offset = along
        errors: list[float] = []
        low_since = None
        peak_offset = abs(offset)
        while t < profile.duration + 0.1:
            t += tick
            fz = float(ctl.wrench()[2])
            if fz > max_force:
                raise fail(f"force {fz:.1f} N exceeds max_force at {100 * profile.position(t) / max(plan.length, 1e-9):.0f} %"
                           " of the path", force=fz)
            if t > SETTLE_TIME:
                errors.append(fz - force)
            offset = float(np.clip(offset + FORCE_GAIN * (force - fz) * tick, -max_deviation, max_deviation))
            peak_offset = max(peak_offset, abs(offset))
            if fz < 0.2 * force and offset >= max_deviation - 1e-9:
                low_since = t if low_since is None else low_since
                if t - low_since > LOST_CONTACT_TIME:
                    raise fail(f"lost contact: {fz:.1f} N with the offset at max_deviation after "
                               f"{profile.position(t) * 1000:.0f} mm", force=fz)
            else:
                low_since = None
            T = plan.at(profile.position(t))
            T[:3, 3] += offset * T[:3, 2]
            ctl.track(T)
        e = np.abs(np.array(errors)) if errors else np.zeros(1)
        raise succeed(f"followed {plan.length * 1000:.0f} mm at {force:.0f} N (force error mean {e.mean():.2f} N, "
                      f"max {e.max():.2f} N)", force_error_mean=float(e.mean()),
                      force_error_rms=float(math.sqrt(float(np.mean(e ** 2)))), force_error_max=float(e.max()),
                      max_offset=peak_offset, length=plan.length)

    return run_skill(ctl, "follow_path_force", name, params, body)
