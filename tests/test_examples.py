"""The scripts in examples/ run against a trained (smoke) run."""

import runpy
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_solve_example_runs(smoke_run, capsys):
    ns = runpy.run_path(str(EXAMPLES / "solve.py"))
    ns["main"](str(smoke_run / "run"))
    out = capsys.readouterr().out
    assert out.count("pose ") == 3 and "verified solutions" in out


def test_scene_example_runs(smoke_run, capsys):
    ns = runpy.run_path(str(EXAMPLES / "scene.py"))
    ns["main"](str(smoke_run / "run"))
    out = capsys.readouterr().out
    assert out.count("pose ") == 3 and "in the scene False" in out  # the pose inside the table
