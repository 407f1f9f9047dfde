"""Inference graphs: each network exported once from its torch module to ONNX, run by ONNX
Runtime.

A planner asks about one pose at a time. There torch eager is dispatch-bound: the
classifier is ~60 small operations at a few microseconds each, the arithmetic ~1% of the
call. The same graph in ONNX Runtime runs in tens of microseconds, still mostly its
per-node dispatch; the compiled executor (:mod:`pipeline.graphexec`) runs it in a
few. The graphs are traced from the torch modules themselves (``torch.onnx.export``), so each network keeps one
definition, and each graph holds everything a deployment needs: the canonical features,
their normalisation, the reach-bound proof and the threshold (classifier), the joint
coordinates (flow). A C++ or ROS planner loads the ``.onnx`` files without this package.

Graphs (``GRAPHS``), written beside ``model.pt``:

- ``feasibility.onnx``: ``x`` (N,9) float32 pose encoding (m, rotation columns) ->
  ``score`` (N,) float32 and ``feasible`` (N,) bool (``score >= threshold``). The score is
  the classifier's logit (-inf where the reach bound proves a pose infeasible); for a model
  without a classifier (``recipe=paper``) it is log p(x) and the threshold rho_x.
- ``inverse.onnx``: ``x`` (N,9), ``z`` float32 latents ~ N(0, I) -> ``q`` (N,nq) float32
  rad. With the flow (the default recipe) z is (N,nq) and q is not clamped to the joint
  limits; for ``recipe=paper`` it is the inverse net I(x, z), z (N,K).

Engines by batch size (:func:`engine`; ``benchmarks/inference.py`` measures all of them at
1, 64 and 4096 rows): up to ``EXEC_ROWS`` rows the compiled executor, up to ``SMALL_ROWS``
ONNX Runtime on the calling thread alone, without spinning, so one query keeps its latency
beside busy processes (no environment variable needed); larger batches ONNX Runtime on
``threads`` intra-op threads.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pipeline.errors import DataError, one_line
from pipeline.graphexec import UnsupportedGraphError
from pipeline.models.engines import Engine, Executor, OnnxRuntime
from pipeline.models.mlp import PackedWeights

OPSET = 17
EXEC_ROWS = 32  # up to this many rows: the compiled executor (benchmarks/graphexec.py)
# the executor's programs, by row count: a call of n rows runs the smallest bucket >= n
# (its rows padded with copies of the first), so warmup() compiles six programs, not 32
EXEC_BUCKETS = (1, 2, 4, 8, 16, 32)
SMALL_ROWS = 256  # up to this many rows: one thread, no spinning (benchmarks/inference.py)
FEASIBILITY_GRAPH = "feasibility.onnx"
INVERSE_GRAPH = "inverse.onnx"
GRAPHS = (FEASIBILITY_GRAPH, INVERSE_GRAPH)
DIGEST_KEY = "weights_sha256"  # metadata: which weights a graph was exported from


class FeasibilityGraph(nn.Module):
    """The classifier as one graph: x (N,9) -> (score (N,) logit, feasible (N,) bool)."""

    outputs = ("score", "feasible")

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net
        self.inputs = {"x": 9}

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logit = self.net.logit(x)
        return logit, logit >= self.net.threshold


class DensityRuleGraph(nn.Module):
    """The paper's rule as one graph: x (N,9) -> (score log p(x) (N,), score >= rho_x)."""

    outputs = ("score", "feasible")

    def __init__(self, nets: nn.Module, rho_x: float):
        super().__init__()
        self.nets = nets
        self.inputs = {"x": 9}
        self.register_buffer("threshold", torch.tensor(float(rho_x)))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lp = self.nets.log_px(x)
        return lp, lp >= self.threshold


class FlowGraph(nn.Module):
    """The flow's sampler as one graph: x (N,9), z (N,nq) -> q (N,nq) rad, unclamped."""

    outputs = ("q",)

    def __init__(self, flow: nn.Module):
        super().__init__()
        self.flow = flow
        self.inputs = {"x": 9, "z": int(flow.input_widths[1])}

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.flow.sample(x, z, clamp=False)


