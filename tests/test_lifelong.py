"""Lifelong SPI (shadow/lifelong.py): pretraining over a family of environments, finetuning from the
pretrained model, the ring buffer, the loop and its state across restarts, the CLI and the service
resource -- on small real executions in the MuJoCo peg cell."""

from __future__ import annotations

import json
import shutil

import httpx
import numpy as np
import pytest
import torch

from nrp.api.cli import main
from nrp.api.server import ServerProcess
from nrp.formats.errors import InputError
from nrp.shadow.collect import Execution, collect, execute
from nrp.shadow.lifelong import (BOX, DriftProcess, EnvironmentFamily, LifelongLoop, LoopSettings, RingBuffer,
                                 execution_from_json, execution_to_json, finetune, lifelong_program, pretrain,
                                 run_loop, sample_box, shadow_of, task_success)
from nrp.shadow.program import PROGRAM, ShadowProgram
from nrp.shadow.train import TrainConfig, evaluate_adapter
from nrp.sim.cells.peg import PegCell

SMALL = TrainConfig(hidden=16, layers=1, stride=5, epochs=4, lr=2e-3)
QUICK = LoopSettings(buffer=6, min_buffer=4, refit_every=3, epochs=3, iterations=8, starts=2)


@pytest.fixture(scope="module")
def cell():
    return PegCell()


@pytest.fixture(scope="module")
def source(cell):
    """16 executions in 2 environments of the family, parameters over the box."""
    rng = np.random.default_rng(3)
    family, program = EnvironmentFamily(), lifelong_program()
    return [run for e in range(2) for run in collect(program, 8, values=sample_box(BOX, rng, 8),
                                                      holes=family.sample(rng), seed=e, cell=cell)]


@pytest.fixture(scope="module")
def pretrained(source, tmp_path_factory):
    folder = tmp_path_factory.mktemp("pretrained")
    info = pretrain(source, lifelong_program(), folder, SMALL, held_out=0.0)
    assert info["executions"] == len(source)
    return folder


def drifting(cell, n, seed=0):
    _, holes = DriftProcess().sample(n, seed)

    def run(program, k):
        results = execute(cell, program, holes[k])
        return Execution({}, holes[k], results, complete=len(results) == 2)
    return run


def test_the_drift_process_drifts_jumps_and_stays_within_its_limit():
    steady = DriftProcess(jump_prob=0.0, sigma=0.0, limit=1.0)
    means, holes = steady.sample(20, seed=1)
    assert np.allclose(np.diff(means, axis=0), steady.drift) and np.allclose(means, holes)
    jumpy = DriftProcess(jump_prob=0.3, limit=0.004)
    means, holes = jumpy.sample(400, seed=2)
    steps = np.linalg.norm(np.diff(means, axis=0), axis=1)
    assert (steps > 10 * np.linalg.norm(jumpy.drift)).sum() > 50             # jumps happen
    assert np.abs(means).max() <= jumpy.limit + 1e-12                          # reflected at the border
    assert np.allclose(jumpy.sample(400, seed=2)[1], holes) and not np.allclose(jumpy.sample(400, seed=3)[1], holes)


def test_the_ring_buffer_keeps_the_latest_executions_on_disk(source, tmp_path):
    buffer = RingBuffer(tmp_path / "buffer", 5, lifelong_program())
    for i, run in enumerate(source[:8]):
        buffer.add(i, run)
    assert buffer.indices() == [3, 4, 5, 6, 7] and len(buffer) == 5
    again = RingBuffer(tmp_path / "buffer", 5, lifelong_program()).executions()
    assert [r.success for r in again] == [r.success for r in source[3:8]]
    assert np.allclose(again[-1].results[-1].trajectory, source[7].results[-1].trajectory)


