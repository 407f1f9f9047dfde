"""Where one solve() goes: its one-pose time split by step, measured in place.

    python benchmarks/solve_profile.py [--run runs/default] [--validation data/validation_near.h5]
        [--poses 200] [--k 1 8] [--rounds 3]

Each step of :meth:`~pipeline.models.api.ReachabilityModel.solve` is timed where it runs, in
the loop of one-pose queries (``--poses`` reachable poses, cycled ``--rounds`` times), so
every figure includes what a query pays in this process: caches left cold by the previous
step and the previous query. Printed per k: the median of the whole call and, per step, the
mean per call (us) and its share; "other" is the call less its steps (validation, decoding,
the reach bound, the random stream, merging). The steps are the flow's draws (the ONNX
graph, and the NumPy around it), the Levenberg-Marquardt refinement (the compiled kernel,
:mod:`pipeline.ik.native`, and the call into it) and the verification (collision checks
on the hulls and, where those collide, the exact meshes, and the ranking).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from collections.abc import Callable

import numpy as np

STEPS = {  # name -> (owner, attribute), patched where the caller looks it up; nested ones
    # are inside the one above them
    "flow draws": ("sampler", "draw"),
    "  flow graph (executor or ORT)": ("runner", "run"),
    "LM refinement": ("facade", "levenberg_marquardt_rt"),
    "verification + pick": ("solve", "verify_and_pick"),
    "  collision checks": ("verifier", "collision_free"),
}


def _timed(fn: Callable, acc: list) -> Callable:
    def wrapper(*a, **kw):
        t = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            acc.append(time.perf_counter() - t)

    return wrapper


def profile(model, xs: np.ndarray, k: int, rounds: int) -> tuple[float, dict[str, float]]:
    """(median ms of one call, {step: mean us per call}) over ``rounds`` passes of xs."""
    import types

    import pipeline.solve as S
    from pipeline.models import api as facade
    from pipeline.models import inference as G

    for i in range(min(20, len(xs))):  # warm: graphs loaded, sessions made
        model.solve(xs[i : i + 1], k=k)
    runner = model._graphs[G.INVERSE_GRAPH].runner()
    owners = {
        "sampler": model._sampler,
        "runner": runner,
        "facade": facade,
        "solve": S,
        "verifier": model._verifier,
    }
    acc: dict[str, list] = defaultdict(list)
    patched = []  # (object, attribute, the function to put back; None: an instance's own)
    for name, (owner, attr) in STEPS.items():
        obj = owners[owner]
        fn = getattr(obj, attr)
        patched.append((obj, attr, fn if isinstance(obj, types.ModuleType) else None))
        setattr(obj, attr, _timed(fn, acc[name]))
    calls = []
    try:
        for _ in range(rounds):
            for i in range(len(xs)):
                t = time.perf_counter()
                model.solve(xs[i : i + 1], k=k)
                calls.append(time.perf_counter() - t)
    finally:
        for obj, attr, fn in reversed(patched):
            if fn is None:
                delattr(obj, attr)
            else:
                setattr(obj, attr, fn)
    n = len(calls)
    return float(np.median(calls) * 1e3), {s: sum(v) / n * 1e6 for s, v in acc.items()} | {
        "total (mean)": sum(calls) / n * 1e6
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--validation", default="data/validation_near.h5", help="labelled poses")
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--k", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()

    import h5py

    from pipeline.models.api import ReachabilityModel

    model = ReachabilityModel.load(a.run, device="cpu")
    with h5py.File(a.validation) as f:
        x, label = f["x"][:].astype(np.float64), f["label"][:].astype(bool)
    xs = x[label][: a.poses]
    for k in a.k:
        median, steps = profile(model, xs, k, a.rounds)
        total = steps.pop("total (mean)")
        top = sum(v for s, v in steps.items() if not s.startswith(" "))
        print(f"solve(k={k}), one pose: median {median:.3f} ms, mean {total / 1e3:.3f} ms")
        for s, v in [*((s, v) for s, v in steps.items() if v), ("other", total - top)]:
            print(f"  {s:30s} {v:8.1f} us  {v / total:6.1%}")


if __name__ == "__main__":
    main()
