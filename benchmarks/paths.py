"""solve_path() beside a TRAC-IK tracker, on tool paths followable by construction and on
paths that leave the reachable set, with and without the workbench.

    python benchmarks/paths.py [--run runs/default] [--paths 200] [--leaving 100]
        [--scene-paths 50] [--waypoints 60] [--max-step 0.25] [--seed 0] [--out FILE]

- followable: the FK of a joint-space segment 0.6-1.4 rad long (a random start and
  direction), every waypoint within the limits and free of self-collision;
- leaving: a straight line outward from the TCP of a random free configuration (1.2 m along
  the horizontal direction away from the base), orientation fixed;
- in the scene: followable paths whose TCP starts above the workbench's table, under its
  shelf, every waypoint free of the scene too.

The tracker is MoveIt's way: TRAC-IK (solve type Distance, 5 ms) seeded by the previous
waypoint's answer (the first from a random seed), each answer verified like ours (FK within
the IK tolerances, limits, exact-mesh self-collision, the scene), a jump over
``--max-step`` ends it. Every waypoint solve_path returns is checked again here by checkers
built here. Printed: paths followed fully, the mean fraction, unverified waypoints, the
largest step, time per path; and solve(x, near=q) on consecutive waypoints.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def followable(
    robot, rng, n: int, T: int, free, start_ok=None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """n (q (T,nq), X (T,9)) joint segments 0.6-1.4 rad long whose every waypoint is within
    the limits and ``free`` (M,nq) -> (M,); ``start_ok`` (1,9) -> bool filters the start."""
    out = []
    while len(out) < n:
        a = robot.sample_q(rng, 1)[0]
        if start_ok is not None and not start_ok(robot.fk(a[None])):
            continue
        d = rng.normal(size=robot.nq)
        q = a + np.linspace(0, rng.uniform(0.6, 1.4), T)[:, None] * (d / np.linalg.norm(d))
        if robot.within_limits(q).all() and free(q).all():
            out.append((q, robot.fk(q)))
    return out


def leaving(robot, rng, n: int, T: int, free) -> list[np.ndarray]:
    """n straight lines (T,9) outward from a free configuration's TCP, 1.2 m long."""
    out = []
    while len(out) < n:
        q = robot.sample_q(rng, 1)
        if not free(q)[0]:
            continue
        x = robot.fk(q)[0]
        d = np.array([x[0], x[1], 0.0])
        if np.linalg.norm(d) < 0.1:
            continue
        X = np.repeat(x[None], T, 0)
        X[:, :3] += np.linspace(0, 1.2, T)[:, None] * d / np.linalg.norm(d)
        out.append(X)
    return out


class Tracker:
    """TRAC-IK (Distance) seeded by the previous answer, each answer verified."""

    def __init__(self, robot, verifier, ik, timeout: float = 0.005, seed: int = 0):
        import pytracik

        from pipeline.baselines.tracik import urdf_root_link

        text = robot.urdf_path.read_text()
        self.pt, self.robot, self.verifier, self.ik = pytracik, robot, verifier, ik
        self.solver = pytracik.TRAC_IK(
            urdf_root_link(text),
            robot.cfg.ee_frame,
            text,
            timeout,
            1e-5,
            pytracik.SolveType.Distance,
        )
        pytracik.set_joint_limits(self.solver, robot.lower.tolist(), robot.upper.tolist())
        self.rng = np.random.default_rng(seed)

    def follow(self, X: np.ndarray, max_step: float) -> tuple[np.ndarray, float]:
        """(q of the followed prefix (t,nq), fraction followed)."""
        from pipeline import metrics
        from pipeline.kinematics.pose import decode, matrix_to_quat

        R, p = decode(X)
        quat = matrix_to_quat(R)
        seed = self.robot.sample_q(self.rng, 1)[0]
        qs = []
        for t in range(len(X)):
            r = self.pt.ik(self.solver, seed, *p[t], *quat[t])
            q = np.asarray(r[1:])
            if r[0] < 0 or not self.robot.within_limits(q[None], tol=1e-6)[0]:
                break
            pe, re = metrics.pose_errors(self.robot, q[None], X[t : t + 1])
            if (
                pe[0] > self.ik.pos_tol
                or re[0] > self.ik.rot_tol
                or not self.verifier.collision_free(q[None])[0]
            ):
                break
            if qs and np.abs(q - qs[-1]).max() > max_step:
                break
            qs.append(q)
            seed = q
        return np.array(qs), len(qs) / len(X)


def checked(robot, scene, ik, res, X, max_step) -> tuple[int, float]:
    """(waypoints of res.q[res.ok] failing a check, the largest joint step on the prefix)."""
    from pipeline.stages.evaluate.scene import unverified

    q = res.q[res.ok]
    if scene is None:
        from pipeline import metrics
        from pipeline.kinematics.collision import SelfCollisionChecker

        pe, re = metrics.pose_errors(robot, q, X[res.ok]) if len(q) else (np.zeros(0), np.zeros(0))
        bad = int(
            ((pe > ik.pos_tol + 1e-9) | (re > ik.rot_tol + 1e-9) | ~robot.within_limits(q)).sum()
        )
        bad += (
            int(SelfCollisionChecker(robot, convex_hulls=False).in_collision(q).sum())
            if len(q)
            else 0
        )
    else:
        bad = unverified(robot, scene, ik, q, X[res.ok])
    step = float(np.abs(np.diff(q, axis=0)).max()) if len(q) > 1 else 0.0
    return bad, step


