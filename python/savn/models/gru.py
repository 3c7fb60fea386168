"""One GRU layer over a rollout whose episodes start anywhere: the state is zeroed before the
steps where `first` is set, with `torch.nn.GRU`'s parameters and equations (gates r, z, n):

    h~ = h_{t-1} * keep_t                      (keep_t = 0 where an episode starts)
    r  = sigmoid(W_ir x + b_ir + W_hr h~ + b_hr)
    z  = sigmoid(W_iz x + b_iz + W_hz h~ + b_hz)
    n  = tanh(W_in x + b_in + r * (W_hn h~ + b_hn))
    h_t = (1 - z) * n + z * h~

Why not `nn.GRU` itself: a rollout cut at every episode start takes one `nn.GRU` call per
stretch without a start, and early in training (episodes of ~4 steps over 4 envs) that is one
call per step; on this machine's CPU that made the recurrent part of a PPO minibatch cost
1.2 ms per sample, more than both CNNs together. Here the input projection of all T x N steps
is one matrix product, the loop does only the [N, H] x [H, 3H] recurrence and the gate
arithmetic, and the backward pass (written out below) forms the weight gradients as one product
over all steps instead of one per step. The result is the same function as `nn.GRU` with the
state zeroed per segment (tests/test_train.py compares outputs and gradients), so
checkpoints hold the same `gru.*` parameters.
"""

from __future__ import annotations

import torch
from torch import nn


class _MaskedGRU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, h0, keep, w_ih, w_hh, b_ih, b_hh, save: bool):
        t_len, n, _ = x.shape
        hid = h0.shape[1]
        xi = torch.addmm(b_ih, x.reshape(t_len * n, -1), w_ih.t()).view(t_len, n, 3 * hid)
        w_hh_t = w_hh.t()
        out = x.new_empty(t_len, n, hid)
        # Per step, written in place: the masked previous state h~, r and z, n, W_h h~ + b_h
        # (kept for the backward pass when `save`, else one step's worth reused).
        steps = t_len if save else 1
        hp = x.new_empty(steps, n, hid)
        rz_all = x.new_empty(steps, n, 2 * hid)
        n_all = x.new_empty(steps, n, hid)
        gh_all = x.new_empty(steps, n, 3 * hid)
        h = h0
        for t in range(t_len):
            s = t if save else 0
            h = torch.mul(h, keep[t], out=hp[s])
            gh = torch.addmm(b_hh, h, w_hh_t, out=gh_all[s])
            rz = torch.sigmoid(
                torch.add(xi[t, :, : 2 * hid], gh[:, : 2 * hid], out=rz_all[s]), out=rz_all[s]
            )
            r, z = rz[:, :hid], rz[:, hid:]
            nt = torch.tanh(
                torch.addcmul(xi[t, :, 2 * hid :], r, gh[:, 2 * hid :], out=n_all[s]),
                out=n_all[s],
            )
            h = torch.lerp(nt, h, z, out=out[t])  # (1 - z) * n + z * h~
        if save:
            ctx.save_for_backward(x, keep, w_ih, w_hh, hp, rz_all, n_all, gh_all)
        return out, h.clone()

    @staticmethod
    def backward(ctx, g_out, g_last):
        x, keep, w_ih, w_hh, hp, rz_all, n_all, gh_all = ctx.saved_tensors
        t_len, n, hid = hp.shape
        dgi = x.new_empty(t_len, n, 3 * hid)  # d(pre-activations), input side
        dgh = x.new_empty(t_len, n, 3 * hid)  # d(W_h h~ + b_h)
        dh = torch.zeros_like(hp[0]) if g_last is None else g_last.clone()
        for t in reversed(range(t_len)):
            if g_out is not None:
                dh = dh + g_out[t]
            r, z = rz_all[t, :, :hid], rz_all[t, :, hid:]
            nt, h_prev = n_all[t], hp[t]
            dnp = dh * (1.0 - z) * (1.0 - nt * nt)  # through tanh
            dzp = dh * (h_prev - nt) * z * (1.0 - z)  # through sigmoid
            drp = dnp * gh_all[t, :, 2 * hid :] * r * (1.0 - r)
            dgi[t, :, :hid] = drp
            dgi[t, :, hid : 2 * hid] = dzp
            dgi[t, :, 2 * hid :] = dnp
            dgh[t, :, : 2 * hid] = dgi[t, :, : 2 * hid]
            dgh[t, :, 2 * hid :] = dnp * r
            dh = torch.addmm(dh * z, dgh[t], w_hh) * keep[t]
        gi, gh = dgi.view(t_len * n, 3 * hid), dgh.view(t_len * n, 3 * hid)
        d_x = (gi @ w_ih).view_as(x) if ctx.needs_input_grad[0] else None
        d_h0 = dh if ctx.needs_input_grad[1] else None
        d_wih = gi.t() @ x.reshape(t_len * n, -1) if ctx.needs_input_grad[3] else None
        d_whh = gh.t() @ hp.view(t_len * n, hid) if ctx.needs_input_grad[4] else None
        d_bih = gi.sum(0) if ctx.needs_input_grad[5] else None
        d_bhh = gh.sum(0) if ctx.needs_input_grad[6] else None
        return d_x, d_h0, None, d_wih, d_whh, d_bih, d_bhh, None


def masked_gru(
    gru: nn.GRU, x: torch.Tensor, h0: torch.Tensor, first: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """`gru`'s one layer over `x` [T, N, I] from `h0` [N, H], the state zeroed before the
    steps where `first` [T, N] (bool) is set -> (outputs [T, N, H], last state [N, H])."""
    if gru.num_layers != 1 or gru.bidirectional or gru.batch_first or not gru.bias:
        raise ValueError("masked_gru: expects a 1-layer, unidirectional GRU with biases")
    keep = (~first).to(x.dtype).unsqueeze(-1)
    params = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
    save = torch.is_grad_enabled() and (
        x.requires_grad or h0.requires_grad or any(p.requires_grad for p in params)
    )
    return _MaskedGRU.apply(x, h0, keep, *params, save)


def segment_gru(
    gru: nn.GRU, x: torch.Tensor, h0: torch.Tensor, first: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference for `masked_gru` (and what savn ran before it): `gru` called once per
    stretch of steps without an episode start, the state zeroed at each start. Kept for the
    equivalence test and `scripts/bench_learner.py`."""
    t_len, n = first.shape
    cuts = [0, *(torch.nonzero(first[1:].any(dim=1)).flatten() + 1).tolist(), t_len]
    h, outs = h0.unsqueeze(0), []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        h = h * (~first[a]).to(h.dtype).view(1, n, 1)
        out, h = gru(x[a:b], h)
        outs.append(out)
    return torch.cat(outs), h.squeeze(0)
