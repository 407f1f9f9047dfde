"""Cold start: the first and the second call of every batch size after ``load()``.

    python benchmarks/cold_start.py [--run runs/default] [--max-rows 40] [--no-warmup]

Loads the model (timing ``load()``, which builds the engines by default: ``warmup()``),
then for each batch size n from 1 to ``--max-rows``: ``feasible()`` and ``solve(k=1)`` of
n reachable poses, three times each on the same poses (the warm time: the faster of the
second and the third call). Prints the load time and,
per call kind, the largest ratio of a first call to the second call of its size (the goal:
no call after load() over 3x its warm time), and the sizes where it is largest.
"""

from __future__ import annotations

import argparse
import time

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
    a = ap.parse_args()

    from pipeline.models.api import ReachabilityModel

    t = time.perf_counter()
    m = ReachabilityModel.load(a.run, device="cpu", warmup=not a.no_warmup)
    print(f"load(warmup={not a.no_warmup}): {time.perf_counter() - t:.2f} s")
    robot = m.robot
    rng = np.random.default_rng(0)
    sizes = range(1, a.max_rows + 1)
    pools = {n: robot.fk(robot.sample_q(rng, n)) for n in sizes}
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
    for name, rs in ratios.items():
        worst = sorted(rs, reverse=True)[:3]
        cells = ", ".join(f"n={n}: {f:.2f} ms vs {w:.2f} ms" for _, n, f, w in worst)
        print(f"{name}: first / warm call, largest {worst[0][0]:.2f}x ({cells})")
        print(f"  median first/warm over n = 1..{a.max_rows}: {np.median([r[0] for r in rs]):.2f}x")


if __name__ == "__main__":
    main()
