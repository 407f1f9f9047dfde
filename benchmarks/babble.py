"""Babble throughput: the whole stage (sampling, collision, FK, HDF5 writes, checksums,
manifest, progress) against the bare compute loop (sampling + collision check + FK, no
I/O) on the same machine, in the same run, with the same worker processes.

    python benchmarks/babble.py [--n 2e6] [--shards 8] [--workers 2]

Prints both rates and their ratio (target >= 0.9).
"""

from __future__ import annotations

import argparse
import tempfile
import time

from pipeline.cli import compose
from pipeline.config import parse_count
from pipeline.data.shards import shard_sizes
from pipeline.parallel import report, run_units
from pipeline.stages import babble


def bare_unit(cfg, index: int, n: int) -> int:
    """Same kernels as babble.make_shard, results thrown away."""
    robot, checker = babble._robot_and_checker(cfg)
    rng = babble.shard_rng(cfg.babble.seed, index)
    done = 0
    while done < n:
        q, _x, _ = babble.sample_block(robot, checker, rng, cfg.babble.block, n - done)
        done += len(q)
        report(len(q))
    return done


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", default="2e6")
    ap.add_argument("--shards", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    n = parse_count(a.n)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([], {"babble.n": n, "babble.shards": a.shards,
                           "babble.workers": a.workers, "paths.babble": f"{tmp}/b"})  # fmt: skip
        t = time.perf_counter()
        units = [(cfg, i, k) for i, k in enumerate(shard_sizes(n, a.shards))]
        total = sum(r for _, r in run_units(bare_unit, units, a.workers))
        bare = total / (time.perf_counter() - t)
        t = time.perf_counter()
        babble.run(cfg)
        stage = n / (time.perf_counter() - t)
    print(f"\nbare loop (sample + collision + FK, no I/O): {bare:>10,.0f} samples/s")
    print(f"babble stage (everything):                  {stage:>10,.0f} samples/s")
    print(f"ratio stage / bare:                         {stage / bare:>10.3f}")
    print(f"projected 1e8 samples: {1e8 / stage / 60:.1f} min   ({a.workers} workers)")


if __name__ == "__main__":
    main()
