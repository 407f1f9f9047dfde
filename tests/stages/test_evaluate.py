import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline import metrics
from pipeline.baselines import geofik, tracik
from pipeline.cli import app
from pipeline.errors import PipelineError
from pipeline.kinematics import pose
from pipeline.stages import evaluate
from pipeline.stages.evaluate.feasibility import score_set
from tests.conftest import check_recording, smoke_cfg


class StubModel:
    """Closed forms: log p(x) = -|p| (density rule: |p| <= 1), classifier score
    0.5 - |p| (decision: |p| <= 1.5), so every rate follows from geometry."""

    rho_x = -1.0
    feasibility_threshold = -1.0

    def log_density(self, x):
        return -np.linalg.norm(np.asarray(x)[:, :3], axis=1)

    def feasibility_score(self, x):
        return 0.5 + self.log_density(x)

    verify_threshold = -1.0  # nothing verified

    def feasible(self, x):
        return self.feasibility_score(x) >= self.feasibility_threshold


class VerifyingStub(StubModel):
    """The same classifier; its yes answers scoring under -0.5 are verified, and fail."""

    verify_threshold = -0.5

    def feasible(self, x):
        return self.feasibility_score(x) >= self.verify_threshold


def test_feasibility_exact_on_a_stub(panda):
    x = pose.encode(
        np.repeat(np.eye(3)[None], 6, 0),
        np.array([[0.5, 0, 0], [0.9, 0, 0], [1.5, 0, 0], [0.2, 0, 0], [1.2, 0, 0], [3, 0, 0]]),
    )
    label = np.array([1, 1, 1, 0, 0, 0], bool)
    far = np.array([0, 0, 1, 0, 0, 1], bool)
    out = score_set(StubModel(), panda, x, label, np.linalg.norm(x[:, :3], axis=1), far)
    # density rule: feasible for |p| <= 1 (rows 0, 1, 3); the model: |p| <= 1.5 (rows 0-4)
    d = out["density_rule"]
    assert d["TPR"] == pytest.approx(2 / 3) and d["TNR"] == pytest.approx(2 / 3)
    assert out["model"]["TPR"] == 1.0 and out["model"]["TNR"] == pytest.approx(1 / 3)
    assert out["density_far"]["TPR"] == 0.0 and out["density_far"]["TNR"] == 1.0
    assert out["model_near"]["TPR"] == 1.0 and out["model_near"]["TNR"] == 0.0
    assert out["classifier"] == metrics.rates(np.arange(6) < 5, label)
    assert out["verified_share"] == 0.0
    # rows 2 and 4 (scores -1.0, -0.7) are verified and fail: feasible() says yes to 0, 1, 3
    v = score_set(VerifyingStub(), panda, x, label, np.linalg.norm(x[:, :3], axis=1), far)
    assert v["verified_share"] == pytest.approx(2 / 6) and v["classifier"] == out["classifier"]
    assert v["model"]["TPR"] == pytest.approx(2 / 3) and v["model"]["TNR"] == pytest.approx(2 / 3)