class InverseNetGraph(nn.Module):
    """The paper's inverse net I(x, z) as one graph: x (N,9), z (N,K) -> q (N,nq) rad."""

    outputs = ("q",)

    def __init__(self, nets: nn.Module):
        super().__init__()
        self.nets = nets
        self.inputs = {"x": 9, "z": int(nets.latent_dim)}

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.nets.inverse(x, z)


def weights_digest(module: nn.Module) -> str:
    """sha256 (hex) over a module's state dict (names and float32 bytes, in order)."""
    h = hashlib.sha256()
    for name, t in module.state_dict().items():
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def export(graph: nn.Module) -> bytes:
    """The ONNX graph (bytes) of a graph module (:class:`FeasibilityGraph`, ...), traced
    on the CPU in float32, batch size dynamic, its weights' digest in the metadata."""
    import copy

    import onnx

    src = copy.deepcopy(graph).cpu().float().eval()
    names = list(src.inputs)
    inputs = tuple(torch.zeros(2, d) for d in src.inputs.values())
    axes = {n: {0: "n"} for n in (*names, *src.outputs)}
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        # torch 2.13's TorchScript exporter: no onnxscript needed, and these graphs have no
        # control flow for the newer exporter to gain on
        warnings.simplefilter("ignore")
        torch.onnx.export(
            src,
            inputs,
            buf,
            dynamo=False,
            opset_version=OPSET,
            input_names=names,
            output_names=list(src.outputs),
            dynamic_axes=axes,
        )
    model = onnx.load_from_string(buf.getvalue())
    meta = {
        DIGEST_KEY: weights_digest(graph),
        "graph": type(graph).__name__,
        "producer": "pipeline",
    }
    if hasattr(src, "threshold") or hasattr(getattr(src, "net", None), "threshold"):
        thr = src.threshold if hasattr(src, "threshold") else src.net.threshold
        meta["threshold"] = repr(float(thr))
        above = getattr(getattr(src, "net", src), "verify_above", None)
        if above is not None:  # yes answers scoring under this, feasible() verifies by solve()
            meta["verify_above"] = repr(float(above))
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    return model.SerializeToString()


def graph_digest(data: bytes) -> str | None:
    """The weights digest stored in an exported graph (None if it has none, or if ``data``
    is not an ONNX graph at all: a damaged file is exported again, like a stale one)."""
    import onnx
    from google.protobuf.message import DecodeError

    try:
        model = onnx.load_from_string(data)
    except (DecodeError, ValueError, RuntimeError):
        return None
    return next((p.value for p in model.metadata_props if p.key == DIGEST_KEY), None)


def model_graphs(blob: dict) -> dict[str, nn.Module]:
    """The graph modules of a ``model.pt`` blob: file name -> module (both files, whatever
    the recipe: the classifier or the density rule, the flow or I(x, z))."""
    from pipeline.models import feasibility, flow
    from pipeline.models import nets as N

    nets = None
    if blob.get("feasibility") is None or blob.get("flow") is None:
        nets = N.from_blob(blob)
    return graph_modules(
        feasibility.from_blob(blob["feasibility"]) if blob.get("feasibility") is not None else None,
        flow.from_blob(blob["flow"]) if blob.get("flow") is not None else None,
        nets,
        float(blob["rho_x"]),
    )


def graph_modules(classifier, flow, nets, rho_x: float) -> dict[str, nn.Module]:
    """File name -> graph module: the classifier (else the density rule on ``nets``) and
    the flow (else ``nets``' I(x, z))."""
    return {
        FEASIBILITY_GRAPH: FeasibilityGraph(classifier)
        if classifier is not None
        else DensityRuleGraph(nets, rho_x),
        INVERSE_GRAPH: FlowGraph(flow) if flow is not None else InverseNetGraph(nets),
    }


