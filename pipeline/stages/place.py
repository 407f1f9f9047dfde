"""Stage ``place-base``: where should the robot stand for a set of world-frame task poses?

Scans every base candidate of the ``place`` grid with the feasibility classifier
(:mod:`pipeline.placement`), certifies the ``place.top_k`` best by ``solve()`` on every task
pose, and writes ``<place.out or run/place>/``:

- ``report.json``: the scan (candidates, queries, seconds), the certified bases best first
  (score, margin, complete or not) and, for the best, per task pose the verified q or why
  there is none;
- ``heatmap.png``: the best score over yaw at each floor position, the best base and the
  tasks marked;
- ``place.rrd``: the score map on the floor and the arm at the best base reaching each task
  pose in turn (``task`` timeline), each link mesh logged once, with a blueprint.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.config import MAX_QUERIES, MAX_SOLVES, Config, require_product
from pipeline.data.jsonio import write_json
from pipeline.data.staging import output_lock, staged
from pipeline.errors import PipelineError
from pipeline.progress import Progress

MAX_TASKS = 100_000  # task poses a --tasks file may hold (each is queried from every base)


def load_tasks(cfg: Config) -> tuple[np.ndarray, str]:
    """The task poses (T,4,4) and where they came from."""
    from pipeline.grasps import check_rigid, load_candidates
    from pipeline.placement import demo_tasks

    if cfg.place.tasks is None:
        return check_rigid(
            demo_tasks(), name="demo tasks"
        ), "demo: two cans on a table, a shelf row"
    tasks = load_candidates(Path(cfg.place.tasks), option="--tasks", limit=MAX_TASKS)
    return tasks, str(cfg.place.tasks)


def certify(model, bases: np.ndarray, T_tasks: np.ndarray, seed: int) -> list[dict]:
    """solve() (k = 1) on every task pose from each base: per base, the verified q or the
    reason for each task, and whether the placement is complete."""
    from pipeline.placement import tasks_in_base

    out = []
    for b in bases:
        x = tasks_in_base(b[None], T_tasks)
        sol = model.solve(x, k=1, seed=seed)
        far = np.isneginf(model.feasibility_score(x)) if model.classifier is not None else None
        per = []
        for i in range(len(x)):
            if sol.ok[i, 0]:
                per.append(
                    {
                        "task": i,
                        "ok": True,
                        "q": sol.q[i, 0].round(6).tolist(),
                        "pos_err_mm": float(sol.pos_err[i, 0] * 1e3),
                    }
                )
                continue
            why = (
                "beyond the reach bound"
                if far is not None and far[i]
                else "classifier: infeasible; no verified solution"
                if not sol.feasible[i]
                else "classifier: feasible, but no verified solution within solve()'s rounds"
            )
            per.append({"task": i, "ok": False, "reason": why})
        n_ok = int(sol.ok[:, 0].sum())
        out.append(
            {
                "base": {
                    "x": float(b[0]),
                    "y": float(b[1]),
                    "z": float(b[2]),
                    "yaw_deg": float(np.degrees(b[3])),
                },
                "verified": n_ok,
                "complete": n_ok == len(x),
                "tasks": per,
            }
        )
    return out


def _out_dir(cfg: Config) -> Path:
    """``place.out``, else ``<paths.run>/place``."""
    return Path(cfg.place.out) if cfg.place.out else Path(cfg.paths.run) / "place"


def run(cfg: Config) -> dict:
    """The stage, holding its output's lock (``<output>.lock``) throughout: a second
    place-base into the same output is refused in one line before it deletes or writes
    anything."""
    with output_lock(_out_dir(cfg), "place-base"):
        return _run(cfg)


def _run(cfg: Config) -> dict:
    from pipeline import figures
    from pipeline import placement as PL
    from pipeline.models.api import ReachabilityModel
    from pipeline.recording.rerun_rec import placement_recording

    pc = cfg.place
    run_dir = Path(cfg.paths.run)
    out_dir = _out_dir(cfg)
    T_tasks, source = load_tasks(cfg)  # bad input fails before the model loads
    bases = PL.base_grid(pc.x_range, pc.y_range, pc.step, pc.yaws, pc.heights)
    if len(bases) == 0:
        raise PipelineError(
            "place: the region holds no base candidates (check place.x_range, y_range, step)"
        )
    require_product(
        {"base candidates": len(bases), "task poses": len(T_tasks)},
        MAX_QUERIES,
        "a coarser place.step, fewer place.yaws or fewer tasks",
    )
    require_product(
        {"place.top_k": pc.top_k, "task poses": len(T_tasks)},
        MAX_SOLVES,
        "a smaller place.top_k or fewer tasks",
    )
    model = ReachabilityModel.load(run_dir, device="cpu", robot=cfg.robot.name)
    model.feasible(PL.tasks_in_base(bases[:1], T_tasks[:1]))  # warm-up: the graph's session
    t0 = time.perf_counter()
    with Progress(len(bases), "place-base", unit="bases") as bar:
        frac, margin = PL.scan(
            model._classify, bases, T_tasks, model.feasibility_threshold, pc.batch, bar.advance
        )
    seconds = time.perf_counter() - t0
    order = PL.rank(frac, margin)
    top = PL.distinct_positions(bases, order, pc.top_k)
    t1 = time.perf_counter()
    certified = certify(model, bases[top], T_tasks, pc.seed)
    for c, i in zip(certified, top, strict=True):
        c.update({"score": float(frac[i]), "margin": float(margin[i])})
    best = next(
        (c for c in certified if c["complete"]), max(certified, key=lambda c: c["verified"])
    )
    report = {
        "tasks": {"n": len(T_tasks), "source": source},
        "scan": {
            "candidates": len(bases),
            "queries": len(bases) * len(T_tasks),
            "seconds": seconds,
            "us_per_query": seconds / (len(bases) * len(T_tasks)) * 1e6,
            "best_score": float(frac[order[0]]),
            "bases_all_feasible": int((frac >= 1.0).sum()),
        },
        "certify_seconds": time.perf_counter() - t1,
        "best": best,
        "complete": bool(best["complete"]),
        "certified": [{k: v for k, v in c.items() if k != "tasks"} for c in certified],
    }
    b = best["base"]
    b_row = np.array([b["x"], b["y"], b["z"], np.radians(b["yaw_deg"])])
    qs = [np.array(t["q"]) if t["ok"] else None for t in best["tasks"]]
    with staged(out_dir) as stage:
        figures.placement_heatmap(
            stage / "heatmap.png", bases, frac, pc, b_row, T_tasks, best["complete"]
        )
        placement_recording(stage / "place.rrd", model.robot, bases, frac, pc, b_row, T_tasks, qs)
        write_json(stage / "report.json", report)
    print(
        f"place-base: {len(bases):,} bases x {len(T_tasks)} tasks = {report['scan']['queries']:,} "
        f"queries in {seconds:.2f} s ({report['scan']['us_per_query']:.2f} us each); best score "
        f"{report['scan']['best_score']:.3f}, {report['scan']['bases_all_feasible']:,} bases with every task feasible"
    )
    for c in certified:
        cb = c["base"]
        print(
            f"  base ({cb['x']:+.2f}, {cb['y']:+.2f}, {cb['z']:.2f}) m, yaw {cb['yaw_deg']:6.1f} deg: "
            f"score {c['score']:.3f}, solve() verified {c['verified']}/{len(T_tasks)}"
            + (" (complete)" if c["complete"] else "")
        )
    print(f"  -> {out_dir}")
    return report
