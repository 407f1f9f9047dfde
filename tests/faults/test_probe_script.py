"""The reliability probe (scripts/reliability_probe.py) keeps running: its values surface,
from outside (the ``pipeline`` command in fresh processes), against the smoke run."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_probe_script_runs_and_every_value_probe_holds(smoke_run, tmp_path):
    (tmp_path / "base").symlink_to(smoke_run)  # the probe's smoke DAG: this session's
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "reliability_probe.py"),
            "--work",
            str(tmp_path),
            "--only",
            "values",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = res.stdout.splitlines()
    assert res.returncode == 0, (
        "\n".join(ln for ln in lines if ln.startswith("DEFECT")) or res.stderr[-2000:]
    )
    total = next(ln for ln in lines if ln.startswith("all"))
    assert int(total.split()[1]) >= 30 and int(total.split()[3]) == 0, total
