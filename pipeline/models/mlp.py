"""Fully connected networks for the forward map F: q -> (x, z) and the inverse map
I: (x, z) -> q. ``residual=False`` is the paper's plain MLP (section IV-A-b: 6 and 9
layers of 500); ``residual=True`` adds skip connections and LayerNorm, which trains
deeper nets much faster on a CPU budget."""

from __future__ import annotations

import operator

import torch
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
