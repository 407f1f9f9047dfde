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

from pipeline.checks import MAX_QUERIES, MAX_SOLVES, require_product
from pipeline.config import Config
from pipeline.data.jsonio import write_json
from pipeline.data.staging import output_lock, require_model, staged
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


def scene_file(cfg: Config) -> str | None:
    """``place.scene``; for the demo tasks without one, ``place.demo_scene`` (their bench)."""
    pc = cfg.place
    return pc.scene if pc.scene is not None or pc.tasks is not None else pc.demo_scene


def load_scene(cfg: Config):
    """The world-frame scene of :func:`scene_file`, or None."""
    from pipeline.scene import Scene

    path = scene_file(cfg)
    return None if path is None else Scene.load(path, frame="world", what="place.scene")


def certify(model, bases: np.ndarray, T_tasks: np.ndarray, seed: int, scene=None) -> list[dict]:
    """solve() (k = 1) on every task pose from each base, in the world-frame ``scene`` seen
    from that base when given: per base, the verified q or the reason for each task, and
    whether the placement is complete."""
    from pipeline.placement import base_transform, tasks_in_base

    out = []
    for b in bases:
        x = tasks_in_base(b[None], T_tasks)
        local = None if scene is None else scene.in_base(base_transform(b[None])[0])
        sol = model.solve(x, k=1, seed=seed, scene=local)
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
                else "every solution found touches the scene, or the hand does at the pose"
                if local is not None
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


def certify_best(
    model, bases, order, T_tasks, pc, scene, blocked: np.ndarray | None = None
) -> tuple[list[dict], np.ndarray]:
    """Certify the ``place.top_k`` best distinct positions; in a scene, where the
    classifier's ranking knows nothing of it, go on down the ranking (up to 4 x top_k
    positions) until one is complete. A base whose footprint is ``blocked`` (B,) is never
    certified. Returns the certified bases and their indices."""
    from pipeline.placement import distinct_positions

    if blocked is not None:
        order = order[~blocked[order]]
    ranked = distinct_positions(bases, order, pc.top_k if scene is None else 4 * pc.top_k)
    out, used = [], []
    for i in ranked:
        out += certify(model, bases[i : i + 1], T_tasks, pc.seed, scene)
        used.append(i)
        if len(out) >= pc.top_k and (scene is None or any(c["complete"] for c in out)):
            break
    return out, np.array(used, dtype=np.int64)


def run(cfg: Config) -> dict:
    """The stage, holding its output's lock (``<output>.lock``) throughout: a second
    place-base into the same output is refused in one line before it deletes or writes
    anything."""
    require_model(Path(cfg.paths.run))  # before the lock: a folder without a model stays as it was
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
    scene = load_scene(cfg)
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
    model = ReachabilityModel.load(
        run_dir, device="cpu", robot=cfg.robot.name, warmup=False
    )  # batches
    model.feasible(PL.tasks_in_base(bases[:1], T_tasks[:1]))  # warm-up: the graph's session
    t0 = time.perf_counter()
    with Progress(len(bases), "place-base", unit="bases") as bar:
        frac, margin = PL.scan(
            model._classify, bases, T_tasks, model.feasibility_threshold, pc.batch, bar.advance
        )
    seconds = time.perf_counter() - t0
    blocked = np.zeros(len(bases), bool)
    if scene is not None:  # a base whose own footprint touches the scene cannot stand there
        from pipeline.kinematics.contact import footprint_blocked

        blocked = footprint_blocked(model.robot, scene, PL.base_transform(bases))
        frac, margin = np.where(blocked, -1.0, frac), np.where(blocked, -5.0, margin)
        if blocked.all():
            raise PipelineError(
                f"place: every one of the {len(bases):,} base candidates stands in the scene "
                f"{scene_file(cfg)} (its footprint touches an object); move the region or the scene"
            )
    order = PL.rank(frac, margin)
    t1 = time.perf_counter()
    certified, top = certify_best(model, bases, order, T_tasks, pc, scene, blocked)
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
        "scene": None
        if scene is None
        else {
            "file": str(scene_file(cfg)),
            "objects": len(scene),
            "bases_blocked": int(blocked.sum()),
        },
        "best": best,
        "complete": bool(best["complete"]),
        "certified": [{k: v for k, v in c.items() if k != "tasks"} for c in certified],
    }
    b = best["base"]
    b_row = np.array([b["x"], b["y"], b["z"], np.radians(b["yaw_deg"])])
    qs = [np.array(t["q"]) if t["ok"] else None for t in best["tasks"]]
    with staged(out_dir) as stage:
        figures.placement_heatmap(
            stage / "heatmap.png",
            bases,
            np.maximum(frac, 0.0),
            pc,
            b_row,
            T_tasks,
            best["complete"],
        )
        placement_recording(
            stage / "place.rrd",
            model.robot,
            bases,
            np.maximum(frac, 0.0),
            pc,
            b_row,
            T_tasks,
            qs,
            scene,
        )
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
