"""Program-level adapters (seed 2.4.4.4): whole executions in the MuJoCo peg cell as a
ProgramDataset, training, checkpoints loaded by ShadowProgram.build, and the CLI (small sizes)."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from nrp.api.cli import main
from nrp.formats.program import Program, Subprogram
from nrp.formats.trajectories import load_trajectories
from nrp.shadow.collect import SEARCH_PARAMS, collect, peg_search_program, sample_values, save_executions
from nrp.shadow.datasets import ProgramDataset
from nrp.shadow.program import ShadowProgram
from nrp.shadow.tensors import EOS, SUCCESS
from nrp.shadow.train import TrainConfig, evaluate_adapter, train_adapter
from nrp.sim.cells.peg import PegCell

BOX = {"peg/search.extents_x": (0.002, 0.014), "peg/search.extents_y": (0.002, 0.014),
       "peg/search.path_increment": (0.001, 0.003), "peg/search.vel": (0.01, 0.03), "peg/search.acc": (0.1, 0.3)}
N, TOO_SHORT = 10, (0, 3)       # executions; those whose touch stops 2 mm short of the plate (it fails)
STEPS = 50                      # steps of every (prior-only) shadow skill: L = 100
SMALL = TrainConfig(hidden=16, layers=1, stride=5, epochs=12, batch_size=4, lr=3e-3)


def small_shadow(program: Program | None = None, models=None, steps: int = STEPS, **kw) -> ShadowProgram:
    return ShadowProgram.build(program or peg_search_program(), models, steps=steps, dt=0.1, **kw)


def two_parts() -> Program:
    """The peg program as two subprograms (touch, then search): the same skills, so the same data."""
    (sub,) = peg_search_program().subprograms
    return Program("peg_search", subprograms=[Subprogram("approach", sub.task_type, skills=sub.skills[:1]),
                                              Subprogram("peg", sub.task_type, skills=sub.skills[1:])])


@pytest.fixture(scope="module")
def runs():
    program = peg_search_program()
    rng = np.random.default_rng(5)
    values = [sample_values(program, SEARCH_PARAMS, rng, BOX) for _ in range(N)]
    for i in TOO_SHORT:
        values[i]["peg/touch.max_distance"] = 0.002
    return collect(program, N, values=values, seed=5, cell=PegCell())


@pytest.fixture(scope="module")
def path(runs, tmp_path_factory):
    return save_executions(tmp_path_factory.mktemp("runs") / "runs.npz", runs,
                           program=peg_search_program().to_json())


@pytest.fixture(scope="module")
def data(path) -> ProgramDataset:
    return ProgramDataset.load(path, small_shadow())


def test_a_program_dataset_holds_whole_executions_and_fills_in_skills_that_never_ran(runs, data):
    assert len(data) == N and data.x.shape == (N, small_shadow().layout.size)
    assert data.start.shape == (N, 22) and data.trajectories.shape == (N, 2 * STEPS, 22)
    assert data.step_dt.shape == (2 * STEPS,)
    assert list(data.success) == [r.success for r in runs] and 0 < data.success.sum() < N - len(TOO_SHORT)
    assert [tuple(r) for r in data.ran] == [(True, len(r.results) == 2) for r in runs]
    layout = small_shadow().layout
    for i, run in enumerate(runs):
        theta = data.trajectories[i]
        assert torch.all(theta[:, SUCCESS] == float(run.success))         # program-level success on every step
        assert torch.allclose(data.start[i], torch.as_tensor(run.results[0].trajectory[0], dtype=torch.float32))
        for path, value in run.values.items():                          # varied values, also of skills not run
            assert float(data.x[i, layout.slices[path]][0]) == pytest.approx(value)
        assert theta[0, EOS] == 0 and theta[-1, EOS] == 1
    for i in TOO_SHORT:
        touch, search = data.trajectories[i, :STEPS], data.trajectories[i, STEPS:]
        assert not runs[i].results[0].success and len(runs[i].results) == 1
        assert float(data.x[i, layout.slices["peg/touch.max_distance"]][0]) == pytest.approx(0.002)
        assert torch.all(search[:, EOS] == 1) and torch.all(search[:, SUCCESS] == 0)
        assert torch.allclose(search, touch[-1:].expand(STEPS, 22))     # the last state, repeated
    train, test = data.split(0.2)
    assert len(train) == 8 and len(test) == 2
    assert sorted(train.meta["executions"] + test.meta["executions"]) == list(range(N))


def test_data_that_does_not_fit_the_program_is_refused(path, tmp_path):
    (sub,) = peg_search_program().subprograms
    other = Program("other", subprograms=[Subprogram("peg", sub.task_type, skills=[
        sub.skills[0], dataclasses.replace(sub.skills[1], name="spiral")])])
    with pytest.raises(ValueError, match=r"execution 1, skill 2: the data has spiral_search_relative 'search', "
                                         r"program 'other' spiral_search_relative 'peg/spiral'"):
        ProgramDataset.load(path, small_shadow(other))
    with pytest.raises(ValueError, match=r"peg/touch: its shadow skill's dt 0.13 s is not a whole number"):
        ProgramDataset.load(path, ShadowProgram.build(peg_search_program(), steps=10, dt=0.13))
    from nrp.formats.trajectories import save_trajectories
    bare = save_trajectories(tmp_path / "bare.npz", [])
    with pytest.raises(ValueError, match="no execution index per row"):
        ProgramDataset.load(bare, small_shadow())
    with pytest.raises(ValueError, match="was not made for this shadow"):
        train_adapter(small_shadow(steps=20), ProgramDataset.load(path, small_shadow()), config=SMALL)


def test_training_lowers_the_loss_of_the_program_and_of_a_subprogram_adapter(path, data):
    shadow = small_shadow()
    adaptation, losses = train_adapter(shadow, data, "_program", SMALL)
    assert len(losses) == SMALL.epochs and losses[-1] < 0.8 * losses[0]
    assert adaptation.adapter.params == shadow.layout.size and not adaptation.training
    assert "_program" not in shadow.adapters                             # not set until asked
    shadow.set_adapter("_program", adaptation)
    report = evaluate_adapter(shadow, data)
    assert report["executions"] == N and report["success_rate"] == pytest.approx(data.success.mean())
    assert 0 <= report["success_accuracy"] <= 1
    assert report["prior_success_accuracy"] == pytest.approx(data.success.mean())     # the prior: always success
    assert report["loss"] < losses[0]

    parts = small_shadow(two_parts())                                   # the search's subprogram alone
    sub_data = ProgramDataset.load(path, parts)
    assert parts.span("peg") == slice(STEPS, 2 * STEPS) and parts.columns("peg") == list(range(7, 16))
    sub, sub_losses = train_adapter(parts, sub_data, "peg", SMALL)
    assert sub.adapter.params == 9 and sub_losses[-1] < sub_losses[0]
    with pytest.raises(ValueError, match=r"no adapter scope 'peg/search'.*scopes: _program, approach, peg"):
        train_adapter(parts, sub_data, "peg/search", SMALL)


def test_a_saved_adapter_is_loaded_by_build_and_changes_the_output(data, tmp_path):
    shadow = small_shadow()
    adaptation, _ = train_adapter(shadow, data, config=SMALL)
    shadow.set_adapter("_program", adaptation)
    path = shadow.save_adapter(tmp_path, "_program", data_hash=data.source, executions=len(data))
    assert path == tmp_path / "peg_search._program.adapter.pt"
    ck = torch.load(path, weights_only=True)
    assert (ck["scope"], ck["program"], ck["steps"], ck["inputs"]) == ("_program", "peg_search", 2 * STEPS, 16)
    assert ck["meta"]["data_hash"] == data.source and ck["skills"][0] == ["peg/touch", "move_linear_relative_contact",
                                                                         STEPS, 0.1]
    loaded, plain = small_shadow(models=tmp_path), small_shadow(models=tmp_path, skip_adapters=["_program"])
    assert list(loaded.adapters) == ["_program"] and not plain.adapters
    with torch.no_grad():
        adapted, bare = loaded(data.x, data.start), plain(data.x, data.start)
        assert torch.allclose(adapted, shadow(data.x, data.start), atol=1e-6)    # the very adapter trained
        assert not torch.allclose(adapted, bare, atol=1e-3)
        assert torch.allclose(loaded.adapter_input(data.x, data.start), bare)    # its prior: the plain posterior


def test_a_mismatched_adapter_checkpoint_is_refused(data, tmp_path):
    shadow = small_shadow()
    shadow.set_adapter("_program", train_adapter(shadow, data, config=TrainConfig(hidden=8, layers=1, epochs=1))[0])
    shadow.save_adapter(tmp_path)
    fitted = small_shadow(models=tmp_path, steps=20)     # skills without a checkpoint take the adapter's steps
    assert "_program" in fitted.adapters and fitted.step_dt.shape == shadow.step_dt.shape
    renamed = Program("peg_other", subprograms=peg_search_program().subprograms)
    assert not small_shadow(renamed, models=tmp_path).adapters          # one folder, the adapters of many programs
    with pytest.raises(ValueError, match="an adapter of program 'peg_search', not of 'peg_other'"):
        small_shadow(renamed).load_adapter(tmp_path / "peg_search._program.adapter.pt")
    (tmp_path / "peg_search._program.adapter.pt").replace(tmp_path / "peg_search.peg.adapter.pt")   # as a subprogram's
    with pytest.raises(ValueError, match="peg.adapter.pt: holds the adapter of '_program', not of 'peg'"):
        small_shadow(two_parts(), models=tmp_path)
    with pytest.raises(ValueError, match=r"adapter 'peg': it takes 16 inputs, peg of 'peg_search' has 9"):
        small_shadow(two_parts()).set_adapter("peg", shadow.adapters["_program"])
    (tmp_path / "peg_search._program.adapter.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable shadow-adapter checkpoint"):
        small_shadow(models=tmp_path)


def test_the_adapter_command_end_to_end(tmp_path, capsys):
    runs = tmp_path / "runs.npz"
    assert main(["shadow", "collect", "-n", "6", "--seed", "2", "--box", "peg/search.extents_x=0.006:0.016",
                 "peg/search.extents_y=0.006:0.016", "-o", str(runs)]) == 0
    models = tmp_path / "models"
    tiny = ["--hidden", "8", "--layers", "1", "--adapter-stride", "5", "--epochs", "2", "--held-out", "0.34"]
    assert main(["shadow", "train", str(runs), "-o", str(models), "--skill", "search", *tiny]) == 0
    capsys.readouterr()
    assert main(["shadow", "train", str(runs), "-o", str(models), "--adapter", "_program", *tiny]) == 0
    out = capsys.readouterr().out
    assert "peg_search._program.adapter.pt: 4 executions" in out and "(1 trained); held out 2: " in out
    assert "success_accuracy" in out and "prior_success_accuracy" in out
    program = tmp_path / "program.json"
    peg_search_program().save(program)
    assert main(["shadow", "train", str(runs), "-o", str(models), "--adapter", "_program", "--program", str(program),
                 *tiny]) == 0                                            # again, over the old one
    capsys.readouterr()
    shadow = ShadowProgram.build(peg_search_program(), models)
    assert list(shadow.adapters) == ["_program"] and shadow.skill("peg/search").adaptation is not None
    meta = torch.load(models / "peg_search._program.adapter.pt", weights_only=True)["meta"]
    assert meta["executions"] == 4 and meta["train"]["epochs"] == 2 and "success_accuracy" in meta["evaluation"]
    assert main(["shadow", "eval", str(models), str(runs), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"spiral_search_relative.pt", "peg_search._program.adapter.pt"}
    adapter = report["peg_search._program.adapter.pt"]
    assert adapter["executions"] == 6 and "prior_success_accuracy" in adapter
    optimised = tmp_path / "optimized.json"                               # SPI through the adapter
    assert main(["optimize", str(program), "-o", str(optimised), "--models", str(models), "--iterations", "2",
                 "--starts", "2"]) == 0
    assert "objective fail+cycle:" in capsys.readouterr().out and optimised.is_file()
    assert main(["shadow", "train", str(runs), "-o", str(models), "--adapter", "search"]) == 2
    assert "--adapter search: not a scope of 'peg_search' (scopes: _program, peg)" in capsys.readouterr().err
    assert main(["shadow", "train", str(runs), "-o", str(models), "--adapter", "peg", "--steps", "40"]) == 2
    assert "--steps only apply to training skills" in capsys.readouterr().err
    bare = tmp_path / "bare.npz"
    save_executions(bare, collect(peg_search_program(), 1, seed=0, vary=["peg/search.vel"]))
    assert main(["shadow", "train", str(bare), "-o", str(models), "--adapter", "_program"]) == 2
    assert "does not record its program: give it with --program" in capsys.readouterr().err
    assert load_trajectories(bare).meta["values"][0].keys() == {"peg/search.vel"}


def test_spi_keeps_the_inputs_inside_the_data_an_adapter_was_trained_on(data):
    shadow = small_shadow()
    lo0, hi0 = shadow.bounds()
    shadow.set_adapter("_program", train_adapter(shadow, data, config=dataclasses.replace(SMALL, epochs=1))[0])
    lo, hi = shadow.bounds()
    col = shadow.layout.slices["peg/search.extents_x"].start
    seen = data.x[:, col].numpy()
    assert (lo0[col], hi0[col]) == (0.001, 0.05)                    # the declared domain, no trained skill
    assert lo[col] == pytest.approx(seen.min()) and hi[col] == pytest.approx(seen.max())
    assert BOX["peg/search.extents_x"][0] <= lo[col] < hi[col] <= BOX["peg/search.extents_x"][1]
