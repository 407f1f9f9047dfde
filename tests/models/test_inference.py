"""The ONNX inference graphs: the exported classifier and flow give the torch modules'
numbers on random and held-out poses, train writes them beside model.pt (for other
languages) while load derives its own from the checked weights, outputs are checked,
docs/deployment.md's onnxruntime snippet reproduces feasible(), and `pipeline export` works."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from pipeline.models import engines as E
from pipeline.models import inference as G
from pipeline.models.api import ReachabilityModel
from tests.conftest import tiny_nets

DEPLOYMENT = Path(__file__).resolve().parents[2] / "docs" / "deployment.md"


def _random_poses(panda, n: int, seed: int = 0) -> np.ndarray:
    """Poses of random configurations, plus random rotations at random positions (many
    beyond the reach bound)."""
    from pipeline.kinematics.pose import encode, random_rotations

    rng = np.random.default_rng(seed)
    near = panda.fk(panda.sample_q(rng, n // 2))
    far = encode(random_rotations(rng, n - n // 2), rng.uniform(-1.5, 1.5, (n - n // 2, 3)))
    return np.concatenate([near, far])


def _held_out(smoke_run) -> np.ndarray:
    with h5py.File(smoke_run / "near.h5") as f:
        return f["x"][:].astype(np.float64)


def test_feasibility_graph_matches_torch(smoke_run, panda):
    """Equal decisions and logits within 1e-4 (float32 on both sides) on random and
    held-out poses; -inf exactly where the reach bound proves a pose infeasible."""
    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    for x in (_random_poses(panda, 400), _held_out(smoke_run)):
        with torch.no_grad():
            ref = m.classifier.logit(torch.as_tensor(x, dtype=torch.float32)).numpy()
        lg = m.feasibility_score(x)
        assert (np.isneginf(lg) == np.isneginf(ref)).all()
        fin = np.isfinite(ref)
        assert fin.any() and np.abs(lg[fin] - ref[fin]).max() < 1e-4
        assert ((lg >= m.feasibility_threshold) == (ref >= float(m.classifier.threshold))).all()
        one = np.array([m.feasible(x[i : i + 1])[0] for i in range(0, len(x), 7)])
        assert (one == m.feasible(x)[::7]).all()  # one query decides as the batch does


def test_flow_graph_matches_torch(smoke_run, panda):
    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    x = np.concatenate(
        [panda.fk(panda.sample_q(np.random.default_rng(1), 50)), _held_out(smoke_run)]
    )
    z = np.random.default_rng(2).standard_normal((len(x), panda.nq))
    with torch.no_grad():
        t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
        ref = m.flow.sample(t(x), t(z), clamp=False).numpy()
    assert np.abs(m._sampler.sample(x, z) - ref).max() < 1e-4


def test_train_writes_graphs_with_their_weights_digest(smoke_run):
    """The graphs beside model.pt carry the digest of the weights they were exported from
    (for other languages, which load them without this package)."""
    run = smoke_run / "run"
    m = ReachabilityModel.load(run, device="cpu", warmup=False)
    for name, cache in m._graphs.items():
        assert G.graph_digest((run / name).read_bytes()) == G.weights_digest(cache.graph)


def _with_metadata_of(crafted: bytes, real: bytes) -> bytes:
    """``crafted`` carrying ``real``'s metadata (its weights digest): what a probe copied."""
    import onnx

    model, src = onnx.load_from_string(crafted), onnx.load_from_string(real)
    del model.metadata_props[:]
    model.metadata_props.extend(src.metadata_props)
    return model.SerializeToString()


