"""Two models, one process, one query at a time, interleaved: the ratio of their costs.

    python benchmarks/query_ab.py --a OLD_RUN --b runs/default [--a-solve OLD_SOLVE_PY]
        [--k 1 8] [--poses 200] [--rounds 3]

On a shared machine the speed moves by up to 2x from one minute to the next, so two runs
timed one after the other compare the machine, not the models. Here each query is asked of
A and of B in turn (the order alternating), in one process, so both see the same machine:
the ratio B/A holds where the absolute figures do not. Per k: solve() of one pose (median,
p90, success) and, right after each solve, one feasible() query (what a planner that asks
both pays; its caches are those the solve left). The poses are evaluate's: the babble test
split's, those that solve(k=8) of model B finds (reachable), the first ``--poses``.

``--a-solve FILE``: a ``pipeline/solve.py`` of another checkout (``git show
REV:pipeline/solve.py > FILE``) whose ``verify_and_pick`` model A uses, to compare a change
of the verification too (B uses this checkout's).
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import numpy as np


def _verify_of(path: str | None):
    """verify_and_pick of the solve.py at path (None: this checkout's)."""
    import pipeline.solve as S

    if path is None:
        return S.verify_and_pick
    spec = importlib.util.spec_from_file_location("solve_a", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.verify_and_pick


def _poses(model, babble: str, n: int) -> np.ndarray:
    """The first n reachable poses of the babble test split (found by solve(k=8))."""
    from pipeline.data import shards as sh

    _, x = sh.read_split(sh.read_manifest(babble), "test", limit=4 * n)
    x = x.astype(np.float64)
    return x[model.solve(x, k=8).found][:n]


def compare(models: dict, verify: dict, xs: np.ndarray, k: int, rounds: int) -> dict:
    """{name: (solve ms per call, found per call, feasible us per call)} over rounds x xs."""
    import pipeline.solve as S

    for name, m in models.items():  # warm: sessions, lazy collision models, both sizes
        S.verify_and_pick = verify[name]
        m.solve(xs[:2], k=k)
        m.solve(xs[:64], k=k)
    out = {name: ([], [], []) for name in models}
    names = list(models)
    try:
        for _ in range(rounds):
            for i in range(len(xs)):
                for name in names if i % 2 else names[::-1]:
                    S.verify_and_pick = verify[name]
                    t = time.perf_counter()
                    s = models[name].solve(xs[i : i + 1], k=k)
                    t1 = time.perf_counter()
                    models[name].feasible(xs[i : i + 1])
                    t2 = time.perf_counter()
                    out[name][0].append((t1 - t) * 1e3)
                    out[name][1].append(bool(s.found[0]))
                    out[name][2].append((t2 - t1) * 1e6)
    finally:
        S.verify_and_pick = verify["B"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="run directory of model A (the baseline)")
    ap.add_argument("--b", default="runs/default", help="run directory of model B")
    ap.add_argument("--a-solve", default=None, help="solve.py whose verify_and_pick A uses")
    ap.add_argument("--babble", default="data/babble")
    ap.add_argument("--k", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()

    from pipeline.models.api import ReachabilityModel

    models = {
        "A": ReachabilityModel.load(a.a, device="cpu"),
        "B": ReachabilityModel.load(a.b, device="cpu"),
    }
    verify = {"A": _verify_of(a.a_solve), "B": _verify_of(None)}
    xs = _poses(models["B"], a.babble, a.poses)
    if len(xs) < 2:
        raise SystemExit(f"{a.babble}: fewer than 2 test poses that model B reaches")
    print(
        f"A = {a.a}{' with ' + a.a_solve if a.a_solve else ''}, B = {a.b}; {len(xs)} poses x {a.rounds}"
    )
    for k in a.k:
        res = compare(models, verify, xs, k, a.rounds)
        for name, (ms, found, us) in res.items():
            print(
                f"  k={k} {name}: solve median {np.median(ms):.3f} ms, p90 {np.percentile(ms, 90):.3f}, "
                f"success {np.mean(found):.3f}; feasible() after it median {np.median(us):.1f} us"
            )
        (sa, _, fa), (sb, _, fb) = res["A"], res["B"]
        print(
            f"  k={k} B/A: solve {np.median(sb) / np.median(sa):.3f}, feasible {np.median(fb) / np.median(fa):.3f}"
        )


if __name__ == "__main__":
    main()
