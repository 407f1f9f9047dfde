import numpy as np

from pipeline.ik.dls import IKOptions, Solver
from pipeline.ik.multistart import solve_multistart
from pipeline.kinematics import pose
from pipeline.kinematics.collision import SelfCollisionChecker
from tests.conftest import conf_defaults


def _reachable(robot, rng, n):
    chk = SelfCollisionChecker(robot, convex_hulls=False)
    q = robot.sample_q(rng, 3 * n)
    q = q[~chk.in_collision(q)][:n]
    return q, robot.fk(q), chk


def test_solver_errors_use_the_robot_layer(panda, rng):
    s = Solver(panda)
    q = panda.sample_q(rng, 10)
    x = panda.fk(q)
    e, J = s.errors(q, *pose.decode(x))
    assert np.abs(e).max() < 1e-9
    assert np.allclose(J, panda.fk_jacobian(q)[2])


def test_multistart_converges_on_reachable_poses(panda, rng):
    _q, x, chk = _reachable(panda, rng, 150)
    s = Solver(panda)
    seeds = panda.sample_q(rng, 150 * 200).reshape(150, 200, 7)
    res = solve_multistart(
        s,
        x,
        seeds,
        IKOptions.from_config(conf_defaults().ik),
        accept=lambda qq: ~chk.in_collision(qq),
    )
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
    res = s.solve(
        x, panda.sample_q(rng, 200), IKOptions.from_config(conf_defaults().ik, max_iters=100)
    )
    assert res.q.shape == (200, 7) and res.iters.max() <= 100
    assert panda.within_limits(res.q).all()
    ok = res.converged
    assert 0.2 < ok.mean() < 0.9  # a random seed alone often fails: why multi-start exists
    assert (res.pos_err[ok] < 1e-3).all() and (res.rot_err[ok] < 1e-2).all()
    # seeds near the answer converge in a few iterations
    near = s.solve(
        x,
        q + rng.normal(scale=0.02, size=q.shape),
        IKOptions.from_config(conf_defaults().ik, max_iters=5),
    )
    assert near.converged.mean() > 0.95
    assert s.solve(x, q, IKOptions.from_config(conf_defaults().ik, max_iters=0)).converged.all()


def test_unreachable_target_stops_unconverged(panda):
    x = pose.encode(np.eye(3)[None], np.array([[3.0, 0.0, 0.5]]))
    s = Solver(panda)
    res = s.solve(
        x,
        panda.reference_q[None],
        IKOptions.from_config(conf_defaults().ik, max_iters=200, stall_iters=10),
    )
    assert not res.converged[0] and res.iters[0] < 200 and res.pos_err[0] > 1.5


def _lm_case(panda, rng, n=300, noise=0.3):
    """Targets x (n,9) of in-limit configurations and seeds within ``noise`` rad of them."""
    q = panda.sample_q(rng, n)
    seeds = np.clip(q + rng.uniform(-noise, noise, q.shape), panda.lower, panda.upper)
    return q, panda.fk(q), seeds


def test_levenberg_marquardt_converges_and_reports_true_errors(panda, rng):
    from pipeline.ik.lm import levenberg_marquardt
    from pipeline.metrics import pose_errors

    _q, x, seeds = _lm_case(panda, rng)
    cfg = conf_defaults().ik
    res = levenberg_marquardt(Solver(panda), x, seeds, 10, cfg.pos_tol, cfg.rot_tol)
    assert res.converged.mean() > 0.95  # seeds within 0.3 rad of a solution
    pe, re = pose_errors(panda, res.q, x)  # pinocchio's FK, not our chain
    assert np.allclose(pe, res.pos_err, atol=1e-9) and np.allclose(re, res.rot_err, atol=1e-7)
    ok = res.converged
    assert (pe[ok] < cfg.pos_tol).all() and (re[ok] < cfg.rot_tol).all()
    assert panda.within_limits(res.q).all()


def test_levenberg_marquardt_never_increases_the_error(panda, rng):
    """A step is kept only if it lowers the scaled error: from random seeds (far from any
    solution) every final error is at most the seed's."""
    from pipeline.ik.lm import levenberg_marquardt

    x = panda.fk(panda.sample_q(rng, 200))
    seeds = panda.sample_q(rng, 200)
    cfg = conf_defaults().ik
    s = Solver(panda)
    r0 = levenberg_marquardt(s, x, seeds, 0, cfg.pos_tol, cfg.rot_tol)
    cost = lambda r: (r.pos_err / cfg.pos_tol) ** 2 + (r.rot_err / cfg.rot_tol) ** 2  # noqa: E731
    prev = cost(r0)
    for it in (1, 2, 5):
        r = levenberg_marquardt(s, x, seeds, it, cfg.pos_tol, cfg.rot_tol)
        assert (cost(r) <= prev + 1e-6).all()
        prev = cost(r)


