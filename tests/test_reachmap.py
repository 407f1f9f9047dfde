"""The reachability map's pure parts: the grid covers every reachable hand position, poses
come centre-major, counts equal a direct count whatever the batch size."""

import numpy as np
import pytest

from pipeline import reachmap as RM


def test_grid_covers_every_reachable_position(panda, rng):
    grid = RM.reach_grid(panda.chain.reach_bound(), 0.1)
    q = panda.sample_q(rng, 5000)
    p = panda.fk(q)[:, :3]
    idx = np.rint((p - grid.origin) / grid.voxel).astype(int)
    assert (idx >= 0).all() and (idx < np.array(grid.shape)).all()
    assert grid.inside[tuple(idx.T)].all()  # the voxel of every FK position is queried
    assert grid.inside.mean() < 0.6  # a ball, not the whole cube
    assert np.allclose(grid.centres(idx), grid.origin + 0.1 * idx)


def test_bad_voxel_size_is_refused(panda):
    with pytest.raises(ValueError, match="voxel"):
        RM.reach_grid(panda.chain.reach_bound(), 0.0)


def test_counts_match_a_direct_count_for_any_batch(panda, rng):
    from pipeline.kinematics.pose import random_rotations

    centres = rng.uniform(-0.8, 0.8, (37, 3))
    rots = random_rotations(rng, 5)
    x = RM.poses_at(centres, rots)
    assert x.shape == (37 * 5, 9)
    assert np.allclose(x[5:10, :3], centres[1])  # centre-major
    rule = lambda xx: (xx[:, 2] > 0) & (xx[:, 8] > 0)  # noqa: E731  any deterministic rule
    direct = rule(x).reshape(37, 5).sum(1)
    for batch in (1, 7, 64, 10_000):
        seen = []
        got = RM.reachability_counts(rule, centres, rots, batch=batch, on_progress=seen.append)
        assert (got == direct).all() and sum(seen) == 37


def test_ik_feasible_labels_fk_poses_feasible_and_far_poses_not(panda, panda_cfg, rng):
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.pose import encode

    q = panda.sample_q(rng, 60)
    q = q[~SelfCollisionChecker(panda, convex_hulls=False).in_collision(q)][:6]
    far = encode(
        np.broadcast_to(np.eye(3), (3, 3, 3)), np.array([[2.0, 0, 0], [0, 2.5, 0], [0, 0, 3.0]])
    )
    x = np.concatenate([panda.fk(q), far])
    got = RM.ik_feasible(panda, x, panda_cfg.ik, restarts=30, max_iters=150, rng=rng)
    assert got[: len(q)].mean() >= 5 / 6 and not got[len(q) :].any()
