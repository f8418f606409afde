"""Training and evaluation of shadow skills (seed 2.4.3) and of program-level adapters (2.4.4.4).

:func:`train_skill` fits a :class:`nrp.shadow.adapters.NeuralAdapter` to a
:class:`nrp.shadow.datasets.SkillDataset` with the seed's loss (Eq. 2.1) and AdamW, on priors computed
once before training (the seed's "precomputed prior trajectories"), and returns the trained
:class:`nrp.shadow.skills.ShadowSkill` (data domain, normalisation and data hash in its metadata).
:func:`evaluate` measures it on held-out executions::

    from nrp.shadow.datasets import SkillDataset
    from nrp.shadow.train import TrainConfig, evaluate, train_skill
    data = SkillDataset.load("out/spiral.npz", "search", steps=300, stride=5)
    train, test = data.split(0.2)
    skill, losses = train_skill(train, TrainConfig(epochs=100))
    skill.save("out/models/spiral_search_relative.pt", evaluation=evaluate(skill, test))
    evaluate(skill, test)      # {'trajectory_mse': ..., 'success_accuracy': 0.93, ...}

The seed trains with ``lr=5e-5`` for up to 1000 epochs; on this CPU budget the default is a
larger rate (1e-3) with linear decay over fewer epochs.

:func:`train_adapter` fits the adapter of a scope of a :class:`nrp.shadow.program.ShadowProgram` --
``"_program"`` or a subprogram -- to a :class:`nrp.shadow.datasets.ProgramDataset` with the same loop,
the shadow skills frozen: its prior is the scope's concatenated posteriors
(:meth:`nrp.shadow.program.ShadowProgram.adapter_input`, computed once), its target the executions'
trajectories with the program-level EOS and success tokens. :func:`evaluate_adapter` measures it
as :func:`evaluate` does a skill, and how well its prior alone predicted success::

    from nrp.shadow.datasets import ProgramDataset
    from nrp.shadow.program import ShadowProgram
    from nrp.shadow.train import TrainConfig, evaluate_adapter, train_adapter
    shadow = ShadowProgram.build(program, "out/models")
    train, test = ProgramDataset.load("out/spiral.npz", shadow).split(0.2)
    adaptation, losses = train_adapter(shadow, train, "_program", TrainConfig(epochs=100))
    shadow.set_adapter("_program", adaptation)
    evaluate_adapter(shadow, test)     # {'success_accuracy': 0.9, 'prior_success_accuracy': 0.5, ...}
    shadow.save_adapter("out/models", "_program", data_hash=train.source)   # out/models/peg_search._program.adapter.pt
"""
from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch

from nrp.shadow.adapters import Adaptation, MinMax, NeuralAdapter, trajectory_loss
from nrp.shadow.datasets import ProgramDataset, SkillDataset
from nrp.shadow.kinematics import torch_threads
from nrp.shadow.program import PROGRAM, ShadowProgram
from nrp.shadow.skills import ShadowSkill
from nrp.shadow.tensors import EOS, POS, STATE, SUCCESS

__all__ = ["TrainConfig", "adapter_priors", "evaluate", "evaluate_adapter", "finetune_adapter", "precompute_priors",
           "train_adapter", "train_skill"]

Progress = Callable[[int, int, float], None]


