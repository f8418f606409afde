"""Neural adapters: stacked GRUs that turn a prior trajectory into the posterior (seed 2.4.1.4).

:class:`NeuralAdapter` reads the *augmented prior* -- each normalised prior state (B, L, 22)
concatenated with the normalised skill inputs (B, P) -- through a linear input layer, a stack
of GRUs with residual connections, SELU activations and dropout after each GRU, and a linear
output layer. It outputs, per step, logits of the EOS and success tokens and a correction of
the normalised prior state (the posterior state is ``prior + correction``). The seed's
defaults: 4 GRUs, hidden size 128, dropout 0.2.

With a temporal ``stride`` k > 1 the adapter runs on a k-times shorter sequence: the input
projection of the augmented prior is averaged over windows of k steps (the last window may be
shorter, so the last step is covered; the projection is linear, so this is the projection of
the window means), the GRU stack runs on those M = ceil(L/k) steps, and its hidden sequence is
linearly interpolated in time back to the L steps (between window centres, constant before the
first and after the last centre) before the output layer -- computed, as the output layer is
linear too, by interpolating its (B, M, 22) output instead of the (B, M, H) hidden states. The
correction of each step is thus piecewise linear in time while the prior keeps its per-step
detail (posterior = prior + correction); every part of the network costs ``1/k``. Stride 1 is
the plain, every-step adapter.

:class:`MinMax` normalises to [-1, 1] over the training data's range (a constant column maps
to 0) and back; for trajectories its token columns span [0, 1] (:meth:`MinMax.for_trajectories`),
so a normalised token is -1 or 1. :func:`trajectory_loss` is the seed's Eq. 2.1: BCE on the EOS and success
tokens plus the MSE of the (normalised) states::

    adapter = NeuralAdapter(params=9)              # NeuralAdapter(params=9, stride=10): GRUs on every 10th step
    out = adapter(prior_n, x_n)                    # (B, L, 22): 2 logits, 20 normalised states
    loss = trajectory_loss(out, target_n)          # target_n: tokens in {0, 1}, normalised states
"""
from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from nrp.shadow.gru import gru_sequence
from nrp.shadow.tensors import EOS, QUAT, STATE, SUCCESS, WIDTH

__all__ = ["TOKEN_GAIN", "Adaptation", "MinMax", "NeuralAdapter", "interpolate_windows", "trajectory_loss",
           "window_means"]


class MinMax(nn.Module):
    """Min-max normalisation of the last dimension to [-1, 1] (``lo``, ``hi``: (D,) buffers).

    >>> n = MinMax(torch.tensor([0.0, 5.0]), torch.tensor([2.0, 5.0]))
    >>> n(torch.tensor([[1.0, 5.0]])).tolist(), n.inverse(torch.tensor([[1.0, 0.0]])).tolist()
    ([[0.0, 0.0]], [[2.0, 5.0]])
    """

    def __init__(self, lo: Tensor, hi: Tensor) -> None:
        super().__init__()
        lo, hi = torch.as_tensor(lo, dtype=torch.float32), torch.as_tensor(hi, dtype=torch.float32)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"lo and hi must be (D,) of one shape, got {tuple(lo.shape)} and {tuple(hi.shape)}")
        self.register_buffer("lo", lo)
        self.register_buffer("hi", hi)

    @classmethod
    def fit(cls, data: Tensor) -> MinMax:
        """The normalisation over the range of ``data`` (..., D)."""
        flat = data.reshape(-1, data.shape[-1]).float()
        return cls(flat.min(dim=0).values, flat.max(dim=0).values)

    @classmethod
    def for_trajectories(cls, data: Tensor) -> MinMax:
        """The normalisation of trajectories (..., 22) over the states' range, tokens over [0, 1]."""
        fitted = cls.fit(data)
        lo, hi = fitted.lo.clone(), fitted.hi.clone()
        lo[[EOS, SUCCESS]], hi[[EOS, SUCCESS]] = 0.0, 1.0
        return cls(lo, hi)

    def _scale(self) -> tuple[Tensor, Tensor]:
        span = self.hi - self.lo
        constant = span < 1e-9
        return torch.where(constant, self.lo, (self.hi + self.lo) / 2), torch.where(constant, torch.ones_like(span),
                                                                                     span / 2)

    def forward(self, v: Tensor) -> Tensor:
        centre, half = self._scale()
        return (v - centre.to(v.dtype)) / half.to(v.dtype)

    def inverse(self, v: Tensor, first: int = 0) -> Tensor:
        """Denormalise ``v`` (..., D - first): the columns ``first`` onwards."""
        centre, half = self._scale()
        return v * half[first:].to(v.dtype) + centre[first:].to(v.dtype)


