"""Inverse models at equal CPU time: raw accuracy, diversity, LM convergence, cost.

    python benchmarks/inverse.py --data data/babble --seconds 420 --variants flow flow_raw
    python benchmarks/inverse.py --data data/babble --run runs/default --variants run

Each variant trains for the same wall-clock budget on the babbled (q, x) pairs (this
machine, ``--threads`` torch threads; run nothing else beside it), then on the same held-out
test poses draws k samples per pose and reports, by pinocchio FK: median / p95 position and
rotation error, the mean pairwise joint distance of the k samples, and the fraction of all
samples converged (1 mm, 0.01 rad) after 1/2/3/5/10 Levenberg-Marquardt iterations.

Variants: ``flow`` (pipeline.models.flow, equivariant coordinates), ``flow_raw`` (the same
flow, q1 not relative to the wrist azimuth), ``nsf`` (zuko's neural spline flow conditioned
on the raw encoding, IKFlow-style; needs ``pip install zuko``), ``run`` (the trained run's
``sample_inverse``: a flow, or I(x, z) for recipe=paper).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch


def train_for(model, loss_fn, data, seconds: float, batch: int, lr: float) -> int:
    """Adam with a cosine decay over the time budget; returns the steps taken."""
    q, x = data
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(0)
    t0, steps = time.perf_counter(), 0
    while (el := time.perf_counter() - t0) < seconds:
        for group in opt.param_groups:
            group["lr"] = lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * el / seconds)))
        i = torch.randint(len(q), (batch,), generator=g)
        loss = loss_fn(q[i], x[i], g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        steps += 1
    return steps


def variant(name: str, robot, data, args):
    """-> (sample(x (N,9) float32, z) -> q, steps); trains the variant if needed."""
    from dataclasses import replace

    from pipeline.compose import compose
    from pipeline.models import flow as FL
    from pipeline.models.feasibility import ArmGeometry, fit_normalisation

    x = data[1]
    if name in ("flow", "flow_raw"):
        geo = ArmGeometry.from_chain(robot.chain)
        mean, std = fit_normalisation(x[:100_000], geo)
        spec = replace(
            compose([]).train.flow,
            layers=args.layers,
            width=args.width,
            depth=args.depth,
            noise_max=0.02,
            equivariant=name == "flow",
        )
        f = FL.IKFlow(spec, geo, robot.lower, robot.upper, mean, std)
        steps = train_for(f, f.nll, data, args.seconds, args.batch, 1e-3)
        return f.eval().sample, steps
    if name == "nsf":
        import zuko

        mid = torch.as_tensor((robot.upper + robot.lower) / 2, dtype=torch.float32)
        half = torch.as_tensor((robot.upper - robot.lower) / 2, dtype=torch.float32)
        f = zuko.flows.NSF(robot.nq, 9, transforms=8, hidden_features=[256] * 3)

        def nll(qb, xb, g):
            u = (qb - mid) / half
            return -f(xb).log_prob(u + 0.01 * torch.randn(u.shape, generator=g)).mean()

        steps = train_for(f, nll, data, args.seconds, args.batch, 5e-4)

        def sample(xs, z):
            t = f(xs).transform.inv  # the base-to-data map, applied to our latents
            return torch.minimum(torch.maximum(t(z) * half + mid, mid - half), mid + half)

        return sample, steps
    if name == "run":
        from pipeline.models.api import ReachabilityModel

        m = ReachabilityModel.load(args.run, device="cpu")
        if m.flow is not None:
            return m.flow.sample, 0
        return (lambda xs, z: torch.as_tensor(m.sample_inverse(xs.numpy(), 1)[:, 0])), 0
    raise SystemExit(f"unknown variant {name!r}")


def report(name, sample, steps, robot, x, k, ik_cfg, seconds) -> dict:
    from pipeline import metrics
    from pipeline.ik.dls import Solver
    from pipeline.ik.lm import levenberg_marquardt

    n = len(x)
    xr = np.repeat(x, k, axis=0)
    z = torch.randn(n * k, robot.nq, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        sample(torch.as_tensor(xr[:k], dtype=torch.float32), z[:k])  # warm-up
        t = time.perf_counter()
        qs = sample(torch.as_tensor(xr, dtype=torch.float32), z).double().numpy()
        t_sample = time.perf_counter() - t
    pe, re = metrics.pose_errors(robot, qs, xr)
    div = metrics.diversity(qs.reshape(n, k, -1))["mean_pairwise_rad"]
    t = time.perf_counter()
    lm = levenberg_marquardt(Solver(robot), xr, qs, 10, ik_cfg.pos_tol, ik_cfg.rot_tol)
    t_lm = time.perf_counter() - t
    conv = {i: float(lm.converged_within(i).mean()) for i in (1, 2, 3, 5, 10)}
    return {
        "variant": name,
        "train_s": seconds,
        "steps": steps,
        "pos_mm_median": float(np.median(pe) * 1e3),
        "pos_mm_p95": float(np.percentile(pe, 95) * 1e3),
        "rot_deg_median": float(np.degrees(np.median(re))),
        "diversity_rad": div,
        "converged": conv,
        "sample_us": t_sample / len(xr) * 1e6,
        "lm10_us": t_lm / len(xr) * 1e6,
    }


def main() -> None:
    from pipeline.compose import compose
    from pipeline.data import shards as sh
    from pipeline.kinematics.robot import load_robot

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="data/babble")
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--variants", nargs="+", default=["flow", "flow_raw"])
    ap.add_argument("--seconds", type=float, default=420.0)
    ap.add_argument("--layers", type=int, default=12)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--k", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = compose([])
    robot = load_robot(cfg.robot)
    man = sh.read_manifest(Path(args.data))
    q_tr, x_tr = sh.read_split(man, "train")
    _, x_te = sh.read_split(man, "test", limit=args.poses)
    data = (torch.as_tensor(q_tr), torch.as_tensor(x_tr))
    rows = []
    for name in args.variants:
        sample, steps = variant(name, robot, data, args)
        secs = 0.0 if name == "run" else args.seconds
        rows.append(
            report(name, sample, steps, robot, x_te.astype(np.float64), args.k, cfg.ik, secs)
        )
        r = rows[-1]
        print(
            f"{name:<9} train {r['train_s']:.0f} s ({r['steps']} steps): raw {r['pos_mm_median']:.1f} mm "
            f"(p95 {r['pos_mm_p95']:.0f}) {r['rot_deg_median']:.1f} deg, diversity {r['diversity_rad']:.2f} rad, "
            "converged "
            + " ".join(f"{i}:{v:.3f}" for i, v in r["converged"].items())
            + f"; {r['sample_us']:.1f} us/sample, LM(10) {r['lm10_us']:.1f} us/sample",
            flush=True,
        )


if __name__ == "__main__":
    main()
