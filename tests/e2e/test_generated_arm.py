"""A URDF written here (prismatic lift, continuous yaw, five revolute joints, no SRDF)
through `pipeline robot init`, babble, the labels, training and `solve()`, at smoke size."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import smoke_cfg
from tests.generated_arm import write_arm

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_a_generated_arm_babbles_trains_and_solves(tmp_path, monkeypatch, capsys):
    from pipeline.models.api import ReachabilityModel
    from pipeline.stages import babble, robot_init, train, validate_negatives

    shutil.copytree(ROOT / "conf", tmp_path / "conf")
    monkeypatch.setenv("PIPELINE_CONF_DIR", str(tmp_path / "conf"))
    monkeypatch.chdir(tmp_path)
    write_arm(tmp_path)
    robot_init.run("gen_arm.urdf", None, None, tmp_path / "conf" / "robot", False)
    arm = ("robot=gen_arm",)
    babble.run(smoke_cfg(tmp_path, *arm, "babble.workers=1"))
    assert not (tmp_path / "babble" / "robot.srdf").exists()  # robot init wrote its SRDF
    validate_negatives.run(smoke_cfg(tmp_path, *arm, "negatives.workers=1", "negatives.n=100"))
    validate_negatives.run(smoke_cfg(tmp_path, *arm, "negatives.workers=1", pose_set="labels"))
    train.run(smoke_cfg(tmp_path, *arm))
    capsys.readouterr()

    model = ReachabilityModel.load(tmp_path / "run", device="cpu", warmup=False)
    robot = model.robot
    assert robot.nq == 7 and robot.joint_names[:2] == ["lift", "yaw"]
    q = robot.sample_q(np.random.default_rng(3), 400)
    from pipeline.kinematics.collision import SelfCollisionChecker

    q = q[~SelfCollisionChecker(robot, convex_hulls=False).in_collision(q)][:40]
    x = robot.fk(q)
    res = model.solve(x, k=1)
    ok = res.ok[:, 0]
    assert ok.mean() >= 0.5, ok.mean()  # feasible by construction; smoke-size nets
    qs = res.q[ok, 0]
    assert robot.within_limits(qs).all()
    Rp, pp = robot.fk_pin(qs)
    from pipeline.kinematics.pose import decode

    Rt, pt = decode(x[ok])
    assert np.abs(pp - pt).max() < 1.1e-3  # verified against pinocchio, the IK tolerance
    assert np.abs(Rp - Rt).max() < 2e-2
