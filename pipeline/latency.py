"""What one answer costs: feasible() and solve() per query and per batch, beside the peers.

Used by ``pipeline evaluate`` (written to ``eval/metrics.json`` under ``query_cost``): the
costs a report keeps. The measurement studies (a busy neighbour paused with SIGSTOP, each
engine by batch size) live in ``benchmarks/harness.py``. Every figure is a wall time on
this machine measured in the same run as the ones it is compared with.

Shapes: x (N,9) poses. Times in ms unless a key says us.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def times_ms(fn: Callable[[], object], repeats: int, warmup: int = 10) -> np.ndarray:
    """Wall times (ms) of ``repeats`` calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out * 1e3


def stats(ts_ms: np.ndarray) -> dict:
    """Median and p99 (ms) of wall times."""
    return {"median_ms": float(np.median(ts_ms)), "p99_ms": float(np.percentile(ts_ms, 99))}


def cycling(fn: Callable[[np.ndarray], object], x: np.ndarray) -> Callable[[], object]:
    """``fn`` on one pose at a time, cycling through x (no pose asked twice in a row)."""
    rows = [x[i : i + 1] for i in range(len(x))]
    state = [0]

    def call() -> object:
        state[0] = (state[0] + 1) % len(rows)
        return fn(rows[state[0]])

    return call


def busy_loop(ms: float) -> Callable[[], None]:
    """A call that spins on the clock for ``ms`` (touching no memory): its p99 over many
    calls is what the machine alone adds to a call of that length (preemption, a
    neighbour on the same core)."""

    def call() -> None:
        t = time.perf_counter() + ms * 1e-3
        while time.perf_counter() < t:
            pass

    return call


def fixed_work(ms: float) -> Callable[[], None]:
    """A call doing a fixed amount of arithmetic (a Python loop) that takes about ``ms`` in
    this minute (calibrated now). Unlike :func:`busy_loop`, which waits out the clock and so
    sees only the time the machine takes the core away, it also slows down when the core
    runs slower (a busy neighbour on the same physical core, the host's contention): the
    control for a query's tail."""

    def loop(n: int) -> None:
        s = 0
        for i in range(n):
            s += i

    n = 2000
    per = float(np.median(times_ms(lambda: loop(n), 50, 5))) / n  # ms per iteration
    n = max(1, round(ms / per))
    return lambda: loop(n)


