"""The compiled executor of the exported graphs (pipeline.graphexec): every operation
it lowers gives ONNX Runtime's numbers, the trained graphs give ORT's scores and decisions,
the scratch space is reused, bad programs and feeds are refused, and graphs outside its
operations stay on ONNX Runtime."""

from __future__ import annotations

import threading

import numpy as np
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from pipeline.graphexec.executor import Program, UnsupportedGraphError, _kernel
from pipeline.models import inference as G
from pipeline.models.api import ReachabilityModel

F = TensorProto.FLOAT


def _graph(nodes, inputs, outputs, inits=()) -> bytes:
    """An opset-17 model: inputs/outputs are (name, shape) with 'n' the batch dim."""
    vi = lambda nm, sh: helper.make_tensor_value_info(nm, F, list(sh))  # noqa: E731
    g = helper.make_graph(
        nodes,
        "g",
        [vi(*i) for i in inputs],
        [
            vi(*o) if len(o) == 2 else helper.make_tensor_value_info(o[0], o[2], list(o[1]))
            for o in outputs
        ],
        [numpy_helper.from_array(np.asarray(v), nm) for nm, v in inits],
    )
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def _ort(data: bytes, feeds: dict) -> list:
    return ort.InferenceSession(data, providers=["CPUExecutionProvider"]).run(None, feeds)


