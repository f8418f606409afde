"""Data collection in the MuJoCo peg cell, training on it, the black-box baselines, and the
``nrp shadow`` / ``nrp optimize`` commands end to end (small sizes)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nrp.api.cli import main
from nrp.formats.namespaces import NRP
from nrp.formats.program import Program, Skill, Subprogram
from nrp.formats.trajectories import load_trajectories
from nrp.shadow.blackbox import cma_es, random_search
from nrp.shadow.collect import (collect, load_executions, peg_search_program, sample_values, save_executions, summarize,
                                worker_pool)
from nrp.shadow.datasets import SkillDataset
from nrp.shadow.skills import ShadowSkill
from nrp.sim.cells.peg import HOLE_PLATE, HOLE_PLATE_GEOMS, PegCell

BOX = {"peg/search.path_increment": (0.001, 0.003), "peg/search.vel": (0.01, 0.03), "peg/search.acc": (0.1, 0.3)}


@pytest.fixture(scope="module")
def cell() -> PegCell:
    return PegCell()


@pytest.fixture(scope="module")
def runs(cell):
    return collect(peg_search_program(), 6, box=BOX, seed=3, cell=cell)


def test_the_hole_moves_between_executions(cell):
    ctl = cell.at_hole((0.003, -0.002))
    assert np.allclose(cell.hole_offset, (0.003, -0.002))
    geom = cell.model.geom(HOLE_PLATE_GEOMS[0]).pos
    assert geom[0] == pytest.approx(cell.hole_nominal[0][0] + 0.003) and geom[1] == pytest.approx(HOLE_PLATE[1] - 0.002)
    tcp = ctl.tcp_pose()
    assert np.allclose(tcp[:2], HOLE_PLATE, atol=2e-3) and ctl.held == cell.model.body("peg").id
    cell.at_hole((0.0, 0.0))
    assert np.allclose(cell.model.geom(HOLE_PLATE_GEOMS[0]).pos, cell.hole_nominal[0])
    with pytest.raises(ValueError, match="hole offset"):
        cell.set_hole_offset((0.1,))


def test_worker_processes_and_a_reused_pool_give_the_executions_of_one_process(runs):
    """The simulation is deterministic: the same seeds give the same executions wherever they run."""
    program = peg_search_program()
    with worker_pool(2) as pool:
        pooled = [collect(program, 6, box=BOX, seed=3, workers=2, pool=pool) for _ in range(2)]
    for again in pooled:
        assert [r.values for r in again] == [r.values for r in runs]
        assert [r.success for r in again] == [r.success for r in runs]
        assert all(np.allclose(a.results[-1].trajectory, b.results[-1].trajectory) for a, b in zip(again, runs))


def test_parameters_are_sampled_inside_their_domains():
    program = peg_search_program()
    rng = np.random.default_rng(0)
    samples = [sample_values(program, ["peg/search.extents_x", "peg/search.min_force", "peg/search.max_force"], rng,
                             {"peg/search.max_force": (1.0, 10.0)}) for _ in range(200)]
    ex = np.array([s["peg/search.extents_x"] for s in samples])
    assert 0.001 <= ex.min() and ex.max() <= 0.05 and ex.max() - ex.min() > 0.04       # the declared domain
    assert all(s["peg/search.min_force"] <= s["peg/search.max_force"] <= 10.0 for s in samples)
    with pytest.raises(ValueError, match="is not inside its domain"):
        sample_values(program, ["peg/search.vel"], rng, {"peg/search.vel": (0.0, 0.05)})
    moving = Program("p", subprograms=[Subprogram("s", NRP + "MoveLinear", skills=[
        Skill("move_linear", "go", {"goal": (0.5, 0.0, 0.3, 1, 0, 0, 0)})])])
    with pytest.raises(ValueError, match="s/go.goal has no domain"):
        sample_values(moving, ["s/go.goal"], rng)


def test_collected_executions_become_a_skill_dataset(runs, tmp_path):
    assert len(runs) == 6 and all(r.results[0].skill == "move_linear_relative_contact" for r in runs)
    for r in runs:
        v = r.values
        assert 0.001 <= v["peg/search.path_increment"] <= 0.003 and 0.01 <= v["peg/search.vel"] <= 0.03
        assert r.results[-1].params["vel"] == pytest.approx(v["peg/search.vel"]) or len(r.results) == 1
    metrics = summarize(runs)
    assert metrics["executions"] == 6 and 0 <= metrics["failure_rate"] <= 1 and metrics["cycle_time"] > 0.5
    path = save_executions(tmp_path / "runs.npz", runs, note="test")
    batch = load_trajectories(path)
    assert batch.meta["note"] == "test" and len(batch.meta["hole_offset"]) == len(batch)
    again = load_executions(path, peg_search_program())          # what summarize measures comes back
    assert summarize(again) == metrics and [r.values for r in again] == [r.values for r in runs]
    assert all(np.allclose(a.offset, r.offset) and a.complete == r.complete for a, r in zip(again, runs))
    searches = [r for r in runs if len(r.results) == 2]
    data = SkillDataset.load(path, "search", steps=60, stride=5)
    assert len(data) == len(searches) and data.x.shape == (len(searches), 9) and data.trajectories.shape[1:] == (60, 22)
    assert data.dt == pytest.approx(0.1)
    first = searches[0].results[1]
    assert torch.allclose(data.start[0], torch.as_tensor(first.trajectory[0], dtype=torch.float32))
    assert float(data.x[0, 7]) == pytest.approx(first.params["vel"])
    assert list(data.success) == [r.results[1].success for r in searches]
    with pytest.raises(ValueError, match="no executions of 'wiggle'"):
        SkillDataset.load(path, "wiggle", steps=60)


def test_black_box_optimisers_on_a_noisy_quadratic():
    rng = np.random.default_rng(0)
    evaluations = []

    def noisy(X, repeats):
        evaluations.append(len(X) * repeats)
        return ((X - 0.3) ** 2).sum(axis=1) + rng.normal(0, 0.01, len(X)) / np.sqrt(repeats)

    lo, hi = np.zeros(3), np.ones(3)
    best, log = cma_es(noisy, lo, hi, np.full(3, 0.9), budget=600, repeats=5, seed=0)
    assert np.abs(best - 0.3).max() < 0.08 and sum(evaluations) <= 600
    evaluations.clear()
    best, log = random_search(noisy, lo, hi, budget=300, repeats=3, seed=0)
    assert sum(evaluations) == 300 and ((best - 0.3) ** 2).sum() < 0.05


def test_the_shadow_commands_end_to_end(tmp_path, capsys):
    data = tmp_path / "runs.npz"
    assert main(["shadow", "collect", "-n", "4", "--seed", "1", "--box", "peg/search.vel=0.01:0.03",
                 "-o", str(data)]) == 0
    assert "4 executions of peg_search" in capsys.readouterr().out
    models = tmp_path / "models"
    assert main(["shadow", "train", str(data), "-o", str(models), "--skill", "search", "--hidden", "8",
                 "--layers", "1", "--adapter-stride", "3", "--epochs", "2", "--held-out", "0.25"]) == 0
    assert ShadowSkill.load(models / "spiral_search_relative.pt").adaptation.adapter.stride == 3
    assert "spiral_search_relative.pt: 3 executions" in capsys.readouterr().out
    assert main(["shadow", "train", str(data), "-o", str(models), "--adapter-stride", "0"]) == 2
    assert "--adapter-stride must be >= 1, got 0" in capsys.readouterr().err
    assert main(["shadow", "eval", str(models), str(data), "--json", "--plot", str(tmp_path / "eval.png")]) == 0
    report = json.loads(capsys.readouterr().out)
    assert 0 <= report["spiral_search_relative.pt"]["success_accuracy"] <= 1 and (tmp_path / "eval.png").is_file()
    program = tmp_path / "program.json"
    peg_search_program().save(program)
    out = tmp_path / "optimized.json"
    assert main(["optimize", str(program), "--objective", "fail+0.02*cycle", "-o", str(out), "--models", str(models),
                 "--iterations", "5", "--starts", "2", "--freeze", "peg/touch", "--plot", str(tmp_path / "spi.png")]) == 0
    text = capsys.readouterr().out
    assert "objective fail+0.02*cycle:" in text and (tmp_path / "spi.png").is_file()
    optimised = Program.load(out)
    assert optimised.parameters()["peg/touch.vel"] == peg_search_program().parameters()["peg/touch.vel"]
    assert out.with_suffix(".txt").read_text().startswith("# nrp-program/1")
    assert main(["optimize", str(program), "--objective", "fail+speed", "-o", str(out)]) == 2
    assert "unknown term 'speed'" in capsys.readouterr().err
    assert main(["optimize", str(tmp_path / "none.json"), "-o", str(out)]) == 2
