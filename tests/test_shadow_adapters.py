"""The neural adapter's temporal stride: GRUs on window means, interpolated back to every step."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from nrp.shadow.adapters import Adaptation, MinMax, NeuralAdapter, interpolate_windows, window_means
from nrp.shadow.datasets import SkillDataset
from nrp.shadow.gru import gru_sequence
from nrp.shadow.skills import ShadowSkill
from nrp.shadow.tensors import POS, QUAT, SUCCESS
from nrp.shadow.train import TrainConfig, evaluate, train_skill

STEPS, DT = 40, 0.25


def randomised(adapter: NeuralAdapter, seed: int = 0) -> NeuralAdapter:
    """``adapter`` with a random (non-zero) output layer, so the GRUs' part shows in the output."""
    torch.manual_seed(seed)
    torch.nn.init.normal_(adapter.out.weight, std=0.2)
    torch.nn.init.normal_(adapter.out.bias, std=0.1)
    return adapter.eval()


def native_gru(gru: torch.nn.GRU, h: torch.Tensor) -> torch.Tensor:
    """``torch.nn.GRU``'s own forward over a batch-first (B, L, H) sequence (the adapters step
    their GRUs with nrp.shadow.gru, time-major)."""
    return gru(h.transpose(0, 1))[0].transpose(0, 1)