W = np.random.default_rng(0).standard_normal((5, 4)).astype(np.float32)
node = helper.make_node
CASES = {  # name -> (nodes, inputs, outputs, initializers)
    "elementwise and broadcasting": (
        [
            node("Mul", ["x", "w"], ["a"]),
            node("Sub", ["a", "x"], ["b"]),
            node("Div", ["b", "w"], ["c"]),
            node("Add", ["c", "s"], ["y"]),
        ],
        [("x", ("n", 4))],
        [("y", ("n", 4))],
        [("w", np.array([1.5, -2.0, 0.5, 3.0], np.float32)), ("s", np.float32(0.25))],
    ),
    "unary functions": (
        [
            node("Sigmoid", ["x"], ["a"]),
            node("Tanh", ["x"], ["b"]),
            node("Exp", ["x"], ["c"]),
            node("Atan", ["x"], ["d"]),
            node("Floor", ["x"], ["e"]),
            node("Abs", ["x"], ["f"]),
            node("Relu", ["x"], ["g"]),
            node("Neg", ["x"], ["h"]),
            node("Softplus", ["x"], ["i"]),
            node("Concat", ["a", "b", "c", "d", "e", "f", "g", "h", "i"], ["y"], axis=1),
        ],
        [("x", ("n", 6))],
        [("y", ("n", 54))],
        [],
    ),
    "sqrt, clip, comparisons and where": (
        [
            node("Abs", ["x"], ["a"]),
            node("Sqrt", ["a"], ["b"]),
            node("Clip", ["x", "lo", "hi"], ["c"]),
            node("Greater", ["x", "z"], ["m"]),
            node("Less", ["x", "lo"], ["l"]),
            node("Or", ["m", "l"], ["o"]),
            node("Where", ["o", "b", "c"], ["y"]),
            node("Cast", ["o"], ["f"], to=1),
        ],
        [("x", ("n", 5))],
        [("y", ("n", 5)), ("f", ("n", 5))],
        [("lo", np.float32(-0.5)), ("hi", np.float32(0.7)), ("z", np.float32(0.1))],
    ),
    "data movement": (
        [
            node("Slice", ["x", "st", "en", "ax"], ["a"]),
            node("Transpose", ["x"], ["t"], perm=[0, 2, 1]),
            node("Reshape", ["t", "sh"], ["r"]),
            node("Gather", ["r", "gi"], ["g"], axis=1),
            node("Split", ["x", "sp"], ["s1", "s2"], axis=2),
            node("Unsqueeze", ["g", "ua"], ["u"]),
            node("Squeeze", ["u", "ua"], ["q"]),
            node("Flatten", ["a"], ["fl"], axis=1),
            node("Slice", ["x", "z0", "z1", "ax"], ["e0"]),
            node("Reshape", ["e0", "sh"], ["e1"]),
            node("Expand", ["e1", "esh"], ["ex"]),
            node("Flatten", ["s2"], ["s2f"], axis=1),
            node("Concat", ["fl", "q", "s2f", "ex"], ["y"], axis=1),
        ],
        [("x", ("n", 3, 4))],
        [("y", ("n", 17))],
        [
            ("st", np.array([1, 1])),
            ("en", np.array([3, 4])),
            ("ax", np.array([1, 2])),
            ("sh", np.array([0, -1])),
            ("gi", np.array([5, 0, 11, 2])),
            ("sp", np.array([3, 1])),
            ("ua", np.array([1])),
            ("z0", np.array([0, 0])),
            ("z1", np.array([1, 1])),
            ("esh", np.array([1, 4])),
        ],
    ),
    "reductions and layer norm": (
        [
            node("ReduceSum", ["x", "ax"], ["a"], keepdims=0),
            node("ReduceMean", ["x"], ["b"], axes=[1], keepdims=0),
            node("ReduceL2", ["x"], ["c"], axes=[2], keepdims=0),
            node("ReduceMax", ["x"], ["d"], axes=[1, 2], keepdims=1),
            node("ReduceLogSumExp", ["x"], ["e"], axes=[2], keepdims=0),
            node("Flatten", ["d"], ["d2"], axis=1),
            node("Flatten", ["c"], ["c2"], axis=1),
            node("LayerNormalization", ["x", "ls", "lb"], ["ln"], axis=-1, epsilon=1e-5),
            node("Flatten", ["ln"], ["ln2"], axis=1),
            node("Concat", ["a", "b", "c2", "d2", "ln2", "e"], ["y"], axis=1),
        ],
        [("x", ("n", 3, 20))],
        [("y", ("n", 20 + 20 + 3 + 1 + 60 + 3))],
        [
            ("ax", np.array([1])),
            ("ls", np.linspace(0.5, 1.5, 20).astype(np.float32)),
            ("lb", np.linspace(-1, 1, 20).astype(np.float32)),
        ],
    ),
    "matmul and gemm": (
        [
            node("MatMul", ["x", "w"], ["a"]),
            node("Gemm", ["x", "wt", "b"], ["g"], transB=1, alpha=0.5, beta=2.0),
            node("Gemm", ["x", "w", "bm"], ["h"]),
            node("Reshape", ["x", "s3"], ["x3"]),
            node("MatMul", ["x3", "wb"], ["m3"]),
            node("Reshape", ["m3", "s2"], ["m2"]),
            node("MatMul", ["x", "v"], ["mv"]),
            node("Unsqueeze", ["mv", "one"], ["mv2"]),
            node("Concat", ["a", "g", "h", "m2", "mv2"], ["y"], axis=1),
        ],
        [("x", ("n", 5))],
        [("y", ("n", 4 + 4 + 4 + 3 + 1))],
        [
            ("w", W),
            ("wt", W.T.copy()),
            ("b", np.arange(4, dtype=np.float32)),
            ("bm", np.full((1, 4), 0.5, np.float32)),
            ("s3", np.array([-1, 1, 5])),
            ("wb", np.random.default_rng(1).standard_normal((1, 5, 3)).astype(np.float32)),
            ("s2", np.array([-1, 3])),
            ("v", np.arange(5, dtype=np.float32)),
            ("one", np.array([1])),
        ],
    ),
    "logic, min/max, shapes and the rest": (
        [
            node("Abs", ["x"], ["a"]),
            node("Add", ["a", "one"], ["a1"]),
            node("Log", ["a1"], ["lg"]),
            node("Pow", ["a1", "two"], ["pw"]),
            node("Max", ["x", "z"], ["mx"]),
            node("Min", ["x", "z"], ["mn"]),
            node("GreaterOrEqual", ["x", "z"], ["ge"]),
            node("LessOrEqual", ["x", "z"], ["le"]),
            node("Equal", ["ge", "le"], ["eq"]),
            node("And", ["ge", "le"], ["an"]),
            node("Not", ["an"], ["nt"]),
            node("Cast", ["nt"], ["c1"], to=1),
            node("Cast", ["eq"], ["c2"], to=1),
            node("Identity", ["x"], ["idn"]),
            node("ReduceL2", ["x"], ["l2"], axes=[1], keepdims=1),
            node("ReduceMin", ["x"], ["rmin"], axes=[1], keepdims=1),
            node(
                "Constant",
                [],
                ["k"],
                value=numpy_helper.from_array(np.array([[0.5, -1.0, 2.0]], np.float32)),
            ),
            node("Add", ["x", "k"], ["xk"]),
            node("Shape", ["x"], ["sh"]),
            node(
                "ConstantOfShape",
                ["sh"],
                ["half"],
                value=numpy_helper.from_array(np.array([0.5], np.float32)),
            ),
            node("Mul", ["x", "half"], ["xh"]),
            node(
                "Concat",
                ["lg", "pw", "mx", "mn", "c1", "c2", "idn", "l2", "rmin", "xk", "xh"],
                ["y"],
                axis=1,
            ),
        ],
        [("x", ("n", 3))],
        [("y", ("n", 3 * 9 + 2))],
        [
            ("one", np.ones(1, np.float32)),
            ("two", np.full(1, 2.0, np.float32)),
            ("z", np.array([0.1, -0.2, 0.0], np.float32)),
        ],
    ),
}


