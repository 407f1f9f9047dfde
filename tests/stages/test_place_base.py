"""Stage place-base at smoke size: report, heatmap and recording written together; every
certified task verified by exact FK from the reported base; bad input is one line, exit 2."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from tests.conftest import smoke_cfg


def _tasks(panda, rng, n=6):
    """World-frame tasks that are FK poses of a base at (0.3, -0.2, 0), yaw 90 deg."""
    from pipeline import placement as PL
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.pose import decode

    q = panda.sample_q(rng, 200)
    q = q[~SelfCollisionChecker(panda, convex_hulls=False).in_collision(q)][:n]
    R, p = decode(panda.fk(q))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    return PL.base_transform(np.array([[0.3, -0.2, 0.0, np.pi / 2]]))[0][None] @ T


def test_place_base_end_to_end(smoke_run, panda, rng, tmp_path):
    from pipeline import metrics
    from pipeline import placement as PL

    tasks = _tasks(panda, rng)
    np.savez(tmp_path / "tasks.npz", poses=tasks)
    out = tmp_path / "place"
    res = CliRunner().invoke(
        app,
        [
            "place-base",
            "--tasks",
            str(tmp_path / "tasks.npz"),
            "--out",
            str(out),
            "--run",
            str(smoke_run / "run"),
            "profile=smoke",
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["tasks"]["n"] == 6 and rep["scan"]["queries"] == rep["scan"]["candidates"] * 6
    assert len(rep["certified"]) == 2 and (out / "heatmap.png").stat().st_size > 10_000
    assert (out / "place.rrd").stat().st_size > 1000
    b = rep["best"]["base"]
    base = np.array([[b["x"], b["y"], b["z"], np.radians(b["yaw_deg"])]])
    x = PL.tasks_in_base(base, tasks)
    for t in rep["best"]["tasks"]:
        if t["ok"]:  # verified: exact FK from that base reaches the task
            pe, re = metrics.pose_errors(panda, np.array([t["q"]]), x[t["task"] : t["task"] + 1])
            assert pe[0] <= 1e-3 + 1e-6 and re[0] <= 1e-2 + 1e-6
        else:
            assert t["reason"]
    assert rep["complete"] == all(t["ok"] for t in rep["best"]["tasks"])


def test_place_base_demo_in_the_dag_defaults(smoke_run):
    from pipeline.stages import place_base

    rep = place_base.run(smoke_cfg(smoke_run))
    assert rep["tasks"]["n"] == 41 and (smoke_run / "run" / "place" / "report.json").is_file()


def test_place_base_bad_input_is_one_line(smoke_run, tmp_path):
    run = ["--run", str(smoke_run / "run"), "profile=smoke"]
    np.savez(tmp_path / "empty.npz", poses=np.zeros((0, 4, 4)))
    bad = np.tile(np.eye(4), (2, 1, 1))
    bad[0, 0, 0] = 2.0  # not a rotation
    np.savez(tmp_path / "shear.npz", poses=bad)
    nan = np.tile(np.eye(4), (2, 1, 1))
    nan[1, 0, 3] = np.nan
    np.savez(tmp_path / "nan.npz", poses=nan)
    (tmp_path / "zero.npz").write_bytes(b"")  # 0 bytes: np.load's EOFError
    big = tmp_path / "big.npz"
    np.savez(big, poses=np.zeros((100_001, 4, 4), np.float32))  # over MAX_TASKS, from its header
    cases = [
        (["--tasks", str(tmp_path / "empty.npz")], "no poses"),
        (["--tasks", str(tmp_path / "zero.npz")], "unreadable"),
        (["--tasks", str(big)], "100,001 poses exceed the limit 100,000"),
        (["place.step=0.01", "place.yaws=64"], "task poses 41 = 2.06e+08 exceeds the limit 2e+08"),
        (["place.top_k=100000"], "place.top_k"),
        (["--tasks", str(tmp_path / "shear.npz")], "not rigid"),
        (["--tasks", str(tmp_path / "nan.npz")], "NaN"),
        (["--tasks", str(tmp_path / "missing.npz")], "not found"),
        (["place.x_range=[1.0,0.0]"], "place.x_range"),
        (["robot=ur5"], "robot"),
    ]
    for extra, words in cases:
        res = CliRunner().invoke(app, ["place-base", *run, *extra])
        assert res.exit_code == 2, (extra, res.output)
        assert words in res.output and "Traceback" not in res.output, (extra, res.output)
        assert len(res.output.strip().splitlines()) == 1, res.output
    assert not (smoke_run / "run" / "place.incomplete").exists()


def test_a_second_place_base_into_one_output_is_one_line(smoke_run, tmp_path):
    """Probe defect: two stages writing into one run shared its staging folder with no
    lock; each stage that writes into a run holds <output>.lock now."""
    import pytest

    from pipeline.data.staging import output_lock
    from pipeline.errors import PipelineError
    from pipeline.stages import place_base

    out = tmp_path / "place"
    cfg = smoke_cfg(smoke_run, f"place.out={out}")
    with output_lock(out, "place-base"), pytest.raises(PipelineError, match="another place-base"):
        place_base.run(cfg)
    assert not out.exists() and not (tmp_path / "place.incomplete").exists()


def test_place_base_in_its_scene_excludes_blocked_bases(smoke_run):
    """With the demo's bench (conf/scene/place_workbench.yaml, the demo tasks' scene) the robot
    may stand anywhere around it: bases whose base link touches it are excluded, and the
    chosen base's footprint is free; place.rrd draws the bench."""
    from pipeline import placement as PL
    from pipeline.kinematics.contact import footprint_blocked
    from pipeline.kinematics.robot import load_robot
    from pipeline.scene import Scene
    from pipeline.stages import place_base
    from tests.conftest import check_recording

    cfg = smoke_cfg(smoke_run)
    rep = place_base.run(cfg)
    assert rep["scene"]["bases_blocked"] > 0
    b = rep["best"]["base"]
    base = np.array([[b["x"], b["y"], b["z"], np.radians(b["yaw_deg"])]])
    robot = load_robot(cfg.robot)
    scene = Scene.load(cfg.place.demo_scene)
    assert not footprint_blocked(robot, scene, PL.base_transform(base))[0]
    names = {f"/scene/{o.name}/shape" for o in scene.objects}
    check_recording(smoke_run / "run" / "place" / "place.rrd", {"task"}, names, robot)


def test_every_base_blocked_is_one_line_not_a_certified_base(smoke_run, tmp_path):
    """A slab over the whole grid blocks every footprint: no base is certified (a blocked
    one used to be, 'complete'), one line says so, and nothing is written."""
    from pipeline.errors import PipelineError
    from pipeline.stages import place_base

    slab = tmp_path / "slab.yaml"
    slab.write_text(
        "frame: world\nobjects:\n  - name: slab\n    box: {size: [20, 20, 0.08]}\n"
        "    pose: {position: [0, 0, 0.04]}\n"
    )
    out = tmp_path / "place"
    cfg = smoke_cfg(smoke_run, f"place.scene={slab}", f"place.out={out}")
    with pytest.raises(PipelineError, match="every one of the"):
        place_base.run(cfg)
    assert not (out / "report.json").exists()
