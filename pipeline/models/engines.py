"""Inference engines: one interface over what runs an exported graph.

An :class:`Engine` runs one ONNX graph (its bytes): ``run(feeds)`` takes float32 arrays of
one row count, named as the graph's inputs, and returns the graph's outputs in its order.
:class:`pipeline.models.inference.Runner` picks one per batch size:

- :class:`Executor`: the compiled executor (:mod:`pipeline.graphexec`) at a handful of
  rows, one program per bucket of row counts;
- :class:`OnnxRuntime`: ONNX Runtime through its public ``InferenceSession.run``, any
  row count, on one thread or several.

The choice was made by measurement (``benchmarks/engines.py``, docs/engines.md), which also
puts OpenVINO, AOTInductor and the dynamo exporter's graph behind this interface.
"""

from __future__ import annotations

import threading
from typing import Protocol, runtime_checkable

import numpy as np

from pipeline.errors import DataError, one_line
from pipeline.graphexec import Program


@runtime_checkable
class Engine(Protocol):
    """Runs one graph: ``run(feeds)`` -> its outputs, each (rows, ...)."""

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]: ...


def session(data: bytes, threads: int):
    """An ONNX Runtime CPU session of graph ``data`` on ``threads`` intra-op threads,
    sequential, without spinning (a one-query caller keeps its latency beside busy
    processes); a graph it cannot load is a :class:`DataError`."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types
        raise DataError(f"not a loadable ONNX graph ({one_line(e)})") from None


class OnnxRuntime:
    """ONNX Runtime on ``threads`` threads, by its public API only."""

    def __init__(self, data: bytes, threads: int):
        import onnxruntime as ort

        self.session = session(data, threads)
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.input_widths = {i.name: int(i.shape[1]) for i in self.session.get_inputs()}
        self._options = ort.RunOptions()

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        try:
            return self.session.run(self.output_names, feeds, self._options)
        except Exception as e:  # onnxruntime raises its own exception types
            raise DataError(f"inference graph: ONNX Runtime failed ({one_line(e)})") from None


class Executor:
    """The compiled executor for up to ``buckets[-1]`` rows: a call of n rows runs the
    program of the smallest bucket >= n, its rows padded with copies of the first, so a
    few programs serve every small row count. Each program is compiled at its first use
    or by :meth:`warmup`, once; they share one copy of the weights. ``run`` raises
    :class:`pipeline.graphexec.UnsupportedGraphError` for a graph outside the executor's
    operations (the caller keeps another engine for it)."""

    def __init__(self, data: bytes, buckets: tuple[int, ...]):
        self.data, self.buckets = data, buckets
        self._programs: dict[int, Program] = {}
        self._shared: dict = {}  # what the programs share (one copy of the weights)
        self._lock = threading.Lock()

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        n = len(next(iter(feeds.values())))
        b = next(r for r in self.buckets if r >= n)
        program = self._programs.get(b) or self._program(b)
        if b == n:
            return program.run(feeds)
        pad = {k: np.concatenate([v, np.repeat(v[:1], b - n, axis=0)]) for k, v in feeds.items()}
        return [o[:n] for o in program.run(pad)]

    @property
    def compiled(self) -> tuple[int, ...]:
        """The buckets whose program is compiled."""
        return tuple(sorted(self._programs))

    def warmup(self) -> None:
        """Compile the program of every bucket."""
        for b in self.buckets:
            self._program(b)

    def _program(self, rows: int) -> Program:
        with self._lock:
            if rows not in self._programs:
                self._programs[rows] = Program(self.data, rows, self._shared)
            return self._programs[rows]
