"""Stage ``grasp-demo`` (paper section IV-B, Fig. 6): keep the grasp candidates the arm can
reach, with joint solutions, without iterative solving; check against numerical IK.

For each object position: candidates (generated antipodal grasps or ``--candidates``) go
to the base frame; ``feasible()`` filters them; ``inverse()`` (z = 0, as the paper) and
``solve()`` gives k refined, verified joint solutions for the kept ones (checked again by
true FK and coal here).
Every candidate is also labelled by multi-start numerical IK (the validate-negatives
solver). The truth for agreement / precision / recall is IK's label or a certificate: a kept
candidate whose solution from ``solve()`` passes the checks again here, on checkers of its
own (:func:`certified`), is feasible whether or not IK found it (IK's restarts can miss poses,
near the joint limits among them). The verdicts against IK alone are reported too
(``against_ik_alone``). Outputs go to ``<run>/grasp/``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from pipeline import grasps as G
from pipeline import metrics
from pipeline.checks import MAX_IK_STARTS, require_product
from pipeline.config import Config
from pipeline.data.jsonio import write_json
from pipeline.data.staging import output_lock, require_model, staged


def agreement(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Agreement (accuracy), precision and recall of the model's verdicts vs ground truth."""
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    tp = int((pred & truth).sum())
    fp = int((pred & ~truth).sum())
    fn = int((~pred & truth).sum())
    return {
        "agreement": float((pred == truth).mean()) if len(pred) else float("nan"),
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / (tp + fn) if tp + fn else float("nan"),
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": int((~pred & ~truth).sum()),
    }


def run(cfg: Config) -> dict:
    """The stage, holding its output's lock (``<output>.lock``) throughout: a second
    grasp-demo into the same output is refused in one line before it deletes or writes
    anything."""
    with output_lock(require_model(Path(cfg.paths.run)) / "grasp", "grasp-demo"):
        return _run(cfg)


