"""Fully connected networks for the forward map F: q -> (x, z) and the inverse map
I: (x, z) -> q. ``residual=False`` is the paper's plain MLP (section IV-A-b: 6 and 9
layers of 500); ``residual=True`` adds skip connections and LayerNorm, which trains
deeper nets much faster on a CPU budget."""

from __future__ import annotations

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
    return ensemble_stacked(members, h).transpose(0, 1)


def ensemble_stacked(members: Sequence[MLP], h: torch.Tensor) -> torch.Tensor:
    """:func:`ensemble_forward`'s outputs members first: (M, N, d_out) (a reduction over
    the members needs no transpose)."""
    layers = list(zip(*(m.net for m in members), strict=True))  # one structure
    first = layers[0]
    W, b = torch.cat([lin.weight for lin in first]), torch.cat([lin.bias for lin in first])
    width = W.shape[0] // len(members)  # a Python int: the batch stays dynamic in an export
    h = F.linear(h, W, b).view(-1, len(members), width).transpose(0, 1)  # (M, N, width)
    for mods in layers[1:]:
        h = _stacked(mods, h)
    return h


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


class PackedWeights:
    """A module's parameters and buffers moved into one flat tensor per (dtype, device),
    each becoming a view of it (same values, same names; a parameter stays a Parameter).
    Views share their base's version counter, so :meth:`key` reads one counter per flat
    tensor where reading each of the flow's 160 would cost a share of a one-pose solve()
    (benchmarks/query_ab.py). The key changes whenever a tensor is changed in place (``add_``,
    ``fill_``, ``load_state_dict``, an optimiser step) or the module is moved, cast or given
    new tensor objects (``load_state_dict(assign=True)``): then it packs again. It keys the
    caches derived from the weights (exported inference graphs)."""

    def __init__(self, module: nn.Module):
        self.module = module
        self._pack()

    def _slots(self) -> list[tuple[dict, str, torch.Tensor]]:
        """(the owning module's parameter or buffer dict, name, tensor) of every tensor."""
        out = []
        for mod in self.module.modules():
            for table in (mod._parameters, mod._buffers):
                out += [(table, name, t) for name, t in table.items() if t is not None]
        return out

    def _pack(self) -> None:
        slots = self._slots()
        groups: dict[tuple, dict[int, torch.Tensor]] = {}
        for _, _, t in slots:  # each tensor once (a shared one stays shared)
            groups.setdefault((t.dtype, t.device), {})[id(t)] = t
        views: dict[int, torch.Tensor] = {}
        self._flats = []
        # ordinary tensors even when called under inference_mode (load_state_dict later)
        with torch.inference_mode(False), torch.no_grad():
            for ts in groups.values():
                flat = torch.cat([t.detach().reshape(-1) for t in ts.values()])
                self._flats.append(flat)
                offset = 0
                for i, t in ts.items():
                    views[i] = flat[offset : offset + t.numel()].view(t.shape)
                    offset += t.numel()
            for table, name, t in slots:
                v = views[id(t)]
                table[name] = nn.Parameter(v, t.requires_grad) if isinstance(t, nn.Parameter) else v
        # per flat tensor, the slot of its first tensor (watched for replacement)
        firsts: dict[tuple, tuple] = {}
        for table, name, t in slots:
            firsts.setdefault((t.dtype, t.device), (table, name, table[name]))
        self._firsts = [(table, name, t, t.data_ptr()) for table, name, t in firsts.values()]

    def key(self) -> tuple:
        """A key that changes with the weights (packing again first where the tensors were
        replaced)."""
        if not self._intact():
            self._pack()
        return tuple((f.data_ptr(), f.dtype, f._version) for f in self._flats)

    def _intact(self) -> bool:
        """Each flat tensor's first view is still in place: a move or cast replaces the
        data of every tensor of a dtype, ``load_state_dict(assign=True)`` every tensor, so
        one per flat tensor is checked."""
        return all(
            table.get(name) is t and t.data_ptr() == ptr for table, name, t, ptr in self._firsts
        )
