"""ReachabilityModel.solve(): shapes, ranking, verification by exact FK / limits / collision
on the exact meshes, empty batches, bounded memory and bad arguments."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.models.api import SOLVE_ROUNDS, ReachabilityModel
from pipeline.models.checkpoint import save_model
from tests.conftest import conf_defaults, tiny_nets


@pytest.fixture(scope="module")
def model(tmp_path_factory, panda):
    from pipeline.compose import compose
    from pipeline.models import flow as FL
    from pipeline.models.feasibility import ArmGeometry
    from pipeline.stages.train_nets import model_blob

    cfg = compose(["profile=smoke"])
    torch.manual_seed(0)
    nets = tiny_nets(panda)
    geo = ArmGeometry.from_chain(panda.chain)
    flow = FL.IKFlow(
        replace(conf_defaults().train.flow, layers=2, width=16, depth=2),
        geo,
        panda.lower,
        panda.upper,
    )
    d = tmp_path_factory.mktemp("solve")
    blob = model_blob(nets, cfg, {"rho_x": -1e9, "rho_c": -1e9}, {"joint_names": panda.joint_names})
    blob["flow"] = FL.to_blob(flow, {})  # in model.pt itself, as runs trained before the split
    save_model(d / "model.pt", blob)
    return ReachabilityModel.load(d, device="cpu", warmup=False)


def _free_and_colliding(panda, n=1000):
    """Collision-free configurations (M,7) and one that collides on the exact meshes (7,)."""
    from pipeline.kinematics.collision import SelfCollisionChecker

    q = panda.sample_q(np.random.default_rng(5), n)
    exact = SelfCollisionChecker(panda, convex_hulls=False).in_collision(q)
    return q[~exact], q[exact][0]


def _pad(cands, m):
    """Candidates (N,j,nq) padded to m per pose with configurations far from any solution
    of the targets (all joints at their lower limit: unrefined, they never verify)."""
    n, j, nq = cands.shape
    far = np.broadcast_to(np.array([-2.8, -1.7, -2.8, -3.0, -2.8, 0.0, -2.8]), (n, m - j, nq))
    return np.concatenate([cands, far], axis=1)


def _candidates(monkeypatch, model, cands):
    """Make solve() draw exactly ``cands`` (N,j,nq) (padded to its m) as its candidates."""
    monkeypatch.setattr(model, "_sample_chunk", lambda xt, m, *a, **kw: _pad(cands[: len(xt)], m))


def test_shapes_ranking_and_feasible(model, panda):
    x = panda.fk(_free_and_colliding(panda)[0][:6])
    sol = model.solve(x, k=3, iters=5)
    assert sol.q.shape == (6, 3, 7) and sol.ok.shape == sol.pos_err.shape == (6, 3)
    assert sol.feasible.shape == (6,) and sol.feasible.dtype == bool and len(sol) == 6
    assert (np.diff(sol.ok.astype(int), axis=1) <= 0).all()  # verified first
    assert panda.within_limits(sol.q.reshape(-1, 7)).all()
    assert (sol.found == sol.ok.any(1)).all()


def test_feasible_is_the_models_decision_computed_on_first_access(model, panda, monkeypatch):
    x = panda.fk(_free_and_colliding(panda)[0][:5])
    calls, cut = [], np.median(x[:, 0])

    def classify(xa):  # a decision that depends on the poses it is given
        calls.append(xa.copy())
        return xa[:, 0], xa[:, 0] > cut

    monkeypatch.setattr(model, "_classify", classify)
    sol = model.solve(x, k=1)
    assert calls == []  # q and ok are read without the classifier
    want = x[:, 0] > cut
    x[:] = 0.0  # the caller's array changes after the call: the answer does not
    assert np.array_equal(sol.feasible, want) and sol.feasible.dtype == bool
    assert sol.feasible is sol.feasible and len(calls) == 1  # computed once


def test_solutions_pickle_before_feasible_is_read(model, panda):
    import copy
    import pickle

    x = panda.fk(_free_and_colliding(panda)[0][:3])
    sol = model.solve(x, k=2)
    back = pickle.loads(pickle.dumps(sol))  # a lambda would not pickle
    assert np.array_equal(back.feasible, model.feasible(x)) and np.array_equal(back.q, sol.q)
    assert np.array_equal(copy.deepcopy(model.solve(x, k=2)).feasible, model.feasible(x))


def test_verification_checks_fk_limits_and_exact_mesh_collision(model, panda, monkeypatch):
    free, colliding = _free_and_colliding(panda)
    q = np.stack([free[0], colliding])
    x = panda.fk(q)
    off = free[0] + np.r_[0.02, np.zeros(6)]  # ~1 cm away: needs refinement
    cands = np.stack([np.stack([q[0], off]), np.stack([q[1], q[1]])])
    _candidates(monkeypatch, model, cands)
    sol = model.solve(x, k=2, iters=0, oversample=1, rounds=1)  # candidates as they are
    assert sol.ok[0].tolist() == [True, False]  # exact solution; the off one fails FK
    assert sol.pos_err[0, 0] < 1e-9 and sol.pos_err[0, 1] > 1e-3
    assert not sol.ok[1].any()  # exact solution, but the meshes collide
    sol5 = model.solve(
        x[:1], k=2, iters=5, oversample=1, rounds=1
    )  # refined, the off one becomes a solution
    assert sol5.ok[0].all()


def test_hull_collisions_are_decided_on_the_exact_meshes(panda, monkeypatch):
    """The hulls only pre-filter: a configuration they flag is decided by the exact meshes."""
    from pipeline.solve import Verifier

    free, colliding = _free_and_colliding(panda)
    v = Verifier(panda)
    q = np.stack([free[0], free[1], colliding])
    monkeypatch.setattr(v.hulls, "in_collision", lambda qq: np.ones(len(qq), bool))
    assert v.collision_free(q).tolist() == [True, True, False]


def test_distinct_solutions_are_preferred_over_copies(model, panda, monkeypatch):
    free = _free_and_colliding(panda)[0]
    a = free[0]
    x = panda.fk(a[None])
    from pipeline.ik.dls import IKOptions, Solver
    from pipeline.kinematics.collision import SelfCollisionChecker

    r = Solver(panda).solve(
        np.repeat(x, 30, 0), free[1:31], IKOptions.from_config(conf_defaults().ik, max_iters=200)
    )
    good = r.converged & ~SelfCollisionChecker(panda, False).in_collision(r.q)
    good &= np.linalg.norm(r.q - a, axis=1) > 0.5
    other = r.q[np.flatnonzero(good)[0]]  # another verified solution of the same pose
    _candidates(monkeypatch, model, np.stack([a, a + 1e-9, a + 2e-9, other])[None])
    sol = model.solve(x, k=2, iters=0, oversample=2, rounds=1)
    picked = sol.q[0]
    assert np.linalg.norm(picked[0] - picked[1]) > 0.5  # not two copies of a


def test_unreachable_and_empty(model, panda):
    far = panda.fk(panda.sample_q(np.random.default_rng(0), 2))
    far[:, :3] += 5.0  # beyond the reach bound
    sol = model.solve(far, k=2)
    assert not sol.ok.any() and not sol.found.any() and np.isinf(sol.pos_err).all()
    empty = model.solve(np.zeros((0, 9)), k=4)
    assert empty.q.shape == (0, 4, 7) and empty.ok.shape == (0, 4) and empty.feasible.shape == (0,)


def test_bounded_memory_and_chunking_gives_the_same_result(model, panda, monkeypatch):
    import pipeline.models.api as api

    x = panda.fk(_free_and_colliding(panda)[0][:7])
    ref = model.solve(
        x, k=2, iters=0, seed=4, rounds=1
    )  # no refinement: its path depends on batch size
    seen = []
    inner = model._sample_chunk
    monkeypatch.setattr(
        model,
        "_sample_chunk",
        lambda xt, m, *a, **kw: seen.append(len(xt) * m) or inner(xt, m, *a, **kw),
    )
    monkeypatch.setattr(api, "CHUNK_ROWS", 12)  # 2 poses x (4 candidates + 2 kept) per pass
    got = model.solve(x, k=2, iters=0, seed=4, rounds=1)
    assert max(seen) <= 8 and len(seen) == 4
    assert np.allclose(got.q, ref.q) and (got.ok == ref.ok).all()


@pytest.mark.parametrize(
    "kw", [{"k": 0}, {"k": 1.5}, {"iters": -1}, {"oversample": 0}, {"k": True}]
)
def test_bad_arguments_are_value_errors(model, panda, kw):
    with pytest.raises(ValueError):
        model.solve(panda.fk(np.zeros((1, 7))), **kw)


def test_poses_left_short_draw_again(model, panda, monkeypatch):
    """A pose whose first draw gives no verified solution draws again (``rounds``); the
    solutions already verified are kept, not re-checked."""
    free = _free_and_colliding(panda)[0]
    x = panda.fk(free[:2])
    bad = np.clip(free[:2] + 1.0, panda.lower, panda.upper)  # far from the solutions
    draws = iter(
        [
            np.stack([np.stack([free[0], bad[0]]), np.stack([bad[1], bad[1]])]),
            np.stack([np.stack([bad[1], free[1]])]),
        ]
    )
    calls = []
    monkeypatch.setattr(
        model,
        "_sample_chunk",
        lambda xt, m, *a, **kw: calls.append(len(xt)) or _pad(next(draws), m),
    )
    sol = model.solve(x, k=1, iters=0, oversample=2, rounds=3)
    assert calls == [2, 1]  # the second round only for the pose left short
    assert sol.ok[:, 0].all() and np.allclose(sol.q[:, 0], free[:2])


def test_flow_draws_are_truncated_to_the_joint_limits(model, panda, monkeypatch):
    """Of two draws per sample, those inside the joint limits are kept first (in draw
    order); a pose with too few is filled with the clamped rest."""
    mid = (model._lo + model._hi) / 2
    out = model._hi + 0.3  # beyond every upper limit
    a, b = mid + 0.1, mid - 0.1
    draws = np.stack([out, a, out, b, out, out, out, out])  # pose 0: 4 draws, pose 1: 4 draws

    def fake(xr, z):
        assert len(xr) == len(z) == 8
        return draws.copy()

    monkeypatch.setattr(model._sampler, "sample", fake)
    q = model.sample_inverse(panda.fk(np.zeros((2, 7))), 2, seed=0)
    assert np.allclose(q[0], [a, b])  # the inside draws, in order
    assert np.allclose(q[1], np.clip(out, model._lo, model._hi))  # none inside: clamped


def test_memory_stays_linear_in_k(model, panda):
    """Probe defect: solve(x[:10], k=1024) passed 5 GB for an output under 1 MB (the
    distinct-solution pick built (N,m,m,nq) differences). Now the pick measures distances
    from each picked candidate only: the peak stays a small multiple of the candidates."""
    import tracemalloc

    x = panda.fk(panda.sample_q(np.random.default_rng(1), 2))
    tracemalloc.start()
    sol = model.solve(x, k=512, oversample=2, iters=0, rounds=1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert sol.q.shape == (2, 512, 7)
    # the candidates (2 poses x 1536 x 7 float64) are 0.17 MB; the old pair matrix 264 MB
    assert peak < 64 * 2**20, f"peak {peak / 2**20:.0f} MiB"


def test_absurd_sizes_are_refused_before_allocation(model, panda):
    from pipeline.models import api

    x = panda.fk(np.zeros((1, 7)))
    for kw, words in (
        ({"k": api.MAX_K + 1}, "limit 4096"),
        ({"k": 10**9}, "exceeds the limit"),
        ({"oversample": 10**7}, "oversample"),
        ({"k": 4096, "oversample": 8}, r"k \* oversample"),
        ({"rounds": 10**6}, "rounds"),
        ({"iters": 10**6}, "iters"),
    ):
        with pytest.raises(ValueError, match=words):
            model.solve(x, **kw)
    with pytest.raises(ValueError, match="limit"):
        model.sample_inverse(x, api.MAX_DRAWS + 1)


def test_many_draws_for_one_pose_go_through_in_row_chunks(model, panda, monkeypatch):
    """Probe defect: sample_inverse(x[:1], 2e6) ran one network pass of 4e6 rows (3 GB).
    Draws of one pose are now sampled in chunks of CHUNK_ROWS rows, the same numbers."""
    from pipeline.models import roles

    x = panda.fk(np.zeros((1, 7)))
    ref = model.sample_inverse(x, 40, seed=3)
    sizes = []
    real = model._sampler.sample

    def spy(xr, z):
        sizes.append(len(xr))
        return real(xr, z)

    monkeypatch.setattr(model._sampler, "sample", spy)
    monkeypatch.setattr(roles, "CHUNK_ROWS", 16)
    again = model.sample_inverse(x, 40, seed=3)
    assert max(sizes) <= 16 and sum(sizes) == 80  # 2 draws per kept sample
    assert np.allclose(again, ref, atol=1e-5)


def test_load_on_a_missing_gpu_is_one_line(tmp_path, model):
    import torch

    from pipeline.models.checkpoint import save_model

    save_model(
        tmp_path / "model.pt", {k: v for k, v in model.meta.items() if k != "format_version"}
    )
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            ReachabilityModel.load(tmp_path, device="cuda", warmup=False)
    with pytest.raises(ValueError, match="not a torch device"):
        ReachabilityModel.load(tmp_path, device="bogus", warmup=False)


@pytest.mark.parametrize(("k", "n"), [(1, 5), (1, 1), (3, 5), (3, 1), (8, 5)])
def test_verify_and_pick_equals_verifying_then_picking_again(k, n):
    """The shortcuts (one pick; one pose at k = 1 checked best first) return what
    verify_ranked followed by a second pick returns, on random candidates with near-copies,
    unconverged ones, collisions and kept solutions: the same picks, verified alike, and
    nothing marked verified that the full checks would not verify."""
    from pipeline import solve as S

    rng = np.random.default_rng(10 * k + n)
    for trial in range(200):
        m = max(2 * k, 4) + (k if trial % 3 == 0 else 0)
        q = rng.normal(size=(n, m, 7))
        q[:, 1::3] = q[:, ::3][:, : q[:, 1::3].shape[1]] + 0.01  # near-copies
        score = rng.exponential(size=(n, m))
        conv = rng.random((n, m)) < 0.7
        ok0 = np.zeros((n, m), bool)
        if trial % 3 == 0:  # a later round: the first k slots hold solutions kept before
            ok0[:, :k] = rng.random((n, k)) < 0.5
            conv[:, :k] = False
        need = np.maximum(k - ok0.sum(1), 0)
        bad = rng.random(m) < (0.0 if trial % 2 else 0.3)  # collisions, by candidate slot

        def free(qs, bad=bad, q=q):
            slot = [int(np.nonzero((q == r).all(-1))[1][0]) for r in qs]
            return ~bad[slot]

        want_ok = ok0 | S.verify_ranked(conv, score, q, need, free)
        want = S.pick(q, S.rank_key(score, want_ok), k)
        checks = []
        got_ok, got = S.verify_and_pick(
            conv,
            ok0,
            score,
            q,
            need,
            k,
            lambda qs, checks=checks: checks.append(len(qs)) or free(qs),
        )
        r = np.arange(n)[:, None]
        assert np.array_equal(got, want), trial
        assert np.array_equal(got_ok[r, got], want_ok[r, want]), trial
        assert not (got_ok & ~want_ok).any(), trial


def test_first_free_is_the_pick_of_checking_every_converged_candidate():
    """One pose at k = 1: first_free checks the best converged candidate alone, then the
    rest in one call, and returns the first collision-free one in rank order, which is what
    checking them all and picking chooses."""
    from pipeline import solve as S

    rng = np.random.default_rng(3)
    for trial in range(300):
        m = int(rng.integers(1, 9))
        q = rng.normal(size=(m, 7))
        score = rng.exponential(size=m)
        score[rng.random(m) < 0.2] = score[0]  # ties: slot order decides, as in pick()
        conv = rng.random(m) < 0.7
        bad = rng.random(m) < 0.4

        def free(qs, bad=bad, q=q):
            return ~bad[[int(np.nonzero((q == r).all(-1))[0][0]) for r in qs]]

        ok = S.verify_ranked(conv[None], score[None], q[None], 1, free)[0]
        checks = []
        j = S.first_free(conv, score, q, lambda qs, c=checks: c.append(len(qs)) or free(qs))
        if not ok.any():
            assert j is None and sum(checks) == conv.sum() and len(checks) <= 2, trial
            continue
        assert j == S.pick(q[None], S.rank_key(score[None], ok[None]), 1)[0, 0], trial
        order = np.argsort(np.where(conv, score, np.inf), kind="stable")
        best_free = j == order[0]
        assert checks == ([1] if best_free else [1, int(conv.sum()) - 1]), trial
        args = (conv[None], np.zeros((1, m), bool), score[None], q[None], 1, 1, free)
        got_ok, got = S.verify_and_pick(*args)
        assert got[0, 0] == j and got_ok[0, j]  # the one-pose branch of verify_and_pick


def test_one_pose_at_k1_runs_the_rounds_until_one_verifies(model, panda, monkeypatch):
    """solve() of one pose at k = 1 (a planner's query) is the n = 1 case of the batched
    rounds: it stops at the first round with a verified candidate, draws ``rounds`` times
    when none verifies (and returns the best unverified one), and does not draw for a pose
    beyond reach. Every ok solution passes the verifier's check and the IK tolerances."""
    free = _free_and_colliding(panda)[0][:6]
    far = panda.fk(free[:1]) + np.eye(9)[0] * 5.0  # beyond the reach bound
    x = np.vstack([panda.fk(free), far])
    target = {xi.tobytes(): qi for xi, qi in zip(x, free, strict=False)}
    calls = []

    def draws(xt, m, _over, g, **kw):  # near a solution or far from it, by the stream
        calls.append(1)
        scale = g.np.choice([0.0, 1e-4, 1e-2, 0.5], size=(m, 1))
        return (target[xt[0].tobytes()] + scale * g.np.standard_normal((m, 7)))[None]

    def check(q):  # a deterministic stand-in that rejects about half the candidates
        return np.round(q[:, 1] * 1e4) % 2 == 0

    monkeypatch.setattr(model, "_sample_chunk", draws)
    monkeypatch.setattr(model._verifier, "collision_free", check)
    seen = set()
    for seed in range(12):
        for xi in x:
            for iters in (0, 3):
                calls.clear()
                got = model.solve(xi, k=1, iters=iters, seed=seed)
                ok = bool(got.ok[0, 0])
                seen.add((ok, len(calls)))
                if ok:
                    assert check(got.q[0]).all() and got.pos_err[0, 0] <= 1e-3
                    assert got.rot_err[0, 0] <= 1e-2
                else:
                    assert len(calls) in (0, SOLVE_ROUNDS)  # beyond reach, or every round
    assert {(True, 1), (False, SOLVE_ROUNDS), (False, 0)} <= seen
    assert any(ok and r > 1 for ok, r in seen)


def test_seeded_calls_are_reproducible_across_threads(model, panda):
    """Each thread draws from its own stream: concurrent seeded calls give what one call
    alone gives (and a seed's stream is np.random.default_rng's)."""
    from concurrent.futures import ThreadPoolExecutor

    from pipeline.models.api import _seeded

    assert np.array_equal(
        _seeded(7).standard_normal(5), np.random.default_rng(7).standard_normal(5)
    )
    x = panda.fk(_free_and_colliding(panda)[0][:4])
    want = {s: model.solve(x, k=2, seed=s).q for s in (0, 1, 2, 3)}
    want_one = {s: model.solve(x[s], k=1, seed=s).q for s in (0, 1, 2, 3)}  # one-pose path
    draws = {s: model.sample_inverse(x, 3, seed=s) for s in (0, 1, 2, 3)}
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda s: (s, model.solve(x, k=2, seed=s).q), [0, 1, 2, 3] * 3))
        got_one = list(pool.map(lambda s: (s, model.solve(x[s], k=1, seed=s).q), [2, 0, 3, 1] * 3))
        got_draws = list(
            pool.map(lambda s: (s, model.sample_inverse(x, 3, seed=s)), [3, 2, 1, 0] * 3)
        )
    assert all(np.array_equal(q, want[s]) for s, q in got)
    assert all(np.array_equal(q, want_one[s]) for s, q in got_one)
    assert all(np.array_equal(d, draws[s]) for s, d in got_draws)
