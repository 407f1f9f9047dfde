"""Feasibility classifier variants at equal settings, on the same labels and held-out sets.

    python benchmarks/feasibility.py --labels data/labels.h5 \
        --eval data/validation_near.h5 data/validation.h5 [--variants default raw small]

Each variant trains on the within-reach poses of ``--labels`` (its threshold set on its
own held-out 10%) and is scored on every ``--eval`` file: TPR, TNR, TNR within the reach
bound (the hard negatives), training seconds and batched cost per pose, in one table.
Variants: ``name=features:members:width:layers:steps`` or a preset name below.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

PRESETS = {
    "default": "canonical:3:128:4:8000",
    "raw": "raw:3:128:4:8000",
    "small": "canonical:1:128:4:3000",
    "wide": "canonical:2:256:4:3000",
}


def main() -> None:
    from dataclasses import replace

    from pipeline.compose import compose
    from pipeline.data.validation import read_labelled
    from pipeline.kinematics.robot import load_robot
    from pipeline.models import feasibility as F
    from pipeline.regions import beyond_reach

    ap = argparse.ArgumentParser()
    ap.add_argument("--labels", nargs="+", required=True)
    ap.add_argument("--eval", nargs="+", required=True)
    ap.add_argument("--variants", nargs="+", default=["default", "raw"])
    ap.add_argument("--min-tpr", type=float, default=0.99)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    robot = load_robot(compose([]).robot)
    geo = F.ArmGeometry.from_chain(robot.chain)
    sets = [read_labelled(p, robot.nq) for p in a.labels]
    x = np.concatenate([s["x"] for s in sets])
    y = np.concatenate([s["label"] for s in sets])
    keep = ~beyond_reach(x, robot.chain)
    x, y = x[keep], y[keep]
    evals = [(p, read_labelled(p, robot.nq)) for p in a.eval]
    print(f"{len(x):,} labelled poses within reach ({100 * y.mean():.1f}% feasible)")
    for v in a.variants:
        name, spec = v.split("=", 1) if "=" in v else (v, PRESETS[v])
        feats, members, width, layers, steps = spec.split(":")
        fs = replace(
            compose([]).train.feasibility,
            members=int(members),
            width=int(width),
            layers=int(layers),
            steps=int(steps),
            min_tpr=a.min_tpr,
        )
        net, rep = F.fit(x, y, geo, fs, seed=0, features=feats)
        cells = []
        for _path, v_ in evals:
            with torch.no_grad():
                logit = net.logit(torch.as_tensor(v_["x"], dtype=torch.float32))
                pred = (logit >= net.threshold).numpy()  # the classifier's decision rule
            lab = v_["label"].astype(bool)
            far = beyond_reach(v_["x"], robot.chain)
            cells.append(
                f"{pred[lab].mean():.3f} / {(~pred[~lab]).mean():.3f} "
                f"({(~pred[~lab & ~far]).mean():.3f})"
            )
        xb = torch.as_tensor(np.resize(evals[0][1]["x"], (4096, 9)), dtype=torch.float32)
        with torch.no_grad():
            net.logit(xb)
            t = time.perf_counter()
            for _ in range(10):
                net.logit(xb)
        us = (time.perf_counter() - t) / 10 / 4096 * 1e6
        print(
            f"| {name} ({spec}) | " + " | ".join(cells) + f" | {rep.seconds:.0f} s | {us:.1f} us |",
            flush=True,
        )
    print("columns: per eval file TPR / TNR (TNR within the reach bound); training s; us/pose")


if __name__ == "__main__":
    main()
