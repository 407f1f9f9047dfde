import numpy as np
import pytest
import torch

from pipeline.kinematics.pose import POS
from pipeline.models.api import SOLVE_ITERS, SOLVE_ROUNDS, ReachabilityModel, _PoseStreams
from pipeline.models.checkpoint import save_model
from tests.conftest import tiny_nets


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, panda):
    from pipeline.compose import compose

    cfg = compose(["profile=smoke"])
    torch.manual_seed(0)
    nets = tiny_nets(panda, residual=True, bounded=True, wrist_feature=True)
    d = tmp_path_factory.mktemp("run")
    meta = {"joint_names": panda.joint_names}
    from pipeline.stages.train_nets import model_blob

    save_model(d / "model.pt", model_blob(nets, cfg, {"rho_x": -20.0, "rho_c": -25.0}, meta))
    return d, nets


def _poses(panda, n=5):
    return panda.fk(panda.sample_q(np.random.default_rng(0), n))


def test_round_trip_reproduces_outputs(model_dir, panda):
    d, nets = model_dir
    m = ReachabilityModel.load(d, device="cpu", warmup=False)
    x = _poses(panda)
    with torch.no_grad():
        xt = torch.as_tensor(x, dtype=torch.float32)
        ref_lp = nets.log_px(xt).numpy()
        ref_q = nets.inverse(xt, torch.zeros(5, 2)).numpy()
    assert np.allclose(m.log_density(x), ref_lp, atol=1e-5)
    assert np.allclose(m.inverse(x), ref_q, atol=1e-6)
    assert m.rho_x == -20.0 and m.latent_dim == 2 and m.robot_name == "panda"


def test_shapes_and_dtypes(model_dir, panda):
    m = ReachabilityModel.load(model_dir[0], device="cpu", warmup=False)
    x = _poses(panda, 4)
    assert m.log_density(x).shape == (4,) and m.log_density(x).dtype == np.float64
    assert m.feasible(x).dtype == bool and m.feasible(x).shape == (4,)
    q = m.inverse(x)
    assert q.shape == (4, 7) and panda.within_limits(q, tol=1e-5).all()  # bounded output
    assert m.inverse(x, np.zeros((4, 2))).shape == (4, 7)
    s = m.sample_inverse(x, 3)
    assert s.shape == (4, 3, 7)
    assert np.allclose(m.sample_inverse(x, 3, seed=1), m.sample_inverse(x, 3, seed=1))
    r = m.refine(q, x, iters=2)
    assert r.shape == (4, 7)
    # refinement brings the solution closer to the pose
    e0 = np.linalg.norm(panda.fk(q)[:, :3] - x[:, :3], axis=1)
    e2 = np.linalg.norm(panda.fk(r)[:, :3] - x[:, :3], axis=1)
    assert (e2 <= e0 + 1e-9).all() and e2.mean() < e0.mean()


