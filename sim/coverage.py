"""Coverage path planning for surface treatment (seed, section 4.2.4.1): a 6D meander tool path
over a region of a fitted surface, with a set overlap between neighbouring lanes, the tool's z
axis normal to (into) the surface and no sudden changes of position or orientation.

::

    from nrp.sim.coverage import meander, path_quality, region_around
    region = region_around(detection.regions, pad_diameter=0.05, bounds=workpiece.bounds)
    poses = meander(detection.surface, region, pad_diameter=0.05, overlap=0.5)   # (N, 7) world TCP poses
    path_quality(poses)                    # {"max_step": m, "max_turn": rad, "length": m, ...}

Lanes run along x, ``pad_diameter * (1 - overlap)`` apart, the first and last half a lane
inside the region's edge (so the pad reaches the edge); consecutive lanes are joined at the
region's ends by a lane change along y on the surface, so the path is one connected polyline
with poses every ``step`` metres. The tool frame: z = minus the surface normal, x = world x
projected onto the tangent plane (the same on every lane, so a lane change does not spin the
tool), y = z cross x.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from nrp.sim.geometry import matrix_to_pose, quat_angle

__all__ = ["defect_coverage", "meander", "path_quality", "region_around", "tool_frames"]


def region_around(regions, pad_diameter: float, bounds: Sequence[float], margin: float | None = None
                  ) -> tuple[float, float, float, float]:
    """The rectangle (x0, x1, y0, y1) holding every defect region grown by ``margin`` (default a
    pad radius), clipped to the workpiece's ``bounds`` shrunk by a pad radius; the whole
    workpiece (shrunk) when there is no region."""
    r = pad_diameter / 2
    margin = r if margin is None else margin
    inner = (bounds[0] + r, bounds[1] - r, bounds[2] + r, bounds[3] - r)
    if not regions:
        return inner
    x0 = min(g.center[0] - g.radius for g in regions) - margin
    x1 = max(g.center[0] + g.radius for g in regions) + margin
    y0 = min(g.center[1] - g.radius for g in regions) - margin
    y1 = max(g.center[1] + g.radius for g in regions) + margin
    return (max(x0, inner[0]), min(x1, inner[1]), max(y0, inner[2]), min(y1, inner[3]))


def tool_frames(surface, xy: np.ndarray) -> np.ndarray:
    """(N, 4, 4) tool frames on ``surface`` at world points ``xy`` (N, 2) (module docs)."""
    xy = np.asarray(xy, float)
    z = surface.height(xy[:, 0], xy[:, 1])
    n = surface.normal(xy[:, 0], xy[:, 1]).reshape(-1, 3)
    ez = -n
    ex = np.array([1.0, 0.0, 0.0]) - (n @ np.array([1.0, 0.0, 0.0]))[:, None] * n
    ex /= np.linalg.norm(ex, axis=1, keepdims=True)
    ey = np.cross(ez, ex)
    T = np.tile(np.eye(4), (len(xy), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = ex, ey, ez
    T[:, :3, 3] = np.column_stack([xy, z])
    return T


def _polyline(lanes: list[np.ndarray], step: float) -> np.ndarray:
    pts = [lanes[0][0]]
    for lane in lanes:
        for a, b in zip([pts[-1], *lane[:-1]], lane):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
            pts += [a + (b - a) * k / n for k in range(1, n + 1)]
    return np.array(pts)


def meander(surface, region: Sequence[float], pad_diameter: float, overlap: float, step: float = 0.005) -> np.ndarray:
    """The meander path (N, 7) of world TCP poses ``[x, y, z, qx, qy, qz, qw]`` over ``region``
    (x0, x1, y0, y1) of ``surface`` (a :class:`nrp.sim.perception.SurfaceModel`); module docs."""
    if not 0.0 <= overlap < 1.0:
        raise ValueError(f"overlap {overlap} is outside [0, 1)")
    if pad_diameter <= 0:
        raise ValueError(f"pad diameter {pad_diameter} must be positive")
    x0, x1, y0, y1 = region
    spacing = pad_diameter * (1.0 - overlap)
    width = max(y1 - y0, 0.0)
    lanes = max(1, int(math.ceil(width / spacing - 1e-9)) + 1) if width > 0 else 1
    ys = np.linspace(y0, y1, lanes) if lanes > 1 else np.array([0.5 * (y0 + y1)])
    corners = []
    for k, y in enumerate(ys):
        a, b = (x0, x1) if k % 2 == 0 else (x1, x0)
        corners.append(np.array([[a, y], [b, y]]))
    xy = _polyline(corners, step)
    T = tool_frames(surface, xy)
    quats = np.array([matrix_to_pose(t)[3:] for t in T])
    for i in range(1, len(quats)):                 # one hemisphere: no sign flips between neighbours
        if quats[i] @ quats[i - 1] < 0:
            quats[i] = -quats[i]
    return np.column_stack([T[:, :3, 3], quats])


def path_quality(poses: np.ndarray) -> dict[str, float]:
    """How smooth a path of poses (N, 7) is: largest position step (m), largest rotation between
    neighbours (rad), total length (m), number of poses."""
    poses = np.asarray(poses, float)
    steps = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
    turns = [quat_angle(a, b) for a, b in zip(poses[:-1, 3:], poses[1:, 3:])]
    return {"max_step": float(steps.max()) if len(steps) else 0.0, "max_turn": float(max(turns, default=0.0)),
            "length": float(steps.sum()), "poses": int(len(poses))}


def defect_coverage(defects, tool_xy: np.ndarray, pad_diameter: float, resolution: float = 0.001) -> float:
    """The fraction (0..1) of the defects' area (their regions sampled every ``resolution`` m) that
    the pad touched: points within a pad radius of a TCP position ``tool_xy`` (N, 2) in contact."""
    from scipy.spatial import cKDTree

    points = []
    for defect in defects:
        reach = defect.radius + defect.length / 2
        xs = np.arange(defect.center[0] - reach, defect.center[0] + reach + 1e-12, resolution)
        ys = np.arange(defect.center[1] - reach, defect.center[1] + reach + 1e-12, resolution)
        X, Y = np.meshgrid(xs, ys)
        inside = defect.contains(X, Y)
        points.append(np.column_stack([X[inside], Y[inside]]))
    area = np.concatenate(points) if points else np.zeros((0, 2))
    if not len(area):
        return 1.0
    if not len(tool_xy):
        return 0.0
    distance, _ = cKDTree(np.asarray(tool_xy, float)).query(area)
    return float(np.mean(distance <= pad_diameter / 2))