def alternating_blocks(
    calls: dict[str, Callable[[], object]], repeats: int, block: int = 100
) -> dict:
    """Wall times (ms) of each call, ``repeats`` each, in alternating blocks of ``block``
    calls: every call sees the machine at the same moments."""
    out: dict[str, list] = {name: [] for name in calls}
    for _ in range(max(1, repeats // block)):
        for name, fn in calls.items():
            out[name].append(times_ms(fn, block, warmup=2))
    return {name: np.concatenate(ts) for name, ts in out.items()}


def feasible_costs(model, x: np.ndarray, repeats: int) -> dict:
    """feasible(): one query (median, p99) over the poses x, batched 4096 (ms/pose), and
    whether one query decides every pose of x as the batched call does. Beside it, in
    alternating blocks of 100 calls (the same moments), two controls as long as the
    median query: a busy loop (:func:`busy_loop`: what the machine's preemption adds) and
    a fixed amount of work (:func:`fixed_work`: that plus the core running slower)."""
    xb = np.resize(x, (4096, 9))
    query = cycling(model.feasible, x)
    median = float(np.median(times_ms(query, 200)))
    ts = alternating_blocks(
        {"query": query, "spin": busy_loop(median), "work": fixed_work(median)}, repeats
    )
    batch = float(np.median(times_ms(lambda: model.feasible(xb), max(3, repeats // 100), 2)))
    batched = model.feasible(x)
    single = np.array([model.feasible(x[i : i + 1])[0] for i in range(len(x))], dtype=bool)
    return {
        "single": stats(ts["query"]),
        "busy_loop_same_length": stats(ts["spin"]),
        "fixed_work_same_length": stats(ts["work"]),
        "control_ms": median,  # the length both controls were made for
        "batch_4096_ms_per_pose": batch / 4096,
        "single_equals_batched": bool((single == batched).all()),
        "single_batched_mismatches": int((single != batched).sum()),
        "poses": len(x),
    }


def nanmean(values) -> float:
    """Mean of the finite values (NaN, without a warning, when there are none)."""
    v = np.asarray(list(values), dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def spread(q: np.ndarray) -> float:
    """Mean pairwise joint-space distance (rad) of solutions q (k,nq); NaN below 2."""
    if len(q) < 2:
        return float("nan")
    d = np.linalg.norm(q[:, None] - q[None], axis=-1)
    return float(d[np.triu_indices(len(q), 1)].mean())


def solve_costs(model, x: np.ndarray, k: int, seed: int = 0, batch: int = 512) -> dict:
    """solve() on reachable poses x: one pose at a time for k=1 and k (median, p99,
    success, verified spread) and batched (``batch`` poses, k=1 and k: ms/pose)."""
    out: dict = {"poses": len(x)}
    xb = np.resize(x, (batch, 9))
    for kk in dict.fromkeys((1, k)):
        model.solve(x[:2], k=kk)  # warm-up: lazy collision models, first-call costs
        model.solve(xb[:64], k=kk)  # and the multi-thread session of large batches
        sols, ts = [], []
        for i in range(len(x)):
            t = time.perf_counter()
            sols.append(model.solve(x[i : i + 1], k=kk, seed=seed))
            ts.append(time.perf_counter() - t)
        t = time.perf_counter()
        sb = model.solve(xb, k=kk, seed=seed)
        dt = time.perf_counter() - t
        out[f"solve_k{kk}"] = stats(np.array(ts) * 1e3) | {
            "single_ms": float(np.median(ts) * 1e3),
            "success": float(np.mean([s.found[0] for s in sols])),
            "verified_per_pose": float(np.mean([s.ok[0].sum() for s in sols])),
            "mean_pairwise_rad": nanmean(spread(s.q[0][s.ok[0]]) for s in sols),
            "batch_ms_per_pose": dt / batch * 1e3,
            "batch_success": float(sb.found.mean()),
        }
    return out


def alternating_k1_vs_geofik(model, geofik, x: np.ndarray, block: int = 20) -> dict:
    """solve(k=1) one pose at a time and GeoFIK's first verified solution (``geofik``: a
    :class:`~pipeline.baselines.geofik.GeoFIK`) on the same poses x, in alternating blocks
    of ``block`` poses: each runs warm in its own loop, as when measured alone, and both
    see the machine at the same moments. Two loops a minute apart on a machine whose speed
    moves by up to 2x from one minute to the next give a ratio off by as much."""
    ours, theirs = [], []
    for s in range(0, len(x), block):
        xb = x[s : s + block]
        for i in range(len(xb)):
            t = time.perf_counter()
            model.solve(xb[i : i + 1], k=1)
            ours.append(time.perf_counter() - t)
        theirs += list(geofik.solve(xb, 1).first_seconds)
    a, b = float(np.median(ours) * 1e3), float(np.nanmedian(theirs) * 1e3)
    return {"solve_k1_median_ms": a, "geofik_first_median_ms": b, "ratio": a / b, "block": block}


def geofik_costs(robot, verifier, ik, x: np.ndarray, k: int, model=None) -> dict | None:
    """GeoFIK's closed form on the same poses, verified as solve() verifies (None when
    geofikpy is not installed or the robot is not the Panda); with ``model``, also
    :func:`alternating_k1_vs_geofik` against its solve(k=1)."""
    from pipeline.baselines import geofik

    if not geofik.available(robot):
        return None
    g = geofik.GeoFIK(robot, verifier, ik.pos_tol, ik.rot_tol)
    g.solve(x[:2], 1)  # warm-up
    r1, rk = g.solve(x, 1), g.solve(x, k)
    out = {
        "success": float(r1.found.mean()),
        "first_solution_median_ms": float(np.nanmedian(r1.first_seconds) * 1e3),
        "first_solution_p99_ms": float(np.nanpercentile(r1.first_seconds, 99) * 1e3),
        f"k{k}_median_ms": float(np.median(rk.seconds) * 1e3),
        f"k{k}_found_per_pose": float(rk.n.mean()),
        f"k{k}_mean_pairwise_rad": nanmean(spread(q[:n]) for q, n in zip(rk.q, rk.n, strict=True)),
        "q7_steps": len(g.q7),
    }
    if model is not None:
        out["alternating_with_solve_k1"] = alternating_k1_vs_geofik(model, g, x)
    return out
