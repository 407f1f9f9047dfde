"""End to end at smoke size: `dvc repro` on a copy of the project with `profile: smoke`
(every stage through the CLI), asserting on what each stage hands to the next, then an
experiment."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _check_metrics(m: dict) -> None:
    """What a smoke-size model must show: rates that are rates, finite errors, and a
    classifier that ranks the near-arm set better than the best sphere about the shoulder
    (ROC AUC: at smoke size the threshold, set for 99% recall on 30 held-out labels, is
    too coarse for a balanced-accuracy comparison)."""
    for name in ("box", "near"):
        f = m["feasibility"][name]
        for model in ("model", "density_rule", "sphere_baseline"):
            for rate in ("TPR", "TNR", "balanced_accuracy"):
                assert 0.0 <= f[model][rate] <= 1.0, (name, model, rate)
        assert f["model"]["n_pos"] > 0 and f["model"]["n_neg"] > 0
    near = m["feasibility"]["near"]
    assert near["model"]["auc"] > near["sphere_baseline"]["auc"]
    assert near["model"]["auc"] > near["density_rule"]["auc"]
    raw = m["redundancy"]["samples"]
    assert 0 < raw["pos_mm"]["median"] < 2000 and raw["within_limits"] == 1.0
    refined = m["inverse"]["refined_10"]["pos_mm"]["median"]
    assert 0 <= refined < m["inverse"]["I(x,0)"]["pos_mm"]["median"]  # refinement helps


@pytest.mark.slow
def test_dvc_repro_then_an_experiment(tmp_path):
    """`dvc repro` at smoke size on a fresh git copy of the project, then one experiment
    through DVC's Hydra integration: a flow setting makes only train-flow and what reads
    the model stale, and an F, I, D setting only train-nets and what reads the model;
    `dvc exp run -S evaluate.k=3` reruns evaluate and summary alone, and `dvc exp show
    --json` lists the changed parameter beside the headline metrics."""
    if shutil.which("dvc") is None or shutil.which("git") is None:
        pytest.skip("dvc or git is not installed")
    proj = tmp_path / "proj"
    proj.mkdir()
    for name in ("dvc.yaml", "conf", "pipeline"):
        src = ROOT / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, proj / name)
    env = {
        **os.environ,
        "DVC_NO_ANALYTICS": "1",
        "PIPELINE_PROGRESS": "0",
        "GIT_AUTHOR_NAME": "ci",
        "GIT_AUTHOR_EMAIL": "ci@example.com",
        "GIT_COMMITTER_NAME": "ci",
        "GIT_COMMITTER_EMAIL": "ci@example.com",
    }
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"

    def sh(*args, timeout=900):
        res = subprocess.run(
            args, cwd=proj, capture_output=True, text=True, timeout=timeout, env=env
        )
        assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
        return res.stdout + res.stderr

    def sh_json(*args):
        res = subprocess.run(args, cwd=proj, capture_output=True, text=True, timeout=300, env=env)
        assert res.returncode == 0, res.stderr[-2000:]
        return json.loads(res.stdout)

    sh("git", "init", "-q")
    sh("dvc", "init", "-q")
    shutil.copy(ROOT / ".dvc" / "config", proj / ".dvc" / "config")  # hydra.enabled
    sh(sys.executable, "-m", "pipeline.cli", "params", "profile=smoke")
    sh("git", "add", "-A")
    sh("git", "commit", "-qm", "smoke project")
    out = sh("dvc", "repro")  # every stage through the CLI, as a user runs them
    assert "sphere" in out and "near set" in out  # evaluate's summary
    data, run = proj / "data", proj / "runs" / "default"
    manifest = json.loads((data / "babble" / "manifest.json").read_text())
    assert len(manifest["shards"]) == manifest["n_shards"] == 2
    with h5py.File(data / "validation.h5") as f:
        assert set(f) == {"x", "label", "q"} and len(f["x"]) == 200
    with h5py.File(data / "validation_near.h5") as f, h5py.File(data / "labels.h5") as g:
        assert f.attrs["region"] == "cylinder" and len(f["x"]) == 100
        assert g.attrs["region"] == "reach" and len(g["x"]) == 300
    assert (run / "train.rrd").is_file()
    _check_metrics(json.loads((run / "eval" / "metrics.json").read_text()))
    for f in (
        "model.pt",
        "feasibility.pt",
        "flow.pt",
        "feasibility.onnx",
        "inverse.onnx",
        "metrics.json",
        "eval/metrics.json",
        "grasp/report.json",
        "eval/figures",
        "reach_map/reach_map.h5",
        "place/report.json",
    ):
        assert (run / f).exists(), f
    assert "up to date" in sh("dvc", "status").lower()
    metrics = sh_json("dvc", "metrics", "show", "--json")
    files = {f for rev in metrics.values() for f in rev.get("data", {})}
    assert files == {"runs/default/summary.json"}  # the headline is the only metrics file
    head = json.loads((run / "summary.json").read_text())
    assert 10 <= len(head) <= 20 and all(isinstance(v, float) for v in head.values())
    assert {"near_TPR", "near_TNR", "box_TPR", "box_TNR", "grasp_precision", "flow_mm"} <= set(head)

    sh("git", "add", "-A")
    sh("git", "commit", "-qm", "baseline")
    # a flow setting changes the flow and what reads it, no other training stage
    sh(sys.executable, "-m", "pipeline.cli", "params", "profile=smoke", "train.flow.steps=61")
    stale = set(sh_json("dvc", "status", "--json"))
    assert "train-flow" in stale, stale  # (the stages below it go stale once flow.pt changes)
    assert not stale & {"train-feasibility", "train-nets", "babble", "label-poses"}, stale
    # F, I, D's setting: train-nets and what reads the model, not the classifier or the flow
    sh(sys.executable, "-m", "pipeline.cli", "params", "profile=smoke", "train.epochs=3")
    stale = set(sh_json("dvc", "status", "--json"))
    assert "train-nets" in stale, stale
    assert not stale & {"train-feasibility", "train-flow", "babble", "label-poses"}, stale
    sh(sys.executable, "-m", "pipeline.cli", "params", "profile=smoke")
    # an experiment through DVC's Hydra integration: an evaluate setting reruns evaluate and
    # the headline alone (the cheapest experiment that still recomposes params.yaml)
    out = sh("dvc", "exp", "run", "-S", "profile=smoke", "-S", "evaluate.k=3")
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == {"evaluate", "summary"}, ran
    shown = sh_json("dvc", "exp", "show", "--json")
    exps = [e for rev in shown for e in (rev.get("experiments") or [])]
    assert exps, shown
    last = exps[0]["revs"][0]["data"]
    assert last["params"]["params.yaml"]["data"]["evaluate"]["k"] == 3
    assert set(last["metrics"]["runs/default/summary.json"]["data"]) == set(head)
