"""Verified solutions: candidates refined by Levenberg-Marquardt, checked, ranked, picked.

:meth:`pipeline.models.api.ReachabilityModel.solve` draws candidate configurations from the
inverse model and hands them here. A solution is *verified* when, by the exact kinematics
(not a prediction): its end-effector pose is within the IK tolerances of the target, it lies
within the joint limits, and it is free of self-collision on the exact link meshes (checked
on convex hulls first: a hull contains its mesh, so a hull-free configuration is mesh-free
and only hull collisions need the exact check).

Shapes: x (N,9) poses; candidates q (N,m,nq) rad; k solutions kept per pose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

DISTINCT_RAD = 0.1  # two solutions closer than this (joint-space norm) count as one
NEAR_COPY_PENALTY = 2e6  # in rank_key units: a verified near-copy still beats an unverified one


@dataclass(frozen=True)
class Solutions:
    """k solutions per pose, the verified ones first, best (smallest error) first.

    ``q`` (N,k,nq) rad; ``ok`` (N,k) bool verified (FK within tolerance, within limits,
    self-collision-free on the exact meshes); ``pos_err`` (N,k) m and ``rot_err`` (N,k) rad
    by exact FK; ``feasible`` (N,) the model's feasibility decision for each pose.

    ``feasible`` may be given as an array or as a function that computes it: then it is
    computed on first access, once (a planner that only reads ``q`` and ``ok`` does not pay
    for the classifier: 50-170 us of a one-pose solve())."""

    q: np.ndarray
    ok: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    _feasible: np.ndarray | Callable[[], np.ndarray] = field(repr=False)

    @property
    def feasible(self) -> np.ndarray:
        """bool (N,): the model's feasibility decision for each pose."""
        if callable(self._feasible):
            object.__setattr__(self, "_feasible", np.asarray(self._feasible(), dtype=bool))
        return self._feasible

    @property
    def found(self) -> np.ndarray:
        """bool (N,): at least one verified solution."""
        return self.ok.any(axis=1)

    def __len__(self) -> int:
        return len(self.q)

    @classmethod
    def empty(cls, n: int, k: int, nq: int) -> Solutions:
        return cls(
            np.zeros((n, k, nq)),
            np.zeros((n, k), bool),
            np.full((n, k), np.inf),
            np.full((n, k), np.inf),
            np.zeros(n, bool),
        )

    def __getstate__(self) -> dict:
        """Pickled (or deep-copied) with ``feasible`` computed: no function travels."""
        return {**self.__dict__, "_feasible": self.feasible}

    def with_feasible(self, feasible: np.ndarray | Callable[[], np.ndarray]) -> Solutions:
        """The same solutions with ``feasible`` (an array, or a function computing it)."""
        return Solutions(self.q, self.ok, self.pos_err, self.rot_err, feasible)


