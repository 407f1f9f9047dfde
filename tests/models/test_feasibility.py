from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.kinematics import pose
from pipeline.models import feasibility as F
from pipeline.regions import beyond_reach
from tests.conftest import conf_defaults


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _poses(panda, n, seed=0):
    return panda.fk(panda.sample_q(np.random.default_rng(seed), n))


def test_features_are_invariant_to_turning_about_the_base_axis(panda):
    geo = F.ArmGeometry.from_chain(panda.chain)
    x = _poses(panda, 50)
    R, p = pose.decode(x)
    Rz = _rz(0.7)
    x2 = pose.encode(Rz @ R, p @ Rz.T)  # the whole pose turned by 0.7 rad about base z
    f1, d1 = F.canonical_features(torch.as_tensor(x), geo)
    f2, d2 = F.canonical_features(torch.as_tensor(x2), geo)
    azimuth = [18, 19]  # cos phi, sin phi: the only features that see the turn
    keep = [i for i in range(F.N_FEATURES) if i not in azimuth]
    assert torch.allclose(f1[:, keep], f2[:, keep], atol=1e-9) and torch.allclose(d1, d2)
    assert not torch.allclose(f1[:, azimuth], f2[:, azimuth], atol=1e-3)
    # a net blind to the azimuth columns scores the turned pose exactly the same
    net = (
        F.FeasibilityNet(
            replace(conf_defaults().train.feasibility, members=1, width=16, layers=3), geo
        )
        .double()
        .eval()
    )
    with torch.no_grad():
        net.members[0].net[0].weight[:, azimuth] = 0.0  # (the inference graph follows)
        assert torch.allclose(
            net.logit(torch.as_tensor(x)), net.logit(torch.as_tensor(x2)), atol=1e-9
        )


@pytest.fixture(scope="module")
def lift_arm(tmp_path_factory):
    """The generated arm (tests/generated_arm.py): a prismatic joint 1, so a capsule bound."""
    from pipeline.kinematics.robot import load_robot
    from tests.generated_arm import write_arm
    from tests.kinematics.test_any_arm import _cfg

    return load_robot(_cfg(write_arm(tmp_path_factory.mktemp("lift_arm"))))


@pytest.mark.parametrize("arm", ["panda", "lift_arm"])
def test_the_logit_is_minus_inf_exactly_where_the_reach_bound_proves(arm, request):
    """The classifier's graph holds the same proof as the regions' (a ball for the Panda,
    a capsule for a lift), in torch, in the executor and in ONNX Runtime."""
    from pipeline.models import engines as E
    from pipeline.models import inference as G

    robot = request.getfixturevalue(arm)
    geo = F.ArmGeometry.from_chain(robot.chain)
    assert (geo.lift != (0.0, 0.0)) == (arm == "lift_arm")
    rng = np.random.default_rng(3)
    x = pose.encode(pose.random_rotations(rng, 400), rng.uniform(-1.4, 1.4, (400, 3)))
    x = np.concatenate([x, robot.fk(robot.sample_q(rng, 100))])  # reachable, some at the rim
    torch.manual_seed(0)
    net = F.FeasibilityNet(
        replace(conf_defaults().train.feasibility, members=1, width=8, layers=2), geo
    ).eval()
    with torch.no_grad():
        lg = net.double().logit(torch.as_tensor(x)).numpy()
    far = beyond_reach(x, robot.chain)
    assert far.sum() > 50 and (~far).sum() > 120 and not far[400:].any()
    assert np.isneginf(lg[far]).all() and np.isfinite(lg[~far]).all()
    data = G.export(G.FeasibilityGraph(net.float()))
    x32 = x.astype(np.float32)
    for engine in (E.Executor(data, G.EXEC_BUCKETS), E.OnnxRuntime(data, 1)):
        got = np.concatenate([engine.run({"x": x32[s : s + 32]})[0] for s in range(0, 500, 32)])
        keep = np.abs(F.canonical_features(torch.as_tensor(x), geo)[1].numpy() - geo.radius) > 1e-5
        assert np.array_equal(np.isneginf(got[keep]), far[keep])
        assert np.allclose(got[keep & ~far], lg[keep & ~far], atol=1e-4)


