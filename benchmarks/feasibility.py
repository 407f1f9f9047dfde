"""Feasibility classifier variants at equal settings, on the same labels and held-out sets.

    python benchmarks/feasibility.py [OVERRIDE ...] --labels data/labels.h5 \
        --eval data/validation_near.h5 data/validation.h5 [--variants default raw small] \
        [--label-n 90000,180000]

Each variant trains on the within-reach poses of the first ``--label-n`` rows of
``--labels`` (every row by default) and sets its threshold by the stage's rule
(:func:`pipeline.models.feasibility.fit`): ``min_tpr`` recall on its own held-out 10% and
on ``train.feasibility.babbled_poses`` babbled poses of ``paths.babble`` (``--no-babbled``:
the labels alone). It is scored on every ``--eval`` file: TPR, TNR, TNR within the reach
bound (the hard negatives), then the same at the labels' threshold alone and at the
babbled poses' threshold alone (which of the two binds), training seconds and batched
cost per pose, in one table. Variants: ``name=features:members:width:layers:steps`` or a
preset below (``default``: the config's). OVERRIDEs are Hydra overrides (``robot=tiago``),
given first (an option that takes several values would take them as its own).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

PRESETS = {
    "raw": "raw:3:64:4:8000",
    "small": "canonical:1:64:4:3000",
    "wide": "canonical:3:128:4:8000",
}


def main() -> None:
    from pipeline.compose import compose
    from pipeline.data.validation import read_labelled
    from pipeline.kinematics.robot import load_robot
    from pipeline.models import feasibility as F
    from pipeline.regions import beyond_reach
    from pipeline.stages.train_feasibility import babbled_poses

    ap = argparse.ArgumentParser()
    ap.add_argument("--labels", nargs="+", required=True)
    ap.add_argument("--eval", nargs="+", required=True)
    ap.add_argument("--variants", nargs="+", default=["default", "raw"])
    ap.add_argument(
        "--label-n", default="0", help="comma-separated: fit on the first N label rows (0: all)"
    )
    ap.add_argument("--min-tpr", type=float, default=None, help="default: the config's")
    ap.add_argument("--no-babbled", action="store_true", help="threshold on the labels alone")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=tiago")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cfg = compose(a.overrides)
    fc = cfg.train.feasibility
    presets = {**PRESETS, "default": f"canonical:{fc.members}:{fc.width}:{fc.layers}:{fc.steps}"}
    robot = load_robot(cfg.robot)
    geo = F.ArmGeometry.from_chain(robot.chain)
    sets = [read_labelled(p, robot.nq, robot=cfg.robot.name) for p in a.labels]
    x_all = np.concatenate([s["x"] for s in sets])
    y_all = np.concatenate([s["label"] for s in sets])
    evals = [(p, read_labelled(p, robot.nq, robot=cfg.robot.name)) for p in a.eval]
    xb = None if a.no_babbled else babbled_poses(cfg)
    print(
        f"{cfg.robot.name}: {len(x_all):,} labels, {0 if xb is None else len(xb):,} babbled poses"
    )
    for n in (int(float(v)) for v in a.label_n.split(",")):
        x, y = (x_all[:n], y_all[:n]) if n else (x_all, y_all)
        keep = ~beyond_reach(x, robot.chain)
        x, y = x[keep], y[keep]
        print(f"{len(x):,} labelled poses within reach ({100 * y.mean():.1f}% feasible)")
        for v in a.variants:
            name, spec = v.split("=", 1) if "=" in v else (v, presets[v])
            fs = _spec(fc, spec, a.min_tpr)
            net, rep = F.fit(x, y, geo, fs, seed=0, features=spec.split(":")[0], x_babbled=xb)
            cells = [_scores(net, rep, v_, robot.chain, xb is not None) for _, v_ in evals]
            us = _us_per_pose(net, evals[0][1]["x"])
            print(
                f"| {name} ({spec}) | "
                + " | ".join(cells)
                + f" | {rep.seconds:.0f} s | {us:.1f} us |",
                flush=True,
            )
    print(
        "columns: per eval file TPR / TNR (TNR within the reach bound) at the rule's threshold, "
        "then TPR / TNR at the labels' and the babbled poses' thresholds alone; training s; us/pose"
    )


def _spec(fc, spec: str, min_tpr: float | None):
    """The config's ``train.feasibility`` with a variant's ``features:members:width:layers:steps``."""
    from dataclasses import replace

    _, members, width, layers, steps = spec.split(":")
    return replace(
        fc,
        members=int(members),
        width=int(width),
        layers=int(layers),
        steps=int(steps),
        min_tpr=fc.min_tpr if min_tpr is None else min_tpr,
    )


def _scores(net, rep, labelled: dict, chain, babbled: bool) -> str:
    """One eval file's cell: TPR / TNR (TNR within the bound) at the rule's threshold, then
    [TPR / TNR at the labels' threshold alone; at the babbled poses' alone]."""
    from pipeline.metrics import rates
    from pipeline.regions import beyond_reach

    with torch.no_grad():
        logit = net.logit(torch.as_tensor(labelled["x"], dtype=torch.float32)).numpy()
    lab = labelled["label"].astype(bool)
    near = ~beyond_reach(labelled["x"], chain)
    at = lambda t: "{TPR:.4f} / {TNR:.4f}".format(**rates(logit >= t, lab))  # noqa: E731
    within = rates(logit[near] >= rep.threshold, lab[near])["TNR"]
    alone = [rep.labels_threshold] + ([rep.babbled_threshold] if babbled else [])
    return f"{at(rep.threshold)} ({within:.3f}) [" + "; ".join(map(at, alone)) + "]"


def _us_per_pose(net, x: np.ndarray) -> float:
    """Batched cost of ``net.logit`` on 4,096 poses, us per pose."""
    xq = torch.as_tensor(np.resize(x, (4096, 9)), dtype=torch.float32)
    with torch.no_grad():
        net.logit(xq)
        t = time.perf_counter()
        for _ in range(10):
            net.logit(xq)
    return (time.perf_counter() - t) / 10 / 4096 * 1e6


if __name__ == "__main__":
    main()
