"""Multi-start IK: many seeds per target, scheduled restart-major on :class:`Solver`.

Labels poses feasible or infeasible (``validate-negatives``, the reach map, grasp checks)
and is the numerical baseline that ``evaluate`` times. A target stops at its first
converged solution that ``accept`` approves (e.g. collision-free); it is infeasible when
every restart ends without one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.ik.dls import IKOptions, Solver


@dataclass(frozen=True)
class MultiStartResult:
    """Per target: ``found`` (M,) bool, ``q`` (M,nq) (NaN where not found),
    ``restarts`` (M,) restarts started, ``iterations`` total slot-iterations spent."""

    found: np.ndarray
    q: np.ndarray
    restarts: np.ndarray
    iterations: int


def solve_multistart(
    solver: Solver,
    x_targets: np.ndarray,
    seeds: np.ndarray,
    opts: IKOptions,
    accept: Callable[[np.ndarray], np.ndarray] | None = None,
    slots: int = 2048,
    on_done: Callable[[int, int], None] | None = None,
) -> MultiStartResult:
    """Multi-start IK: x_targets (M,9), seeds (M,R,nq) -> one verified solution per target.

    Restart r of every open target runs before restart r+1 of any (restart-major order),
    at most ``slots`` (target, restart) pairs per solver call; a target closes at its first
    converged solution that ``accept`` (q (k,nq) -> bool (k,), e.g. collision-free)
    approves, or after its last restart. ``on_done(n_closed, n_found)`` is called after
    each call. Deterministic for given inputs: whether a target is found does not depend on
    ``slots``, nor on the other targets.
    """
    from pipeline.kinematics.pose import decode

    M, R, nq = seeds.shape
    R_t, p_t = decode(np.asarray(x_targets, dtype=np.float64))
    found = np.zeros(M, dtype=bool)
    solution = np.full((M, nq), np.nan)
    started = np.zeros(M, dtype=np.int64)
    total_iters = exhausted = 0
    for r in range(R):
        open_ids = np.flatnonzero(~found)
        for s in range(0, len(open_ids), max(1, slots)):
            ids = open_ids[s : s + slots]
            res = solver.solve_rt(R_t[ids], p_t[ids], seeds[ids, r], opts)
            started[ids] += 1
            total_iters += int(res.iters.sum()) + len(ids)
            cand = np.flatnonzero(res.converged)
            if len(cand):
                good = np.ones(len(cand), bool) if accept is None else accept(res.q[cand])
                hit = ids[cand[good]]
                found[hit] = True
                solution[hit] = res.q[cand[good]]
            if r == R - 1:  # every restart of these ended: the rest are closed unfound
                exhausted += int((~found[ids]).sum())
            if on_done is not None:
                on_done(int(found.sum()) + exhausted, int(found.sum()))
    return MultiStartResult(found, solution, started, total_iters)