def test_calibrated_threshold_keeps_the_recall_and_is_as_strict_as_possible():
    rng = np.random.default_rng(0)
    label = rng.random(1000) < 0.6
    logit = rng.normal(size=1000) + 2.0 * label
    for target in (0.9, 0.99):
        t = F.calibrate_threshold(logit, label, target)
        assert (logit[label] >= t).mean() >= target
        above = np.sort(logit[label])
        stricter = above[above > t]
        if len(stricter):  # the next stricter threshold would miss the recall target
            assert (logit[label] >= stricter[0]).mean() < target


def test_verify_threshold_is_the_lowest_score_whose_yes_answers_meet_the_share():
    rng = np.random.default_rng(2)
    label = rng.random(2000) < 0.5
    logit = rng.normal(size=2000) + 2.5 * label
    thr = F.calibrate_threshold(logit, label, 0.99)
    for share in (0.01, 0.05, 0.2):
        t = F.verify_threshold(logit, label, thr, share)
        assert t >= thr
        above = logit >= t
        assert (~label[above]).mean() <= share  # the yes answers left unverified meet it
        lower = np.sort(logit[(logit >= thr) & (logit < t)])
        for c in lower:  # no lower cut meets it
            assert (~label[logit >= c]).mean() > share
    assert F.verify_threshold(logit, label, thr, 1.0) == thr  # nothing verified
    assert F.verify_threshold(logit, np.zeros(2000, bool), thr, 0.01) == np.inf  # everything
    # tied scores are one cut: no prefix of them counts alone
    assert F.verify_threshold(np.zeros(4), np.array([1, 0, 1, 1], bool), 0.0, 0.2) == np.inf


def test_fit_learns_a_geometric_rule_and_round_trips(panda):
    geo = F.ArmGeometry.from_chain(panda.chain)
    rng = np.random.default_rng(1)
    x = pose.encode(pose.random_rotations(rng, 4000), rng.uniform(-0.8, 0.8, (4000, 3)))
    x = x[~beyond_reach(x, panda.chain)]
    wrist = F.canonical_features(torch.as_tensor(x), geo)[1].numpy()
    label = (wrist < np.median(wrist)).astype(np.uint8)  # a rule the features can express
    spec = replace(
        conf_defaults().train.feasibility,
        members=2,
        width=32,
        layers=3,
        steps=400,
        batch=256,
        min_tpr=0.95,
    )
    net, rep = F.fit(x, label, geo, spec, seed=0)
    assert rep.calib_tpr >= 0.95 and rep.calib_tnr > 0.9, rep
    blob = F.to_blob(net, rep)
    net2 = F.from_blob(blob)
    xt = torch.as_tensor(x[:50], dtype=torch.float32)
    with torch.no_grad():
        assert (
            torch.allclose(net.logit(xt), net2.logit(xt)) and float(net2.threshold) == rep.threshold
        )
    assert rep.threshold <= rep.verify_above == net2.verify_above
    # a file written before the verified band (no max_false_yes, no verify_above): none
    old = {**blob, "spec": {k: v for k, v in blob["spec"].items() if k != "max_false_yes"}}
    old["report"] = {k: v for k, v in blob["report"].items() if k != "verify_above"}
    net3 = F.from_blob(old)
    assert net3.verify_above == float(net3.threshold) and net3.spec.max_false_yes == 1.0


def test_babbled_poses_hold_the_recall_where_the_labels_miss_positives(panda):
    """Labels that call the hardest third of the feasible poses infeasible (as multi-start
    IK misses hard ones) set a threshold too strict for them; the babbled poses, feasible
    for certain, lower it until min_tpr of them pass."""
    geo = F.ArmGeometry.from_chain(panda.chain)
    rng = np.random.default_rng(4)
    x = pose.encode(pose.random_rotations(rng, 6000), rng.uniform(-0.9, 0.9, (6000, 3)))
    x = x[~beyond_reach(x, panda.chain)]
    wrist = F.canonical_features(torch.as_tensor(x), geo)[1].numpy()
    cut, miss = np.quantile(wrist, [0.5, 0.35])
    label = ((wrist < cut) & (wrist < miss)).astype(np.uint8)  # positives in [miss, cut) missed
    truly = x[wrist < cut]
    spec = replace(
        conf_defaults().train.feasibility, members=1, width=32, layers=3, steps=300, batch=256
    )
    _, alone = F.fit(x, label, geo, spec, seed=0)
    net, rep = F.fit(x, label, geo, spec, seed=0, x_babbled=truly[:1000])
    assert alone.babbled_n == 0 and rep.babbled_n == 1000
    assert rep.threshold < alone.threshold and rep.babbled_recall >= spec.min_tpr
    assert rep.labels_threshold == alone.threshold and np.isnan(alone.babbled_threshold)
    assert rep.threshold == rep.babbled_threshold < rep.labels_threshold  # the babbled one binds
    with torch.no_grad():
        lg = net.logit(torch.as_tensor(truly[1000:], dtype=torch.float32)).numpy()
    assert (lg >= rep.threshold).mean() > 0.97  # fresh certain positives pass too