class NeuralAdapter(nn.Module):
    """Stacked residual GRUs mapping an augmented prior to the posterior (module docs).

    Args:
        params: P, the number of skill inputs appended to every prior state.
        hidden: H, the GRU hidden size (seed: 128).
        layers: number of stacked GRUs (seed: 4).
        dropout: dropout after each GRU (seed: 0.2), active in training mode only.
        width: D, the trajectory width (22).
        stride: k, the GRUs' time step in prior steps (1: every step; module docs).

    >>> adapter = NeuralAdapter(params=9, hidden=16, layers=2, stride=10)
    >>> adapter(torch.zeros(3, 95, 22), torch.zeros(3, 9)).shape     # GRUs over 10 window means
    torch.Size([3, 95, 22])
    """

    def __init__(self, params: int, hidden: int = 128, layers: int = 4, dropout: float = 0.2,
                 width: int = WIDTH, stride: int = 1) -> None:
        super().__init__()
        if layers < 1 or hidden < 1:
            raise ValueError(f"an adapter needs layers >= 1 and hidden >= 1, got {layers} and {hidden}")
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
            raise ValueError(f"an adapter's stride must be an integer >= 1, got {stride!r}")
        self.params, self.hidden, self.layers, self.dropout_rate, self.width = params, hidden, layers, dropout, width
        self.stride = stride
        self.inp = nn.Linear(width + params, hidden)
        self.grus = nn.ModuleList(nn.GRU(hidden, hidden) for _ in range(layers))     # run by gru_sequence
        self.drop = nn.Dropout(dropout)
        self.out = nn.Linear(hidden, width)
        nn.init.zeros_(self.out.weight)         # start as the prior itself (zero correction)
        nn.init.zeros_(self.out.bias)

    def config(self) -> dict[str, float]:
        """The constructor arguments (for checkpoints; a config without ``stride`` means stride 1)."""
        return {"params": self.params, "hidden": self.hidden, "layers": self.layers, "dropout": self.dropout_rate,
                "width": self.width, "stride": self.stride}

    def correction(self, coarse: Tensor, x: Tensor) -> Tensor:
        """The network itself: ``coarse`` (B, M, D), the normalised prior's window means (the
        prior at stride 1), and ``x`` (B, P) normalised -> (B, M, D), the correction at the
        window centres: of the token logits in columns EOS and SUCCESS, of the normalised
        states in the rest."""
        B, M, _ = coarse.shape
        seq = torch.cat([coarse.transpose(0, 1), x[None].expand(M, B, x.shape[-1])], dim=-1)   # (M, B, D + P)
        h = F.selu(self.inp(seq))                                   # (M, B, H): time-major, as the GRUs step
        for gru in self.grus:
            h = h + self.drop(F.selu(gru_sequence(h, gru)))
        return self.out(h).transpose(0, 1)                                          # (B, M, D)

    def forward(self, prior: Tensor, x: Tensor) -> Tensor:
        """``prior`` (B, L, D) and ``x`` (B, P), both normalised -> (B, L, D): token logits in
        columns EOS and SUCCESS, normalised posterior states in the rest."""
        delta = self.correction(self.coarse(prior), x)
        return self.spread(delta, prior.shape[1]) + prior * _token_gain(prior)

    def coarse(self, trajectory: Tensor) -> Tensor:
        """``trajectory`` (B, L, D) -> its window means (B, ceil(L/k), D) (itself at stride 1)."""
        return trajectory if self.stride == 1 else window_means(trajectory, self.stride)

    def spread(self, coarse: Tensor, steps: int) -> Tensor:
        """Values at the window centres (B, M, D) -> every step (B, ``steps``, D) (:func:`interpolate_windows`)."""
        return coarse if self.stride == 1 else interpolate_windows(coarse, steps, self.stride)


#: An adapter's token logits are centred on this times the prior's normalised tokens (-1 or 1).
TOKEN_GAIN = 3.0


