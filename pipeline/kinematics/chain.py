"""Batched, differentiable forward kinematics of a serial chain, in torch.

The chain is extracted once from the pinocchio model (:mod:`pipeline.kinematics.robot`)
and then evaluated on whole batches, on CPU or CUDA, in float32 (training losses through
the exact kinematics) or float64 (IK, babbling). Tested against pinocchio's own FK and
Jacobian, and the Jacobian against finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

REVOLUTE, PRISMATIC = 0, 1


class ReachBound(NamedTuple):
    """Where a reachable pose's wrist point can be: within ``radius`` m of the segment
    ``origin + t * axis``, t in ``travel`` (a capsule), or of ``origin`` (a ball) when joint 1
    is revolute (``axis`` zeros, ``travel`` (0, 0)).

    ``origin`` (3,) m, in the base frame: joint 1's origin, or for a prismatic joint 1,
    joint 2's origin at zero travel (:meth:`Chain.reach_bound`); ``wrist_in_ee``
    (3,) m: the last joint's origin in the end-effector frame (constant); ``axis`` (3,): a
    prismatic joint 1's unit axis in the base frame (a torso lift); ``travel`` (lower,
    upper) m: its range.
    """

    origin: np.ndarray
    wrist_in_ee: np.ndarray
    radius: float
    axis: np.ndarray
    travel: tuple[float, float]

    @property
    def ball_radius(self) -> float:
        """m: the radius of the ball about ``origin`` that holds the capsule."""
        return self.radius + max(abs(self.travel[0]), abs(self.travel[1]))


@dataclass(frozen=True)
class Chain:
    """A serial chain from the base to the end-effector frame.

    For joint i (in order from the base): the joint frame's placement in its parent joint's
    frame ``place_R[i]`` (3,3), ``place_p[i]`` (3,) m; its unit axis ``axis[i]`` (3,) in its
    own frame; its ``kind[i]`` (REVOLUTE or PRISMATIC). The end-effector frame's placement in
    the last joint frame is ``ee_R`` (3,3), ``ee_p`` (3,) m. ``stroke[i]`` is a prismatic
    joint's largest travel max(|lower|, |upper|) m (0 for a revolute one), for the reach bound.
    """

    place_R: np.ndarray
    place_p: np.ndarray
    axis: np.ndarray
    kind: np.ndarray
    ee_R: np.ndarray
    ee_p: np.ndarray
    stroke: np.ndarray | None = None  # (nj,) m: a prismatic joint's largest |travel|, else 0
    lift: tuple[float, float] | None = None  # m: a prismatic joint 1's (lower, upper)

    @property
    def n_joints(self) -> int:
        return int(self.axis.shape[0])

    def reach_bound(self) -> ReachBound:
        """Geometric reach bound used to prune poses without IK (a proof).

        The wrist point ``p + R @ wrist_in_ee`` of any reachable pose (R, p) lies within the
        sum of the distances between consecutive joint origins after joint k of joint k's
        origin (the triangle inequality), plus each later prismatic joint's stroke (its
        largest travel, ``stroke``). For a revolute joint 1, k = 1: its origin is fixed, and
        the bound is a ball. For a prismatic joint 1 with its range known (``lift``, a torso
        lift), k = 2: joint 2's origin moves along a segment as the lift travels, and the
        bound is a capsule about it, narrower by joint 2's offset and not widened by the
        stroke. Without the range, joint 1's stroke joins the radius (a ball).
        """
        prismatic = self.kind != REVOLUTE
        if self.stroke is None and prismatic.any():
            raise ValueError("reach bound: a chain with prismatic joints needs their stroke")
        strokes = np.zeros(self.n_joints) if self.stroke is None else np.asarray(self.stroke)
        # last joint frame's origin in the EE frame: inverse of (ee_R, ee_p) applied to 0
        wrist_in_ee = -self.ee_R.T @ self.ee_p
        offsets = np.linalg.norm(self.place_p, axis=1)
        if prismatic[0] and self.lift is not None and self.n_joints > 1:
            # a prismatic joint turns nothing: joint 2's origin is joint 1's, moved along
            # joint 1's axis, plus joint 2's placement, both in joint 1's (fixed) frame
            origin = self.place_p[0] + self.place_R[0] @ self.place_p[1]
            axis = self.place_R[0] @ self.axis[0]
            radius = float(offsets[2:].sum() + strokes[1:].sum())
            travel = (float(self.lift[0]), float(self.lift[1]))
            return ReachBound(origin, wrist_in_ee, radius, axis, travel)
        radius = float(offsets[1:].sum() + strokes.sum())
        return ReachBound(self.place_p[0].copy(), wrist_in_ee, radius, np.zeros(3), (0.0, 0.0))


class TorchChain:
    """Chain parameters as tensors on one device/dtype; call :meth:`fk` / :meth:`fk_jacobian`."""

    def __init__(self, chain: Chain, device: str | torch.device = "cpu", dtype=torch.float64):
        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype, device=device)

        self.chain = chain
        self.place_R = t(chain.place_R)
        self.place_p = t(chain.place_p)
        self.axis = t(chain.axis)
        self.kind = [int(k) for k in chain.kind]
        self.ee_R = t(chain.ee_R)
        self.ee_p = t(chain.ee_p)
        # Skew matrices of the axes and their squares, for Rodrigues' formula.
        K = torch.zeros(chain.n_joints, 3, 3, dtype=dtype, device=device)
        a = self.axis
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        self.K = K
        self.K2 = K @ K
        self.dtype = dtype
        self.device = torch.device(device)

    def to(self, device: str | torch.device, dtype=None) -> TorchChain:
        return TorchChain(self.chain, device=device, dtype=dtype or self.dtype)

    def _frames(self, q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """World rotations and origins of every joint frame after its motion: lists of
        (N,3,3) and (N,3)."""
        n = q.shape[0]
        R = torch.eye(3, dtype=q.dtype, device=q.device).expand(n, 3, 3)
        p = torch.zeros(n, 3, dtype=q.dtype, device=q.device)
        Rs, ps = [], []
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        for i, kind in enumerate(self.kind):
            p = p + torch.einsum("nij,j->ni", R, self.place_p[i])
            R = R @ self.place_R[i]
            qi = q[:, i]
            if kind == REVOLUTE:
                s, c = torch.sin(qi)[:, None, None], torch.cos(qi)[:, None, None]
                Rot = eye + s * self.K[i] + (1 - c) * self.K2[i]
                Rs.append(R)  # the axis is the same before and after the joint rotation
                ps.append(p)
                R = R @ Rot
            else:
                Rs.append(R)
                p = p + torch.einsum("nij,j->ni", R, self.axis[i]) * qi[:, None]
                ps.append(p)
        Rs.append(R)
        return Rs, ps

    def fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint angles q (N,nq) -> end-effector rotation (N,3,3) and position (N,3) m."""
        Rs, ps = self._frames(q)
        return _ee(self, Rs[-1], ps[-1])

    def fk_pose(self, q: torch.Tensor) -> torch.Tensor:
        """Joint angles q (N,nq) -> pose encoding x (N,9)."""
        R, p = self.fk(q)
        return torch.cat([p, R[:, :, 0], R[:, :, 1]], dim=1)

    def joint_positions(self, q: torch.Tensor) -> torch.Tensor:
        """q (N,nq) -> (N, nq + 2, 3) m: the base origin, every joint origin, the end effector."""
        Rs, ps = self._frames(q)
        _, p = _ee(self, Rs[-1], ps[-1])
        return torch.stack([torch.zeros_like(p), *ps, p], dim=1)

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """q (N,nq) -> (R (N,3,3), p (N,3), J (N,6,nq)).

        J is the frame Jacobian in pinocchio's LOCAL_WORLD_ALIGNED convention: rows
        [linear velocity of the EE origin; angular velocity], both in base axes.
        """
        Rs, ps = self._frames(q)
        R, p = _ee(self, Rs[-1], ps[-1])
        cols = []
        for i, kind in enumerate(self.kind):
            a = torch.einsum("nij,j->ni", Rs[i], self.axis[i])
            if kind == REVOLUTE:
                cols.append(torch.cat([torch.linalg.cross(a, p - ps[i]), a], dim=1))
            else:
                cols.append(torch.cat([a, torch.zeros_like(a)], dim=1))
        return R, p, torch.stack(cols, dim=2)


