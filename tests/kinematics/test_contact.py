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


def _touching_any(robot, q, scene) -> np.ndarray:
    return np.array([_touching(robot, qi, scene) for qi in q])


def test_many_objects_in_several_pools_answer_as_coal_does(panda, rng, monkeypatch):
    """Objects go in pools of GROUP_OBJECTS (pinocchio's cost grows with the square of a
    pool's size): split into four, the answers are coal's stateless ones; objects beyond the
    robot's reach are paired with nothing."""
    from pipeline.kinematics import contact

    monkeypatch.setattr(contact, "GROUP_OBJECTS", 40)
    boxes = [
        Scene.box(f"b{i}", [0.04] * 3, rng.uniform([-0.7, -0.7, 0], [0.7, 0.7, 1.0]))
        for i in range(150)
    ]
    far = [Scene.box(f"far{i}", [0.04] * 3, [20.0 + i, 0, 0]) for i in range(5)]
    scene = Scene(tuple(boxes + far))
    chk = SceneChecker(panda, scene)
    assert len(chk._groups) == 4 and len(chk._near) == 150
    q = panda.sample_q(rng, 60)
    want = _touching_any(panda, q, Scene(tuple(boxes)))
    assert 5 < want.sum() < 60 and np.array_equal(chk.in_collision(q), want)


def test_a_moved_object_reuses_the_pools_and_answers_as_a_fresh_checker(panda, rng):
    """move() keeps the objects' contents: the new scene's checker finds the same pools and
    writes the new placement into them; its answers are those of a checker built from
    nothing, and the old scene's answers stay its own."""
    from pipeline.kinematics import contact

    s0 = Scene(
        [Scene.box("a", [0.3, 0.3, 0.3], [0.5, 0.0, 0.5]), Scene.sphere("b", 0.1, [0.3, 0.3, 0.3])]
    )
    s1 = s0.move("a", [0.2, -0.4, 0.4])
    c0, c1 = SceneChecker(panda, s0), SceneChecker(panda, s1)
    assert c0._groups[0][0] is c1._groups[0][0]  # one pool, two placements
    q = panda.sample_q(rng, 200)
    a0, a1 = c0.in_collision(q), c1.in_collision(q)
    assert not np.array_equal(a0, a1)
    for _ in range(2):  # alternating queries rewrite the placements each time
        assert np.array_equal(c0.in_collision(q), a0) and np.array_equal(c1.in_collision(q), a1)
    contact._groups.clear()
    assert np.array_equal(SceneChecker(panda, s1).in_collision(q), a1)
    assert np.array_equal(a1, _touching_any(panda, q[:40], s1).tolist() + list(a1[40:]))


def test_padding_counts_as_contact_within_its_distance(panda, seed=4):
    rng = np.random.default_rng(seed)
    q = panda.sample_q(rng, 1)[0]
    _, p = panda.fk_pin(q[None])
    T = np.eye(4)
    T[:3, 3] = p[0] + np.array([0, 0, 0.25])
    d, u = _nearest(panda, q, (0.05,) * 3, T)
    T[:3, 3] += (d - 0.01) * u  # 1 cm from the arm
    box = Scene.box("b", (0.05,) * 3, T[:3, 3])
    assert not SceneChecker(panda, Scene([box])).in_collision(q[None])[0]
    from dataclasses import replace

    for pad, hit in ((0.005, False), (0.015, True)):
        assert (
            SceneChecker(panda, Scene([replace(box, padding=pad)])).in_collision(q[None])[0] == hit
        )


