"""Pictures of a scene: MuJoCo's offscreen renderer with cameras that show the product, and the
frames of a whole program execution.

::

    import os; os.environ.setdefault("MUJOCO_GL", "osmesa")    # before mujoco is first imported
    from nrp.sim.render import FilmedController, render_frames, save_view

    save_view(scene, "run.png", focus="HealingSalve_0")        # workcell overview | close-up on the product
    ctl = FilmedController(scene, interval=0.5)                # remembers the state every 0.5 s (sim time)
    run_program(program, scene, reset=False, controller=ctl)
    frames = render_frames(scene, ctl.snapshots, focus="HealingSalve_0")   # [(time, jpeg bytes), ...]

Every picture is two views side by side: the **overview** of the workcell, seen from the side
of the table opposite the robot's pedestal (so the arm does not hide what it handles), and a
**close-up** that follows the product (``focus``: a body name, or a scene individual's
local name) from the side, where it hangs on the bar or sits in the basket. Without a focus
the close-up follows the gripper.

MuJoCo picks its GL backend when it is first imported: set ``MUJOCO_GL=osmesa`` (or ``egl``)
before that, as ``nrp run --render`` and the service's workers do.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from nrp.sim import robot as R
from nrp.sim.control import Controller

__all__ = ["VIEW_HEIGHT", "VIEW_WIDTH", "FilmedController", "Snapshot", "render_frames", "render_view",
           "save_view"]

#: The size of each of the two views of a picture (pixels).
VIEW_WIDTH, VIEW_HEIGHT = 480, 360
#: The overview camera: azimuth, elevation (degrees) and distance (m) around the table's centre.
OVERVIEW = (150.0, -25.0, 1.7)
#: The close-up camera around the focus: from the side and above (into the basket, onto the bar), 0.45 m away.
CLOSE_UP = (20.0, -30.0, 0.45)


@dataclass(frozen=True)
class Snapshot:
    """The physics state at simulated ``time`` (s): what a frame is rendered from."""

    time: float
    qpos: np.ndarray


class FilmedController(Controller):
    """A :class:`~nrp.sim.control.Controller` that remembers the state (``qpos``) every
    ``interval`` simulated seconds, from its first step, in :attr:`snapshots`; the end state
    is added by :meth:`finish`. It steps the physics exactly as the plain controller does."""

    def __init__(self, scene, *, interval: float = 0.5, **kwargs) -> None:
        if interval <= 0:
            raise ValueError(f"interval: {interval} s, must be positive")
        self.interval = float(interval)
        self.snapshots: list[Snapshot] = []
        self._next = float("inf")          # no snapshots while the controller sets itself up
        super().__init__(scene, **kwargs)
        self._t0 = self.time
        self._next = self._t0
        self._take()

    def _take(self) -> None:
        self.snapshots.append(Snapshot(self.time - self._t0, self.data.qpos.copy()))
        self._next += self.interval

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            super().step(1)
            if self.time >= self._next - 1e-9:
                self._take()

    def finish(self) -> list[Snapshot]:
        """Add the final state (if the last snapshot is older) and return the snapshots."""
        if self.snapshots[-1].time < self.time - self._t0 - 1e-9:
            self.snapshots.append(Snapshot(self.time - self._t0, self.data.qpos.copy()))
        return self.snapshots


def _camera(lookat: Sequence[float], azimuth: float, elevation: float, distance: float) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.azimuth, cam.elevation, cam.distance = azimuth, elevation, distance
    return cam


def _focus_body(scene, focus: str | None) -> int:
    """The body the close-up follows: ``focus`` (body name, or an individual's local name or IRI),
    else the gripper."""
    m = scene.model
    if focus:
        individuals = getattr(scene, "individuals", {})
        iri = scene.iri(focus) if hasattr(scene, "iri") else focus
        ind = individuals.get(iri) or individuals.get(focus)
        name = ind.frame if ind is not None and ind.kind == "body" else focus
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if body >= 0:
            return body
    return m.body(R.GRIPPER_BASE_BODY).id


def _workcell_centre(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Between the robot's base and the table (or the world origin): where the overview looks."""
    base = data.xpos[model.body(R.BASE_BODY).id]
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "Table_0")
    middle = data.xpos[table] if table >= 0 else np.zeros(3)
    centre = (base + 2 * middle) / 3
    centre[2] = middle[2] + 0.15 if table >= 0 else base[2] + 0.3
    return centre


class _Views:
    """One offscreen renderer for the two views of a scene's model."""

    def __init__(self, scene, focus: str | None, width: int, height: int):
        m = scene.model
        self.model = m
        self.width, self.height = min(width, m.vis.global_.offwidth), min(height, m.vis.global_.offheight)
        self.renderer = mujoco.Renderer(m, height=self.height, width=self.width)
        # the directional light's shadow map is too coarse for the 8 m floor: speckles, not shadows
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.focus = _focus_body(scene, focus)

    def picture(self, data: mujoco.MjData) -> np.ndarray:
        """(H, 2W, 3) uint8: overview | close-up of ``data``'s state."""
        overview = _camera(_workcell_centre(self.model, data), *OVERVIEW)
        close = _camera(data.xpos[self.focus], *CLOSE_UP)
        images = []
        for cam in (overview, close):
            self.renderer.update_scene(data, camera=cam)
            images.append(self.renderer.render().copy())
        return np.concatenate(images, axis=1)

    def close(self) -> None:
        self.renderer.close()


def render_view(scene, focus: str | None = None, *, data: mujoco.MjData | None = None, width: int = VIEW_WIDTH,
                height: int = VIEW_HEIGHT) -> np.ndarray:
    """The picture (H, 2W, 3) of the scene's current state (or ``data``'s): overview | close-up."""
    views = _Views(scene, focus, width, height)
    try:
        return views.picture(scene.data if data is None else data)
    finally:
        views.close()


def save_view(scene, path: str | Path, focus: str | None = None, **kwargs) -> Path:
    """Write :func:`render_view` of the current state as an image (PNG or JPEG, by suffix)."""
    from PIL import Image

    path = Path(path)
    Image.fromarray(render_view(scene, focus, **kwargs)).save(str(path))
    return path


def render_frames(scene, snapshots: Sequence[Snapshot], focus: str | None = None, *, width: int = VIEW_WIDTH,
                  height: int = VIEW_HEIGHT, quality: int = 80,
                  progress=None) -> list[tuple[float, bytes]]:
    """JPEG pictures (overview | close-up) of ``snapshots``: ``[(time, bytes), ...]``.

    The states are set on a scratch copy of the scene's data, so the scene is left as it is;
    ``progress(i, n)`` is called after each frame."""
    from PIL import Image

    m = scene.model
    scratch = mujoco.MjData(m)
    views = _Views(scene, focus, width, height)
    frames = []
    try:
        for i, snap in enumerate(snapshots):
            scratch.qpos[:] = snap.qpos
            mujoco.mj_forward(m, scratch)
            buffer = io.BytesIO()
            Image.fromarray(views.picture(scratch)).save(buffer, format="JPEG", quality=quality)
            frames.append((snap.time, buffer.getvalue()))
            if progress is not None:
                progress(i + 1, len(snapshots))
    finally:
        views.close()
    return frames
