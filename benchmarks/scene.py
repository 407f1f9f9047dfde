"""feasible() and solve() in a scene, against the Panda's closed form with the same scene.

    python benchmarks/scene.py [--run runs/default] [--scene conf/scene/workbench.yaml]
        [--poses 1000] [--q7-step-deg 0.5] [--seed 0] [--out runs/default/scene_bench.json]

Poses around the scene (over the table, under and above the shelf: half from random
collision-free configurations whose hand lies there, half random orientations there) are
labelled by GeoFIK swept over q7 in ``--q7-step-deg`` steps, every branch, with solve()'s
checks (exact FK within the ik tolerances, joint limits, self-collision and contact with the
scene on the exact meshes). Then, in one run:

- the labels with the robot alone (the same sweep without the scene) and in the scene;
- ``feasible(x)`` (the robot alone) and ``feasible(x, scene=)`` against the scene labels:
  TPR, TNR, and the share of "yes" that are wrong;
- ``solve(x, k=1, scene=)``: the share of scene-feasible poses it finds, and every ``ok``
  checked again here (FK, limits, self-collision, scene contact by a separate checker);
- the cost of one pose (median, p90; feasible and infeasible poses apart), batched per pose,
  beside the closed form with the scene: its first solution on the feasible poses and the
  whole sweep it needs to say "no".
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


def sample_poses(robot, rng: np.random.Generator, n: int) -> np.ndarray:
    """n poses (n,9) with the hand over the table or about the shelf: half from random
    self-collision-free configurations (rejected until the TCP lies in the box), half
    random orientations at random positions in the box."""
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.pose import encode, random_rotations

    lo, hi = np.array([0.25, -0.6, 0.0]), np.array([0.95, 0.6, 0.8])
    chk = SelfCollisionChecker(robot, convex_hulls=False)
    fk: list[np.ndarray] = []
    while sum(len(a) for a in fk) < n // 2:
        q = robot.sample_q(rng, 20_000)
        x = robot.fk(q)
        inside = ((x[:, :3] >= lo) & (x[:, :3] <= hi)).all(1)
        q, x = q[inside], x[inside]
        fk.append(x[~chk.in_collision(q)])
    m = n - n // 2
    rand = encode(random_rotations(rng, m), rng.uniform(lo, hi, (m, 3)))
    return np.concatenate([np.concatenate(fk)[: n // 2], rand])


def oracle(robot, verifier, ik_cfg, q7_step_deg: float, x: np.ndarray):
    """GeoFIK swept over q7 (every branch, ``verifier``'s checks): per pose found, seconds,
    seconds to the first solution."""
    from pipeline.baselines.geofik import GeoFIK

    steps = int(np.ceil(np.degrees(robot.upper[6] - robot.lower[6]) / q7_step_deg)) + 1
    g = GeoFIK(robot, verifier, ik_cfg.pos_tol, ik_cfg.rot_tol, q7_steps=steps)
    res = g.solve(x, k=1)
    return res.found, res.seconds, res.first_seconds, steps


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--scene", default=str(ROOT / "conf" / "scene" / "workbench.yaml"))
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--q7-step-deg", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from pipeline.config import IKConfig
    from pipeline.models.api import ReachabilityModel
    from pipeline.scene import Scene
    from pipeline.solve import Verifier
    from pipeline.stages.evaluate.scene import ms, one_at_a_time, rates, unverified

    m = ReachabilityModel.load(args.run, device="cpu")
    robot, scene, ik = m.robot, Scene.load(args.scene), IKConfig(**m.config["ik"])
    x = sample_poses(robot, np.random.default_rng(args.seed), args.poses)
    verifier = Verifier(robot, threads=1)
    t0 = time.perf_counter()
    alone, *_ = oracle(robot, verifier, ik, args.q7_step_deg, x)
    truth, g_secs, g_first, steps = oracle(
        robot, verifier.with_scene(scene), ik, args.q7_step_deg, x
    )
    label_s = time.perf_counter() - t0
    print(
        f"labels: {len(x)} poses, GeoFIK {steps} q7 values each, {label_s:.0f} s; "
        f"feasible alone {alone.mean():.3f}, in the scene {truth.mean():.3f}",
        flush=True,
    )

    m.feasible(x[:1], scene=scene)  # the scene's checkers are built once, here
    t = time.perf_counter()
    yes = m.feasible(x, scene=scene)
    batched = (time.perf_counter() - t) / len(x)
    plain = m.feasible(x)
    sol = m.solve(x, k=1, scene=scene)
    ok = sol.ok[:, 0]
    one = one_at_a_time(lambda p: m.feasible(p, scene=scene), x)
    res = {
        "poses": len(x),
        "scene": args.scene,
        "q7_steps": steps,
        "feasible_alone": float(alone.mean()),
        "feasible_in_scene": float(truth.mean()),
        "blocked_by_scene_only": float((alone & ~truth).mean()),
        "feasible_without_scene_vs_scene_labels": rates(plain, truth),
        "feasible_without_scene_vs_robot_labels": rates(plain, alone),
        "feasible_scene": rates(yes, truth),
        "solve_k1_scene_found": float(ok[truth].mean()) if truth.any() else float("nan"),
        "solve_k1_scene_ok_failing_a_check": unverified(robot, scene, ik, sol.q[ok, 0], x[ok]),
        "feasible_scene_one_pose": {
            "all": ms(one),
            "scene_feasible": ms(one[truth]),
            "scene_infeasible": ms(one[~truth]),
        },
        "feasible_scene_batched_ms_per_pose": batched * 1e3,
        "geofik_scene": {
            "first_solution_feasible": ms(g_first[truth]),
            "sweep_infeasible": ms(g_secs[~truth]),
        },
        "label_seconds": label_s,
    }
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
