"""Training throughput: the full step (batches streamed from the shards through the
prefetch thread, host-to-device copy, Algorithm 1's two optimiser steps) against the
model step alone on tensors already in memory, same run, same nets.

    python benchmarks/train.py --data data/babble [--steps 60] [overrides...]

Prints samples/s of both and the ratio (target >= 0.9: data loading is not the bottleneck).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pipeline.compose import compose
from pipeline.data import shards as sh
from pipeline.kinematics.robot import load_robot
from pipeline.models.trainer import Prefetch, Trainer, build_nets, pick_device


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="data/babble")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()
    cfg = compose(a.overrides, {"paths.babble": a.data})
    t = cfg.train
    device = pick_device(t.device)
    torch.set_num_threads(t.threads)
    m = sh.read_manifest(cfg.paths.babble)
    robot = load_robot(cfg.robot)
    q, x = sh.read_split(m, "train", limit=20000)
    nets = build_nets(cfg, m.meta, x.mean(0), x.std(0) + 1e-6, robot.chain)
    tr = Trainer(cfg, nets, robot.chain, device, total_steps=10 * a.steps)
    rows = t.batch_size * t.d_batch_factor
    f32 = lambda v: torch.as_tensor(v, dtype=torch.float32, device=device)  # noqa: E731
    qm, xm = f32(q[:rows]), f32(x[:rows])
    for _ in range(3):  # warm-up
        tr.step(qm, xm)

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    sync()
    t0 = time.perf_counter()
    for _ in range(a.steps):
        tr.step(qm, xm)
    sync()
    alone = a.steps * t.batch_size / (time.perf_counter() - t0)
    rng = np.random.default_rng(0)
    it = iter(Prefetch(sh.iter_batches(m, "train", rows, rng)))
    next(it)
    t0 = time.perf_counter()
    for _ in range(a.steps):
        qb, xb = next(it)
        tr.step(f32(qb), f32(xb))
    sync()
    full = a.steps * t.batch_size / (time.perf_counter() - t0)
    print(f"device {device}, batch {t.batch_size} (D: {rows}), recipe {t.recipe}")
    print(f"model step alone (in-memory tensors): {alone:>10,.0f} samples/s")
    print(f"full step (shards -> prefetch -> step): {full:>8,.0f} samples/s")
    print(f"ratio full / alone:                     {full / alone:>8.3f}")


if __name__ == "__main__":
    main()
