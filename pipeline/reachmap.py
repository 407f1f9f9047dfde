"""The 3D reachability map: per voxel, the fraction of orientations the arm reaches there.

Capability maps (Zacharias et al. 2007) and Reuleaux's reachability maps draw, per voxel of
the workspace, the *reachability index*: the fraction of a fixed set of orientations at
which the end effector can be placed at the voxel's centre. They are usually built offline
from hours of IK; feasible() answers the ~1.5e7 queries of a 5 cm map in 40-60 s (213 s
on TIAGo, where it verifies its unsure yes answers by solve()). The grid covers the ball in which the end effector can lie at all: the reach
bound's ball about the first joint plus the wrist-to-TCP offset; voxels outside it are
not queried (index 0, ``inside`` False).

Shapes: a grid of (nx, ny, nz) voxels, edge ``voxel`` m, voxel (i, j, k) centred at
``origin + voxel * (i, j, k)``; rotations (n,3,3).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipeline.kinematics.chain import ReachBound


@dataclass(frozen=True)
class Grid:
    """``origin`` (3,) m, the centre of voxel (0, 0, 0); ``voxel`` m; ``shape`` (nx, ny, nz);
    ``inside`` (nx, ny, nz) bool: voxels within the reachable ball."""

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]
    inside: np.ndarray

    def centres(self, idx: np.ndarray) -> np.ndarray:
        """Voxel indices (M,3) -> centres (M,3) m."""
        return self.origin + self.voxel * np.asarray(idx, dtype=np.float64)

    def inside_indices(self) -> np.ndarray:
        """(M,3) int indices of the voxels within the ball, in C order."""
        return np.argwhere(self.inside)


def grid_size(bound: ReachBound, voxel: float) -> tuple[int, int]:
    """(cells, voxels inside the ball, estimated from its volume) of :func:`reach_grid`,
    without building it: what a request's bound is checked against first."""
    if not voxel > 0:
        raise ValueError(f"voxel size must be > 0 m, got {voxel}")
    n, r = _half_cells(bound, voxel)
    inside = 4 / 3 * np.pi * (r / voxel + np.sqrt(3) / 2) ** 3
    return (2 * n + 1) ** 3, int(min(inside, (2 * n + 1) ** 3))


def _half_cells(bound: ReachBound, voxel: float) -> tuple[int, float]:
    r = float(bound.ball_radius) + float(np.linalg.norm(bound.wrist_in_ee))
    return int(np.ceil(r / voxel)), r


def reach_grid(bound: ReachBound, voxel: float) -> Grid:
    """The grid over the ball that holds every reachable end-effector position: centre the
    first joint's origin, radius the reach bound's ball plus |wrist_in_ee| (``bound``:
    :meth:`~pipeline.kinematics.chain.Chain.reach_bound`). Memory: ~9 bytes per cell
    (:func:`grid_size`)."""
    if not voxel > 0:
        raise ValueError(f"voxel size must be > 0 m, got {voxel}")
    n, r = _half_cells(bound, voxel)
    axis = (np.arange(-n, n + 1) * voxel) ** 2
    origin = np.asarray(bound.origin, dtype=np.float64) - n * voxel
    d2 = axis[:, None, None] + axis[None, :, None] + axis[None, None, :]
    inside = d2 <= (r + voxel * np.sqrt(3) / 2) ** 2
    return Grid(origin, float(voxel), inside.shape, inside)


def poses_at(centres: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Every (centre, rotation) pair as pose encodings (M*n, 9), centre-major."""
    from pipeline.kinematics.pose import encode

    m, n = len(centres), len(rotations)
    R = np.broadcast_to(rotations[None], (m, n, 3, 3)).reshape(m * n, 3, 3)
    p = np.repeat(centres, n, axis=0)
    return encode(R, p)


def reachability_counts(
    feasible: Callable[[np.ndarray], np.ndarray],
    centres: np.ndarray,
    rotations: np.ndarray,
    batch: int = 1 << 16,
    on_progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Per centre (M,3), how many of ``rotations`` (n,3,3) ``feasible`` ((K,9) -> (K,) bool)
    accepts: (M,) int. Poses go through in batches of about ``batch``, so memory is bounded."""
    n = len(rotations)
    per = max(1, batch // n)  # centres per call
    counts = np.zeros(len(centres), dtype=np.int64)
    for s in range(0, len(centres), per):
        c = centres[s : s + per]
        counts[s : s + per] = feasible(poses_at(c, rotations)).reshape(len(c), n).sum(1)
        if on_progress is not None:
            on_progress(len(c))
    return counts


def ik_feasible(
    robot,
    x: np.ndarray,
    ik_cfg,
    restarts: int,
    max_iters: int,
    rng: np.random.Generator,
    slots: int = 2048,
) -> np.ndarray:
    """Ground truth by multi-start IK: bool (N,) per pose x (N,9), a solution within the
    joint limits and free of self-collision on the exact meshes from ``restarts`` random
    seeds (poses beyond the reach bound are infeasible without IK)."""
    from pipeline.ik.dls import IKOptions, Solver
    from pipeline.ik.multistart import solve_multistart
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.regions import beyond_reach

    out = np.zeros(len(x), dtype=bool)
    todo = np.flatnonzero(~beyond_reach(x, robot.chain))
    if len(todo) == 0:
        return out
    checker = SelfCollisionChecker(robot, convex_hulls=False)
    seeds = robot.sample_q(rng, len(todo) * restarts).reshape(len(todo), restarts, robot.nq)
    res = solve_multistart(
        Solver(robot),
        x[todo],
        seeds,
        IKOptions.from_config(ik_cfg, max_iters=max_iters),
        accept=lambda q: robot.within_limits(q) & ~checker.in_collision(q),
        slots=slots,
    )
    out[todo] = res.found
    return out
