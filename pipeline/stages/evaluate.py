"""Stage ``evaluate``: the paper's numbers and figures, against the numerical baseline.

Writes ``<run>/eval/metrics.json``, ``roc.json`` (for ``dvc plots``), PNG figures
(paper Figs. 2-5, error histograms, ROC) and ``poses.rrd`` (targets with the robot drawn in
each diverse solution), and prints a summary table.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from pipeline import figures, metrics
from pipeline.config import Config
from pipeline.data.jsonio import write_json
from pipeline.data.staging import staged
from pipeline.errors import PipelineError
from pipeline.kinematics import pose as P


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def feasibility(model, robot, x, label, shoulder_dist, far) -> dict:
    """Feasibility rates on one labelled set: the model's decision (its classifier, or the
    density rule), the paper's density rule log p(x) >= rho_x, and the best sphere about
    the shoulder (fitted on this set: a reference, not a rival); each split within /
    beyond the reach bound. ``roc`` entries hold curves (stripped before JSON)."""
    score = model.feasibility_score(x)
    pred = score >= model.feasibility_threshold
    lpx = model.log_density(x)
    dens = lpx >= model.rho_x
    r = metrics.best_sphere(shoulder_dist, label)
    sphere = shoulder_dist <= r
    out = {
        "model": metrics.rates(pred, label) | {"roc": metrics.roc(score, label)},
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


def tracik_rates(tracik, x: np.ndarray, label: np.ndarray, n: int, rng) -> dict:
    """TRAC-IK's verdicts on a random subset of n poses (it solves one pose at a time)."""
    idx = rng.choice(len(x), size=min(n, len(x)), replace=False)
    res = tracik.solve(x[idx])
    out = metrics.rates(res.found, label[idx])
    out.update({"n": len(idx), "ms_per_pose": float(res.seconds.mean() * 1e3)})
    return out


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
    origin = robot.chain.reach_bound()[0]
    out, xs = {}, []
    for name, path in sets.items():
        if name != "box" and not path.is_file():
            print(f"evaluate: no {name} set at {path}: skipped", file=sys.stderr)
            continue
        val = read_labelled(path, model.nq, robot=model.robot_name)
        x, lab = val["x"], val["label"].astype(bool)
        xs.append(x)
        far = beyond_reach(x, robot.chain)
        out[name] = feasibility(
            model, robot, x, lab, np.linalg.norm(x[:, :3] - origin, axis=1), far
        )
        out[name]["file"] = str(path)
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


