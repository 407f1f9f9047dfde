"""End to end at smoke size: all five stages through the CLI, then `dvc repro` on a copy
of the project with `profile: smoke`, asserting on what each stage hands to the next."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args, cwd):
    res = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=cwd, capture_output=True,
                         text=True, timeout=600, env={**os.environ, "PIPELINE_PROGRESS": "0"})  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


@pytest.mark.slow
def test_five_stages_through_the_cli(tmp_path):
    d = tmp_path
    paths = [f"paths.babble={d}/babble", f"paths.validation={d}/val.h5",
             f"paths.validation_near={d}/near.h5", f"paths.labels={d}/labels.h5", f"paths.run={d}/run"]  # fmt: skip
    _cli("babble", "profile=smoke", *paths, cwd=ROOT)
    manifest = json.loads((d / "babble" / "manifest.json").read_text())
    assert len(manifest["shards"]) == manifest["n_shards"] == 2
    _cli("validate-negatives", "profile=smoke", *paths, cwd=ROOT)
    with h5py.File(d / "val.h5") as f:
        assert set(f) == {"x", "label", "q"} and len(f["x"]) == 200
    _cli("validate-negatives", "--set", "near", "profile=smoke", *paths, cwd=ROOT)
    _cli("validate-negatives", "--set", "labels", "profile=smoke", *paths, cwd=ROOT)
    with h5py.File(d / "near.h5") as f, h5py.File(d / "labels.h5") as g:
        assert f.attrs["region"] == "cylinder" and len(f["x"]) == 100
        assert g.attrs["region"] == "reach" and len(g["x"]) == 300
    _cli("train", "profile=smoke", *paths, cwd=ROOT)
    assert (d / "run" / "model.pt").is_file() and (d / "run" / "train.rrd").is_file()
    out = _cli("evaluate", "profile=smoke", *paths, cwd=ROOT)
    assert "sphere" in out and "near set" in out and (d / "run" / "eval" / "metrics.json").is_file()
    out = _cli("grasp-demo", "profile=smoke", *paths, cwd=ROOT)
    assert "agreement" in out and (d / "run" / "grasp" / "report.json").is_file()


@pytest.mark.slow
def test_dvc_repro_smoke_profile(tmp_path):
    if shutil.which("dvc") is None:
        pytest.skip("dvc is not installed")
    proj = tmp_path / "proj"
    proj.mkdir()
    for name in ("dvc.yaml", "conf", "pipeline"):
        src = ROOT / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, proj / name)
    (proj / "params.yaml").write_text("profile: smoke\n")
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PIPELINE_PROGRESS": "0"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"

    def dvc(*args):
        res = subprocess.run(
            ["dvc", *args], cwd=proj, capture_output=True, text=True, timeout=900, env=env
        )
        assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
        return res.stdout

    dvc("init", "--no-scm", "-q")
    dvc("repro")
    run = proj / "runs" / "default"
    for f in ("model.pt", "feasibility.onnx", "inverse.onnx", "metrics.json", "eval/metrics.json",
              "grasp/report.json", "eval/figures", "reach_map/reach_map.h5", "place/report.json"):  # fmt: skip
        assert (run / f).exists(), f
    assert "up to date" in dvc("status").lower() or dvc("status").strip() in ("", "{}")
    shown = dvc("metrics", "show", "--json")
    assert "eval/metrics.json" in shown and "grasp/report.json" in shown
