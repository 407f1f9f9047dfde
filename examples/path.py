"""Can the arm follow this tool path? A seam across the workbench, then one into its wall.

    python examples/path.py [runs/default]

Needs a trained run (``dvc repro`` or ``pipeline train``).
"""

import sys

import numpy as np

from pipeline import ReachabilityModel, Scene
from pipeline.kinematics.pose import pose_from_quat

BENCH = "conf/scene/workbench.yaml"


def seam(start, end, n: int = 60) -> np.ndarray:
    """(n, 9) waypoints on a straight line, the tool pointing down (quaternion x y z w)."""
    return pose_from_quat(np.linspace(start, end, n), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))


def main(run: str = "runs/default") -> None:
    m = ReachabilityModel.load(run, device="cpu")
    scene = Scene.load(BENCH)
    for name, X in (
        ("across the table", seam([0.40, -0.15, 0.04], [0.70, 0.15, 0.04])),
        ("into the wall", seam([0.40, -0.15, 0.08], [1.20, 0.20, 0.08])),
    ):
        res = m.solve_path(X, scene=scene, max_step=0.25)
        if res.followed:
            step = np.abs(np.diff(res.q, axis=0)).max()
            print(f"{name}: followed, {len(X)} waypoints, largest joint step {step:.3f} rad")
        else:
            print(
                f"{name}: {res.fraction:.0%} followed, breaks at waypoint {res.broken_at} ({res.reason})"
            )
    q_now = res.q[0]  # IK from the current state: the solution on its branch comes first
    sol = m.solve(X[1:2], k=1, near=q_now)
    print(
        f"near q_now: {np.abs(sol.q[0, 0] - q_now).max():.3f} rad away, verified {bool(sol.ok[0, 0])}"
    )


if __name__ == "__main__":
    main(*sys.argv[1:2])
