"""Fully connected networks for the forward map F: q -> (x, z) and the inverse map
I: (x, z) -> q. ``residual=False`` is the paper's plain MLP (section IV-A-b: 6 and 9
layers of 500); ``residual=True`` adds skip connections and LayerNorm, which trains
deeper nets much faster on a CPU budget."""

from __future__ import annotations

import operator
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class ResidualBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.lin = nn.Linear(width, width)
        self.act = nn.SiLU()

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.lin(self.act(self.norm(h)))


class MLP(nn.Module):
    """(N, d_in) -> (N, d_out); ``layers`` counts the linear layers (>= 2)."""

    def __init__(self, d_in: int, d_out: int, width: int, layers: int, residual: bool = False):
        super().__init__()
        if layers < 2:
            raise ValueError("an MLP needs at least 2 layers")
        self.d_in, self.d_out = d_in, d_out
        if residual:
            mods: list[nn.Module] = [nn.Linear(d_in, width)]
            mods += [ResidualBlock(width) for _ in range(layers - 2)]
            mods += [nn.LayerNorm(width), nn.SiLU(), nn.Linear(width, d_out)]
        else:
            mods = [nn.Linear(d_in, width), nn.ReLU()]
            for _ in range(layers - 2):
                mods += [nn.Linear(width, width), nn.ReLU()]
            mods += [nn.Linear(width, d_out)]
        self.net = nn.Sequential(*mods)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.net(h)


def ensemble_forward(members: Sequence[MLP], h: torch.Tensor) -> torch.Tensor:
    """The outputs (N, M, d_out) of M MLPs of one structure on a shared input h (N, d_in),
    evaluated together: the first layer is one matmul over the members' concatenated
    weights, each later layer one batched matmul over their stacked weights. It is the
    members' own forward pass on their own parameters (nothing copied), in fewer graph
    operations than M separate passes: for M = 3, an exported query of 92 nodes runs 74."""
    layers = list(zip(*(m.net for m in members), strict=True))  # one structure
    first = layers[0]
    W, b = torch.cat([lin.weight for lin in first]), torch.cat([lin.bias for lin in first])
    width = W.shape[0] // len(members)  # a Python int: the batch stays dynamic in an export
    h = F.linear(h, W, b).view(-1, len(members), width).transpose(0, 1)  # (M, N, width)
    for mods in layers[1:]:
        h = _stacked(mods, h)
    return h.transpose(0, 1)


def _stacked(mods: Sequence[nn.Module], h: torch.Tensor) -> torch.Tensor:
    """One layer of every member at once: h (M, N, d) -> (M, N, d')."""
    head = mods[0]
    if isinstance(head, nn.Linear):
        W = torch.stack([m.weight for m in mods]).transpose(1, 2)  # (M, d, d')
        return torch.baddbmm(torch.stack([m.bias for m in mods])[:, None, :], h, W)
    if isinstance(head, nn.LayerNorm):
        g, b = (torch.stack([getattr(m, a) for m in mods])[:, None, :] for a in ("weight", "bias"))
        return F.layer_norm(h, head.normalized_shape, eps=head.eps) * g + b
    if isinstance(head, ResidualBlock):
        act = _stacked([m.act for m in mods], _stacked([m.norm for m in mods], h))
        return h + _stacked([m.lin for m in mods], act)
    if isinstance(head, nn.SiLU | nn.ReLU):
        return head(h)
    raise TypeError(f"ensemble_forward: no stacked form of {type(head).__name__}")


def weights_key(module: nn.Module) -> tuple:
    """Changes whenever a parameter or buffer of ``module`` is changed in place (its version
    counter: ``add_``, ``fill_``, ``load_state_dict``) or the module is moved or cast (the
    first parameter's storage and dtype): the key of caches derived from the weights
    (exported inference graphs). The tensor list is looked up once (walking the modules
    costs more than a single query); a module that replaces its tensor objects
    (``load_state_dict(assign=True)``) must clear it with :func:`forget_weights`."""
    tensors = module.__dict__.get("_key_tensors")
    if tensors is None:
        tensors = module.__dict__["_key_tensors"] = [*module.parameters(), *module.buffers()]
    if not tensors:
        return ()
    first = tensors[0]
    return (first.data_ptr(), first.dtype, *map(_VERSION, tensors))


_VERSION = operator.attrgetter("_version")


def forget_weights(module: nn.Module) -> None:
    """Drop the tensor list :func:`weights_key` keeps."""
    module.__dict__.pop("_key_tensors", None)