class Verifier:
    """Self-collision on the exact meshes, hulls first, and, with a scene, no contact with
    it (``collision_free(q)``: (M,nq) -> (M,)). :meth:`with_scene` shares the self checks."""

    def __init__(self, robot, threads: int = 1):
        from pipeline.kinematics.collision import SelfCollisionChecker

        self.robot, self.threads = robot, threads
        self.hulls = SelfCollisionChecker(robot, convex_hulls=True, threads=threads)
        self.exact = SelfCollisionChecker(robot, convex_hulls=False, threads=threads)
        self.scene = None  # a SceneChecker (pipeline.kinematics.contact), or None

    def with_scene(self, scene) -> Verifier:
        """A verifier that also refuses contact with ``scene`` (a base-frame Scene)."""
        import copy

        from pipeline.kinematics.contact import SceneChecker

        out = copy.copy(self)
        out.scene = SceneChecker(self.robot, scene, self.threads)
        return out

    def collision_free(self, q: np.ndarray) -> np.ndarray:
        free = ~self.hulls.in_collision(q)
        if not free.all():
            maybe = np.flatnonzero(~free)
            free[maybe] = ~self.exact.in_collision(q[maybe])
        if self.scene is not None and free.any():
            ok = np.flatnonzero(free)
            free[ok] = ~self.scene.in_collision(q[ok])
        return free

    def blocked(self, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """bool (N,): poses (R (N,3,3), p (N,3) m) whose hand alone touches the scene, so no
        IK solution can be free (all False without a scene)."""
        if self.scene is None:
            return np.zeros(len(p), bool)
        return self.scene.hand_blocked(R, p)


def rank_key(score: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Sort key (N,m): verified candidates before the rest, each by error score; empty
    slots (score inf) last. With :func:`pick`'s near-copy penalty the order is: verified
    distinct, verified near-copies, unverified distinct, unverified near-copies, empty."""
    return np.where(ok, 0.0, 4e6) + np.where(np.isfinite(score), np.minimum(score, 1e5), 4e6)


def pick(q: np.ndarray, key: np.ndarray, k: int, distinct: float = DISTINCT_RAD) -> np.ndarray:
    """Indices (N,k) of k candidates per pose by ascending ``key`` (N,m) (:func:`rank_key`),
    a candidate within ``distinct`` rad of one already picked ranking behind every other
    verified one (so k copies of one solution are not returned when different verified
    solutions exist). m >= k. Each pick measures the distances from the picked candidate
    only: memory O(N m), not the (N,m,m) matrix of all pairs (5 GB for k = 1024)."""
    n, m, _ = q.shape
    if k == 1:  # the first pick has nothing to be close to: the smallest key
        return np.argmin(key, axis=1)[:, None]
    taken = np.zeros((n, m), bool)
    close = np.zeros((n, m), bool)
    out = np.empty((n, k), np.int64)
    rows = np.arange(n)
    for j in range(k):
        cost = key + np.where(close, NEAR_COPY_PENALTY, 0.0) + np.where(taken, np.inf, 0.0)
        c = np.argmin(cost, axis=1)
        out[:, j] = c
        taken[rows, c] = True
        diff = q - q[rows, c][:, None, :]
        close |= (diff * diff).sum(-1) < distinct * distinct
    return out


def verify_ranked(
    conv: np.ndarray, score: np.ndarray, q: np.ndarray, k: int | np.ndarray, collision_free
) -> np.ndarray:
    """Which candidates are verified, (N,m) bool, checking collisions lazily: first the k
    candidates of each pose that :func:`pick` would keep if every converged one were
    collision-free (best and distinct), then, only for poses left short of k, the rest.
    ``conv`` (N,m) converged and within limits; ``k`` an int or (N,) per pose;
    ``collision_free`` (M,nq) -> (M,)."""
    return _verify(conv, score, q, k, collision_free)[0]


def verify_and_pick(
    conv: np.ndarray,
    ok: np.ndarray,
    score: np.ndarray,
    q: np.ndarray,
    need: int | np.ndarray,
    k: int,
    collision_free,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`verify_ranked` for ``need`` (N,) more solutions per pose, then the k kept per
    pose (:func:`pick` by :func:`rank_key` of what is verified): -> (ok (N,m), idx (N,k)).
    ``ok`` (N,m): candidates verified before (``conv`` is False there: never checked again).

    The pick that chose which candidates to check first is already the answer when it chose
    k for every pose, nothing was verified before, and every converged candidate it chose
    passed: the keys it ranked by are unchanged for those, and can only have grown for the
    rest, so the greedy picks are the same (one pick instead of two: ~100 us at k = 8)."""
    new, idx, first = _verify(conv, score, q, need, collision_free)
    fresh = idx is not None and idx.shape[1] == k and (np.asarray(need) == k).all()
    if fresh and not ok.any() and new[first & conv].all():
        return new, idx
    ok = ok | new
    return ok, pick(q, rank_key(score, ok), k)


def first_free(conv: np.ndarray, score: np.ndarray, q: np.ndarray, collision_free) -> int | None:
    """One pose's candidates at k = 1: the index of the first collision-free one among the
    converged ``conv`` (m,), checked one at a time by ascending ``score`` (m,) (ties in slot
    order, as :func:`pick` breaks them), or None. That is the candidate :func:`pick` would
    choose after checking every converged one, at a single check when the best is free.
    ``q`` (m,nq); ``collision_free`` (M,nq) -> (M,)."""
    for j in np.argsort(rank_key(score, conv), kind="stable")[: int(conv.sum())]:
        if collision_free(q[j : j + 1])[0]:
            return int(j)
    return None


def _verify(conv, score, q, k, collision_free) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`verify_ranked`, also returning the first pick (N,kmax) (None for no poses) and
    the candidates it marked for the first checks (N,m)."""
    n, m, _ = q.shape
    kk = np.full(n, k) if np.ndim(k) == 0 else np.asarray(k)  # broadcast_to costs ~3 us
    ok = np.zeros((n, m), bool)
    checked = ~conv  # never check what did not converge
    first = np.zeros((n, m), bool)
    kmax = min(int(kk.max()), m) if n else 0
    idx = None
    if kmax > 0:
        idx = pick(q, rank_key(score, conv), kmax)
        sel = np.arange(kmax)[None] < kk[:, None]
        first[np.nonzero(sel)[0], idx[sel]] = True
    for todo in (first & conv, None):
        if todo is None:
            short = ok.sum(1) < kk
            todo = ~checked & short[:, None]
        where = np.nonzero(todo)
        if len(where[0]):
            ok[where] = collision_free(q[where])
            checked[where] = True
    return ok, idx, first
