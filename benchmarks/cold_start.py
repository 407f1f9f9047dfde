"""Cold start: the first and the second call of every batch size after ``load()``.

    python benchmarks/cold_start.py [--run runs/default] [--max-rows 40] [--no-warmup]
        [--out benchmarks/results/cold_start.json]

Loads the model (timing ``load()``, which builds the engines by default: ``warmup()``),
then for each batch size n from 1 to ``--max-rows``: ``feasible()`` and ``solve(k=1)`` of
n reachable poses, three times each on the same poses (the warm time: the faster of the
second and the third call). Prints the load time and,
per call kind, the largest ratio of a first call to the second call of its size (the goal:
no call after load() over 3x its warm time), and the sizes where it is largest. ``--out``
adds the figures to a JSON file under the key ``warm`` or ``cold`` (by ``--no-warmup``), the
input of docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default")
    ap.add_argument("--max-rows", type=int, default=40)
    ap.add_argument("--no-warmup", action="store_true", help="load(warmup=False): the stalls")
    ap.add_argument("--out", type=Path, default=None, help="add the figures to this JSON file")
    a = ap.parse_args()

    from pipeline.models.api import ReachabilityModel

    # the poses first, with a throwaway model: FK work between load() and the first call
    # would evict the caches and be counted as the first call's
    robot = ReachabilityModel.load(a.run, device="cpu", warmup=False).robot
    rng = np.random.default_rng(0)
    sizes = range(1, a.max_rows + 1)
    pools = {n: robot.fk(robot.sample_q(rng, n)) for n in sizes}
    t = time.perf_counter()
    m = ReachabilityModel.load(a.run, device="cpu", warmup=not a.no_warmup)
    load_s = time.perf_counter() - t
    print(f"load(warmup={not a.no_warmup}): {load_s:.2f} s")
    ratios: dict[str, list[tuple[float, int, float, float]]] = {"feasible": [], "solve(k=1)": []}
    for n in sizes:
        x = pools[n]
        calls = {"feasible": lambda p: m.feasible(p), "solve(k=1)": lambda p: m.solve(p, k=1)}
        for name, call in calls.items():
            first = _timed(lambda c=call, p=x[:n]: c(p))
            second = _timed(lambda c=call, p=x[:n]: c(p))  # the same poses: the same work
            third = _timed(lambda c=call, p=x[:n]: c(p))
            warm = min(second, third)
            ratios[name].append((first / warm, n, first * 1e3, warm * 1e3))
    # the control: a long-warm model's one-pose feasible() right after a solve() (other
    # work, as warmup() ends with): the price of caches another call displaced
    after = []
    for _ in range(7):
        m.solve(pools[2], k=2)
        after.append(_timed(lambda: m.feasible(pools[1])))
    after_ms = float(np.median(after)) * 1e3
    print(f"control: a warm feasible() of one pose right after a solve(): {after_ms:.3f} ms")
    report = {"load_s": load_s, "max_rows": a.max_rows, "feasible_after_other_work_ms": after_ms}
    for name, rs in ratios.items():
        worst = sorted(rs, reverse=True)[:3]
        cells = ", ".join(f"n={n}: {f:.2f} ms vs {w:.2f} ms" for _, n, f, w in worst)
        print(f"{name}: first / warm call, largest {worst[0][0]:.2f}x ({cells})")
        median = float(np.median([r[0] for r in rs]))
        print(f"  median first/warm over n = 1..{a.max_rows}: {median:.2f}x")
        ratio, n, first_ms, warm_ms = worst[0]
        report[name] = {"worst": ratio, "n": n, "first_ms": first_ms, "warm_ms": warm_ms}
        report[name]["median"] = median
    if a.out is not None:
        data = json.loads(a.out.read_text()) if a.out.is_file() else {}
        data["cold" if a.no_warmup else "warm"] = report
        a.out.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
