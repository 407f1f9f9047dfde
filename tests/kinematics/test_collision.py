import numpy as np

from pipeline.kinematics.collision import SelfCollisionChecker


def test_panda_known_collision_and_default_pose(panda):
    for convex in (False, True):
        c = SelfCollisionChecker(panda, convex_hulls=convex)
        assert c.n_pairs > 0
        q = np.array(
            [panda.reference_q, [0, 1.5, 0, -3.0, 0, 0.0, 0], [0, -0.3, 0, -3.0, 0, 0.2, 0]]
        )
        assert c.in_collision(q).tolist() == [False, True, True]


def test_convex_hulls_only_reject_more(panda, ur5, rng):
    for robot in (panda, ur5):
        q = robot.sample_q(rng, 3000)
        exact = SelfCollisionChecker(robot, convex_hulls=False).in_collision(q)
        hull = SelfCollisionChecker(robot, convex_hulls=True).in_collision(q)
        assert not (exact & ~hull).any()
        assert 0.01 < exact.mean() < 0.5


def test_threads_give_same_answer(panda, rng):
    q = panda.sample_q(rng, 2000)
    a = SelfCollisionChecker(panda, threads=1).in_collision(q)
    b = SelfCollisionChecker(panda, threads=2).in_collision(q)
    assert (a == b).all()