def run(cfg: Config) -> dict:
    import torch

    from pipeline.data import shards as sh
    from pipeline.ik.dls import IKOptions, Solver
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.models.api import ReachabilityModel

    e = cfg.evaluate
    run_dir = Path(cfg.paths.run)
    model = ReachabilityModel.load(run_dir, device="cpu", robot=cfg.robot.name)
    manifest = sh.read_manifest(Path(cfg.paths.babble))
    if manifest.meta.get("robot") != model.robot_name:
        raise PipelineError(
            f"{cfg.paths.babble}: shards are for robot {manifest.meta.get('robot')!r}, model is {model.robot_name!r}"
        )
    sh.verify_manifest(manifest)
    torch.set_num_threads(cfg.train.threads)
    robot = model.robot
    with staged(run_dir / "eval") as out_dir:
        rng = np.random.default_rng(e.seed)
        res: dict = {"robot": model.robot_name, "rho_x": model.rho_x, "rho_c": model.rho_c}

        # 1) feasibility on every labelled set, beside the density rule, a sphere and TRAC-IK
        chk = SelfCollisionChecker(robot, convex_hulls=False)
        feas, x_sets = feasibility_sets(cfg, model, robot, chk, rng)
        q_te, x_te = sh.read_split(manifest, "test", limit=max(e.inverse_poses, 10_000))
        q_te, x_te = q_te.astype(np.float64), x_te.astype(np.float64)
        feas["test_split_TPR"] = float(model.feasible(x_te).mean())
        feas["test_split_TPR_density_rule"] = float((model.log_density(x_te) >= model.rho_x).mean())
        tk = [
            v["tracik"]["ms_per_pose"]
            for v in (feas.get("near"), feas.get("box"))
            if v and "tracik" in v
        ]
        feas["timing"] = feasibility_timing(model, x_sets, e.query_repeats, tk[0] if tk else None)
        res["feasibility"] = feas

        # 2) inverse mapping by true FK, then refinement vs random seeds
        xi = x_te[: e.inverse_poses]
        q0 = model.inverse(xi)
        pe, re = metrics.pose_errors(robot, q0, xi)
        inv = {
            "I(x,0)": {
                "pos_mm": metrics.error_stats(pe, 1e3),
                "rot_deg": metrics.error_stats(re, 180 / np.pi),
            }
        }
        inv["within_limits"] = float(robot.within_limits(q0, tol=1e-6).mean())  # float32 net
        inv["collision_free"] = float(
            (~chk.in_collision(np.clip(q0, robot.lower, robot.upper))).mean()
        )
        tol = (cfg.ik.pos_tol, cfg.ik.rot_tol)
        q_rand = robot.sample_q(rng, len(xi))
        pr0, rr0 = metrics.pose_errors(robot, q_rand, xi)
        model_errs, rand_errs = [pe], [pr0]
        conv = {
            "model": {"0": float(((pe < tol[0]) & (re < tol[1])).mean())},
            "random": {"0": float(((pr0 < tol[0]) & (rr0 < tol[1])).mean())},
        }
        for it in e.refine_iters:
            for name, seed, store in (("model", q0, model_errs), ("random", q_rand, rand_errs)):
                qr = model.refine(seed, xi, iters=it)
                p_, r_ = metrics.pose_errors(robot, qr, xi)
                conv[name][str(it)] = float(((p_ < tol[0]) & (r_ < tol[1])).mean())
                store.append(p_)
                if name == "model":
                    inv[f"refined_{it}"] = {
                        "pos_mm": metrics.error_stats(p_, 1e3),
                        "rot_deg": metrics.error_stats(r_, 180 / np.pi),
                    }
        inv["converged_fraction"] = conv
        res["inverse"] = inv

        # 3) redundancy: k raw samples, their convergence, coverage of multi-start IK's
        #    solutions, and solve() against TRAC-IK, same poses, same run
        solver = Solver(robot)
        opts = IKOptions.from_config(cfg.ik, max_iters=200)
        red, shown = redundancy(cfg, model, robot, solver, x_te, chk, rng)
        res["redundancy"] = red
        conv["flow_samples"] = red["samples"]["converged_fraction"]
        res["diversity"] = {
            "model": red["samples"]["diversity"],
            "k": e.k,
            "numerical_ik": red["coverage"]["numerical_ik_diversity"],
        }

        # 4) timing on this device: one query at a time (ONNX Runtime, a busy neighbour),
        #    then medians of repeated batched runs against multi-start IK
        res["query_cost"] = query_cost(cfg, model, x_sets, feas["timing"])
        res["query_cost"]["solve"] = red["solve"]
        res["timing"] = timing(model, solver, robot, x_te, opts, e.timing_repeats, chk, rng)

        # 5) figures
        fig_dir = out_dir / "figures"
        fig_dir.mkdir(exist_ok=True)
        fig4 = fig4_panels(cfg, model, robot, rng)
        res["fig4"] = {
            p["name"]: {k: p[k] for k in ("classifier_agreement", "density_agreement", "n_truth")}
            for p in fig4
        }
        write_figures(
            fig_dir, model, run_dir, x_te, pe, re, e.refine_iters, model_errs, rand_errs, feas, fig4
        )
        figures.convergence(
            fig_dir / "convergence.png",
            [0, *e.refine_iters],
            {name: [c[str(i)] for i in [0, *e.refine_iters]] for name, c in conv.items()},
        )
        write_arms_figure(fig_dir / "fig2_solutions.png", robot, shown)
        # 6) the k solutions per target in rerun
        write_poses_rrd(out_dir / "poses.rrd", robot, shown["x"], shown["q"], shown["ok"])
        write_json(out_dir / "metrics.json", _strip_curves(res))
        roc = feas.get("near", feas["box"])["model"]["roc"]  # where orientation decides
        write_json(
            out_dir / "roc.json",
            [{"fpr": f, "tpr": t} for f, t in zip(roc["fpr"], roc["tpr"], strict=True)],
        )
    print_summary(res, sys.stdout)
    return res


