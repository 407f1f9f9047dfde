"""Reachable in a sensed scene, and after the scene changes.

    python examples/sensed_scene.py [runs/default]

A depth camera above the workbench sees the table top (here: a synthetic depth image of a
plane 1.1 m below the camera, with holes and noise); the cloud becomes an octree at 1 cm.
Then a box is added, moved and removed: each is a new Scene, and its queries reuse what did
not change. Needs a trained run (``dvc repro`` or ``pipeline train``).
"""

import sys

import numpy as np

from pipeline import ReachabilityModel, Scene
from pipeline.kinematics.pose import pose_from_quat


def depth_of_a_table(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth (480, 640) uint16 mm, K (3,3), T_base_camera (4,4)): a camera 1.1 m above
    the table top (z = 0), looking down, its optical z axis along the base's -z."""
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    depth = rng.normal(1100.0, 1.5, (480, 640))
    depth[rng.random(depth.shape) < 0.02] = 0  # 2% of pixels without a return
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]  # x right = -y, y down = -x, z forward = -z
    T[:3, 3] = [0.6, 0.0, 1.1]
    return depth.astype(np.uint16), K, T


def main(run: str = "runs/default") -> None:
    m = ReachabilityModel.load(run, device="cpu")
    depth, K, T_base_camera = depth_of_a_table(np.random.default_rng(0))
    table = Scene.depth("table", depth, K, T_base_camera, resolution=0.01, max_range=2.0)
    scene = Scene([table])
    print(f"cloud: {len(table.points):,} points ({table.notes or 'nothing dropped'})")
    down = np.tile([0.0, 1.0, 0.0, 0.0], (3, 1))  # gripper pointing down (quaternion x y z w)
    x = pose_from_quat(np.array([[0.5, -0.1, 0.12], [0.6, 0.2, 0.2], [0.55, 0.0, -0.01]]), down)
    print("over the table, over the table, in it:", m.feasible(x, scene=scene))
    box = Scene.box("box", [0.1, 0.1, 0.3], [0.5, -0.1, 0.15])
    scene = scene.add(box)  # a new Scene; the cloud's octree is reused
    print("a box at the first pose:            ", m.feasible(x, scene=scene))
    scene = scene.move("box", [0.7, 0.35, 0.15])  # moved: the pools are reused, not rebuilt
    print("the box moved away:                 ", m.feasible(x, scene=scene))
    print("the box removed:                    ", m.feasible(x, scene=scene.remove("box")))


if __name__ == "__main__":
    main(*sys.argv[1:2])
