"""Damped least squares, batched: the solver behind multi-start IK.

:meth:`Solver.solve` iterates dq = J^T (J J^T + damping^2 I)^-1 e for a batch of (target,
seed) pairs, every step clipped to ``max_step`` (rad) and projected on the joint limits; a
row stops when both tolerances hold, when it stalls (``stall_iters`` iterations without 1%
progress) or at ``max_iters``. It uses every field of :class:`IKOptions`. The rows run in
the compiled kernel (``_native.c``), each to its end. It replaced a batched torch loop:
6,000 Kinova labels took 14 s instead of 36, and came out the same.

Shapes: targets x (N,9) pose encodings, q (N,nq) rad, errors e (N,6) [position m; rotation
vector rad], Jacobians J (N,6,nq) LOCAL_WORLD_ALIGNED.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pipeline.config import IKConfig


@dataclass(frozen=True)
class IKOptions(IKConfig):
    """The ``ik`` config section (tolerances, damping, step clip, stall detection) plus
    the iteration budget of one solve."""

    max_iters: int = 200

    @classmethod
    def from_config(cls, ik_cfg: IKConfig, max_iters: int = 200, **changes) -> IKOptions:
        return cls(**{**asdict(ik_cfg), **changes}, max_iters=max_iters)


@dataclass(frozen=True)
class IKResult:
    """Per sample: solution ``q`` (N,nq) rad, ``pos_err`` (N,) m, ``rot_err`` (N,) rad,
    ``iters`` (N,) iterations used, ``converged`` (N,) bool (both tolerances met)."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    iters: np.ndarray
    converged: np.ndarray


class Solver:
    """Multi-start IK's solver for one robot: :meth:`solve` runs damped least squares from
    one seed per target, in the compiled kernel (:mod:`pipeline.ik.native`)."""

    def __init__(self, robot):
        from pipeline.ik.lm import native_chain

        self.robot = robot
        self.lower, self.upper = robot.lower, robot.upper
        self._native = native_chain(robot)

    def errors(
        self, q: np.ndarray, R_t: np.ndarray, p_t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Errors of q (N,nq) against targets R_t (N,3,3), p_t (N,3): (e (N,6) [p_t - p m;
        log(R_t R^T) rad], J (N,6,nq))."""
        return self._native.pose_errors(q, R_t, p_t)

    def solve(self, x_targets: np.ndarray, q_seeds: np.ndarray, opts: IKOptions) -> IKResult:
        """Solve from one seed per target: x_targets (N,9), q_seeds (N,nq) -> IKResult.

        Seeds are clamped to the joint limits. Each iteration takes the damped
        least-squares step dq = J^T (J J^T + damping^2 I)^-1 e, scaled down to norm
        ``max_step`` (rad) when longer, and projects q + dq on the limits. A row stops when
        both tolerances hold, when its score (position and rotation errors in units of their
        tolerances, summed) has not improved by 1% in more than ``stall_iters`` iterations,
        or at ``max_iters`` (0: the seeds are only evaluated). Rows are independent.
        """
        from pipeline.kinematics.pose import decode

        return self.solve_rt(*decode(np.asarray(x_targets, dtype=np.float64)), q_seeds, opts)

    def solve_rt(
        self, R_t: np.ndarray, p_t: np.ndarray, q_seeds: np.ndarray, opts: IKOptions
    ) -> IKResult:
        """:meth:`solve` towards decoded targets: rotations R_t (N,3,3), positions p_t (N,3) m."""
        q, pe, re, used, ok = self._native.dls(
            R_t,
            p_t,
            q_seeds,
            opts.max_iters,
            (opts.pos_tol, opts.rot_tol),
            opts.damping,
            opts.max_step,
            opts.stall_iters,
        )
        return IKResult(q, pe, re, used.astype(np.int64), ok)
