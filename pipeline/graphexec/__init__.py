"""A small compiled executor of ONNX inference graphs at a handful of rows.

Why it exists: at 1-4 rows, ONNX Runtime's per-node dispatch is most of a query's cost, and
no well-kept engine measured (ONNX Runtime on either exporter's graph, OpenVINO,
AOTInductor) came within 1.5x of this one (``benchmarks/engines.py``, docs/engines.md).

What it runs: :data:`SUPPORTED_OPS`, each tested against ONNX Runtime
(``tests/graphexec/test_executor.py``). A graph with any other operation raises
:class:`UnsupportedGraphError`, and the caller keeps ONNX Runtime for it
(:class:`pipeline.models.inference.Runner`). It depends on numpy, ``onnx`` (to read a
graph) and its C kernel (``_kernel.c``, built by ``pip install``), not on the rest of
``pipeline`` but its extension loader.
"""

from pipeline.graphexec.executor import SUPPORTED_OPS, Program, UnsupportedGraphError

__all__ = ["SUPPORTED_OPS", "Program", "UnsupportedGraphError"]
