"""GeoFIK (``geofikpy``, the ``[baselines]`` extra): the Panda's closed-form IK, as a peer.

GeoFIK solves the Panda analytically once q7 is fixed: ``franka_ik_q7(r, R, q7)`` returns up
to 8 branches (the unused ones NaN). Its frame "E" is ``panda_hand_tcp`` and "O" the base
link, the same frames as this robot's end effector and base. The peer sweeps q7 over a grid
inside its limits, in an order that spreads the first values over the range (bit-reversed),
and verifies every branch exactly as ``solve()`` does: within the joint limits, FK
(pinocchio) within the IK tolerances, self-collision-free on the exact meshes (hulls
first). For an unreachable q7 the library prints "unable to assembly kinematic chain" on
stdout from C++: the calls run with file descriptor 1 sent to /dev/null.

Shapes: x (N,9) poses; q (N,k,nq) rad.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from pipeline.errors import PipelineError

EE_FRAME = "panda_hand_tcp"  # GeoFIK's frame E
DISTINCT_RAD = 0.1  # as solve(): closer solutions count as one


def available(robot=None) -> bool:
    """True when ``geofikpy`` imports (and ``robot``, if given, is the Panda it solves)."""
    try:
        import geofikpy  # noqa: F401
    except ImportError:
        return False
    return robot is None or (robot.cfg.name == "panda" and robot.cfg.ee_frame == EE_FRAME)


@contextlib.contextmanager
def quiet_stdout():
    """Send file descriptor 1 to /dev/null (C and C++ output included), then restore it."""
    sys.stdout.flush()
    libc = ctypes.CDLL(None)
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        libc.fflush(None)  # what the C++ side buffered goes to /dev/null too
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def sweep_order(n: int) -> np.ndarray:
    """A permutation of range(n) whose prefixes spread over the range (bit-reversed order)."""
    bits = max(1, int(np.ceil(np.log2(max(n, 2)))))
    rev = np.array([int(f"{i:0{bits}b}"[::-1], 2) for i in range(1 << bits)])
    return rev[rev < n]


@dataclass(frozen=True)
class GeoFIKResult:
    """Per pose: ``q`` (N,k,nq) verified solutions (NaN-padded), ``n`` (N,) how many,
    ``seconds`` (N,) wall time, ``first_seconds`` (N,) time to the first verified solution
    (NaN where none)."""

    q: np.ndarray
    n: np.ndarray
    seconds: np.ndarray
    first_seconds: np.ndarray

    @property
    def found(self) -> np.ndarray:
        return self.n > 0


class GeoFIK:
    """The closed form for ``robot`` (the Panda), verified by ``verifier``
    (:class:`~pipeline.solve.Verifier`) and the IK tolerances (m, rad)."""

    def __init__(self, robot, verifier, pos_tol: float, rot_tol: float, q7_steps: int = 64):
        if not available():
            raise PipelineError("GeoFIK baseline needs geofikpy: pip install -e '.[baselines]'")
        if not available(robot):
            raise PipelineError(f"GeoFIK solves the Panda to {EE_FRAME}, not {robot.cfg.name}")
        import geofikpy

        self._ik = geofikpy.franka_ik_q7
        self.robot, self.verifier = robot, verifier
        self.pos_tol, self.rot_tol = pos_tol, rot_tol
        lo, hi = robot.lower[6], robot.upper[6]
        self.q7 = np.linspace(lo, hi, q7_steps)[sweep_order(q7_steps)].tolist()

    def _verified(self, sols: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The branches (M,nq) that pass solve()'s checks."""
        from pipeline.metrics import rotation_angle

        s = sols[np.isfinite(sols).all(1)]
        s = s[self.robot.within_limits(s)]
        if len(s) == 0:
            return s
        Rq, pq = self.robot.fk_pin(s)
        close = (np.linalg.norm(pq - p, axis=1) <= self.pos_tol) & (
            rotation_angle(Rq, np.broadcast_to(R, Rq.shape)) <= self.rot_tol
        )
        s = s[close]
        return s[self.verifier.collision_free(s)] if len(s) else s

    def solve_pose(self, R: np.ndarray, p: np.ndarray, k: int) -> tuple[list, float]:
        """Up to k distinct verified solutions of one pose (R (3,3), p (3,) m), sweeping q7
        until k are found; and the seconds to the first (NaN if none)."""
        t0 = time.perf_counter()
        r, flat = p.tolist(), R.reshape(-1).tolist()  # row-major, as GeoFIK takes it
        kept: list[np.ndarray] = []
        first = float("nan")
        for q7 in self.q7:
            sols, n = self._ik(r, flat, q7)
            if n == 0:
                continue
            for s in self._verified(np.asarray(sols, dtype=np.float64), R, p):
                if all(np.linalg.norm(s - o) >= DISTINCT_RAD for o in kept):
                    kept.append(s)
                    if len(kept) == 1:
                        first = time.perf_counter() - t0
                    if len(kept) >= k:
                        return kept, first
        return kept, first

    def solve(self, x: np.ndarray, k: int = 1) -> GeoFIKResult:
        """Poses x (N,9) one at a time (GeoFIK has no batch call)."""
        from pipeline.kinematics.pose import decode

        R, p = decode(x)
        n, nq = len(x), self.robot.nq
        q = np.full((n, k, nq), np.nan)
        count, secs, first = np.zeros(n, np.int64), np.zeros(n), np.full(n, np.nan)
        with quiet_stdout():
            for i in range(n):
                t = time.perf_counter()
                kept, first[i] = self.solve_pose(R[i], p[i], k)
                secs[i] = time.perf_counter() - t
                count[i] = len(kept)
                if kept:
                    q[i, : len(kept)] = kept
        return GeoFIKResult(q, count, secs, first)
