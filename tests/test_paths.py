"""Paths: the search over branches on scripted steps (a dead first beam, a jump, a scene's
contact, contact between waypoints), solve_path() and solve(near=) on the smoke model with
every waypoint checked by pinocchio and coal here, and bad input as one line."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import paths as P
from pipeline.errors import PipelineError


def _steps(starts, track, free=None, alone=True, has_scene=False, fresh=None):
    return P.Steps(
        starts=lambda t: starts if t == 0 else (fresh if fresh is not None else np.zeros((0, 2))),
        track=track,
        near=lambda t, q: (q, np.zeros(len(q), bool)),
        alone=lambda t: alone,
        free=free or (lambda q: np.ones(len(q), bool)),
        has_scene=has_scene,
    )


def test_a_dead_first_beam_is_followed_by_the_next():
    """Branches starting left of 0 die at waypoint 3; the second beam's (right of 0) live."""
    starts = np.array([[-1.0, 0], [-0.9, 0], [1.0, 0], [1.1, 0]])

    def track(t, q):
        return q + 0.01, ~((q[:, 0] < 0) & (t >= 3))

    res = P.follow(10, 2, _steps(starts, track), max_step=0.1, width=8, beam=2)
    assert res.followed and res.fraction == 1.0 and res.branches == 4
    assert np.allclose(res.q[0], [1.0, 0]) and np.allclose(res.q[-1], [1.09, 0.09])
    one = P.follow(10, 2, _steps(starts[:2], track), max_step=0.1, width=8, beam=2)
    assert (
        one.broken_at == 3
        and one.reason == "unreachable"
        and one.ok.tolist() == [True] * 3 + [False] * 7
    )
    assert one.fraction == 0.3 and np.allclose(one.q[3:], 0)


def test_reasons_name_the_break():
    starts = np.array([[0.0, 0.0]])
    far = _steps(
        starts, lambda t, q: (q + 1.0, np.ones(len(q), bool)), fresh=np.array([[5.0, 5.0]])
    )
    res = P.follow(5, 2, far, max_step=0.1, width=4)
    assert (res.broken_at, res.reason) == (1, "jump")
    blocked = _steps(starts, lambda t, q: (q, np.full(len(q), t < 2)), alone=True, has_scene=True)
    assert P.follow(5, 2, blocked, max_step=0.1, width=4).reason == "contact"
    nothing = _steps(np.zeros((0, 2)), lambda t, q: (q, np.ones(len(q), bool)))
    assert P.follow(5, 2, nothing, max_step=0.1, width=4).broken_at == 0


def test_contact_between_waypoints_breaks_the_path():
    starts = np.array([[0.0, 0.0]])
    wall = lambda q: ~((q[:, 0] > 0.31) & (q[:, 0] < 0.33))  # noqa: E731 (a thin obstacle)
    steps = _steps(starts, lambda t, q: (q + 0.1, np.ones(len(q), bool)), free=wall)
    assert P.follow(6, 2, steps, 0.2, 4).followed  # the waypoints themselves are free
    res = P.follow(6, 2, steps, 0.2, 4, check_between=0.005)
    assert (res.broken_at, res.reason) == (4, "contact") and res.ok.sum() == 4


def test_branches_that_meet_are_merged():
    q = np.array([[0, 0], [0.0001, 0], [1, 1]])
    assert P._merge_index(q, np.array([0.0, 0.1, 0.2]), 8).tolist() == [0, 2]


def _followable(robot, rng, T=30):
    from pipeline.kinematics.collision import SelfCollisionChecker

    chk = SelfCollisionChecker(robot, convex_hulls=False)
    while True:
        a = robot.sample_q(rng, 1)[0]
        d = rng.normal(size=robot.nq)
        q = a + np.linspace(0, 0.8, T)[:, None] * d / np.linalg.norm(d)
        if robot.within_limits(q).all() and not chk.in_collision(q).any():
            return q, robot.fk(q)


def _verified(robot, m, res, X, scene=None):
    """Every waypoint of the prefix checked here: pinocchio FK, limits, exact meshes."""
    from pipeline import metrics
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.contact import SceneChecker

    q = res.q[res.ok]
    pe, re = metrics.pose_errors(robot, q, X[res.ok])
    ik = m.config["ik"]
    assert (pe <= ik["pos_tol"] + 1e-9).all() and (re <= ik["rot_tol"] + 1e-9).all()
    assert robot.within_limits(q).all()
    assert not SelfCollisionChecker(robot, convex_hulls=False).in_collision(q).any()
    if scene is not None:
        assert not SceneChecker(robot, scene).in_collision(q).any()
    if len(q) > 1:
        assert np.abs(np.diff(q, axis=0)).max() <= 0.25 + 1e-9