def test_a_cloud_blocks_what_its_surface_blocks(panda, rng):
    """A box's surface sampled at 5 mm, as a cloud at 1 cm: configurations that touch the
    solid box's surface region touch the cloud, and those 3 cm clear of it do not."""
    size, centre = np.array([0.3, 0.4, 0.3]), np.array([0.45, 0.0, 0.35])
    g = np.stack(
        np.meshgrid(*[np.arange(-h, h + 1e-9, 0.005) for h in size / 2], indexing="ij"), -1
    ).reshape(-1, 3)
    surface = g[(np.abs(np.abs(g) - size / 2) < 1e-9).any(1)] + centre
    cloud = Scene([Scene.points("cloud", surface, 0.01)])
    solid = SceneChecker(panda, Scene([Scene.box("b", size, centre)]))
    grown = SceneChecker(panda, Scene([Scene.box("b", size + 0.06, centre)]))
    q = panda.sample_q(rng, 400)
    hit = SceneChecker(panda, cloud).in_collision(q)
    inside_free = solid.in_collision(q) & ~hit  # a link wholly inside the box: a hollow cloud
    assert hit.sum() > 20 and not (hit & ~grown.in_collision(q)).any()
    assert inside_free.sum() <= 0.05 * hit.sum()


def test_the_self_filter_drops_the_points_on_the_arm(panda):
    q = panda.reference_q
    import pinocchio as pin

    geom = panda.collision_model
    data, gdata = panda.pin_model.createData(), pin.GeometryData(geom)
    pin.updateGeometryPlacements(panda.pin_model, data, geom, gdata, q)
    on_arm = np.array([gdata.oMg[i].translation for i in range(len(geom.geometryObjects))])
    away = np.array([[0.6, 0.5, 0.2], [-0.5, -0.5, 0.3]])
    pts = np.vstack([on_arm, away])
    obj = Scene.points("c", pts, 0.01, self_filter_q=q)
    from pipeline.kinematics.contact import self_filtered

    kept = self_filtered(panda, obj)
    assert len(kept) == 2 and np.allclose(kept, away)
    assert not SceneChecker(panda, Scene([obj])).in_collision(q[None])[0]
    assert SceneChecker(panda, Scene([Scene.points("c", pts, 0.01)])).in_collision(q[None])[0]


def test_a_floor_the_robot_stands_on_does_not_block_its_footprint(panda):
    from pipeline.kinematics.contact import footprint_blocked

    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, 3] = [3.0, 0, 0]
    floor = Scene([Scene.box("floor", [10, 10, 0.1], [0, 0, -0.05])], frame="world")
    slab = Scene([Scene.box("slab", [0.5, 0.5, 0.08], [0, 0, 0.04])], frame="world")
    assert not footprint_blocked(panda, floor, T).any()
    assert footprint_blocked(panda, slab, T).tolist() == [True, False]


def test_a_forked_child_checks_serially_and_returns(panda, rng):
    """pinocchio's parallel checks use GNU OpenMP's pool, which never returns in a fork's
    child once the parent used it: a child checks on one thread."""
    import multiprocessing as mp

    scene = Scene([Scene.box("b", [0.3, 0.3, 0.3], [0.5, 0.0, 0.5])])
    chk = SceneChecker(panda, scene, threads=2)
    q = panda.sample_q(rng, 64)
    want = chk.in_collision(q)  # the parent's pool has run its threads
    ctx = mp.get_context("fork")
    out = ctx.Queue()
    child = ctx.Process(target=lambda: out.put(chk.in_collision(q).tolist()))
    child.start()
    child.join(60)
    alive = child.is_alive()
    if alive:
        child.kill()
    assert not alive and out.get(timeout=5) == want.tolist()


def test_a_mesh_changed_after_its_scene_was_read_is_refused_not_swapped(
    panda, tmp_path, monkeypatch
):
    """The checker loads the content the object was read with: a file rewritten since (and
    evicted from the mesh cache) is one line, never the new mesh under the old digest."""
    import time

    from pipeline import shapes
    from pipeline.errors import PipelineError
    from tests.test_scene import write_stl

    write_stl(tmp_path / "m.stl", 0.1)
    scene = Scene([Scene.mesh("m", tmp_path / "m.stl", position=(0.5, 0, 0.4))])
    time.sleep(0.01)
    write_stl(tmp_path / "m.stl", 0.3)
    shapes._meshes.clear()
    from pipeline.kinematics import contact

    contact._geometries.clear()
    with pytest.raises(PipelineError, match="changed since the scene was read"):
        SceneChecker(panda, scene)
