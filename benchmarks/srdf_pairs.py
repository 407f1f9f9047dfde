"""Is disabling the "never in collision" pairs worth it? For each robot, the computed
SRDF's self-collision checks (hulls, as babble runs them) with the "never" pairs disabled
against the same checks with them enabled again, on fresh configurations the computation
did not see: time per configuration, the ratio, and the collisions the disabled pairs miss.

    python benchmarks/srdf_pairs.py [--robots tiago kinova] [--n 20000]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from pipeline.compose import compose
from pipeline.kinematics.collision import SelfCollisionChecker
from pipeline.kinematics.robot import load_robot


def _timed(chk: SelfCollisionChecker, q: np.ndarray) -> tuple[np.ndarray, float]:
    t = time.perf_counter()
    hit = chk.in_collision(q)
    return hit, (time.perf_counter() - t) / len(q)


def measure(robot_name: str, n: int, seed: int) -> dict:
    import pinocchio as pin

    robot = load_robot(compose([f"robot={robot_name}"]).robot)
    if robot.srdf_text is None or 'reason="Never"' not in robot.srdf_text:
        return {"robot": robot_name, "note": "its SRDF is given, not computed"}
    q = robot.sample_q(np.random.default_rng(seed), n)
    fast = SelfCollisionChecker(robot, convex_hulls=True)
    robot.collision_model.addAllCollisionPairs()
    kept = "\n".join(r for r in robot.srdf_text.splitlines() if 'reason="Never"' not in r)
    pin.removeCollisionPairsFromXML(robot.pin_model, robot.collision_model, kept, False)
    full = SelfCollisionChecker(robot, convex_hulls=True)
    (a, ta), (b, tb) = _timed(full, q), _timed(fast, q)
    return {
        "robot": robot_name,
        "pairs_checked": [full.n_pairs, fast.n_pairs],
        "us_per_config": [ta * 1e6, tb * 1e6],
        "speedup": ta / tb,
        "collisions": int(a.sum()),
        "missed": int((a & ~b).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["tiago", "kinova"])
    ap.add_argument("--n", type=int, default=20_000, help="fresh configurations per robot")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    for name in args.robots:
        r = measure(name, args.n, args.seed)
        if "note" in r:
            print(f"{name}: {r['note']}")
            continue
        print(
            f"{name}: pair geometries checked {r['pairs_checked'][0]} -> {r['pairs_checked'][1]}; "
            f"{r['us_per_config'][0]:.0f} -> {r['us_per_config'][1]:.0f} us per configuration "
            f"({r['speedup']:.2f}x); collisions missed {r['missed']} of {r['collisions']:,} in "
            f"{args.n:,} fresh configurations"
        )
        print(json.dumps(r))


if __name__ == "__main__":
    main()
