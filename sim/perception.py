"""Perception for surface treatment: a simulated laser line scanner (ray casting in MuJoCo) and
defect detection by statistical outlier detection on the residuals of a robust surface fit
(seed, section 4.2.4.1: the scanned point cloud with annotated defect regions).

::

    from nrp.sim.cells.blade import BladeCell
    from nrp.sim.perception import detect_defects, scan
    cell = BladeCell(seed=0)
    cloud = scan(cell, cell.workpieces["BladeSection_0"], seed=1)    # (N, 3) world points
    found = detect_defects(cloud)
    found.surface.height(x, y), found.surface.normal(x, y)            # the fitted, defect-free surface
    found.regions                                                    # [DefectRegion(center=..., radius=..., depth=...)]

The scanner is a line laser profiler ``height`` above the workpiece looking straight down: each
profile is a fan of rays across y (mj_multiRay, the workpieces' geom group only), profiles every
``pitch`` along x; ranges get Gaussian noise and a small fraction of rays return nothing (dark
spots), as with a real sensor.

Detection: a bivariate polynomial (degree 4 in the footprint's normalised x, y) is fitted to the
cloud by iteratively reweighted least squares (Tukey's biweight), so the defects barely pull it;
a point is an outlier when its residual exceeds ``k`` robust standard deviations (1.4826 times
the median absolute deviation); outliers within ``link`` of one another form a region, and
regions of fewer than ``min_points`` points are dropped as noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["DefectRegion", "Detection", "SurfaceModel", "detect_defects", "match_defects", "scan"]

#: Geom group of the workpieces (the scanner sees only these).
WORKPIECE_GROUP = 3


def scan(cell, workpiece, *, pitch: float = 0.002, points: int = 160, height: float = 0.25, noise: float = 5e-5,
         dropout: float = 0.002, seed: int = 0) -> np.ndarray:
    """The point cloud (N, 3) (world, metres) of ``workpiece`` (a :class:`nrp.sim.cells.blade.Workpiece`)
    scanned by the line scanner (module docs): ``points`` rays per profile across the footprint's
    y extent, a profile every ``pitch`` along x, range noise ``noise`` (standard deviation, m), a
    fraction ``dropout`` of rays lost."""
    m, d = cell.model, cell.data
    mujoco.mj_forward(m, d)
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = workpiece.bounds
    group = np.zeros(6, np.uint8)
    group[WORKPIECE_GROUP] = 1
    target = m.geom(workpiece.geom).id
    margin = 0.002
    ys = np.linspace(y0 + margin, y1 - margin, points)
    found = []
    geomid = np.zeros(points, np.int32)
    dist = np.zeros(points)
    for x in np.arange(x0 + margin, x1 - margin + 1e-9, pitch):
        origin = np.array([x, 0.5 * (y0 + y1), 0.0])
        top = _top(cell, workpiece)
        origin[2] = top + height
        rays = np.stack([np.zeros(points), ys - origin[1], np.full(points, -height)], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        mujoco.mj_multiRay(m, d, origin, rays.ravel(), group, 1, -1, geomid, dist, None, points, 2.0)
        hit = (geomid == target) & (dist > 0) & (rng.random(points) >= dropout)
        ranges = dist[hit] + rng.normal(0.0, noise, int(hit.sum()))
        found.append(origin + rays[hit] * ranges[:, None])
    return np.concatenate(found) if found else np.zeros((0, 3))


def _top(cell, workpiece) -> float:
    x0, x1, y0, y1 = workpiece.bounds
    xs, ys = np.meshgrid(np.linspace(x0, x1, 9), np.linspace(y0, y1, 9))
    return float(np.max(cell.height(workpiece.name, xs, ys)))


@dataclass(frozen=True)
class SurfaceModel:
    """A fitted smooth surface ``z = f(x, y)`` (world, metres): a polynomial in the footprint's
    normalised coordinates, with its gradient and unit normals (pointing up)."""

    coefficients: np.ndarray
    powers: tuple[tuple[int, int], ...]
    center: tuple[float, float]
    scale: tuple[float, float]
    bounds: tuple[float, float, float, float]

    def _uv(self, x, y):
        return ((np.asarray(x, float) - self.center[0]) / self.scale[0],
                (np.asarray(y, float) - self.center[1]) / self.scale[1])

    def height(self, x, y) -> np.ndarray:
        u, v = self._uv(x, y)
        return sum(c * u ** i * v ** j for c, (i, j) in zip(self.coefficients, self.powers))

    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """``(dz/dx, dz/dy)``."""
        u, v = self._uv(x, y)
        gu = sum(c * i * u ** max(i - 1, 0) * v ** j for c, (i, j) in zip(self.coefficients, self.powers) if i)
        gv = sum(c * j * u ** i * v ** max(j - 1, 0) for c, (i, j) in zip(self.coefficients, self.powers) if j)
        return np.asarray(gu) / self.scale[0], np.asarray(gv) / self.scale[1]

    def normal(self, x, y) -> np.ndarray:
        """(..., 3) unit normals pointing away from the workpiece (up)."""
        gx, gy = self.gradient(x, y)
        n = np.stack(np.broadcast_arrays(-np.asarray(gx, float), -np.asarray(gy, float), np.ones_like(gx, float)),
                     axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


def fit_surface(points: np.ndarray, degree: int = 4, iterations: int = 8) -> tuple[SurfaceModel, np.ndarray]:
    """A robust polynomial fit of the cloud (module docs): the model and each point's residual
    (m, positive above the fitted surface)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    bounds = (float(x.min()), float(x.max()), float(y.min()), float(y.max()))
    center = (0.5 * (bounds[0] + bounds[1]), 0.5 * (bounds[2] + bounds[3]))
    scale = (max(0.5 * (bounds[1] - bounds[0]), 1e-6), max(0.5 * (bounds[3] - bounds[2]), 1e-6))
    powers = tuple((i, j) for i in range(degree + 1) for j in range(degree + 1 - i))
    u, v = (x - center[0]) / scale[0], (y - center[1]) / scale[1]
    A = np.stack([u ** i * v ** j for i, j in powers], axis=1)
    w = np.ones(len(z))
    coefficients = np.zeros(len(powers))
    for _ in range(iterations):
        sw = np.sqrt(w)[:, None]
        coefficients = np.linalg.lstsq(A * sw, z * sw[:, 0], rcond=None)[0]
        r = z - A @ coefficients
        sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-7)
        t = r / (4.685 * sigma)
        w = np.where(np.abs(t) < 1, (1 - t ** 2) ** 2, 0.0)
    model = SurfaceModel(coefficients, powers, center, scale, bounds)
    return model, z - A @ coefficients


