"""Base placement (inverse reachability): where should the robot stand for a set of task poses?

Given task poses in a world frame (grasps on a table, a shelf to stock), every candidate base
pose (x, y, z, yaw) on a floor grid is scored by the fraction of task poses the feasibility
classifier accepts from it: one batched scan of bases x tasks queries (Vahrenkamp et al.
2013 answer it with precomputed voxel maps; here each query is exact for its pose, with
orientation and self-collision). Ties are broken by the mean classifier margin (how far
inside the feasible region the tasks lie). The best candidates are then certified by
``solve()``: a placement is complete only if every task pose has a verified solution.

Frames: T_world_task (T,4,4); a base pose b = (x, y, z, yaw) is T_world_base = (Rz(yaw),
(x, y, z)); the model sees T_base_task = T_world_base^-1 T_world_task.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def base_grid(x_range, y_range, step: float, yaws: int, heights) -> np.ndarray:
    """Candidate bases (B,4) [x, y, z m, yaw rad]: the floor grid x yaw headings x heights,
    position-major (all yaws and heights of one position are consecutive)."""
    xs = np.arange(x_range[0], x_range[1] + step / 2, step)
    ys = np.arange(y_range[0], y_range[1] + step / 2, step)
    yaw = np.arange(yaws) * (2 * np.pi / yaws)
    g = np.stack(np.meshgrid(xs, ys, np.asarray(heights, float), yaw, indexing="ij"), -1)
    return g.reshape(-1, 4)


def base_transform(bases: np.ndarray) -> np.ndarray:
    """Bases (B,4) -> T_world_base (B,4,4)."""
    c, s = np.cos(bases[:, 3]), np.sin(bases[:, 3])
    T = np.zeros((len(bases), 4, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    T[:, :3, 3] = bases[:, :3]
    return T


def tasks_in_base(bases: np.ndarray, T_tasks: np.ndarray) -> np.ndarray:
    """Pose encodings (B*T, 9) of every task seen from every base, base-major."""
    from pipeline.kinematics.pose import encode

    c, s = np.cos(bases[:, 3]), np.sin(bases[:, 3])
    Rt = np.zeros((len(bases), 3, 3))  # Rz(-yaw) = Rz(yaw)^T
    Rt[:, 0, 0], Rt[:, 0, 1], Rt[:, 1, 0], Rt[:, 1, 1], Rt[:, 2, 2] = c, s, -s, c, 1.0
    R = np.einsum("bij,tjk->btik", Rt, T_tasks[:, :3, :3])
    p = np.einsum("bij,btj->bti", Rt, T_tasks[None, :, :3, 3] - bases[:, None, :3])
    return encode(R.reshape(-1, 3, 3), p.reshape(-1, 3))


def scan(
    classify: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    bases: np.ndarray,
    T_tasks: np.ndarray,
    threshold: float,
    batch: int = 1 << 16,
    on_progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per base (B,): the fraction of tasks ``classify`` ((K,9) -> (score, decision))
    accepts, and the mean margin ``clip(score - threshold, -5, 5)`` over the tasks (the
    tie-break). Batches of about ``batch`` queries: memory is bounded."""
    t = len(T_tasks)
    per = max(1, batch // t)
    frac, margin = np.zeros(len(bases)), np.zeros(len(bases))
    for s in range(0, len(bases), per):
        b = bases[s : s + per]
        score, ok = classify(tasks_in_base(b, T_tasks))
        frac[s : s + per] = ok.reshape(len(b), t).mean(1)
        m = np.clip(np.nan_to_num(score - threshold, neginf=-5.0), -5.0, 5.0)
        margin[s : s + per] = m.reshape(len(b), t).mean(1)
        if on_progress is not None:
            on_progress(len(b))
    return frac, margin


def rank(frac: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """Base indices, best first: by fraction feasible, then by mean margin."""
    return np.lexsort((-margin, -frac))


def distinct_positions(bases: np.ndarray, order: np.ndarray, k: int) -> np.ndarray:
    """The first k of ``order`` at distinct (x, y, z) positions: each position's best
    heading, so the certified candidates are k different places to stand."""
    seen, out = set(), []
    for i in order:
        key = tuple(np.round(bases[i, :3], 6))
        if key not in seen:
            seen.add(key)
            out.append(i)
            if len(out) == k:
                break
    return np.array(out, dtype=np.int64)


def demo_tasks() -> np.ndarray:
    """The DAG's demo task set (T,4,4) in a world frame: side and top grasps on two cans on
    a bench (top at z = 0.4 m, its near edge at x = 0.75 m), on its left (y < 0), and
    top-down placements onto a shelf on its right (the TCP at z = 0.65 m, 10 cm over its
    board, x = 0.95 m, y 0.15..0.45 m): 41 poses one base must reach
    (``conf/scene/place_workbench.yaml`` holds that bench, the shelf and a wall)."""
    from pipeline.grasps import Cylinder, generate_candidates

    can = Cylinder()
    grasps = generate_candidates(
        can, n_azimuth=8, heights=2, elevations_deg=(0.0, 30.0), top_rolls=4
    )
    # side and tilted grasps from the robot's side of the bench (approach towards +x), at the
    # upper level: at the lower one (3 cm up the can) the hand would touch the bench it
    # stands on, and from behind it would reach between the can and the wall
    side = grasps[
        (np.abs(grasps[:, 2, 2]) < 0.9)
        & (grasps[:, 2, 3] > can.height / 2)
        & (grasps[:, 0, 2] > 0.3)
    ]
    top = grasps[grasps[:, 2, 2] < -0.9]
    tasks = []
    for xy in ((0.95, -0.30), (1.05, -0.12)):  # two cans on the bench
        T_obj = np.eye(4)
        T_obj[:3, 3] = [*xy, 0.4]
        tasks += list(T_obj[None] @ np.concatenate([side, top]))
    down = np.diag([1.0, -1.0, -1.0])
    for y in np.linspace(0.15, 0.45, 7):  # the shelf: a row of top-down placements
        for yaw in (0.0, np.pi / 4, np.pi / 2):
            c, s = np.cos(yaw), np.sin(yaw)
            T = np.eye(4)
            T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ down
            T[:3, 3] = [0.95, y, 0.65]
            tasks.append(T)
    return np.stack(tasks)
