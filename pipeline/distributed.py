"""Data-parallel training under ``torchrun`` (DDP semantics: gloo on CPU, NCCL on GPUs).

``torchrun --nproc-per-node N --no-python pipeline train ...`` starts N processes with
``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` set; without them this is one process and
every function here is a no-op. Each rank streams its own shards; gradients are averaged
across ranks after every backward pass (what ``DistributedDataParallel`` does), so all
ranks hold the same weights; rank 0 alone writes the run directory and recordings.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.size > 1


def from_env() -> World:
    """The torchrun world from the environment (one process when unset)."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World()
    return World(int(os.environ["RANK"]), size, int(os.environ.get("LOCAL_RANK", "0")))


def init(world: World, device: torch.device) -> None:
    """Join the process group (gloo on CPU, NCCL on CUDA). A rank dies with its torchrun:
    killed by kill -9, torchrun cannot stop its ranks, which would otherwise spin orphaned
    in a collective (torchrun itself stops the others when one rank fails)."""
    import torch.distributed as dist

    from pipeline.lifetime import die_with_parent

    if world.active:
        die_with_parent()
    if world.active and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")


def shutdown(world: World) -> None:
    import torch.distributed as dist

    if world.active and dist.is_initialized():
        dist.destroy_process_group()


def average_gradients(world: World, params) -> None:
    """All-reduce and average the gradients of ``params`` (after ``backward``)."""
    if not world.active:
        return
    import torch.distributed as dist

    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= world.size
    i = 0
    for g in grads:
        g.copy_(flat[i : i + g.numel()].view_as(g))
        i += g.numel()


def broadcast_module(world: World, module: torch.nn.Module) -> None:
    """Give every rank rank 0's parameters and buffers."""
    if not world.active:
        return
    import torch.distributed as dist

    for t in [*module.parameters(), *module.buffers()]:
        dist.broadcast(t.data, src=0)


def barrier(world: World) -> None:
    if world.active:
        import torch.distributed as dist

        dist.barrier()
