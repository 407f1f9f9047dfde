"""Base placement's scan: 1e4 base candidates x 100 task poses by the feasibility classifier,
and the same scan by multi-start IK on a subsample of bases, in one run.

    python benchmarks/place_base.py [--run runs/default] [--bases 10000] [--ik-bases 30]
        [--restarts 64]

Prints the classifier's wall time for the 1e6 queries, multi-start IK's time per query on
the subsample (extrapolated to the whole scan), the ratio, and the agreement of the two on
the subsample (per query, and of the per-base scores).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--bases", type=int, default=10_000)
    ap.add_argument("--tasks", type=int, default=100, help="task poses (the demo set, cycled)")
    ap.add_argument("--ik-bases", type=int, default=30, help="bases also scanned by IK")
    ap.add_argument("--restarts", type=int, default=64)
    a = ap.parse_args()

    from pipeline import placement as PL
    from pipeline.models.api import ReachabilityModel
    from pipeline.reachmap import ik_feasible

    model = ReachabilityModel.load(a.run, device="cpu")
    rng = np.random.default_rng(0)
    tasks = PL.demo_tasks()[np.arange(a.tasks) % len(PL.demo_tasks())]
    bases = np.c_[
        rng.uniform(-0.6, 0.7, a.bases),
        rng.uniform(-1.0, 1.0, a.bases),
        np.zeros(a.bases),
        rng.uniform(0, 2 * np.pi, a.bases),
    ]
    model.feasible(PL.tasks_in_base(bases[:1], tasks[:1]))
    t = time.perf_counter()
    frac, _ = PL.scan(model._classify, bases, tasks, model.feasibility_threshold)
    model_s = time.perf_counter() - t
    sub = rng.choice(a.bases, a.ik_bases, replace=False)
    x = PL.tasks_in_base(bases[sub], tasks)
    t = time.perf_counter()
    ik = ik_feasible(model.robot, x, model._ik, a.restarts, 200, rng)
    ik_s = time.perf_counter() - t
    pred = model.feasible(x)
    ik_frac = ik.reshape(a.ik_bases, a.tasks).mean(1)
    n = a.bases * a.tasks
    res = {
        "queries": n,
        "model_seconds": model_s,
        "model_us_per_query": model_s / n * 1e6,
        "ik_queries": len(x),
        "ik_ms_per_query": ik_s / len(x) * 1e3,
        "ik_seconds_whole_scan_extrapolated": ik_s / len(x) * n,
        "ik_over_model_per_query": (ik_s / len(x)) / (model_s / n),
        "agreement_per_query": float((pred == ik).mean()),
        "score_error_mean": float(np.abs(frac[sub] - ik_frac).mean()),
        "score_error_max": float(np.abs(frac[sub] - ik_frac).max()),
    }
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
