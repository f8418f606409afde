"""The surface-treatment cell of the interactive assistant (seed, section 4.2.4.1): the UR5e with a
sander held in front of its gripper, a curved rotor-blade section with seeded surface defects
(a MuJoCo height field) and a flat test panel beside it.

::

    from nrp.sim.cells.blade import BladeCell
    cell = BladeCell(seed=0)                  # 6 defects seeded by the seed (defects=N: N of them)
    cell.defects                               # [Defect(kind='dent', center=(x, y), radius=..., depth=...), ...]
    cell.surface.height(x, y)                  # the true surface (world z, metres) with its defects
    ctl = cell.controller()                    # a Controller on the cell's initial state
    cell.workpieces                            # {"BladeSection_0": Workpiece(...), "TestPanel_0": ...}

The tool: a sander or polisher (a 0.4 kg housing and a pad, :data:`PAD_DIAMETER` unless
``pad_diameter`` says otherwise: the assistant inserts the chosen tool's) fixed to the gripper's
housing, the TCP site moved to the pad's face; the F/T sensor at the flange measures the contact
force.

The cell's semantic map is ``blade.ttl`` beside this file (graph ``scene/blade``, loaded by
:meth:`BladeCell.load_map`): the two workpieces, their frames and sizes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from nrp.formats.namespaces import scene_namespace
from nrp.kb.bridge import KnowledgeBase
from nrp.sim import robot as R
from nrp.sim.control import Controller

__all__ = ["BLADE_CENTER", "BladeCell", "BladeSurface", "Defect", "MAP_FILE", "PAD_DIAMETER", "SCENE",
           "Workpiece", "seeded_defects"]

SCENE = "blade"
MAP_FILE = Path(__file__).with_name("blade.ttl")
#: Centre of the blade section's footprint (world x, y) and the height of its lowest point (z).
BLADE_CENTER = (0.50, -0.10, 0.08)
#: Half sizes of the blade section's footprint (x, y), metres.
BLADE_HALF = (0.15, 0.12)
#: The height field's sample spacing (m).
RESOLUTION = 0.002
#: The flat test panel: centre of its top face and half sizes.
PANEL_CENTER = (0.40, 0.25, 0.06)
PANEL_HALF = (0.08, 0.06, 0.01)
#: The sander's pad (m) and the TCP's distance from the flange (pad face).
PAD_DIAMETER = 0.05
TCP_FROM_FLANGE = 0.195
#: Contact of the workpieces and the pad: soft enough for smooth force control.
CONTACT = dict(solref=[0.02, 1.0], solimp=[0.9, 0.99, 0.001, 0.5, 2.0], friction=[0.3, 0.005, 0.0001])


@dataclass(frozen=True)
class Defect:
    """A seeded surface defect: a ``dent`` (material missing, ``depth`` > 0), a ``bump`` (excess
    putty, ``depth`` < 0) or a ``scratch`` (a dent stretched to ``length`` along ``angle``);
    ``center`` in world x, y; radii and depths in metres."""

    kind: str
    center: tuple[float, float]
    radius: float
    depth: float
    length: float = 0.0
    angle: float = 0.0

    def _r2(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Squared distance (m²) of world ``x``, ``y`` from the defect: from its centre, or for a
        scratch from the segment of ``length`` along ``angle``."""
        dx, dy = x - self.center[0], y - self.center[1]
        if self.kind != "scratch":
            return dx ** 2 + dy ** 2
        c, s = math.cos(self.angle), math.sin(self.angle)
        along, across = dx * c + dy * s, -dx * s + dy * c
        along = np.maximum(np.abs(along) - self.length / 2, 0.0)
        return along ** 2 + across ** 2

    def offset(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height change (m, negative into the surface for a dent) at world ``x``, ``y``."""
        return -self.depth * np.exp(-self._r2(x, y) / (2 * (self.radius / 2) ** 2))

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether world ``x``, ``y`` lie in the defect's region (within its radius)."""
        return self._r2(x, y) <= self.radius ** 2


class BladeSurface:
    """The blade section's true surface: a concave, slightly twisted shell plus its defects."""

    def __init__(self, defects: list[Defect]) -> None:
        self.defects = list(defects)

    @staticmethod
    def nominal(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """World z of the defect-free surface at world ``x``, ``y``."""
        u = (np.asarray(x, float) - BLADE_CENTER[0]) / BLADE_HALF[0]
        v = (np.asarray(y, float) - BLADE_CENTER[1]) / BLADE_HALF[1]
        return BLADE_CENTER[2] + 0.022 * (v + 0.15) ** 2 + 0.008 * u + 0.004 * u * v

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """World z of the true surface (with the defects) at world ``x``, ``y``."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        z = self.nominal(x, y)
        for defect in self.defects:
            z = z + defect.offset(x, y)
        return z

    def inside(self, x: np.ndarray, y: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether world ``x``, ``y`` lie on the section's footprint (``margin`` inside its edge)."""
        return ((np.abs(np.asarray(x) - BLADE_CENTER[0]) <= BLADE_HALF[0] - margin)
                & (np.abs(np.asarray(y) - BLADE_CENTER[1]) <= BLADE_HALF[1] - margin))


def seeded_defects(seed: int, count: int = 6) -> list[Defect]:
    """``count`` defects at random places of the blade section (at least 30 mm from its edge and
    45 mm apart): dents and bumps of 0.4-1.5 mm, radius 6-12 mm, and scratches 30-60 mm long.

    >>> [d.kind for d in seeded_defects(0)]
    ['dent', 'scratch', 'dent', 'bump', 'dent', 'bump']
    """
    rng = np.random.default_rng(seed)
    kinds = ["dent", "scratch", "dent", "bump", "dent", "bump", "scratch", "dent"]
    found: list[Defect] = []
    while len(found) < count:
        kind = kinds[len(found) % len(kinds)]
        cx = BLADE_CENTER[0] + rng.uniform(-1, 1) * (BLADE_HALF[0] - 0.04)
        cy = BLADE_CENTER[1] + rng.uniform(-1, 1) * (BLADE_HALF[1] - 0.04)
        if any(math.hypot(cx - d.center[0], cy - d.center[1]) < 0.045 + d.length / 2 for d in found):
            continue
        depth = float(rng.uniform(0.4e-3, 1.5e-3))
        if kind == "scratch":
            found.append(Defect(kind, (float(cx), float(cy)), float(rng.uniform(0.003, 0.005)), depth * 0.7,
                                float(rng.uniform(0.03, 0.06)), float(rng.uniform(0, math.pi))))
        else:
            found.append(Defect(kind, (float(cx), float(cy)), float(rng.uniform(0.006, 0.012)),
                                depth if kind == "dent" else -depth))
    return found


@dataclass(frozen=True)
class Workpiece:
    """A workpiece of the cell: its map name, MuJoCo geom, and footprint (world x/y bounds, m)."""

    name: str
    geom: str
    bounds: tuple[float, float, float, float]          # x0, x1, y0, y1


class BladeCell:
    """The cell (module docs): ``model``, ``data``, ``surface``, ``defects``, ``workpieces``."""

    name = SCENE

    def __init__(self, seed: int = 0, defects: list[Defect] | int | None = None,
                 pad_diameter: float = PAD_DIAMETER) -> None:
        if defects is None or isinstance(defects, int):
            defects = seeded_defects(seed, 6 if defects is None else defects)
        self.defects = list(defects)
        self.pad_diameter = float(pad_diameter)
        self.surface = BladeSurface(self.defects)
        self.model = _build(self.surface, self.pad_diameter)
        self.data = R.home_data(self.model)
        self.workpieces = {
            "BladeSection_0": Workpiece("BladeSection_0", "blade", (
                BLADE_CENTER[0] - BLADE_HALF[0], BLADE_CENTER[0] + BLADE_HALF[0],
                BLADE_CENTER[1] - BLADE_HALF[1], BLADE_CENTER[1] + BLADE_HALF[1])),
            "TestPanel_0": Workpiece("TestPanel_0", "panel", (
                PANEL_CENTER[0] - PANEL_HALF[0], PANEL_CENTER[0] + PANEL_HALF[0],
                PANEL_CENTER[1] - PANEL_HALF[1], PANEL_CENTER[1] + PANEL_HALF[1])),
        }

    def reset(self) -> None:
        """Back to the initial state (the arm at its home keyframe)."""
        R.home_data(self.model, self.data)

    def controller(self, reset: bool = True) -> Controller:
        """A :class:`Controller` on the cell (after :meth:`reset` unless ``reset`` is False)."""
        if reset:
            self.reset()
        return Controller(self)

    def height(self, workpiece: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The true surface height (world z) of ``workpiece`` at world ``x``, ``y``."""
        if workpiece == "TestPanel_0":
            return np.full(np.broadcast(np.asarray(x), np.asarray(y)).shape, PANEL_CENTER[2])
        return self.surface.height(x, y)

    def iri(self, local: str) -> str:
        """The map IRI of one of the cell's things (``BladeSection_0``)."""
        return scene_namespace(SCENE) + local

    @staticmethod
    def load_map(kb: KnowledgeBase) -> str:
        """Load the cell's semantic map into graph ``scene/blade``; the graph's name."""
        graph = f"scene/{SCENE}"
        kb.load(MAP_FILE, graph=graph)
        return graph


def _build(surface: BladeSurface, pad_diameter: float) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.modelname = "blade_cell"
    R.set_recommended_options(spec)
    wb = spec.worldbody
    wb.add_light(pos=[0.4, 0, 2], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], rgba=[0.6, 0.6, 0.6, 1])
    nx = int(round(2 * BLADE_HALF[0] / RESOLUTION)) + 1
    ny = int(round(2 * BLADE_HALF[1] / RESOLUTION)) + 1
    xs = BLADE_CENTER[0] + np.linspace(-BLADE_HALF[0], BLADE_HALF[0], nx)
    ys = BLADE_CENTER[1] + np.linspace(-BLADE_HALF[1], BLADE_HALF[1], ny)
    X, Y = np.meshgrid(xs, ys)                         # rows along y, columns along x (MuJoCo's layout)
    Z = surface.height(X, Y)
    low, high = float(Z.min()), float(Z.max())
    base = 0.02
    field = spec.add_hfield(name="blade", nrow=ny, ncol=nx, size=[BLADE_HALF[0], BLADE_HALF[1], high - low, base])
    field.userdata = ((Z - low) / (high - low)).ravel().tolist()
    wb.add_geom(name="blade", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="blade",
                pos=[BLADE_CENTER[0], BLADE_CENTER[1], low], group=3, rgba=[0.85, 0.85, 0.8, 1], **CONTACT)
    wb.add_geom(name="panel", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PANEL_HALF),
                pos=[PANEL_CENTER[0], PANEL_CENTER[1], PANEL_CENTER[2] - PANEL_HALF[2]], group=3,
                rgba=[0.7, 0.72, 0.75, 1], **CONTACT)
    R.attach_robot(spec)
    sander = spec.body(R.GRIPPER_BASE_BODY).add_body(name="sander", pos=[0, 0, 0.0])
    sander.add_geom(name="sander_housing", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.03, 0.01],
                    pos=[0, 0, TCP_FROM_FLANGE - 0.025], mass=0.4, contype=0, conaffinity=0, rgba=[0.2, 0.3, 0.8, 1])
    sander.add_geom(name="sander_pad", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[pad_diameter / 2, 0.005],
                    pos=[0, 0, TCP_FROM_FLANGE - 0.005], mass=0.1, rgba=[0.9, 0.5, 0.1, 1], **CONTACT)
    spec.site(R.TCP_SITE).pos = [0, 0, TCP_FROM_FLANGE]
    return spec.compile()