def every_step_reference(adapter: NeuralAdapter, prior: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The adapter before strides existed: the GRU stack on every step (seed 2.4.1.4)."""
    B, L, _ = prior.shape
    h = F.selu(adapter.inp(torch.cat([prior, x[:, None, :].expand(B, L, x.shape[-1])], dim=-1)))
    for gru in adapter.grus:
        h = h + adapter.drop(F.selu(native_gru(gru, h)))
    delta = adapter.out(h)
    return torch.cat([delta[..., :2] + 3.0 * prior[..., :2], prior[..., 2:] + delta[..., 2:]], dim=-1)


def strided_reference(adapter: NeuralAdapter, prior: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The strided adapter by its definition: GRUs on window means of the input projection, their
    hidden sequence interpolated back to every step, then the output layer."""
    B, L, _ = prior.shape
    projected = adapter.inp(torch.cat([prior, x[:, None, :].expand(B, L, x.shape[-1])], dim=-1))    # (B, L, H)
    h = F.selu(window_means(projected, adapter.stride))
    for gru in adapter.grus:
        h = h + F.selu(native_gru(gru, h))
    delta = adapter.out(interpolate_windows(h, L, adapter.stride))
    return torch.cat([delta[..., :2] + 3.0 * prior[..., :2], prior[..., 2:] + delta[..., 2:]], dim=-1)


def start_state() -> torch.Tensor:
    s = torch.zeros(22)
    s[POS] = torch.tensor([0.45, -0.2, 0.12])
    s[QUAT] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    s[18] = 5.0
    return s


def spiral_x(n: int, rng: np.random.Generator) -> torch.Tensor:
    x = np.tile([3.0, 25.0, 0.002, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0], (n, 1))
    x[:, 4:6] = rng.uniform(0.002, 0.018, (n, 2))     # extents
    x[:, 6] = rng.uniform(0.001, 0.004, n)            # path_increment
    x[:, 7] = rng.uniform(0.01, 0.05, n)              # vel
    x[:, 8] = rng.uniform(0.1, 0.5, n)                # acc
    return torch.tensor(x, dtype=torch.float32)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("steps,batch,size,hidden", [(1, 2, 4, 5), (9, 3, 7, 12), (50, 16, 64, 64)])
def test_gru_sequence_is_torch_gru_forward_and_backward(dtype, steps, batch, size, hidden):
    """nrp.shadow.gru computes nn.GRU's output, and its written-out backward pass nn.GRU's
    gradients of the input and of every weight (to rounding: 1e-6 of the largest in float32)."""
    torch.manual_seed(steps)
    gru = torch.nn.GRU(size, hidden).to(dtype)
    x = torch.randn(steps, batch, size, dtype=dtype, requires_grad=True)
    reference = gru(x)[0]
    weight = torch.randn_like(reference)                         # a random linear loss of every output
    expected = torch.autograd.grad((reference * weight).sum(), [x, *gru.parameters()])
    out = gru_sequence(x, gru)
    got = torch.autograd.grad((out * weight).sum(), [x, *gru.parameters()])
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    assert torch.allclose(out, reference, rtol=tol, atol=tol)
    for name, a, b in zip(["x", "weight_ih", "weight_hh", "bias_ih", "bias_hh"], got, expected):
        assert torch.allclose(a, b, rtol=tol, atol=tol * float(b.abs().max().clamp(min=1))), name
    with torch.no_grad():                                       # the forward-only path, without saved gates
        assert torch.allclose(gru_sequence(x, gru), reference, rtol=tol, atol=tol)
    gru.requires_grad_(False)                                   # SPI: frozen weights, the input's gradient only
    assert torch.allclose(torch.autograd.grad((gru_sequence(x, gru) * weight).sum(), x)[0], expected[0],
                          rtol=tol, atol=tol * float(expected[0].abs().max().clamp(min=1)))
    with pytest.raises(ValueError, match="one-layer, unidirectional, time-major"):
        gru_sequence(x, torch.nn.GRU(size, hidden, batch_first=True))


def test_window_means_and_interpolation_cover_every_step():
    h = torch.arange(7.0).view(1, 7, 1).expand(2, 7, 3)
    means = window_means(h, 3)                                  # windows 0-2, 3-5, 6
    assert means.shape == (2, 3, 3) and means[0, :, 0].tolist() == [1.0, 4.0, 6.0]
    back = interpolate_windows(means, 7, 3)                     # centres 1, 4, 6: a line is reproduced there
    assert back.shape == (2, 7, 3)
    assert back[0, :, 0].tolist() == [1.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    one = interpolate_windows(window_means(h, 10), 7, 10)       # L < stride: one window, constant
    assert torch.allclose(one, torch.full((2, 7, 3), 3.0))


@pytest.mark.parametrize("steps", [1, 9, 40, 41])
def test_strided_adapter_shapes(steps):
    adapter = randomised(NeuralAdapter(params=9, hidden=16, layers=2, stride=10))
    prior = torch.randn(3, steps, 22)
    x = torch.randn(3, 9)
    with torch.no_grad():
        out = adapter(prior, x)
        assert torch.allclose(out, strided_reference(adapter, prior, x), atol=1e-5)
    assert out.shape == (3, steps, 22) and torch.isfinite(out).all()
    assert adapter.config()["stride"] == 10
    with pytest.raises(ValueError, match="stride must be an integer >= 1, got 0"):
        NeuralAdapter(params=9, stride=0)


def test_stride_1_is_the_every_step_adapter():
    torch.manual_seed(1)
    adapter = randomised(NeuralAdapter(params=9, hidden=16, layers=3, dropout=0.0))
    assert adapter.stride == 1
    prior, x = torch.randn(4, 23, 22), torch.randn(4, 9)
    with torch.no_grad():
        assert torch.allclose(adapter(prior, x), every_step_reference(adapter, prior, x), rtol=1e-6, atol=1e-6)
        strided = NeuralAdapter(params=9, hidden=16, layers=3, dropout=0.0, stride=5)
        strided.load_state_dict(adapter.state_dict())          # same weights, the stride changes the output
        assert not torch.allclose(strided.eval()(prior, x), adapter(prior, x), atol=1e-4)


def test_gradients_reach_every_step_and_the_inputs():
    adapter = randomised(NeuralAdapter(params=9, hidden=16, layers=2, stride=7))
    prior = torch.randn(2, 30, 22, requires_grad=True)
    x = torch.randn(2, 9, requires_grad=True)
    out = adapter(prior, x)
    out[:, -1, SUCCESS].sum().backward()                        # the last step's success logit
    assert torch.isfinite(prior.grad).all() and torch.isfinite(x.grad).all()
    assert x.grad.abs().sum() > 0
    assert (prior.grad[:, :-1].abs().sum(dim=(0, 2)) > 0).all()  # earlier steps through the GRUs, every one


def test_checkpoints_keep_the_stride_and_old_ones_load_as_stride_1(tmp_path):
    x = spiral_x(8, np.random.default_rng(0))
    start = start_state().expand(8, -1)
    bare = ShadowSkill("spiral_search_relative", STEPS, DT)
    with torch.no_grad():
        prior = bare.prior(x, start)
    adapter = randomised(NeuralAdapter(params=9, hidden=12, layers=2, stride=6))
    skill = ShadowSkill("spiral_search_relative", STEPS, DT,
                        Adaptation(adapter, MinMax.fit(x), MinMax.for_trajectories(prior))).eval()
    back = ShadowSkill.load(skill.save(tmp_path / "spiral_search_relative.pt"))
    assert back.adaptation.adapter.stride == 6
    with torch.no_grad():
        assert torch.allclose(back(x, start), skill(x, start))
    old = torch.load(tmp_path / "spiral_search_relative.pt", weights_only=True)
    del old["adaptation"]["config"]["stride"]                  # a checkpoint written before strides
    torch.save(old, tmp_path / "old.pt")
    before = ShadowSkill.load(tmp_path / "old.pt")
    assert before.adaptation.adapter.stride == 1
    with torch.no_grad():
        assert torch.allclose(before.adaptation.raw(x, prior),
                              every_step_reference(before.adaptation.adapter, before.adaptation.state_norm(prior),
                                                   before.adaptation.x_norm(x)), rtol=1e-6, atol=1e-6)


def test_training_with_a_stride_lowers_the_loss():
    """Priors of random spirals with a success token of 1 iff extents_x > 10 mm and TCP heights
    shifted by a ramp that grows over time: the strided adapter must learn both."""
    rng = np.random.default_rng(0)
    x = spiral_x(160, rng)
    start = start_state().expand(len(x), -1).clone()
    with torch.no_grad():
        theta = ShadowSkill("spiral_search_relative", STEPS, DT).prior(x, start)
    label = (x[:, 4] > 0.010).float()
    theta[..., SUCCESS] = label[:, None]
    theta[..., 4] += torch.linspace(0, 0.004, STEPS) * (1 + 20 * x[:, 7:8])      # z offset, faster spirals sink more
    data = SkillDataset("spiral_search_relative", x, start, theta, label.numpy() > 0.5, np.zeros(len(x)), DT, 1,
                        "stride-test")
    train, test = data.split(0.25)
    skill, losses = train_skill(train, TrainConfig(hidden=16, layers=2, dropout=0.0, stride=5, epochs=40,
                                                   batch_size=32, lr=3e-3))
    assert skill.adaptation.adapter.stride == 5 and skill.meta["train"]["stride"] == 5
    assert losses[-1] < 0.5 * losses[0], losses
    report = evaluate(skill, test)
    assert report["success_accuracy"] >= 0.9, report


@pytest.mark.parametrize("stride", [1, 4, 10])
def test_the_fast_posterior_is_the_posterior_of_the_raw_output(stride):
    """Adaptation.forward works on the coarse sequence (module docs of shadow.adapters); it must
    equal denormalising the adapter's per-step output, constant columns and tokens included."""
    adapter = randomised(NeuralAdapter(params=9, hidden=16, layers=2, stride=stride, dropout=0.0))
    prior = torch.rand(3, 47, 22)
    prior[..., :2] = (prior[..., :2] > 0.5).float()
    prior[..., 12] = 0.7                                          # a constant column
    x = torch.rand(3, 9)
    adaptation = Adaptation(adapter, MinMax.fit(x), MinMax.for_trajectories(prior)).eval()
    with torch.no_grad():
        fast, slow = adaptation(x, prior), adaptation.posterior(adaptation.raw(x, prior))
    assert torch.allclose(fast, slow, atol=1e-5)
    prior.requires_grad_(True)                                   # and so are the gradients SPI follows
    x.requires_grad_(True)
    weight = torch.randn(3, 47, 22)
    grads = [torch.autograd.grad((out * weight).sum(), [x, prior]) for out in
             (adaptation(x, prior), adaptation.posterior(adaptation.raw(x, prior)))]
    for a, b in zip(*grads):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5 * float(b.abs().max()))
    assert torch.allclose(fast[..., QUAT].norm(dim=-1), torch.ones(3, 47), atol=1e-6)
    assert not torch.allclose(fast[..., POS], prior[..., POS], atol=1e-4)      # the correction is there
