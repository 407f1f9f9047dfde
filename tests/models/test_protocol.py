"""The model protocol (pipeline/models/protocol.py), one contract over all three models:
the classifier, the flow and the paper's nets. Spec is the config dataclass; to_blob /
from_blob round trip (through a weights_only torch file); empty batch; one row equals its
row of a batch; moving devices and dtypes; bad input is a ValueError."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.kinematics import pose
from pipeline.models import feasibility as F
from pipeline.models import flow as FL
from pipeline.models import nets as N
from pipeline.models.protocol import TrainedModel, spec_from_dict
from pipeline.models.specs import FeasibilityConfig, FlowConfig, NetsConfig
from tests.conftest import conf_defaults, tiny_nets


def _randomised(model: torch.nn.Module) -> torch.nn.Module:
    torch.manual_seed(0)
    for name, p in model.named_parameters():  # not the identity/zero map some start as
        if "weight" in name or "bias" in name:
            torch.nn.init.normal_(p, std=0.1)
    return model.eval()


def _feasibility(panda):
    spec = replace(conf_defaults().train.feasibility, members=2, width=16, layers=3)
    net = _randomised(F.FeasibilityNet(spec, F.ArmGeometry.from_chain(panda.chain)))
    return (
        net,
        F.to_blob(net, F.FitReport(1, 0.0, 0.0, 1.0, 1.0, 1, 1)),
        F.from_blob,
        FeasibilityConfig,
    )


def _flow(panda):
    spec = FL.resolved_spec(
        replace(conf_defaults().train.flow, layers=3, width=16, depth=2), panda.chain
    )
    flow = _randomised(
        FL.IKFlow(spec, F.ArmGeometry.from_chain(panda.chain), panda.lower, panda.upper)
    )
    return flow, FL.to_blob(flow, {"steps": 0}), FL.from_blob, FlowConfig


def _nets(panda):
    nets = _randomised(tiny_nets(panda))
    return nets, N.to_blob(nets), N.from_blob, NetsConfig


MODELS = {"feasibility": _feasibility, "flow": _flow, "nets": _nets}


def _inputs(model: TrainedModel, n: int) -> tuple[torch.Tensor, ...]:
    rng = np.random.default_rng(4)
    x = pose.encode(pose.random_rotations(rng, n), rng.uniform(-0.6, 0.6, (n, 3)))
    rest = [
        torch.as_tensor(rng.standard_normal((n, w)), dtype=torch.float32)
        for w in model.input_widths[1:]
    ]
    return (torch.as_tensor(x, dtype=torch.float32), *rest)


def _infer(model, inputs) -> torch.Tensor:
    with torch.no_grad():
        return model.infer(*inputs)


@pytest.mark.parametrize("name", MODELS)
def test_spec_is_the_config_dataclass(panda, name):
    model, _, _, config_cls = MODELS[name](panda)
    spec = model.spec.nets if name == "nets" else model.spec
    assert type(spec) is config_cls


@pytest.mark.parametrize("name", MODELS)
def test_blob_round_trip_through_a_weights_only_file(panda, tmp_path, name):
    model, blob, from_blob, _ = MODELS[name](panda)
    torch.save(blob, tmp_path / "m.pt")
    back = from_blob(torch.load(tmp_path / "m.pt", weights_only=True))
    x = _inputs(model, 7)
    assert back.spec == model.spec
    assert torch.equal(_infer(model, x), _infer(back, x))


@pytest.mark.parametrize("name", MODELS)
def test_empty_batch_and_one_row_against_the_batch(panda, name):
    model = MODELS[name](panda)[0]
    x = _inputs(model, 9)
    full = _infer(model, x)
    assert full.shape[0] == 9 and full.dtype == torch.float32 and torch.isfinite(full).all()
    rows = torch.cat([_infer(model, tuple(t[i : i + 1] for t in x)) for i in range(9)])
    assert torch.allclose(full, rows, atol=1e-5)  # a row's answer ignores the other rows
    assert _infer(model, tuple(t[:0] for t in x)).shape[0] == 0


@pytest.mark.parametrize("name", MODELS)
def test_moving_devices_and_dtypes_keeps_the_answers(panda, name):
    model = MODELS[name](panda)[0]
    x = _inputs(model, 5)
    ref = _infer(model, x)
    wide = model.to(torch.float64)
    assert torch.allclose(_infer(wide, tuple(t.double() for t in x)).float(), ref, atol=1e-5)
    model = wide.to(torch.float32)
    assert torch.allclose(_infer(model, x), ref, atol=1e-6)
    if torch.cuda.is_available():
        on = model.to("cuda")
        assert torch.allclose(_infer(on, tuple(t.cuda() for t in x)).cpu(), ref, atol=1e-4)


@pytest.mark.parametrize("name", MODELS)
def test_bad_input_is_a_value_error(panda, name):
    model = MODELS[name](panda)[0]
    x = _inputs(model, 3)
    with pytest.raises(ValueError, match=r"shape \(N, 9\)"):
        model.infer(x[0][:, :8], *x[1:])
    with pytest.raises(ValueError, match="floating tensor"):
        model.infer(x[0].to(torch.int64), *x[1:])
    with pytest.raises(ValueError, match="input"):
        model.infer(*x, x[0])
    if len(x) > 1:
        with pytest.raises(ValueError, match="row counts"):
            model.infer(x[0], x[1][:2])


def test_an_older_spec_keeps_loading_with_its_run_config(tmp_path):
    """model.pt files written before the spec was the config: FlowSpec held nq and no fit
    settings, FeasibilitySpec only the architecture; the rest comes from the config the
    file stores, and a spec missing a key with nothing to complete it is refused."""
    from pipeline.models.checkpoint import load_model, save_model

    cfg = conf_defaults()
    old = {
        "spec": {"nq": 7},
        "state_dict": {},
        "rho_x": -1.0,
        "rho_c": -2.0,
        "latent_dim": 2,
        "robot": "panda",
        "joint_names": ["a"],
        "config": cfg.to_dict(),
        "flow": {
            "spec": {
                "nq": 7,
                "layers": 4,
                "width": 32,
                "depth": 2,
                "noise_max": 0.02,
                "equivariant": True,
            }
        },
        "feasibility": {"spec": {"members": 2, "width": 16, "layers": 3}},
    }
    save_model(tmp_path / "model.pt", old)
    blob = load_model(tmp_path / "model.pt")
    flow = spec_from_dict(FlowConfig, blob["flow"]["spec"])
    assert (flow.layers, flow.width, flow.steps) == (4, 32, cfg.train.flow.steps)
    feas = spec_from_dict(FeasibilityConfig, blob["feasibility"]["spec"])
    assert (feas.members, feas.lr) == (2, cfg.train.feasibility.lr)
    with pytest.raises(TypeError, match="missing"):
        spec_from_dict(FeasibilityConfig, {"members": 2, "width": 16, "layers": 3})
    with pytest.raises(ValueError, match="exceeds the limit"):
        spec_from_dict(FeasibilityConfig, {**blob["feasibility"]["spec"], "width": 10**6})