def compare(m, tracker, paths, scene, ik, max_step) -> dict:
    ours, theirs = (
        {"full": 0, "fraction": [], "ms": [], "unverified": 0, "max_step": 0.0},
        {"full": 0, "fraction": [], "ms": []},
    )
    for X in paths:
        t = time.perf_counter()
        res = m.solve_path(X, scene=scene, max_step=max_step)
        ours["ms"].append((time.perf_counter() - t) * 1e3)
        ours["full"] += res.followed
        ours["fraction"].append(res.fraction)
        bad, step = checked(m.robot, scene, ik, res, X, max_step)
        ours["unverified"] += bad
        ours["max_step"] = max(ours["max_step"], step)
        t = time.perf_counter()
        _, frac = tracker.follow(X, max_step)
        theirs["ms"].append((time.perf_counter() - t) * 1e3)
        theirs["full"] += frac == 1.0
        theirs["fraction"].append(frac)
    out = {}
    for name, d in (("solve_path", ours), ("tracik_tracker", theirs)):
        out[name] = {
            "followed_fully": d["full"] / len(paths),
            "mean_fraction": float(np.mean(d["fraction"])),
            "ms_per_path_median": float(np.median(d["ms"])),
            "ms_per_path_p90": float(np.percentile(d["ms"], 90)),
        }
    out["solve_path"].update(
        unverified_waypoints=ours["unverified"], largest_step_rad=ours["max_step"]
    )
    out["paths"] = len(paths)
    return out


def near_first(m, cases, max_step) -> dict:
    """solve(X[t+1], k=1, near=q[t]) on consecutive waypoints: the share whose first
    solution is within max_step of q[t] (and verified); its time per call beside
    solve(X[t+1], k=1) on the same pose, the two alternated."""
    within, near_s, plain_s = [], [], []
    for q, X in cases:
        for t in range(0, len(X) - 1, 6):
            x = X[t + 1 : t + 2]
            s = time.perf_counter()
            sol = m.solve(x, k=1, near=q[t])
            near_s.append(time.perf_counter() - s)
            s = time.perf_counter()
            m.solve(x, k=1)
            plain_s.append(time.perf_counter() - s)
            within.append(bool(sol.ok[0, 0]) and np.abs(sol.q[0, 0] - q[t]).max() <= max_step)
    return {
        "within_max_step": float(np.mean(within)),
        "calls": len(within),
        "near_ms_median": float(np.median(near_s) * 1e3),
        "solve_k1_same_poses_ms_median": float(np.median(plain_s) * 1e3),
        "near_over_solve_k1": float(np.median(near_s) / np.median(plain_s)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--paths", type=int, default=200)
    ap.add_argument("--leaving", type=int, default=100)
    ap.add_argument("--scene-paths", type=int, default=50)
    ap.add_argument("--waypoints", type=int, default=60)
    ap.add_argument("--max-step", type=float, default=0.25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()

    from pipeline.config import IKConfig
    from pipeline.models.api import ReachabilityModel
    from pipeline.scene import Scene
    from pipeline.solve import Verifier

    m = ReachabilityModel.load(a.run, device="cpu")
    robot, ik, rng = m.robot, IKConfig(**m.config["ik"]), np.random.default_rng(a.seed)
    alone = Verifier(robot)
    scene = Scene.load(ROOT / "conf" / "scene" / "workbench.yaml")
    there = alone.with_scene(scene)
    cases = followable(robot, rng, a.paths, a.waypoints, alone.collision_free)
    away = leaving(robot, rng, a.leaving, a.waypoints, alone.collision_free)

    def under_shelf(x):  # TCP above the table, under the shelf board (z 0.44 m)
        p = x[0, :3]
        return 0.45 <= p[0] <= 0.85 and 0.05 <= p[1] <= 0.65 and 0.03 <= p[2] <= 0.40

    in_scene = followable(robot, rng, a.scene_paths, a.waypoints, there.collision_free, under_shelf)
    m.solve_path(cases[0][1])  # warm
    res = {
        "followable": compare(
            m, Tracker(robot, alone, ik, seed=a.seed), [X for _, X in cases], None, ik, a.max_step
        ),
        "leaving": compare(m, Tracker(robot, alone, ik, seed=a.seed), away, None, ik, a.max_step),
        "followable_in_workbench": compare(
            m,
            Tracker(robot, there, ik, seed=a.seed),
            [X for _, X in in_scene],
            scene,
            ik,
            a.max_step,
        ),
        "near": near_first(m, cases, a.max_step),
        "max_step": a.max_step,
        "waypoints": a.waypoints,
    }
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