def _token_gain(prior: Tensor) -> Tensor:
    """(D,): :data:`TOKEN_GAIN` for the token columns, 1 for the states (centred on the prior's)."""
    gain = torch.ones(prior.shape[-1], dtype=prior.dtype, device=prior.device)
    gain[[EOS, SUCCESS]] = TOKEN_GAIN
    return gain


def window_means(h: Tensor, stride: int) -> Tensor:
    """Means of ``h`` (B, L, H) over consecutive windows of ``stride`` steps -> (B, ceil(L/stride), H);
    the last window holds the remaining ``L - (M-1)*stride`` steps.

    >>> window_means(torch.arange(5.0).view(1, 5, 1), 2).flatten().tolist()
    [0.5, 2.5, 4.0]
    """
    B, L, H = h.shape
    full = (L - 1) // stride                                                        # windows of stride steps
    n = full * stride
    return torch.cat([h[:, :n].reshape(B, full, stride, H).mean(dim=2), h[:, n:].mean(dim=1, keepdim=True)], dim=1)


def interpolate_windows(g: Tensor, steps: int, stride: int) -> Tensor:
    """Values ``g`` (B, M, H) at the centres of :func:`window_means`' windows, linearly
    interpolated at every step 0..steps-1 -> (B, steps, H); constant before the first and after
    the last centre.

    >>> interpolate_windows(torch.tensor([[[0.0], [2.0], [5.0]]]), 5, 2).flatten().tolist()   # centres 0.5, 2.5, 4
    [0.0, 0.5, 1.5, 3.0, 5.0]
    """
    M = g.shape[1]
    starts = torch.arange(M, dtype=g.dtype, device=g.device) * stride
    ends = torch.clamp(starts + stride, max=steps)
    centres = (starts + ends - 1) / 2                                               # (M,)
    t = torch.arange(steps, dtype=g.dtype, device=g.device)
    right = torch.searchsorted(centres, t).clamp(max=M - 1)                         # first centre >= t
    left = (right - 1).clamp(min=0)
    gap = centres[right] - centres[left]
    w = torch.where(gap > 0, (t - centres[left]) / gap.clamp(min=1e-9), torch.zeros_like(t)).clamp(0, 1)
    w = w[:, None].expand(steps, g.shape[-1]).contiguous()             # (steps, H): lerp is fast without broadcasting
    return torch.lerp(g.index_select(1, left), g.index_select(1, right), w)


def _finish(tokens: Tensor, states: Tensor) -> Tensor:
    """Tokens (..., 2) and denormalised states (..., 20) -> (..., 22) with unit quaternions."""
    quat = states[..., QUAT.start - 2:QUAT.stop - 2]
    quat = quat / quat.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    return torch.cat([tokens, states[..., :QUAT.start - 2], quat, states[..., QUAT.stop - 2:]], dim=-1)


def trajectory_loss(prediction: Tensor, target: Tensor) -> Tensor:
    """Eq. 2.1: ``BCE(eos) + BCE(success) + MSE(states)`` of (B, L, D) tensors.

    ``prediction`` holds token logits and normalised states (:class:`NeuralAdapter`), ``target``
    tokens in [0, 1] and normalised states.
    """
    bce_eos = F.binary_cross_entropy_with_logits(prediction[..., EOS], target[..., EOS])
    bce_success = F.binary_cross_entropy_with_logits(prediction[..., SUCCESS], target[..., SUCCESS])
    return bce_eos + bce_success + F.mse_loss(prediction[..., STATE], target[..., STATE])


class _Posterior(torch.autograd.Function):
    """``prior`` + ``full`` correction (B, L, 22) -> the posterior: the states summed, the tokens
    ``sigmoid(correction + TOKEN_GAIN * (2 prior - 1))`` (the prior's normalised tokens), the
    quaternion normalised. One function with its backward written out: autograd's way through
    the column slices and their in-place writes makes about a dozen full-size passes, this two."""

    @staticmethod
    def forward(ctx: Any, prior: Tensor, full: Tensor) -> Tensor:
        theta = prior + full                                                 # the states; tokens and quaternion next
        tokens = 2.0 * prior[..., :2] - 1.0                                 # normalised tokens (for_trajectories)
        theta[..., :2] = torch.sigmoid(full[..., :2] + TOKEN_GAIN * tokens)
        quat = theta[..., QUAT]
        norm = quat.norm(dim=-1, keepdim=True)
        scale = norm.clamp(min=1e-9)
        theta[..., QUAT] = quat / scale
        ctx.save_for_backward(theta, scale, norm > 1e-9)
        return theta

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None]:
        theta, scale, moving = ctx.saved_tensors
        d_full = grad.clone()
        token = theta[..., :2]
        d_full[..., :2] = grad[..., :2] * token * (1 - token)                # through the sigmoid
        unit, g = theta[..., QUAT], grad[..., QUAT]
        radial = unit * ((unit * g).sum(-1, keepdim=True) * moving)          # the part the normalisation removes
        d_full[..., QUAT] = (g - radial) / scale
        d_prior = None
        if ctx.needs_input_grad[0]:
            d_prior = d_full.clone()
            d_prior[..., :2] *= 2.0 * TOKEN_GAIN
        return d_prior, d_full


