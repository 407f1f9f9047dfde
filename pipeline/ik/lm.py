"""Levenberg-Marquardt refinement in float64 NumPy: solve()'s and refine()'s solver.

Refines candidate configurations towards their targets for a fixed iteration budget, with
adaptive damping (lambda shrinks by :data:`LM_DOWN` after an accepted step and grows by
:data:`LM_UP` after a rejected one) and an active set on the joint limits. The residual is
the pose error scaled by the tolerances, so "converged" means both tolerances hold. It
takes the tolerances only: damping is adaptive, a step is kept only when it lowers the
error (no step clip is needed), and the budget is the caller's ``iters`` (no stall rule).

Up to :data:`SMALL_BATCH` rows, errors and Jacobians come from pinocchio row by row (one
query's latency); above, from the batched torch chain of :class:`~pipeline.ik.dls.Solver`.
Shapes: R_t (N,3,3), p_t (N,3) m targets, q (N,nq) rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.ik.dls import Solver


@dataclass(frozen=True)
class LMResult:
    """Per sample: ``q`` (N,nq) rad, ``pos_err`` (N,) m, ``rot_err`` (N,) rad, ``converged``
    (N,) bool, and ``converged_at`` (N,) the first iteration count at which both tolerances
    held (0: the seed already did; -1: never within the budget)."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    converged: np.ndarray
    converged_at: np.ndarray

    def converged_within(self, iters: int) -> np.ndarray:
        """bool (N,): converged after at most ``iters`` iterations."""
        return (self.converged_at >= 0) & (self.converged_at <= iters)