@dataclass(frozen=True)
class DefectRegion:
    """A detected defect: centre (world, on the scanned surface), radius (the farthest point from
    the centre, m), depth (the mean residual's opposite: > 0 for a dent, < 0 for a bump), points."""

    center: tuple[float, float, float]
    radius: float
    depth: float
    points: int

    @property
    def kind(self) -> str:
        return "dent" if self.depth > 0 else "bump"

    def to_json(self) -> dict:
        return {"kind": self.kind, "center": [round(c, 6) for c in self.center], "radius": round(self.radius, 6),
                "depth": round(self.depth, 7), "points": self.points}


@dataclass(frozen=True)
class Detection:
    """What :func:`detect_defects` found: the fitted surface, the regions, the outlier mask and
    the robust noise level (m)."""

    surface: SurfaceModel
    regions: list[DefectRegion]
    outliers: np.ndarray = field(repr=False)
    sigma: float = 0.0


def detect_defects(points: np.ndarray, *, k: float = 4.0, link: float = 0.004, min_points: int = 8,
                   degree: int = 4) -> Detection:
    """Defect regions of a scanned cloud (module docs)."""
    if len(points) < 50:
        raise ValueError(f"a cloud of {len(points)} points is too small to find defects in")
    model, r = fit_surface(points, degree)
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    outlier = np.abs(r) > k * max(sigma, 1e-7)
    idx = np.flatnonzero(outlier)
    regions: list[DefectRegion] = []
    if len(idx):
        tree = cKDTree(points[idx, :2])
        pairs = tree.query_pairs(link, output_type="ndarray")
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(idx), len(idx)))
        count, labels = connected_components(graph, directed=False)
        for label in range(count):
            members = idx[labels == label]
            if len(members) < min_points:
                outlier[members] = False
                continue
            p = points[members]
            c = p.mean(axis=0)
            radius = float(np.max(np.linalg.norm(p[:, :2] - c[:2], axis=1)))
            regions.append(DefectRegion(tuple(float(v) for v in c), radius, float(-r[members].mean()), len(members)))
    regions.sort(key=lambda region: (region.center[0], region.center[1]))
    return Detection(model, regions, outlier, sigma)


def match_defects(regions: list[DefectRegion], defects) -> tuple[int, int, int]:
    """``(true positives, false positives, false negatives)`` of detected ``regions`` against
    seeded ``defects`` (:class:`nrp.sim.cells.blade.Defect`): a region is true if its centre lies
    within a seeded defect's region grown by 3 mm; each seeded defect counts once."""
    hit = set()
    false = 0
    for region in regions:
        x, y = region.center[0], region.center[1]
        owners = [i for i, defect in enumerate(defects)
                  if _grown(defect, 0.003).contains(np.asarray(x), np.asarray(y))]
        if owners:
            hit.update(owners)
        else:
            false += 1
    return len(hit), false, len(defects) - len(hit)


def _grown(defect, margin: float):
    from dataclasses import replace

    return replace(defect, radius=defect.radius + margin)
