"""One GRU layer over a whole time-major sequence, with its backward pass written out (BPTT).

:func:`gru_sequence` computes what ``torch.nn.GRU`` (one layer, batch-first off, zero initial
state) computes, with the same operations in the same order (the outputs agree to rounding, often
bit for bit; tests/test_shadow_adapters.py compares outputs and gradients to 1e-6). What differs
is the backward pass: ``nn.GRU`` on the CPU records about fifteen autograd nodes per time step,
and at SPI's small batches (16 x 64) the cost of each operation, not arithmetic, bounds an
iteration; here the backward is one loop of ten tensor operations per step on views made before
it, and the gradients of the weights and of the input sequence are one matrix product each over
all steps (3 GRUs of 64 over 50 steps, batch 16: forward + backward 18 ms of CPU against
nn.GRU's 27 ms, bench/shadow_programs.py)::

    from nrp.shadow.gru import gru_sequence
    gru = torch.nn.GRU(64, 64)
    y = gru_sequence(x, gru)          # x (M, B, 64) -> (M, B, 64), as gru(x)[0]

The gates follow ``torch.nn.GRU``: ``r, z = sigmoid(W_i[rz] x + b_i[rz] + W_h[rz] h + b_h[rz])``,
``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``, ``h' = (h - n) * z + n``.
"""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["gru_sequence"]


def gru_sequence(x: Tensor, gru: nn.GRU) -> Tensor:
    """The output sequence (M, B, H) of the one-layer ``gru`` on ``x`` (M, B, I) from a zero
    state (module docs); differentiable in ``x`` and in the weights."""
    if gru.num_layers != 1 or gru.batch_first or gru.bidirectional or not gru.bias:
        raise ValueError("gru_sequence runs one-layer, unidirectional, time-major GRUs with biases")
    weights = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
    if torch.is_grad_enabled() and (x.requires_grad or any(w.requires_grad for w in weights)):
        return _GRUSequence.apply(x, *weights)
    return _forward(x, *weights, keep=False)[0]


def _forward(x: Tensor, w_ih: Tensor, w_hh: Tensor, b_ih: Tensor, b_hh: Tensor,
             keep: bool) -> tuple[Tensor, Tensor | None, Tensor | None, Tensor | None]:
    """``(out (M, B, H), rz, n, gh)``: the output and, with ``keep``, what the backward pass
    reads (gates r and z (M, B, 2H), candidate n (M, B, H), hidden projections (M, B, 3H)).

    The loop body is nine tensor operations on views made before it (a view costs as much as
    an operation at these sizes): what bounds SPI's small batches is the number of operations."""
    M, B, _ = x.shape
    H = w_hh.shape[1]
    gi = torch.addmm(b_ih, x.reshape(M * B, -1), w_ih.t()).view(M, B, 3 * H)       # every step's input gates
    gi_rz, gi_n = gi[..., :2 * H].unbind(0), gi[..., 2 * H:].unbind(0)
    out = x.new_empty(M, B, H)
    steps = M if keep else 1                     # without a backward pass, one step's buffers serve all
    rz_all, n_all, gh_all = x.new_empty(steps, B, 2 * H), x.new_empty(steps, B, H), x.new_empty(steps, B, 3 * H)
    rzs, rs, zs = rz_all.unbind(0), rz_all[..., :H].unbind(0), rz_all[..., H:].unbind(0)
    ns, ghs = n_all.unbind(0), gh_all.unbind(0)
    gh_rz, gh_n = gh_all[..., :2 * H].unbind(0), gh_all[..., 2 * H:].unbind(0)
    if not keep:
        rzs, rs, zs, ns, ghs, gh_rz, gh_n = (v * M for v in (rzs, rs, zs, ns, ghs, gh_rz, gh_n))
    outs = out.unbind(0)
    w_hh_t = w_hh.t()
    h = x.new_zeros(B, H)
    for t in range(M):
        torch.addmm(b_hh, h, w_hh_t, out=ghs[t])
        torch.add(gi_rz[t], gh_rz[t], out=rzs[t]).sigmoid_()
        n = torch.mul(gh_n[t], rs[t], out=ns[t]).add_(gi_n[t]).tanh_()
        h = torch.sub(h, n, out=outs[t]).mul_(zs[t]).add_(n)
    return out, (rz_all if keep else None), (n_all if keep else None), (gh_all if keep else None)


