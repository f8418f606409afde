"""shadow.sdf: the signed distance field of a scene's static collision geometry."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from nrp.shadow.sdf import geom_distance, scene_sdf, static_geoms
from nrp.sim import robot as R

BOX_POS = np.array([0.4, 0.1, 0.3])
BOX_HALF = np.array([0.1, 0.05, 0.08])
BOUNDS = ([0.0, -0.3, 0.0], [0.8, 0.5, 0.6])


def box_cell(shift: float = 0.0, robot: bool = True, mesh: bool = False) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A rotated box on a floor, a free cube, (optionally) the robot and a mesh copy of the box."""
    spec = mujoco.MjSpec()
    wb = spec.worldbody
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1])
    a = np.radians(30) / 2
    wb.add_geom(name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=BOX_HALF.tolist(),
                pos=(BOX_POS + [shift, 0, 0]).tolist(), quat=[np.cos(a), 0, 0, np.sin(a)])
    cube = wb.add_body(name="cube", pos=[0.6, -0.2, 0.05])
    cube.add_freejoint()
    cube.add_geom(name="cube_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, 0.03])
    if mesh:
        v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * BOX_HALF
        spec.add_mesh(name="box_mesh", uservert=v.reshape(-1).tolist())
        wb.add_geom(name="mesh_box", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="box_mesh", pos=[0.2, 0.3, 0.3])
    if robot:
        R.attach_robot(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def analytic_box(p: np.ndarray) -> np.ndarray:
    a = np.radians(30)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    local = (p - BOX_POS) @ Rz
    q = np.abs(local) - BOX_HALF
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def test_static_geoms_leave_out_the_robot_and_free_bodies():
    m, _ = box_cell()
    names = {m.geom(g).name for g in static_geoms(m)}
    assert names == {"floor", "box"}
    assert {m.geom(g).name for g in static_geoms(m, bodies=["cube"])} == {"cube_geom"}
    assert {m.geom(g).name for g in static_geoms(m, exclude_bodies=["world"])} == set()
    with pytest.raises(KeyError, match="no body 'shelf'"):
        static_geoms(m, bodies=["shelf"])


def test_box_field_equals_the_analytic_distance(tmp_path):
    m, d = box_cell(robot=False)
    g = m.geom("box").id
    sdf = scene_sdf(m, d, voxel=0.01, bounds=BOUNDS, geoms=[g], cache_dir=tmp_path, truncate=1.0, dtype=torch.float64)
    rng = np.random.default_rng(0)
    pts = rng.uniform(np.add(BOUNDS[0], 0.05), np.subtract(BOUNDS[1], 0.05), (4000, 3))
    exact = analytic_box(pts)
    assert np.allclose(geom_distance(m, d, g, pts), exact, atol=1e-12)
    got = sdf.distance(torch.as_tensor(pts)[None]).numpy()[0]
    # trilinear interpolation of an exact field: within a fraction of a voxel, exact far from edges
    assert np.abs(got - exact).max() < 0.004
    assert np.abs(got - exact).mean() < 5e-4
    lo = np.asarray(BOUNDS[0])
    centres = lo + 0.01 * rng.integers(5, 60, (200, 3))
    assert np.allclose(sdf.distance(torch.as_tensor(centres)).numpy(), analytic_box(centres), atol=1e-6)
    # the interpolated gradient points away from the box with unit length outside it
    dist, grad = sdf.query(torch.as_tensor(pts))
    away = exact > 0.03
    assert np.allclose(np.linalg.norm(grad.numpy()[away], axis=-1), 1, atol=0.05)
    step = 1e-4 * grad.numpy()[away]
    assert np.all(analytic_box(pts[away] + step) > exact[away])
    # truncated: exact up to `truncate` around the geom's box, clamped beyond
    near = scene_sdf(m, d, voxel=0.01, bounds=BOUNDS, geoms=[g], cache=False, truncate=0.1, dtype=torch.float64)
    got = near.distance(torch.as_tensor(pts)).numpy()
    assert np.abs(got - exact)[exact < 0.09].max() < 0.004
    assert np.all(got <= 0.1 + 1e-6) and np.all(got[exact > 0.25] == pytest.approx(0.1))


def test_union_of_the_scene_and_mesh_geoms():
    m, d = box_cell(mesh=True)
    sdf = scene_sdf(m, d, voxel=0.02, bounds=BOUNDS, cache=False)
    p = torch.tensor([[0.4, 0.1, 0.3], [0.2, 0.3, 0.3], [0.2, 0.3, 0.45], [0.7, 0.45, 0.05], [0.6, -0.2, 0.05]],
                     dtype=torch.float32)
    got = sdf.distance(p).numpy()
    assert got[0] == pytest.approx(-0.05, abs=1e-3)          # inside the box: -(smallest half size)
    assert got[1] == pytest.approx(-0.05, abs=1e-3)          # inside the mesh copy (its convex hull)
    assert got[2] == pytest.approx(0.07, abs=2e-3)           # above the mesh box
    assert got[3] == pytest.approx(0.05, abs=1e-3)           # above the floor
    assert got[4] == pytest.approx(0.05, abs=1e-3)           # the free cube is not an obstacle


def test_query_is_differentiable_in_the_points():
    m, d = box_cell(robot=False)
    sdf = scene_sdf(m, d, voxel=0.02, bounds=BOUNDS, cache=False, dtype=torch.float64)
    pts = torch.tensor([[0.55, 0.21, 0.33], [0.31, -0.07, 0.41]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: sdf.query(p), (pts,), eps=1e-6, atol=1e-6)
    # the gradient grid agrees with the derivative of the distance interpolation (to the voxel scale)
    g_auto, = torch.autograd.grad(sdf.distance(pts).sum(), pts)
    _, g_grid = sdf.query(pts)
    assert torch.allclose(g_auto, g_grid, atol=0.1)


def test_cache_hit_and_miss(tmp_path):
    m, d = box_cell()
    first = scene_sdf(m, d, voxel=0.02, bounds=BOUNDS, cache_dir=tmp_path)
    assert not first.from_cache and len(list(tmp_path.glob("sdf-*.npz"))) == 1
    again = scene_sdf(m, d, voxel=0.02, bounds=BOUNDS, cache_dir=tmp_path)
    assert again.from_cache and again.key == first.key
    assert torch.equal(again.values, first.values) and torch.equal(again.gradient, first.gradient)
    m2, d2 = box_cell(shift=0.05)                             # the box moved: a new field
    moved = scene_sdf(m2, d2, voxel=0.02, bounds=BOUNDS, cache_dir=tmp_path)
    assert not moved.from_cache and moved.key != first.key
    coarse = scene_sdf(m, d, voxel=0.04, bounds=BOUNDS, cache_dir=tmp_path)
    assert not coarse.from_cache and len(list(tmp_path.glob("sdf-*.npz"))) == 3


def test_bad_input_is_named():
    m, d = box_cell(robot=False)
    with pytest.raises(ValueError, match="bounds"):
        scene_sdf(m, d, bounds=([0, 0, 0], [0, 1, 1]), cache=False)
    with pytest.raises(ValueError, match="voxel"):
        scene_sdf(m, d, voxel=0, cache=False)
    spec = mujoco.MjSpec()
    spec.add_hfield(name="terrain", nrow=2, ncol=2, size=[1, 1, 0.1, 0.1], userdata=[0, 0, 0, 0])
    spec.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain")
    hm = spec.compile()
    with pytest.raises(ValueError, match="geom 'ground'.*HFIELD"):
        scene_sdf(hm, None, bounds=BOUNDS, cache=False)
