"""Section 6 (with ``evaluate.scene``): reachability in a scene, on poses labelled in it.

``feasible(x, scene=)`` against the scene labels (TPR, TNR, the share of wrong "yes") beside
today's robot-alone ``feasible(x)``; ``solve(x, k=1, scene=)``'s share of the scene-feasible
poses, every ``ok`` checked again by checkers built here; the cost of one pose (median, p90,
scene-feasible and -infeasible apart) and batched per pose; with GeoFIK (the Panda), the
closed form with the same scene checks: its first solution and the sweep it needs for "no".
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.errors import PipelineError


def rates(pred: np.ndarray, truth: np.ndarray) -> dict:
    """TPR, TNR and the share of wrong "yes" of decisions ``pred`` against ``truth``."""
    tp, fp = int((pred & truth).sum()), int((pred & ~truth).sum())
    tn, fn = int((~pred & ~truth).sum()), int((~pred & truth).sum())
    return {
        "TPR": tp / max(1, tp + fn),
        "TNR": tn / max(1, tn + fp),
        "wrong_yes": fp / max(1, tp + fp),
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
    }


def unverified(robot, scene, ik, q: np.ndarray, x: np.ndarray) -> int:
    """How many solutions q (M,nq) for poses x (M,9) fail a check (exact FK within the
    tolerances, joint limits, self-collision, contact with ``scene``), by checkers built
    here, not the model's."""
    from pipeline import metrics
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.contact import SceneChecker

    if len(q) == 0:
        return 0
    pe, re = metrics.pose_errors(robot, q, x)
    bad = (pe > ik.pos_tol + 1e-9) | (re > ik.rot_tol + 1e-9) | ~robot.within_limits(q)
    bad |= SelfCollisionChecker(robot, convex_hulls=False).in_collision(q)
    bad |= SceneChecker(robot, scene).in_collision(q)
    return int(bad.sum())


def ms(seconds: np.ndarray) -> dict:
    """{n, median_ms, p90_ms} of per-pose times."""
    if len(seconds) == 0:
        return {"n": 0}
    return {
        "n": len(seconds),
        "median_ms": float(np.median(seconds) * 1e3),
        "p90_ms": float(np.percentile(seconds, 90) * 1e3),
    }


def one_at_a_time(fn, x: np.ndarray) -> np.ndarray:
    """Seconds of fn(pose (1,9)) for each pose."""
    out = np.empty(len(x))
    for i in range(len(x)):
        t = time.perf_counter()
        fn(x[i : i + 1])
        out[i] = time.perf_counter() - t
    return out


def load(cfg):
    """(scene, x, truth, labelled scene) of ``evaluate.scene`` and ``evaluate.scene_set``:
    the set must have been labelled in ``evaluate.scene_labels`` (default: the scene
    itself; a sensed cloud is asked, its true solids labelled), by its ``scene_digest``,
    for the model's robot."""
    from pipeline.data.validation import read_labelled
    from pipeline.scene import Scene

    e = cfg.evaluate
    scene = Scene.load(e.scene, frame="base", what="evaluate.scene")
    truth_file = e.scene if e.scene_labels is None else e.scene_labels
    truth_scene = (
        scene
        if e.scene_labels is None
        else Scene.load(truth_file, frame="base", what="evaluate.scene_labels")
    )
    data = read_labelled(e.scene_set, robot=cfg.robot.name)
    if str(data["attrs"].get("scene_digest", "")) != truth_scene.digest():
        raise PipelineError(
            f"evaluate.scene_set {e.scene_set}: not labelled in the scene {truth_file} "
            f"(label it: pipeline validate-negatives --scene {truth_file} --out {e.scene_set})"
        )
    x, truth = np.asarray(data["x"], np.float64), np.asarray(data["label"]).astype(bool)
    return scene, x, truth, truth_scene


def scene_section(cfg, model, loaded) -> dict:
    """The scene metrics (module docstring) of ``loaded`` = :func:`load`'s (scene, x, truth,
    labelled scene): every ``ok`` is checked against the labelled scene (the true solids)."""
    from pipeline.baselines import geofik as GF
    from pipeline.config import IKConfig

    scene, x, truth, truth_scene = loaded
    ik = IKConfig(**model.config["ik"])
    model.feasible(x[:1], scene=scene)  # the scene's checkers, built once
    t = time.perf_counter()
    yes = model.feasible(x, scene=scene)
    batched = (time.perf_counter() - t) / max(1, len(x))
    sol = model.solve(x, k=1, scene=scene)
    ok = sol.ok[:, 0]
    n = min(len(x), cfg.evaluate.scene_query_poses)
    one = one_at_a_time(lambda p: model.feasible(p, scene=scene), x[:n])
    res = {
        "file": str(cfg.evaluate.scene),
        "set": str(cfg.evaluate.scene_set),
        "labelled_in": str(cfg.evaluate.scene_labels or cfg.evaluate.scene),
        "objects": len(scene),
        "poses": len(x),
        "feasible_in_scene": float(truth.mean()) if len(x) else float("nan"),
        "model": rates(yes, truth),
        "model_without_scene": rates(model.feasible(x), truth),
        "solve_k1_found": float(ok[truth].mean()) if truth.any() else float("nan"),
        "solve_k1_ok_unverified": unverified(model.robot, truth_scene, ik, sol.q[ok, 0], x[ok]),
        "one_pose": {
            "all": ms(one),
            "feasible": ms(one[truth[:n]]),
            "infeasible": ms(one[~truth[:n]]),
        },
        "batched_ms_per_pose": batched * 1e3,
    }
    if GF.available(model.robot):  # the closed form with the same checks, the same poses
        from pipeline.solve import Verifier

        v = Verifier(model.robot).with_scene(scene)
        g = GF.GeoFIK(model.robot, v, ik.pos_tol, ik.rot_tol).solve(x[:n], k=1)
        res["geofik"] = {
            "first_solution_feasible": ms(g.first_seconds[truth[:n] & g.found]),
            "sweep_infeasible": ms(g.seconds[~truth[:n]]),
            "agreement_with_labels": float((g.found == truth[:n]).mean()),
        }
    return res
