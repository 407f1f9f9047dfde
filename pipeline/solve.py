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
    for the classifier, a share of a one-pose solve(): benchmarks/solve_profile.py)."""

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

    @classmethod
    def concat(cls, parts: list[Solutions]) -> Solutions:
        """The solutions of consecutive batches as one (``feasible`` computed on first use)."""
        cat = [
            np.concatenate([getattr(p, a) for p in parts])
            for a in ("q", "ok", "pos_err", "rot_err")
        ]
        return cls(*cat, lambda: np.concatenate([p.feasible for p in parts]))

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
        """bool (M,): q (M,nq) touches neither itself nor the scene. The scene is checked
        first: where a scene blocks a pose, every candidate touches it, and the self checks
        of those are spared (the same answer in either order)."""
        free = np.ones(len(q), bool)
        if self.scene is not None:
            free = ~self.scene.in_collision(q)
        ok = np.flatnonzero(free)
        if len(ok):
            hit = self.hulls.in_collision(q[ok])
            if hit.any():
                maybe = ok[hit]
                free[maybe] = ~self.exact.in_collision(q[maybe])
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

    One pose at k = 1 (a planner's query) checks its converged candidates best first and
    stops at the first free one (:func:`first_free`): the same answer, fewer checks.

    The pick that chose which candidates to check first is already the answer when it chose
    k for every pose, nothing was verified before, and every converged candidate it chose
    passed: the keys it ranked by are unchanged for those, and can only have grown for the
    rest, so the greedy picks are the same (one pick instead of two: benchmarks/solve_profile.py)."""
    if k == 1 and len(q) == 1 and not ok.any():  # a planner's one pose: check best first
        j = first_free(conv[0], score[0], q[0], collision_free)
        new = np.zeros_like(conv)
        if j is None:  # none is free: the best candidate, unverified (pick's choice too)
            return new, np.argmin(rank_key(score, new), axis=1)[:, None]
        new[0, j] = True
        return new, np.array([[j]])
    new, idx, first = _verify(conv, score, q, need, collision_free)
    fresh = idx is not None and idx.shape[1] == k and (np.asarray(need) == k).all()
    if fresh and not ok.any() and new[first & conv].all():
        return new, idx
    ok = ok | new
    return ok, pick(q, rank_key(score, ok), k)


@dataclass(frozen=True)
class Plan:
    """One solve() call's sizes: ``k`` solutions kept per pose, ``m`` candidates per pose
    and round, ``rounds`` draws at most, ``chunk`` poses per network pass."""

    k: int
    m: int
    rounds: int
    chunk: int


