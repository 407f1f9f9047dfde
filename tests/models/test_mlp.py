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
    torch.onnx.export(
        Stack(),
        (torch.zeros(2, 5),),
        buf,
        dynamo=False,
        input_names=["h"],
        output_names=["y"],
        dynamic_axes={"h": {0: "n"}, "y": {0: "n"}},
    )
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


def test_packed_weights_key_follows_every_change():
    """PackedWeights keeps the values and names, and its key changes with any in-place
    change (through the module's own tensors), a cast, or new tensor objects; not otherwise."""
    import copy

    from pipeline.models.mlp import MLP, PackedWeights

    torch.manual_seed(0)
    net = MLP(5, 2, 16, 3, residual=True)
    net.register_buffer("steps", torch.tensor([3, 4]))  # a second dtype: its own flat tensor
    before = copy.deepcopy(net.state_dict())
    x = torch.randn(4, 5)
    y0 = net(x)
    packed = PackedWeights(net)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    assert torch.equal(net(x), y0)
    assert all(isinstance(p, torch.nn.Parameter) and p.requires_grad for p in net.parameters())
    k0 = packed.key()
    assert packed.key() == k0
    with torch.no_grad():
        net.net[-1].bias.add_(1.0)  # the last tensor: the first one is not the only one watched
    k1 = packed.key()
    assert k1 != k0
    net.steps.fill_(7)
    assert packed.key() != k1
    k2 = packed.key()
    net.load_state_dict(before)
    k3 = packed.key()
    assert k3 != k2 and torch.equal(net(x), y0)
    net.load_state_dict(before, assign=True)  # new tensor objects: packed again
    k4 = packed.key()
    assert k4 != k3
    with torch.no_grad():
        net.net[1].lin.weight.mul_(2.0)  # still watched after packing again
    assert packed.key() != k4
    net.double()
    k5 = packed.key()
    assert torch.float64 in {dtype for _, dtype, _ in k5}  # the cast was seen: packed again
    with torch.no_grad():
        net.net[0].weight.add_(1.0)
    assert packed.key() != k5
