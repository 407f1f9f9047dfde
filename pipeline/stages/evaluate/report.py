"""The evaluation's report: metrics.json without the curves, and the summary table."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.data.jsonio import write_json


def strip_curves(res: dict) -> dict:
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
            _row(
                f"classifier alone ({s['verified_share']:.1%} of poses verified above)",
                s["classifier"],
            ),
            _row("density rule (paper), all", s["density_rule"], s["density_rule"]["roc"]["auc"]),
            _row(
                f"sphere r={s['sphere_baseline']['radius_m']:.2f} m (fit on this set)",
                s["sphere_baseline"],
            ),
        ]
        v = s.get("solve_k1")
        if v and v["found"] is not None:
            lines.append(
                f"  solve(k=1) finds {v['found']:.4f} of its {v['n_feasible']} feasible poses; "
                f"verifies {v['verified_labelled_infeasible']} of {v['n_infeasible_tried']} "
                "labelled infeasible within reach (the labels' misses)"
            )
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
            f"{v['solve_k1_over_geofik_single']:.1f}x it, "
            f"{v['solve_k1_over_geofik_alternating']:.1f}x in alternating blocks of "
            f"{g['alternating_with_solve_k1']['block']} poses (the same moments)"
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
        f"one query = batched on all {f['poses']} evaluation poses: {f['single_equals_batched']}",
        f"  at the same moments, as long as the median query: a busy loop p99 "
        f"{f['busy_loop_same_length']['p99_ms'] * 1e3:.1f} us (the machine's preemption), a fixed "
        f"amount of work p99 {f['fixed_work_same_length']['p99_ms'] * 1e3:.1f} us (that and the "
        "core's slowdowns)",
    ]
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
        *scene_lines(res.get("scene")),
    ]
    print("\n".join(lines), file=fh)


def scene_lines(sc: dict | None) -> list[str]:
    """The scene section's lines (none without a scene)."""
    if sc is None:
        return []
    m, w, one = sc["model"], sc["model_without_scene"], sc["one_pose"]["all"]
    out = [
        f"in the scene {sc['file']} ({sc['poses']} poses of {sc['set']}, "
        f"{sc['feasible_in_scene']:.3f} feasible there):",
        f"  feasible(x, scene=): TPR {m['TPR']:.3f} TNR {m['TNR']:.3f} (wrong yes {m['wrong_yes']:.3f}); "
        f"without the scene TNR {w['TNR']:.3f} (wrong yes {w['wrong_yes']:.3f})",
        f"  solve(k=1, scene=) finds {sc['solve_k1_found']:.3f} of the feasible, "
        f"{sc['solve_k1_ok_unverified']} ok unverified; one pose median {one.get('median_ms', float('nan')):.2f} ms, "
        f"batched {sc['batched_ms_per_pose']:.3f} ms/pose",
    ]
    if "geofik" in sc:
        g = sc["geofik"]
        out.append(
            f"  GeoFIK with the scene: first solution {g['first_solution_feasible'].get('median_ms', float('nan')):.2f} ms, "
            f"sweep for no {g['sweep_infeasible'].get('median_ms', float('nan')):.2f} ms (median)"
        )
    return out


def write_report(out_dir: Path, res: dict) -> None:
    """``metrics.json`` (every number, no curves) and ``roc.json`` (the near set's ROC, or
    the box set's: where orientation decides) for ``dvc plots``."""
    write_json(out_dir / "metrics.json", strip_curves(res))
    feas = res["feasibility"]
    roc = feas.get("near", feas["box"])["model"]["roc"]
    write_json(
        out_dir / "roc.json",
        [{"fpr": f, "tpr": t} for f, t in zip(roc["fpr"], roc["tpr"], strict=True)],
    )
