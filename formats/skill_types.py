"""The skill types of nrp's programs: their parameters, defaults, domains and ordering constraints.

:data:`SKILL_TYPES` is the registry every part reads (the program model, the simulator's
skills, the shadow programs' priors, SPI's box); a skill type's numeric domains are the
box SPI optimises in:

>>> SKILL_TYPES["grasp"].params["force"]
ParamSpec(kind='scalar', unit='N', default=20.0, domain=(20.0, 235.0), doc='gripping force', optional=False)
>>> SKILL_TYPES["grasp"].check({"width": 0.02})["force"].text()
'20 N'

Domains fit the project's UR5e arm with a Robotiq 2F-85 gripper (85 mm stroke, 20-235 N).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from nrp.formats.namespaces import NRP
from nrp.formats.values import Param, ParamSpec, ProgramError, Value, at, show

__all__ = ["SKILL_TYPES", "SkillType", "skill_type"]


@dataclass(frozen=True, slots=True)
class SkillType:
    """A skill type of the registry: its parameters and the ordering constraints between them.

    ``ordered`` holds pairs ``(a, b)`` of scalar parameters with ``a <= b``.
    """

    name: str
    iri: str
    doc: str
    params: Mapping[str, ParamSpec]
    ordered: tuple[tuple[str, str], ...] = ()

    def check(self, params: Mapping[str, Param | Value]) -> dict[str, Param]:
        """``params`` checked, completed with defaults, in declaration order."""
        if not isinstance(params, Mapping):
            raise ProgramError("params", f"expected a mapping of parameters, got {type(params).__name__}")
        for name in params:
            if name not in self.params:
                expected = ", ".join(self.params)
                raise ProgramError(f"params.{name}", f"unknown parameter of {self.name} (expected: {expected})")
        checked = {}
        for name, spec in self.params.items():
            with at(f"params.{name}"):
                if name in params:
                    checked[name] = spec.check(params[name])
                elif spec.optional:
                    continue
                elif spec.default is None:
                    raise ProgramError("", f"missing parameter of {self.name} ({spec.describe()}, no default)")
                else:
                    checked[name] = spec.check(spec.default)
        for low, high in self.ordered:
            if checked[low].value > checked[high].value:
                raise ProgramError(f"params.{low}", f"{checked[low].text()} exceeds {high} = {checked[high].text()}")
        return checked


def _scalar_spec(unit: str, default: float, domain: tuple[float, float], doc: str) -> ParamSpec:
    return ParamSpec("scalar", unit, default, domain, doc)


_GOAL = ParamSpec("pose", "m", doc="goal pose of the TCP in the world frame")
_FREE_VEL = _scalar_spec("m/s", 0.25, (0.005, 0.5), "maximum TCP speed")
_FREE_ACC = _scalar_spec("m/s^2", 0.5, (0.01, 1.5), "maximum TCP acceleration")
_LINEAR_VEL = _scalar_spec("m/s", 0.1, (0.005, 0.5), "maximum TCP speed")
_LINEAR_ACC = _scalar_spec("m/s^2", 0.25, (0.01, 1.5), "maximum TCP acceleration")
_CONTACT_VEL = _scalar_spec("m/s", 0.01, (0.005, 0.1), "maximum TCP speed in contact")
_CONTACT_ACC = _scalar_spec("m/s^2", 0.1, (0.01, 0.5), "maximum TCP acceleration in contact")
_AXIS = ParamSpec("vector3", "", (0.0, 0.0, 1.0), (-1.0, 1.0), "direction in the TCP frame")
_GRIP_FORCE = _scalar_spec("N", 20.0, (20.0, 235.0), "gripping force")


def _width(default: float, doc: str) -> ParamSpec:
    return _scalar_spec("m", default, (0.0, 0.085), doc)


def _force(default: float, doc: str) -> ParamSpec:
    return _scalar_spec("N", default, (1.0, 40.0), doc)


#: The skill types, by name (the ``nrp:skillName`` of their primitive task class).
SKILL_TYPES: Mapping[str, SkillType] = MappingProxyType({skill.name: skill for skill in (
    SkillType("move_to_point", NRP + "MoveToPoint", "planned joint-space motion of the TCP to a goal pose",
              {"goal": _GOAL, "vel": _FREE_VEL, "acc": _FREE_ACC,
               "path": ParamSpec("path", "rad", doc="joint waypoints of a planned path to the goal (optional)",
                                 optional=True)}),
    SkillType("move_linear", NRP + "MoveLinear", "straight-line Cartesian motion of the TCP",
              {"goal": _GOAL, "vel": _LINEAR_VEL, "acc": _LINEAR_ACC}),
    SkillType("move_linear_relative_contact", NRP + "MoveLinearRelativeContact",
              "linear motion along a TCP-frame direction until a force threshold is reached", {
                  "direction": _AXIS,
                  "max_distance": _scalar_spec("m", 0.05, (0.001, 0.2), "distance after which the skill fails"),
                  "force_threshold": _force(5.0, "contact force that ends the motion"),
                  "vel": _CONTACT_VEL, "acc": _CONTACT_ACC}),
    SkillType("spiral_search_relative", NRP + "SpiralSearchRelative",
              "Archimedean spiral in the TCP's XY plane under contact force until the TCP drops", {
                  "min_force": _force(3.0, "least force pushing along the TCP's Z axis"),
                  "max_force": _force(25.0, "force at which the search fails"),
                  "min_depth": _scalar_spec("m", 0.002, (0.0005, 0.02), "drop that ends the search successfully"),
                  "max_depth": _scalar_spec("m", 0.01, (0.001, 0.05), "drop at which the search fails"),
                  "extents_x": _scalar_spec("m", 0.005, (0.001, 0.05), "size of the spiral along X"),
                  "extents_y": _scalar_spec("m", 0.005, (0.001, 0.05), "size of the spiral along Y"),
                  "path_increment": _scalar_spec("m", 0.0005, (0.0001, 0.005), "distance between windings"),
                  "vel": _CONTACT_VEL, "acc": _CONTACT_ACC},
              ordered=(("min_force", "max_force"), ("min_depth", "max_depth"))),
    SkillType("insert", NRP + "Insert", "compliant motion along a peg's or bar's axis", {
        "axis": _AXIS,
        "distance": _scalar_spec("m", 0.02, (0.001, 0.2), "insertion depth"),
        "max_force": _force(20.0, "force at which the insertion fails"),
        "vel": _CONTACT_VEL, "acc": _CONTACT_ACC}),
    SkillType("grasp", NRP + "Grasp", "close the gripper on an object until it is held",
              {"width": _width(0.0, "expected finger distance on the object"), "force": _GRIP_FORCE}),
    SkillType("release", NRP + "Release", "open the gripper to let go of a held object",
              {"width": _width(0.085, "finger distance to open to")}),
    SkillType("open_gripper", NRP + "OpenGripper", "open the gripper to a given width",
              {"width": _width(0.085, "finger distance to open to")}),
    SkillType("close_gripper", NRP + "CloseGripper", "close the gripper to a given width",
              {"width": _width(0.0, "finger distance to close to"), "force": _GRIP_FORCE}),
    SkillType("follow_path_force", NRP + "FollowPathForce",
              "hybrid force-position motion along a planned Cartesian path: the path overlaid with a force set-point "
              "along the TCP's z axis, within a bounded deviation from the path", {
                  "path": ParamSpec("poses", "m", doc="TCP poses of the planned path in the world frame"),
                  "force": _force(10.0, "force set-point along the TCP's z axis"),
                  "max_deviation": _scalar_spec("m", 0.005, (0.0005, 0.02),
                                                "largest offset from the path along the TCP's z axis"),
                  "max_force": _force(30.0, "force at which the motion fails (safety limit)"),
                  "vel": _scalar_spec("m/s", 0.02, (0.001, 0.1), "TCP speed along the path"),
                  "acc": _CONTACT_ACC},
              ordered=(("force", "max_force"),)),
    SkillType("move_to_region", NRP + "MoveToRegion", "planned motion of the TCP to any free pose inside a box", {
        "center": ParamSpec("pose", "m", doc="centre and orientation of the box in the world frame"),
        "extents": ParamSpec("vector3", "m", (0.05, 0.05, 0.05), (0.0, 0.5), "size of the box along its axes"),
        "vel": _FREE_VEL, "acc": _FREE_ACC,
        "attempts": ParamSpec("int", "", 50, (1, 500), "goal poses the planner samples in the box")}),
)})


def skill_type(name: Any) -> SkillType:
    """The registry's skill type ``name``; a :class:`ProgramError` at ``type`` if there is none."""
    if name not in SKILL_TYPES:
        raise ProgramError("type", f"unknown skill type {show(name)} (known: {', '.join(SKILL_TYPES)})")
    return SKILL_TYPES[name]
