"""The surface-treatment cell, its perception and planning, and the hybrid force-position path
skill: the program format's path of poses, the line scanner, defect detection, the coverage
planner and ``follow_path_force`` in the MuJoCo physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nrp.formats.namespaces import NRP
from nrp.formats.program import Program, Skill, Subprogram
from nrp.formats.program_text import from_text, to_text
from nrp.formats.values import Param, ProgramError
from nrp.sim import skills as S
from nrp.sim.cells.blade import PAD_DIAMETER, BladeCell, Defect
from nrp.sim.coverage import meander, path_quality, region_around
from nrp.sim.geometry import matrix_to_pose, pose_to_matrix
from nrp.sim.perception import detect_defects, match_defects, scan

POSES = ((0.4, 0.0, 0.1, 1, 0, 0, 0), (0.41, 0.0, 0.1, 1, 0, 0, 0), (0.42, 0.01, 0.1, 1, 0, 0, 0))


# ------------------------------------------------------------------------- the program format
def test_a_path_of_poses_round_trips_through_json_and_text():
    skill = Skill("follow_path_force", "sand", {"path": POSES, "force": 12})
    program = Program("p", subprograms=[Subprogram("s", NRP + "Sanding", skills=[skill])])
    assert skill.params["path"] == Param(POSES, "m", "poses")
    assert skill.params["max_deviation"] == Param(0.005, "m")
    text = to_text(program)
    assert "path=poses(\n" in text and "(0.42, 0.01, 0.1, 1, 0, 0, 0),\n" in text
    assert from_text(text) == program == Program.from_json(program.to_json())


def test_paths_of_poses_are_checked():
    with pytest.raises(ProgramError, match=r"params.path: expected poses: at least 2"):
        Skill("follow_path_force", "s", {"path": POSES[:1]})
    with pytest.raises(ProgramError, match=r"params.path\[1\]: quaternion .* has norm 2"):
        Skill("follow_path_force", "s", {"path": (POSES[0], (0.4, 0, 0.1, 2, 0, 0, 0))})
    with pytest.raises(ProgramError, match="force: 31 N exceeds max_force = 30 N|params.force: 31 N"):
        Skill("follow_path_force", "s", {"path": POSES, "force": 31, "max_force": 30})
    doc = Program("p", subprograms=[Subprogram("s", NRP + "Sanding", skills=[
        Skill("follow_path_force", "sand", {"path": POSES})])]).to_json()
    doc["subprograms"][0]["skills"][0]["params"]["path"]["value"][0] = [0.4, 0.0]
    with pytest.raises(ProgramError, match=r"params.path.value\[0\]: expected at least 7 entries, got 2"):
        Program.from_json(doc)


# ------------------------------------------------------------------------- perception
@pytest.fixture(scope="module")
def cell() -> BladeCell:
    return BladeCell(seed=0)


@pytest.fixture(scope="module")
def cloud(cell):
    return scan(cell, cell.workpieces["BladeSection_0"], seed=1)


def test_the_scanner_sees_the_true_surface(cell, cloud):
    assert len(cloud) > 15_000
    error = cloud[:, 2] - cell.surface.height(cloud[:, 0], cloud[:, 1])
    assert abs(float(np.mean(error))) < 2e-5 and 3e-5 < float(np.std(error)) < 1e-4   # the scanner's noise
    x0, x1, y0, y1 = cell.workpieces["BladeSection_0"].bounds
    assert cloud[:, 0].min() < x0 + 0.005 and cloud[:, 0].max() > x1 - 0.005
    assert cloud[:, 1].min() < y0 + 0.005 and cloud[:, 1].max() > y1 - 0.005


def test_defect_detection_finds_the_seeded_defects(cell, cloud):
    found = detect_defects(cloud)
    assert match_defects(found.regions, cell.defects) == (len(cell.defects), 0, 0)
    kinds = {d.kind for d in cell.defects}
    assert {"dent", "bump"} <= {r.kind for r in found.regions} and "scratch" in kinds
    x, y = cloud[:, 0], cloud[:, 1]                                 # the fit ignores the defects
    assert float(np.max(np.abs(found.surface.height(x, y) - cell.surface.nominal(x, y)))) < 5e-5


def test_a_defect_free_surface_has_no_defect_regions(cell):
    panel = scan(cell, cell.workpieces["TestPanel_0"], seed=2)
    assert detect_defects(panel).regions == []


def test_matching_counts_false_positives_and_negatives():
    defects = [Defect("dent", (0.5, 0.0), 0.01, 0.001), Defect("bump", (0.45, -0.1), 0.01, -0.001)]
    from nrp.sim.perception import DefectRegion
    regions = [DefectRegion((0.501, 0.0, 0.1), 0.01, 0.001, 30), DefectRegion((0.6, 0.1, 0.1), 0.01, 0.001, 30)]
    assert match_defects(regions, defects) == (1, 1, 1)


# ------------------------------------------------------------------------- planning
def test_the_meander_covers_the_region_normal_to_the_surface(cell, cloud):
    found = detect_defects(cloud)
    region = region_around(found.regions, PAD_DIAMETER, cell.workpieces["BladeSection_0"].bounds)
    for region_defect in found.regions:                              # every defect inside the region
        assert region[0] <= region_defect.center[0] <= region[1] and region[2] <= region_defect.center[1] <= region[3]
    poses = meander(found.surface, region, PAD_DIAMETER, overlap=0.4, step=0.005)
    quality = path_quality(poses)
    assert quality["max_step"] <= 0.005 * 1.01 and quality["max_turn"] < math.radians(2)
    middle = np.abs(poses[:, 0] - 0.5 * (region[0] + region[1])) < 2.6e-3    # the lanes cross the middle once each
    lanes = np.unique(np.round(poses[middle, 1], 6))
    assert lanes[0] == pytest.approx(region[2]) and lanes[-1] == pytest.approx(region[3])
    assert np.allclose(np.diff(lanes), np.diff(lanes)[0], atol=2e-6) and np.diff(lanes)[0] <= PAD_DIAMETER * 0.6 + 1e-9
    deviation = poses[:, 2] - cell.surface.nominal(poses[:, 0], poses[:, 1])
    assert float(np.max(np.abs(deviation))) < 1e-4
    eps = 1e-4                                                      # tool z is minus the true normal
    for p in poses[::25]:
        gx = (cell.surface.nominal(p[0] + eps, p[1]) - cell.surface.nominal(p[0] - eps, p[1])) / (2 * eps)
        gy = (cell.surface.nominal(p[0], p[1] + eps) - cell.surface.nominal(p[0], p[1] - eps)) / (2 * eps)
        n = np.array([-gx, -gy, 1.0]) / math.sqrt(gx * gx + gy * gy + 1)
        assert pose_to_matrix(p)[:3, 2] @ n == pytest.approx(-1.0, abs=1e-4)


# ------------------------------------------------------------------------- the skill
def _short_path(cell) -> np.ndarray:
    found = detect_defects(scan(cell, cell.workpieces["BladeSection_0"], seed=1))
    return meander(found.surface, (0.44, 0.52, -0.12, -0.095), PAD_DIAMETER, overlap=0.5, step=0.005)


def _in_contact(cell, path):
    ctl = cell.controller()
    start = pose_to_matrix(path[0])
    above = start.copy()
    above[:3, 3] -= 0.02 * start[:3, 2]
    assert S.move_linear(ctl, matrix_to_pose(above), vel=0.1, acc=0.25).success
    assert S.move_linear_relative_contact(ctl, max_distance=0.04, force_threshold=5, vel=0.01).success
    return ctl


def test_follow_path_force_tracks_the_force_along_the_path(cell):
    path = _short_path(cell)
    ctl = _in_contact(cell, path)
    result = S.follow_path_force(ctl, path, force=10, max_deviation=0.005, max_force=30, vel=0.02, acc=0.1)
    assert result.success, result.reason
    assert result.info["force_error_mean"] < 3.0 and result.info["max_offset"] <= 0.005
    end = ctl.tcp_matrix()[:3, 3]
    assert np.linalg.norm(end - np.asarray(path[-1][:3])) < 0.004
    fz = result.trajectory[15:, 18]
    assert 8.0 < float(np.mean(fz)) < 12.0


def test_follow_path_force_refuses_a_start_off_the_path_and_stops_at_max_force(cell):
    path = _short_path(cell)
    ctl = cell.controller()
    result = S.follow_path_force(ctl, path)
    assert not result.success and "from the path's start" in result.reason
    ctl = _in_contact(cell, path)
    result = S.follow_path_force(ctl, path, force=25, max_force=26, max_deviation=0.005)
    assert not result.success and "exceeds max_force" in result.reason
