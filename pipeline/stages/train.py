"""Command ``pipeline train``: the three models of a run in one command, then its ONNX
graphs. The DAG runs the same steps as four stages, each reading only its own settings:
``train-feasibility`` (the classifier), ``train-flow`` (p(q | x)), ``train-nets`` (F, I, D:
Algorithm 1) and ``export``.

The classifier and the flow are fitted first into ``<run>.parts.incomplete/`` and move
into the run only after F, I, D are published, so a failed or killed retrain leaves the
previous run whole. ``--resume`` keeps a part already fitted (in that folder, or in the
run being continued) and continues F, I, D from the last epoch. Under ``torchrun`` rank 0
fits the parts while the other ranks wait, then every rank trains F, I, D.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from pipeline.config import Config
from pipeline.data.staging import STAGING_SUFFIX, publish_owned, require_writable, staging_dir
from pipeline.models.checkpoint import PARTS
from pipeline.rundir import check_run_dir, fit_and_save
from pipeline.stages import train_feasibility, train_flow, train_nets
from pipeline.training_data import open_data

FITS = {"feasibility": train_feasibility.fit_part, "flow": train_flow.fit_part}


def parts_stage(run_dir: Path) -> Path:
    """Where ``pipeline train`` fits the classifier and the flow before publishing them:
    beside the run's own staging folder, on the run's filesystem (inside a mounted run)."""
    stage = staging_dir(run_dir)
    return stage.with_name(stage.name.replace(STAGING_SUFFIX, f".parts{STAGING_SUFFIX}"))


def run(cfg: Config) -> dict:
    run_dir = check_run_dir(Path(cfg.paths.run))
    stage = parts_stage(run_dir)
    # what F, I, D need, checked before the classifier and the flow take their minutes
    require_writable(run_dir)
    open_data(cfg, verify=False)
    if cfg.resume:
        train_nets._resume_source(staging_dir(run_dir), run_dir)

    def before(_run_dir: Path) -> None:
        if not cfg.resume:
            shutil.rmtree(stage, ignore_errors=True)
        for kind, fit in FITS.items():
            name = PARTS[kind]
            if cfg.resume and ((stage / name).is_file() or (run_dir / name).is_file()):
                continue  # fitted before the interruption, or part of the run continued
            fit_and_save(cfg, kind, fit, stage, mark=False)

    def after(_run_dir: Path) -> None:
        from pipeline.models.inference import write_graphs

        if stage.is_dir():
            publish_owned(stage, run_dir, ())  # the parts in, nothing else of the run touched
        write_graphs(run_dir)  # feasibility.onnx, inverse.onnx: the deployable graphs

    return train_nets.run(cfg, before, after)