def test_finetuning_starts_from_the_pretrained_model_and_leaves_it_unchanged(pretrained, cell):
    program = lifelong_program()
    model = ShadowProgram.build(program, pretrained)
    before = {k: v.clone() for k, v in model.adapters[PROGRAM].state_dict().items()}
    # target data: a new environment, all at one parameter set (as the seed's target datasets)
    target = collect(program, 10, vary=[], holes=EnvironmentFamily().sample(np.random.default_rng(11)), seed=5,
                     cell=cell)
    tuned, losses = finetune(model, target, TrainConfig(lr=1e-3, epochs=15))
    after = model.adapters[PROGRAM].state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)              # the pretrained model as it was
    tuned_state = tuned.adapters[PROGRAM].state_dict()
    assert any(not torch.equal(before[k], tuned_state[k]) for k in before if "adapter" in k)
    assert torch.equal(tuned.adapters[PROGRAM].x_norm.lo, model.adapters[PROGRAM].x_norm.lo)   # its domain kept
    from nrp.shadow.lifelong import _dataset
    data = _dataset(target, model)
    assert evaluate_adapter(tuned, data)["loss"] < evaluate_adapter(model, data)["loss"]
    assert losses[-1] < losses[0]


def test_the_loop_refits_on_its_buffer_and_continues_after_a_restart(pretrained, cell, tmp_path):
    program = lifelong_program()
    loop = LifelongLoop.create(tmp_path / "loop", program, pretrained, QUICK)
    with pytest.raises(InputError, match="holds a lifelong loop already"):
        LifelongLoop.create(tmp_path / "loop", program, pretrained, QUICK)
    run = drifting(cell, 12)
    records = run_loop(loop, run, 5)
    assert [bool(r.refit) for r in records] == [False, False, False, True, False]    # min_buffer 4
    assert records[3].refit["buffer"] == 4 and loop.state["last_refit"] == 4
    lo, hi = loop.pretrained().bounds()
    x = loop.layout.values(loop.program_now())
    tol = 1e-6 * np.maximum(np.abs(lo), np.abs(hi))                            # float32 model bounds
    assert np.all((x >= lo - tol) & (x <= hi + tol))                          # SPI stays in the pretraining's box
    assert (tmp_path / "loop" / "current" / f"{program.name}._program.adapter.pt").is_file()

    reopened = LifelongLoop.open(tmp_path / "loop")                           # "a restart"
    assert reopened.executions == 5 and reopened.values == loop.values
    assert reopened.next_values() == loop.next_values()                       # the scatter is seeded
    more = run_loop(reopened, run, 3)
    assert [r.index for r in more] == [5, 6, 7] and [bool(r.refit) for r in more] == [False, True, False]
    assert reopened.buffer.indices() == [2, 3, 4, 5, 6, 7]                   # the ring buffer's 6
    once = LifelongLoop.create(tmp_path / "once", program, pretrained, LoopSettings(**{**QUICK.__dict__, "refits": 1}))
    assert sum(bool(r.refit) for r in run_loop(once, run, 8)) == 1          # "SPI optimised once"


def test_a_failed_execution_is_refitted_on_at_once(pretrained, cell, tmp_path):
    """With ``refit_on_failure`` a failure is learned from before the next execution,
    not ``refit_every`` executions later; successes keep the schedule."""
    program = lifelong_program()
    near, far = np.array([0.001, 0.0]), np.array([0.009, 0.0])       # inside / outside the 5 mm spiral

    def run(p, k):
        hole = far if k in (5, 7) else near
        results = execute(cell, p, hole)
        return Execution({}, hole, results, complete=len(results) == 2)

    settings = LoopSettings(**{**QUICK.__dict__, "refit_every": 10, "refit_on_failure": True, "scatter": 0.0})
    loop = LifelongLoop.create(tmp_path / "loop", program, pretrained, settings)
    records = run_loop(loop, run, 9)
    assert [r.success for r in records][4:8] == [True, False, True, False]
    assert [bool(r.refit) for r in records] == [False, False, False, True, False, True, False, True, False]
    assert loop.state["last_refit"] == 8
    schedule = LifelongLoop.create(tmp_path / "schedule", program, pretrained,
                                   LoopSettings(**{**settings.__dict__, "refit_on_failure": False}))
    assert [i for i, r in enumerate(run_loop(schedule, run, 9)) if r.refit] == [3]
    with pytest.raises(InputError, match="settings.refit_on_failure"):
        LoopSettings.from_json({"refit_on_failure": "yes"})


