"""Reachable here, in this scene: the workbench's table, shelf and wall are part of the query.

    python examples/scene.py [runs/default] [conf/scene/workbench.yaml]

Needs a trained run (``dvc repro`` or ``pipeline train``).
"""

import sys
from pathlib import Path

import numpy as np

from pipeline import ReachabilityModel, Scene
from pipeline.kinematics.pose import pose_from_quat

BENCH = Path(__file__).resolve().parent.parent / "conf" / "scene" / "workbench.yaml"


def main(run: str = "runs/default", scene_file: str = str(BENCH)) -> None:
    m = ReachabilityModel.load(run, device="cpu")
    scene = Scene.load(scene_file)
    # gripper pointing down: over the table, under the shelf, inside the table top
    pos = np.array([[0.45, -0.1, 0.15], [0.6, 0.3, 0.25], [0.6, 0.0, -0.02]])  # m, base frame
    x = pose_from_quat(pos, np.tile([0.0, 1.0, 0.0, 0.0], (3, 1)))  # (3, 9); quaternion x y z w
    alone, here = m.feasible(x), m.feasible(x, scene=scene)
    sol = m.solve(x, k=1, scene=scene)  # the certificate of each "yes"
    for i in range(len(x)):
        print(f"pose {i} at {pos[i]}: robot alone {bool(alone[i])}, in the scene {bool(here[i])}")
        if sol.ok[i, 0]:
            print(f"  touches nothing at q = {np.round(sol.q[i, 0], 2)}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
