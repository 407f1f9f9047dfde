"""ensemble_forward: M MLPs evaluated together equal their separate forward passes, values
and gradients, for the residual and the plain network, in an exported graph too."""

import io

import numpy as np
import pytest
import torch

from pipeline.models.mlp import MLP, ensemble_forward


@pytest.mark.parametrize("residual", [True, False])
@pytest.mark.parametrize("members", [1, 3])
def test_stacked_members_equal_their_separate_passes(residual, members):
    torch.manual_seed(0)
    nets = [MLP(5, 2, 16, 4, residual=residual).double() for _ in range(members)]
    for net in nets:  # LayerNorm affine away from (1, 0), so a mixed-up member shows
        for p in net.parameters():
            p.data += 0.1 * torch.randn_like(p)
    h = torch.randn(7, 5, dtype=torch.float64, requires_grad=True)
    got = ensemble_forward(nets, h)
    want = torch.stack([net(h) for net in nets], dim=1)
    assert got.shape == (7, members, 2)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    g_got = torch.autograd.grad(got.square().sum(), [h, *nets[-1].parameters()])
    g_want = torch.autograd.grad(want.square().sum(), [h, *nets[-1].parameters()])
    for a, b in zip(g_got, g_want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_the_exported_stack_keeps_a_dynamic_batch():
    import onnxruntime as ort

    torch.manual_seed(1)
    nets = [MLP(5, 1, 8, 3, residual=True) for _ in range(3)]

    class Stack(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.members = torch.nn.ModuleList(nets)

        def forward(self, h):
            return ensemble_forward(self.members, h)

    buf = io.BytesIO()
    torch.onnx.export(Stack(), (torch.zeros(2, 5),), buf, dynamo=False, input_names=["h"],
                      output_names=["y"], dynamic_axes={"h": {0: "n"}, "y": {0: "n"}})  # fmt: skip
    sess = ort.InferenceSession(buf.getvalue(), providers=["CPUExecutionProvider"])
    h = np.random.default_rng(0).normal(size=(11, 5)).astype(np.float32)
    (y,) = sess.run(None, {"h": h})
    with torch.no_grad():
        want = torch.stack([net(torch.from_numpy(h)) for net in nets], dim=1).numpy()
    np.testing.assert_allclose(y, want, rtol=1e-5, atol=1e-5)


def test_a_layer_without_a_stacked_form_is_refused():
    nets = [MLP(3, 1, 4, 2), MLP(3, 1, 4, 2)]
    for net in nets:
        net.net[1] = torch.nn.Tanh()
    with pytest.raises(TypeError, match="Tanh"):
        ensemble_forward(nets, torch.zeros(2, 3))
