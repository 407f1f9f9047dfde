"""An arm from its URDF alone (issue 34): continuous and prismatic joints, no SRDF.

The reference is pinocchio on the *original* URDF, where the continuous joint is its
(cos, sin) joint (nq = 2, nv = 1): our rewritten model must give the same FK and Jacobian
with one angle per joint.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.config import RobotConfig
from pipeline.errors import PipelineError
from pipeline.kinematics.robot import load_robot
from tests.generated_arm import write_arm


def _cfg(urdf, **kw) -> RobotConfig:
    base = dict(
        name="gen_arm",
        urdf=str(urdf),
        ee_frame="tool",
        srdf=None,
        locked_joints={"wheel_joint": 0.0},
        latent_dim=1,
        package_dirs=(),
        continuous_range=None,
        joint_limits={},
    )
    return RobotConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def urdf(tmp_path_factory):
    return write_arm(tmp_path_factory.mktemp("gen_arm"))


@pytest.fixture(scope="module")
def arm(urdf):
    return load_robot(_cfg(urdf))


def _original(urdf):
    """pinocchio on the URDF as written (continuous = JointModelRUBZ), wheel locked at 0."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf))
    q0 = pin.neutral(model)
    model = pin.buildReducedModel(model, [model.getJointId("wheel_joint")], q0)
    return model, model.createData(), model.getFrameId("tool")


def _to_original(model, names, q: np.ndarray) -> np.ndarray:
    """One angle per joint -> the original model's q ((cos, sin) for the continuous one)."""
    out = []
    for j in range(1, model.njoints):
        v = q[names.index(str(model.names[j]))]
        out += [np.cos(v), np.sin(v)] if model.joints[j].nq == 2 else [v]
    return np.array(out)


def test_fk_and_jacobian_match_pinocchio_at_every_joint_kind(arm, urdf, rng):
    import pinocchio as pin

    assert arm.nq == 7 and {"yaw"} == set(arm.continuous) - {"wheel_joint"}
    model, data, fid = _original(urdf)
    assert model.nq == 8 and model.nv == 7  # the reference keeps its (cos, sin) joint
    q = arm.sample_q(rng, 20)
    R, p, J = arm.fk_jacobian(q)
    Rp, pp = arm.fk_pin(q)
    for i, qi in enumerate(q):
        qo = _to_original(model, arm.joint_names, qi)
        pin.computeJointJacobians(model, data, qo)
        pin.updateFramePlacements(model, data)
        M = data.oMf[fid]
        np.testing.assert_allclose(R[i], M.rotation, atol=1e-12)
        np.testing.assert_allclose(p[i], M.translation, atol=1e-12)
        np.testing.assert_allclose(Rp[i], M.rotation, atol=1e-12)
        np.testing.assert_allclose(pp[i], M.translation, atol=1e-12)
        Jo = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J[i], Jo, atol=1e-10)


def test_jacobian_matches_finite_differences_with_a_prismatic_joint(arm, rng):
    q = arm.sample_q(rng, 1)[0]
    J = arm.fk_jacobian(q[None])[2]
    h = 1e-6
    for k in range(arm.nq):
        dq = np.zeros(arm.nq)
        dq[k] = h
        _, p1, _ = arm.fk_jacobian((q + dq)[None])
        _, p0, _ = arm.fk_jacobian((q - dq)[None])
        np.testing.assert_allclose((p1 - p0)[0] / (2 * h), J[0, :3, k], atol=1e-7)
    assert arm.chain.kind[0] == 1 and np.allclose(J[0, 3:, 0], 0)  # the lift turns nothing


