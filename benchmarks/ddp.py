"""Data-parallel training throughput: samples/s of `pipeline train` with 1 and with N
processes under torchrun (gloo on CPU, NCCL on GPUs), same data, same config, same run.

    python benchmarks/ddp.py --data data/babble [--nproc 2] [--steps 60] [overrides...]

Each configuration trains one epoch of ``--steps`` steps into a temporary run directory
(the feasibility classifier is switched off: it is trained once, on rank 0, and would
only add a constant). Prints samples/s per configuration and the speed-up. On one
2-core machine N processes share the same cores (threads per process = cores / N), so
the ratio measures the overhead of the gradient all-reduce, not a cluster's gain.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def run(nproc: int, data: str, steps: int, threads: int, overrides: list[str], tmp: Path) -> float:
    run_dir = tmp / f"run{nproc}"
    args = [
        "train",
        f"paths.babble={data}",
        f"paths.run={run_dir}",
        "train.epochs=1",
        f"train.steps_per_epoch={steps}",
        f"train.threads={threads}",
        "train.feasibility.enabled=false",
        f"paths.validation={tmp}/none.h5",
        *overrides,
    ]
    bindir = Path(sys.executable).parent
    cmd = (
        [str(bindir / "pipeline"), *args]
        if nproc == 1
        else [
            str(bindir / "torchrun"),
            "--standalone",
            "--nproc-per-node",
            str(nproc),
            "--no-python",
            str(bindir / "pipeline"),
            *args,
        ]
    )
    env = {**os.environ, "PIPELINE_PROGRESS": "0"}
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return json.loads((run_dir / "metrics.json").read_text())["train_samples_per_s"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="data/babble")
    ap.add_argument("--nproc", type=int, default=2)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 2)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        one = run(1, a.data, a.steps, a.cores, a.overrides, Path(tmp))
        many = run(a.nproc, a.data, a.steps, max(1, a.cores // a.nproc), a.overrides, Path(tmp))
    print(f"1 process : {one:10,.0f} samples/s ({a.cores} threads)")
    print(
        f"{a.nproc} processes: {many:10,.0f} samples/s ({max(1, a.cores // a.nproc)} threads each)"
    )
    print(f"ratio {a.nproc} / 1: {many / one:.3f}")


if __name__ == "__main__":
    main()