class Adaptation(nn.Module):
    """A neural adapter with its normalisations: prior (B, L, 22) and inputs (B, P) -> posterior.

    Used by shadow skills and, over the concatenated posteriors of their parts, by shadow
    (sub)programs (the seed's task-level adapters, 2.4.4.4)::

        adaptation = Adaptation(NeuralAdapter(params=9), MinMax.fit(x), MinMax.for_trajectories(trajectories))
        theta = adaptation(x, prior)               # (B, L, 22), tokens in [0, 1]
    """

    def __init__(self, adapter: NeuralAdapter, x_norm: MinMax, state_norm: MinMax) -> None:
        super().__init__()
        if x_norm.lo.shape[0] != adapter.params or state_norm.lo.shape[0] != adapter.width:
            raise ValueError(f"normalisations of {x_norm.lo.shape[0]} inputs and {state_norm.lo.shape[0]} columns "
                             f"do not fit an adapter of {adapter.params} inputs and {adapter.width} columns")
        self.adapter, self.x_norm, self.state_norm = adapter, x_norm, state_norm

    def raw(self, x: Tensor, prior: Tensor) -> Tensor:
        """The adapter's output (B, L, 22): token logits and normalised states (the loss compares these)."""
        return self.adapter(self.state_norm(prior), self.x_norm(x))

    def posterior(self, raw: Tensor) -> Tensor:
        """(B, L, 22) from :meth:`raw`'s output: tokens in [0, 1], states denormalised, unit quaternions."""
        return _finish(torch.sigmoid(raw[..., :2]), self.state_norm.inverse(raw[..., 2:], first=2))

    def forward(self, x: Tensor, prior: Tensor) -> Tensor:
        """``posterior(raw(x, prior))``, computed on the coarse sequence as far as it can be:
        normalisation and denormalisation are affine, so the network's correction is scaled to
        world units at the M window centres and only then spread over the L steps; the
        full-length prior is read twice (window means, final sum) instead of about a dozen times."""
        adapter = self.adapter
        delta = adapter.correction(self.state_norm(adapter.coarse(prior)), self.x_norm(x))   # (B, M, 22)
        _, half = self.state_norm._scale()
        gain = torch.cat([torch.ones_like(half[:2]), half[2:]]).to(delta.dtype)            # logits stay logits
        full = adapter.spread(delta * gain, prior.shape[1])                                  # (B, L, 22)
        return _Posterior.apply(prior, full)

    def loss_target(self, trajectory: Tensor) -> Tensor:
        """A recorded trajectory (B, L, 22) as :func:`trajectory_loss` compares it with :meth:`raw`:
        tokens as they are, states normalised."""
        normal = self.state_norm(trajectory)
        return torch.cat([trajectory[..., [EOS, SUCCESS]], normal[..., STATE]], dim=-1)

    def to_checkpoint(self) -> dict[str, Any]:
        """A dict of tensors and plain values for ``torch.save``; :meth:`from_checkpoint` reads it."""
        return {"config": self.adapter.config(), "state_dict": self.adapter.state_dict(),
                "x_norm": [self.x_norm.lo, self.x_norm.hi], "state_norm": [self.state_norm.lo, self.state_norm.hi]}

    @classmethod
    def from_checkpoint(cls, data: Mapping[str, Any]) -> Adaptation:
        adapter = NeuralAdapter(**data["config"])
        adapter.load_state_dict(data["state_dict"])
        return cls(adapter, MinMax(*data["x_norm"]), MinMax(*data["state_norm"]))
