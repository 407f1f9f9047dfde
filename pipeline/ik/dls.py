"""Damped least squares on torch, batched: the solver behind multi-start IK.

:class:`Solver` holds the chain and joint limits as tensors. :meth:`Solver.solve` iterates
dq = J^T (J J^T + damping^2 I)^-1 e for a batch of (target, seed) pairs at once, every
step clipped to ``max_step`` (rad) and projected on the joint limits; a sample leaves the
working set when both tolerances hold, when it stalls (``stall_iters`` iterations without
1% progress) or at ``max_iters``. It uses every field of :class:`IKOptions`.

Shapes: targets x (N,9) pose encodings, q (N,nq) rad, errors e (N,6) [position m; rotation
vector rad], Jacobians J (N,6,nq) LOCAL_WORLD_ALIGNED.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from pipeline.config import IKConfig
from pipeline.kinematics.chain import TorchChain, rotation_log


@dataclass(frozen=True)
class IKOptions(IKConfig):
    """The ``ik`` config section (tolerances, damping, step clip, stall detection) plus
    the iteration budget of one solve."""

    max_iters: int = 200

    @classmethod
    def from_config(cls, ik_cfg: IKConfig, max_iters: int = 200, **changes) -> IKOptions:
        return cls(**{**asdict(ik_cfg), **changes}, max_iters=max_iters)


@dataclass(frozen=True)
class IKResult:
    """Per sample: solution ``q`` (N,nq) rad, ``pos_err`` (N,) m, ``rot_err`` (N,) rad,
    ``iters`` (N,) iterations used, ``converged`` (N,) bool (both tolerances met)."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    iters: np.ndarray
    converged: np.ndarray


def track_progress(e: torch.Tensor, best: torch.Tensor, since: torch.Tensor, opts: IKOptions):
    """From errors e (N,6): position / rotation error norms, the converged mask, and the
    updated best score and iterations-without-1%-progress counters (stall detection)."""
    ep, ew = e[:, :3].norm(dim=1), e[:, 3:].norm(dim=1)
    ok = (ep < opts.pos_tol) & (ew < opts.rot_tol)
    score = ep / opts.pos_tol + ew / opts.rot_tol
    improved = score < 0.99 * best
    best = torch.where(improved, score, best)
    since = torch.where(improved, torch.zeros_like(since), since + 1)
    return ep, ew, ok, best, since


class Solver:
    """Holds the chain and limits as tensors; :meth:`solve` runs batched IK."""

    def __init__(self, robot, device: str = "cpu", dtype=torch.float64):
        self.robot = robot
        self.tc = TorchChain(robot.chain, device=device, dtype=dtype)
        self.lower = torch.as_tensor(robot.lower, dtype=dtype, device=device)
        self.upper = torch.as_tensor(robot.upper, dtype=dtype, device=device)
        self.dtype, self.device = dtype, torch.device(device)

    def targets(self, x: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose encodings (N,9) -> target rotations (N,3,3) and positions (N,3) as tensors."""
        from pipeline.kinematics.pose import decode

        R, p = decode(x)
        t = lambda a: torch.as_tensor(a, dtype=self.dtype, device=self.device)  # noqa: E731
        return t(R), t(p)

    def errors(self, q, R_t, p_t):
        """Current errors: (e (N,6) [position; rotation vector], J (N,6,nq))."""
        R, p, J = self.tc.fk_jacobian(q)
        e_w = rotation_log(R_t @ R.transpose(1, 2))
        return torch.cat([p_t - p, e_w], dim=1), J

    def step(self, q, e, J, opts: IKOptions):
        """One damped least-squares update, clipped to ``max_step`` and projected on limits."""
        JJt = J @ J.transpose(1, 2)
        JJt = JJt + (opts.damping**2) * torch.eye(6, dtype=q.dtype, device=q.device)
        y = torch.linalg.solve(JJt, e.unsqueeze(-1))
        dq = (J.transpose(1, 2) @ y).squeeze(-1)
        norm = dq.norm(dim=1, keepdim=True)
        dq = dq * torch.clamp(opts.max_step / norm.clamp_min(1e-12), max=1.0)
        return torch.minimum(torch.maximum(q + dq, self.lower), self.upper)

    def solve(self, x_targets: np.ndarray, q_seeds: np.ndarray, opts: IKOptions) -> IKResult:
        """Solve from one seed per target: x_targets (N,9), q_seeds (N,nq) -> IKResult.

        ``max_iters = 0`` just evaluates the seeds.
        """
        R_t, p_t = self.targets(x_targets)
        q = torch.as_tensor(np.asarray(q_seeds), dtype=self.dtype, device=self.device).clone()
        q = torch.minimum(torch.maximum(q, self.lower), self.upper)
        n = q.shape[0]
        out_q = q.clone()
        out_ep = torch.full((n,), np.inf, dtype=self.dtype, device=self.device)
        out_ew = out_ep.clone()
        iters = torch.zeros(n, dtype=torch.long, device=self.device)
        conv = torch.zeros(n, dtype=torch.bool, device=self.device)
        idx = torch.arange(n, device=self.device)
        best = torch.full((n,), np.inf, dtype=self.dtype, device=self.device)
        since = torch.zeros(n, dtype=torch.long, device=self.device)
        it = 0
        while True:
            e, J = self.errors(q, R_t[idx], p_t[idx])
            ep, ew, ok, best, since = track_progress(e, best, since, opts)
            stop = ok | (since > opts.stall_iters) | (it >= opts.max_iters)
            if bool(stop.any()):
                s = idx[stop]
                out_q[s], out_ep[s], out_ew[s] = q[stop], ep[stop], ew[stop]
                iters[s], conv[s] = it, ok[stop]
                keep = ~stop
                idx, q, e, J = idx[keep], q[keep], e[keep], J[keep]
                best, since = best[keep], since[keep]
            if idx.numel() == 0:
                break
            q = self.step(q, e, J, opts)
            it += 1
        return IKResult(
            out_q.cpu().numpy(),
            out_ep.cpu().numpy(),
            out_ew.cpu().numpy(),
            iters.cpu().numpy(),
            conv.cpu().numpy(),
        )