def test_every_supported_operation_has_a_case():
    """SUPPORTED_OPS is the executor's explicit list: each one runs against ONNX Runtime
    in a case below."""
    from pipeline.graphexec import SUPPORTED_OPS

    used = {n.op_type for nodes, *_ in CASES.values() for n in nodes}
    assert used >= SUPPORTED_OPS, sorted(SUPPORTED_OPS - used)


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("rows", [1, 3, 40])
def test_every_operation_gives_onnxruntime_numbers(case, rows):
    nodes, inputs, outputs, inits = CASES[case]
    data = _graph(nodes, inputs, outputs, inits)
    rng = np.random.default_rng(rows)
    feeds = {
        nm: (rng.standard_normal(tuple(rows if d == "n" else d for d in sh)) * 2).astype(np.float32)
        for nm, sh in inputs
    }
    ref, got = _ort(data, feeds), Program(data, rows).run(feeds)
    for r, g in zip(ref, got, strict=True):
        assert g.shape == r.shape and g.dtype == r.dtype
        assert np.allclose(g, r, rtol=2e-6, atol=2e-6), np.abs(g - r).max()


def test_transcendentals_over_their_range():
    """The polynomial e^x within 3e-7 relative of float64 (2.5 ulp; float32 libm: 1.9e-7),
    sigmoid and tanh from it within 2e-7."""
    x = np.linspace(-87, 88, 20001, dtype=np.float32)[None]
    data = _graph(
        [node("Exp", ["x"], ["e"]), node("Sigmoid", ["x"], ["s"]), node("Tanh", ["x"], ["t"])],
        [("x", ("n", x.shape[1]))],
        [("e", ("n", x.shape[1])), ("s", ("n", x.shape[1])), ("t", ("n", x.shape[1]))],
    )
    e, s, t = Program(data, 1).run({"x": x})
    x64 = x.astype(np.float64)
    assert (np.abs(e / np.exp(x64) - 1) < 3e-7).all()
    assert (np.abs(s - 1 / (1 + np.exp(-x64))) < 1e-7 + 2e-7 * np.abs(s)).all()
    assert (np.abs(t - np.tanh(x64)) < 2e-7).all()


def test_scratch_space_is_reused():
    """A chain of 20 elementwise nodes needs the space of 4 values (the input and the
    output, kept whole, and two intermediates in turn), not 21."""
    nodes = [node("Sigmoid", ["x" if i == 0 else f"v{i - 1}"], [f"v{i}"]) for i in range(19)]
    nodes.append(node("Neg", ["v18"], ["y"]))
    data = _graph(nodes, [("x", ("n", 64))], [("y", ("n", 64))])
    p = Program(data, 8)
    assert p.arena_floats == 4 * 8 * 64
    x = np.random.default_rng(0).standard_normal((8, 64)).astype(np.float32)
    assert np.allclose(p.run({"x": x})[0], _ort(data, {"x": x})[0], atol=1e-6)