@dataclass
class TrainConfig:
    """Adapter size and optimisation settings (the seed's defaults: 4 GRUs of 128, dropout 0.2, batches of 32).

    ``stride`` is the adapter's temporal stride (:class:`nrp.shadow.adapters.NeuralAdapter`): its GRUs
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
                progress: Progress | None = None) -> tuple[ShadowSkill, list[float]]:
    """Train a shadow skill on ``data``; returns it (in eval mode) and the mean loss of each epoch.

    ``progress(epoch, epochs, loss)`` is called after every epoch.
    """
    if len(data) < 2:
        raise ValueError(f"training {data.skill_type}: need at least 2 executions, got {len(data)}")
    with torch_threads(config.threads):
        return _train(data, config, progress)


def _adaptation(x: torch.Tensor, priors: torch.Tensor, trajectories: torch.Tensor, config: TrainConfig) -> Adaptation:
    """A new adaptation (seeded by ``config.seed``) for inputs (N, P), priors and targets (N, L, 22):
    its normalisations over this data."""
    torch.manual_seed(config.seed)
    adapter = NeuralAdapter(x.shape[1], config.hidden, config.layers, config.dropout, stride=config.stride)
    state_norm = MinMax.for_trajectories(torch.cat([priors, trajectories]))
    return Adaptation(adapter, MinMax.fit(x), state_norm)


def _fit(adaptation: Adaptation, x: torch.Tensor, priors: torch.Tensor, trajectories: torch.Tensor,
         config: TrainConfig, progress: Progress | None) -> list[float]:
    """Fit ``adaptation`` to map ``priors`` (N, L, 22) of inputs ``x`` (N, P) to ``trajectories``
    (N, L, 22): Eq. 2.1, AdamW, linear decay, gradients clipped to norm 1. Returns the mean
    loss of each epoch; leaves ``adaptation`` in eval mode."""
    targets = adaptation.loss_target(trajectories)
    optim = torch.optim.AdamW(adaptation.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    batches = int(np.ceil(len(x) / config.batch_size))
    schedule = torch.optim.lr_scheduler.LinearLR(optim, 1.0, 0.05, total_iters=max(1, config.epochs * batches))
    gen = torch.Generator().manual_seed(config.seed)
    losses: list[float] = []
    adaptation.train()
    for epoch in range(config.epochs):
        order = torch.randperm(len(x), generator=gen)
        total = 0.0
        for b in range(batches):
            i = order[b * config.batch_size:(b + 1) * config.batch_size]
            optim.zero_grad()
            loss = trajectory_loss(adaptation.raw(x[i], priors[i]), targets[i])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(adaptation.parameters(), 1.0)
            optim.step()
            schedule.step()
            total += float(loss.detach()) * len(i)
        losses.append(total / len(x))
        if progress is not None:
            progress(epoch + 1, config.epochs, losses[-1])
    adaptation.eval()
    return losses


def _train(data: SkillDataset, config: TrainConfig, progress: Progress | None) -> tuple[ShadowSkill, list[float]]:
    bare = ShadowSkill(data.skill_type, data.steps, data.dt)
    priors = precompute_priors(bare, data.x, data.start)
    adaptation = _adaptation(data.x, priors, data.trajectories, config)
    t0 = time.perf_counter()
    losses = _fit(adaptation, data.x, priors, data.trajectories, config, progress)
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
    prior = precompute_priors(skill, data.x, data.start)
    return _metrics(skill.adaptation, data.x, prior, data.trajectories, data.success,
                    torch.full((data.steps,), data.dt))


def _metrics(adaptation: Adaptation, x: torch.Tensor, prior: torch.Tensor, trajectories: torch.Tensor,
             success: np.ndarray, dt: torch.Tensor) -> dict[str, float]:
    """:func:`evaluate`'s metrics of ``adaptation`` on inputs (N, P), priors and recorded
    trajectories (N, L, 22), success (N,) and seconds per step ``dt`` (L,)."""
    with torch.no_grad():
        raw = adaptation.raw(x, prior)
        target = adaptation.loss_target(trajectories)
        theta = adaptation.posterior(raw)
        mse = float(((raw[..., STATE] - target[..., STATE]) ** 2).mean())
        pos = float(((theta[..., POS] - trajectories[..., POS]) ** 2).sum(-1).mean().sqrt()) * 1000
        predicted = (theta[..., SUCCESS].mean(dim=-1) > 0.5).numpy()
        eos = float(((theta[..., EOS] > 0.5) == (trajectories[..., EOS] > 0.5)).float().mean())
        dt = dt.to(theta)
        duration_pred = ((1 - theta[..., EOS]) * dt).sum(-1).numpy()
        duration_true = ((trajectories[..., EOS] <= 0.5).to(theta) * dt).sum(-1).numpy()
        loss = float(trajectory_loss(raw, target))
    return {"executions": len(x), "trajectory_mse": mse, "position_rmse_mm": pos,
            "success_accuracy": float((predicted == success).mean()),
            "success_rate": float(success.mean()), "eos_accuracy": eos,
            "duration_mae_s": float(np.abs(duration_pred - duration_true).mean()), "loss": loss}


# ------------------------------------------------------------------ program-level adapters

def adapter_priors(shadow: ShadowProgram, x: torch.Tensor, start: torch.Tensor, scope: str = PROGRAM,
                   chunk: int = 256) -> torch.Tensor:
    """(N, L_scope, 22) the priors of the adapter of ``scope`` (the scope's concatenated
    posteriors, :meth:`nrp.shadow.program.ShadowProgram.adapter_input`) of program inputs (N, P)
    from start states (N, 22): without gradients, the shadow in eval mode."""
    training = shadow.training
    shadow.eval()
    try:
        with torch.no_grad():
            return torch.cat([shadow.adapter_input(x[i:i + chunk], start[i:i + chunk], scope)
                              for i in range(0, len(x), chunk)])
    finally:
        shadow.train(training)


def _check_data(shadow: ShadowProgram, data: ProgramDataset) -> None:
    if (data.x.shape[1] != shadow.layout.size or list(data.segments) != list(shadow.segments)
            or not torch.equal(data.step_dt, shadow.step_dt)):
        raise ValueError(f"the data of program {data.program!r} ({data.x.shape[1]} inputs, steps "
                         f"{[(k, s.stop - s.start) for k, s in data.segments]}) was not made for this shadow of "
                         f"{shadow.program.name!r} ({shadow.layout.size} inputs, steps "
                         f"{[(k, s.stop - s.start) for k, s in shadow.segments]}): ProgramDataset.load(path, shadow)")


def train_adapter(shadow: ShadowProgram, data: ProgramDataset, scope: str = PROGRAM,
                  config: TrainConfig = TrainConfig(),
                  progress: Progress | None = None) -> tuple[Adaptation, list[float]]:
    """Train a new adapter of ``scope`` (``"_program"`` or a subprogram of ``shadow``) on
    ``data`` (made for ``shadow``, :meth:`nrp.shadow.datasets.ProgramDataset.load`): the shadow skills and
    the other adapters frozen, its prior the scope's concatenated posteriors (computed once),
    its inputs the scope's columns, its target the scope's steps of the data. Returns the
    adaptation (in eval mode; not yet set in ``shadow``: :meth:`~nrp.shadow.program.ShadowProgram.set_adapter`)
    and the mean loss of each epoch; ``progress(epoch, epochs, loss)`` after every epoch."""
    scope = shadow.check_scope(scope)
    _check_data(shadow, data)
    cols, span = shadow.columns(scope), shadow.span(scope)
    if len(data) < 2:
        raise ValueError(f"training the {scope} adapter: need at least 2 executions, got {len(data)}")
    with torch_threads(config.threads):
        priors = adapter_priors(shadow, data.x, data.start, scope)
        x, trajectories = data.x[:, cols], data.trajectories[:, span]
        adaptation = _adaptation(x, priors, trajectories, config)
        losses = _fit(adaptation, x, priors, trajectories, config, progress)
    return adaptation, losses


def finetune_adapter(shadow: ShadowProgram, data: ProgramDataset, adaptation: Adaptation, scope: str = PROGRAM,
                     config: TrainConfig = TrainConfig(lr=2e-4, epochs=20),
                     progress: Progress | None = None) -> tuple[Adaptation, list[float]]:
    """Finetune a trained (pretrained) adapter of ``scope`` on ``data`` (seed 3.2.1.2, sequential
    transfer learning): a copy of ``adaptation`` -- ``adaptation`` itself is left as it was, so the
    pretrained model can be finetuned from scratch again -- fitted with :func:`train_adapter`'s
    loop at ``config.lr`` (lower than pretraining's, to keep its priors), its normalisations kept
    (the inputs' box stays the pretraining data's, which is where the model is valid). Returns the
    finetuned adaptation (eval mode) and the mean loss of each epoch."""
    scope = shadow.check_scope(scope)
    _check_data(shadow, data)
    if adaptation.adapter.params != len(shadow.columns(scope)):
        raise ValueError(f"finetuning the {scope} adapter: it takes {adaptation.adapter.params} inputs, "
                         f"{scope} of {shadow.program.name!r} has {len(shadow.columns(scope))}")
    if len(data) < 1:
        raise ValueError(f"finetuning the {scope} adapter: no executions")
    cols, span = shadow.columns(scope), shadow.span(scope)
    with torch_threads(config.threads):
        priors = adapter_priors(shadow, data.x, data.start, scope)
        tuned = copy.deepcopy(adaptation)
        torch.manual_seed(config.seed)
        losses = _fit(tuned, data.x[:, cols], priors, data.trajectories[:, span], config, progress)
    return tuned, losses


def evaluate_adapter(shadow: ShadowProgram, data: ProgramDataset, scope: str = PROGRAM,
                     adaptation: Adaptation | None = None) -> dict[str, float]:
    """Held-out accuracy of the adapter of ``scope`` (``adaptation``, default the one set in
    ``shadow``) on ``data``: :func:`evaluate`'s metrics over the scope's steps, against the
    program-level tokens, and ``prior_success_accuracy``, that of its prior (the scope's
    concatenated posteriors) alone."""
    scope = shadow.check_scope(scope)
    _check_data(shadow, data)
    if adaptation is None:
        if scope not in shadow.adapters:
            raise ValueError(f"the shadow of {shadow.program.name!r} has no {scope!r} adapter to evaluate")
        adaptation = shadow.adapters[scope]
    cols, span = shadow.columns(scope), shadow.span(scope)
    prior = adapter_priors(shadow, data.x, data.start, scope)
    metrics = _metrics(adaptation, data.x[:, cols], prior, data.trajectories[:, span], data.success,
                       data.step_dt[span])
    predicted = (prior[..., SUCCESS].mean(dim=-1) > 0.5).numpy()
    metrics["prior_success_accuracy"] = float((predicted == data.success).mean())
    return metrics
