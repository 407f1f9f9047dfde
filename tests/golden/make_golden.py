"""Make tests/golden/panda_fk_dh.npz: Panda end-effector poses from Franka's published
modified (Craig) DH parameters, computed here with plain numpy, independently of the URDF
and of pinocchio. Run once from the repository root:

    python tests/golden/make_golden.py

Source of the table: Franka Control Interface documentation, "Robot and interface
specifications" -> "Denavit-Hartenberg parameters" (a, d, alpha per joint, flange d=0.107).
The TCP of the Franka Hand sits 0.1034 m beyond the flange, rotated -pi/4 about z.
"""

from pathlib import Path

import numpy as np

# a (m), d (m), alpha (rad) for joints 1..7, then the flange (theta = 0)
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
    (0.0, 0.107, 0.0),
]
HAND_TCP_Z = 0.1034
HAND_YAW = -np.pi / 4


def craig(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0, 0, 0, 1],
        ]
    )


def fk(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for i, (a, d, alpha) in enumerate(DH):
        T = T @ craig(a, d, alpha, q[i] if i < 7 else 0.0)
    c, s = np.cos(HAND_YAW), np.sin(HAND_YAW)
    hand = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, HAND_TCP_Z], [0, 0, 0, 1]])
    T = T @ hand
    return np.concatenate([T[:3, 3], T[:3, 0], T[:3, 1]])


def main() -> None:
    rng = np.random.default_rng(20261213)
    lower = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    upper = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    q = rng.uniform(lower, upper, size=(64, 7))
    q[0] = [0, -np.pi / 4, 0, -3 * np.pi / 4, 0, np.pi / 2, np.pi / 4]  # "ready" pose
    x = np.stack([fk(qi) for qi in q])
    out = Path(__file__).with_name("panda_fk_dh.npz")
    np.savez(out, q=q, x=x)
    print(f"wrote {out} ({len(q)} configurations)")


if __name__ == "__main__":
    main()
