"""Every script under benchmarks/ runs at a tiny size on the smoke data and prints its
figures (issue 18: a benchmark broken for months went unnoticed). Timings are not
asserted: these machines are shared; the scripts report ratios measured in one run."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
HELPERS = {"harness.py"}  # modules the scripts import, not scripts
SCRIPTS = sorted(p.name for p in BENCH.glob("*.py") if p.name not in HELPERS)


def _args(d: Path) -> dict[str, list[str]]:
    """Tiny arguments per script; ``d`` holds the smoke babble/val/near/labels/run."""
    run_near = ["--run", f"{d}/run", "--validation", f"{d}/near.h5"]
    return {
        "babble.py": ["--n", "2e4", "--shards", "2", "--workers", "1", "--no-dask"],
        "cold_start.py": ["--run", f"{d}/run", "--max-rows", "3"],
        "contention.py": ["--data", f"{d}/babble", "--seconds", "0.5", "--quick", "profile=smoke"],
        "ddp.py": ["--data", f"{d}/babble", "--nproc", "2", "--steps", "3", "profile=smoke"],
        "dag_timing.py": [
            "--out",
            "t.json",
            "--",
            sys.executable,
            "-c",
            "print(\"Running stage 'a'\"); print(\"Running stage 'b'\")",
        ],
        "density.py": [
            "--data",
            f"{d}/babble",
            "--validation",
            f"{d}/val.h5",
            "--seconds",
            "2",
            "--batch",
            "256",
            "--noise",
            "0.01",
        ],
        "engines.py": [
            "--run",
            f"{d}/run",
            "--rows",
            "1",
            "3",
            "--repeats",
            "20",
            "--engines",
            "executor",
            "ort",
            "eager",
        ],
        "feasibility.py": [
            "--labels",
            f"{d}/labels.h5",
            "--eval",
            f"{d}/near.h5",
            f"{d}/val.h5",
            "--variants",
            "tiny=canonical:1:32:2:30",
            "--label-n",
            "150,0",
            "--threads",
            "1",
            f"paths.babble={d}/babble",
        ],
        "graphexec.py": ["--run", f"{d}/run", "--rows", "1", "3", "--repeats", "100"],
        "ik.py": ["--poses", "20", "--loop-poses", "5"],
        "inference.py": [*run_near, "--poses", "5", "--repeats", "20"],
        "inverse.py": [
            "--data",
            f"{d}/babble",
            "--run",
            f"{d}/run",
            "--variants",
            "run",
            "--poses",
            "20",
            "--k",
            "2",
            "--threads",
            "1",
        ],
        "learning_curves.py": [
            "--run",
            f"{d}/run",
            "--flow-steps",
            "5",
            "--feas-steps",
            "5",
            "--label-n",
            "100",
            "--poses",
            "10",
            "--out",
            "lc.json",
            f"paths.babble={d}/babble",
            f"paths.validation={d}/val.h5",
            f"paths.validation_near={d}/near.h5",
            f"paths.labels={d}/labels.h5",
            "profile=smoke",
        ],
        "place_base.py": [
            "--run",
            f"{d}/run",
            "--bases",
            "100",
            "--tasks",
            "10",
            "--ik-bases",
            "2",
            "--restarts",
            "4",
        ],
        "query_ab.py": [
            "--a",
            f"{d}/run",
            "--b",
            f"{d}/run",
            "--a-rev",
            "HEAD",
            "--babble",
            f"{d}/babble",
            "--k",
            "1",
            "--poses",
            "5",
            "--rounds",
            "1",
        ],
        "recordings.py": ["--epochs", "2", "--steps", "50", "--poses", "2"],
        "report.py": ["--out", "benchmarks.md"],
        "scene.py": ["--run", f"{d}/run", "--poses", "20", "--q7-step-deg", "10"],
        "scene_clouds.py": [
            "--run",
            f"{d}/run",
            "--poses",
            "16",
            "--moves",
            "4",
            "--spacing",
            "0.02",
            "--flying",
            "10",
            "--resolution",
            "0.02",
        ],
        "paths.py": [
            "--run",
            f"{d}/run",
            "--paths",
            "2",
            "--leaving",
            "2",
            "--scene-paths",
            "1",
            "--waypoints",
            "8",
        ],
        "srdf_pairs.py": ["--robots", "tiago", "--n", "200"],
        "solve_profile.py": [*run_near, "--poses", "5", "--rounds", "1"],
        "train.py": ["--data", f"{d}/babble", "--steps", "3", "profile=smoke"],
    }


def test_every_benchmark_has_tiny_arguments(tmp_path):
    assert set(_args(tmp_path)) == set(SCRIPTS)


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS)
def test_benchmark_runs_at_a_tiny_size(script, smoke_run, tmp_path):
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "MPLBACKEND": "Agg"}
    res = subprocess.run(
        [sys.executable, str(BENCH / script), *_args(smoke_run)[script]],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
    assert any(ch.isdigit() for ch in res.stdout), res.stdout[-1000:]  # it printed figures


def test_the_benchmarks_page_is_written_from_the_json():
    """docs/benchmarks.md is benchmarks/report.py's rendering of benchmarks/results/: a
    hand edit, or a JSON changed without the page, fails here."""
    sys.path.insert(0, str(BENCH))
    try:
        import report
    finally:
        sys.path.remove(str(BENCH))
    page = (ROOT / "docs" / "benchmarks.md").read_text()
    assert page == report.render(), "run `python benchmarks/report.py` and commit the page"
    header = next(line for line in page.splitlines() if line.startswith("|  |"))
    for robot in ("panda", "ur5", "kinova", "tiago"):  # every shipped arm has its column
        assert f" {robot} |" in header, header
