"""The measurement studies the benchmarks share, beside the product (issue 36): feasible()
one query beside a busy neighbour that is paused with SIGSTOP, and each network's engines
by batch size. Run from a script under ``benchmarks/`` (``import harness``); the product's
own query costs are in :mod:`pipeline.latency`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

from pipeline.latency import busy_loop, cycling, stats, times_ms

# a busy neighbour: a 2-thread torch matmul loop (as in benchmarks/contention.py)
NEIGHBOUR = r"""
import torch, time
torch.set_num_threads(2)
a = torch.randn(1024, 1024)
t0 = time.perf_counter()
while time.perf_counter() - t0 < 600:
    a = torch.tanh(a @ a / 1024)
"""


def load_stats(ts_ms: np.ndarray) -> dict:
    """:func:`stats` plus p98 and the share of calls over 1 ms: on 2 cores beside a busy
    2-thread process, the scheduler preempts ~1% of back-to-back queries for its ~4 ms
    quantum, so p99 flips between the query's cost and the quantum from run to run, where
    p98 and that share show which it was."""
    return stats(ts_ms) | {
        "p98_ms": float(np.percentile(ts_ms, 98)),
        "over_1ms_share": float((ts_ms > 1.0).mean()),
    }


def under_load(model, x: np.ndarray, repeats: int, windows: int = 8) -> dict:
    """feasible() one query quiet and beside a busy 2-thread torch process (started without
    GOMP_/OMP_ variables), and the ratios of median, p98 and p99.

    The two conditions alternate in ``windows`` pairs of windows of ``repeats // windows``
    queries each: the neighbour is paused (SIGSTOP) for the quiet windows and resumed for the
    busy ones, so both see the machine at the same moments. One quiet window a second apart
    from one busy one gave p99 ratios from 0.35 to 4.6 for the same code, the machine's own
    tail moving from 46 to 284 us between them. Where the platform has no SIGSTOP (Windows)
    the conditions run once each, quiet first."""
    call = cycling(model.feasible, x)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("GOMP_", "OMP_"))}
    pausable = hasattr(signal, "SIGSTOP")
    windows = windows if pausable else 1
    per = max(1, repeats // windows)
    quiet = [] if pausable else [times_ms(call, per)]
    busy = []
    hog = subprocess.Popen([sys.executable, "-c", NEIGHBOUR], env=env)
    try:
        time.sleep(1.5)  # the neighbour up to speed
        for _ in range(windows):
            if pausable:
                quiet.append(_paused(hog, lambda: times_ms(call, per)))
            busy.append(times_ms(call, per))
    finally:
        hog.kill()
        hog.wait()
    q, b = load_stats(np.concatenate(quiet)), load_stats(np.concatenate(busy))
    return {
        "quiet": q,
        "beside_busy_neighbour": b,
        "windows": windows,
        "median_ratio": b["median_ms"] / q["median_ms"],
        "p98_ratio": b["p98_ms"] / q["p98_ms"],
        "p99_ratio": b["p99_ms"] / q["p99_ms"],
    }


def _paused(proc: subprocess.Popen, fn: Callable[[], np.ndarray]) -> np.ndarray:
    """``fn()`` while ``proc`` is stopped (SIGSTOP ... SIGCONT). The waits around it spin
    rather than sleep, so the core stays at speed: 50 ms for the neighbour to leave the
    cores, 200 ms after for its threads to be back to speed."""
    proc.send_signal(signal.SIGSTOP)
    busy_loop(50.0)()
    try:
        return fn()
    finally:
        proc.send_signal(signal.SIGCONT)
        busy_loop(200.0)()


def graph_paths(model, x: np.ndarray, repeats: int, graph: str, sizes=(1, 64, 4096)) -> dict:
    """us per call of one network at each batch size (``graph``: a file name of
    :data:`pipeline.models.inference.GRAPHS`): its torch module eagerly, its exported graph
    in the compiled executor and in ONNX Runtime on 1 and on 2 intra-op threads, and the
    engine the model's runner picks at that size (``path``)."""
    import torch

    from pipeline.graphexec import Program
    from pipeline.models import engines as E
    from pipeline.models import inference as G

    cache = model._graphs[graph]
    data = cache.runner().data
    ort = {1: E.session(data, 1), 2: E.session(data, 2)}
    rng = np.random.default_rng(0)
    out = {}
    for n in sizes:
        xb = np.resize(x, (n, 9)).astype(np.float32)
        feeds = {"x": xb}
        if "z" in cache.graph.inputs:
            feeds["z"] = rng.standard_normal((n, cache.graph.inputs["z"])).astype(np.float32)
        tensors = [torch.as_tensor(v) for v in feeds.values()]
        reps = repeats if n < 1024 else max(5, repeats // 50)
        program = Program(data, n)

        def eager(t=tensors) -> None:
            with torch.inference_mode():
                cache.graph(*t)

        us = lambda fn, r=reps: float(np.median(times_ms(fn, r, 3))) * 1e3  # noqa: E731
        out[f"batch_{n}"] = {
            "torch_eager_us": us(eager),
            "executor_us": us(lambda f=feeds, p=program: p.run(f)),
            "ort_1_thread_us": us(lambda f=feeds: ort[1].run(None, f)),
            "ort_2_threads_us": us(lambda f=feeds: ort[2].run(None, f)),
            "path": G.engine(n),
        }
        if graph == G.FEASIBILITY_GRAPH:
            x64 = xb.astype(np.float64)
            out[f"batch_{n}"]["feasible_us"] = us(lambda a=x64: model.feasible(a))
    return out
