"""TRAC-IK (``pytracik``, the ``[baselines]`` extra) as a feasibility and IK baseline.

Its URDF parser reads zero joint limits from example-robot-data's Panda, so the limits
are set explicitly from our robot model; it does not check self-collision, so every
answer is verified here: FK (our chain) within the IK tolerances, within limits, and
collision-free on the exact meshes (coal). A pose counts as feasible when one of up to
``tries`` calls (each from a random seed, ``timeout`` seconds) returns a verified solution.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from pipeline.errors import PipelineError


def available() -> bool:
    """True when ``pytracik`` imports."""
    try:
        import pytracik  # noqa: F401
    except ImportError:
        return False
    return True


def urdf_root_link(urdf_text: str) -> str:
    """The URDF's root link: the one link that is no joint's child."""
    root = ET.fromstring(urdf_text)
    links = [e.get("name") for e in root.findall("link")]
    children = {
        j.find("child").get("link") for j in root.findall("joint") if j.find("child") is not None
    }
    roots = [n for n in links if n not in children]
    if len(roots) != 1:
        raise PipelineError(f"URDF has {len(roots)} root links, expected one")
    return str(roots[0])


@dataclass(frozen=True)
class TracIKResult:
    """Per pose: ``found`` (N,) bool (a verified solution), ``q`` (N,nq) (NaN where not
    found), ``seconds`` (N,) wall time spent on the pose."""

    found: np.ndarray
    q: np.ndarray
    seconds: np.ndarray


class TracIK:
    """One TRAC-IK solver for ``robot`` (a :class:`~pipeline.kinematics.robot.Robot`)."""

    def __init__(
        self,
        robot,
        checker,
        pos_tol: float,
        rot_tol: float,
        timeout: float = 0.005,
        tries: int = 3,
        seed: int = 0,
    ):
        try:
            import pytracik
        except ImportError:
            raise PipelineError(
                "TRAC-IK baseline needs pytracik: pip install -e '.[baselines]'"
            ) from None
        self._pt = pytracik
        text = robot.urdf_path.read_text()
        self.solver = pytracik.TRAC_IK(
            urdf_root_link(text), robot.cfg.ee_frame, text, timeout, 1e-5, pytracik.SolveType.Speed
        )
        n = pytracik.get_num_joints(self.solver)
        if n != robot.nq:
            raise PipelineError(f"TRAC-IK sees {n} joints on the chain, the robot has {robot.nq}")
        pytracik.set_joint_limits(self.solver, robot.lower.tolist(), robot.upper.tolist())
        self.robot, self.checker = robot, checker
        self.pos_tol, self.rot_tol, self.tries = pos_tol, rot_tol, tries
        self.rng = np.random.default_rng(seed)

    def _verified(self, q: np.ndarray, R: np.ndarray, p: np.ndarray) -> bool:
        from pipeline.metrics import rotation_angle

        if not self.robot.within_limits(q[None], tol=1e-6)[0]:
            return False
        x = self.robot.fk(q[None])
        from pipeline.kinematics.pose import decode

        Rq, pq = decode(x)
        if (
            np.linalg.norm(pq[0] - p) > self.pos_tol
            or rotation_angle(Rq, R[None])[0] > self.rot_tol
        ):
            return False
        return not bool(self.checker.in_collision(q[None])[0])

    def solve(self, x: np.ndarray) -> TracIKResult:
        """Solve poses x (N,9) one by one (TRAC-IK has no batch call)."""
        from pipeline.kinematics.pose import decode, matrix_to_quat

        R, p = decode(x)
        quat = matrix_to_quat(R)  # scalar-last (x, y, z, w)
        n = len(x)
        found = np.zeros(n, bool)
        q = np.full((n, self.robot.nq), np.nan)
        secs = np.zeros(n)
        for i in range(n):
            t = time.perf_counter()
            for _ in range(self.tries):
                seed = self.robot.sample_q(self.rng, 1)[0]
                r = self._pt.ik(self.solver, seed, *p[i], *quat[i])
                if r[0] >= 0 and self._verified(np.asarray(r[1:]), R[i], p[i]):
                    found[i], q[i] = True, r[1:]
                    break
            secs[i] = time.perf_counter() - t
        return TracIKResult(found, q, secs)