def timing(model, solver, robot, x_te, opts, repeats: int, chk, rng) -> dict:
    from pipeline.ik.multistart import solve_multistart

    out: dict = {"device": str(model.device)}
    for name, n in (("single", 1), ("batch_512", 512), ("batch_10000", 10_000)):
        xb = x_te[:n] if len(x_te) >= n else np.resize(x_te, (n, 9))

        def q(xb=xb) -> None:
            model.feasible(xb)
            model.inverse(xb)

        out[f"model_{name}_ms"] = _median_time(q, max(3, repeats if n < 10_000 else 5)) * 1e3
    n = min(200, len(x_te))
    xb = x_te[:n]
    seeds = robot.sample_q(rng, n * 200).reshape(n, 200, robot.nq)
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


def write_figures(
    out_dir, model, run_dir, x_te, pe, re, iters, model_errs, rand_errs, feas, fig4
) -> None:
    import torch

    if model.latent_dim == 2:
        g = np.linspace(-3, 3, 81)
        Z = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        x0 = np.repeat(x_te[:1], len(Z), 0)
        lp = model.log_density_xz(x0, Z).reshape(81, 81)
        with torch.no_grad():
            gen = torch.Generator().manual_seed(0)
            zc = torch.randn(64, 2, generator=gen).numpy()
        keep = model.log_density_xz(np.repeat(x_te[:1], 64, 0), zc) >= model.rho_c
        chosen = zc[keep][:7] if keep.any() else zc[:7]
        figures.latent_density(
            out_dir / "fig2_latent_density.png",
            g,
            lp,
            chosen,
            model.rho_c,
            f"log p(x, z) for test pose p = {np.round(x_te[0, :3], 3)}",
        )
    curves_path = Path(run_dir) / "curves.json"
    if curves_path.is_file():
        figures.training_curves(
            out_dir / "fig3_training_curves.png", json.loads(curves_path.read_text())
        )
    figures.xy_feasibility(out_dir / "fig4_xy_density.png", fig4)
    figures.refinement(out_dir / "fig5_refinement.png", [0, *iters], model_errs, rand_errs)
    figures.histograms(out_dir / "error_histograms.png", pe * 1e3, re * 180 / np.pi)
    curves = {
        f"{k} ({name})": feas[name][k]["roc"]
        for name in ("box", "near")
        if name in feas
        for k in ("model", "density_rule", "sphere_baseline")
    }
    figures.roc_curve(out_dir / "roc.png", curves)


FIG4_TILTS = ((0.0, "top-down"), (45.0, "tilted 45 deg"), (90.0, "horizontal (+x)"))
FIG4_HEIGHTS = (0.2, 0.5)  # m
FIG4_EXTENT = 1.0  # m: x, y in [-1, 1]


def fig4_rotation(tilt_deg: float) -> np.ndarray:
    """The tool pointing down, turned about base y by ``tilt_deg`` towards +x: (3,3)."""
    t = np.radians(-tilt_deg)
    Ry = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    return Ry @ np.diag([1.0, -1.0, -1.0])


def fig4_panels(cfg: Config, model, robot, rng, fine: int = 121) -> list[dict]:
    """Fig. 4's panels: per orientation and height, the classifier's decision and the
    density rule's on a fine x-y grid, and multi-start IK's verdict on a coarse one
    (``evaluate.fig4_grid`` squared), with each model's agreement with IK there."""
    from pipeline.reachmap import ik_feasible

    e = cfg.evaluate
    fx = np.linspace(-FIG4_EXTENT, FIG4_EXTENT, fine)
    half = FIG4_EXTENT / e.fig4_grid  # the coarse grid's cell centres, inside the frame
    cx = np.linspace(-FIG4_EXTENT + half, FIG4_EXTENT - half, e.fig4_grid)
    panels = []
    for z in FIG4_HEIGHTS:
        for tilt, label in FIG4_TILTS:
            R = fig4_rotation(tilt)
            poses = lambda xs, R=R, z=z: P.encode(  # noqa: E731
                np.broadcast_to(R, (len(xs) ** 2, 3, 3)),
                np.c_[
                    np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2),
                    np.full(len(xs) ** 2, z),
                ],
            )
            xf, xc = poses(fx), poses(cx)
            truth = ik_feasible(robot, xc, cfg.ik, e.fig4_restarts, cfg.negatives.max_iters, rng)
            clf_c, dens_c = model.feasible(xc), model.log_density(xc) >= model.rho_x
            panels.append(
                {
                    "name": f"{label}, z={z:.2f}",
                    "title": f"{label}, z = {z:.2f} m",
                    "fine_x": fx,
                    "coarse_x": cx,
                    "classifier": model.feasible(xf).reshape(fine, fine),
                    "density": (model.log_density(xf) >= model.rho_x).reshape(fine, fine),
                    "truth": truth.reshape(len(cx), len(cx)),
                    "n_truth": int(truth.size),
                    "classifier_agreement": float((clf_c == truth).mean()),
                    "density_agreement": float((dens_c == truth).mean()),
                }
            )
    return panels


