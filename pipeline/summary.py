"""The headline: at most 20 numbers a user compares between runs, taken from the full
reports (``eval/metrics.json``, ``grasp/report.json``, ``path/report.json``). Pure: dicts in, a flat dict out."""

from __future__ import annotations

import math
from typing import Any

# headline key -> (report, dotted path in it, scale): the only metrics dvc.yaml declares.
HEADLINE: dict[str, tuple[str, str, float]] = {
    "near_TPR": ("eval", "feasibility.near.model.TPR", 1.0),
    "near_TNR": ("eval", "feasibility.near.model.TNR", 1.0),
    "near_TNR_classifier": ("eval", "feasibility.near.classifier.TNR", 1.0),
    "near_verified": ("eval", "feasibility.near.verified_share", 1.0),
    "box_TPR": ("eval", "feasibility.box.model.TPR", 1.0),
    "box_TNR": ("eval", "feasibility.box.model.TNR", 1.0),
    "tracik_near_TPR": ("eval", "feasibility.near.tracik.TPR", 1.0),
    "tracik_over_feasible": ("eval", "query_cost.feasible.tracik_over_model_single", 1.0),
    "grasp_precision": ("grasp", "precision", 1.0),
    "grasp_recall": ("grasp", "recall", 1.0),
    "solve_k1_success": ("eval", "query_cost.solve.solve_k1.success", 1.0),
    "solve_k1_near": ("eval", "feasibility.near.solve_k1.found", 1.0),
    "solve_k8_success": ("eval", "query_cost.solve.solve_k8.success", 1.0),
    "solve_over_geofik": ("eval", "query_cost.solve.solve_k1_over_geofik_alternating", 1.0),
    "tracik_over_solve": ("eval", "query_cost.solve.solve_k1.tracik_over_single", 1.0),
    "tracik_over_solve_batched": ("eval", "query_cost.solve.solve_k1.tracik_over_batched", 1.0),
    "flow_mm": ("eval", "redundancy.samples.pos_mm.median", 1.0),
    "spread_rad": ("eval", "redundancy.solve.solve_k8.mean_pairwise_rad", 1.0),
    "ik_spread_rad": ("eval", "diversity.numerical_ik.mean_pairwise_rad", 1.0),
    "seam_followed": ("path", "mean_fraction", 1.0),
}
# Costs are ratios measured in the same run (these machines move 2x from minute to minute):
# the microseconds themselves stay in eval/metrics.json (query_cost).
UNITS = {
    "tracik_over_feasible": "x, TRAC-IK's one pose over one feasible() query",
    "solve_over_geofik": "x, one solve(k=1) over GeoFIK's closed form, alternating blocks",
    "tracik_over_solve": "x, TRAC-IK's one pose over one solve(k=1)",
    "tracik_over_solve_batched": "x, TRAC-IK's pose over solve(k=1)'s pose in a batch",
    "near_TNR_classifier": "the classifier alone, before feasible() verifies its unsure yes",
    "near_verified": "share of the near set's poses whose yes feasible() verified by solve()",
    "solve_k1_near": "share of the near set's IK-labelled feasible poses solve(k=1) finds",
    "flow_mm": "mm, raw flow samples (median)",
    "spread_rad": "rad, mean pairwise distance of solve()'s 8",
    "ik_spread_rad": "rad, 8 independent multi-start IK solutions",
    "seam_followed": "share of the demo seam's waypoints solve_path() follows (path-check)",
}


def _get(report: dict, dotted: str) -> Any:
    node: Any = report
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def grasp_totals(report: dict) -> dict[str, float | None]:
    """Precision and recall pooled over the grasp demo's objects (tp, fp, fn summed)."""
    objs = report.get("objects") or []
    tp, fp, fn = (sum(int(o.get(k, 0)) for o in objs) for k in ("tp", "fp", "fn"))
    return {
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
    }


def headline(evaluation: dict, grasp: dict | None, path: dict | None = None) -> dict[str, float]:
    """The headline numbers found in the reports, rounded to 4 significant digits; a
    number a report lacks (TRAC-IK or GeoFIK not installed, no grasp demo, no path-check)
    is left out."""
    reports = {"eval": evaluation, "grasp": grasp_totals(grasp or {}), "path": path or {}}
    out = {}
    for key, (src, dotted, scale) in HEADLINE.items():
        v = _get(reports[src], dotted)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            continue
        out[key] = float(f"{v * scale:.4g}")
    return out