@pytest.fixture(scope="module")
def trained(smoke_run):
    return ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)


@pytest.mark.parametrize("rows", [1, 4, G.EXEC_ROWS])
def test_trained_graphs_agree_with_onnxruntime(trained, smoke_run, panda, rows):
    """The smoke run's classifier and flow: scores within 1e-5, -inf at the same poses,
    equal decisions away from the threshold, joint draws within 1e-4 rad."""
    import h5py

    with h5py.File(smoke_run / "near.h5") as f:
        held = f["x"][:].astype(np.float32)
    rng = np.random.default_rng(rows)
    rand = panda.fk(panda.sample_q(rng, rows)).astype(np.float32)
    thr = float(trained.feasibility_threshold)
    for x in (np.resize(held, (rows, 9)), rand):
        fdata = trained._graphs[G.FEASIBILITY_GRAPH].runner().data
        (s_ref, d_ref), (s, d) = _ort(fdata, {"x": x}), Program(fdata, rows).run({"x": x})
        assert (np.isneginf(s) == np.isneginf(s_ref)).all()
        fin = np.isfinite(s_ref)
        assert np.abs(s[fin] - s_ref[fin]).max(initial=0) < 1e-5
        far = np.abs(s_ref - thr) > 1e-4
        assert (d[far] == d_ref[far]).all()
        idata = trained._graphs[G.INVERSE_GRAPH].runner().data
        z = rng.standard_normal((rows, panda.nq)).astype(np.float32)
        (q_ref,), (q,) = _ort(idata, {"x": x, "z": z}), Program(idata, rows).run({"x": x, "z": z})
        assert np.abs(q - q_ref).max() < 1e-4


def test_runner_uses_the_executor_up_to_exec_rows(trained):
    runner = trained._graphs[G.FEASIBILITY_GRAPH].runner()
    x = np.zeros((G.EXEC_ROWS + 1, 9), np.float32)
    x[:, 3], x[:, 7] = 1.0, 1.0
    runner.run({"x": x[:2]})
    runner.run({"x": x})
    assert (
        2 in runner.executor.compiled and runner.engine_for(G.EXEC_ROWS + 1) is not runner.executor
    )


def test_programs_of_one_graph_share_its_weights(trained):
    runner = trained._graphs[G.INVERSE_GRAPH].runner()
    one, four = runner.executor._program(1), runner.executor._program(4)
    assert one.weights is four.weights and one.weights.size > 0


def test_calls_from_threads_equal_one_call(trained, panda):
    runner = trained._graphs[G.INVERSE_GRAPH].runner()
    rng = np.random.default_rng(3)
    feeds = [
        {
            "x": panda.fk(panda.sample_q(rng, 4)).astype(np.float32),
            "z": rng.standard_normal((4, panda.nq)).astype(np.float32),
        }
        for _ in range(8)
    ]
    want = [runner.run(f)[0] for f in feeds]
    got: dict[int, list] = {}

    def work(t: int) -> None:
        got[t] = [runner.run(f)[0] for f in feeds for _ in range(20)][::20]

    threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for t in range(4):
        assert all(np.array_equal(a, b) for a, b in zip(got[t], want, strict=True))


def test_a_symbolic_dim_besides_the_batch_is_refused():
    data = _graph([node("Neg", ["x"], ["y"])], [("x", ("n", "m"))], [("y", ("n", "m"))])
    with pytest.raises(UnsupportedGraphError, match="besides the batch"):
        Program(data, 2)


def test_unsupported_graph_stays_on_onnxruntime():
    data = _graph([node("Softmax", ["x"], ["y"], axis=1)], [("x", ("n", 4))], [("y", ("n", 4))])
    with pytest.raises(UnsupportedGraphError, match="Softmax"):
        Program(data, 1)
    runner = G.Runner(data)
    x = np.random.default_rng(0).standard_normal((1, 4)).astype(np.float32)
    assert np.allclose(runner.run({"x": x})[0], _ort(data, {"x": x})[0])
    assert runner.executor is None