def write_poses_rrd(path: Path, robot, x: np.ndarray, qs: np.ndarray, ok: np.ndarray) -> None:
    """Each target with the robot drawn in each of its verified solutions (solve())."""
    from pipeline.recording.rerun_rec import poses_recording

    poses_recording(path, robot, x, qs, ok)


def write_arms_figure(path: Path, robot, shown: dict) -> None:
    """Fig. 2 with arms: the first shown pose's k solutions, drawn as link skeletons."""
    import torch

    from pipeline.kinematics.chain import TorchChain

    q, ok = shown["q"][0], shown["ok"][0]
    joints = TorchChain(robot.chain).joint_positions(torch.as_tensor(q)).numpy()
    figures.arms(
        path,
        joints,
        shown["x"][0, :3],
        ok,
        f"solve(x, k={len(q)}): {int(ok.sum())} verified solutions of one test pose "
        f"(mean pairwise distance {metrics.diversity(q[None])['mean_pairwise_rad']:.2f} rad)",
    )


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
    restarts: int = 200,
    radius: float = 0.3,
) -> dict:
    """Distinct solutions of each pose by ``restarts``-restart IK (every converged,
    collision-free restart, clustered at ``radius`` rad) and how many of them solve(x, k)
    covers with a verified solution within ``radius``; also for 4k solutions and at 1 rad
    (the coarse branches of the solution family)."""
    from pipeline.ik.dls import IKOptions

    k, seed, iters = cfg.evaluate.k, cfg.evaluate.seed, max(cfg.evaluate.refine_iters)
    opts = IKOptions.from_config(cfg.ik, max_iters=200)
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


def solve_vs_peers(cfg: Config, model, robot, x: np.ndarray, chk) -> dict:
    """solve() against GeoFIK (the closed form, the Panda only) and TRAC-IK on the same
    reachable poses, all verified by the same checks: success, ms for one pose (the first
    ``evaluate.query_poses``) and ms/pose in a batch of 512."""
    from pipeline import latency
    from pipeline.baselines import tracik as T

    e = cfg.evaluate
    xs, xb = x[: e.query_poses], x[:512]
    out = latency.solve_costs(model, xs, e.k, seed=e.seed, batch=len(xb))
    geo = latency.geofik_costs(robot, model._verifier, cfg.ik, xs, e.k)
    if geo is not None:
        g = latency.geofik_costs(robot, model._verifier, cfg.ik, xb, 1)
        geo["batch_ms_per_pose"] = g["k1_median_ms"] if g else float("nan")
        out["geofik"] = geo
        out["solve_k1_over_geofik_single"] = (
            out["solve_k1"]["median_ms"] / geo["first_solution_median_ms"]
        )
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


def query_cost(cfg: Config, model, x_sets: np.ndarray, feas_timing: dict) -> dict:
    """Section 4: one question at a time. feasible() one query quiet and beside a busy
    neighbour, the classifier's paths (torch eager vs ONNX Runtime) by batch size, and the
    goals of the query-cost issue checked against what was measured in this run."""
    from pipeline import latency

    e = cfg.evaluate
    out = {
        "feasible": feas_timing,
        "classifier_paths": latency.classifier_paths(model, x_sets, e.query_repeats),
    }
    if e.load_probe:
        out["under_load"] = latency.under_load(model, x_sets, e.query_repeats)
    return out


def redundancy(cfg: Config, model, robot, solver, x_te: np.ndarray, chk, rng) -> tuple[dict, dict]:
    """Section 3 of the evaluation: (metrics, the poses shown in Fig. 2 and poses.rrd)."""
    e = cfg.evaluate
    out = {"samples": raw_samples(cfg, model, robot, solver, x_te[: e.inverse_poses], chk)}
    xd = x_te[: e.diversity_poses]
    out["coverage"] = ik_coverage(cfg, model, robot, solver, xd, chk, rng)
    out["solve"] = solve_vs_peers(cfg, model, robot, x_te, chk)
    sol = model.solve(xd[:3], k=e.k, seed=e.seed)
    return out, {"x": xd[:3], "q": sol.q, "ok": sol.ok}


