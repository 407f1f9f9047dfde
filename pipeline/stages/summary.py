"""Stage ``summary``: ``RUN/summary.json``, the headline numbers of a run (at most 20),
from ``RUN/eval/metrics.json``, ``RUN/grasp/report.json`` and ``RUN/path/report.json``;
the DAG's only metrics."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.config import Config
from pipeline.data.jsonio import read_json, write_json
from pipeline.data.staging import SUMMARY, output_lock
from pipeline.errors import DataError
from pipeline.summary import HEADLINE, UNITS, headline


def _read(path: Path, what: str, required: bool) -> dict | None:
    if not path.is_file():
        if required:
            raise DataError(f"{path}: missing (run `pipeline {what}` first)")
        return None
    return read_json(path)


def run(cfg: Config) -> dict[str, float]:
    """The headline of ``paths.run``: its inputs are checked before the lock is taken, so
    a run without them is refused without writing anything (a read-only run included)."""
    run_dir = Path(cfg.paths.run)
    evaluation = _read(run_dir / "eval" / "metrics.json", "evaluate", required=True)
    with output_lock(run_dir / SUMMARY, "summary"):
        return _run(run_dir, evaluation)


def _run(run_dir: Path, evaluation: dict) -> dict[str, float]:
    grasp = _read(run_dir / "grasp" / "report.json", "grasp-demo", required=False)
    path = _read(run_dir / "path" / "report.json", "path-check", required=False)
    numbers = headline(evaluation, grasp, path)
    write_json(run_dir / SUMMARY, numbers)
    width = max(map(len, HEADLINE))
    for key, value in numbers.items():
        print(f"{key:<{width}}  {value:>10g}  {UNITS.get(key, '')}", file=sys.stdout)
    print(f"summary: {run_dir / SUMMARY} ({len(numbers)} numbers)", file=sys.stdout)
    return numbers
