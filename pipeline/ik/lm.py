"""Levenberg-Marquardt refinement in float64: solve()'s and refine()'s solver.

Refines candidate configurations towards their targets for a fixed iteration budget, with
adaptive damping (lambda shrinks by :data:`LM_DOWN` after an accepted step and grows by
:data:`LM_UP` after a rejected one) and an active set on the joint limits. The residual is
the pose error scaled by the tolerances, so "converged" means both tolerances hold. It
takes the tolerances only: damping is adaptive, a step is kept only when it lowers the
error (no step clip is needed), and the budget is the caller's ``iters`` (no stall rule).

It runs in the compiled kernel (:mod:`pipeline.ik.native`: the chain's FK, Jacobian and
6x6 solves in C, one row after another), at any batch size: one call where NumPy and
pinocchio made hundreds of Python-level ones (benchmarks/ik.py).
Shapes: R_t (N,3,3), p_t (N,3) m targets, q (N,nq) rad.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from pipeline.ik.dls import Solver
from pipeline.ik.native import NativeChain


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


_PACKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> its NativeChain


def native_chain(robot) -> NativeChain:
    """The robot's chain and limits packed for the kernel, once per robot."""
    nc = _PACKED.get(robot)
    if nc is None:
        nc = _PACKED[robot] = NativeChain(robot.chain, robot.lower, robot.upper)
    return nc


LM_DAMPING = 1e-3  # initial damping, relative to the mean diagonal of (W J)(W J)^T
LM_DOWN, LM_UP = 0.3, 10.0  # damping factors after an accepted / a rejected step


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
    (N,3) m from seeds q_seeds (N,nq) rad -> :class:`LMResult`. With ``group`` > 1 the
    targets may also be given once per group: R_t (N/group,3,3), p_t (N/group,3).

    The seeds are first clamped to the joint limits. The residual is the pose error scaled
    by the tolerances, r = [e_p / pos_tol; e_w / rot_tol] (so "converged" is |r_p|, |r_w| <
    1). Each iteration proposes the damped step dq = (WJ)^T ((WJ)(WJ)^T + mu I)^-1 r, mu =
    lambda * mean diag + 1e-9, projected on the joint limits, evaluates it (one FK +
    Jacobian) and keeps it only if |r| decreased. Joints at a limit that the step would push
    further out are frozen for that step (their Jacobian columns zeroed, the step
    recomputed), so a seed on a limit can still slide along it. lambda shrinks by
    :data:`LM_DOWN` after an accepted step and grows by :data:`LM_UP` after a rejected one,
    per sample, within [1e-9, 1e9]. Converged samples stop.

    ``group`` and ``need`` (solve()'s candidates): rows come in consecutive groups of
    ``group`` per pose, and pose i's rows stop iterating once ``need[i]`` of them have
    converged (the others keep their last state, ``converged`` False). Iterations run in
    lockstep over the rows, so each pose's rows evolve the same whatever other poses share
    the batch.
    """
    tol, damp = (pos_tol, rot_tol), (damping, LM_DOWN, LM_UP)
    q, pe, re, ok, at = native_chain(solver.robot).levenberg_marquardt(
        R_t, p_t, q_seeds, iters, tol, damp, group, need
    )
    return LMResult(q, pe, re, ok, at)