def _damped_step(Jw: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """dq (N,nq) = Jw^T (Jw Jw^T + mu I)^-1 r, mu = lam * mean diag(Jw Jw^T) (+ 1e-9)."""
    Jt = Jw.transpose(0, 2, 1)
    A = Jw @ Jt
    diag = A.reshape(len(A), -1)[:, :: A.shape[1] + 1]  # a view of the diagonals (N,6)
    diag += (lam * diag.mean(1) + 1e-9)[:, None]  # mu > 0: never singular
    return (Jt @ np.linalg.solve(A, r[:, :, None]))[:, :, 0]


LM_DAMPING = 1e-3  # initial damping, relative to the mean diagonal of (W J)(W J)^T
LM_DOWN, LM_UP = 0.3, 10.0  # damping factors after an accepted / a rejected step
# up to this many rows, pinocchio row by row beats the batched torch chain (this 2-core
# machine: 4 rows 23 vs 650 us, 64 rows 300 vs 660 us, 128 rows 600 vs 720 us, 192 rows
# 910 vs 820 us: the chain's ~150 torch ops cost ~600 us whatever the batch)
SMALL_BATCH = 128


def pose_residuals(
    solver: Solver, q: np.ndarray, R_t: np.ndarray, p_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Errors e (N,6) [p_t - p; log(R_t R^T)] and Jacobians J (N,6,nq) of q (N,nq): pinocchio
    row by row for a few rows (a single query's latency), the batched chain otherwise."""
    if len(q) <= SMALL_BATCH:
        return solver.robot.pose_errors_pin(q, R_t, p_t)
    t = lambda a: torch.as_tensor(a, dtype=solver.dtype, device=solver.device)  # noqa: E731
    with torch.no_grad():
        e, J = solver.errors(t(q), t(R_t), t(p_t))
    return e.cpu().numpy(), J.cpu().numpy()


def levenberg_marquardt(
    solver: Solver,
    x_targets: np.ndarray,
    q_seeds: np.ndarray,
    iters: int,
    pos_tol: float,
    rot_tol: float,
    damping: float = LM_DAMPING,
) -> LMResult:
    """Batched Levenberg-Marquardt: x_targets (N,9), q_seeds (N,nq) rad -> :class:`LMResult`
    (:func:`levenberg_marquardt_rt` on the decoded targets)."""
    from pipeline.kinematics.pose import decode

    R_t, p_t = decode(np.asarray(x_targets, dtype=np.float64))
    return levenberg_marquardt_rt(solver, R_t, p_t, q_seeds, iters, pos_tol, rot_tol, damping)


def levenberg_marquardt_rt(
    solver: Solver,
    R_t: np.ndarray,
    p_t: np.ndarray,
    q_seeds: np.ndarray,
    iters: int,
    pos_tol: float,
    rot_tol: float,
    damping: float = LM_DAMPING,
    group: int = 1,
    need: np.ndarray | None = None,
) -> LMResult:
    """Batched Levenberg-Marquardt towards target rotations R_t (N,3,3) and positions p_t
    (N,3) m from seeds q_seeds (N,nq) rad -> :class:`LMResult`.

    The residual is the pose error scaled by the tolerances, r = [e_p / pos_tol; e_w /
    rot_tol] (so "converged" is |r_p|, |r_w| < 1). Each iteration proposes the damped
    step dq = (WJ)^T ((WJ)(WJ)^T + mu I)^-1 r, mu = lambda * mean diag, projected on the
    joint limits, evaluates it (one FK + Jacobian: an iteration's whole cost) and keeps it
    only if |r| decreased. Joints at a limit that the step would push further out are
    frozen for that step (their Jacobian columns zeroed, the step recomputed), so a seed on
    a limit can still slide along it. lambda shrinks by 0.3 after an accepted step and grows
    by 10 after a rejected one, per sample. Converged samples leave the working set.

    ``group`` and ``need`` (solve()'s candidates): rows come in consecutive groups of
    ``group`` per pose, and pose i's rows stop iterating once ``need[i]`` of them have
    converged (the others keep their last state, ``converged`` False). Each pose's rows
    evolve the same whatever other poses share the batch.
    """
    lower, upper = solver.robot.lower, solver.robot.upper
    lo_e, hi_e = lower + 1e-9, upper - 1e-9
    q = np.minimum(np.maximum(np.asarray(q_seeds, dtype=np.float64), lower), upper)  # a copy
    n = len(q)
    w = np.array([1 / pos_tol] * 3 + [1 / rot_tol] * 3)
    e, J = pose_residuals(solver, q, R_t, p_t)
    r = e * w
    cost, ok = _cost(r)
    at = np.where(ok, 0, -1)
    lam = np.full(n, float(damping))
    live = ~ok & _open(ok, group, need)
    for it in range(1, int(iters) + 1):
        act = np.flatnonzero(live)
        if len(act) == 0:
            break
        sel = slice(None) if len(act) == n else act  # every row live: views, not copies
        Jw, qa, ra, la = J[sel] * w[:, None], q[sel], r[sel], lam[sel]
        dq = _damped_step(Jw, ra, la)
        q_new = qa + dq
        if ((q_new < lower) | (q_new > upper)).any():
            # joints at a limit that the step pushes further out are frozen and the step
            # is recomputed without them, so the other joints take up the motion (active set)
            blocked = ((qa <= lo_e) & (dq < 0)) | ((qa >= hi_e) & (dq > 0))
            rows = blocked.any(1)
            if rows.any():
                Jb = Jw[rows] * ~blocked[rows][:, None, :]
                dq[rows] = _damped_step(Jb, ra[rows], la[rows])
            q_new = np.minimum(np.maximum(qa + dq, lower), upper)
        e_new, J_new = pose_residuals(solver, q_new, R_t[sel], p_t[sel])
        r_new = e_new * w
        c_new, done = _cost(r_new)
        better = c_new < cost[sel]
        b = act[better]
        q[b], e[b], J[b], r[b], cost[b] = (
            q_new[better],
            e_new[better],
            J_new[better],
            r_new[better],
            c_new[better],
        )
        lam[sel] = np.where(better, np.maximum(la * LM_DOWN, 1e-9), np.minimum(la * LM_UP, 1e9))
        # a live row had not converged, so only an accepted step can converge it
        now = act[better & done]
        if len(now):
            ok[now], at[now], live[now] = True, it, False
            if need is not None:
                live &= _open(ok, group, need)
    sq = e * e  # the norms, without np.linalg.norm's wrapper (the same numbers)
    return LMResult(q, np.sqrt(sq[:, :3].sum(1)), np.sqrt(sq[:, 3:].sum(1)), ok, at)


def _cost(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scaled residuals r (N,6) -> (|r|^2 (N,), both parts inside the unit ball (N,) bool)."""
    sq = r * r
    sp, sw = sq[:, :3].sum(1), sq[:, 3:].sum(1)
    return sp + sw, (sp < 1) & (sw < 1)


def _open(ok: np.ndarray, group: int, need: np.ndarray | None) -> np.ndarray | bool:
    """Rows (N,) whose pose still needs converged rows (True everywhere without ``need``)."""
    if need is None:
        return True
    return np.repeat(ok.reshape(-1, group).sum(1) < need, group)