class _GRUSequence(torch.autograd.Function):
    """:func:`_forward` with the backward pass through time written out (module docs)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, w_ih: Tensor, w_hh: Tensor, b_ih: Tensor, b_hh: Tensor) -> Tensor:
        out, rz, n, gh = _forward(x, w_ih, w_hh, b_ih, b_hh, keep=True)
        ctx.save_for_backward(x, w_ih, w_hh, out, rz, n, gh)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, d_out: Tensor) -> tuple[Tensor | None, ...]:
        x, w_ih, w_hh, out, rz_all, n_all, gh_all = ctx.saved_tensors
        M, B, H = out.shape
        d_out = d_out.contiguous()
        zero = out.new_zeros(B, H)
        d_gh_all = out.new_empty(M, B, 3 * H)          # gradients of the hidden projections (incl. b_hh)
        d_an_all = out.new_empty(M, B, H)              # of the input projection's n part (the rest equals d_gh's)
        d_rz = out.new_empty(B, 2 * H)                 # of the gates r, z
        d_r, d_z = d_rz[:, :H], d_rz[:, H:]
        rzs, rs, zs, ns = rz_all.unbind(0), rz_all[..., :H].unbind(0), rz_all[..., H:].unbind(0), n_all.unbind(0)
        gh_n, d_ghs = gh_all[..., 2 * H:].unbind(0), d_gh_all.unbind(0)
        d_gh_rz, d_gh_n, d_ans = d_gh_all[..., :2 * H].unbind(0), d_gh_all[..., 2 * H:].unbind(0), d_an_all.unbind(0)
        h_prev, d_outs = (zero, *out[:-1].unbind(0)), d_out.unbind(0)
        dh = d_outs[M - 1]
        for t in range(M - 1, -1, -1):                 # h = (h_prev - n) z + n, n = tanh(gi_n + r gh_n)
            dhz = torch.mul(dh, zs[t])
            torch.mul(torch.sub(h_prev[t], ns[t]), dh, out=d_z)
            d_an = torch.ops.aten.tanh_backward.grad_input(torch.sub(dh, dhz), ns[t], grad_input=d_ans[t])
            torch.mul(d_an, gh_n[t], out=d_r)
            torch.ops.aten.sigmoid_backward.grad_input(d_rz, rzs[t], grad_input=d_gh_rz[t])
            torch.mul(d_an, rs[t], out=d_gh_n[t])
            dh = torch.addmm(dhz, d_ghs[t], w_hh)
            if t > 0:
                dh.add_(d_outs[t - 1])
        need_x, need_w_ih, need_w_hh, need_b_ih, need_b_hh = ctx.needs_input_grad
        d_x = d_w_ih = d_w_hh = d_b_ih = d_b_hh = None
        if need_x or need_w_ih or need_b_ih:
            d_gi = torch.cat([d_gh_all[..., :2 * H], d_an_all], dim=-1).view(M * B, 3 * H)
            if need_x:
                d_x = (d_gi @ w_ih).view_as(x)
            if need_w_ih:
                d_w_ih = d_gi.t() @ x.reshape(M * B, -1)
            if need_b_ih:
                d_b_ih = d_gi.sum(0)
        d_gh_flat = d_gh_all.view(M * B, 3 * H)
        if need_w_hh:
            d_w_hh = d_gh_flat.t() @ torch.cat([zero[None], out[:-1]]).view(M * B, H)
        if need_b_hh:
            d_b_hh = d_gh_flat.sum(0)
        return d_x, d_w_ih, d_w_hh, d_b_ih, d_b_hh
