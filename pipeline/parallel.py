"""Run independent work units on any ``concurrent.futures.Executor``.

A unit's result depends only on its arguments (its randomness derives from (seed, unit
index)), so the executor never changes the data: a local process pool, a Dask cluster
(``dask.distributed.Client(...).get_executor()``), ``submitit`` or anything else that
implements ``Executor.submit`` plugs in without touching the stages.

Backends, chosen by the ``parallel`` config section (``parallel.backend=local|dask``):

- ``local``: a process pool on this machine (``workers`` processes; 1 runs in-process).
  Units report fine-grained progress through a queue (:func:`report`).
- ``dask``: ``parallel.address=tcp://host:8786`` joins a running scheduler; no address
  starts a ``LocalCluster`` sized to this machine. Needs the ``[cluster]`` extra. Dask
  reruns a unit whose worker died (its shard write is atomic, so nothing is duplicated).

Progress is counted per completed unit for every backend (and within units locally).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import queue as queue_mod
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from typing import Any

from pipeline.errors import PipelineError, one_line

_progress_queue: Any = None


WORKER_ENV = "PIPELINE_POOL_WORKER"  # set in a pool worker's environment


def _init_worker(q: Any, threads: int, pids: Any) -> None:
    """Pool worker set-up: progress queue, torch threads, its pid to the parent (which
    stops the workers itself on Ctrl-C or a failure), and Ctrl-C left to the parent, so
    an interrupt prints one line, not a traceback per worker."""
    import os
    import signal

    global _progress_queue
    from pipeline.lifetime import die_with_parent

    die_with_parent()
    _progress_queue = q
    os.environ[WORKER_ENV] = "1"  # the parent has printed the notes a robot load gives
    pids.put(os.getpid())
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    torch.set_num_threads(threads)


def report(n: int) -> None:
    """Called inside a unit: add ``n`` to the parent's progress count (no-op without one,
    e.g. on a Dask worker)."""
    if _progress_queue is not None and n:
        _progress_queue.put(n)


class _CallbackQueue:
    def __init__(self, on_progress: Callable[[int], None]):
        self.on_progress = on_progress

    def put(self, n: int) -> None:
        self.on_progress(n)


class InProcessExecutor(Executor):
    """Runs each unit at ``submit`` in this process (no pickling; easy debugging)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:
            if isinstance(e, KeyboardInterrupt):
                raise
            f.set_exception(e)
        return f


class Backend:
    """An executor plus how progress reaches the parent: ``queue`` is drained for
    within-unit progress (local pool), ``None`` where only completed units count."""

    def __init__(self, executor: Executor, queue: Any = None, on_close=None, name: str = "local"):
        self.executor, self.queue, self._on_close, self.name = executor, queue, on_close, name

    def close(self, cancel: bool = False) -> None:
        if self._on_close is not None:
            self._on_close(cancel)


@contextlib.contextmanager
def open_backend(parallel_cfg, workers: int, on_progress: Callable[[int], None] | None = None):
    """The executor for ``parallel_cfg`` (a :class:`~pipeline.config.ParallelConfig`) with
    ``workers`` local processes; yields a :class:`Backend`, shut down on exit."""
    kind = getattr(parallel_cfg, "backend", "local")
    if kind == "dask":
        backend = _dask_backend(parallel_cfg)
    elif workers <= 1:
        global _progress_queue
        old = _progress_queue
        _progress_queue = _CallbackQueue(on_progress or (lambda n: None))
        backend = Backend(InProcessExecutor(), None, lambda c: None, "in-process")
        try:
            yield backend
        finally:
            _progress_queue = old
        return
    else:
        ctx = mp.get_context("spawn")
        q, pids = ctx.Queue(), ctx.Queue()
        ex = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q, 1, pids)
        )

        def close(cancel: bool) -> None:
            if cancel:  # Ctrl-C or a failed unit: stop the workers now, not after their units
                _terminate(pids)
            ex.shutdown(wait=True, cancel_futures=cancel)

        backend = Backend(ex, q, close, "local")
    ok = False
    try:
        yield backend
        ok = True
    finally:
        backend.close(cancel=not ok)


def _terminate(pids: Any) -> None:
    import os
    import signal

    while True:
        try:
            pid = pids.get_nowait()
        except queue_mod.Empty:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGTERM)


def _dask_backend(parallel_cfg) -> Backend:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise PipelineError(
            "parallel.backend=dask needs dask.distributed: pip install -e '.[cluster]'"
        ) from None
    address = parallel_cfg.address
    try:
        if address:
            client = Client(address, timeout=parallel_cfg.connect_timeout)
            cluster = None
        else:
            cluster = LocalCluster(
                n_workers=parallel_cfg.local_workers or None,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            client = Client(cluster)
    except (OSError, TimeoutError) as e:
        raise PipelineError(
            f"parallel.address={address}: cannot reach the Dask scheduler ({one_line(e)})"
        ) from None
    except ValueError as e:  # an address Dask cannot parse (bogus://x)
        raise PipelineError(
            f"parallel.address={address}: not a Dask address ({one_line(e)})"
        ) from None

    def close(cancel: bool) -> None:
        client.close()
        if cluster is not None:
            cluster.close()

    return Backend(client.get_executor(pure=False), None, close, f"dask {client.scheduler.address}")


def run_units(
    fn: Callable[..., Any],
    units: Iterable[tuple],
    backend: Backend,
    on_progress: Callable[[int], None] | None = None,
    unit_weight: Callable[[Any], int] | None = None,
) -> Iterator[tuple[tuple, Any]]:
    """Run ``fn(*unit)`` for every unit on ``backend``; yield ``(unit, result)`` as each
    finishes. Progress: within-unit reports where the backend carries them, else
    ``unit_weight(result)`` per completed unit. A failing unit cancels the rest and is
    re-raised here; a user error keeps its one line, anything else is named by unit."""
    units = list(units)
    progress = on_progress or (lambda n: None)
    per_unit = backend.queue is None and backend.name != "in-process"
    pending: dict[Future, tuple] = {backend.executor.submit(fn, *u): u for u in units}
    try:
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(backend.queue, progress)
            for f in done:
                u = pending.pop(f)
                result = _result(f, u)
                if per_unit and unit_weight is not None:
                    progress(unit_weight(result))
                yield u, result
        _drain(backend.queue, progress)
    except BaseException:
        for f in pending:
            f.cancel()
        raise


def _result(f: Future, unit: tuple) -> Any:
    try:
        return f.result()
    except (PipelineError, KeyboardInterrupt, OSError, RuntimeError, MemoryError):
        raise
    except Exception as e:
        where = next((a for a in unit if isinstance(a, int)), "?")
        raise PipelineError(
            f"unit {where} failed on a worker: {type(e).__name__}: {one_line(e, 10**6, '')}"
        ) from e


def _drain(q: Any, progress: Callable[[int], None]) -> None:
    if q is None:
        return
    while True:
        try:
            progress(q.get_nowait())
        except queue_mod.Empty:
            return
