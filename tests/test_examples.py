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


def test_the_readme_api_lines_run(smoke_run):
    """The README's ten lines, against the smoke run: the answers have their shapes, and
    the scene's answer is at most the robot-alone one (a scene only takes poses away)."""
    import re

    import numpy as np

    text = (EXAMPLES.parent / "README.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "Scene.load" in b)
    ns: dict = {}
    exec(compile(code.replace("runs/default", str(smoke_run / "run")), "README.md", "exec"), ns)
    m, x, sol, scene = ns["m"], ns["x"], ns["sol"], ns["scene"]
    assert sol.q.shape == (1, 8, m.robot.nq) and sol.ok.shape == (1, 8)
    alone, there = m.feasible(x), m.feasible(x, scene=scene)
    assert alone.dtype == bool and not (there & ~alone).any()
    assert np.isfinite(sol.pos_err[sol.ok]).all()


def test_sensed_scene_example_runs(smoke_run, capsys):
    ns = runpy.run_path(str(EXAMPLES / "sensed_scene.py"))
    ns["main"](str(smoke_run / "run"))
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("cloud: ") and len(out) == 5
    assert all(line.rstrip().endswith("False]") for line in out[1:])  # the pose in the table


def test_path_example_runs(smoke_run, capsys):
    ns = runpy.run_path(str(EXAMPLES / "path.py"))
    ns["main"](str(smoke_run / "run"))
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("across the table: ") and "breaks at waypoint" in out[1]
    assert out[2].startswith("near q_now: ")
