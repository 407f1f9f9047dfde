"""GeoFIK, the closed-form peer: its answers pass solve()'s checks (verified here
independently), its C++ chatter never reaches stdout, and it refuses other robots."""

import numpy as np
import pytest

from pipeline.baselines import geofik

pytestmark = pytest.mark.skipif(not geofik.available(), reason="geofikpy not installed")


@pytest.fixture(scope="module")
def solver(panda, panda_cfg):
    from pipeline.solve import Verifier

    return geofik.GeoFIK(panda, Verifier(panda), panda_cfg.ik.pos_tol, panda_cfg.ik.rot_tol)


def test_sweep_order_is_a_spreading_permutation():
    for n in (1, 5, 64, 100):
        order = geofik.sweep_order(n)
        assert sorted(order) == list(range(n))
    assert list(geofik.sweep_order(8)[:3]) == [0, 4, 2]  # the first values spread out


def test_solutions_are_verified_and_distinct(solver, panda, panda_cfg):
    from pipeline import metrics
    from pipeline.kinematics.collision import SelfCollisionChecker

    rng = np.random.default_rng(3)
    exact = SelfCollisionChecker(panda, convex_hulls=False)
    q = panda.sample_q(rng, 200)
    q = q[~exact.in_collision(q)][:20]
    x = panda.fk(q)
    res = solver.solve(x, k=4)
    assert res.found.mean() >= 0.9 and (res.n <= 4).all()
    for i in np.flatnonzero(res.found):
        sols = res.q[i, : res.n[i]]
        pe, re = metrics.pose_errors(panda, sols, np.repeat(x[i : i + 1], len(sols), 0))
        assert (pe <= panda_cfg.ik.pos_tol).all() and (re <= panda_cfg.ik.rot_tol).all()
        assert panda.within_limits(sols).all() and not exact.in_collision(sols).any()
        d = np.linalg.norm(sols[:, None] - sols[None], axis=-1)[np.triu_indices(len(sols), 1)]
        assert (d >= geofik.DISTINCT_RAD).all()
        assert np.isnan(res.q[i, res.n[i] :]).all()
    assert (res.first_seconds[res.found] <= res.seconds[res.found]).all()


def test_unreachable_pose_finds_nothing_and_prints_nothing(solver, panda, capfd):
    from pipeline.kinematics.pose import encode

    far = encode(np.eye(3)[None], np.array([[2.0, 0.0, 0.5]]))  # 2 m away: beyond reach
    res = solver.solve(far, k=1)
    assert not res.found[0] and np.isnan(res.first_seconds[0])
    out = capfd.readouterr().out
    assert "unable to assembly" not in out and out == ""


def test_refuses_another_robot(ur5):
    from pipeline.errors import PipelineError

    assert not geofik.available(ur5)
    with pytest.raises(PipelineError, match="Panda"):
        geofik.GeoFIK(ur5, None, 1e-3, 1e-2)
