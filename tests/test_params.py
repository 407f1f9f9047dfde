"""params.yaml is conf/'s composition (DVC's Hydra integration writes the same), stages read
it with --params, and the headline summary holds at most 20 numbers."""

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.compose import compose, compose_conf, config_drift
from pipeline.errors import PipelineError
from pipeline.summary import HEADLINE, grasp_totals, headline

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_committed_params_yaml_is_the_composition_of_conf():
    res = runner.invoke(app, ["params", "--check", "--out", str(ROOT / "params.yaml")])
    assert res.exit_code == 0, res.output


def test_params_round_trip_and_drift(tmp_path, capsys):
    out = tmp_path / "params.yaml"
    res = runner.invoke(app, ["params", "profile=smoke", "train.epochs=3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = yaml.safe_load(out.read_text())
    assert data["profile"] == "smoke" and data["train"]["epochs"] == 3
    from pipeline.compose import load_params

    load_params(out)  # differs from conf/'s smoke profile in exactly the experiment's setting
    err = capsys.readouterr().err
    assert "1 setting(s) differ from conf/" in err and "train.epochs=3 (conf/: 2)" in err
    cfg = compose(["train.lr_fi=0.5"], {}, params=out)
    assert cfg.train.epochs == 3 and cfg.train.lr_fi == 0.5 and cfg.profile == "smoke"
    assert cfg == compose(["profile=smoke", "train.epochs=3", "train.lr_fi=0.5"], {})
    bad = runner.invoke(app, ["params", "--check", "--out", str(out)])
    assert bad.exit_code == 2 and "differs from conf/: train.epochs=3" in bad.output


def test_params_errors_are_one_line(tmp_path):
    with pytest.raises(PipelineError, match="cannot read"):
        compose([], {}, params=tmp_path / "missing.yaml")
    (tmp_path / "p.yaml").write_text("just: [a, list\n")
    with pytest.raises(PipelineError, match="not YAML"):
        compose([], {}, params=tmp_path / "p.yaml")
    (tmp_path / "q.yaml").write_text("babble: {n: 3}\n")
    with pytest.raises(PipelineError, match="not a composed config"):
        compose([], {}, params=tmp_path / "q.yaml")
    good = tmp_path / "r.yaml"
    runner.invoke(app, ["params", "profile=smoke", "--out", str(good)])
    with pytest.raises(PipelineError, match="trian"):
        compose(["trian.epochs=3"], {}, params=good)  # a misspelt key is refused


def test_config_drift_lists_leaves():
    assert config_drift({"a": {"b": 1, "c": 2}}, {"a": {"b": 1, "c": 3}}) == ["a.c=2 (conf/: 3)"]
    assert config_drift({"a": 1}, {"a": 1}) == []


def test_profile_files_name_themselves():
    for p in ("default", "smoke", "paper"):
        assert compose_conf([f"profile={p}"])["profile"] == p


def test_headline_is_at_most_twenty_numbers_from_the_reports():
    assert len(HEADLINE) <= 20
    evaluation = {
        "feasibility": {"near": {"model": {"TPR": 0.98, "TNR": 0.99}}},
        "query_cost": {
            "feasible": {"single": {"median_ms": 0.065}, "tracik_over_model_single": 280.2}
        },
        "redundancy": {"samples": {"pos_mm": {"median": float("nan")}}},
    }
    grasp = {"objects": [{"tp": 8, "fp": 0, "fn": 2}, {"tp": 2, "fp": 1, "fn": 0}]}
    h = headline(evaluation, grasp)
    assert h == {
        "near_TPR": 0.98,
        "near_TNR": 0.99,
        "tracik_over_feasible": 280.2,
        "grasp_precision": 0.9091,
        "grasp_recall": 0.8333,
    }
    assert grasp_totals({}) == {"precision": None, "recall": None}
    assert json.loads(json.dumps(h)) == h  # strict JSON (NaN left out)
