"""Babble throughput: the whole stage (sampling, collision, FK, HDF5 writes, checksums,
manifest, progress) against the bare compute loop (sampling + collision check + FK, no
I/O), on the local process pool and on a Dask LocalCluster with as many workers, plus
each backend's per-unit overhead (no-op units), all in the same run.

    python benchmarks/babble.py [--n 2e6] [--shards 8] [--workers 2] [--no-dask]

Prints rates and ratios (stage / bare target >= 0.9; dask / local near 1 for big units).
"""

from __future__ import annotations

import argparse
import tempfile
import time

from pipeline.compose import compose
from pipeline.counts import parse_count
from pipeline.data.shards import shard_sizes
from pipeline.parallel import open_backend, report, run_units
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


def noop_unit(index: int) -> int:
    return index


def overhead_ms(cfg, workers: int, units: int = 400) -> float:
    """Wall time per no-op unit, pool start-up excluded (ms)."""
    with open_backend(cfg.parallel, workers) as backend:
        list(run_units(noop_unit, [(i,) for i in range(8)], backend))  # warm the workers
        t = time.perf_counter()
        list(run_units(noop_unit, [(i,) for i in range(units)], backend))
        return (time.perf_counter() - t) / units * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", default="2e6")
    ap.add_argument("--shards", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-dask", action="store_true")
    a = ap.parse_args()
    n = parse_count(a.n)
    backends = ["local"] + ([] if a.no_dask else ["dask"])
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in backends:
            cfg = compose(
                [f"parallel.backend={kind}", f"parallel.local_workers={a.workers}"],
                {
                    "babble.n": n,
                    "babble.shards": a.shards,
                    "babble.workers": a.workers,
                    "paths.babble": f"{tmp}/{kind}",
                },
            )
            units = [(cfg, i, k) for i, k in enumerate(shard_sizes(n, a.shards))]
            with open_backend(cfg.parallel, a.workers) as backend:
                t = time.perf_counter()
                total = sum(r for _, r in run_units(bare_unit, units, backend))
                bare = total / (time.perf_counter() - t)
            t = time.perf_counter()
            babble.run(cfg)
            stage = n / (time.perf_counter() - t)
            rows[kind] = (bare, stage, overhead_ms(cfg, a.workers))
    print()
    for kind, (bare, stage, ov) in rows.items():
        print(
            f"{kind:>5}: bare loop {bare:>10,.0f} samples/s | stage {stage:>10,.0f} samples/s | "
            f"stage/bare {stage / bare:.3f} | per-unit overhead {ov:.2f} ms"
        )
    if "dask" in rows:
        print(f"dask / local stage throughput: {rows['dask'][1] / rows['local'][1]:.3f}")
    print(
        f"projected 1e8 samples (local): {1e8 / rows['local'][1] / 60:.1f} min ({a.workers} workers)"
    )


if __name__ == "__main__":
    main()