def test_evaluate_end_to_end_and_external_validation(smoke_run, tmp_path, panda):
    cfg = smoke_cfg(smoke_run)
    res = evaluate.run(cfg)
    ev = smoke_run / "run" / "eval"
    m = json.loads((ev / "metrics.json").read_text())
    for k in ("feasibility", "inverse", "diversity", "timing"):
        assert k in m
    for name in ("box", "near"):
        f = m["feasibility"][name]
        assert {"model", "density_rule", "sphere_baseline"} <= set(f), name
        assert 0 <= f["model"]["TPR"] <= 1
        if tracik.available():  # the [baselines] extra
            assert f["tracik"]["n"] == 10 and 0 <= f["tracik"]["TPR"] <= 1
    assert m["feasibility"]["timing"]["batch_4096_ms_per_pose"] > 0
    assert set(m["inverse"]["converged_fraction"]["model"]) == {"0", "1", "2", "5", "10"}
    assert m["timing"]["model_single_ms"] > 0 and 0 <= m["timing"]["numerical_ik_success"] <= 1
    red = m["redundancy"]  # k raw samples, coverage of multi-start IK, solve() vs TRAC-IK
    s = red["samples"]
    assert s["k"] == 4 and s["poses"] == 200 and 0 <= s["within_limits"] <= 1
    assert set(s["converged_fraction"]) == {"0", "1", "2", "5", "10"}
    conv = [s["converged_fraction"][i] for i in ("0", "1", "2", "5", "10")]
    assert conv == sorted(conv)  # one run's curve: never decreasing
    c = red["coverage"]
    assert 0 <= c["coverage"] <= 1 and 0 <= c["coverage_4k"] <= 1 and c["restarts"] == 200
    for key in ("solve_k1", "solve_k4"):
        assert 0 <= red["solve"][key]["success"] <= 1 and red["solve"][key]["single_ms"] > 0
    if tracik.available():
        assert 0 <= red["solve"]["tracik"]["success"] <= 1
    assert len(m["fig4"]) == 6  # 3 orientations x 2 heights, each against IK
    for panel in m["fig4"].values():
        assert 0 <= panel["classifier_agreement"] <= 1 and 0 <= panel["density_agreement"] <= 1
        assert panel["n_truth"] == 36
    qc = m["query_cost"]  # one question at a time, beside the peers
    assert (
        qc["feasible"]["single_equals_batched"] and qc["feasible"]["poses"] == 200
    )  # box 100 + near 100
    assert qc["feasible"]["single"]["p99_ms"] >= qc["feasible"]["single"]["median_ms"] > 0
    work = qc["feasible"]["fixed_work_same_length"]
    assert work["p99_ms"] >= work["median_ms"] > 0
    spin = qc["feasible"]["busy_loop_same_length"]
    assert spin["p99_ms"] >= spin["median_ms"] >= qc["feasible"]["control_ms"] > 0
    assert not {"classifier_paths", "flow_paths", "under_load"} & set(qc)  # benchmarks' studies
    assert qc["solve"]["solve_k1"]["batch_ms_per_pose"] > 0
    if geofik.available(panda):
        g = qc["solve"]["geofik"]
        assert g["success"] > 0.9 and 0 < g["first_solution_median_ms"] <= g["k4_median_ms"]
        assert qc["solve"]["solve_k1_over_geofik_single"] > 0
        alt = g["alternating_with_solve_k1"]
        assert alt["ratio"] == pytest.approx(
            alt["solve_k1_median_ms"] / alt["geofik_first_median_ms"]
        )
        assert qc["solve"]["solve_k1_over_geofik_alternating"] == alt["ratio"] > 0
    for f in (
        "fig2_latent_density.png",
        "fig2_solutions.png",
        "fig3_training_curves.png",
        "fig4_xy_density.png",
        "fig5_refinement.png",
        "convergence.png",
        "error_histograms.png",
        "roc.png",
    ):
        assert (ev / "figures" / f).stat().st_size > 1000, f
    check_recording(
        ev / "poses.rrd",
        {"solution", "target"},
        {"/targets/0", "/current_target", "/current_target/label"},
        panda,
    )
    assert json.loads((ev / "roc.json").read_text())
    assert res["feasibility"]["test_split_TPR"] >= 0
    # a user's own file: FK poses (feasible) and far poses (infeasible)
    rng = np.random.default_rng(0)
    q = panda.sample_q(rng, 20)
    x = np.concatenate(
        [panda.fk(q), pose.encode(pose.random_rotations(rng, 20), rng.uniform(3, 4, (20, 3)))]
    )
    own = tmp_path / "own.h5"
    with h5py.File(own, "w") as f:
        f["x"], f["label"] = x.astype(np.float32), np.r_[np.ones(20), np.zeros(20)].astype(np.uint8)
    res = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--run",
            str(smoke_run / "run"),
            "--validation",
            str(own),
            "--data",
            str(smoke_run / "babble"),
            "profile=smoke",
            f"paths.validation_near={smoke_run / 'near.h5'}",
        ],
    )
    assert res.exit_code == 0, res.output
    m = json.loads((ev / "metrics.json").read_text())
    box = m["feasibility"]["box"]
    assert box["model"]["n_pos"] == 20 and box["model_far"]["n"] == 20
    assert box["model_far"]["TNR"] == 1.0  # beyond the reach bound: rejected by proof


def test_bad_inputs(smoke_run, tmp_path):
    with pytest.raises(PipelineError, match=r"model\.pt"):
        evaluate.run(smoke_cfg(smoke_run, f"paths.run={tmp_path}"))
    bad = tmp_path / "nolabel.h5"
    with h5py.File(bad, "w") as f:
        f["x"] = np.zeros((3, 9), np.float32)
    with pytest.raises(PipelineError, match="label"):
        evaluate.run(smoke_cfg(smoke_run, f"paths.validation={bad}"))
    other = tmp_path / "ur5.h5"
    with h5py.File(other, "w") as f:
        f["x"], f["label"] = np.zeros((3, 9), np.float32), np.zeros(3, np.uint8)
        f.attrs["robot"] = "ur5"
    with pytest.raises(PipelineError, match="ur5"):
        evaluate.run(smoke_cfg(smoke_run, f"paths.validation={other}"))
    res = CliRunner().invoke(app, ["evaluate", "--run", str(tmp_path / "none")])
    assert res.exit_code == 2 and "model.pt" in res.output and "Traceback" not in res.output


def _strict_json(path):
    def no_nan(c):
        raise AssertionError(f"{path}: bare {c} is not JSON")

    return json.loads(path.read_text(), parse_constant=no_nan)


