"""Signed distance field of a MuJoCo scene's static collision geometry, as a torch voxel grid.

The planner of :mod:`nrp.shadow.planner` needs the distance from any point of the robot to the
nearest obstacle, and its gradient, fast and differentiably. :func:`scene_sdf` builds it from a
compiled MuJoCo model: every *static* collision geom (its body and all its ancestors have no
joint, so the robot, free objects and drawers are left out; ``contype | conaffinity != 0``) is
evaluated exactly at every voxel centre (closed-form distances of MuJoCo's primitives: plane,
sphere, capsule, cylinder, box, ellipsoid (approximate); meshes as their convex hull, which is
what MuJoCo collides, with trimesh), the field is the minimum over geoms, and its gradient
grid is taken by central differences::

    from nrp.shadow.sdf import scene_sdf
    sdf = scene_sdf(scene.model, scene.data, voxel=0.02)      # cached on disk by geometry hash
    d, g = sdf.query(points)          # points (B, N, 3) world -> d (B, N) metres, g (B, N, 3)
    sdf.distance(points)              # just d; both are differentiable in ``points``

``query`` interpolates the distance grid and the gradient grid trilinearly with plain torch
ops, so derivatives of any order flow through (SPI-DP differentiates through the planner,
whose Jacobians contain ``g``). Outside the grid the field is clamped to its border values.

Cache: the grid is stored as ``<cache_dir>/sdf-<hash>.npz``, the hash taken over the selected
geoms' types, sizes, world poses and mesh data, the bounds and the voxel size. The directory
is ``cache_dir`` if given, else ``$NRP_CACHE/sdf``, else ``~/.cache/nrp/sdf``; ``cache=False``
disables it. :attr:`SignedDistanceField.from_cache` tells whether a grid was read from disk.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import mujoco
import numpy as np
import torch

__all__ = ["SignedDistanceField", "scene_sdf", "static_geoms", "geom_distance", "default_cache_dir"]

_FORMAT = "nrp-sdf/1"
_G = mujoco.mjtGeom


def default_cache_dir() -> Path:
    """``$NRP_CACHE/sdf`` if ``NRP_CACHE`` is set, else ``~/.cache/nrp/sdf``."""
    root = os.environ.get("NRP_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "nrp") / "sdf"


# --------------------------------------------------------------------------- analytic distances


def _box(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0)


def _cylinder(p: np.ndarray, r: float, h: float) -> np.ndarray:
    d = np.stack([np.linalg.norm(p[:, :2], axis=-1) - r, np.abs(p[:, 2]) - h], axis=-1)
    return np.minimum(d.max(axis=-1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=-1)


def _capsule(p: np.ndarray, r: float, h: float) -> np.ndarray:
    c = p.copy()
    c[:, 2] = p[:, 2] - np.clip(p[:, 2], -h, h)
    return np.linalg.norm(c, axis=-1) - r


def _ellipsoid(p: np.ndarray, radii: np.ndarray) -> np.ndarray:
    # first-order approximation (exact for spheres, within the smallest radius' scale otherwise)
    k0 = np.linalg.norm(p / radii, axis=-1)
    k1 = np.linalg.norm(p / (radii * radii), axis=-1)
    return np.where(k1 > 1e-12, k0 * (k0 - 1.0) / np.maximum(k1, 1e-12), -radii.min())


def _mesh(p: np.ndarray, model: mujoco.MjModel, mesh_id: int, chunk: int = 200_000) -> np.ndarray:
    """Signed distance to the convex hull of a mesh (MuJoCo collides meshes as convex hulls)."""
    import trimesh

    adr, n = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    hull = trimesh.Trimesh(vertices=np.array(model.mesh_vert[adr:adr + n], float)).convex_hull
    lo, hi = hull.bounds
    # far from the hull its box is close enough (a lower bound: conservative for collision)
    out = _box(p - (lo + hi) / 2, (hi - lo) / 2)
    near = np.flatnonzero(out < 0.1)
    for s in range(0, len(near), chunk):
        idx = near[s:s + chunk]
        out[idx] = -trimesh.proximity.signed_distance(hull, p[idx])   # trimesh: positive inside
    return out


def geom_distance(model: mujoco.MjModel, data: mujoco.MjData, geom: int, points: np.ndarray) -> np.ndarray:
    """Signed distance (P,) of world points (P, 3) to geom ``geom`` (id) at its pose in ``data``.

    Negative inside. Raises ``ValueError`` naming the geom for types without a distance
    (height fields, SDF plugins).
    """
    R = data.geom_xmat[geom].reshape(3, 3)
    p = (np.asarray(points, float) - data.geom_xpos[geom]) @ R      # into the geom frame
    size = model.geom_size[geom]
    t = int(model.geom_type[geom])
    if t == _G.mjGEOM_PLANE:
        return p[:, 2].copy()
    if t == _G.mjGEOM_SPHERE:
        return np.linalg.norm(p, axis=-1) - size[0]
    if t == _G.mjGEOM_CAPSULE:
        return _capsule(p, size[0], size[1])
    if t == _G.mjGEOM_CYLINDER:
        return _cylinder(p, size[0], size[1])
    if t == _G.mjGEOM_BOX:
        return _box(p, size[:3])
    if t == _G.mjGEOM_ELLIPSOID:
        return _ellipsoid(p, size[:3])
    if t == _G.mjGEOM_MESH:
        return _mesh(p, model, int(model.geom_dataid[geom]))
    name = model.geom(geom).name or f"geom{geom}"
    raise ValueError(f"geom {name!r}: no signed distance for geom type {_G(t).name}")


# --------------------------------------------------------------------------- geom selection


def _body_is_static(model: mujoco.MjModel, body: int) -> bool:
    while body > 0:
        if model.body_jntnum[body] > 0:
            return False
        body = int(model.body_parentid[body])
    return True


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    out = {root}
    for b in range(root + 1, model.nbody):
        if int(model.body_parentid[b]) in out:
            out.add(b)
    return out


def static_geoms(model: mujoco.MjModel, bodies: Iterable[str] | None = None,
                 exclude_bodies: Iterable[str] = (), robot: str | None = "base") -> list[int]:
    """Ids of the collision geoms the field is built from.

    Default: every collision geom (``contype | conaffinity != 0``) on a static body (no joint
    on it or any ancestor; this leaves out free or jointed objects), except the robot (the
    subtree of body ``robot``, if the model has it). ``bodies`` selects by body name instead
    (each with its subtree, static or not); ``exclude_bodies`` removes bodies (with their
    subtrees). Unknown names raise ``KeyError``.
    """
    def ids(names: Iterable[str], what: str) -> set[int]:
        out: set[int] = set()
        for name in names:
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if bid < 0:
                raise KeyError(f"{what}: no body {name!r} in the model")
            out |= _subtree(model, bid)
        return out

    chosen = ids(bodies, "bodies") if bodies is not None else None
    excluded = ids(exclude_bodies, "exclude_bodies")
    if robot is not None and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, robot) >= 0:
        excluded |= ids([robot], "robot")
    out = []
    for g in range(model.ngeom):
        if not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        b = int(model.geom_bodyid[g])
        if b in excluded:
            continue
        if chosen is not None and b not in chosen:
            continue
        if chosen is None and not _body_is_static(model, b):
            continue
        out.append(g)
    return out


# --------------------------------------------------------------------------- the field


@dataclass
class SignedDistanceField:
    """A voxel grid of signed distances (m) and their gradient, queried by trilinear interpolation.

    ``values`` is (X, Y, Z) at the voxel centres ``origin + voxel * (i, j, k)`` (world frame);
    ``gradient`` is (X, Y, Z, 3). Use :func:`scene_sdf` to build one from a MuJoCo model.
    """

    values: torch.Tensor
    gradient: torch.Tensor
    origin: torch.Tensor          # (3,) world position of voxel (0, 0, 0)
    voxel: float
    key: str = ""
    from_cache: bool = False

    def __post_init__(self) -> None:
        # distance and gradient side by side (X, Y, Z, 4): one gather per corner in query()
        self._both = torch.cat([self.values[..., None], self.gradient], dim=-1).contiguous()

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.values.shape)  # type: ignore[return-value]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower (3,), upper (3,)) world corners of the grid (voxel centres)."""
        lo = self.origin.detach().cpu().numpy().astype(float)
        return lo, lo + self.voxel * (np.array(self.shape) - 1)

    def to(self, dtype: torch.dtype | None = None, device=None) -> "SignedDistanceField":
        """A copy with the grids in ``dtype`` / on ``device``."""
        kw = {"dtype": dtype, "device": device}
        return SignedDistanceField(self.values.to(**kw), self.gradient.to(**kw), self.origin.to(**kw),
                                   self.voxel, self.key, self.from_cache)

    def _corners(self, points: torch.Tensor):
        """Cell indices and fractional coordinates of points (..., 3)."""
        dims = torch.tensor(self.shape, device=points.device)
        u = (points - self.origin.to(points)) / self.voxel
        u = torch.minimum(torch.clamp(u, min=0.0), (dims - 1).to(u))
        i0 = torch.minimum(u.detach().floor().long(), dims - 2)
        return i0, u - i0.to(u)

    def _interp(self, grid: torch.Tensor, i0: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """Trilinear interpolation of grid (X, Y, Z, C) at cells i0 (P, 3), fractions f (P, 3) -> (P, C)."""
        X, Y, Z, C = grid.shape
        flat = grid.reshape(-1, C)
        base = (i0[:, 0] * Y + i0[:, 1]) * Z + i0[:, 2]
        out = 0
        for dx in (0, 1):
            wx = f[:, 0] if dx else 1 - f[:, 0]
            for dy in (0, 1):
                wy = f[:, 1] if dy else 1 - f[:, 1]
                for dz in (0, 1):
                    wz = f[:, 2] if dz else 1 - f[:, 2]
                    v = flat.index_select(0, base + ((dx * Y + dy) * Z + dz))   # (much faster than [])
                    out = out + (wx * wy * wz)[:, None] * v
        return out

    def query(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Distance and gradient at world points.

        Args:
            points: (..., 3), e.g. (B, N, 3).
        Returns:
            ``(d (...), g (...,3))``: interpolated signed distance (m) and interpolated gradient
            of the distance (unit length away from obstacles, except near medial ridges).
        """
        shape = points.shape[:-1]
        p = points.reshape(-1, 3)
        i0, f = self._corners(p)
        out = self._interp(self._both.to(p), i0, f)
        return out[:, 0].reshape(shape), out[:, 1:].reshape(*shape, 3)

    def distance(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance (...) at world points (..., 3), trilinear in the distance grid."""
        shape = points.shape[:-1]
        p = points.reshape(-1, 3)
        i0, f = self._corners(p)
        return self._interp(self.values.to(p)[..., None], i0, f)[:, 0].reshape(shape)


def _geometry_key(model: mujoco.MjModel, data: mujoco.MjData, geoms: Sequence[int], lo: np.ndarray,
                  hi: np.ndarray, voxel: float, truncate: float) -> str:
    h = hashlib.sha256(_FORMAT.encode())
    h.update(np.round(np.concatenate([lo, hi, [voxel, truncate]]), 6).tobytes())
    for g in geoms:
        h.update(np.array([model.geom_type[g]], np.int64).tobytes())
        h.update(np.round(model.geom_size[g], 6).tobytes())
        h.update(np.round(data.geom_xpos[g], 6).tobytes())
        h.update(np.round(data.geom_xmat[g], 6).tobytes())
        if model.geom_type[g] == _G.mjGEOM_MESH:
            m = int(model.geom_dataid[g])
            adr, n = model.mesh_vertadr[m], model.mesh_vertnum[m]
            h.update(np.round(model.mesh_vert[adr:adr + n], 6).tobytes())
    return h.hexdigest()[:24]


def _geom_aabb(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned bounding box of a geom (not a plane)."""
    # MuJoCo's local AABB (centre, half sizes) in the geom frame, rotated into the world
    aabb = model.geom_aabb[g]
    R = data.geom_xmat[g].reshape(3, 3)
    centre = data.geom_xpos[g] + R @ aabb[:3]
    half = np.abs(R) @ aabb[3:]
    return centre - half, centre + half


def _robot_bounds(model: mujoco.MjModel, data: mujoco.MjData, reach: float) -> tuple[np.ndarray, np.ndarray]:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    c = data.xpos[bid].copy() if bid >= 0 else np.zeros(3)
    return c - np.array([reach, reach, 0.5]), c + np.array([reach, reach, reach + 0.2])


def scene_sdf(model: mujoco.MjModel, data: mujoco.MjData | None = None, voxel: float = 0.02,
              bounds: tuple[Sequence[float], Sequence[float]] | None = None, geoms: Sequence[int] | None = None,
              bodies: Iterable[str] | None = None, exclude_bodies: Iterable[str] = (),
              cache: bool = True, cache_dir: str | Path | None = None, reach: float = 1.2,
              truncate: float = 0.3, dtype: torch.dtype = torch.float32) -> SignedDistanceField:
    """The signed distance field of a model's static collision geometry (see the module docs).

    Args:
        model, data: the compiled scene; geoms are placed at ``data``'s configuration (the
            model's ``qpos0`` if None).
        voxel: grid spacing (m).
        bounds: (lower (3,), upper (3,)) world box of the grid; default: the robot's reach
            (``reach`` m around body ``base``, 0.5 m below it, ``reach + 0.2`` above).
        geoms: explicit geom ids (default :func:`static_geoms` with ``bodies`` / ``exclude_bodies``).
        cache, cache_dir: disk cache (module docs).
        truncate: distances are computed up to this far from each geom's bounding box and
            clamped to it beyond (m; the planner only needs distances below its margin).
        dtype: dtype of the returned grids.
    """
    if voxel <= 0:
        raise ValueError(f"voxel: must be > 0, got {voxel}")
    scratch = mujoco.MjData(model)          # geom poses at data's configuration, data untouched
    if data is not None:
        scratch.qpos[:] = data.qpos
        scratch.mocap_pos[:], scratch.mocap_quat[:] = data.mocap_pos, data.mocap_quat
    mujoco.mj_kinematics(model, scratch)
    data = scratch
    if geoms is None:
        geoms = static_geoms(model, bodies, exclude_bodies)
    geoms = list(geoms)
    if bounds is None:
        lo, hi = _robot_bounds(model, data, reach)
    else:
        lo, hi = (np.asarray(b, float) for b in bounds)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise ValueError(f"bounds: expected (lower (3,), upper (3,)) with upper > lower, got {bounds}")
    dims = np.maximum(np.ceil((hi - lo) / voxel).astype(int) + 1, 2)
    if truncate <= 0:
        raise ValueError(f"truncate: must be > 0, got {truncate}")
    key = _geometry_key(model, data, geoms, lo, hi, voxel, truncate)
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = directory / f"sdf-{key}.npz"
    if cache and path.exists():
        z = np.load(path)
        return SignedDistanceField(torch.as_tensor(z["values"], dtype=dtype), torch.as_tensor(z["gradient"], dtype=dtype),
                                   torch.as_tensor(z["origin"], dtype=dtype), float(z["voxel"]), key, True)
    values = np.full(tuple(dims), truncate, dtype=np.float64)
    for g in geoms:
        # only the voxels within `truncate` of the geom's bounding box (planes: everywhere)
        if model.geom_type[g] == _G.mjGEOM_PLANE:
            i0, i1 = np.zeros(3, int), dims
        else:
            box_lo, box_hi = _geom_aabb(model, data, g)
            i0 = np.clip(np.floor((box_lo - truncate - lo) / voxel).astype(int), 0, dims)
            i1 = np.clip(np.ceil((box_hi + truncate - lo) / voxel).astype(int) + 1, 0, dims)
        if np.any(i1 <= i0):
            continue
        axes = [lo[i] + voxel * np.arange(i0[i], i1[i]) for i in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        block = values[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
        np.minimum(block, geom_distance(model, data, g, pts).reshape(block.shape), out=block)
    values = values.astype(np.float32)
    gradient = np.stack(np.gradient(values.astype(np.float64), voxel), axis=-1).astype(np.float32)
    if cache:
        directory.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, values=values, gradient=gradient, origin=lo, voxel=voxel, format=_FORMAT)
        os.replace(tmp, path)
    return SignedDistanceField(torch.as_tensor(values, dtype=dtype), torch.as_tensor(gradient, dtype=dtype),
                               torch.as_tensor(lo, dtype=dtype), float(voxel), key, False)
