import numpy as np
import torch

from pipeline.ik import IKOptions, Solver, solve_multistart
from pipeline.kinematics import pose
from pipeline.kinematics.collision import SelfCollisionChecker


def _reachable(robot, rng, n):
    chk = SelfCollisionChecker(robot, convex_hulls=False)
    q = robot.sample_q(rng, 3 * n)
    q = q[~chk.in_collision(q)][:n]
    return q, robot.fk(q), chk


def test_solver_errors_use_the_robot_layer(panda, rng):
    s = Solver(panda)
    q = panda.sample_q(rng, 10)
    x = panda.fk(q)
    R_t, p_t = s.targets(x)
    e, J = s.errors(torch.from_numpy(q), R_t, p_t)
    assert e.abs().max() < 1e-9
    assert np.allclose(J.numpy(), panda.fk_jacobian(q)[2])


def test_multistart_converges_on_reachable_poses(panda, rng):
    _q, x, chk = _reachable(panda, rng, 150)
    s = Solver(panda)
    seeds = panda.sample_q(rng, 150 * 200).reshape(150, 200, 7)
    res = solve_multistart(s, x, seeds, IKOptions(), accept=lambda qq: ~chk.in_collision(qq))
    assert res.found.mean() >= 0.99
    sol = res.q[res.found]
    assert panda.within_limits(sol).all()
    assert not chk.in_collision(sol).any()
    R, p = panda.fk_pin(sol)  # verified with pinocchio's own FK
    Rt, pt = pose.decode(x[res.found])
    assert np.linalg.norm(p - pt, axis=1).max() < 1e-3
    ang = np.arccos(np.clip((np.trace(Rt.transpose(0, 2, 1) @ R, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert ang.max() < 1e-2
    assert (res.restarts[res.found] >= 1).all() and res.restarts.max() <= 200


def test_single_start_result_fields_and_limits(panda, rng):
    q, x, _ = _reachable(panda, rng, 200)
    s = Solver(panda)
    res = s.solve(x, panda.sample_q(rng, 200), IKOptions(max_iters=100))
    assert res.q.shape == (200, 7) and res.iters.max() <= 100
    assert panda.within_limits(res.q).all()
    ok = res.converged
    assert 0.2 < ok.mean() < 0.9  # a random seed alone often fails: why multi-start exists
    assert (res.pos_err[ok] < 1e-3).all() and (res.rot_err[ok] < 1e-2).all()
    # seeds near the answer converge in a few iterations
    near = s.solve(x, q + rng.normal(scale=0.02, size=q.shape), IKOptions(max_iters=5))
    assert near.converged.mean() > 0.95
    assert s.solve(x, q, IKOptions(max_iters=0)).converged.all()


def test_unreachable_target_stops_unconverged(panda):
    x = pose.encode(np.eye(3)[None], np.array([[3.0, 0.0, 0.5]]))
    s = Solver(panda)
    res = s.solve(x, panda.reference_q[None], IKOptions(max_iters=200, stall_iters=10))
    assert not res.converged[0] and res.iters[0] < 200 and res.pos_err[0] > 1.5
