"""Paths, not poses: one continuous joint path through a tool path's waypoints, or the
longest verified prefix and why it ends.

A tool path is T end-effector poses (a seam, a wipe, an approach). A joint path follows it
when every waypoint's configuration is verified (FK within the IK tolerances, joint limits,
self-collision, the scene) and no joint moves more than ``max_step`` rad between two
consecutive waypoints. :func:`follow` searches over branches, as Descartes searches its
graph, instead of committing to one start:

- the start layer is the inverse model's diverse verified solutions at the first waypoint
  (a single tracker's one start fails where its branch does), tracked a beam of a few at a
  time (the next beam only where all of one break);
- each live branch is tracked to the next waypoint by Levenberg-Marquardt warm-started from
  its configuration (cheap: one batched call for every branch), then verified;
- branches that meet are merged; where every branch fails, the model's solutions near the
  last configurations and fresh diverse ones at that waypoint are tried before the path is
  called broken;
- the path kept is the live branch of least total joint motion.

A break names the waypoint and the reason: ``unreachable`` (no verified solution there for
the robot alone), ``contact`` (solutions exist for the robot alone, none free of the scene;
or, with ``check_between``, a configuration between two waypoints touches something) or
``jump`` (verified solutions exist, none within ``max_step`` of the prefix).

This module holds the search; the model supplies tracking, solving and checking through
:class:`Steps` (:meth:`pipeline.models.api.ReachabilityModel.solve_path`).
Shapes: X (T,9) poses; q (T,nq) rad.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.errors import PipelineError, one_line
from pipeline.kinematics.pose import validate_poses

REASONS = ("unreachable", "jump", "contact")
MERGE_RAD = 1e-3  # two branches closer than this (every joint) are one


@dataclass(frozen=True)
class PathResult:
    """``q`` (T,nq) rad, the joint path (zeros past a break); ``ok`` (T,) bool, True on the
    verified prefix it follows; ``fraction`` the share of waypoints followed; ``broken_at``
    the first waypoint not followed (None when the whole path is); ``reason`` one of
    :data:`REASONS` (None when whole); ``branches`` the start branches tried."""

    q: np.ndarray
    ok: np.ndarray
    fraction: float
    broken_at: int | None
    reason: str | None
    branches: int

    @property
    def followed(self) -> bool:
        """The whole path is followed."""
        return self.broken_at is None


@dataclass(frozen=True)
class Steps:
    """What the search needs of a model, each batched over rows:

    ``starts(t)``: verified diverse solutions (B,nq) at waypoint t (B may be 0);
    ``track(t, q)``: q (B,nq) -> (q' (B,nq), ok (B,)): warm-started refinement to waypoint
    t and its verification; ``near(t, q)``: the same by a full solve near q (repair);
    ``alone(t)``: whether the robot alone (no scene) has a verified solution at t;
    ``free(q)``: (M,nq) -> (M,) collision-free (for ``check_between``)."""

    starts: Callable[[int], np.ndarray]
    track: Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]]
    near: Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]]
    alone: Callable[[int], bool]
    free: Callable[[np.ndarray], np.ndarray]
    has_scene: bool


def follow(
    T: int,
    nq: int,
    steps: Steps,
    max_step: float,
    width: int,
    check_between: float | None = None,
    beam: int = 4,
) -> PathResult:
    """The search (module docstring) over T waypoints: up to ``width`` start branches,
    tracked ``beam`` at a time (the next ones only where all of a beam break: a followable
    path costs one beam), the longest prefix kept."""
    starts = _merge(steps.starts(0), width)
    if len(starts) == 0:
        return _broken(T, nq, [], 0, _why_none(steps, 0), 0)
    best = None
    for s in range(0, len(starts), beam):
        res = _beam(T, nq, starts[s : s + beam], steps, max_step, beam, check_between, len(starts))
        if res.followed:
            return res
        if best is None or res.fraction > best.fraction:
            best = res
    return best


def _beam(T, nq, q0, steps: Steps, max_step, width, check_between, branches) -> PathResult:
    """One beam of start branches q0 (B,nq) through the waypoints."""
    layers = [q0]  # each layer's live configurations
    parents = [np.full(len(q0), -1)]
    cost = np.zeros(len(q0))
    for t in range(1, T):
        q, par, c, reason = _advance(t, layers[-1], cost, steps, max_step, width)
        if reason is not None:
            prefix = _chain(layers, parents, int(np.argmin(cost)))
            return _broken(T, nq, prefix, t, reason, branches)
        layers.append(q)
        parents.append(par)
        cost = c
    path = _chain(layers, parents, int(np.argmin(cost)))
    if check_between is not None:
        t = _first_contact_between(path, steps.free, check_between)
        if t is not None:
            return _broken(T, nq, path[:t], t, "contact", branches)
    return PathResult(np.array(path), np.ones(T, bool), 1.0, None, None, branches)


def _advance(t, prev, cost, steps: Steps, max_step, width):
    """The live branches at waypoint t from those at t - 1: (q, parent index, cost, None),
    or (.., .., .., reason) where none goes on."""
    q, ok = steps.track(t, prev)
    ok &= _within(q, prev, max_step)
    if not ok.any():  # repair: the model's solutions near each branch, then fresh ones
        q, ok = steps.near(t, prev)
        ok &= _within(q, prev, max_step)
    par = np.arange(len(prev))
    if not ok.any():
        fresh = steps.starts(t)
        if len(fresh) == 0:
            return None, None, None, _why_none(steps, t)
        gap = np.abs(fresh[:, None] - prev[None]).max(-1)  # (F, B)
        reach = gap <= max_step
        if not reach.any():
            return None, None, None, "jump"
        q, ok = fresh, reach.any(1)
        par = np.where(reach, cost[None] + gap, np.inf).argmin(1)
    q, par = q[ok], par[ok]
    c = cost[par] + np.abs(q - prev[par]).sum(1)
    keep = _merge_index(q, c, width)
    return q[keep], par[keep], c[keep], None


def _within(q: np.ndarray, prev: np.ndarray, max_step: float) -> np.ndarray:
    return np.abs(q - prev).max(1) <= max_step


def _why_none(steps: Steps, t: int) -> str:
    """No verified solution at waypoint t: the scene's doing, or the robot's own."""
    return "contact" if steps.has_scene and steps.alone(t) else "unreachable"


def _merge(q: np.ndarray, width: int) -> np.ndarray:
    return q[_merge_index(q, np.zeros(len(q)), width)] if len(q) else q


def _merge_index(q: np.ndarray, cost: np.ndarray, width: int) -> np.ndarray:
    """Indices of the rows to keep: branches within :data:`MERGE_RAD` of a cheaper one
    merged into it, at most ``width``, cheapest first."""
    order = np.argsort(cost, kind="stable")
    kept: list[int] = []
    for i in order:
        if len(kept) >= width:
            break
        if not kept or np.abs(q[kept] - q[i]).max(1).min() > MERGE_RAD:
            kept.append(int(i))
    return np.array(kept, dtype=np.int64)


def _chain(layers, parents, j: int) -> list[np.ndarray]:
    """The configurations from the start to node j of the last layer."""
    out = []
    for t in range(len(layers) - 1, -1, -1):
        out.append(layers[t][j])
        j = int(parents[t][j])
    return out[::-1]


def _first_contact_between(path: list[np.ndarray], free, resolution: float) -> int | None:
    """The first waypoint t whose segment from t - 1, sampled every ``resolution`` rad (the
    largest joint's motion), holds a configuration in contact; None if none does."""
    for t in range(1, len(path)):
        a, b = path[t - 1], path[t]
        n = int(np.ceil(np.abs(b - a).max() / resolution))
        if n > 1:
            s = np.linspace(0, 1, n + 1)[1:-1, None]
            if not free(a + s * (b - a)).all():
                return t
    return None


def _broken(T, nq, prefix: list, t: int, reason: str, branches: int) -> PathResult:
    q = np.zeros((T, nq))
    ok = np.zeros(T, bool)
    if prefix:
        q[: len(prefix)] = np.array(prefix)
        ok[: len(prefix)] = True
    return PathResult(q, ok, len(prefix) / T, t, reason, branches)


def load_paths(path, what: str = "paths") -> np.ndarray:
    """Tool paths from a file: ``.npz`` (key ``poses`` or the only array: (T,4,4), (T,7),
    (T,9) or (P,T,...) for several paths) or ``.csv`` (one waypoint a row: x y z qx qy qz
    qw, ``#`` comments; several paths separated by a blank line are not read: one path).
    Returns (P,T,9) validated poses, T >= 2."""
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise PipelineError(f"{what} {p}: file not found")
    try:
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                keys = list(z.keys())
                if "poses" not in keys and len(keys) != 1:
                    raise PipelineError(
                        f"{what} {p}: expected the key 'poses' (found {', '.join(keys[:5])})"
                    )
                a = np.asarray(z["poses" if "poses" in keys else keys[0]])
        elif p.suffix == ".csv":
            a = np.loadtxt(p, delimiter=",", comments="#", ndmin=2)
        else:
            raise PipelineError(f"{what} {p}: expected a .npz or .csv file")
    except PipelineError:
        raise
    except Exception as e:  # numpy's own errors on a damaged file
        raise PipelineError(f"{what} {p}: unreadable ({one_line(e, 120)})") from None
    single = a.ndim == 2 or (a.ndim == 3 and a.shape[1:] == (4, 4))
    paths = [a] if single else list(a)
    out = [validate_poses(x, name=f"{what} {p.name}, path {i}") for i, x in enumerate(paths)]
    if not out or any(len(x) < 2 for x in out) or len({len(x) for x in out}) != 1:
        raise PipelineError(f"{what} {p}: each path needs 2 or more waypoints, all of one length")
    return np.stack(out)
