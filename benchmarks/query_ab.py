"""Two models, one process, one query at a time, interleaved: the ratio of their costs.

    python benchmarks/query_ab.py --a OLD_RUN --b runs/default [--a-rev REV]
        [--k 1 8] [--poses 200] [--rounds 3]

On a shared machine the speed moves by up to 2x from one minute to the next, so two runs
timed one after the other compare the machine, not the models. Here each query is asked of
A and of B in turn (the order alternating), in one process, so both see the same machine:
the ratio B/A holds where the absolute figures do not. Per k: solve() of one pose (median,
p90, success), whether A and B answered alike, and, right after each solve, one
feasible() query (what a planner that asks both pays; its caches are those the solve
left). The poses are evaluate's: the babble test split's, those that solve(k=8) of model B
finds (reachable), the first ``--poses``.

``--a-rev REV``: model A runs this repository's ``pipeline`` package as it was at git
revision REV (imported beside this checkout's as ``pipeline_a``), to compare a change of
the code as well as, or instead of, the models (``--a`` and ``--b`` may be the same run).
REV's own C kernels (every ``pipeline/**/*.c`` there) are compiled for it with the system
C compiler, wherever they lay at REV and whatever they held.
"""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys
import sysconfig
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CFLAGS = ["-O3", "-fno-math-errno", "-shared", "-fPIC"]  # as pyproject.toml builds them


def _package_at(rev: str, dest: Path):
    """``pipeline`` at git revision ``rev``, unpacked under ``dest`` as ``pipeline_a`` (its
    imports renamed) with its C kernels compiled: the module ``pipeline_a.models.api``."""
    git = lambda *a: subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True)  # noqa: E731
    if git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}").returncode != 0:
        raise SystemExit(f"--a-rev {rev}: not a revision here")
    archive = git("archive", "--format=tar", rev, "pipeline")
    if archive.returncode != 0:
        raise SystemExit(f"--a-rev {rev}: {archive.stderr.decode().strip()}")
    with tarfile.open(fileobj=BytesIO(archive.stdout)) as tar:
        tar.extractall(dest, filter="data")
    pkg = dest / "pipeline_a"
    (dest / "pipeline").rename(pkg)
    for py in pkg.rglob("*.py"):
        text = re.sub(r"\b(from|import) pipeline\b", r"\1 pipeline_a", py.read_text())
        py.write_text(re.sub(r"([\"'])pipeline\.", r"\1pipeline_a.", text))
    for c in pkg.rglob("*.c"):
        _compile(c, c.with_name(c.stem + sysconfig.get_config_var("EXT_SUFFIX")))
    sys.path.insert(0, str(dest))
    return importlib.import_module("pipeline_a.models.api")


def _compile(src: Path, out: Path) -> None:
    """One C extension module, as pip builds the package's (pyproject.toml's flags)."""
    inc = sysconfig.get_paths()["include"]
    cmd = ["cc", *CFLAGS, f"-I{inc}", str(src), "-o", str(out), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"--a-rev: cannot compile {src.name}: {done.stderr.strip()[:400]}")


def _poses(model, babble: str, n: int) -> np.ndarray:
    """The first n reachable poses of the babble test split (found by solve(k=8))."""
    from pipeline.data import shards as sh

    _, x = sh.read_split(sh.read_manifest(babble), "test", limit=4 * n)
    x = x.astype(np.float64)
    return x[model.solve(x, k=8).found][:n]


