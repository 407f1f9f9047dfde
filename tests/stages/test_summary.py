"""Stage summary: the headline from evaluate's and grasp-demo's reports; a hostile report
is one line with exit 2, and a second summary of the same run is refused while one runs."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.data.staging import output_lock
from pipeline.errors import PipelineError
from pipeline.stages import summary
from tests.conftest import smoke_cfg


def _run_with(tmp_path, metrics: str, grasp: str | None = None):
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    (run / "eval" / "metrics.json").write_text(metrics)
    if grasp is not None:
        (run / "grasp").mkdir()
        (run / "grasp" / "report.json").write_text(grasp)
    return run


def test_headline_from_the_reports(tmp_path):
    metrics = {"feasibility": {"near": {"model": {"TPR": 0.99, "TNR": 0.98}}}}
    run = _run_with(tmp_path, json.dumps(metrics))
    numbers = summary.run(smoke_cfg(tmp_path, f"paths.run={run}"))
    assert json.loads((run / "summary.json").read_text()) == numbers


@pytest.mark.parametrize("which", ["metrics", "grasp"])
def test_deeply_nested_report_is_one_line(tmp_path, which):
    """Probe defect: a deeply nested metrics.json or grasp report raised RecursionError."""
    deep = '{"a":' * 100_000 + "1" + "}" * 100_000
    run = _run_with(
        tmp_path, deep if which == "metrics" else "{}", deep if which == "grasp" else None
    )
    res = CliRunner().invoke(app, ["summary", "--run", str(run)])
    assert res.exit_code == 2, res.output
    assert "nested too deeply" in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not (run / "summary.json").exists()


def test_a_second_summary_of_one_run_is_refused(tmp_path):
    run = _run_with(tmp_path, "{}")
    with (
        output_lock(run / "summary.json", "summary"),
        pytest.raises(PipelineError, match="another summary"),
    ):
        summary.run(smoke_cfg(tmp_path, f"paths.run={run}"))
