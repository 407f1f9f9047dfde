"""Contact between the robot and a scene, checked against coal directly: a box that touches
a link is refused and one 1 mm away is accepted; the hand check agrees with the full one;
a scene in the world frame with a moved base gives what the same scene in the base frame does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.kinematics.contact import SceneChecker
from pipeline.scene import Scene


def _placements(robot, q):
    import pinocchio as pin

    geom = robot.collision_model
    data, gdata = robot.pin_model.createData(), pin.GeometryData(geom)
    pin.updateGeometryPlacements(robot.pin_model, data, geom, gdata, q)
    return geom, gdata


def _nearest(robot, q, box_size, T_box):
    """coal's distance from the box to the nearest moving robot geometry: (d m, unit
    direction from the box towards it)."""
    import coal

    geom, gdata = _placements(robot, q)
    box = coal.Box(*box_size)
    best = (np.inf, None)
    for i, o in enumerate(geom.geometryObjects):
        if o.parentJoint == 0:
            continue
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        M = gdata.oMg[i]
        d = coal.distance(
            o.geometry,
            coal.Transform3s(M.rotation, M.translation),
            box,
            coal.Transform3s(T_box[:3, :3], T_box[:3, 3]),
            req,
            res,
        )
        if d < best[0]:
            u = np.asarray(res.getNearestPoint1()) - np.asarray(res.getNearestPoint2())
            best = (d, u / np.linalg.norm(u))
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_touching_is_refused_and_one_mm_away_accepted(panda, seed):
    rng = np.random.default_rng(seed)
    q = panda.sample_q(rng, 1)[0]
    _, p = panda.fk_pin(q[None])
    size = (0.05, 0.05, 0.05)
    T = np.eye(4)
    T[:3, 3] = p[0] + rng.normal(size=3) / 5 + np.array([0, 0, 0.2])
    d, u = _nearest(panda, q, size, T)
    assert d > 0.005  # a start apart from the arm
    for shift, touching in ((d - 0.001, False), (d + 0.001, True)):
        Tb = T.copy()
        Tb[:3, 3] += shift * u
        gap, _ = _nearest(panda, q, size, Tb)
        assert (gap <= 0) == touching and (touching or abs(gap - 0.001) < 2e-4), gap
        scene = Scene([Scene.box("b", size, Tb[:3, 3])])
        assert SceneChecker(panda, scene).in_collision(q[None])[0] == touching


def test_the_hand_check_agrees_with_the_whole_arm_check(panda, rng):
    """At poses of random configurations, a hand that touches the scene means the arm does
    (the hand is part of it); the hand check never says blocked where the arm is free."""
    scene = Scene(
        [
            Scene.box("table", [0.8, 1.2, 0.04], [0.6, 0.0, 0.2]),
            Scene.sphere("ball", 0.1, [0.3, 0.3, 0.5]),
        ]
    )
    chk = SceneChecker(panda, scene)
    q = panda.sample_q(rng, 400)
    R, p = panda.fk_pin(q)
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    hand, arm = chk.hand_blocked(T[:, :3, :3], T[:, :3, 3]), chk.in_collision(q)
    assert hand.sum() > 5 and not (hand & ~arm).any()


def test_a_scene_touching_the_base_link_is_reported_and_not_checked(panda):
    """A table the robot stands on touches its base link, which cannot move: that pair is
    reported (base_contacts), not counted against every configuration."""
    scene = Scene([Scene.box("table", [1.0, 1.0, 0.04], [0.0, 0.0, -0.015])])
    chk = SceneChecker(panda, scene)
    assert chk.base_contacts == [("panda_link0_0", "table")]
    assert not chk.in_collision(panda.reference_q[None])[0]


def test_world_frame_scene_with_a_moved_base_equals_the_base_frame_scene(panda, rng):
    yaw, base = 0.7, np.array([0.4, -0.3, 0.1])
    T_wb = np.eye(4)
    T_wb[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T_wb[:3, 3] = base
    in_base = Scene(
        [
            Scene.box("b", [0.3, 0.3, 0.3], [0.5, 0.2, 0.4]),
            Scene.cylinder("c", 0.05, 0.6, [0.2, -0.4, 0.3]),
        ]
    )
    world = Scene(tuple(o.moved(T_wb) for o in in_base.objects), frame="world")
    q = panda.sample_q(rng, 500)
    a = SceneChecker(panda, in_base).in_collision(q)
    b = SceneChecker(panda, world.in_base(T_wb)).in_collision(q)
    assert a.sum() > 20 and np.array_equal(a, b)
    with pytest.raises(ValueError, match="world-frame"):
        SceneChecker(panda, world)


GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "contact_batch.npy"


def test_a_shallow_contact_among_other_configurations_is_still_a_contact(panda):
    """A batch of 95 configurations one solve() verified in the workbench (golden data): in
    row 61 link 6 is 2.1 mm into the shelf (coal's distance on the exact mesh). Checked in
    one call after the others, pinocchio's cached GJK guess reported it free, an unverified
    ok; every row agrees with a stateless coal check of its own now."""
    scene = Scene.load("conf/scene/workbench.yaml")
    q = np.load(GOLDEN)  # in the order solve() checked them
    want = np.array([_touching(panda, qi, scene) for qi in q])
    assert want[61]
    for threads in (1, 2):
        assert np.array_equal(SceneChecker(panda, scene, threads=threads).in_collision(q), want)


def _touching(robot, q, scene) -> bool:
    """Stateless: does any moving link touch any object (coal.collide, exact meshes)?"""
    import coal

    from pipeline.kinematics.contact import geometry

    geom, gdata = _placements(robot, q)
    for i, o in enumerate(geom.geometryObjects):
        if o.parentJoint == 0:
            continue
        M = gdata.oMg[i]
        for so in scene.objects:
            req, res = coal.CollisionRequest(), coal.CollisionResult()
            if coal.collide(
                o.geometry,
                coal.Transform3s(M.rotation, M.translation),
                geometry(so),
                coal.Transform3s(so.pose[:3, :3], so.pose[:3, 3]),
                req,
                res,
            ):
                return True
    return False
