"""Section 1: feasibility on every labelled set (the model, the density rule, the best
sphere, TRAC-IK) and what one feasible() query costs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from pipeline import metrics
from pipeline.config import Config


def score_set(model, robot, x, label, shoulder_dist, far) -> dict:
    """Feasibility rates on one labelled set: the model's decision (feasible(): its
    classifier, the unsure yes answers verified; or the density rule), the classifier alone
    and the share it verified, the paper's density rule log p(x) >= rho_x, and the best sphere about
    the shoulder (fitted on this set: a reference, not a rival); each split within /
    beyond the reach bound. ``roc`` entries hold curves (stripped before JSON)."""
    score = model.feasibility_score(x)
    alone = score >= model.feasibility_threshold
    pred = model.feasible(x)  # the classifier's, its unsure yes answers verified by solve()
    lpx = model.log_density(x)
    dens = lpx >= model.rho_x
    r = metrics.best_sphere(shoulder_dist, label)
    sphere = shoulder_dist <= r
    out = {
        "model": metrics.rates(pred, label) | {"roc": metrics.roc(score, label)},
        "classifier": metrics.rates(alone, label),
        "verified_share": float((alone & (score < model.verify_threshold)).mean()),
        "density_rule": metrics.rates(dens, label) | {"roc": metrics.roc(lpx, label)},
        "sphere_baseline": metrics.rates(sphere, label)
        | {"radius_m": r, "roc": metrics.roc(-shoulder_dist, label)},
    }
    for name, mask in (("near", ~far), ("far", far)):
        out[f"model_{name}"] = metrics.rates(pred[mask], label[mask])
        out[f"model_{name}"]["auc"] = metrics.roc(score[mask], label[mask])["auc"]
        out[f"model_{name}"]["n"] = int(mask.sum())
        out[f"density_{name}"] = metrics.rates(dens[mask], label[mask])
        out[f"sphere_{name}"] = metrics.rates(sphere[mask], label[mask])
    return out


def solve_rates(model, x: np.ndarray, label: np.ndarray, far: np.ndarray, cap: int, rng) -> dict:
    """``solve(x, k=1)`` on a labelled set: the share of its feasible poses it finds, and
    the labelled-infeasible poses within the reach bound (at most ``cap``, drawn with
    ``rng``) it verifies a solution for: poses the labels' multi-start IK missed."""
    pos = np.flatnonzero(label)
    neg = np.flatnonzero(~label & ~far)
    neg = rng.choice(neg, size=min(cap, len(neg)), replace=False) if len(neg) else neg
    found = model.solve(x[pos], k=1).ok[:, 0] if len(pos) else np.zeros(0, bool)
    missed = model.solve(x[neg], k=1).ok[:, 0] if len(neg) else np.zeros(0, bool)
    return {
        "found": float(found.mean()) if len(pos) else None,
        "n_feasible": len(pos),
        "verified_labelled_infeasible": int(missed.sum()),
        "n_infeasible_tried": len(neg),
    }


def tracik_rates(tracik, x: np.ndarray, label: np.ndarray, n: int, rng) -> dict:
    """TRAC-IK's verdicts on a random subset of n poses (it solves one pose at a time)."""
    idx = rng.choice(len(x), size=min(n, len(x)), replace=False)
    res = tracik.solve(x[idx])
    out = metrics.rates(res.found, label[idx])
    out.update({"n": len(idx), "ms_per_pose": float(res.seconds.mean() * 1e3)})
    return out


SOLVE_NEGATIVES = 2000  # labelled-infeasible poses within reach that solve() tries per set


def feasibility_sets(cfg: Config, model, robot, chk, rng) -> tuple[dict, np.ndarray]:
    """Every labelled set that exists (box: paths.validation, near: paths.validation_near):
    rates for the model, the density rule, the sphere and TRAC-IK (when installed); and
    all their poses (M,9)."""
    from pipeline.baselines import tracik as T
    from pipeline.data.validation import read_labelled
    from pipeline.regions import beyond_reach

    sets = {"box": Path(cfg.paths.validation), "near": Path(cfg.paths.validation_near)}
    solver = None
    if cfg.evaluate.tracik_poses > 0:
        if T.available():
            solver = T.TracIK(
                robot,
                chk,
                cfg.ik.pos_tol,
                cfg.ik.rot_tol,
                cfg.evaluate.tracik_timeout,
                seed=cfg.evaluate.seed,
            )
        else:
            print(
                "evaluate: pytracik is not installed: TRAC-IK baseline skipped "
                "(pip install -e '.[baselines]')",
                file=sys.stderr,
            )
    origin = robot.chain.reach_bound().origin
    out, xs = {}, []
    for name, path in sets.items():
        if name != "box" and not path.is_file():
            print(f"evaluate: no {name} set at {path}: skipped", file=sys.stderr)
            continue
        val = read_labelled(path, model.nq, robot=model.robot_name)
        x, lab = val["x"], val["label"].astype(bool)
        xs.append(x)
        far = beyond_reach(x, robot.chain)
        out[name] = score_set(model, robot, x, lab, np.linalg.norm(x[:, :3] - origin, axis=1), far)
        out[name]["file"] = str(path)
        out[name]["solve_k1"] = solve_rates(model, x, lab, far, SOLVE_NEGATIVES, rng)
        if solver is not None:
            out[name]["tracik"] = tracik_rates(solver, x, lab, cfg.evaluate.tracik_poses, rng)
    return out, np.concatenate(xs)


def feasibility_timing(model, x: np.ndarray, repeats: int, tracik_ms: float | None) -> dict:
    """Cost of feasible() on this CPU (:func:`pipeline.latency.feasible_costs` over every
    evaluation pose x): one query and batched, and the ratios to TRAC-IK's ms/pose measured
    in the same run."""
    from pipeline import latency

    out = latency.feasible_costs(model, x, repeats)
    out["single_ms"] = out["single"]["median_ms"]
    if tracik_ms is not None:
        out["tracik_ms_per_pose"] = tracik_ms
        out["tracik_over_model_batched"] = tracik_ms / out["batch_4096_ms_per_pose"]
        out["tracik_over_model_single"] = tracik_ms / out["single_ms"]
    return out


def feasibility_section(
    cfg: Config, model, robot, chk, rng, x_te: np.ndarray
) -> tuple[dict, np.ndarray]:
    """Section 1: rates on every labelled set and on the test split x_te (N,9) (all
    feasible), and feasible()'s cost per query: (metrics, the sets' poses)."""
    feas, x_sets = feasibility_sets(cfg, model, robot, chk, rng)
    feas["test_split_TPR"] = float(model.feasible(x_te).mean())
    feas["test_split_TPR_density_rule"] = float((model.log_density(x_te) >= model.rho_x).mean())
    tk = [
        v["tracik"]["ms_per_pose"]
        for v in (feas.get("near"), feas.get("box"))
        if v and "tracik" in v
    ]
    feas["timing"] = feasibility_timing(
        model, x_sets, cfg.evaluate.query_repeats, tk[0] if tk else None
    )
    return feas, x_sets
