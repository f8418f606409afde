"""The gripper skills: ``grasp``, ``close_gripper``, ``release``, ``open_gripper``; described in
:mod:`nrp.sim.skills`."""
from __future__ import annotations

from nrp.sim.control import Controller
from nrp.sim.skills.outcome import GRIP_TOL, SkillResult, control_period, fail, run_skill, succeed


def _wait_gripper(ctl: Controller, target: float | None = None, timeout: float = 2.0) -> None:
    """Step until the fingers reached ``target`` width or stopped moving (after 0.1 s)."""
    tick = control_period(ctl)
    t = 0.0
    while t < timeout:
        ctl.step(ctl.control_steps)
        t += tick
        if target is not None and abs(ctl.gripper_opening() - target) < GRIP_TOL * 0.25:
            return
        if t > 0.1 and abs(ctl.gripper_speed()) < 1e-3:
            return


def grasp(ctl: Controller, width: float = 0.0, force: float = 20.0, *, name: str | None = None) -> SkillResult:
    """Close with the pad force limited to ``force`` N until the fingers hold an object."""
    def body() -> None:
        ctl.set_grip_force(force)
        ctl.set_gripper(0.0)
        _wait_gripper(ctl)
        ctl.hold(0.15)                       # let the squeeze build up
        opening = ctl.gripper_opening()
        held = ctl.between_pads()
        if opening < GRIP_TOL:
            ctl.held = None
            raise fail("closed fully: nothing between the pads", opening=opening)
        if held is None:
            ctl.held = None
            raise fail(f"stopped at {opening * 1000:.1f} mm but no object touches both fingers", opening=opening)
        ctl.held = held
        raise succeed(f"holding {ctl.model.body(held).name} at {opening * 1000:.1f} mm (expected {width * 1000:.1f})",
                  opening=opening)

    return run_skill(ctl, "grasp", name, {"width": width, "force": force}, body)


def close_gripper(ctl: Controller, width: float = 0.0, force: float = 20.0, *,
                  name: str | None = None) -> SkillResult:
    """Close to ``width`` with the pad force limited to ``force`` N."""
    def body() -> None:
        ctl.set_grip_force(force)
        ctl.set_gripper(width)
        _wait_gripper(ctl, width)
        ctl.hold(0.1)
        opening = ctl.gripper_opening()
        held = ctl.between_pads()
        if held is not None and opening > width + GRIP_TOL:
            ctl.held = held
            raise succeed(f"stopped by {ctl.model.body(held).name} at {opening * 1000:.1f} mm (now held)",
                      opening=opening)
        if abs(opening - width) <= GRIP_TOL:
            ctl.held = held
            raise succeed(f"closed to {opening * 1000:.1f} mm", opening=opening)
        raise fail(f"blocked at {opening * 1000:.1f} mm (commanded {width * 1000:.1f})", opening=opening)

    return run_skill(ctl, "close_gripper", name, {"width": width, "force": force}, body)


def _open(ctl: Controller, width: float, release: bool) -> None:
    ctl.set_grip_force(None)
    ctl.set_gripper(width)
    _wait_gripper(ctl, width)
    tick, t = control_period(ctl), 0.0
    while abs(ctl.gripper_opening() - width) > GRIP_TOL and t < 1.5:
        ctl.step(ctl.control_steps)
        t += tick
    opening = ctl.gripper_opening()
    still = ctl.between_pads()
    ctl.held = still
    if abs(opening - width) > GRIP_TOL:
        raise fail(f"blocked at {opening * 1000:.1f} mm (commanded {width * 1000:.1f})", opening=opening)
    if release and still is not None:
        raise fail(f"{ctl.model.body(still).name} still touches both fingers", opening=opening)
    raise succeed(f"opened to {opening * 1000:.1f} mm", opening=opening)


def release(ctl: Controller, width: float = 0.085, *, name: str | None = None) -> SkillResult:
    """Open to ``width`` and let go of the held object."""
    return run_skill(ctl, "release", name, {"width": width}, lambda: _open(ctl, width, True))


def open_gripper(ctl: Controller, width: float = 0.085, *, name: str | None = None) -> SkillResult:
    """Open to ``width``."""
    return run_skill(ctl, "open_gripper", name, {"width": width}, lambda: _open(ctl, width, False))