def test_continuous_ranges_default_override_and_lock(urdf, capsys, monkeypatch):
    arm = load_robot(_cfg(urdf, name="gen_arm_note"))
    assert np.allclose([arm.lower[1], arm.upper[1]], [-np.pi, np.pi])
    assert "continuous joints yaw bounded to [-3.1416, 3.1416]" in capsys.readouterr().err
    load_robot(_cfg(urdf, name="gen_arm_note"))
    assert "bounded" not in capsys.readouterr().err  # named once
    monkeypatch.setenv("PIPELINE_POOL_WORKER", "1")  # a labelling worker: the parent said it
    load_robot(_cfg(urdf, name="gen_arm_worker"))
    assert "bounded" not in capsys.readouterr().err
    monkeypatch.delenv("PIPELINE_POOL_WORKER")
    arm = load_robot(_cfg(urdf, continuous_range=(-1.0, 2.0), joint_limits={"lift": (0.0, 0.1)}))
    assert np.allclose([arm.lower[:2], arm.upper[:2]], [[0.0, -1.0], [0.1, 2.0]])
    assert "bounded" not in capsys.readouterr().err
    arm = load_robot(_cfg(urdf, joint_limits={"yaw": (-0.5, 0.5)}))
    assert np.allclose([arm.lower[1], arm.upper[1]], [-0.5, 0.5])
    full = load_robot(_cfg(urdf))
    locked = load_robot(_cfg(urdf, locked_joints={"wheel_joint": 0.0, "yaw": 0.7}))
    assert locked.nq == 6 and "yaw" not in locked.joint_names
    q = full.sample_q(np.random.default_rng(0), 5)
    q[:, 1] = 0.7
    np.testing.assert_allclose(locked.fk(np.delete(q, 1, axis=1)), full.fk(q), atol=1e-12)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"continuous_range": (1.0, -1.0)}, r"robot.continuous_range must be \[lower, upper\]"),
        ({"joint_limits": {"nope": (0.0, 1.0)}}, r"joint_limits names joints not in the URDF"),
        ({"joint_limits": {"tool_joint": (0.0, 1.0)}}, r"a fixed joint has no range"),
        ({"joint_limits": {"lift": (0.0, float("nan"))}}, r"joint_limits.lift must be"),
    ],
)
def test_bad_ranges_are_one_line(urdf, kw, match):
    with pytest.raises(PipelineError, match=match) as e:
        load_robot(_cfg(urdf, **kw))
    assert "\n" not in str(e.value)


def test_the_reach_bound_is_a_capsule_about_the_lift_and_holds(arm, rng):
    from pipeline.regions import beyond_reach, wrist_distance

    x = arm.fk(arm.sample_q(rng, 20_000))
    b = arm.chain.reach_bound()
    assert b.travel == (arm.lower[0], arm.upper[0]) and b.travel[1] - b.travel[0] > 0.1
    np.testing.assert_allclose(b.axis, arm.chain.place_R[0] @ arm.chain.axis[0])
    assert not beyond_reach(x, arm.chain).any()
    assert wrist_distance(x, arm.chain).max() > 0.9 * b.radius  # a bound, not a loose one
    # about joint 2's origin: narrower than the ball by joint 2's offset and the stroke
    np.testing.assert_allclose(
        b.origin, arm.chain.place_p[0] + arm.chain.place_R[0] @ arm.chain.place_p[1]
    )
    ball = replace(arm.chain, lift=None)
    narrower = 0.3 + np.linalg.norm(arm.chain.place_p[1])
    assert ball.reach_bound().radius - b.radius == pytest.approx(narrower)
    assert not beyond_reach(x, ball).any()
    # the capsule proves strictly more: every pose beyond the ball is beyond the capsule
    far_x = pose_cloud(rng, 20_000, 1.5)
    cap, sph = beyond_reach(far_x, arm.chain), beyond_reach(far_x, ball)
    assert (cap | ~sph).all() and (cap & ~sph).mean() > 0.05
    with pytest.raises(ValueError, match="stroke"):
        replace(arm.chain, stroke=None).reach_bound()


def pose_cloud(rng, n: int, half: float) -> np.ndarray:
    """n poses (n,9): Haar-uniform rotations at positions uniform in [-half, half]^3 m."""
    from pipeline.kinematics.pose import encode, random_rotations

    return encode(random_rotations(rng, n), rng.uniform(-half, half, (n, 3)))