def write_graphs(run_dir: Path) -> list[Path]:
    """Export the graphs of ``run_dir/model.pt`` beside it, each written atomically.
    Returns the paths written."""
    import os

    from pipeline.data.staging import MODEL
    from pipeline.models.checkpoint import load_run_model

    run_dir = Path(run_dir)
    blob = load_run_model(run_dir / MODEL)
    try:
        graphs = model_graphs(blob)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise DataError(f"{run_dir / MODEL}: the model does not load ({one_line(e)})") from None
    written = []
    for name, graph in graphs.items():
        path = run_dir / name
        tmp = path.with_name(f"{name}.tmp-{os.getpid()}")
        try:
            tmp.write_bytes(export(graph))
            os.replace(tmp, path)
        except OSError as e:
            raise DataError(f"{path}: cannot write ({one_line(e)})") from None
        finally:
            tmp.unlink(missing_ok=True)
        written.append(path)
    return written


def engine(rows: int, threads: int = 2) -> str:
    """The engine :meth:`Runner.run` uses for ``rows`` rows (for reports)."""
    if 0 < rows <= EXEC_ROWS:
        return "executor"
    return "ort, 1 thread" if rows <= SMALL_ROWS or threads <= 1 else f"ort, {threads} threads"


@dataclass
class Runner:
    """One graph's engines (:mod:`pipeline.models.engines`), picked per batch size by
    ``run(feeds)`` (:meth:`engine_for`): up to :data:`EXEC_ROWS` rows the compiled
    executor (one program per bucket of :data:`EXEC_BUCKETS`, compiled at its first use or
    by :meth:`warmup`), up to :data:`SMALL_ROWS` ONNX Runtime on one thread, above them on
    ``threads``. A graph the executor cannot run stays on ONNX Runtime."""

    data: bytes
    threads: int = 2

    def __post_init__(self) -> None:
        self.executor: Executor | None = Executor(self.data, EXEC_BUCKETS)
        self._small = OnnxRuntime(self.data, 1)
        self._large: OnnxRuntime | None = None

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """The graph's outputs for ``feeds`` (float32 arrays of one row count n), each
        checked to hold n rows: a graph that answers for other rows is a :class:`DataError`,
        never an answer."""
        n = len(next(iter(feeds.values())))
        engine = self.engine_for(n)
        try:
            outs = engine.run(feeds)
        except UnsupportedGraphError:  # the executor's first program: ONNX Runtime from now on
            self.executor = None
            outs = self.engine_for(n).run(feeds)
        if any(len(o) != n for o in outs):
            got = [o.shape for o in outs]
            raise DataError(f"inference graph: outputs {got} for {n} rows (a damaged graph)")
        return outs

    def engine_for(self, n: int) -> Engine:
        """The engine that runs ``n`` rows (the multi-thread session starts at its first use)."""
        if 0 < n <= EXEC_ROWS and self.executor is not None:
            return self.executor
        if n <= SMALL_ROWS or self.threads <= 1:
            return self._small
        if self._large is None:
            self._large = OnnxRuntime(self.data, self.threads)
        return self._large

    def warmup(self) -> None:
        """Build every engine a call may need, so no call after this one compiles or
        starts anything: the executor's program of each bucket, both ONNX Runtime
        sessions, each run once."""
        widths = self._small.input_widths
        for rows in (*EXEC_BUCKETS, EXEC_ROWS + 1, SMALL_ROWS + 1):
            self.run({k: np.zeros((rows, w), np.float32) for k, w in widths.items()})


class GraphCache:
    """The runner of one graph module, exported from its weights at first use and again
    whenever they change (in place, by ``load_state_dict`` or by a move): inference never
    runs stale weights. The ``.onnx`` files beside a ``model.pt`` are never read here: they
    are an export for other languages, and a file can claim any weights in its metadata, so
    the graphs that answer are always derived from the checked weights themselves."""

    def __init__(self, graph: nn.Module, threads: int = 2):
        self.graph, self.threads = graph, threads
        self._weights = PackedWeights(graph)  # its tensors become views of flat ones
        self._key: tuple | None = None
        self._runner: Runner | None = None

    def runner(self) -> Runner:
        key = self._weights.key()
        if self._runner is None or key != self._key:
            self._runner = Runner(export(self.graph), self.threads)
            self._key = key
        return self._runner
