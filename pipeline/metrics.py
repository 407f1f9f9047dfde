"""Pure metric functions (numpy in, plain Python numbers out): classification rates, ROC,
the trivial sphere baseline, pose-error statistics, joint-space diversity."""

from __future__ import annotations

import numpy as np


def rates(pred: np.ndarray, label: np.ndarray) -> dict[str, float]:
    """TPR, TNR, balanced accuracy and counts of a boolean prediction against labels."""
    pred, label = np.asarray(pred, bool), np.asarray(label, bool)
    pos, neg = label.sum(), (~label).sum()
    tpr = float((pred & label).sum() / pos) if pos else float("nan")
    tnr = float((~pred & ~label).sum() / neg) if neg else float("nan")
    bal = float(np.nanmean([tpr, tnr])) if pos or neg else float("nan")
    return {"TPR": tpr, "TNR": tnr, "balanced_accuracy": bal, "n_pos": int(pos), "n_neg": int(neg)}


def roc(score: np.ndarray, label: np.ndarray, points: int = 200) -> dict:
    """ROC curve of ``score`` (higher = feasible) and its AUC (rank statistic, ties halved).

    Returns {"auc", "fpr", "tpr", "threshold"} with at most ``points`` curve points."""
    score, label = np.asarray(score, np.float64), np.asarray(label, bool)
    pos, neg = label.sum(), (~label).sum()
    if pos == 0 or neg == 0:
        return {"auc": float("nan"), "fpr": [], "tpr": [], "threshold": []}
    finite = score[np.isfinite(score)]
    if len(finite) < len(score):  # -inf: rejected by proof; keep the order, drop the infinity
        lo, hi = (finite.min(), finite.max()) if len(finite) else (0.0, 0.0)
        score = np.clip(np.nan_to_num(score, neginf=lo - 1.0, posinf=hi + 1.0), lo - 1.0, hi + 1.0)
    order = np.argsort(score, kind="mergesort")
    ranks = np.empty(len(score))
    s_sorted = score[order]
    # average ranks for ties
    _, start = np.unique(s_sorted, return_index=True)
    counts = np.diff(np.append(start, len(s_sorted)))
    avg = start + (counts - 1) / 2.0 + 1
    ranks[order] = np.repeat(avg, counts)
    auc = (ranks[label].sum() - pos * (pos + 1) / 2) / (pos * neg)
    thr = np.quantile(score, np.linspace(0, 1, points))[::-1]
    tpr = [float((score[label] >= t).mean()) for t in thr]
    fpr = [float((score[~label] >= t).mean()) for t in thr]
    return {"auc": float(auc), "fpr": fpr, "tpr": tpr, "threshold": [float(t) for t in thr]}


def best_sphere(dist: np.ndarray, label: np.ndarray) -> float:
    """The radius r (m) for which "feasible iff dist <= r" has the best balanced accuracy
    on (dist, label): the trivial baseline a learned model must beat."""
    dist, label = np.asarray(dist, np.float64), np.asarray(label, bool)
    cand = np.unique(np.quantile(dist, np.linspace(0, 1, 801)))
    best, r_best = -1.0, float(cand[0])
    for r in cand:
        b = rates(dist <= r, label)["balanced_accuracy"]
        if b > best:
            best, r_best = b, float(r)
    return r_best


def error_stats(err: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    """mean / median / p95 / max of an error array, multiplied by ``scale`` (unit change)."""
    e = np.asarray(err, np.float64) * scale
    if e.size == 0:
        return {
            "mean": float("nan"),
            "median": float("nan"),
            "p95": float("nan"),
            "max": float("nan"),
        }
    return {
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p95": float(np.percentile(e, 95)),
        "max": float(e.max()),
    }


def diversity(q: np.ndarray) -> dict[str, float]:
    """Spread of k solutions per pose, q (N,k,nq) rad: mean pairwise joint-space distance
    (rad) and the mean per-joint standard deviation (rad), averaged over poses."""
    q = np.asarray(q, np.float64)
    _n, k, _ = q.shape
    if k < 2:
        return {"mean_pairwise_rad": 0.0, "mean_joint_std_rad": 0.0}
    d = np.linalg.norm(q[:, :, None, :] - q[:, None, :, :], axis=-1)
    iu = np.triu_indices(k, 1)
    return {
        "mean_pairwise_rad": float(d[:, iu[0], iu[1]].mean()),
        "mean_joint_std_rad": float(q.std(axis=1).mean()),
    }


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotations Ra, Rb (N,3,3)."""
    tr = np.einsum("nij,nij->n", Ra, Rb)  # trace(Ra^T Rb)
    return np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0))


def pose_errors(robot, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation (rad) errors (N,) of joint vectors q (N,nq) against poses
    x (N,9), by pinocchio FK (the independent reference, not our batched chain)."""
    from pipeline.kinematics.pose import decode

    R, p = robot.fk_pin(q)
    Rt, pt = decode(x)
    return np.linalg.norm(p - pt, axis=1), rotation_angle(R, Rt)


def distinct_solutions(q: np.ndarray, radius: float) -> np.ndarray:
    """Greedy clustering of solutions q (M,nq) rad at ``radius`` (joint-space norm): the
    cluster representatives (C,nq), each the first solution not within ``radius`` of an
    earlier representative."""
    reps: list[np.ndarray] = []
    for qi in np.asarray(q, np.float64):
        if not reps or np.linalg.norm(np.asarray(reps) - qi, axis=1).min() >= radius:
            reps.append(qi)
    return np.asarray(reps).reshape(-1, np.shape(q)[-1])


def coverage(reference: np.ndarray, found: np.ndarray, radius: float) -> tuple[int, int]:
    """How many of the reference solutions (C,nq) have a found solution (M,nq) within
    ``radius`` rad: (covered, C)."""
    ref, f = np.asarray(reference, np.float64), np.asarray(found, np.float64)
    if len(ref) == 0 or len(f) == 0:
        return 0, len(ref)
    d = np.linalg.norm(ref[:, None, :] - f[None, :, :], axis=-1)
    return int((d.min(axis=1) < radius).sum()), len(ref)
