from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.compose import compose
from pipeline.errors import PipelineError
from pipeline.kinematics import pose
from pipeline.kinematics.chain import TorchChain, rotation_log
from pipeline.kinematics.robot import example_robot_data_dir, load_robot

GOLDEN = Path(__file__).parents[1] / "golden" / "panda_fk_dh.npz"


def test_panda_is_reduced_to_seven_arm_joints(panda):
    assert panda.nq == 7
    assert panda.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert panda.lower[3] == pytest.approx(-3.0718) and panda.upper[5] == pytest.approx(3.7525)
    assert np.allclose(panda.reference_q[[1, 3]], [-np.pi / 4, -3 * np.pi / 4], atol=1e-4)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_batched_fk_matches_pinocchio(name, panda, ur5, rng):
    robot = {"panda": panda, "ur5": ur5}[name]
    q = robot.sample_q(rng, 200)
    R, p = robot.fk_pin(q)
    assert np.abs(robot.fk(q) - pose.encode(R, p)).max() < 1e-12


def test_panda_fk_matches_independent_dh_golden(panda):
    """Golden poses from Franka's DH table (tests/golden/make_golden.py), not from the URDF."""
    g = np.load(GOLDEN)
    assert np.abs(panda.fk(g["q"]) - g["x"]).max() < 1e-9


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_jacobian_matches_pinocchio_and_finite_differences(name, panda, ur5, rng):
    robot = {"panda": panda, "ur5": ur5}[name]
    q = robot.sample_q(rng, 8)
    _R, _p, J = robot.fk_jacobian(q)
    eps = 1e-6
    for i in range(len(q)):
        assert np.abs(J[i] - robot.jacobian_pin(q[i])).max() < 1e-10
        fd = np.zeros((6, robot.nq))
        for j in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[j] = eps
            Rp, pp, _ = robot.fk_jacobian(q[i] + dq)
            Rm, pm, _ = robot.fk_jacobian(q[i] - dq)
            fd[:3, j] = (pp[0] - pm[0]) / (2 * eps)
            # angular velocity: log(R+ R-^T) / (2 eps), in base axes
            w = rotation_log(torch.from_numpy(Rp[0] @ Rm[0].T)[None]).numpy()[0]
            fd[3:, j] = w / (2 * eps)
        assert np.abs(J[i] - fd).max() < 1e-6


def test_torch_fk_is_differentiable_in_float32(panda, rng):
    tc = TorchChain(panda.chain, dtype=torch.float32)
    q = torch.tensor(panda.sample_q(rng, 16), dtype=torch.float32, requires_grad=True)
    x = tc.fk_pose(q)
    x.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()
    assert np.abs(x.detach().numpy() - panda.fk(q.detach().double().numpy())).max() < 1e-5


def test_rotation_log_near_pi(rng):
    R = pose.random_rotations(rng, 200)
    w = rotation_log(torch.from_numpy(R)).numpy()
    # exp(w) == R by Rodrigues
    th = np.linalg.norm(w, axis=1)
    k = w / th[:, None]
    K = np.zeros((200, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    E = np.eye(3) + np.sin(th)[:, None, None] * K + (1 - np.cos(th))[:, None, None] * K @ K
    assert np.abs(E - R).max() < 1e-6
    Rpi = np.diag([1.0, -1.0, -1.0])[None]
    assert np.allclose(
        np.abs(rotation_log(torch.from_numpy(Rpi)).numpy()), [[np.pi, 0, 0]], atol=1e-6
    )


def test_reach_bound_is_valid(panda, rng):
    b = panda.chain.reach_bound()
    R, p = pose.decode(panda.fk(panda.sample_q(rng, 5000)))
    d = np.linalg.norm(p + R @ b.wrist_in_ee - b.origin, axis=1)
    assert d.max() <= b.radius and d.max() > 0.8 * b.radius
    assert b.travel == (0.0, 0.0) and b.ball_radius == b.radius  # a revolute joint 1: a ball


def test_bad_robot_files_give_clear_errors(tmp_path, monkeypatch):
    ur5 = compose(["robot=ur5"]).robot  # every field from conf/, then the broken ones
    cfg = replace(ur5, name="x", urdf="nope/x.urdf", ee_frame="tool0")
    with pytest.raises(PipelineError, match="URDF not found"):
        load_robot(cfg)
    base = replace(ur5, name="x", ee_frame="nope")
    with pytest.raises(PipelineError, match="end-effector frame"):
        load_robot(base)
    monkeypatch.setenv("EXAMPLE_ROBOT_DATA_DIR", str(tmp_path / "missing"))
    with pytest.raises(PipelineError, match="EXAMPLE_ROBOT_DATA_DIR"):
        example_robot_data_dir()


def _user_package(root: Path) -> Path:
    """A user's own package ``root/ws/my_arm`` (urdf/arm.urdf, meshes/base.obj): a 2-joint
    arm whose base mesh is named ``package://my_arm/...``. Returns ``root/ws``."""
    pkg = root / "ws" / "my_arm"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    verts = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\n"
    (pkg / "meshes" / "base.obj").write_text(verts + "f 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    box = '<collision><geometry><box size="0.05 0.05 0.3"/></geometry></collision>'
    joint = (
        '<joint name="j{i}" type="revolute"><parent link="{a}"/><child link="{b}"/>'
        '<origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
    )
    (pkg / "urdf" / "arm.urdf").write_text(
        '<robot name="my_arm"><link name="base"><collision><geometry>'
        '<mesh filename="package://my_arm/meshes/base.obj"/></geometry></collision></link>'
        f'<link name="l1">{box}</link><link name="l2">{box}</link>'
        + joint.format(i=1, a="base", b="l1")
        + joint.format(i=2, a="l1", b="l2")
        + "</robot>"
    )
    return root / "ws"


def test_meshes_in_the_users_own_package(tmp_path, monkeypatch):
    """robot.package_dirs (the folder holding the package, or the package itself) and
    ROS_PACKAGE_PATH both find a package:// mesh; without either the error names both."""
    ws = _user_package(tmp_path)
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    cfg = replace(
        compose(["robot=ur5"]).robot,
        name="my_arm",
        srdf=None,
        ee_frame="l2",
        urdf=str(ws / "my_arm" / "urdf" / "arm.urdf"),
        locked_joints={},
    )
    with pytest.raises(
        PipelineError,
        match=r"package://my_arm/meshes/base\.obj.*"
        r"robot\.package_dirs \[\] and ROS_PACKAGE_PATH=\(unset\)",
    ):
        load_robot(cfg)
    for d in (ws, ws / "my_arm"):
        assert load_robot(replace(cfg, package_dirs=(str(d),))).nq == 2
    for d in (ws, ws / "my_arm"):
        monkeypatch.setenv("ROS_PACKAGE_PATH", f"/nonexistent:{d}")
        assert load_robot(cfg).nq == 2
    with pytest.raises(PipelineError, match=r"package_dirs entry .* is not a directory"):
        load_robot(replace(cfg, package_dirs=(str(tmp_path / "nope"),)))


def test_check_q(panda):
    with pytest.raises(PipelineError, match=r"\(N, 7\)"):
        panda.check_q(np.zeros((2, 6)))
    with pytest.raises(PipelineError, match="NaN"):
        panda.check_q(np.full((1, 7), np.nan))