def test_computed_pairs_adjacent_cached_and_free_at_the_reference_pose(urdf, arm, capsys):
    from pipeline.kinematics.collision import SelfCollisionChecker

    text = arm.srdf_text
    for a, b in (("base", "column"), ("column", "shoulder"), ("link1", "shoulder")):
        assert f'link1="{a}" link2="{b}" reason="Adjacent"' in text
    assert 'link1="link1" link2="link3"' not in text or 'reason="Never"' in text
    again = load_robot(_cfg(urdf))
    assert again.srdf_text == text and "computed" not in capsys.readouterr().err  # the cache
    chk = SelfCollisionChecker(arm, convex_hulls=False)
    assert not chk.in_collision(arm.reference_q[None])[0]
    q = arm.sample_q(np.random.default_rng(5), 2000)
    assert chk.in_collision(q).mean() < 0.5  # babble does not starve


def test_adjacent_links_contract_links_without_geometry():
    from pipeline.kinematics.urdf import adjacent_links

    links = frozenset({"a", "b", "c", "d"})
    edges = (("a", "hub"), ("hub", "b"), ("hub", "c"), ("c", "d"))  # hub has no geometry
    assert adjacent_links(links, edges) == {("a", "b"), ("a", "c"), ("b", "c"), ("c", "d")}


def test_robot_init_writes_a_yaml_that_loads(tmp_path, monkeypatch, capsys):
    """`pipeline robot init` on a 4-joint URDF (lift, yaw, two revolute): the joints are
    listed, the off-chain wheel locked, the SRDF computed beside the YAML; it loads."""
    import yaml

    from pipeline.cli import main

    monkeypatch.chdir(tmp_path)
    write_arm(tmp_path, n_revolute=2)
    with pytest.raises(SystemExit) as e:
        main(["robot", "init", "gen_arm.urdf", "--out", "robots"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert (
        "end effector tool" in out
        and "locked at 0" in out
        and "dvc exp run -S robot=gen_arm" in out
    )
    d = yaml.safe_load((tmp_path / "robots" / "gen_arm.yaml").read_text())
    assert d["locked_joints"] == {"wheel_joint": 0.0} and d["srdf"] == "robots/gen_arm.srdf"
    robot = load_robot(RobotConfig(**{**d, "package_dirs": ()}))
    assert robot.nq == 4 and robot.srdf_text is None and robot.srdf_path.is_file()
    with pytest.raises(SystemExit) as e:
        main(["robot", "init", "gen_arm.urdf", "--out", "robots"])
    assert e.value.code == 2 and "--force" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["robot", "init", "gen_arm.urdf", "--out", "robots", "--force", "--ee", "nope"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "no frame 'nope'" in err and err.count("\n") == 1


def test_robot_init_uses_the_srdf_its_package_ships(tmp_path, monkeypatch, capsys):
    """A description package with urdf/NAME.urdf and srdf/NAME.srdf: robot init points the
    YAML at the package's SRDF and computes none; the arm loads with its pairs."""
    import yaml

    from pipeline.cli import main

    monkeypatch.chdir(tmp_path)
    urdf_dir = tmp_path / "my_arm" / "urdf"
    urdf_dir.mkdir(parents=True)
    urdf = write_arm(urdf_dir, n_revolute=2)
    (tmp_path / "my_arm" / "srdf").mkdir()
    pair = '<disable_collisions link1="base" link2="link2" reason="User"/>'
    (tmp_path / "my_arm" / "srdf" / f"{urdf.stem}.srdf").write_text(
        f'<robot name="g">{pair}</robot>'
    )
    with pytest.raises(SystemExit) as e:
        main(["robot", "init", str(urdf), "--out", "robots"])
    assert e.value.code == 0 and "the package's SRDF" in capsys.readouterr().out
    d = yaml.safe_load((tmp_path / "robots" / "gen_arm.yaml").read_text())
    assert d["srdf"] == f"my_arm/srdf/{urdf.stem}.srdf"
    assert not (tmp_path / "robots" / "gen_arm.srdf").exists()
    robot = load_robot(RobotConfig(**{**d, "package_dirs": ()}))
    assert robot.nq == 4 and robot.srdf_path.name == f"{urdf.stem}.srdf"