def _run(cfg: Config) -> dict:
    from pipeline.ik.dls import IKOptions, Solver
    from pipeline.ik.multistart import solve_multistart
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.contact import SceneChecker
    from pipeline.models.api import ReachabilityModel

    g = cfg.grasp
    run_dir = Path(cfg.paths.run)
    scene = load_scene(g.scene)  # a bad scene file fails before the model loads
    model = ReachabilityModel.load(run_dir, device="cpu", robot=cfg.robot.name)
    obj = G.Cylinder(g.object_radius, g.object_height)
    cand = (
        G.load_candidates(Path(g.candidates))
        if g.candidates
        else G.generate_candidates(
            obj, g.n_azimuth, g.heights, tuple(g.elevations_deg), g.top_rolls
        )
    )
    require_product(
        {"candidates": len(cand), "objects": len(g.object_positions), "grasp.restarts": g.restarts},
        MAX_IK_STARTS,
        "fewer candidates or restarts",
    )
    robot = model.robot
    solver = Solver(robot)
    chk = SelfCollisionChecker(robot, convex_hulls=False)
    contact = None if scene is None else model._scene_verifier(scene).scene  # the exact checks
    # certificates use scene checks of their own, not the model's verifier
    fresh = None if scene is None else SceneChecker(robot, scene)
    opts = IKOptions.from_config(cfg.ik, max_iters=200)
    rng = np.random.default_rng(g.seed)
    with staged(run_dir / "grasp") as out_dir:
        report: dict = {
            "n_candidates": len(cand),
            "source": g.candidates or "generated",
            "scene": g.scene,
            "objects": [],
        }
        scenes = []
        for pos in g.object_positions:
            T_obj = np.eye(4)
            T_obj[:3, 3] = pos
            Tb = G.place(T_obj, cand)
            x = G.to_x(Tb)
            t = time.perf_counter()
            alone = model.feasible(x)
            feas = model.feasible(x, scene=scene)
            q0 = model.inverse(x)
            t_model = time.perf_counter() - t
            sol = model.solve(x[feas], k=g.k, scene=scene) if feas.any() else None  # verified
            qk = sol.q if sol is not None else np.zeros((0, g.k, robot.nq))
            seeds = robot.sample_q(rng, len(x) * g.restarts).reshape(len(x), g.restarts, robot.nq)
            t = time.perf_counter()
            gt = solve_multistart(solver, x, seeds, opts, accept=_free(chk, contact))
            t_ik = time.perf_counter() - t
            pe, re = metrics.pose_errors(robot, q0, x)
            qr = model.refine(q0, x, iters=2)
            pr, rr_ = metrics.pose_errors(robot, qr, x)
            truth = gt.found.copy()
            if sol is not None:
                truth[feas] |= sol.ok[:, 0] & certified(
                    robot, chk, fresh, cfg.ik, sol.q[:, 0], x[feas]
                )
            ok = feas & gt.found
            if feas.any():  # every diverse solution checked by true FK and coal too
                qf = qk.reshape(-1, robot.nq)
                pk, rk = metrics.pose_errors(robot, qf, np.repeat(x[feas], g.k, axis=0))
                free_k = ~chk.in_collision(np.clip(qf, robot.lower, robot.upper))
            else:
                pk = rk = np.zeros(0)
                free_k = np.zeros(0, bool)
            entry = {
                "position": list(map(float, pos)),
                "model_feasible": int(feas.sum()),
                "ik_feasible": int(gt.found.sum()),
                "certified_beyond_ik": int((truth & ~gt.found).sum()),
                **agreement(feas, truth),
                "against_ik_alone": agreement(feas, gt.found),
                "inverse_on_true_positives": {
                    "pos_mm": metrics.error_stats(pe[ok], 1e3),
                    "rot_deg": metrics.error_stats(re[ok], 180 / np.pi),
                    "refined2_pos_mm": metrics.error_stats(pr[ok], 1e3),
                    "refined2_rot_deg": metrics.error_stats(rr_[ok], 180 / np.pi),
                    "collision_free": float(
                        (~chk.in_collision(np.clip(q0[ok], robot.lower, robot.upper))).mean()
                    )
                    if ok.any()
                    else float("nan"),
                },
                "diverse_solutions_on_model_feasible": {
                    "k": g.k,
                    "pos_mm": metrics.error_stats(pk, 1e3),
                    "rot_deg": metrics.error_stats(rk, 180 / np.pi),
                    "collision_free": float(free_k.mean()) if len(free_k) else float("nan"),
                    "verified": float(sol.ok.mean()) if sol is not None else float("nan"),
                    "pose_solved": float(sol.found.mean()) if sol is not None else float("nan"),
                },
                "rejected_by_scene": scene_rejections(contact, Tb, alone, feas),
                "ms_per_candidate_model": t_model / len(x) * 1e3,
                "ms_per_candidate_ik": t_ik / len(x) * 1e3,
            }
            entry["speedup"] = entry["ms_per_candidate_ik"] / max(
                entry["ms_per_candidate_model"], 1e-9
            )
            report["objects"].append(entry)
            ok_k = sol.ok if sol is not None else np.zeros((0, g.k), bool)
            scenes.append((T_obj, Tb, feas, truth, q0, qk, ok_k, model.log_density(x)))
        write_json(out_dir / "report.json", report)
        write_scene(out_dir / "grasp.rrd", robot, obj, scenes, g.best, scene)
        write_figure(out_dir / "grasp.png", scenes, report)
    for e in report["objects"]:
        print(
            f"grasp-demo: object at {e['position']}: model keeps {e['model_feasible']}/{len(cand)}, "
            f"IK finds {e['ik_feasible']} (+{e['certified_beyond_ik']} certified beyond it); "
            f"agreement {e['agreement']:.3f} precision {e['precision']:.3f} "
            f"recall {e['recall']:.3f}; {e['ms_per_candidate_model']:.3f} ms/candidate vs IK "
            f"{e['ms_per_candidate_ik']:.2f} ms ({e['speedup']:.0f}x)",
            file=sys.stdout,
        )
    return report


def load_scene(path: str | None):
    """``grasp.scene`` (a base-frame scene: the tables the objects stand on), or None."""
    from pipeline.scene import Scene

    return None if path is None else Scene.load(path, frame="base", what="grasp.scene")