def compare(models: dict, xs: np.ndarray, k: int, rounds: int) -> dict:
    """{name: (solve ms per call, found per call, feasible us per call)} over rounds x xs,
    and how many calls A and B answered alike (the same q and ok), how many with the same
    ok, and the largest joint difference (rad) among those (float32 engines that sum in
    another order draw the same candidates to ~1e-5, and LM refines them to nearby q)."""
    for m in models.values():  # warm: sessions, lazy collision models, both sizes
        m.solve(xs[:2], k=k)
        m.solve(xs[:64], k=k)
    out = {name: ([], [], []) for name in models}
    names, alike, same_ok, dq = list(models), 0, 0, 0.0
    for _ in range(rounds):
        for i in range(len(xs)):
            sols = {}
            for name in names if i % 2 else names[::-1]:
                t = time.perf_counter()
                sols[name] = models[name].solve(xs[i : i + 1], k=k)
                t1 = time.perf_counter()
                models[name].feasible(xs[i : i + 1])
                t2 = time.perf_counter()
                out[name][0].append((t1 - t) * 1e3)
                out[name][1].append(bool(sols[name].found[0]))
                out[name][2].append((t2 - t1) * 1e6)
            a, b = sols["A"], sols["B"]
            alike += bool(np.array_equal(a.q, b.q) and np.array_equal(a.ok, b.ok))
            if np.array_equal(a.ok, b.ok):
                same_ok += 1
                dq = max(dq, float(np.abs(a.q - b.q)[a.ok].max(initial=0.0)))
    return out | {"alike": alike, "same_ok": same_ok, "max_dq": dq}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="run directory of model A (the baseline)")
    ap.add_argument("--b", default="runs/default", help="run directory of model B")
    ap.add_argument("--a-rev", default=None, help="git revision whose pipeline code A runs")
    ap.add_argument("--babble", default="data/babble")
    ap.add_argument("--k", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()

    from pipeline.models.api import ReachabilityModel

    with tempfile.TemporaryDirectory() as tmp:  # A's package is imported lazily: kept to the end
        api_a = _package_at(a.a_rev, Path(tmp)) if a.a_rev else None
        models = {
            "A": (api_a.ReachabilityModel if api_a else ReachabilityModel).load(a.a, device="cpu"),
            "B": ReachabilityModel.load(a.b, device="cpu"),
        }
        if api_a:
            _robot_keys_known_at(models["A"], importlib.import_module("pipeline_a.config"))
        report(models, a)


def _robot_keys_known_at(model, config) -> None:
    """A run saved by newer code, read by REV's: its robot section keeps only the keys REV's
    ``RobotConfig`` has. A dropped key must hold its empty value (null, [], {}), else the
    arm would differ and the comparison is refused."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(config.RobotConfig)}
    robot = model.meta["config"]["robot"]
    extra = {k: v for k, v in robot.items() if k not in names}
    if any(v not in (None, [], (), {}) for v in extra.values()):
        raise SystemExit(f"--a-rev: the run's robot sets {extra}, which that revision lacks")
    model.meta["config"]["robot"] = {k: v for k, v in robot.items() if k in names}


def report(models: dict, a: argparse.Namespace) -> None:
    """Print the comparison per k (``a``: the command line)."""
    xs = _poses(models["B"], a.babble, a.poses)
    if len(xs) < 2:
        raise SystemExit(f"{a.babble}: fewer than 2 test poses that model B reaches")
    print(
        f"A = {a.a}{' at ' + a.a_rev if a.a_rev else ''}, B = {a.b}; {len(xs)} poses x {a.rounds}"
    )
    for k in a.k:
        res = compare(models, xs, k, a.rounds)
        alike, same_ok, dq = res.pop("alike"), res.pop("same_ok"), res.pop("max_dq")
        for name, (ms, found, us) in res.items():
            print(
                f"  k={k} {name}: solve median {np.median(ms):.3f} ms, p90 {np.percentile(ms, 90):.3f}, "
                f"success {np.mean(found):.3f}; feasible() after it median {np.median(us):.1f} us"
            )
        (sa, _, fa), (sb, _, fb) = res["A"], res["B"]
        print(
            f"  k={k} B/A: solve {np.median(sb) / np.median(sa):.3f}, feasible "
            f"{np.median(fb) / np.median(fa):.3f}; the same answers in {alike} of {len(sa)} calls, "
            f"the same ok in {same_ok}, their verified q at most {dq:.1e} rad apart"
        )


if __name__ == "__main__":
    main()
