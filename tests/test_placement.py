"""Base placement's pure parts: the candidate grid, the task poses seen from a base (checked
against the 4x4 algebra), the scan's scores, distinct certified positions, the demo set."""

import numpy as np

from pipeline import placement as PL


def test_base_grid_is_position_major():
    b = PL.base_grid((0.0, 0.2), (-0.1, 0.1), 0.1, yaws=4, heights=(0.0, 0.3))
    assert b.shape == (3 * 3 * 2 * 4, 4)
    assert np.allclose(b[:4, :3], b[0, :3]) and np.allclose(b[:4, 3], np.arange(4) * np.pi / 2)
    assert np.isclose(b[:, 0].max(), 0.2) and np.isclose(b[:, 1].min(), -0.1)


def test_tasks_in_base_match_the_transform_algebra(rng):
    from pipeline.grasps import check_rigid
    from pipeline.kinematics.pose import decode, random_rotations

    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = random_rotations(rng, 5), rng.uniform(-1, 1, (5, 3))
    check_rigid(T)
    bases = np.c_[rng.uniform(-1, 1, (3, 3)), rng.uniform(0, 2 * np.pi, 3)]
    x = PL.tasks_in_base(bases, T)
    R, p = decode(x)
    ref = np.linalg.inv(PL.base_transform(bases))[:, None] @ T[None]  # (B,T,4,4)
    assert np.allclose(R, ref[..., :3, :3].reshape(-1, 3, 3), atol=1e-12)
    assert np.allclose(p, ref[..., :3, 3].reshape(-1, 3), atol=1e-12)


def test_scan_scores_and_ranking(rng):
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = [0.2, 0.4, 0.6, 0.8]  # tasks along world x

    def classify(x):  # feasible within 0.5 m of the base; score = 0.5 - distance
        d = np.linalg.norm(x[:, :3], axis=1)
        return 0.5 - d, d <= 0.5

    bases = np.array([[0.0, 0, 0, 0], [0.5, 0, 0, 0], [0.5, 0, 0, 1.0], [3.0, 0, 0, 0]])
    for batch in (1, 3, 100):
        frac, margin = PL.scan(classify, bases, T, 0.0, batch=batch)
        assert np.allclose(frac, [0.5, 1.0, 1.0, 0.0])
    order = PL.rank(frac, margin)
    assert set(order[:2]) == {1, 2} and order[-1] == 3
    assert list(PL.distinct_positions(bases, order, 3)) == [order[0], 0, 3]  # 1 and 2 share a spot


def test_demo_tasks_are_rigid_and_in_front_of_the_region():
    from pipeline.grasps import check_rigid

    T = check_rigid(PL.demo_tasks())
    assert len(T) == 41 and (T[:, 0, 3] > 0.75).all()  # on and above the bench, beyond x = 0.75
    assert (T[:, 2, 3] >= 0.45).all()  # every grasp clear of the bench top (z = 0.4 m)