@dataclass(frozen=True)
class Refined:
    """Candidates after refinement, M rows: ``q`` (M,nq) rad, ``pos_err``/``rot_err`` (M,)
    m/rad by exact FK, ``score`` (M,) both in units of their tolerances summed, ``conv`` (M,)
    converged and within the joint limits."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    score: np.ndarray
    conv: np.ndarray


def solve_rounds(
    attempt: np.ndarray,
    plan: Plan,
    draw: Callable[[np.ndarray, int], np.ndarray],
    refine: Callable[[np.ndarray, np.ndarray, np.ndarray | None], Refined],
    collision_free: Callable[[np.ndarray], np.ndarray],
    nq: int,
) -> Solutions:
    """The rounds of solve(), for every pose at once: draw -> refine -> verify -> pick.

    ``attempt`` (N,) bool: the poses to solve (the others keep no solution).
    ``draw(rows, m)``: m candidates for each pose of ``rows`` (indices, or a slice where
    they are consecutive), (n_rows * m, nq).
    ``refine(rows, cand, need)``: the candidates refined towards their poses' targets, as
    :class:`Refined`; ``need`` (len(rows),) converged candidates after which a pose may stop
    (k = 1), or None (refine every candidate, so :func:`pick` has distinct ones).
    Poses left with fewer than k verified solutions draw again, up to ``plan.rounds`` draws;
    the solutions kept so far compete with the new candidates. Returns
    :class:`Solutions` with ``feasible`` still to be set."""
    n, k = len(attempt), plan.k
    todo = np.flatnonzero(attempt)
    start = 0
    if 0 < n == len(todo) <= plan.chunk:  # every pose in one pass (one pose, a small batch):
        # the first round's arrays are the state, nothing to merge them into
        q, ok, pe, re, score = _round(slice(0, n), n, None, plan, draw, refine, collision_free, nq)
        out, start = Solutions(q, ok, pe, re, np.zeros(n, bool)), 1
        todo = np.flatnonzero(ok.sum(1) < k)
    else:
        out = Solutions.empty(n, k, nq)
        score = np.full((n, k), np.inf)  # error scores of the solutions kept so far
    for r in range(start, plan.rounds):
        if len(todo) == 0:
            break
        for s in range(0, len(todo), plan.chunk):
            rows = _rows(todo[s : s + plan.chunk])
            kept = (out.q, out.ok, out.pos_err, out.rot_err, score)
            prior = tuple(a[rows] for a in kept) if r else None  # round 1: nothing kept
            n_rows = min(plan.chunk, len(todo) - s)
            res = _round(rows, n_rows, prior, plan, draw, refine, collision_free, nq)
            out.q[rows], out.ok[rows], out.pos_err[rows], out.rot_err[rows], score[rows] = res
        todo = todo[out.ok[todo].sum(1) < k]
    return out


def _rows(idx: np.ndarray) -> np.ndarray | slice:
    """Pose indices as a slice where they are consecutive (every pose of a first round, one
    pose): views instead of fancy-index copies (benchmarks/query_ab.py)."""
    if len(idx) and int(idx[-1]) - int(idx[0]) == len(idx) - 1:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _round(rows, n: int, prior, plan: Plan, draw, refine, collision_free, nq: int) -> tuple:
    """One draw of m candidates for each of the n poses of ``rows`` (indices or a slice),
    refined, verified and merged with the k solutions kept so far (``prior``: q, ok,
    pos_err, rot_err, score; None in round 1)."""
    k, m = plan.k, plan.m
    need = np.full(n, k) if prior is None else np.maximum(k - prior[1].sum(1), 0)
    # k = 1: a pose stops refining at its first converged candidate (the answer is one
    # verified solution); k > 1 refines every candidate, so pick() has distinct ones to
    # choose from (stopping at k converged cost 0.4 rad of spread: 4.04 -> 3.67)
    lm = refine(rows, draw(rows, m), need if k == 1 else None)
    q = lm.q.reshape(n, m, nq)
    score, conv = lm.score.reshape(n, m), lm.conv.reshape(n, m)
    pe, re = lm.pos_err.reshape(n, m), lm.rot_err.reshape(n, m)
    ok = np.zeros((n, m), bool)
    if prior is not None:  # the solutions kept so far compete with the new candidates
        pq, pok, ppe, pre, psc = prior
        q = np.concatenate([pq, q], axis=1)
        score = np.concatenate([np.where(pok, psc, np.inf), score], axis=1)
        conv = np.concatenate([np.zeros_like(pok), conv], axis=1)
        ok = np.concatenate([pok, ok], axis=1)
        pe, re = np.concatenate([ppe, pe], axis=1), np.concatenate([pre, re], axis=1)
    ok, idx = verify_and_pick(conv, ok, score, q, need, k, collision_free)
    if idx.shape == (1, 1):  # one pose, one kept (a planner's query): views, not copies
        j = slice(int(idx[0, 0]), int(idx[0, 0]) + 1)
        return q[:, j], ok[:, j], pe[:, j], re[:, j], score[:, j]
    r = np.arange(n)[:, None]  # the k kept per pose, by fancy index (no index building)
    return q[r, idx], ok[r, idx], pe[r, idx], re[r, idx], score[r, idx]


def first_free(conv: np.ndarray, score: np.ndarray, q: np.ndarray, collision_free) -> int | None:
    """One pose's candidates at k = 1: the index of the first collision-free one among the
    converged ``conv`` (m,), in ascending ``score`` (m,) (ties in slot order, as :func:`pick`
    breaks them), or None. That is the candidate :func:`pick` would choose after checking
    every converged one: the best is checked alone (one check when it is free, the common
    case), the rest in one batched check (one call instead of one per candidate: a pose no
    candidate frees pays one more call, not m). ``q`` (m,nq); ``collision_free``
    (M,nq) -> (M,)."""
    order = np.argsort(rank_key(score, conv), kind="stable")[: int(conv.sum())]
    if len(order) == 0:
        return None
    if collision_free(q[order[:1]])[0]:
        return int(order[0])
    rest = order[1:]
    free = np.flatnonzero(collision_free(q[rest])) if len(rest) else []
    return int(rest[free[0]]) if len(free) else None


def _verify(conv, score, q, k, collision_free) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`verify_ranked`, also returning the first pick (N,kmax) (None for no poses) and
    the candidates it marked for the first checks (N,m)."""
    n, m, _ = q.shape
    kk = np.full(n, k) if np.ndim(k) == 0 else np.asarray(k)  # dearer: broadcast_to (query_ab.py)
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