def _strip_curves(res: dict) -> dict:
    out = json.loads(json.dumps(res))
    for name in ("box", "near"):
        for k in ("model", "density_rule", "sphere_baseline"):
            if name in out["feasibility"]:
                roc = out["feasibility"][name][k].pop("roc")
                out["feasibility"][name][k]["auc"] = roc["auc"]
    return out


def _row(name: str, r: dict, auc: float | None = None) -> str:
    a = f"  AUC {auc:.3f}" if auc is not None else ""
    return (
        f"  {name:<40} TPR {r['TPR']:.3f}  TNR {r['TNR']:.3f}  bal {r['balanced_accuracy']:.3f}{a}"
    )


def feasibility_lines(f: dict, rho_x: float) -> list[str]:
    """The feasibility table: per set, the model beside the density rule, sphere, TRAC-IK."""
    lines = [f"evaluate: feasibility (density rule threshold rho_x = {rho_x:.2f})"]
    for name in ("box", "near"):
        if name not in f:
            continue
        s = f[name]
        lines += [
            f" {name} set ({s['model']['n_pos']} feasible, {s['model']['n_neg']} infeasible): {s['file']}",
            _row("model", s["model"], s["model"]["roc"]["auc"]),
            _row("model, within reach bound", s["model_near"]),
            _row("density rule (paper), all", s["density_rule"], s["density_rule"]["roc"]["auc"]),
            _row(
                f"sphere r={s['sphere_baseline']['radius_m']:.2f} m (fit on this set)",
                s["sphere_baseline"],
            ),
        ]
        if "tracik" in s:
            t = s["tracik"]
            lines.append(_row(f"TRAC-IK ({t['n']} poses, {t['ms_per_pose']:.2f} ms/pose)", t))
    t = f["timing"]
    lines.append(
        f"  TPR on the babble test split: {f['test_split_TPR']:.3f} "
        f"(density rule {f['test_split_TPR_density_rule']:.3f})"
    )
    cost = (
        f"  feasible(): {t['batch_4096_ms_per_pose'] * 1e3:.1f} us/pose batched, one query "
        f"{t['single_ms']:.3f} ms"
    )
    if "tracik_ms_per_pose" in t:
        cost += (
            f"; TRAC-IK {t['tracik_ms_per_pose']:.2f} ms/pose, {t['tracik_over_model_batched']:.0f}x"
            f" the batched cost, {t['tracik_over_model_single']:.1f}x one query"
        )
    return [*lines, cost]


def redundancy_lines(r: dict) -> list[str]:
    s, c, v = r["samples"], r["coverage"], r["solve"]
    its = list(s["converged_fraction"])
    lines = [
        f"redundancy: {s['k']} raw samples per pose of the flow ({s['poses']} poses), by true FK:",
        "  position median {:.1f} mm p95 {:.1f} mm | rotation median {:.2f} deg p95 {:.1f} deg; "
        "within limits {:.3f}, collision-free {:.3f}".format(
            s["pos_mm"]["median"],
            s["pos_mm"]["p95"],
            s["rot_deg"]["median"],
            s["rot_deg"]["p95"],
            s["within_limits"],
            s["collision_free"],
        ),
        f"  diversity: mean pairwise joint distance {s['diversity']['mean_pairwise_rad']:.2f} rad raw, "
        f"{c['model_diversity_refined']:.2f} rad after solve() (numerical IK "
        f"{c['numerical_ik_diversity']['mean_pairwise_rad']:.2f})",
        "  all samples converged after LM iterations "
        + ", ".join(f"{i}: {s['converged_fraction'][i]:.3f}" for i in its),
        f"  coverage of {c['restarts']}-restart IK's distinct solutions ({c['ik_distinct_per_pose']:.1f} per pose "
        f"at {c['radius_rad']} rad): {c['coverage']:.3f} with k={c['k']} ({c['model_verified_per_pose']:.1f} verified "
        f"per pose), {c['coverage_4k']:.3f} with k={4 * c['k']}; at 1 rad ({c['ik_distinct_per_pose_1rad']:.1f} per pose) "
        f"{c['coverage_1rad']:.3f}",
    ]
    for key, kv in v.items():
        if key.startswith("solve_k") and isinstance(kv, dict):
            lines.append(
                f"  {key.replace('_', '(') + ')':<11} on {v['poses']} poses one at a time: success "
                f"{kv['success']:.3f}, median {kv['median_ms']:.3f} ms (p99 {kv['p99_ms']:.2f}); "
                f"batched {kv['batch_ms_per_pose']:.3f} ms/pose"
                + (
                    f"; TRAC-IK {kv['tracik_over_batched']:.1f}x / {kv['tracik_over_single']:.1f}x slower"
                    if "tracik_over_batched" in kv
                    else ""
                )
            )
    if "geofik" in v:
        g = v["geofik"]
        lines.append(
            f"  GeoFIK (closed form, {g['q7_steps']} q7 values, same checks): success {g['success']:.3f}, "
            f"first solution {g['first_solution_median_ms']:.3f} ms median, batched "
            f"{g['batch_ms_per_pose']:.3f} ms/pose; solve(k=1) one pose is "
            f"{v['solve_k1_over_geofik_single']:.1f}x it"
        )
    if "tracik" in v:
        lines.append(
            f"  TRAC-IK on the same poses: success {v['tracik']['success']:.3f}, "
            f"{v['tracik']['ms_per_pose']:.3f} ms/pose"
        )
    return lines


