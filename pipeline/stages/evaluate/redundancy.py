"""Section 3: redundancy: k raw samples and their convergence, coverage of multi-start
IK's distinct solutions, solve() beside the peers."""

from __future__ import annotations

import numpy as np

from pipeline import metrics
from pipeline.config import Config
from pipeline.stages.evaluate.timing import solve_vs_peers


def raw_samples(cfg: Config, model, robot, solver, x: np.ndarray, chk) -> dict:
    """k raw samples per pose (sample_inverse): accuracy by pinocchio FK, limits, collision,
    diversity, and the fraction of all samples converged after each LM iteration count."""
    from pipeline.ik.lm import levenberg_marquardt

    e = cfg.evaluate
    qs = model.sample_inverse(x, e.k, seed=e.seed)
    flat, xr = qs.reshape(-1, model.nq), np.repeat(x, e.k, axis=0)
    pe, re = metrics.pose_errors(robot, flat, xr)
    lm = levenberg_marquardt(solver, xr, flat, max(e.refine_iters), cfg.ik.pos_tol, cfg.ik.rot_tol)
    return {
        "poses": len(x),
        "k": e.k,
        "pos_mm": metrics.error_stats(pe, 1e3),
        "rot_deg": metrics.error_stats(re, 180 / np.pi),
        "within_limits": float(robot.within_limits(flat, tol=1e-6).mean()),
        "collision_free": float(
            (~chk.in_collision(np.clip(flat, robot.lower, robot.upper))).mean()
        ),
        "diversity": metrics.diversity(qs),
        "converged_fraction": {
            str(i): float(lm.converged_within(i).mean()) for i in [0, *e.refine_iters]
        },
    }


def _covered(ik_q: list[np.ndarray], sol, radius: float) -> tuple[float, float]:
    """(fraction of IK's distinct solutions at ``radius`` covered by sol's verified ones,
    mean distinct IK solutions per pose)."""
    covered = total = 0
    for i, qi in enumerate(ik_q):
        c, t = metrics.coverage(metrics.distinct_solutions(qi, radius), sol.q[i][sol.ok[i]], radius)
        covered, total = covered + c, total + t
    return covered / max(total, 1), total / max(len(ik_q), 1)


def ik_coverage(
    cfg: Config,
    model,
    robot,
    solver,
    x: np.ndarray,
    chk,
    rng,
    radius: float = 0.3,
) -> dict:
    """Distinct solutions of each pose by ``restarts``-restart IK (every converged,
    collision-free restart, clustered at ``radius`` rad) and how many of them solve(x, k)
    covers with a verified solution within ``radius``; also for 4k solutions and at 1 rad
    (the coarse branches of the solution family)."""
    from pipeline.ik.dls import IKOptions

    k, seed, iters = cfg.evaluate.k, cfg.evaluate.seed, max(cfg.evaluate.refine_iters)
    restarts = cfg.evaluate.ik_restarts
    opts = IKOptions.from_config(cfg.ik, max_iters=cfg.evaluate.ik_iters)
    seeds = robot.sample_q(rng, len(x) * restarts)
    r = solver.solve(np.repeat(x, restarts, axis=0), seeds, opts)
    good = (r.converged & ~chk.in_collision(r.q)).reshape(len(x), restarts)
    ik_q = [r.q.reshape(len(x), restarts, -1)[i][good[i]] for i in range(len(x))]
    sol = model.solve(x, k=k, iters=iters, seed=seed)
    sol4 = model.solve(x, k=4 * k, iters=iters, seed=seed)
    cov, per_pose = _covered(ik_q, sol, radius)
    cov_1rad, per_pose_1rad = _covered(ik_q, sol, 1.0)
    div_ik = [metrics.diversity(qi[None, :k])["mean_pairwise_rad"] for qi in ik_q if len(qi) >= k]
    return {
        "poses": len(x),
        "restarts": restarts,
        "radius_rad": radius,
        "k": k,
        "ik_distinct_per_pose": per_pose,
        "coverage": cov,
        "model_verified_per_pose": float(sol.ok.sum(1).mean()),
        "coverage_4k": _covered(ik_q, sol4, radius)[0],
        "coverage_1rad": cov_1rad,
        "ik_distinct_per_pose_1rad": per_pose_1rad,
        "model_diversity_refined": metrics.diversity(sol.q)["mean_pairwise_rad"],
        "numerical_ik_diversity": {"mean_pairwise_rad": float(np.mean(div_ik)) if div_ik else 0.0},
    }


def redundancy(cfg: Config, model, robot, solver, x_te: np.ndarray, chk, rng) -> tuple[dict, dict]:
    """Section 3 of the evaluation: (metrics, the poses shown in Fig. 2 and poses.rrd)."""
    e = cfg.evaluate
    out = {"samples": raw_samples(cfg, model, robot, solver, x_te[: e.inverse_poses], chk)}
    xd = x_te[: e.diversity_poses]
    out["coverage"] = ik_coverage(cfg, model, robot, solver, xd, chk, rng)
    out["solve"] = solve_vs_peers(cfg, model, robot, x_te, chk)
    sol = model.solve(xd[:3], k=e.k, seed=e.seed)
    return out, {"x": xd[:3], "q": sol.q, "ok": sol.ok}