def test_robot_mismatch_empty_validation_and_strict_json(smoke_run, tmp_path):
    from pipeline.stages import babble

    babble.run(
        smoke_cfg(tmp_path, "robot=ur5", "babble.n=400", "babble.shards=1", "babble.workers=1")
    )
    with pytest.raises(PipelineError, match="shards are for robot 'ur5'"):
        evaluate.run(smoke_cfg(smoke_run, f"paths.babble={tmp_path / 'babble'}"))
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f["x"] = np.zeros((0, 9), np.float32)
        f["label"] = np.zeros(0, np.uint8)
    with pytest.raises(PipelineError, match="no poses"):
        evaluate.run(smoke_cfg(smoke_run, f"paths.validation={empty}"))
    assert not (smoke_run / "run" / "eval.incomplete").exists()
    for f in ("eval/metrics.json", "eval/roc.json", "metrics.json", "curves.json"):
        p = smoke_run / "run" / f
        if p.exists():
            _strict_json(p)


@pytest.mark.parametrize(
    "text, words",
    [
        ('{"epoch": 0}', "expected a JSON array"),
        ("[]", "holds no epochs"),
        ("not json", "not readable JSON"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ('[{"epoch": 0}]', "lacks the numbers"),
    ],
)
def test_hostile_curves_json_is_one_line_before_any_work(smoke_run, tmp_path, text, words):
    """Probe defect: a hostile curves.json killed evaluate with a traceback after all its
    work; it is read first now, and nothing is published."""
    import shutil
    import time

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run, ignore=shutil.ignore_patterns("eval", "*.lock"))
    (run / "curves.json").write_text(text)
    t0 = time.perf_counter()
    res = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--run",
            str(run),
            f"paths.babble={smoke_run / 'babble'}",
            f"paths.validation={smoke_run / 'val.h5'}",
            "profile=smoke",
        ],
    )
    assert res.exit_code == 2, res.output
    assert words in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert time.perf_counter() - t0 < 30 and not (run / "eval").exists()


def test_a_second_evaluate_into_one_run_is_refused(smoke_run):
    """Probe defect: two evaluates into one run shared RUN/eval.incomplete; one died with
    ENOENT and the published poses.rrd was still being written. The second is one line."""
    from pipeline.data.staging import output_lock

    run = smoke_run / "run"
    before = sorted(p.name for p in (run / "eval").iterdir()) if (run / "eval").is_dir() else None
    with (
        output_lock(run / "eval", "evaluate"),
        pytest.raises(PipelineError, match="another evaluate is writing"),
    ):
        evaluate.run(smoke_cfg(smoke_run))
    after = sorted(p.name for p in (run / "eval").iterdir()) if (run / "eval").is_dir() else None
    assert before == after and not (run / "eval.incomplete").exists()


def test_evaluate_in_a_scene_reports_its_metrics(smoke_run, tmp_path, panda):
    """evaluate --scene --scene-set: feasible(x, scene=) against poses labelled in the scene,
    solve()'s verified share, the costs; poses.rrd draws the scene. A set labelled without
    the scene (or in another) is one line."""
    import shutil

    from pipeline.scene import Scene
    from pipeline.stages import validate_negatives
    from pipeline.stages.evaluate import scene as scene_mod

    bench = "conf/scene/workbench.yaml"
    labelled = tmp_path / "bench.h5"
    validate_negatives.run(
        smoke_cfg(
            smoke_run,
            "negatives.workers=1",
            "negatives.n=40",
            "negatives.region.kind=cylinder",
            f"negatives.scene={bench}",
            f"paths.validation={labelled}",
        )
    )
    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run, ignore=shutil.ignore_patterns("eval", "*.lock"))
    evaluate.run(
        smoke_cfg(
            smoke_run,
            f"paths.run={run}",
            f"evaluate.scene={bench}",
            f"evaluate.scene_set={labelled}",
            "evaluate.scene_query_poses=10",
        )
    )
    sc = json.loads((run / "eval" / "metrics.json").read_text())["scene"]
    assert sc["poses"] == 40 and sc["solve_k1_ok_unverified"] == 0
    m = sc["model"]
    assert m["tp"] + m["fp"] + m["tn"] + m["fn"] == 40 and sc["one_pose"]["all"]["n"] == 10
    names = {f"/scene/{o.name}/shape" for o in Scene.load(bench).objects}
    check_recording(run / "eval" / "poses.rrd", {"solution"}, names, panda)
    with pytest.raises(PipelineError, match="not labelled in the scene"):
        scene_mod.load(
            smoke_cfg(
                smoke_run, f"evaluate.scene={bench}", f"evaluate.scene_set={smoke_run / 'val.h5'}"
            )
        )
    bad = CliRunner().invoke(
        app, ["evaluate", "--run", str(run), "--scene", bench, "profile=smoke"]
    )
    assert bad.exit_code == 2 and "evaluate.scene_set" in bad.output
