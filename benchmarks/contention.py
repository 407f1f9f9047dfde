"""Training under CPU contention: steps/s of Algorithm 1's step with N torch threads,
alone and beside a competing 2-thread matmul job, each configuration in a fresh process
(so OpenMP settings take effect), all in one run.

    python benchmarks/contention.py --data data/babble [--seconds 20] [--quick] [OVERRIDE ...]

OVERRIDEs are Hydra overrides of the training config (``profile=smoke`` for a quick look).

Prints steps/s per (threads, OMP_WAIT_POLICY, competitor) and ratios to the uncontended
2-thread baseline measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from harness import NEIGHBOUR as _HOG  # the busy 2-thread neighbour, one definition

_CHILD = r"""
import sys, time, json, torch
from pipeline.compose import compose
from pipeline.data import shards as sh
from pipeline.kinematics.robot import load_robot
from pipeline.models.trainer import Trainer, build_nets
threads, seconds, data = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
torch.set_num_threads(threads)
cfg = compose(sys.argv[4:], {"paths.babble": data})
m = sh.read_manifest(data); robot = load_robot(cfg.robot)
q, x = sh.read_split(m, "train", limit=cfg.train.batch_size * cfg.train.d_batch_factor)
nets = build_nets(cfg, m.meta, x.mean(0), x.std(0) + 1e-6, robot.chain)
tr = Trainer(cfg, nets, robot.chain, torch.device("cpu"), total_steps=10**6)
q, x = torch.as_tensor(q), torch.as_tensor(x)
for _ in range(3): tr.step(q, x)
n, t0 = 0, time.perf_counter()
while time.perf_counter() - t0 < seconds:
    tr.step(q, x); n += 1
print(json.dumps({"steps_per_s": n / (time.perf_counter() - t0)}))
"""


def measure(
    threads: int, policy: str | None, hog: bool, seconds: float, data: str, overrides: list[str]
) -> float:
    """``policy``: None (libgomp's default), or ``VAR=value`` for the child's environment."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    if policy:
        k, v = policy.split("=", 1)
        env[k] = v
    competitor = subprocess.Popen([sys.executable, "-c", _HOG]) if hog else None
    try:
        time.sleep(1.0 if hog else 0)
        out = subprocess.run(
            [sys.executable, "-c", _CHILD, str(threads), str(seconds), data, *overrides],
            capture_output=True,
            text=True,
            env=env,
            check=True,
        )
        return json.loads(out.stdout.strip().splitlines()[-1])["steps_per_s"]
    finally:
        if competitor is not None:
            competitor.kill()
            competitor.wait()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="data/babble")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="2 threads with libgomp's default and the CLI's GOMP_SPINCOUNT only",
    )
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. profile=smoke")
    a = ap.parse_args()
    configs = [(2, None), (2, "OMP_WAIT_POLICY=PASSIVE"), (2, "GOMP_SPINCOUNT=10000"), (1, None)]
    if a.quick:
        configs = [configs[0], configs[2]]
    rows = []
    for hog in (False, True):
        for threads, policy in configs:
            rate = measure(threads, policy, hog, a.seconds, a.data, a.overrides)
            rows.append((threads, policy or "default", hog, rate))
            print(
                f"threads {threads} {policy or 'default':<24} competitor "
                f"{'yes' if hog else 'no ':<3} {rate:6.2f} steps/s",
                flush=True,
            )
    base = rows[0][3]
    print("ratio to 2 threads alone (default policy):")
    for threads, policy, hog, rate in rows:
        print(
            f"  threads {threads} {policy:<24} competitor {'yes' if hog else 'no '}: {rate / base:.2f}"
        )


if __name__ == "__main__":
    main()