def _ee(tc: TorchChain, R_last: torch.Tensor, p_last: torch.Tensor):
    p = p_last + torch.einsum("nij,j->ni", R_last, tc.ee_p)
    return R_last @ tc.ee_R, p


def rotation_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N,3,3) -> rotation vectors (N,3) (axis * angle, rad).

    Stable near 0 and near pi (where it falls back to the symmetric part), with finite
    gradients everywhere, the identity included (the angle comes from atan2 of a smoothed
    sine, and the unused branch of every ``where`` is kept finite)."""
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    v = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    tiny = torch.finfo(R.dtype).tiny
    sin = 0.5 * torch.sqrt((v * v).sum(1) + tiny)  # |v| = 2 sin(angle)
    cos = 0.5 * (tr - 1)
    angle = torch.atan2(sin, cos)
    small = angle < 1e-4
    safe_sin = torch.where(small, torch.ones_like(sin), sin)
    factor = torch.where(small, 0.5 + angle**2 / 12, angle / (2 * safe_sin))
    w = v * factor[:, None]
    near_pi = angle > np.pi - 1e-3
    if bool(near_pi.any()):
        # axis from the largest column of (R + I) / 2
        B = (R[near_pi] + torch.eye(3, dtype=R.dtype, device=R.device)) / 2
        diag = torch.diagonal(B, dim1=1, dim2=2)
        k = torch.argmax(diag, dim=1)
        col = B[torch.arange(B.shape[0]), :, k]
        axis = col / col.norm(dim=1, keepdim=True).clamp_min(1e-12)
        # choose the sign consistent with v
        sign = torch.where((axis * v[near_pi]).sum(1, keepdim=True) < 0, -1.0, 1.0).to(R.dtype)
        w = w.clone()
        w[near_pi] = axis * sign * angle[near_pi, None]
    return w