def _models(panda):
    from tests.conftest import tiny_nets

    torch.manual_seed(0)
    geo = F.ArmGeometry.from_chain(panda.chain)
    nets = tiny_nets(panda)
    z = torch.zeros
    from pipeline.models import flow as FL

    flow = FL.IKFlow(
        replace(conf_defaults().train.flow, layers=3, width=16, depth=2),
        geo,
        panda.lower,
        panda.upper,
    )
    for p in flow.parameters():  # not the identity it starts as
        torch.nn.init.normal_(p, std=0.1)
    return {
        "flow_sample": (flow, lambda m, x: m.sample(x, torch.ones(len(x), 7) * 0.3)),
        "flow_log_prob": (flow, lambda m, x: m.log_prob(m.sample(x, z(len(x), 7)), x)),
        "feasibility": (
            F.FeasibilityNet(
                replace(conf_defaults().train.feasibility, members=2, width=16, layers=3), geo
            ),
            lambda m, x: m.logit(x),
        ),
        "inverse": (nets, lambda m, x: m.inverse(x, z(len(x), 2))),
        "forward": (nets, lambda m, x: m.forward_map(m.inverse(x, z(len(x), 2)))[0]),
        "density_px": (nets, lambda m, x: m.log_px(x)),
        "density_pxz": (nets, lambda m, x: m.log_pxz(x, z(len(x), 2))),
    }


@pytest.mark.parametrize(
    "name",
    [
        "feasibility",
        "inverse",
        "forward",
        "density_px",
        "density_pxz",
        "flow_sample",
        "flow_log_prob",
    ],
)
def test_model_contract(panda, name):
    """Every model: batched, row-independent, float32 in and out, empty batch -> empty."""
    model, call = _models(panda)[name]
    model.eval()
    x = torch.as_tensor(_poses(panda, 9), dtype=torch.float32)
    with torch.no_grad():
        full = call(model, x)
        parts = torch.cat([call(model, x[:4]), call(model, x[4:])])
        empty = call(model, x[:0])
    assert full.shape[0] == 9 and full.dtype == torch.float32
    assert torch.allclose(full, parts, atol=1e-5)  # a row's output ignores the other rows
    assert empty.shape[0] == 0
    assert torch.isfinite(full).all()


def test_exported_graph_follows_any_in_place_weight_change(panda):
    """The ONNX graph that inference runs is exported again when any member's weight
    changes in place (a cache keyed on one weight would miss the last member's bias)."""
    from pipeline.models.inference import FeasibilityGraph, GraphCache

    geo = F.ArmGeometry.from_chain(panda.chain)
    torch.manual_seed(0)
    net = F.FeasibilityNet(
        replace(conf_defaults().train.feasibility, members=3, width=16, layers=3), geo
    ).eval()
    x = _poses(panda, 20).astype(np.float32)
    cache = GraphCache(FeasibilityGraph(net))
    before = cache.runner().run({"x": x})[0]
    with torch.no_grad():
        net.members[-1].net[-1].bias.add_(1.0)
        ref = net.logit(torch.as_tensor(x)).numpy()
    after = cache.runner().run({"x": x})[0]
    keep = np.isfinite(ref)
    assert keep.any() and np.allclose(after[keep], ref[keep], atol=1e-5)
    assert np.abs(after[keep] - before[keep]).min() > 0.3  # the change reached the graph
