"""Section 4: what an answer costs on this device: the model against multi-start IK
(batched and one query), solve() against GeoFIK and TRAC-IK, feasible() one query."""

from __future__ import annotations

import time

import numpy as np

from pipeline.config import Config


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def timing(model, solver, robot, x_te, opts, e, chk, rng) -> dict:
    """The model (feasible + inverse) one query and in batches of 512 and 1e4, against
    multi-start IK (``e.ik_restarts`` restarts of ``opts.max_iters`` iterations) on
    ``e.ik_poses`` poses, batched and one pose at a time (``e``: the evaluate config)."""
    from pipeline.ik.multistart import solve_multistart

    repeats = e.timing_repeats
    out: dict = {"device": str(model.device)}
    for name, n in (("single", 1), ("batch_512", 512), ("batch_10000", 10_000)):
        xb = x_te[:n] if len(x_te) >= n else np.resize(x_te, (n, 9))

        def q(xb=xb) -> None:
            model.feasible(xb)
            model.inverse(xb)

        out[f"model_{name}_ms"] = _median_time(q, max(3, repeats if n < 10_000 else 5)) * 1e3
    n, r = min(e.ik_poses, len(x_te)), e.ik_restarts
    xb = x_te[:n]
    seeds = robot.sample_q(rng, n * r).reshape(n, r, robot.nq)
    t = time.perf_counter()
    ms = solve_multistart(solver, xb, seeds, opts, accept=lambda qq: ~chk.in_collision(qq))
    dt = time.perf_counter() - t
    out["numerical_ik_ms_per_pose"] = dt / n * 1e3
    out["numerical_ik_success"] = float(ms.found.mean())
    out["numerical_ik_mean_restarts"] = float(ms.restarts.mean())
    out["model_vs_ik_per_pose_speedup"] = out["numerical_ik_ms_per_pose"] / (
        out["model_batch_512_ms"] / 512
    )
    lat = []
    for i in range(min(20, n)):  # one pose alone, its restarts batched: the latency a planner sees
        t = time.perf_counter()
        solve_multistart(
            solver, xb[i : i + 1], seeds[i : i + 1], opts, accept=lambda qq: ~chk.in_collision(qq)
        )
        lat.append(time.perf_counter() - t)
    out["numerical_ik_single_pose_ms"] = float(np.median(lat)) * 1e3
    out["model_single_vs_ik_speedup"] = out["numerical_ik_single_pose_ms"] / out["model_single_ms"]
    return out


def solve_vs_peers(cfg: Config, model, robot, x: np.ndarray, chk) -> dict:
    """solve() against GeoFIK (the closed form, the Panda only) and TRAC-IK on the same
    reachable poses, all verified by the same checks: success, ms for one pose (the first
    ``evaluate.query_poses``) and ms/pose in a batch of 512."""
    from pipeline import latency
    from pipeline.baselines import tracik as T

    e = cfg.evaluate
    xs, xb = x[: e.query_poses], x[:512]
    out = latency.solve_costs(model, xs, e.k, seed=e.seed, batch=len(xb))
    geo = latency.geofik_costs(robot, model._verifier, cfg.ik, xs, e.k, model=model)
    if geo is not None:
        g = latency.geofik_costs(robot, model._verifier, cfg.ik, xb, 1)
        geo["batch_ms_per_pose"] = g["k1_median_ms"] if g else float("nan")
        out["geofik"] = geo
        out["solve_k1_over_geofik_single"] = (
            out["solve_k1"]["median_ms"] / geo["first_solution_median_ms"]
        )
        out["solve_k1_over_geofik_alternating"] = geo["alternating_with_solve_k1"]["ratio"]
    if e.tracik_poses > 0 and T.available():
        tr = T.TracIK(robot, chk, cfg.ik.pos_tol, cfg.ik.rot_tol, e.tracik_timeout, seed=e.seed)
        res = tr.solve(xb)
        out["tracik"] = {
            "success": float(res.found.mean()),
            "ms_per_pose": float(res.seconds.mean() * 1e3),
            "single_median_ms": float(np.median(res.seconds) * 1e3),
        }
        for k in dict.fromkeys((1, e.k)):
            s = out[f"solve_k{k}"]
            s["tracik_over_batched"] = out["tracik"]["ms_per_pose"] / s["batch_ms_per_pose"]
            s["tracik_over_single"] = out["tracik"]["ms_per_pose"] / s["single_ms"]
    return out


def query_cost(feas_timing: dict) -> dict:
    """Section 4: one question at a time: feasible()'s cost per query and batched (the
    engines by batch size and a busy neighbour are studies of their own:
    ``benchmarks/inference.py``, ``benchmarks/engines.py``)."""
    return {"feasible": feas_timing}
