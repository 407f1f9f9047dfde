"""Stage ``train-feasibility``: the feasibility classifier behind ``feasible()``, fitted on
the IK-labelled poses (``paths.labels``) within the reach bound; writes ``<run>/feasibility.pt``
(:data:`pipeline.models.checkpoint.PARTS`). It reads ``train.feasibility`` and
``train.seed`` only (and ``train.feasibility.babbled_poses`` poses of the babbled shards,
where its threshold's recall must hold too), so a change to the flow or to F/I/D does not
retrain it. With
``train.feasibility.enabled=false`` (the paper's recipe) the file records that the
classifier is off, and ``feasible()`` is the density rule.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from pipeline.config import Config
from pipeline.errors import PipelineError
from pipeline.progress import Progress
from pipeline.rundir import write_part


def run(cfg: Config) -> dict | None:
    """Fit (or record as disabled) and write ``<run>/feasibility.pt``, holding the run's lock."""
    return write_part(cfg, "feasibility", fit_part)


def babbled_poses(cfg: Config) -> np.ndarray | None:
    """The first ``train.feasibility.babbled_poses`` poses (M,9) of the babbled training
    split (feasible by construction), or None when that is 0. The flow trains on these
    rows, the classifier never does; evaluate's test-split recall stays on other rows."""
    n = cfg.train.feasibility.babbled_poses
    if n == 0:
        return None
    from pipeline.data import shards as sh
    from pipeline.training_data import open_data

    return sh.read_split(open_data(cfg, verify=False), "train", limit=n)[1]


def fit_part(cfg: Config, robot) -> dict | None:
    """Fit the feasibility classifier on ``paths.labels`` (poses within the reach bound);
    returns its blob, or None when ``train.feasibility.enabled`` is false."""
    from pipeline.data.validation import read_labelled
    from pipeline.models import feasibility as F
    from pipeline.regions import beyond_reach

    fc = cfg.train.feasibility
    if not fc.enabled:
        return None
    path = Path(cfg.paths.labels)
    if not path.is_file():
        raise PipelineError(
            f"{path}: no training labels for the feasibility classifier (run "
            "`pipeline validate-negatives --set labels`, or train.feasibility.enabled=false)"
        )
    v = read_labelled(path, robot.nq, robot=cfg.robot.name)
    keep = ~beyond_reach(v["x"], robot.chain)
    x, y = v["x"][keep], v["label"][keep]
    if len(x) < 20 or y.min() == y.max():
        raise PipelineError(
            f"{path}: needs both feasible and infeasible poses within reach ({len(x)} there)"
        )
    geo = F.ArmGeometry.from_chain(robot.chain)
    with Progress(fc.steps, "train feasibility", unit="steps") as bar:

        def step(i: int, loss: float) -> None:
            bar.postfix = f"BCE {loss:.3f}"
            bar.advance(1)

        net, rep = F.fit(
            x, y, geo, fc, seed=cfg.train.seed, on_step=step, x_babbled=babbled_poses(cfg)
        )
    babbled = (
        f"; {rep.babbled_n:,} babbled poses: recall {rep.babbled_recall:.4f} (thresholds: "
        f"labels' {rep.labels_threshold:.3f}, babbled poses' {rep.babbled_threshold:.3f})"
        if rep.babbled_n
        else ""
    )
    print(
        f"feasibility: {rep.train_n:,} labelled poses within reach ({100 * y.mean():.1f}% feasible), "
        f"{rep.steps} steps in {rep.seconds:.0f} s; held-out {rep.calib_n:,}: TPR {rep.calib_tpr:.4f} "
        f"TNR {rep.calib_tnr:.4f} at threshold {rep.threshold:.3f}{babbled}",
        file=sys.stdout,
        flush=True,
    )
    if rep.verify_above > rep.threshold:
        print(verify_line(cfg.robot.name, rep, fc.max_false_yes), file=sys.stderr, flush=True)
    return F.to_blob(net, rep)


def verify_line(robot: str, rep, max_false_yes: float) -> str:
    """The one line saying that feasible() will verify its least sure yes answers."""
    above = "every yes answer" if np.isinf(rep.verify_above) else f"logit < {rep.verify_above:.3f}"
    return (
        f"robot {robot!r}: {rep.calib_false_yes:.1%} of the classifier's held-out yes answers "
        f"are wrong (over train.feasibility.max_false_yes {max_false_yes:.1%}): feasible() "
        f"verifies its yes answers by solve(k=1) where {above} "
        f"({rep.calib_verified:.1%} of the held-out poses)"
    )
