"""Stage ``train-flow``: the flow p(q | x) behind ``sample_inverse()`` and ``solve()``,
fitted on the babbled (q, x) pairs streamed from the shards; writes ``<run>/flow.pt``
(:data:`pipeline.models.checkpoint.PARTS`). It reads ``train.flow``, ``train.seed``,
``train.eval_samples`` (the poses its feature normalisation is fitted on) and
``train.device`` only, so a change to the classifier or to F/I/D does not retrain it.
With ``train.flow.enabled=false`` (the paper's recipe) the file records that the flow is
off, and solve() draws from I(x, z).
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from pipeline.config import Config
from pipeline.data import shards as sh
from pipeline.models.trainer import Prefetch, pick_device
from pipeline.progress import Progress
from pipeline.rundir import write_part
from pipeline.training_data import cycle, open_data


def run(cfg: Config) -> dict | None:
    """Fit (or record as disabled) and write ``<run>/flow.pt``, holding the run's lock."""
    return write_part(cfg, "flow", fit_part)


def fit_part(cfg: Config, robot) -> dict | None:
    """The flow's blob on this machine's device, or None when ``train.flow.enabled`` is
    false; the shards are checked first."""
    if not cfg.train.flow.enabled:
        return None
    manifest = open_data(cfg)
    x_norm = sh.read_split(manifest, "train", limit=cfg.train.eval_samples)[1]
    return train_flow(cfg, robot, manifest, x_norm, pick_device(cfg.train.device))


def train_flow(cfg: Config, robot, manifest: sh.Manifest, x_norm: np.ndarray, device) -> dict:
    """Fit the flow p(q | x) on the babbled pairs (streamed from the shards; feature
    normalisation from ``x_norm``); returns its blob."""
    from pipeline.models import flow as FL
    from pipeline.models.feasibility import ArmGeometry, fit_normalisation

    fc = cfg.train.flow
    geo = ArmGeometry.from_chain(robot.chain)
    spec = FL.resolved_spec(fc, robot.chain)
    if fc.equivariant and not spec.equivariant:
        print(
            f"flow: joint 1 of {robot.name} does not turn about the base z axis: q1 is "
            "modelled in plain coordinates, not relative to the wrist azimuth",
            flush=True,
        )
    if robot.nq <= 6:
        print(
            f"flow: {robot.name} has no redundant joint ({robot.nq}): p(q | x) is a few "
            "discrete IK branches, which the flow fits loosely; solve() draws "
            f"{FL.candidates_per_round(robot.nq)} candidates per round, not "
            f"{FL.candidates_per_round(7)}",
            flush=True,
        )
    mean, std = fit_normalisation(torch.as_tensor(x_norm, dtype=torch.float32), geo)
    flow = FL.IKFlow(spec, geo, robot.lower, robot.upper, mean, std).to(device)
    rng = np.random.default_rng([cfg.train.seed, 7919])
    batches = cycle(manifest, fc.batch, rng, fc.steps)
    with Progress(fc.steps, "train flow p(q|x)", unit="steps") as bar:

        def step(i: int, loss: float) -> None:
            bar.postfix = f"NLL {loss:.2f}"
            bar.advance(1)

        rep = FL.fit(flow, Prefetch(batches), cfg.train.seed, step)
    print(
        f"flow: {rep['steps']} steps of {fc.batch} in {rep['seconds']:.0f} s, NLL {rep['nll']:.2f}",
        file=sys.stdout,
        flush=True,
    )
    return FL.to_blob(flow.cpu(), rep)
