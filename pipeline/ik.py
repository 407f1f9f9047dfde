"""Batched damped-least-squares (Levenberg-Marquardt style) inverse kinematics.

Everything is vectorised over a batch of (target, seed) pairs with torch: one iteration is
a handful of tensor operations on the whole batch, never a Python loop per pose. Finished
samples (converged, stalled or out of iterations) are dropped from the working set, so
they stop costing work. Joint limits are enforced by projection (clamping) after each step.

Used to label validation poses (:func:`solve_multistart`), to refine network output
(:func:`solve` from the network's q) and as the numerical baseline (random seeds).
"""

from __future__ import annotations

from collections.abc import Callable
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


@dataclass(frozen=True)
class LMResult:
    """Per sample: ``q`` (N,nq) rad, ``pos_err`` (N,) m, ``rot_err`` (N,) rad, ``converged``
    (N,) bool, and ``converged_at`` (N,) the first iteration count at which both tolerances
    held (0: the seed already did; -1: never within the budget)."""

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    converged: np.ndarray
    converged_at: np.ndarray

    def converged_within(self, iters: int) -> np.ndarray:
        """bool (N,): converged after at most ``iters`` iterations."""
        return (self.converged_at >= 0) & (self.converged_at <= iters)


def _damped_step(Jw: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """dq (N,nq) = Jw^T (Jw Jw^T + mu I)^-1 r, mu = lam * mean diag(Jw Jw^T) (+ 1e-9)."""
    Jt = Jw.transpose(0, 2, 1)
    A = Jw @ Jt
    mu = lam * np.einsum("nii->n", A) / A.shape[1] + 1e-9  # > 0: never singular
    A += mu[:, None, None] * _EYE6
    return (Jt @ np.linalg.solve(A, r[:, :, None]))[:, :, 0]


_EYE6 = np.eye(6)
LM_DAMPING = 1e-3  # initial damping, relative to the mean diagonal of (W J)(W J)^T
LM_DOWN, LM_UP = 0.3, 10.0  # damping factors after an accepted / a rejected step
SMALL_BATCH = 24  # up to this many rows, pinocchio row by row beats the batched torch chain


def pose_residuals(
    solver: Solver, q: np.ndarray, R_t: np.ndarray, p_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Errors e (N,6) [p_t - p; log(R_t R^T)] and Jacobians J (N,6,nq) of q (N,nq): pinocchio
    row by row for a few rows (a single query's latency), the batched chain otherwise."""
    if len(q) <= SMALL_BATCH:
        return solver.robot.pose_errors_pin(q, R_t, p_t)
    t = lambda a: torch.as_tensor(a, dtype=solver.dtype, device=solver.device)  # noqa: E731
    with torch.no_grad():
        e, J = solver.errors(t(q), t(R_t), t(p_t))
    return e.cpu().numpy(), J.cpu().numpy()


def levenberg_marquardt(
    solver: Solver,
    x_targets: np.ndarray,
    q_seeds: np.ndarray,
    iters: int,
    opts: IKConfig,
    damping: float = LM_DAMPING,
) -> LMResult:
    """Batched Levenberg-Marquardt: x_targets (N,9), q_seeds (N,nq) rad -> :class:`LMResult`
    (:func:`levenberg_marquardt_rt` on the decoded targets)."""
    from pipeline.kinematics.pose import decode

    R_t, p_t = decode(np.asarray(x_targets, dtype=np.float64))
    return levenberg_marquardt_rt(solver, R_t, p_t, q_seeds, iters, opts, damping)


def levenberg_marquardt_rt(
    solver: Solver,
    R_t: np.ndarray,
    p_t: np.ndarray,
    q_seeds: np.ndarray,
    iters: int,
    opts: IKConfig,
    damping: float = LM_DAMPING,
    group: int = 1,
    need: np.ndarray | None = None,
) -> LMResult:
    """Batched Levenberg-Marquardt towards target rotations R_t (N,3,3) and positions p_t
    (N,3) m from seeds q_seeds (N,nq) rad -> :class:`LMResult`.

    The residual is the pose error scaled by the tolerances, r = [e_p / pos_tol; e_w /
    rot_tol] (so "converged" is |r_p|, |r_w| < 1). Each iteration proposes the damped
    step dq = (WJ)^T ((WJ)(WJ)^T + mu I)^-1 r, mu = lambda * mean diag, projected on the
    joint limits, evaluates it (one FK + Jacobian: an iteration's whole cost) and keeps it
    only if |r| decreased. Joints at a limit that the step would push further out are
    frozen for that step (their Jacobian columns zeroed, the step recomputed), so a seed on
    a limit can still slide along it. lambda shrinks by 0.3 after an accepted step and grows
    by 10 after a rejected one, per sample. Converged samples leave the working set.

    ``group`` and ``need`` (solve()'s candidates): rows come in consecutive groups of
    ``group`` per pose, and pose i's rows stop iterating once ``need[i]`` of them have
    converged (the others keep their last state, ``converged`` False). Each pose's rows
    evolve the same whatever other poses share the batch.
    """
    lower, upper = solver.robot.lower, solver.robot.upper
    q = np.clip(np.array(q_seeds, dtype=np.float64), lower, upper)
    n = len(q)
    w = np.array([1 / opts.pos_tol] * 3 + [1 / opts.rot_tol] * 3)
    e, J = pose_residuals(solver, q, R_t, p_t)
    r = e * w
    cost = (r**2).sum(1)
    ok = _done(r)
    at = np.where(ok, 0, -1)
    lam = np.full(n, float(damping))
    live = ~ok & _open(ok, group, need)
    for it in range(1, int(iters) + 1):
        act = np.flatnonzero(live)
        if len(act) == 0:
            break
        Jw, qa, ra, la = J[act] * w[:, None], q[act], r[act], lam[act]
        dq = _damped_step(Jw, ra, la)
        # joints at a limit that the step pushes further out are frozen and the step is
        # recomputed without them, so the other joints take up the motion (active set)
        blocked = ((qa <= lower + 1e-9) & (dq < 0)) | ((qa >= upper - 1e-9) & (dq > 0))
        rows = blocked.any(1)
        if rows.any():
            dq[rows] = _damped_step(Jw[rows] * ~blocked[rows][:, None, :], ra[rows], la[rows])
        q_new = np.clip(qa + dq, lower, upper)
        e_new, J_new = pose_residuals(solver, q_new, R_t[act], p_t[act])
        r_new = e_new * w
        c_new = (r_new**2).sum(1)
        better = c_new < cost[act]
        b = act[better]
        q[b], e[b], J[b], r[b], cost[b] = (
            q_new[better],
            e_new[better],
            J_new[better],
            r_new[better],
            c_new[better],
        )
        lam[act] = np.where(better, np.maximum(la * LM_DOWN, 1e-9), np.minimum(la * LM_UP, 1e9))
        now = _done(r[act])
        ok[act] = now
        at[act] = np.where(now & (at[act] < 0), it, at[act])
        live[act] = ~now
        if need is not None:
            live &= _open(ok, group, need)
    return LMResult(q, np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1), ok, at)


def _done(r: np.ndarray) -> np.ndarray:
    """Both scaled residuals inside the unit ball: (N,6) -> (N,) bool."""
    sq = r * r
    return (sq[:, :3].sum(1) < 1) & (sq[:, 3:].sum(1) < 1)


def _open(ok: np.ndarray, group: int, need: np.ndarray | None) -> np.ndarray | bool:
    """Rows (N,) whose pose still needs converged rows (True everywhere without ``need``)."""
    if need is None:
        return True
    return np.repeat(ok.reshape(-1, group).sum(1) < need, group)


@dataclass(frozen=True)
class MultiStartResult:
    """Per target: ``found`` (M,) bool, ``q`` (M,nq) (NaN where not found),
    ``restarts`` (M,) restarts started, ``iterations`` total slot-iterations spent."""

    found: np.ndarray
    q: np.ndarray
    restarts: np.ndarray
    iterations: int


def solve_multistart(
    solver: Solver,
    x_targets: np.ndarray,
    seeds: np.ndarray,
    opts: IKOptions,
    accept: Callable[[np.ndarray], np.ndarray] | None = None,
    slots: int = 2048,
    on_done: Callable[[int, int], None] | None = None,
) -> MultiStartResult:
    """Multi-start IK: x_targets (M,9), seeds (M,R,nq) -> one verified solution per target.

    Restart r of every open target runs before restart r+1 of any (restart-major order),
    ``slots`` (target, restart) pairs at a time; a target stops at its first converged
    solution that ``accept`` (q (k,nq) -> bool (k,), e.g. collision-free) approves.
    ``on_done(n_finished, n_found)`` is called as targets finish. Deterministic for given
    inputs.
    """
    M, R, nq = seeds.shape
    R_t, p_t = solver.targets(x_targets)
    dt, dev = solver.dtype, solver.device
    seeds_t = torch.as_tensor(seeds, dtype=dt, device=dev)
    found = np.zeros(M, dtype=bool)
    closed = np.zeros(M, dtype=bool)  # found, or every restart finished
    solution = np.full((M, nq), np.nan)
    started = np.zeros(M, dtype=np.int64)
    running = np.zeros(M, dtype=np.int64)  # restarts currently in slots
    # queue: restart-major order, skipping closed targets lazily
    cursor = [0, 0]  # (restart r, position in target order)

    def pull(k: int) -> tuple[np.ndarray, np.ndarray]:
        tg, rs = [], []
        while k > 0 and cursor[0] < R:
            r, pos = cursor
            open_ids = np.flatnonzero(~closed[pos:]) + pos
            if len(open_ids) == 0:
                cursor[0], cursor[1] = r + 1, 0
                continue
            take = open_ids[:k]
            tg.append(take)
            rs.append(np.full(len(take), r))
            k -= len(take)
            cursor[1] = int(take[-1]) + 1
            if cursor[1] >= M:
                cursor[0], cursor[1] = r + 1, 0
        if not tg:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(tg), np.concatenate(rs)

    tgt, rst = pull(slots)
    q = seeds_t[torch.as_tensor(tgt), torch.as_tensor(rst)] if len(tgt) else seeds_t[:0, 0]
    q = torch.minimum(torch.maximum(q, solver.lower), solver.upper)
    np.add.at(started, tgt, 1)
    np.add.at(running, tgt, 1)
    best = torch.full((len(tgt),), np.inf, dtype=dt, device=dev)
    since = torch.zeros(len(tgt), dtype=torch.long, device=dev)
    it = torch.zeros(len(tgt), dtype=torch.long, device=dev)
    total_iters = 0
    n_closed = 0
    while len(tgt):
        ti = torch.as_tensor(tgt, device=dev)
        e, J = solver.errors(q, R_t[ti], p_t[ti])
        _, _, ok, best, since = track_progress(e, best, since, opts)
        stop = (ok | (since > opts.stall_iters) | (it >= opts.max_iters)).cpu().numpy()
        stop |= closed[tgt]  # another restart of this target already succeeded
        ok_np = ok.cpu().numpy() & ~closed[tgt]
        if ok_np.any():
            cand = np.flatnonzero(ok_np)
            qc = q[torch.as_tensor(cand, device=dev)].cpu().numpy()
            good = accept(qc) if accept is not None else np.ones(len(cand), dtype=bool)
            for k, (j, g) in enumerate(zip(cand, good, strict=True)):
                t = tgt[j]
                if g and not closed[t]:
                    found[t] = closed[t] = True
                    solution[t] = qc[k]
                    n_closed += 1
        if stop.any():
            fin = np.flatnonzero(stop)
            np.add.at(running, tgt[fin], -1)
            for t in np.unique(tgt[fin]):
                if not closed[t] and running[t] == 0 and started[t] == R:
                    closed[t] = True
                    n_closed += 1
            keep = ~stop
            new_t, new_r = pull(int(stop.sum()))
            np.add.at(started, new_t, 1)
            np.add.at(running, new_t, 1)
            kt = torch.as_tensor(keep, device=dev)
            q_new = seeds_t[torch.as_tensor(new_t), torch.as_tensor(new_r)]
            q_new = torch.minimum(torch.maximum(q_new, solver.lower), solver.upper)
            q_keep = solver.step(q[kt], e[kt], J[kt], opts)
            q = torch.cat([q_keep, q_new])
            tgt = np.concatenate([tgt[keep], new_t])
            m = len(new_t)
            best = torch.cat([best[kt], torch.full((m,), np.inf, dtype=dt, device=dev)])
            since = torch.cat([since[kt], torch.zeros(m, dtype=torch.long, device=dev)])
            it = torch.cat([it[kt] + 1, torch.zeros(m, dtype=torch.long, device=dev)])
            if on_done is not None:
                on_done(n_closed, int(found.sum()))
        else:
            q = solver.step(q, e, J, opts)
            it = it + 1
        total_iters += len(tgt)
    closed[:] = True
    return MultiStartResult(found, solution, started, total_iters)
