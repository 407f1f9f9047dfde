"""Section 2: the inverse map I(x, 0) by true FK (pinocchio), within limits and free of
self-collision, then Levenberg-Marquardt refinement from its output against random seeds
(paper Fig. 5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import metrics
from pipeline.config import Config


@dataclass(frozen=True)
class InverseErrors:
    """Per pose, for the figures: I(x, 0)'s position (m) and rotation (rad) errors, and the
    position errors after each refinement budget from the model's and random seeds."""

    pos: np.ndarray
    rot: np.ndarray
    model: list[np.ndarray]
    random: list[np.ndarray]


def inverse_section(
    cfg: Config, model, robot, chk, xi: np.ndarray, rng
) -> tuple[dict, InverseErrors]:
    """Errors of I(x, 0) on test poses xi (N,9), then refined for each of
    ``evaluate.refine_iters`` iterations from it and from random seeds: (metrics, errors)."""
    q0 = model.inverse(xi)
    pe, re = metrics.pose_errors(robot, q0, xi)
    inv: dict = {"I(x,0)": _errors(pe, re)}
    inv["within_limits"] = float(robot.within_limits(q0, tol=1e-6).mean())  # float32 net
    inv["collision_free"] = float((~chk.in_collision(np.clip(q0, robot.lower, robot.upper))).mean())
    tol = (cfg.ik.pos_tol, cfg.ik.rot_tol)
    q_rand = robot.sample_q(rng, len(xi))
    pr0, rr0 = metrics.pose_errors(robot, q_rand, xi)
    errs = InverseErrors(pe, re, [pe], [pr0])
    conv = {
        "model": {"0": float(((pe < tol[0]) & (re < tol[1])).mean())},
        "random": {"0": float(((pr0 < tol[0]) & (rr0 < tol[1])).mean())},
    }
    for it in cfg.evaluate.refine_iters:
        for name, seed, store in (("model", q0, errs.model), ("random", q_rand, errs.random)):
            qr = model.refine(seed, xi, iters=it)
            p_, r_ = metrics.pose_errors(robot, qr, xi)
            conv[name][str(it)] = float(((p_ < tol[0]) & (r_ < tol[1])).mean())
            store.append(p_)
            if name == "model":
                inv[f"refined_{it}"] = _errors(p_, r_)
    inv["converged_fraction"] = conv
    return inv, errs


def _errors(pos: np.ndarray, rot: np.ndarray) -> dict:
    return {
        "pos_mm": metrics.error_stats(pos, 1e3),
        "rot_deg": metrics.error_stats(rot, 180 / np.pi),
    }
