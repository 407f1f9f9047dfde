"""k verified joint solutions for a few end-effector poses, and how to choose among them.

    python examples/solve.py [runs/default]

Needs a trained run (``dvc repro`` or ``pipeline train``).
"""

import sys

import numpy as np

from pipeline import ReachabilityModel
from pipeline.kinematics.pose import pose_from_quat


def main(run: str = "runs/default") -> None:
    m = ReachabilityModel.load(run, device="cpu")
    # three grasp-like targets in front of the Panda: gripper pointing down, then tilted
    pos = np.array([[0.5, 0.0, 0.3], [0.4, 0.3, 0.5], [0.6, -0.2, 0.2]])  # m, base frame
    quat = np.array([[1.0, 0.0, 0.0, 0.0], [0.924, 0.383, 0.0, 0.0], [0.966, 0.0, 0.259, 0.0]])
    x = pose_from_quat(pos, quat)  # (3, 9): position and two rotation columns
    sol = m.solve(x, k=8)
    lo, hi = m.robot.lower, m.robot.upper
    for i in range(len(x)):
        ok = sol.ok[i]
        print(f"pose {i}: feasible {bool(sol.feasible[i])}, {int(ok.sum())} verified solutions")
        if not ok.any():
            continue
        q = sol.q[i][ok]
        margin = np.minimum(q - lo, hi - q).min(axis=1)  # rad to the nearest joint limit
        j = int(margin.argmax())
        print(f"  best (smallest error): {np.round(q[0], 2)}")
        print(f"  farthest from limits ({margin[j]:.2f} rad): {np.round(q[j], 2)}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