def test_graph_files_are_never_trusted_on_their_metadata(smoke_run, tmp_path):
    """Probe defect: a crafted feasibility.onnx with the real digest in its metadata was
    used as is (here: a graph answering 'feasible' with score 9 for every pose). load()
    derives the graphs from the checked weights; the files beside model.pt are not read."""
    import shutil

    from onnx import TensorProto, helper

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run)
    nodes = [
        helper.make_node("ReduceSum", ["x"], ["s"], keepdims=0, axes=[1]),
        helper.make_node("Mul", ["s", "zero"], ["z0"]),
        helper.make_node("Add", ["z0", "nine"], ["score"]),
        helper.make_node("GreaterOrEqual", ["score", "zero"], ["feasible"]),
    ]
    g = helper.make_graph(
        nodes,
        "evil",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 9])],
        [
            helper.make_tensor_value_info("score", TensorProto.FLOAT, ["n"]),
            helper.make_tensor_value_info("feasible", TensorProto.BOOL, ["n"]),
        ],
        [
            helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
            helper.make_tensor("nine", TensorProto.FLOAT, [], [9.0]),
        ],
    )
    evil = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()
    real = (run / G.FEASIBILITY_GRAPH).read_bytes()
    (run / G.FEASIBILITY_GRAPH).write_bytes(_with_metadata_of(evil, real))
    assert G.graph_digest((run / G.FEASIBILITY_GRAPH).read_bytes()) == G.graph_digest(real)
    x = _held_out(smoke_run)
    ref = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    m = ReachabilityModel.load(run, device="cpu", warmup=False)
    assert np.array_equal(m.feasibility_score(x), ref.feasibility_score(x))
    assert not m.feasible(x).all()


@pytest.mark.parametrize("part", ["classifier", "flow"])
def test_non_finite_graph_outputs_are_a_data_error(smoke_run, part):
    """Probe defect: NaN weights gave NaN scores and all-False feasible(), and solve() no ok,
    with no error. A NaN (or +inf) score or joint value from a graph is one DataError."""
    from pipeline.errors import DataError

    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    x = _held_out(smoke_run)[:4]
    module = m.classifier if part == "classifier" else m.flow
    with torch.no_grad():
        next(module.parameters()).fill_(float("nan"))  # the graph is exported again from them
    call = m.feasible if part == "classifier" else lambda x: m.sample_inverse(x, 2)
    with pytest.raises(DataError, match=r"non-finite|NaN"):
        call(x)


def test_outputs_of_the_wrong_length_are_a_data_error():
    """Probe defect: a graph answering 2N rows (or one row for all) was returned as is."""
    from onnx import TensorProto, helper

    from pipeline.errors import DataError

    g = helper.make_graph(
        [helper.make_node("Concat", ["x", "x"], ["y"], axis=0)],
        "double",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["m", 3])],
    )
    data = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()
    runner = G.Runner(data)
    for rows in (1, 40):  # the executor and ONNX Runtime
        with pytest.raises(DataError, match=f"for {rows} rows"):
            runner.run({"x": np.zeros((rows, 3), np.float32)})


def test_stale_graph_files_are_not_used(smoke_run, tmp_path):
    """A graph file from other weights (digest mismatch) is ignored: the model exports its own."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run)
    m = ReachabilityModel.load(run, device="cpu", warmup=False)
    with torch.no_grad():
        m.classifier.members[0].net[-1].bias.add_(5.0)
    (run / G.FEASIBILITY_GRAPH).write_bytes(G.export(G.FeasibilityGraph(m.classifier)))
    fresh = ReachabilityModel.load(
        run, device="cpu", warmup=False
    )  # the original weights, a changed file
    x = _held_out(smoke_run)
    with torch.no_grad():
        ref = fresh.classifier.logit(torch.as_tensor(x, dtype=torch.float32)).numpy()
    fin = np.isfinite(ref)
    assert np.abs(fresh.feasibility_score(x)[fin] - ref[fin]).max() < 1e-4


def test_damaged_graph_files_are_exported_again(smoke_run, tmp_path):
    """Probe defect: random bytes in feasibility.onnx / inverse.onnx beside model.pt raised
    protobuf's DecodeError from feasible(); a damaged file is treated like a stale one."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run)
    for name in (G.FEASIBILITY_GRAPH, G.INVERSE_GRAPH):
        (run / name).write_bytes(np.random.default_rng(0).bytes(1024))
    x = _held_out(smoke_run)
    ref = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    m = ReachabilityModel.load(run, device="cpu", warmup=False)
    assert np.array_equal(m.feasible(x), ref.feasible(x))
    assert m.sample_inverse(x[:2], 3).shape == (2, 3, 7)


