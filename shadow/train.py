"""Training and evaluation of shadow skills (seed 2.4.3).

:func:`train_skill` fits a :class:`shadow.adapters.NeuralAdapter` to a
:class:`shadow.data.SkillDataset` with the seed's loss (Eq. 2.1) and AdamW, on priors computed
once before training (the seed's "precomputed prior trajectories"), and returns the trained
:class:`shadow.skills.ShadowSkill` (data domain, normalisation and data hash in its metadata).
:func:`evaluate` measures it on held-out executions::

    from shadow.data import SkillDataset
    from shadow.train import TrainConfig, evaluate, train_skill
    data = SkillDataset.load("out/spiral.npz", "search", steps=300, stride=5)
    train, test = data.split(0.2)
    skill, losses = train_skill(train, TrainConfig(epochs=100))
    skill.save("out/models/spiral_search_relative.pt", evaluation=evaluate(skill, test))
    evaluate(skill, test)      # {'trajectory_mse': ..., 'success_accuracy': 0.93, ...}

The seed trains with ``lr=5e-5`` for up to 1000 epochs; on this CPU budget the default is a
larger rate (1e-3) with linear decay over fewer epochs.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch

from shadow.adapters import Adaptation, MinMax, NeuralAdapter, trajectory_loss
from shadow.data import SkillDataset
from shadow.skills import ShadowSkill
from shadow.tensors import EOS, POS, STATE, SUCCESS

__all__ = ["TrainConfig", "evaluate", "precompute_priors", "train_skill"]


@dataclass
class TrainConfig:
    """Adapter size and optimisation settings (the seed's defaults: 4 GRUs of 128, dropout 0.2, batches of 32).

    ``stride`` is the adapter's temporal stride (:class:`shadow.adapters.NeuralAdapter`): its GRUs
    run on means of ``stride`` steps, about ``stride`` times faster; 1 is the seed's every-step adapter.
    """

    hidden: int = 128
    layers: int = 4
    dropout: float = 0.2
    stride: int = 10
    epochs: int = 100
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-2
    seed: int = 0
    threads: int = 1          # torch threads while training (1 is fastest on a busy 2-core CPU)


def precompute_priors(skill: ShadowSkill, x: torch.Tensor, start: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """(N, L, 22) priors of inputs (N, P) from start states (N, 22), without gradients."""
    with torch.no_grad():
        return torch.cat([skill.prior(x[i:i + chunk], start[i:i + chunk]) for i in range(0, len(x), chunk)])


def train_skill(data: SkillDataset, config: TrainConfig = TrainConfig(),
                progress: Callable[[int, int, float], None] | None = None) -> tuple[ShadowSkill, list[float]]:
    """Train a shadow skill on ``data``; returns it (in eval mode) and the mean loss of each epoch.

    ``progress(epoch, epochs, loss)`` is called after every epoch.
    """
    if len(data) < 2:
        raise ValueError(f"training {data.skill_type}: need at least 2 executions, got {len(data)}")
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        return _train(data, config, progress)
    finally:
        torch.set_num_threads(threads)


def _train(data: SkillDataset, config: TrainConfig,
           progress: Callable[[int, int, float], None] | None) -> tuple[ShadowSkill, list[float]]:
    torch.manual_seed(config.seed)
    bare = ShadowSkill(data.skill_type, data.steps, data.dt)
    priors = precompute_priors(bare, data.x, data.start)
    adapter = NeuralAdapter(bare.size, config.hidden, config.layers, config.dropout, stride=config.stride)
    state_norm = MinMax.for_trajectories(torch.cat([priors, data.trajectories]))
    adaptation = Adaptation(adapter, MinMax.fit(data.x), state_norm)
    targets = adaptation.loss_target(data.trajectories)
    optim = torch.optim.AdamW(adaptation.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    batches = int(np.ceil(len(data) / config.batch_size))
    schedule = torch.optim.lr_scheduler.LinearLR(optim, 1.0, 0.05, total_iters=max(1, config.epochs * batches))
    gen = torch.Generator().manual_seed(config.seed)
    losses: list[float] = []
    adaptation.train()
    t0 = time.perf_counter()
    for epoch in range(config.epochs):
        order = torch.randperm(len(data), generator=gen)
        total = 0.0
        for b in range(batches):
            i = order[b * config.batch_size:(b + 1) * config.batch_size]
            optim.zero_grad()
            loss = trajectory_loss(adaptation.raw(data.x[i], priors[i]), targets[i])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(adaptation.parameters(), 1.0)
            optim.step()
            schedule.step()
            total += float(loss.detach()) * len(i)
        losses.append(total / len(data))
        if progress is not None:
            progress(epoch + 1, config.epochs, losses[-1])
    adaptation.eval()
    domain = (data.x.min(dim=0).values.numpy().astype(float), data.x.max(dim=0).values.numpy().astype(float))
    skill = ShadowSkill(data.skill_type, data.steps, data.dt, adaptation, domain,
                        data.start.mean(dim=0).numpy().astype(float),
                        {"data_hash": data.source, "executions": len(data), "stride": data.stride,
                         "train": asdict(config), "train_seconds": time.perf_counter() - t0,
                         "final_loss": losses[-1] if losses else None})
    return skill.eval(), losses


def evaluate(skill: ShadowSkill, data: SkillDataset) -> dict[str, float]:
    """Held-out accuracy of ``skill`` on ``data``.

    ``trajectory_mse`` is the MSE of the normalised states (the state term of Eq. 2.1);
    ``position_rmse_mm`` the RMS TCP position error; ``success_accuracy`` the share of
    executions whose predicted success (mean success token > 0.5) matches; ``eos_accuracy``
    the share of steps whose EOS token is right; ``duration_mae_s`` the mean error of the
    predicted duration (steps before EOS); ``loss`` Eq. 2.1.
    """
    if skill.adaptation is None:
        raise ValueError(f"{skill.skill_type}: a prior-only shadow skill has no learned part to evaluate")
    with torch.no_grad():
        prior = precompute_priors(skill, data.x, data.start)
        raw = skill.adaptation.raw(data.x, prior)
        target = skill.adaptation.loss_target(data.trajectories)
        theta = skill.adaptation.posterior(raw)
        mse = float(((raw[..., STATE] - target[..., STATE]) ** 2).mean())
        pos = float(((theta[..., POS] - data.trajectories[..., POS]) ** 2).sum(-1).mean().sqrt()) * 1000
        predicted = (theta[..., SUCCESS].mean(dim=-1) > 0.5).numpy()
        eos = float(((theta[..., EOS] > 0.5) == (data.trajectories[..., EOS] > 0.5)).float().mean())
        steps_pred = (1 - theta[..., EOS]).sum(-1).numpy()
        steps_true = (data.trajectories[..., EOS] <= 0.5).sum(-1).numpy()
        loss = float(trajectory_loss(raw, target))
    return {"executions": len(data), "trajectory_mse": mse, "position_rmse_mm": pos,
            "success_accuracy": float((predicted == data.success).mean()),
            "success_rate": float(data.success.mean()), "eos_accuracy": eos,
            "duration_mae_s": float(np.abs(steps_pred - steps_true).mean() * data.dt), "loss": loss}