def test_bad_programs_and_feeds_are_refused():
    k = _kernel()
    rec = np.zeros(24, np.int32)
    rec[:3] = (1, 0, 8)  # MAP of 8 elements ...
    rec[4:10] = (0, 0, 0, 0, 4, 0)  # ... from arena[4:12] of an arena of 8 floats
    with pytest.raises(ValueError, match="outside"):
        k.prepare(
            rec, np.zeros(0, np.float32), 8, np.zeros(0, np.float32), np.zeros(0, np.int32), (), ()
        )
    data = _graph([node("Neg", ["x"], ["y"])], [("x", ("n", 4))], [("y", ("n", 4))])
    p = Program(data, 2)
    with pytest.raises(ValueError, match="bytes"):
        p.run({"x": np.zeros((3, 4), np.float32)})


def test_a_build_older_than_its_source_refuses_to_load(tmp_path, monkeypatch):
    import os

    from pipeline.errors import PipelineError
    from pipeline.graphexec import _kernel as built_kernel
    from pipeline.graphexec import executor as ge

    src = tmp_path / "_kernel.c"
    src.write_text("/* edited */\n")
    built = os.stat(built_kernel.__file__).st_mtime
    os.utime(src, (built + 10, built + 10))
    monkeypatch.setattr(ge, "__file__", str(tmp_path / "executor.py"))
    with pytest.raises(PipelineError, match=r"older than _kernel\.c"):
        ge._kernel()


def _const_of_shape(shape: list[int]) -> bytes:
    """x + ConstantOfShape(shape): a graph whose folding would allocate ``shape``."""
    return _graph(
        [node("ConstantOfShape", ["shape"], ["c"]), node("Add", ["x", "c"], ["y"])],
        [("x", ("n", 4))],
        [("y", ("n", 4))],
        [("shape", np.asarray(shape, np.int64))],
    )


@pytest.mark.parametrize(
    "data, words",
    [
        (_const_of_shape([1_500_000_000, 4]), "ConstantOfShape"),  # 6 GB of float32
        (_const_of_shape([20_000_000_000, 4]), "ConstantOfShape"),  # 80 GB: MemoryError before
        (
            _graph(
                [node("Expand", ["x", "shape"], ["y"])],
                [("x", ("n", 4))],
                [("y", ("m", 4))],
                [("shape", np.asarray([100_000_000, 4], np.int64))],
            ),
            "Expand",
        ),
        (
            _graph([node("Neg", ["x"], ["y"])], [("x", (1_000_000_000, 4))], [("y", ("n", 4))]),
            "a value",
        ),
    ],
)
def test_huge_declared_sizes_are_refused_before_allocating(data, words):
    """Probe defect: ConstantOfShape of 6 GB, an Expand of x to 1e8 rows or an input dim of
    1e9 reached 5 GB RSS while lowering. Sizes are checked from the declared shapes first."""
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(UnsupportedGraphError, match=words):
        Program(data, 2)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # KiB


@pytest.mark.parametrize(
    "nodes, inits, words",
    [
        (
            [node("Gather", ["x", "i"], ["y"], axis=1)],
            [("i", np.asarray([0, 9], np.int64))],
            "Gather|index",
        ),
        ([node("Gather", ["x", "i"], ["y"], axis=1)], [("i", np.asarray([-9], np.int64))], "index"),
        (
            [node("MatMul", ["x", "w"], ["y"])],
            [("w", np.ones((5, 4), np.float32))],
            "MatMul|shapes",
        ),
    ],
)
def test_malformed_graphs_are_unsupported_not_raw_errors(nodes, inits, words):
    """Probe defect: Gather out of range (also negative) raised IndexError, a matmul K
    mismatch ValueError; the executor refuses them as UnsupportedGraphError."""
    data = _graph(nodes, [("x", ("n", 4))], [("y", ("n", 4))], inits)
    with pytest.raises(UnsupportedGraphError, match=words):
        Program(data, 2)