def test_the_docs_onnxruntime_snippet_reproduces_feasible(smoke_run, capsys):
    """docs/deployment.md's ten lines (numpy + onnxruntime only) give feasible()'s decision."""
    text = DEPLOYMENT.read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "onnxruntime" in b)
    run = smoke_run / "run"
    code = code.replace("runs/default", str(run))
    ns: dict = {}
    exec(compile(code, "docs/deployment.md", "exec"), ns)
    m = ReachabilityModel.load(run, device="cpu", warmup=False)
    assert bool(ns["feasible"][0]) == bool(m.feasible(ns["x"].astype(np.float64))[0])
    ref = m.feasibility_score(ns["x"].astype(np.float64))[0]
    assert np.isclose(float(ns["score"][0]), ref, atol=1e-5) or np.isneginf(ref)
    assert capsys.readouterr().out.strip().split()[0] in ("True", "False")


def test_export_command(smoke_run, tmp_path):
    import shutil

    from typer.testing import CliRunner

    from pipeline.cli import app

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run)
    for name in G.GRAPHS:
        (run / name).unlink()
    res = CliRunner().invoke(app, ["export", "--run", str(run)])
    assert res.exit_code == 0, res.output
    assert all((run / name).is_file() for name in G.GRAPHS)
    assert not list(run.glob("*.tmp-*"))
    bad = CliRunner().invoke(app, ["export", "--run", str(tmp_path / "nothing")])
    assert bad.exit_code == 2 and "no model.pt" in bad.output


@pytest.mark.parametrize("rows", [1, 300])
def test_runner_picks_a_session_by_batch_size(smoke_run, rows):
    """One-thread session up to SMALL_ROWS rows, the multi-thread one above (started at its
    first use, or by warmup() at load): same numbers."""
    m = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    runner = m._graphs[G.FEASIBILITY_GRAPH].runner()
    x = np.resize(_held_out(smoke_run), (rows, 9)).astype(np.float32)
    out = runner.run({"x": x})[0]
    assert (runner._large is not None) == (rows > G.SMALL_ROWS)
    warm = ReachabilityModel.load(smoke_run / "run", device="cpu")  # warmup() starts both
    assert warm._graphs[G.FEASIBILITY_GRAPH].runner()._large is not None
    ref = E.session(runner.data, 1).run(None, {"x": x})[0]
    assert np.allclose(out, ref, atol=1e-6, equal_nan=True)


def test_paper_recipe_runs_through_the_same_graphs(tmp_path, panda):
    """A model without classifier and flow (recipe=paper): feasibility.onnx is the density
    rule (log p(x) >= rho_x) and inverse.onnx is I(x, z); write_graphs writes both."""
    from pipeline.compose import compose
    from pipeline.models.checkpoint import save_model
    from pipeline.stages.train_nets import model_blob

    torch.manual_seed(0)
    nets = tiny_nets(panda)
    x = _random_poses(panda, 200)
    with torch.no_grad():
        lp = nets.log_px(torch.as_tensor(x, dtype=torch.float32)).numpy()
    rho_x = float(np.median(lp))  # half the poses on each side
    blob = model_blob(
        nets,
        compose(["profile=smoke", "recipe=paper"]),
        {"rho_x": rho_x, "rho_c": -1e9},
        {"joint_names": panda.joint_names},
    )
    save_model(tmp_path / "model.pt", blob)
    assert [p.name for p in G.write_graphs(tmp_path)] == list(G.GRAPHS)
    m = ReachabilityModel.load(tmp_path, device="cpu", warmup=False)
    assert m.classifier is None and m.flow is None
    assert np.abs(m.feasibility_score(x) - lp).max() < 1e-4
    one = np.array([m.feasibility_score(x[i : i + 1])[0] for i in range(20)])
    assert np.abs(one - lp[:20]).max() < 1e-4  # one query: the compiled executor
    assert 1 in m._graphs[G.FEASIBILITY_GRAPH].runner().executor.compiled
    near = np.abs(lp - rho_x) < 1e-4  # float32 ties at the threshold may go either way
    assert (m.feasible(x)[~near] == (lp >= rho_x)[~near]).all()
    z = np.random.default_rng(0).standard_normal((len(x), 2)).astype(np.float32)
    (q,) = G.Runner((tmp_path / G.INVERSE_GRAPH).read_bytes()).run(
        {"x": x.astype(np.float32), "z": z}
    )
    with torch.no_grad():
        ref = nets.inverse(torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(z)).numpy()
    assert np.abs(q - ref).max() < 1e-4