def test_posted_executions_are_read_back_and_bad_ones_name_the_place(source):
    program = lifelong_program()
    data = execution_to_json(source[0])
    back = execution_from_json(json.loads(json.dumps(data)), program)
    assert back.success == source[0].success and np.allclose(back.results[0].trajectory, source[0].results[0].trajectory)
    bad = json.loads(json.dumps(data))
    bad["skills"][0]["trajectory"][2] = [0.0] * 21
    with pytest.raises(InputError) as err:
        execution_from_json(bad, program, "body")
    assert err.value.place == "body.skills[0].trajectory"
    bad = json.loads(json.dumps(data))
    bad["skills"][-1]["name"] = "spiral"
    with pytest.raises(InputError, match="expected skill spiral_search_relative 'search'"):
        execution_from_json(bad, program)
    with pytest.raises(InputError) as err:
        LoopSettings.from_json({"buffer": 8, "min_buffer": 16})
    assert err.value.place == "settings.min_buffer"


def test_the_command_line_starts_a_loop_and_records_an_execution(pretrained, source, tmp_path, capsys):
    folder = tmp_path / "loop"
    assert main(["lifelong", "start", str(folder), "--models", str(pretrained),
                 "--settings", json.dumps({"buffer": 4, "min_buffer": 1, "refit_every": 1, "epochs": 2,
                                           "iterations": 4, "starts": 2})]) == 0
    capsys.readouterr()
    (tmp_path / "run.json").write_text(json.dumps(execution_to_json(source[1])))
    assert main(["lifelong", "record", str(folder), str(tmp_path / "run.json")]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["index"] == 0 and answer["refit"]["buffer"] == 1
    (tmp_path / "bad.json").write_text(json.dumps({"skills": []}))
    assert main(["lifelong", "record", str(folder), str(tmp_path / "bad.json")]) == 2
    assert "skills" in capsys.readouterr().err
    assert main(["lifelong", "status", str(folder)]) == 0
    assert json.loads(capsys.readouterr().out)["executions"] == 1


def test_the_service_takes_executions_one_by_one_and_keeps_its_loops_across_a_restart(pretrained, source, tmp_path):
    shutil.copytree(pretrained, tmp_path / "data" / "models" / "peg")
    with ServerProcess(tmp_path / "data", workers=1) as server, httpx.Client(base_url=server.url, timeout=120) as api:
        missing = api.post("/v1/lifelong", json={"models": "../etc"})
        assert missing.status_code == 422 and missing.json()["error"]["place"] == "body.models"
        created = api.post("/v1/lifelong", json={"models": "peg", "settings": {
            "buffer": 4, "min_buffer": 2, "refit_every": 2, "epochs": 2, "iterations": 4, "starts": 2}})
        assert created.status_code == 201, created.text
        loop = created.json()["id"]
        answers = [api.post(f"/v1/lifelong/{loop}/executions", json=execution_to_json(run)).json() for run in source[:3]]
        assert [a["index"] for a in answers] == [0, 1, 2] and [bool(a["refit"]) for a in answers] == [False, True, False]
        bad = api.post(f"/v1/lifelong/{loop}/executions", json={"skills": [{"success": True}]})
        assert bad.status_code == 422 and bad.json()["error"]["place"] == "body.skills[0].trajectory"
        assert api.get("/v1/lifelong/l-" + "0" * 32).status_code == 404
        server.kill()
        server.start()
        status = api.get(f"/v1/lifelong/{loop}").json()
        assert status["executions"] == 3 and status["values"] == answers[-1]["values"]
        assert status["next_values"] == answers[-1]["next_values"]
        assert status["buffer"]["held"] == 3 and status["refits"] == 1


def test_the_task_succeeds_when_the_peg_ends_in_the_hole_however_it_got_there(cell):
    program = lifelong_program()
    dropped_in = drifting(cell, 1)(program, 0)                # the hole 1.5, 1 mm off: the touch goes straight in
    assert not dropped_in.success and task_success(dropped_in)      # the spiral after it finds no drop
    far = Execution({}, np.zeros(2), execute(cell, program, (0.005, 0.004)), complete=True)
    assert not far.success and not task_success(far)          # the 5 mm spiral misses a hole 6.4 mm away
    shifted = program.with_values({"peg/touch.direction": (1.0, -0.8, 1.0), "peg/search.extents_x": 0.004,
                                   "peg/search.extents_y": 0.004})
    found = Execution({}, np.zeros(2), execute(cell, shifted, (0.005, 0.004)), complete=True)
    assert task_success(found)                                # a diagonal touch 5, 4 mm over lands on it
