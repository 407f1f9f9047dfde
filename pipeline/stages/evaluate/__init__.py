"""Stage ``evaluate``: the paper's numbers and figures, against the numerical baseline.

Writes ``<run>/eval/metrics.json``, ``roc.json`` (for ``dvc plots``), PNG figures
(paper Figs. 2-5, error histograms, ROC) and ``poses.rrd`` (targets with the robot drawn in
each diverse solution), and prints a summary table. One module per section:
:mod:`.feasibility` (1), :mod:`.inverse` (2), :mod:`.redundancy` (3), :mod:`.timing` (4),
:mod:`.figures` (5, and the recording), :mod:`.report` (metrics.json, roc.json, the table);
:func:`run` calls them in order, on one random stream (``evaluate.seed``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from pipeline.config import Config
from pipeline.data.staging import output_lock, require_model, staged
from pipeline.errors import PipelineError
from pipeline.stages.evaluate import scene as scene_mod
from pipeline.stages.evaluate.feasibility import feasibility_section
from pipeline.stages.evaluate.figures import figures_section, read_curves
from pipeline.stages.evaluate.inverse import inverse_section
from pipeline.stages.evaluate.redundancy import redundancy
from pipeline.stages.evaluate.report import print_summary, write_report
from pipeline.stages.evaluate.timing import query_cost, timing


def run(cfg: Config) -> dict:
    """The stage, holding its output's lock (``<output>.lock``) throughout: a second
    evaluate into the same output is refused in one line before it deletes or writes
    anything."""
    with output_lock(require_model(Path(cfg.paths.run)) / "eval", "evaluate"):
        return _run(cfg)


def _run(cfg: Config) -> dict:
    import torch

    from pipeline.data import shards as sh
    from pipeline.ik.dls import IKOptions, Solver
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.models.api import ReachabilityModel

    e = cfg.evaluate
    run_dir = Path(cfg.paths.run)
    model = ReachabilityModel.load(run_dir, device="cpu", robot=cfg.robot.name)
    read_curves(run_dir)  # a damaged curves.json: one line now, not after the work
    in_scene = scene_mod.load(cfg) if e.scene is not None else None  # likewise the scene
    manifest = sh.read_manifest(Path(cfg.paths.babble))
    if manifest.meta.get("robot") != model.robot_name:
        raise PipelineError(
            f"{cfg.paths.babble}: shards are for robot {manifest.meta.get('robot')!r}, model is {model.robot_name!r}"
        )
    sh.verify_manifest(manifest)
    torch.set_num_threads(cfg.train.threads)
    robot = model.robot
    with staged(run_dir / "eval") as out_dir:
        rng = np.random.default_rng(e.seed)
        res: dict = {"robot": model.robot_name, "rho_x": model.rho_x, "rho_c": model.rho_c}

        # 1) feasibility on every labelled set, beside the density rule, a sphere and TRAC-IK
        chk = SelfCollisionChecker(robot, convex_hulls=False)
        _, x_te = sh.read_split(manifest, "test", limit=max(e.inverse_poses, e.test_poses))
        x_te = x_te.astype(np.float64)
        feas, _ = feasibility_section(cfg, model, robot, chk, rng, x_te)
        res["feasibility"] = feas

        # 2) inverse mapping by true FK, then refinement vs random seeds
        inv, errs = inverse_section(cfg, model, robot, chk, x_te[: e.inverse_poses], rng)
        res["inverse"] = inv
        conv = inv["converged_fraction"]

        # 3) redundancy: k raw samples, their convergence, coverage of multi-start IK's
        #    solutions, and solve() against TRAC-IK, same poses, same run
        solver = Solver(robot)
        opts = IKOptions.from_config(cfg.ik, max_iters=e.ik_iters)
        red, shown = redundancy(cfg, model, robot, solver, x_te, chk, rng)
        res["redundancy"] = red
        conv["flow_samples"] = red["samples"]["converged_fraction"]
        res["diversity"] = {
            "model": red["samples"]["diversity"],
            "k": e.k,
            "numerical_ik": red["coverage"]["numerical_ik_diversity"],
        }

        # 4) timing on this device: one query at a time, then medians of repeated batched
        #    runs against multi-start IK
        res["query_cost"] = query_cost(feas["timing"])
        res["query_cost"]["solve"] = red["solve"]
        res["timing"] = timing(model, solver, robot, x_te, opts, e, chk, rng)

        # 5) figures, 6) the k solutions per target in rerun
        res["fig4"] = figures_section(
            cfg,
            out_dir,
            model,
            robot,
            x_te,
            errs,
            feas,
            conv,
            shown,
            rng,
            None if in_scene is None else in_scene[0],
        )

        # 6) in a scene: feasible(x, scene=) and solve() on poses labelled in it
        if in_scene is not None:
            res["scene"] = scene_mod.scene_section(cfg, model, in_scene)
        write_report(out_dir, res)
    print_summary(res, sys.stdout)
    return res
