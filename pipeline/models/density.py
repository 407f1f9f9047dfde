"""Block Neural Autoregressive Flow (B-NAF, De Cao, Aziz & Titov 2019) density over
xi = [x, z] with exact, per-dimension log-determinants.

One flow is a stack of masked block linear layers (block lower-triangular weights whose
diagonal blocks are positive, with weight normalisation) with tanh between them, mapping
xi (N,d) to y (N,d) with y_i depending only on xi_{1..i}. Its Jacobian is triangular, so

    log p(xi_{1..m}) = sum_{i<=m} [log N(y_i; 0, 1) + log |dy_i / dxi_i|]   for every m,

which gives both p(x) (m = 9) and p(x, z) (m = 9 + K) from one network (paper Eq. 1).
Several flows are composed in the *same* order (no permutation in between), so the
per-dimension log-derivatives simply add and the marginal property is kept.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

_LOG_2PI = math.log(2 * math.pi)


class MaskedBlockLinear(nn.Module):
    """(N, d*a_in) -> (N, d*a_out), block lower-triangular with positive diagonal blocks.

    Also maps the log of the diagonal Jacobian blocks accumulated so far, (N, d, a_in),
    to (N, d, a_out) (log-space matrix product with this layer's diagonal blocks).
    """

    def __init__(self, d: int, a_in: int, a_out: int):
        super().__init__()
        self.d, self.a_in, self.a_out = d, a_in, a_out
        w = torch.empty(d * a_out, d * a_in)
        nn.init.xavier_uniform_(w)
        blocks = torch.arange(d)
        row_blk = blocks.repeat_interleave(a_out)[:, None]
        col_blk = blocks.repeat_interleave(a_in)[None, :]
        self.register_buffer("diag_mask", (row_blk == col_blk).float())
        self.register_buffer("lower_mask", (row_blk > col_blk).float())
        w = w * (self.diag_mask + self.lower_mask)
        self.weight = nn.Parameter(w)
        self.log_g = nn.Parameter(torch.log(torch.rand(d * a_out) + 0.5))
        self.bias = nn.Parameter(
            torch.empty(d * a_out).uniform_(-1 / math.sqrt(d * a_in), 1 / math.sqrt(d * a_in))
        )

    def weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The weight-normalised matrix (d*a_out, d*a_in) and the log of its positive
        diagonal blocks (d, a_out, a_in)."""
        W = self.weight
        w = torch.exp(W) * self.diag_mask + W * self.lower_mask
        norm2 = (w**2).sum(dim=1, keepdim=True)
        w_n = torch.exp(self.log_g)[:, None] * w / norm2.sqrt()
        logw = (W + self.log_g[:, None] - 0.5 * torch.log(norm2)).view(
            self.d, self.a_out, self.d, self.a_in
        )
        idx = torch.arange(self.d, device=W.device)
        return w_n, logw[idx, :, idx, :]

    def _weights_key(self) -> tuple:
        """Identifies the current parameter values: in-place updates (optimiser steps,
        ``load_state_dict``) bump ``_version``; ``.to()`` / ``.cuda()`` change the storage."""
        ps = (self.weight, self.log_g)
        return tuple((p._version, p.data_ptr(), p.device, p.dtype) for p in ps)

    def forward(
        self, h: torch.Tensor, logdiag: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.training or torch.is_grad_enabled():
            w_n, logw = self.weights()
        else:  # inference: the normalised weights are constant, compute them once
            key = self._weights_key()
            cache = getattr(self, "_cache", None)
            if cache is None or cache[0] != key:
                cache = self._cache = (key, *self.weights())
            _, w_n, logw = cache
        out = torch.addmm(self.bias, h, w_n.T)
        if logdiag is None:  # first layer: a_in == 1
            new = logw[None, :, :, 0].expand(h.shape[0], -1, -1)
        else:
            new = torch.logsumexp(logw[None] + logdiag[:, :, None, :], dim=-1)
        return out, new


class BNAFFlow(nn.Module):
    """One B-NAF flow: ``layers`` masked layers (d -> d*a -> ... -> d), tanh in between."""

    def __init__(self, d: int, hidden_factor: int = 6, layers: int = 4):
        super().__init__()
        if layers < 2:
            raise ValueError("a B-NAF flow needs at least 2 layers")
        sizes = [1] + [hidden_factor] * (layers - 1) + [1]
        self.layers = nn.ModuleList(
            MaskedBlockLinear(d, a, b) for a, b in itertools.pairwise(sizes)
        )
        self.d = d

    def forward(self, xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """xi (N,d) -> y (N,d), per-dimension log |dy_i/dxi_i| (N,d)."""
        h, logdiag = xi, None
        for k, layer in enumerate(self.layers):
            h, logdiag = layer(h, logdiag)
            if k < len(self.layers) - 1:
                # log tanh'(h) = log(1 - tanh^2 h) = 2 (log 2 - h - softplus(-2h))
                ld = 2 * (math.log(2) - h - nn.functional.softplus(-2 * h))
                logdiag = logdiag + ld.view(h.shape[0], self.d, h.shape[1] // self.d)
                h = torch.tanh(h)
        return h, logdiag.view(h.shape[0], self.d)


class BNAF(nn.Module):
    """A density over xi (N,d): ``flows`` B-NAF flows composed in the same order."""

    def __init__(self, d: int, hidden_factor: int = 6, layers: int = 4, flows: int = 1):
        super().__init__()
        self.d = d
        self.flows = nn.ModuleList(BNAFFlow(d, hidden_factor, layers) for _ in range(flows))

    def transform(self, xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """xi (N,d) -> y (N,d), per-dimension log-derivatives summed over flows (N,d)."""
        total = torch.zeros_like(xi)
        y = xi
        for f in self.flows:
            y, ld = f(y)
            total = total + ld
        return y, total

    def log_prob_terms(self, xi: torch.Tensor) -> torch.Tensor:
        """Per-dimension conditional log-densities log p(xi_i | xi_<i) (N,d)."""
        y, ld = self.transform(xi)
        return -0.5 * (y**2 + _LOG_2PI) + ld

    def log_prob(self, xi: torch.Tensor, dims: int | None = None) -> torch.Tensor:
        """log p(xi_{1..dims}) (N,): the exact marginal of the first ``dims`` coordinates
        (all by default)."""
        terms = self.log_prob_terms(xi)
        return terms[:, : dims or self.d].sum(dim=1)