def query_lines(qc: dict) -> list[str]:
    f = qc["feasible"]
    lines = [
        f"query cost: feasible() one query median {f['single']['median_ms'] * 1e3:.1f} us, p99 "
        f"{f['single']['p99_ms'] * 1e3:.1f} us; batched {f['batch_4096_ms_per_pose'] * 1e3:.2f} us/pose; "
        f"one query = batched on all {f['poses']} evaluation poses: {f['single_equals_batched']}"
    ]
    if "under_load" in qc:
        u = qc["under_load"]
        lines.append(
            f"  beside a busy 2-thread neighbour: median {u['median_ratio']:.2f}x, p99 "
            f"{u['p99_ratio']:.2f}x of quiet"
        )
    for n, row in qc["classifier_paths"].items():
        lines.append(
            f"  {n}: torch eager {row['torch_eager_us']:.0f} us, ONNX Runtime 1 thread "
            f"{row['ort_1_thread_us']:.0f} us, 2 threads {row['ort_2_threads_us']:.0f} us "
            f"(feasible() takes {row['feasible_path']})"
        )
    return lines


def print_summary(res: dict, fh) -> None:
    inv, t = res["inverse"], res["timing"]
    lines = [
        *feasibility_lines(res["feasibility"], res["rho_x"]),
        "inverse map on test poses (true FK):",
        "  I(x,0): position median {:.1f} mm p95 {:.1f} mm | rotation median {:.1f} deg p95 {:.1f} deg".format(
            inv["I(x,0)"]["pos_mm"]["median"],
            inv["I(x,0)"]["pos_mm"]["p95"],
            inv["I(x,0)"]["rot_deg"]["median"],
            inv["I(x,0)"]["rot_deg"]["p95"],
        ),
        "  within limits {:.3f}, collision-free {:.3f}".format(
            inv["within_limits"], inv["collision_free"]
        ),
        "  converged (1 mm / 0.01 rad) after k refinement iterations:",
        "    k      " + "  ".join(f"{k:>6}" for k in inv["converged_fraction"]["model"]),
        "    I(x,0) "
        + "  ".join(f"{v:>6.3f}" for v in inv["converged_fraction"]["model"].values()),
        "    random "
        + "        "
        + "  ".join(f"{v:>6.3f}" for v in inv["converged_fraction"]["random"].values()),
        *redundancy_lines(res["redundancy"]),
        *query_lines(res["query_cost"]),
        f"timing on {t['device']}: single query {t['model_single_ms']:.3f} ms, batch 512 "
        f"{t['model_batch_512_ms']:.2f} ms, batch 1e4 {t['model_batch_10000_ms']:.1f} ms",
        f"  multi-start numerical IK: {t['numerical_ik_ms_per_pose']:.2f} ms/pose "
        f"(success {t['numerical_ik_success']:.3f}); model is {t['model_vs_ik_per_pose_speedup']:.0f}x "
        f"faster per pose in a batch of 512; one query {t['model_single_vs_ik_speedup']:.1f}x faster than IK on one pose "
        f"({t['numerical_ik_single_pose_ms']:.2f} ms)",
    ]
    print("\n".join(lines), file=fh)
