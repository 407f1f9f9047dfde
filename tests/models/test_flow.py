"""The conditional flow p(q | x): exact inverse, log-determinant against autograd,
coordinates, SoftFlow training, and the model.pt blob."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.models import flow as FL
from pipeline.models.feasibility import ArmGeometry, fit_normalisation
from tests.conftest import conf_defaults


def _flow(panda, layers=4, equivariant=True, seed=0):
    torch.manual_seed(seed)
    geo = ArmGeometry.from_chain(panda.chain)
    f = FL.IKFlow(
        replace(
            conf_defaults().train.flow, layers=layers, width=32, depth=2, equivariant=equivariant
        ),
        geo,
        panda.lower,
        panda.upper,
    )
    for p in f.parameters():  # away from the identity the couplings start as
        torch.nn.init.normal_(p, std=0.2)
    return f.double().eval()


def _pairs(panda, n, seed=0):
    q = panda.sample_q(np.random.default_rng(seed), n)
    return torch.as_tensor(q), torch.as_tensor(panda.fk(q))


def test_log_det_matches_autograd(panda):
    """log |det du'/du| of the whole coupling stack equals the autograd Jacobian's."""
    f = _flow(panda)
    _, x = _pairs(panda, 3)
    feats, _ = f.condition(x)
    c = f._cond(feats, None)
    u = torch.randn(3, panda.nq, dtype=torch.float64)

    def stack(ui, ci):
        v, ld = ui[None], torch.zeros(1, dtype=torch.float64)
        for cp in f.couplings:
            v, l_ = cp(v, ci[None])
            ld = ld + l_
        return v[0], ld[0]

    for i in range(3):
        jac = torch.autograd.functional.jacobian(lambda a, i=i: stack(a, c[i])[0], u[i])
        assert torch.isclose(torch.linalg.slogdet(jac)[1], stack(u[i], c[i])[1], atol=1e-9)


def test_sample_inverts_the_density_direction(panda):
    """sample(x, z) maps z to q; the density direction maps that q back to the same z."""
    f = _flow(panda)
    _, x = _pairs(panda, 20)
    z = 0.5 * torch.randn(20, panda.nq, dtype=torch.float64)
    with torch.no_grad():
        q = f.sample(x, z)
        feats, phi = f.condition(x)
        c = f._cond(feats, None)
        u = f.to_u(q, phi)
        for cp in f.couplings:
            u, _ = cp(u, c)
    inside = ((q > f.lower + 1e-6) & (q < f.upper - 1e-6)).all(1)  # no clamping happened
    assert inside.sum() >= 5
    assert torch.allclose(u[inside], z[inside], atol=1e-8)


def test_full_width_inverse_equals_the_split_formula(panda):
    """sample()'s couplings work on all nq coordinates through spread weights: each gives
    the split formula's numbers (gather the halves, move one, put them back), with the kept
    half bit for bit."""
    f = _flow(panda, layers=5)
    _, x = _pairs(panda, 50)
    v = torch.randn(50, panda.nq, dtype=torch.float64)
    with torch.no_grad():
        c = f._cond(f.condition(x)[0], None)
        for cp in f.couplings:
            h = cp.net(torch.cat([v[:, cp.keep], c], dim=1))
            n = len(cp.move)
            moved = (v[:, cp.move] - h[:, n:]) * torch.exp(
                -FL.SCALE_CLAMP * torch.tanh(h[:, :n] / FL.SCALE_CLAMP)
            )
            u = cp.inverse(v, c)
            assert torch.equal(u[:, cp.keep], v[:, cp.keep])
            assert torch.allclose(u[:, cp.move], moved, atol=1e-12)
            assert (u[:, cp.move] != v[:, cp.move]).all()  # the moved half did move
            v = u


@pytest.mark.parametrize("equivariant", [True, False])
def test_coordinates_round_trip_and_turn_with_joint_one(panda, equivariant):
    f = _flow(panda, equivariant=equivariant)
    q, x = _pairs(panda, 50)
    _, phi = f.condition(x)
    u = f.to_u(q, phi)
    assert torch.allclose(f.from_u(u, phi), q, atol=1e-9)
    assert (u.abs() <= 1 + 1e-9).all()
    if equivariant:  # turning q1 and the wrist azimuth together leaves u unchanged
        a = 0.3
        assert torch.allclose(
            f.to_u(q + torch.tensor([a] + [0.0] * 6, dtype=q.dtype), phi + a), u, atol=1e-9
        )


def test_first_joint_check(panda, ur5):
    assert FL.first_joint_turns_about_z(panda.chain)
    assert FL.first_joint_turns_about_z(ur5.chain)


def test_fit_lowers_the_nll_and_blob_round_trips(panda):
    q, x = _pairs(panda, 4096, seed=1)
    geo = ArmGeometry.from_chain(panda.chain)
    mean, std = fit_normalisation(x.float(), geo)
    flow = FL.IKFlow(
        replace(conf_defaults().train.flow, layers=4, width=32, depth=2, steps=150, lr=3e-3),
        geo,
        panda.lower,
        panda.upper,
        mean,
        std,
    )
    held_q, held_x = q[-512:].float(), x[-512:].float()
    with torch.no_grad():
        before = -flow.log_prob(held_q, held_x).mean()
    rng = np.random.default_rng(0)

    def batches():
        while True:
            i = rng.integers(0, 3584, 256)
            yield q[i].numpy(), x[i].numpy()

    rep = FL.fit(flow, batches(), seed=0)
    with torch.no_grad():
        after = -flow.log_prob(held_q, held_x).mean()
    assert rep["steps"] == 150 and math.isfinite(rep["nll"])
    assert after < before - 1.0  # learned something about p(q | x) on held-out pairs
    again = FL.from_blob(FL.to_blob(flow, rep))
    z = torch.randn(8, panda.nq)
    with torch.no_grad():
        assert torch.allclose(again.sample(held_x[:8], z), flow.sample(held_x[:8], z))


def test_exported_flow_matches_torch_and_follows_weights(panda):
    """The ONNX graph of the sampler gives the torch sample's numbers (float32, 1e-4 rad),
    and is exported again after a change of weights."""
    from pipeline.models.inference import FlowGraph, GraphCache

    f = _flow(panda).float()
    _, x = _pairs(panda, 16)
    z = np.random.default_rng(0).standard_normal((16, panda.nq)).astype(np.float32)
    cache = GraphCache(FlowGraph(f))
    feeds = {"x": x.numpy().astype(np.float32), "z": z}
    with torch.no_grad():
        ref = f.sample(x.float(), torch.as_tensor(z), clamp=False).numpy()
    assert np.allclose(cache.runner().run(feeds)[0], ref, atol=1e-4)
    with torch.no_grad():
        f.couplings[-1].net.net[-1].bias.add_(0.1)  # the first transform applied in sampling
        ref2 = f.sample(x.float(), torch.as_tensor(z), clamp=False).numpy()
    assert np.abs(ref2 - ref).max() > 1e-2
    assert np.allclose(cache.runner().run(feeds)[0], ref2, atol=1e-4)