def test_converged_at_equals_separate_runs(panda, rng):
    """converged_within(i) of one 10-iteration run equals a run with budget i."""
    from pipeline.ik.lm import levenberg_marquardt

    _q, x, seeds = _lm_case(panda, rng, 200, noise=0.6)
    s, cfg = Solver(panda), conf_defaults().ik
    long = levenberg_marquardt(s, x, seeds, 10, cfg.pos_tol, cfg.rot_tol)
    for i in (0, 1, 2, 5):
        assert (
            levenberg_marquardt(s, x, seeds, i, cfg.pos_tol, cfg.rot_tol).converged
            == long.converged_within(i)
        ).all()
    assert long.converged_within(2).mean() < long.converged_within(10).mean() > 0.5


def test_a_seed_on_a_limit_slides_along_it(panda):
    """A solution next to joint 4's upper limit, seeded beyond it (clamped onto the limit):
    freezing the blocked joint lets the others reach the target."""
    from pipeline.ik.lm import levenberg_marquardt

    q = np.array([[0.3, 0.2, -0.2, panda.upper[3] - 0.05, 0.3, 1.8, 0.4]])
    seed = q.copy()
    seed[0, 3] = panda.upper[3] + 0.4  # beyond: clamped to the limit at the start
    seed[0, [0, 1]] += 0.15
    res = levenberg_marquardt(
        Solver(panda), panda.fk(q), seed, 20, conf_defaults().ik.pos_tol, conf_defaults().ik.rot_tol
    )
    assert res.converged[0] and panda.within_limits(res.q).all()


def _reference_dls(robot, x, seeds, opts):
    """Solver.solve's algorithm, one row at a time in NumPy on the robot layer's FK and
    Jacobian (the torch chain, itself checked against pinocchio): the kernel's reference."""
    import pinocchio as pin

    R_t, p_t = pose.decode(x)
    out = []
    for i, q in enumerate(np.clip(seeds, robot.lower, robot.upper)):
        best, since, it = np.inf, 0, 0
        while True:
            R, p, J = robot.fk_jacobian(q[None])
            e = np.r_[p_t[i] - p[0], pin.log3(R_t[i] @ R[0].T)]
            ep, ew = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
            ok = ep < opts.pos_tol and ew < opts.rot_tol
            score = ep / opts.pos_tol + ew / opts.rot_tol
            best, since = (score, 0) if score < 0.99 * best else (best, since + 1)
            if ok or since > opts.stall_iters or it >= opts.max_iters:
                break
            J = J[0]
            dq = J.T @ np.linalg.solve(J @ J.T + opts.damping**2 * np.eye(6), e)
            dq *= min(1.0, opts.max_step / max(np.linalg.norm(dq), 1e-12))
            q, it = np.clip(q + dq, robot.lower, robot.upper), it + 1
        out.append((q, it, ok))
    return out


def test_the_kernels_damped_least_squares_is_the_reference_algorithm(panda, rng):
    """Row by row against a NumPy reference: the same iterations, stops and solutions."""
    q, x, _ = _reachable(panda, rng, 40)
    seeds = np.r_[q[:20] + rng.normal(scale=0.3, size=(20, 7)), panda.sample_q(rng, 20)]
    opts = IKOptions.from_config(conf_defaults().ik, max_iters=60)
    res = Solver(panda).solve(x, seeds, opts)
    ref = _reference_dls(panda, x, seeds, opts)
    assert 5 < res.converged.sum() < 40 and (res.iters == 60).any()  # every way a row stops
    q_ref, it_ref, ok_ref = (np.array(v) for v in zip(*ref, strict=True))
    same = res.iters == it_ref
    assert same.mean() >= 0.95  # a long run may part by rounding at a 1% stall comparison
    np.testing.assert_array_equal(res.converged[same], ok_ref[same])
    np.testing.assert_allclose(res.q[same & ok_ref], q_ref[same & ok_ref], atol=1e-8)
