import pytest
import torch

from pipeline.models.density import BNAF


@pytest.mark.parametrize("flows", [1, 2])
def test_log_det_matches_autograd_jacobian(flows):
    torch.manual_seed(0)
    m = BNAF(5, hidden_factor=3, layers=3, flows=flows).double()
    x = torch.randn(6, 5, dtype=torch.double)
    _, ld = m.transform(x)
    for n in range(len(x)):
        J = torch.autograd.functional.jacobian(lambda v: m.transform(v[None])[0][0], x[n])
        assert torch.allclose(torch.triu(J, 1), torch.zeros_like(J), atol=1e-12)  # autoregressive
        assert (torch.diagonal(J) > 0).all()
        assert torch.allclose(torch.log(torch.diagonal(J)), ld[n], atol=1e-9)
        # the summed log-det is log |det J|
        assert torch.allclose(torch.logdet(J), ld[n].sum(), atol=1e-9)


def _fit(d, data, steps=400):
    torch.manual_seed(0)
    m = BNAF(d, hidden_factor=8, layers=3, flows=1)
    opt = torch.optim.Adam(m.parameters(), 1e-2)
    for _ in range(steps):
        opt.zero_grad()
        (-m.log_prob(data).mean()).backward()
        opt.step()
    return m


def test_1d_density_integrates_to_one():
    g = torch.Generator().manual_seed(0)
    data = torch.cat(
        [torch.randn(1500, 1, generator=g) * 0.3 - 1, torch.randn(1500, 1, generator=g) * 0.5 + 1.5]
    )
    m = _fit(1, data)
    grid = torch.linspace(-8, 8, 16001)[:, None]
    with torch.no_grad():
        p = m.log_prob(grid).exp()
    assert float(p.sum() * (grid[1] - grid[0])) == pytest.approx(1.0, abs=0.02)


def test_2d_density_and_its_marginal_integrate_to_one():
    g = torch.Generator().manual_seed(1)
    a = torch.randn(3000, 1, generator=g)
    data = torch.cat([a, 0.5 * a**2 + 0.2 * torch.randn(3000, 1, generator=g)], 1)
    m = _fit(2, data, steps=300)
    s = torch.linspace(-6, 8, 351)
    X, Y = torch.meshgrid(s, s, indexing="ij")
    pts = torch.stack([X.reshape(-1), Y.reshape(-1)], 1)
    h = float(s[1] - s[0])
    with torch.no_grad():
        joint = m.log_prob(pts).exp().view(351, 351)
        marg = m.log_prob(pts, dims=1).exp().view(351, 351)[:, 0]
    assert float(joint.sum() * h * h) == pytest.approx(1.0, abs=0.03)
    # p(x1) from the first conditional equals the integral of the joint over x2
    assert torch.allclose(marg, joint.sum(1) * h, atol=0.02)
    assert float(marg.sum() * h) == pytest.approx(1.0, abs=0.03)


def test_inference_cache_follows_load_state_dict_and_to():
    torch.manual_seed(0)
    a, b = BNAF(4, 3, 3), BNAF(4, 3, 3)
    xi = torch.randn(16, 4)
    a.eval()
    b.eval()
    with torch.no_grad():
        a.log_prob(xi)  # fills a's cache
        a.load_state_dict(b.state_dict())
        assert torch.allclose(a.log_prob(xi), b.log_prob(xi), atol=1e-6)
        a.to(torch.float64)
        assert torch.allclose(a.log_prob(xi.double()).float(), b.log_prob(xi), atol=1e-5)
