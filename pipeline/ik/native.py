"""The compiled kernel (``_native.c``): a serial chain's FK, Jacobian, pose errors and
Levenberg-Marquardt, in float64.

One query's refinement is a few thousand floating-point operations; in NumPy and pinocchio
it was ~500 Python-level calls per solve(); compiled, they are one (benchmarks/ik.py).
``pip install`` builds the kernel (setuptools compiles ``pipeline/ik/_native.c`` with the
system C compiler); a checkout that was never installed fails with one clear line.

:class:`NativeChain` packs a :class:`~pipeline.kinematics.chain.Chain` once. Shapes: q (N,nq)
rad, R (N,3,3), p (N,3) m, e (N,6) [p_t - p m; log(R_t R^T) rad], J (N,6,nq) the frame
Jacobian in pinocchio's LOCAL_WORLD_ALIGNED convention (rows: linear; angular, base axes).
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from pipeline.errors import PipelineError
from pipeline.extension import load_extension
from pipeline.kinematics.chain import Chain

MAX_JOINTS = 32  # the kernel's fixed per-row scratch size (_native.c: MAXJ)


def _kernel() -> ModuleType:
    """The built extension (:func:`pipeline.extension.load_extension`)."""
    return load_extension(_import, Path(__file__).with_name("_native.c"))


def _import() -> ModuleType:
    from pipeline.ik import _native

    return _native


def _rows(a: np.ndarray, n: int, shape: tuple[int, ...], name: str) -> np.ndarray:
    """a as a C-contiguous float64 array of shape (n, *shape), or one clear error."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape != (n, *shape):
        raise PipelineError(f"{name}: expected shape {(n, *shape)}, got {a.shape}")
    return a


class NativeChain:
    """A chain and its joint limits packed for the kernel (16 doubles per joint, then the
    end-effector placement: the layout ``_native.c`` documents)."""

    def __init__(self, chain: Chain, lower: np.ndarray, upper: np.ndarray):
        nj = chain.n_joints
        if not 1 <= nj <= MAX_JOINTS:
            raise PipelineError(f"the compiled kernel handles 1-{MAX_JOINTS} joints, not {nj}")
        rec = np.zeros((nj, 16))
        rec[:, :9] = chain.place_R.reshape(nj, 9)
        rec[:, 9:12], rec[:, 12:15], rec[:, 15] = chain.place_p, chain.axis, chain.kind
        ee = np.concatenate([chain.ee_R.reshape(9), chain.ee_p])
        self.packed = np.ascontiguousarray(np.concatenate([rec.reshape(-1), ee]))
        self.nq = nj
        self.lower = np.ascontiguousarray(lower, dtype=np.float64)
        self.upper = np.ascontiguousarray(upper, dtype=np.float64)
        self._k = _kernel()

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (N,nq) -> (R (N,3,3), p (N,3) m, J (N,6,nq))."""
        q = _rows(q, len(q), (self.nq,), "q")
        n = len(q)
        R, p, J = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 6, self.nq))
        if n:
            self._k.fk_jacobian(self.nq, n, self.packed, q, R, p, J)
        return R, p, J

    def pose_errors(
        self, q: np.ndarray, R_t: np.ndarray, p_t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """q (N,nq), targets R_t (N,3,3), p_t (N,3) m -> (e (N,6), J (N,6,nq))."""
        q = _rows(q, len(q), (self.nq,), "q")
        n = len(q)
        R_t, p_t = _rows(R_t, n, (3, 3), "R_t"), _rows(p_t, n, (3,), "p_t")
        e, J = np.empty((n, 6)), np.empty((n, 6, self.nq))
        if n:
            self._k.pose_errors(self.nq, n, self.packed, q, R_t, p_t, e, J)
        return e, J

    def _seed_copy(self, q_seeds: np.ndarray) -> np.ndarray:
        """Seeds (N,nq) as a C-contiguous float64 copy (the kernels refine it in place)."""
        q = np.array(q_seeds, dtype=np.float64, order="C")
        if q.shape != (len(q), self.nq):
            raise PipelineError(f"q_seeds: expected shape {(len(q), self.nq)}, got {q.shape}")
        return q

    def levenberg_marquardt(
        self,
        R_t: np.ndarray,
        p_t: np.ndarray,
        q_seeds: np.ndarray,
        iters: int,
        tolerances: tuple[float, float],
        damping: tuple[float, float, float],
        group: int = 1,
        need: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The kernel's Levenberg-Marquardt (the algorithm:
        :func:`pipeline.ik.lm.levenberg_marquardt_rt`): targets R_t, p_t one per row (N) or
        one per group (N / group), ``tolerances`` (pos m, rot rad), ``damping`` (initial,
        factor after an accepted step, factor after a rejected one) -> (q (N,nq), pos_err
        (N,), rot_err (N,), converged (N,) bool, converged_at (N,))."""
        q = self._seed_copy(q_seeds)
        n = len(q)
        if group < 1 or n % group:
            raise PipelineError(f"{n} rows do not split into groups of {group}")
        tdiv = group if group > 1 and len(R_t) == n // group else 1
        R_t, p_t = _rows(R_t, n // tdiv, (3, 3), "R_t"), _rows(p_t, n // tdiv, (3,), "p_t")
        if need is not None:
            need = np.ascontiguousarray(need, dtype=np.int64)
            if need.shape != (n // group,):
                raise PipelineError(f"need: expected shape {(n // group,)}, got {need.shape}")
        pe, re, ok, at = np.empty(n), np.empty(n), np.zeros(n, bool), np.empty(n, np.int32)
        if n:
            self._k.levenberg_marquardt(
                *(self.nq, n, self.packed, self.lower, self.upper, R_t, p_t, q, int(iters)),
                *(float(tolerances[0]), float(tolerances[1]), *map(float, damping), group, tdiv),
                *(need, pe, re, ok, at),
            )
        return q, pe, re, ok, at

    def dls(
        self,
        R_t: np.ndarray,
        p_t: np.ndarray,
        q_seeds: np.ndarray,
        iters: int,
        tolerances: tuple[float, float],
        damping: float,
        max_step: float,
        stall: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The kernel's damped least squares (the algorithm: :meth:`pipeline.ik.dls.Solver.solve`),
        one target per row: R_t (N,3,3), p_t (N,3) m, seeds (N,nq) rad -> (q (N,nq), pos_err
        (N,) m, rot_err (N,) rad, iterations used (N,) int32, converged (N,) bool)."""
        q = self._seed_copy(q_seeds)
        n = len(q)
        R_t, p_t = _rows(R_t, n, (3, 3), "R_t"), _rows(p_t, n, (3,), "p_t")
        pe, re, used, ok = np.empty(n), np.empty(n), np.zeros(n, np.int32), np.zeros(n, bool)
        if n:
            self._k.dls(
                *(self.nq, n, self.packed, self.lower, self.upper, R_t, p_t, q, int(iters)),
                *(float(tolerances[0]), float(tolerances[1]), float(damping), float(max_step)),
                *(int(stall), pe, re, used, ok),
            )
        return q, pe, re, used, ok