@pytest.fixture(scope="module")
def model(smoke_run):
    from pipeline.models.api import ReachabilityModel

    return ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)


def test_solve_path_follows_a_followable_path_and_every_waypoint_is_verified(model, panda):
    rng = np.random.default_rng(11)
    for _ in range(3):
        _, X = _followable(panda, rng)
        res = model.solve_path(X)
        assert res.followed and res.ok.all()
        _verified(panda, model, res, X)
    T = np.tile(np.eye(4), (len(X), 1, 1))  # the same path as (T, 4, 4) transforms
    R, p = panda.fk_pin(panda.check_q(res.q))
    T[:, :3, :3], T[:, :3, 3] = R, p
    assert model.solve_path(T).followed


def test_a_leaving_path_keeps_its_verified_prefix_and_names_the_break(model, panda):
    rng = np.random.default_rng(2)
    _, X = _followable(panda, rng)
    out = np.repeat(X[:1], 40, axis=0)
    d = np.array([out[0, 0], out[0, 1], 0.0])
    out[:, :3] += np.linspace(0, 1.5, 40)[:, None] * d / np.linalg.norm(d)
    res = model.solve_path(out)
    assert not res.followed and res.reason in ("unreachable", "jump") and 0 < res.fraction < 1
    assert res.ok[: res.broken_at].all() and not res.ok[res.broken_at :].any()
    _verified(panda, model, res, out)


def test_a_wall_across_the_path_is_contact(model, panda):
    from pipeline.scene import Scene

    rng = np.random.default_rng(5)
    _, X = _followable(panda, rng)
    t = len(X) // 2
    wall = Scene([Scene.sphere("ball", 0.06, X[t, :3])])  # around the hand at waypoint t
    res = model.solve_path(X, scene=wall)
    assert not res.followed and res.reason == "contact" and res.broken_at <= t
    _verified(panda, model, res, X, wall)


def test_solve_near_q_returns_the_solution_on_its_branch(model, panda):
    rng = np.random.default_rng(7)
    q, X = _followable(panda, rng)
    sol = model.solve(X[1:], k=1, near=q[:-1])
    gap = np.abs(sol.q[:, 0] - q[:-1]).max(1)
    assert sol.ok[:, 0].all() and (gap <= 0.25).mean() >= 0.95
    many = model.solve(X[5:6], k=4, near=q[4])
    d = np.linalg.norm(many.q[0][many.ok[0]] - q[4], axis=1)
    assert len(d) >= 2 and (np.diff(d) >= -1e-12).all()  # nearest first


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda m, X, q: m.solve_path(X[:1]), "2 or more"),
        (lambda m, X, q: m.solve_path(np.full_like(X, np.nan)), "nan"),
        (lambda m, X, q: m.solve_path(X[:, :5]), "shape"),
        (lambda m, X, q: m.solve_path(X, max_step=0), "max_step"),
        (lambda m, X, q: m.solve_path(X, max_step=-1), "max_step"),
        (lambda m, X, q: m.solve_path(X, check_between=1.0), "check_between"),
        (lambda m, X, q: m.solve(X[:3], near=q[:2]), "near"),
        (lambda m, X, q: m.solve(X[:1], near=q[0][:3]), "near"),
        (lambda m, X, q: m.solve(X[:1], near=q[0] + 10), "limits"),
    ],
)
def test_bad_path_input_is_one_line(model, panda, call, words):
    q, X = _followable(panda, np.random.default_rng(3), T=5)
    with pytest.raises(PipelineError) as e:
        call(model, X, q)
    assert words.lower() in str(e.value).lower() and "\n" not in str(e.value)


def test_path_files_read_back(tmp_path, panda):
    from pipeline.kinematics.pose import matrix_to_quat

    q, _ = _followable(panda, np.random.default_rng(4), T=6)
    R, p = panda.fk_pin(q)
    T = np.tile(np.eye(4), (6, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    np.savez(tmp_path / "p.npz", poses=np.stack([T, T]))
    np.savetxt(
        tmp_path / "p.csv", np.c_[p, matrix_to_quat(R)], delimiter=",", header="x,y,z,qx,qy,qz,qw"
    )
    a, b = P.load_paths(tmp_path / "p.npz"), P.load_paths(tmp_path / "p.csv")
    assert a.shape == (2, 6, 9) and b.shape == (1, 6, 9) and np.allclose(a[0], b[0], atol=1e-6)
    (tmp_path / "one.csv").write_text("0.5,0,0.3,0,0,0,1\n")
    for bad, words in ((tmp_path / "one.csv", "2 or more"), (tmp_path / "x.txt", "not found")):
        with pytest.raises(PipelineError, match=words):
            P.load_paths(bad)
