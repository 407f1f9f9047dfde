"""One contract for every inference engine (pipeline.models.engines): the graph's outputs,
in its order, for any row count it takes, equal to the torch module's."""

from typing import ClassVar

import numpy as np
import pytest
import torch
from torch import nn

from pipeline.errors import DataError
from pipeline.graphexec import UnsupportedGraphError
from pipeline.models import engines as E
from pipeline.models import inference as G


class _Net(nn.Module):
    """Two inputs, two outputs: the shapes of the inverse graph (x, z) -> q, plus a score."""

    inputs: ClassVar[dict[str, int]] = {"x": 9, "z": 3}
    outputs = ("q", "score")

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.a = nn.Sequential(nn.Linear(12, 16), nn.Tanh(), nn.Linear(16, 3))

    def forward(self, x, z):
        q = self.a(torch.cat([x, z], dim=1))
        return q, q.sum(dim=1)


@pytest.fixture(scope="module")
def net():
    m = _Net().eval()
    return m, G.export(m)


ENGINES = {
    "executor": lambda data: E.Executor(data, G.EXEC_BUCKETS),
    "ort-1": lambda data: E.OnnxRuntime(data, 1),
    "ort-2": lambda data: E.OnnxRuntime(data, 2),
}


def _feeds(rows: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(rows)
    return {
        "x": rng.standard_normal((rows, 9)).astype(np.float32),
        "z": rng.standard_normal((rows, 3)).astype(np.float32),
    }


@pytest.mark.parametrize("name", list(ENGINES))
@pytest.mark.parametrize("rows", [1, 3, 32])
def test_every_engine_answers_as_the_torch_module(net, name, rows):
    module, data = net
    engine = ENGINES[name](data)
    assert isinstance(engine, E.Engine)
    feeds = _feeds(rows)
    with torch.no_grad():
        want = [t.numpy() for t in module(*(torch.from_numpy(v) for v in feeds.values()))]
    got = engine.run(feeds)
    assert [g.shape for g in got] == [w.shape for w in want]
    for g, w in zip(got, want, strict=True):
        assert np.abs(g - w).max() < 1e-5


def test_the_runner_picks_the_executor_then_one_thread_then_two(net):
    _, data = net
    runner = G.Runner(data, threads=2)
    assert runner.engine_for(1) is runner.executor
    assert runner.engine_for(G.EXEC_ROWS) is runner.executor
    small, large = runner.engine_for(G.EXEC_ROWS + 1), runner.engine_for(G.SMALL_ROWS + 1)
    assert isinstance(small, E.OnnxRuntime) and isinstance(large, E.OnnxRuntime)
    assert small is not large and runner.engine_for(G.SMALL_ROWS) is small
    assert G.Runner(data, threads=1).engine_for(G.SMALL_ROWS + 1) is not None


def test_the_executor_compiles_a_bucket_once_and_pads_to_it(net):
    _, data = net
    ex = E.Executor(data, G.EXEC_BUCKETS)
    feeds = _feeds(3)
    a = ex.run(feeds)
    assert ex.compiled == (4,)  # 3 rows run the 4-row program
    assert all(len(o) == 3 for o in a)
    ex.warmup()
    assert ex.compiled == G.EXEC_BUCKETS


def test_onnx_runtime_errors_are_data_errors(net):
    _, data = net
    with pytest.raises(DataError, match="ONNX Runtime failed"):
        E.OnnxRuntime(data, 1).run({"x": np.zeros((2, 5), np.float32)})
    with pytest.raises(DataError, match="not a loadable ONNX graph"):
        E.OnnxRuntime(b"not a graph", 1)


def test_a_graph_the_executor_cannot_run_stays_on_onnx_runtime(net):
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 4])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", 4])
    graph = helper.make_graph([helper.make_node("Softmax", ["x"], ["y"], axis=1)], "g", [x], [y])
    data = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()
    onnx.checker.check_model(onnx.load_from_string(data))
    with pytest.raises(UnsupportedGraphError):
        E.Executor(data, (1,)).run({"x": np.zeros((1, 4), np.float32)})
    runner = G.Runner(data)
    out = runner.run({"x": np.zeros((1, 4), np.float32)})[0]
    assert np.allclose(out, 0.25) and runner.executor is None
