"""One question at a time: the cost of feasible() and solve() per query, beside the peers.

    python benchmarks/inference.py [--run runs/default] [--validation data/validation_near.h5]
        [--poses 200] [--repeats 2000] [--no-load] [--json FILE]

The figures `pipeline evaluate` writes under ``query_cost`` (:mod:`pipeline.latency`), all
measured in this one run, in this library process (no GOMP_SPINCOUNT or OMP_* variable set
by the CLI):

1. the classifier and the flow at batch 1, 64, 4096: torch eager against the exported graph
   in the compiled executor and in ONNX Runtime on 1 and 2 intra-op threads (us per call),
   and the engine the runner picks at that size (and feasible() for the classifier);
2. ``feasible()`` one query (median, p99) over the set's poses, batched (us/pose), and
   whether one query decides every pose as the batched call does;
3. the same one query beside a busy 2-thread torch matmul neighbour, and the ratios;
4. ``solve()`` for one pose (k=1, k=8) and batched (512 poses), beside GeoFIK's closed form
   (first verified solution; 8 distinct ones) and TRAC-IK, on the set's feasible poses.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--validation", default="data/validation_near.h5", help="labelled poses")
    ap.add_argument("--poses", type=int, default=200, help="feasible poses asked one at a time")
    ap.add_argument("--repeats", type=int, default=2000, help="single feasible() queries")
    ap.add_argument("--no-load", action="store_true", help="skip the busy-neighbour run")
    ap.add_argument("--json", help="also write the figures to this file")
    a = ap.parse_args()

    import h5py
    import harness  # benchmarks/harness.py, beside this script

    from pipeline import latency
    from pipeline.baselines import tracik
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.models import inference as G
    from pipeline.models.api import ReachabilityModel

    model = ReachabilityModel.load(a.run, device="cpu")
    with h5py.File(a.validation) as f:
        x, label = f["x"][:].astype(np.float64), f["label"][:].astype(bool)
    ik = model._ik
    model.feasible(x[:1])
    res = {
        "classifier_paths": harness.graph_paths(model, x, a.repeats, G.FEASIBILITY_GRAPH),
        "flow_paths": harness.graph_paths(model, x, a.repeats, G.INVERSE_GRAPH),
        "feasible": latency.feasible_costs(model, x, a.repeats),
    }
    if not a.no_load:
        res["under_load"] = harness.under_load(model, x, a.repeats)
    xs = x[label][: a.poses]
    res["solve"] = latency.solve_costs(model, xs, 8)
    geo = latency.geofik_costs(model.robot, model._verifier, ik, xs, 8, model=model)
    if geo is not None:
        res["geofik"] = geo
        res["solve_k1_over_geofik_single"] = (
            res["solve"]["solve_k1"]["median_ms"] / geo["first_solution_median_ms"]
        )
        res["solve_k1_over_geofik_alternating"] = geo["alternating_with_solve_k1"]["ratio"]
    if tracik.available():
        tr = tracik.TracIK(
            model.robot,
            SelfCollisionChecker(model.robot, convex_hulls=False),
            ik.pos_tol,
            ik.rot_tol,
        )
        t = time.perf_counter()
        r = tr.solve(xs)
        res["tracik"] = {
            "success": float(r.found.mean()),
            "single_median_ms": float(np.median(r.seconds) * 1e3),
            "ms_per_pose": (time.perf_counter() - t) / len(xs) * 1e3,
        }
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)


if __name__ == "__main__":
    main()
