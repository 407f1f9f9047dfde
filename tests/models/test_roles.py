"""The roles behind the facade (pipeline/models/roles.py), one contract over the four
classes: the classifier and the paper's density rule (feasibility models), the flow and
the paper's I(x, z) (inverse samplers). Each satisfies its protocol; takes an empty batch,
one pose and many; answers a pose the same alone and in a batch (the decisions) or for the
same streams (the draws); the decision is its score against its threshold; the CPU graph
engines answer as the torch module does; and a damaged network is one DataError."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pipeline.errors import DataError
from pipeline.models import roles as R
from tests.models.test_protocol import _feasibility, _flow, _nets

CPU = torch.device("cpu")


def _classifier(panda):
    net = _feasibility(panda)[0]
    net.threshold.fill_(0.05)
    return R.Classifier(net, CPU)


def _density_rule(panda):
    return R.DensityRule(_nets(panda)[0], -20.0, CPU)


def _flow_sampler(panda):
    return R.FlowSampler(_flow(panda)[0], panda.lower, panda.upper, CPU)


def _latent_sampler(panda):
    return R.LatentSampler(_nets(panda)[0], -25.0, CPU)


ROLES = {
    "classifier": (_classifier, R.FeasibilityModel),
    "density rule": (_density_rule, R.FeasibilityModel),
    "flow": (_flow_sampler, R.InverseSampler),
    "I(x, z)": (_latent_sampler, R.InverseSampler),
}


def _poses(panda, n: int) -> np.ndarray:
    """Reachable poses and two far ones (beyond the reach bound)."""
    x = panda.fk(panda.sample_q(np.random.default_rng(3), n))
    x[-2:, :3] = [[2.5, 0.0, 0.3], [0.0, -3.0, 1.0]]
    return x


def _streams(seed: int) -> SimpleNamespace:
    return SimpleNamespace(
        np=np.random.default_rng(seed), torch=torch.Generator().manual_seed(seed)
    )


def _answer(role, x: np.ndarray, seed: int = 0, k: int = 3):
    if isinstance(role, R.FlowSampler | R.LatentSampler):
        return role.draw(x, k, _streams(seed), 2, 2)
    return role.classify(x)


@pytest.mark.parametrize("name", ROLES)
def test_satisfies_its_protocol(panda, name):
    build, protocol = ROLES[name]
    role = build(panda)
    for attr, value in vars(protocol).items():
        if callable(value) and not attr.startswith("_"):
            assert callable(getattr(role, attr)), attr
    assert isinstance(role.cache.graph, torch.nn.Module)  # the graph its engines run
    if protocol is R.FeasibilityModel:
        assert isinstance(role.threshold, float)


@pytest.mark.parametrize("name", ROLES)
def test_empty_one_and_many(panda, name):
    role = ROLES[name][0](panda)
    x = _poses(panda, 6)
    for n in (0, 1, 6):
        out = _answer(role, x[:n])
        if isinstance(out, tuple):
            score, ok = out
            assert score.shape == ok.shape == (n,)
            assert score.dtype == np.float64 and ok.dtype == bool
        else:
            assert out.shape == (n, 3, panda.nq) and out.dtype == np.float64
            assert np.isfinite(out).all()


@pytest.mark.parametrize("name", ROLES)
def test_a_pose_alone_and_in_a_batch(panda, name):
    """Decisions: a pose's score ignores the other poses. Draws: the same streams give the
    same candidates, other streams others; every candidate lies within the joint limits."""
    role = ROLES[name][0](panda)
    x = _poses(panda, 7)
    out = _answer(role, x)
    if isinstance(out, tuple):
        alone = np.concatenate([_answer(role, x[i : i + 1])[0] for i in range(len(x))])
        np.testing.assert_allclose(alone, out[0], rtol=1e-5, atol=1e-4)
        return
    np.testing.assert_array_equal(_answer(role, x), out)
    assert not np.array_equal(_answer(role, x, seed=1), out)
    assert panda.within_limits(out.reshape(-1, panda.nq), tol=1e-5).all()


@pytest.mark.parametrize("name", [n for n, (_, p) in ROLES.items() if p is R.FeasibilityModel])
def test_decision_is_the_score_against_the_threshold(panda, name):
    role = ROLES[name][0](panda)
    score, ok = role.classify(_poses(panda, 40))
    np.testing.assert_array_equal(ok, score >= role.threshold)
    if name == "classifier":  # the reach bound's proof: -inf, never feasible
        assert np.isneginf(score[-2:]).all() and not ok[-2:].any()


@pytest.mark.parametrize("name", ROLES)
def test_the_cpu_engines_answer_as_the_torch_module(panda, name):
    role = ROLES[name][0](panda)
    x = _poses(panda, 9)
    graph, names = role.cache.graph, role.cache.graph.inputs
    z = np.random.default_rng(5).standard_normal((len(x), names.get("z", 0)))
    feeds = {"x": x, "z": z}
    with torch.no_grad():
        t = {k: torch.as_tensor(feeds[k], dtype=torch.float32) for k in names}
        ref = graph(*t.values())
    ref = (ref if isinstance(ref, tuple) else (ref,))[0].numpy()
    got = role.cache.runner().run({k: feeds[k].astype(np.float32) for k in names})[0]
    finite = np.isfinite(ref)
    np.testing.assert_array_equal(np.isfinite(got), finite)
    np.testing.assert_allclose(got[finite], ref[finite], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("name", ROLES)
def test_damaged_weights_are_one_data_error(panda, name):
    role = ROLES[name][0](panda)
    with torch.no_grad():
        for p in role.cache.graph.parameters():
            p.fill_(float("nan"))
    with pytest.raises(DataError, match="damaged weights"):
        _answer(role, _poses(panda, 4))


def test_roles_are_what_the_facade_delegates_to(smoke_run):
    """The default recipe's model answers through a Classifier and a FlowSampler."""
    from pipeline.models.api import ReachabilityModel

    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    assert type(m._feasibility) is R.Classifier and type(m._sampler) is R.FlowSampler
    x = m.robot.fk(m.robot.sample_q(np.random.default_rng(0), 5))
    score, yes = m._feasibility.classify(x)
    np.testing.assert_array_equal(m.feasibility_score(x), score)
    sure = score >= m.verify_threshold  # below it, feasible() verifies the role's yes
    got = m.feasible(x)
    np.testing.assert_array_equal(got[sure], yes[sure])
    assert not (got & ~yes).any()
