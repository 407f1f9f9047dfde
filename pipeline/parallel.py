"""Run independent work units on a local process pool (the only executor here).

A unit's result depends only on its arguments (its randomness derives from (seed, unit
index)), so swapping this executor for Dask, Ray or a cluster changes no data. Workers
report progress through a queue so the parent can draw one progress bar.
"""

from __future__ import annotations

import multiprocessing as mp
import queue as queue_mod
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

_progress_queue: Any = None


def _init_worker(q: Any, threads: int) -> None:
    """Pool worker set-up: progress queue, torch threads, and Ctrl-C left to the parent
    (which cancels the units and stops the workers), so an interrupt prints one line,
    not a traceback per worker."""
    import signal

    global _progress_queue
    _progress_queue = q
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    torch.set_num_threads(threads)


def report(n: int) -> None:
    """Called inside a unit: add ``n`` to the parent's progress count (no-op without one)."""
    if _progress_queue is not None and n:
        _progress_queue.put(n)


class _LocalQueue:
    def __init__(self, on_progress: Callable[[int], None]):
        self.on_progress = on_progress

    def put(self, n: int) -> None:
        self.on_progress(n)


def run_units(
    fn: Callable[..., Any],
    units: Iterable[tuple],
    workers: int,
    on_progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[tuple, Any]]:
    """Run ``fn(*unit)`` for every unit; yield ``(unit, result)`` as each finishes.

    ``workers == 1`` runs in this process (no pickling, easy debugging). An exception in a
    unit cancels the rest and is re-raised here.
    """
    global _progress_queue
    units = list(units)
    progress = on_progress or (lambda n: None)
    if workers <= 1 or len(units) <= 1:
        old = _progress_queue
        _progress_queue = _LocalQueue(progress)
        try:
            for u in units:
                yield u, fn(*u)
        finally:
            _progress_queue = old
        return
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    with ProcessPoolExecutor(
        max_workers=min(workers, len(units)), mp_context=ctx, initializer=_init_worker,
        initargs=(q, 1),
    ) as ex:  # fmt: skip
        pending: dict[Future, tuple] = {ex.submit(fn, *u): u for u in units}
        try:
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(q, progress)
                for f in done:
                    u = pending.pop(f)
                    yield u, f.result()
            _drain(q, progress)
        except BaseException:
            for f in pending:
                f.cancel()
            for p in list(getattr(ex, "_processes", {}).values()):
                p.terminate()
            raise


def _drain(q: Any, progress: Callable[[int], None]) -> None:
    while True:
        try:
            progress(q.get_nowait())
        except queue_mod.Empty:
            return
