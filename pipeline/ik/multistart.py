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
import torch

from pipeline.ik.dls import IKOptions, Solver, track_progress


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
    ``slots`` (target, restart) pairs at a time; a target stops at its first converged
    solution that ``accept`` (q (k,nq) -> bool (k,), e.g. collision-free) approves.
    ``on_done(n_finished, n_found)`` is called as targets finish. Deterministic for given
    inputs.
    """
    M, R, nq = seeds.shape
    R_t, p_t = solver.targets(x_targets)
    dt, dev = solver.dtype, solver.device
    seeds_t = torch.as_tensor(seeds, dtype=dt, device=dev)
    found = np.zeros(M, dtype=bool)
    closed = np.zeros(M, dtype=bool)  # found, or every restart finished
    solution = np.full((M, nq), np.nan)
    started = np.zeros(M, dtype=np.int64)
    running = np.zeros(M, dtype=np.int64)  # restarts currently in slots
    # queue: restart-major order, skipping closed targets lazily
    cursor = [0, 0]  # (restart r, position in target order)

    def pull(k: int) -> tuple[np.ndarray, np.ndarray]:
        tg, rs = [], []
        while k > 0 and cursor[0] < R:
            r, pos = cursor
            open_ids = np.flatnonzero(~closed[pos:]) + pos
            if len(open_ids) == 0:
                cursor[0], cursor[1] = r + 1, 0
                continue
            take = open_ids[:k]
            tg.append(take)
            rs.append(np.full(len(take), r))
            k -= len(take)
            cursor[1] = int(take[-1]) + 1
            if cursor[1] >= M:
                cursor[0], cursor[1] = r + 1, 0
        if not tg:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(tg), np.concatenate(rs)

    tgt, rst = pull(slots)
    q = seeds_t[torch.as_tensor(tgt), torch.as_tensor(rst)] if len(tgt) else seeds_t[:0, 0]
    q = torch.minimum(torch.maximum(q, solver.lower), solver.upper)
    np.add.at(started, tgt, 1)
    np.add.at(running, tgt, 1)
    best = torch.full((len(tgt),), np.inf, dtype=dt, device=dev)
    since = torch.zeros(len(tgt), dtype=torch.long, device=dev)
    it = torch.zeros(len(tgt), dtype=torch.long, device=dev)
    total_iters = 0
    n_closed = 0
    while len(tgt):
        ti = torch.as_tensor(tgt, device=dev)
        e, J = solver.errors(q, R_t[ti], p_t[ti])
        _, _, ok, best, since = track_progress(e, best, since, opts)
        stop = (ok | (since > opts.stall_iters) | (it >= opts.max_iters)).cpu().numpy()
        stop |= closed[tgt]  # another restart of this target already succeeded
        ok_np = ok.cpu().numpy() & ~closed[tgt]
        if ok_np.any():
            cand = np.flatnonzero(ok_np)
            qc = q[torch.as_tensor(cand, device=dev)].cpu().numpy()
            good = accept(qc) if accept is not None else np.ones(len(cand), dtype=bool)
            for k, (j, g) in enumerate(zip(cand, good, strict=True)):
                t = tgt[j]
                if g and not closed[t]:
                    found[t] = closed[t] = True
                    solution[t] = qc[k]
                    n_closed += 1
        if stop.any():
            fin = np.flatnonzero(stop)
            np.add.at(running, tgt[fin], -1)
            for t in np.unique(tgt[fin]):
                if not closed[t] and running[t] == 0 and started[t] == R:
                    closed[t] = True
                    n_closed += 1
            keep = ~stop
            new_t, new_r = pull(int(stop.sum()))
            np.add.at(started, new_t, 1)
            np.add.at(running, new_t, 1)
            kt = torch.as_tensor(keep, device=dev)
            q_new = seeds_t[torch.as_tensor(new_t), torch.as_tensor(new_r)]
            q_new = torch.minimum(torch.maximum(q_new, solver.lower), solver.upper)
            q_keep = solver.step(q[kt], e[kt], J[kt], opts)
            q = torch.cat([q_keep, q_new])
            tgt = np.concatenate([tgt[keep], new_t])
            m = len(new_t)
            best = torch.cat([best[kt], torch.full((m,), np.inf, dtype=dt, device=dev)])
            since = torch.cat([since[kt], torch.zeros(m, dtype=torch.long, device=dev)])
            it = torch.cat([it[kt] + 1, torch.zeros(m, dtype=torch.long, device=dev)])
            if on_done is not None:
                on_done(n_closed, int(found.sum()))
        else:
            q = solver.step(q, e, J, opts)
            it = it + 1
        total_iters += len(tgt)
    closed[:] = True
    return MultiStartResult(found, solution, started, total_iters)