def certified(robot, chk, contact, ik, q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """q (M,nq) rad, x (M,9) -> bool (M,): each q reaches its pose within ``ik.pos_tol`` (m)
    and ``ik.rot_tol`` (rad) by pinocchio's FK, lies within the joint limits and is free of
    self-collision (``chk``) and of the scene (``contact``, None: no scene)."""
    from pipeline import metrics

    if len(q) == 0:
        return np.zeros(0, bool)
    pos, rot = metrics.pose_errors(robot, q, x)
    ok = (pos <= ik.pos_tol) & (rot <= ik.rot_tol) & robot.within_limits(q)
    ok &= ~chk.in_collision(q)
    return ok & ~contact.in_collision(q) if contact is not None else ok


def _free(chk, contact):
    """IK's accept test: free of self-collision and, with a scene, of contact with it."""
    if contact is None:
        return lambda q: ~chk.in_collision(q)
    return lambda q: ~chk.in_collision(q) & ~contact.in_collision(q)


def scene_rejections(contact, Tb: np.ndarray, alone: np.ndarray, feas: np.ndarray) -> dict | None:
    """The candidates the robot alone reaches but the scene blocks, each with its reason:
    the hand touches the scene at the grasp itself, or every arm solution found does."""
    if contact is None:
        return None
    lost = np.flatnonzero(alone & ~feas)
    hand = contact.hand_blocked(Tb[lost, :3, :3], Tb[lost, :3, 3])
    reasons = [
        "the hand touches the scene at the grasp"
        if h
        else "every arm solution found touches the scene"
        for h in hand
    ]
    return {
        "n": len(lost),
        "hand": int(hand.sum()),
        "arm": int((~hand).sum()),
        "candidates": [
            {"candidate": int(i), "reason": r} for i, r in zip(lost, reasons, strict=True)
        ],
    }


def _gripper_lines(T: np.ndarray, width: float = 0.08, depth: float = 0.05) -> list[np.ndarray]:
    """Line strips (in the base frame) of a simple parallel-jaw gripper at TCP pose T."""
    R, p = T[:3, :3], T[:3, 3]
    y, z = R[:, 1], R[:, 2]
    left, right = p + y * width / 2, p - y * width / 2
    palm_l, palm_r = left - z * depth, right - z * depth
    stem = p - z * (depth + 0.05)
    return [np.stack([left, palm_l, palm_r, right]), np.stack([(palm_l + palm_r) / 2, stem])]


def write_scene(path: Path, robot, obj: G.Cylinder, scenes, best: int, scene=None) -> None:
    """grasp.rrd: per object, the ``best`` most likely model-feasible candidates that solve()
    verified, each reached by its first verified solution."""
    from pipeline.recording.rerun_rec import grasp_recording

    shown = []
    for T_obj, Tb, feas, gt, _q0, qk, ok, lp in scenes:
        row = np.cumsum(feas) - 1  # candidate index -> its row in solve()'s output
        kept = [
            (int(i), qk[row[i]][np.flatnonzero(ok[row[i]])[0]])
            for i in np.argsort(-lp)
            if feas[i] and ok[row[i]].any()
        ][:best]
        shown.append({"T_obj": T_obj, "Tb": Tb, "feasible": feas, "truth": gt, "kept": kept})
    grasp_recording(path, robot, obj.mesh(), shown, _gripper_lines, scene)


def write_figure(path: Path, scenes, report: dict) -> None:
    from pipeline.figures import _plt, save

    plt = _plt()
    fig, axs = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 4.5))
    for ax, (_T_obj, Tb, feas, gt, *_), e in zip(
        np.atleast_1d(axs), scenes, report["objects"], strict=True
    ):
        approach = Tb[:, :3, 2]
        pts = (
            Tb[:, :3, 3] - 0.08 * approach
        )  # palm positions, so candidates spread around the object
        for mask, c, lab in (
            (feas & gt, "tab:green", "model yes, truth yes"),
            (feas & ~gt, "tab:red", "model yes, truth no"),
            (~feas & gt, "tab:orange", "model no, truth yes"),
            (~feas & ~gt, "0.6", "model no, truth no"),
        ):
            ax.scatter(pts[mask, 0], pts[mask, 2], s=12, c=c, label=f"{lab} ({int(mask.sum())})")
        ax.set_title(
            f"object at {e['position']}: agreement {e['agreement']:.2f}\n(truth: IK, or a "
            f"solution certified again: {e['certified_beyond_ik']})",
            fontsize=9,
        )
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    save(fig, path)
