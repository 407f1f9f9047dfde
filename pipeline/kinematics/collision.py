"""Batched self-collision checks with coal, through pinocchio's geometry pool.

The collision pairs are every pair of the reduced model's collision geometries minus the
SRDF's disabled pairs. With ``convex_hulls=True`` each mesh is replaced by its convex hull
(about 2.5x faster; a hull contains its mesh, so this only ever rejects more).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipeline.kinematics.robot import Robot

PARALLEL_ROWS = 32  # below this many configurations, one thread (no wake-up cost)
_forked = False  # this process is a fork's child: pinocchio's OpenMP pool would never return


def _after_fork() -> None:
    global _forked
    _forked = True


os.register_at_fork(after_in_child=_after_fork)


def pool_threads(threads: int, rows: int) -> int:
    """The threads for a collision check of ``rows`` configurations: one below
    :data:`PARALLEL_ROWS`, and one in a forked child (GNU OpenMP's pool, which pinocchio's
    parallel checks use, hangs after a fork; a serial check does not)."""
    return threads if rows >= PARALLEL_ROWS and not _forked else 1


def no_cached_guess(pool) -> None:
    """Every pair of every thread's geometry data in ``pool`` starts GJK from coal's default
    guess, not from the previous configuration's answer. pinocchio caches it by default, and
    then a shallow contact (a link 2 mm into a shelf) was reported free when another
    configuration came before it in the same call (tests/kinematics/test_contact.py)."""
    import warnings

    for t in range(pool.size()):
        for req in pool.getGeometryData(t).collisionRequests:
            with warnings.catch_warnings():  # the flag is deprecated in coal 3, still obeyed
                warnings.simplefilter("ignore", DeprecationWarning)
                req.enable_cached_gjk_guess = False


def hulls_in_place(geom) -> None:
    """Replace every mesh of the pinocchio GeometryModel ``geom`` by its convex hull."""
    for obj in geom.geometryObjects:
        g = obj.geometry
        if hasattr(g, "buildConvexHull"):
            g.buildConvexHull(True, "Qt")
            obj.geometry = g.convex


class SelfCollisionChecker:
    """``checker.in_collision(q)``: q (N,nq) rad -> bool (N,), True where self-colliding.
    ``threads``: the pool's size; batches of :data:`PARALLEL_ROWS` or more use them all
    (benchmarks/babble.py times both), smaller ones one thread."""

    def __init__(self, robot: Robot, convex_hulls: bool = True, threads: int = 1):
        import pinocchio as pin

        self.robot = robot
        self.threads = max(1, int(threads))
        geom = robot.collision_model.copy()
        if convex_hulls:
            hulls_in_place(geom)
        self.geometry_model = geom
        self.n_pairs = len(geom.collisionPairs)
        self._pool = pin.GeometryPool(robot.pin_model, geom, self.threads)
        no_cached_guess(self._pool)

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.robot.nq:
            raise ValueError(f"q: expected shape (N, {self.robot.nq}), got {q.shape}")
        if len(q) == 0 or self.n_pairs == 0:
            return np.zeros(len(q), dtype=bool)
        threads = pool_threads(self.threads, len(q))
        res = pin.computeCollisionsInParallel(threads, self._pool, np.asfortranarray(q.T), True)
        return np.asarray(res, dtype=bool)

    def pair_counts(self, q: np.ndarray) -> list[tuple[str, str, int]]:
        """How many of the configurations q (N,nq) rad each collision pair is in contact in:
        (geometry a, geometry b, count), most first, pairs in no contact left out. One
        configuration at a time (a diagnosis of why sampling starves, not a hot path)."""
        import pinocchio as pin

        q = np.asarray(q, dtype=np.float64).reshape(-1, self.robot.nq)
        model, geom = self.robot.pin_model, self.geometry_model
        data, gdata = model.createData(), pin.GeometryData(geom)
        counts = np.zeros(self.n_pairs, dtype=np.int64)
        for qi in q:
            pin.computeCollisions(model, data, geom, gdata, qi, False)
            counts += [r.isCollision() for r in gdata.collisionResults]
        names = [o.name for o in geom.geometryObjects]
        pairs = geom.collisionPairs
        order = np.argsort(-counts, kind="stable")
        return [
            (names[pairs[int(i)].first], names[pairs[int(i)].second], int(counts[i]))
            for i in order
            if counts[i] > 0
        ]
