"""The run directory the training stages share: what it holds of ours, which folder counts
as a run, and how a separately trained model (``feasibility.pt``, ``flow.pt``) is written
into it under the run's lock."""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path

from pipeline.config import Config
from pipeline.data.jsonio import write_json
from pipeline.data.staging import MODEL, RUN_MARKER, SUMMARY, output_lock, require_writable
from pipeline.errors import PipelineError
from pipeline.models.checkpoint import CHECKPOINT, PARTS, save_part

# what a run directory holds of ours: train's files, then the later stages' outputs (derived
# from the previous model, so a retrain removes them); anything else in it is the user's
NETS_OWNED = (
    MODEL,
    CHECKPOINT,
    "config.yaml",
    "feasibility.onnx",
    "inverse.onnx",
    "train.rrd",
    "train.mcap",
    "metrics.json",
    "curves.json",
    RUN_MARKER,
    "eval",
    "grasp",
    "reach_map",
    "place",
    SUMMARY,
)
RUN_OWNED = (*NETS_OWNED, *PARTS.values())  # with the separately trained models


def check_run_dir(run_dir: Path) -> Path:
    """Resolve ``--run`` and refuse what training must not write into: a file, or an
    existing directory that holds files but no run of ours. A run of ours carries the run
    marker (``.pipeline-run.json``), or, written before the marker existed, a ``model.pt``
    in torch's zip format, or nothing but our stages' outputs; a ``config.yaml`` alone is
    anybody's file."""
    if str(run_dir) == "":
        raise PipelineError("--run: a run directory path is required")
    run_dir = run_dir.resolve()
    if run_dir.exists() and not run_dir.is_dir():
        raise PipelineError(f"--run {run_dir}: is a file, expected a directory")
    not_a_run = not (run_dir / RUN_MARKER).is_file() and not (
        (run_dir / MODEL).is_file() and zipfile.is_zipfile(run_dir / MODEL)
    )
    if not_a_run and run_dir.is_dir():
        # an older run whose model files `dvc repro` removed: only our stages' outputs left
        # (a config.yaml alone may be the user's, so it does not count)
        # the stages' lock files (<output>.lock) are ours too
        names = {p.name for p in run_dir.iterdir() if not p.name.endswith(".lock")}
        not_a_run = not names <= set(RUN_OWNED) - {"config.yaml"}
    if run_dir.is_dir() and any(run_dir.iterdir()) and not_a_run:
        raise PipelineError(
            f"--run {run_dir}: exists and is not a training run (no model.pt); "
            "choose a new or empty directory"
        )
    if run_dir.parent == run_dir:
        raise PipelineError(f"--run {run_dir}: cannot be a filesystem root")
    return run_dir


def write_marker(directory: Path) -> None:
    """The run marker (:data:`RUN_MARKER`) listing what ``directory`` holds: this tool's run."""
    files = sorted(p.name for p in directory.iterdir())
    write_json(directory / RUN_MARKER, {"format_version": 1, "tool": "pipeline", "files": files})


def write_part(cfg: Config, kind: str, fit: Callable[[Config, object], dict | None]) -> dict | None:
    """Stage ``train-<kind>``: ``fit(cfg, robot)`` (a blob, or None when the config disables
    that model), then ``<run>/<kind>.pt`` written atomically, the run's lock held throughout
    (a second writer of the run is one line); the run marker is added to a new run."""
    run_dir = check_run_dir(Path(cfg.paths.run))
    with output_lock(run_dir, "train"):
        return fit_and_save(cfg, kind, fit, run_dir)


def fit_and_save(cfg: Config, kind: str, fit, run_dir: Path, mark: bool = True) -> dict | None:
    """:func:`write_part` without taking the lock (its caller holds it); ``mark``: add the
    run marker to a new run (not to a staging folder)."""
    import torch

    from pipeline.kinematics.robot import load_robot

    require_writable(run_dir)
    robot = load_robot(cfg.robot)
    torch.manual_seed(cfg.train.seed)  # each model from the seed alone, whatever ran before
    torch.set_num_threads(cfg.train.threads)
    blob = fit(cfg, robot)
    run_dir.mkdir(parents=True, exist_ok=True)
    save_part(run_dir / PARTS[kind], kind, blob, cfg.robot.name, robot.joint_names)
    if mark and not (run_dir / RUN_MARKER).is_file():
        write_marker(run_dir)
    if blob is None:
        print(
            f"train-{kind}: train.{kind}.enabled=false: {run_dir / PARTS[kind]} records it is off"
        )
    return blob