def test_every_pose_form_gives_the_same_answers(model_dir, panda):
    """(N, 9), (N, 4, 4) and (N, 7) xyzw describe the same poses to every query."""
    import pinocchio as pin

    from pipeline.kinematics.pose import decode

    m = ReachabilityModel.load(model_dir[0], device="cpu", warmup=False)
    x = _poses(panda, 6)
    R, p = decode(x)
    T = np.tile(np.eye(4), (6, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    pq = np.concatenate([p, np.stack([pin.Quaternion(r).coeffs() for r in R])], axis=1)
    ref = m.solve(x, k=2)
    for form in (T, pq):
        assert np.array_equal(m.feasible(form), m.feasible(x))
        np.testing.assert_allclose(m.log_density(form), m.log_density(x), atol=1e-6)
        s = m.solve(form, k=2)
        assert np.array_equal(s.ok, ref.ok)
        np.testing.assert_allclose(s.q, ref.q, atol=1e-6)


def test_bad_input_raises_value_error(model_dir, panda, tmp_path):
    m = ReachabilityModel.load(model_dir[0], device="cpu", warmup=False)
    x = _poses(panda, 2)
    with pytest.raises(ValueError, match=r"\(N, 9\)"):
        m.feasible(np.zeros((2, 8)))
    bad = x.copy()
    bad[0, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        m.log_density(bad)
    bad = x.copy()
    bad[1, 3:6] = [1, 1, 0]
    with pytest.raises(ValueError, match="orthonormal"):
        m.inverse(bad)
    with pytest.raises(ValueError, match="z"):
        m.inverse(x, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="k"):
        m.sample_inverse(x, 0)
    with pytest.raises(ValueError, match="rows"):
        m.refine(np.zeros((3, 7)), x)
    with pytest.raises(ValueError, match=r"model\.pt"):
        ReachabilityModel.load(tmp_path, warmup=False)
    (tmp_path / "model.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a readable"):
        ReachabilityModel.load(tmp_path, warmup=False)


def test_lazy_facade_import():
    import pipeline

    assert pipeline.ReachabilityModel is ReachabilityModel


def test_empty_batches_give_empty_results(model_dir):
    m = ReachabilityModel.load(model_dir[0], device="cpu", warmup=False)
    e = np.zeros((0, 9))
    assert m.log_density(e).shape == (0,) and m.feasible(e).shape == (0,)
    assert m.inverse(e).shape == (0, 7) and m.sample_inverse(e, 3).shape == (0, 3, 7)
    assert m.log_density_xz(e, np.zeros((0, 2))).shape == (0,)
    assert m.refine(np.zeros((0, 7)), e).shape == (0, 7)


def test_absurd_or_complex_input_is_refused(model_dir, panda):
    m = ReachabilityModel.load(model_dir[0], device="cpu", warmup=False)
    x = _poses(panda, 2)
    far = x.copy()
    far[0, 0] = 1e30
    with pytest.raises(ValueError, match="beyond"):
        m.feasible(far)
    far[0, 0] = 1e300
    with pytest.raises(ValueError, match="beyond"):
        m.log_density(far)
    with pytest.raises(ValueError, match="latents"):
        m.inverse(x, np.full((2, 2), 1e30))
    with pytest.raises(ValueError, match="complex"):
        m.log_density(x.astype(complex))
    with pytest.raises(ValueError, match="oversample"):
        m.sample_inverse(x, 2, oversample=0)
    with pytest.raises(ValueError, match="numbers"):
        m.feasible(np.array([["a"] * 9]))


def test_working_set_is_bounded_for_any_batch(model_dir, panda, monkeypatch):
    import pipeline.models.api as api

    m = ReachabilityModel.load(model_dir[0], device="cpu", warmup=False)
    x = _poses(panda, 7)
    ref = m.sample_inverse(x, 5, seed=3)
    lp_ref = m.log_density(x)
    seen = []
    inner = m.nets.log_pxz
    monkeypatch.setattr(m.nets, "log_pxz", lambda a, b: seen.append(len(a)) or inner(a, b))
    monkeypatch.setattr(api, "CHUNK_ROWS", 40)  # 40 rows per pass: 2 poses x 4 x 5 latents
    got = m.sample_inverse(x, 5, seed=3)
    assert max(seen) <= 40 and len(seen) == 4
    assert np.allclose(got, ref, atol=1e-6)  # the same draws, in the same order, by chunks
    monkeypatch.setattr(api, "CHUNK_ROWS", 3)
    assert np.allclose(m.log_density(x), lp_ref, atol=1e-6)


def _bench():
    from pipeline.scene import Scene

    return Scene(
        [
            Scene.box("table", [0.8, 1.2, 0.04], [0.6, 0.0, 0.15]),
            Scene.box("wall", [0.04, 1.5, 1.0], [-0.45, 0.0, 0.5]),
            Scene.sphere("ball", 0.08, [0.35, -0.35, 0.45]),
        ]
    )


def test_solve_in_a_scene_verifies_every_ok_against_the_scene(smoke_run, panda):
    """Every ok of solve(scene=) is within tolerance, within limits, self-collision-free and
    touches nothing in the scene (checked here by an independent checker); feasible(scene)
    says yes only where such a solution exists; the hand inside the table is an instant no."""
    from pipeline import metrics
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.contact import SceneChecker

    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    scene = _bench()
    rng = np.random.default_rng(3)
    q0 = panda.sample_q(rng, 300)
    x = panda.fk(q0[~SelfCollisionChecker(panda, convex_hulls=False).in_collision(q0)][:60])
    sol = m.solve(x, k=2, scene=scene)
    q = sol.q[sol.ok]
    assert len(q) > 10
    pe, re = metrics.pose_errors(panda, q, np.repeat(x, 2, axis=0)[sol.ok.ravel()])
    assert (pe <= 1e-3 + 1e-9).all() and (re <= 1e-2 + 1e-9).all() and panda.within_limits(q).all()
    assert not SelfCollisionChecker(panda, convex_hulls=False).in_collision(q).any()
    assert not SceneChecker(panda, scene).in_collision(q).any()
    free = m.solve(x, k=2)  # without the scene: some of its solutions touch the scene
    assert SceneChecker(panda, scene).in_collision(free.q[free.ok]).any()
    yes = m.feasible(x, scene=scene)
    assert yes.sum() > 0 and not (yes & ~m.feasible(x)).any()  # the classifier's no stays a no
    cert = m.solve(x, k=1, scene=scene)  # the certificate of each yes
    assert np.array_equal(cert.ok[:, 0], yes) and np.array_equal(cert.feasible, m.feasible(x))
    assert not SceneChecker(panda, scene).in_collision(cert.q[yes, 0]).any()
    for i in np.flatnonzero(yes)[:5]:  # one pose at a time: the one-pose path, verified alike
        one = m.solve(x[i : i + 1], k=1, scene=scene)
        assert not one.ok[0, 0] or not SceneChecker(panda, scene).in_collision(one.q[0]).any()
    in_table = x[:1].copy()
    in_table[0, :3] = [0.6, 0.0, 0.15]  # the hand inside the table top
    assert not m.feasible(in_table, scene=scene)[0]


def test_unsure_yes_answers_stand_only_when_solve_verifies_them(smoke_run, panda, monkeypatch):
    """feasible() answers the classifier's yes alone above verify_threshold; below it, a
    yes stands only where solve(x, k=1) verifies a solution; solve()'s ``feasible`` is the
    same answer."""
    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    rng = np.random.default_rng(5)
    x = np.vstack([_poses(panda, 40), _held_out_like(m)])
    x = np.vstack([x, pose_noise(x, rng)])  # some of them infeasible
    score, alone = m.feasibility_score(x), m.feasibility_score(x) >= m.feasibility_threshold
    assert m.verify_threshold >= m.feasibility_threshold
    monkeypatch.setattr(m, "_verify_above", m.feasibility_threshold)  # nothing verified
    assert np.array_equal(m.feasible(x), alone)
    monkeypatch.setattr(m, "_verify_above", np.inf)  # every yes verified
    ok = np.zeros(len(x), bool)
    ok[alone] = m._solve(
        x[alone], 1, SOLVE_ITERS, 2, SOLVE_ROUNDS, _PoseStreams(x[alone]), None
    ).ok[:, 0]
    assert np.array_equal(m.feasible(x), ok) and (alone & ~ok).any()
    one = np.array([m.feasible(xi)[0] for xi in x])  # a pose's answer: alone as in a batch
    assert np.array_equal(one, ok) and np.array_equal(m.feasible(x[::-1]), ok[::-1])
    assert np.array_equal(m.solve(x, k=1).feasible, ok)  # feasible()'s answer, the same
    cut = float(np.median(score[alone]))  # the lower half of the yes answers verified
    monkeypatch.setattr(m, "_verify_above", cut)
    band = alone & (score < cut)
    want = alone.copy()
    want[band] = ok[band]  # each pose's verification is its own
    assert np.array_equal(m.feasible(x), want) and (band & ~want).any()


def test_a_wrist_point_on_joint_1s_axis_is_answered(smoke_run):
    """The wrist point exactly on joint 1's axis (cos = sin = 0 of its azimuth): the flow's
    exported graph gave NaN there, and solve() one DataError."""
    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    x = np.array([[0.0, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0]])  # the hand points down
    z = np.random.default_rng(0).standard_normal((64, m.nq))
    q = m._sampler.sample(np.repeat(x, 64, axis=0), z)
    with torch.no_grad():
        ref = m.flow.sample(
            torch.as_tensor(np.repeat(x, 64, axis=0), dtype=torch.float32),
            torch.as_tensor(z, dtype=torch.float32),
            clamp=False,
        ).numpy()
    assert np.isfinite(q).all() and np.allclose(q, ref, atol=1e-4)
    assert m.solve(x, k=2).q.shape == (1, 2, m.nq) and m.feasible(x).shape == (1,)


def pose_noise(x: np.ndarray, rng) -> np.ndarray:
    """Poses x (N,9) moved 0.3 m at random: many leave the arm's reach or its limits."""
    out = x.copy()
    out[:, POS] += rng.normal(scale=0.3, size=(len(x), 3))
    return out


def test_scene_arguments_are_checked(smoke_run):
    from pipeline.errors import PipelineError
    from pipeline.scene import Scene

    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    x = _held_out_like(m)
    world = Scene([Scene.box("b", [0.1, 0.1, 0.1], [2, 2, 2])], frame="world")
    with pytest.raises(PipelineError, match="world frame"):
        m.solve(x, k=1, scene=world)
    with pytest.raises(PipelineError, match=r"expected a pipeline\.Scene"):
        m.feasible(x, scene="table.yaml")
    far = Scene([Scene.box("far", [0.1, 0.1, 0.1], [5, 5, 5])])  # touches nothing
    x = x[m.feasible(x)]  # the poses a scene's solve() attempts: the same draws then
    assert len(x) and np.array_equal(
        m.solve(x, k=1, scene=far).ok, m.solve(x, k=1, rounds=4, oversample=8).ok
    )


def _held_out_like(m):
    return m.robot.fk(m.robot.sample_q(np.random.default_rng(5), 8))


def test_feasible_in_a_scene_is_the_same_one_pose_at_a_time_and_batched(smoke_run, panda):
    """With a scene, each pose draws from its own stream: feasible(x[i:i+1], scene) is
    feasible(x, scene)[i], and chunking the poses (POSE_CHUNK) changes no answer."""
    from pipeline.models import api

    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    rng = np.random.default_rng(8)
    x = panda.fk(panda.sample_q(rng, 40))
    scene = _bench()
    batch = m.feasible(x, scene=scene)
    assert batch.any() and not batch.all()
    assert [m.feasible(x[i : i + 1], scene=scene)[0] for i in range(len(x))] == batch.tolist()
    api_chunk = api.POSE_CHUNK
    try:
        api.POSE_CHUNK = 7
        assert np.array_equal(m.feasible(x, scene=scene), batch)
        sol = m.solve(x, k=2, scene=scene)
        assert sol.q.shape == (40, 2, panda.nq) and not (sol.ok.any(1) & ~sol.feasible).any()
        assert np.array_equal(sol.ok[:, 0], batch)
    finally:
        api.POSE_CHUNK = api_chunk
