"""Stage ``export``: a run's inference graphs as ONNX files beside its ``model.pt``.

``feasibility.onnx`` and ``inverse.onnx`` (:mod:`pipeline.models.inference`) load in ONNX
Runtime from any language, without this package: a C++ or ROS planner reproduces
``feasible()`` from the file alone. ``train`` writes them too; this command exports a run
trained before they existed, or again after its weights changed.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.config import Config
from pipeline.data.staging import MODEL, output_lock, require_model
from pipeline.models.inference import write_graphs


def run(cfg: Config) -> list[Path]:
    run_dir = require_model(Path(cfg.paths.run))
    with output_lock(
        run_dir, "train or export", make_parent=False
    ):  # the run's lock: train writes them too
        written = write_graphs(run_dir)
    for p in written:
        print(f"export: {p} ({p.stat().st_size / 1024:.0f} KiB)")
    if not written:
        print(
            f"export: {run_dir / MODEL} has neither a classifier nor a flow (recipe=paper): nothing to export"
        )
    return written
