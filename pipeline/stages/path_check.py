"""Stage ``path-check``: can the arm follow these tool paths, and with which joint path?

Each tool path (``path.paths``, or the demo: a seam along the workbench's table, in
``path.demo_scene``) goes through :meth:`~pipeline.models.api.ReachabilityModel.solve_path`,
and ``<path.out or run/path>/`` gets:

- ``report.json``: per path whether it is followed, the share of waypoints followed, where
  and why it breaks (unreachable, jump, contact), the largest joint step, the seconds; the
  joint paths (``q`` of the followed prefix);
- ``path.rrd``: each path drawn (green where followed, grey beyond, the break marked red
  with its reason) and the arm following it, one waypoint at a time (``waypoint``
  timeline), the scene drawn once.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.config import Config
from pipeline.data.jsonio import write_json
from pipeline.data.staging import output_lock, require_model, staged
from pipeline.progress import Progress

MAX_PATHS = 10_000
MAX_WAYPOINTS = 100_000  # in all


def demo_seam(n: int = 60) -> np.ndarray:
    """(n, 9) the demo: a weld seam across the workbench's table (its top is z = 0), 0.42 m
    from (0.40, -0.15) to (0.70, 0.15) at 4 cm above it, the tool pointing down; its second
    half runs under the shelf."""
    from pipeline.kinematics.pose import pose_from_quat

    p = np.linspace([0.40, -0.15, 0.04], [0.70, 0.15, 0.04], n)
    return pose_from_quat(p, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))


def load(cfg: Config) -> tuple[np.ndarray, str, object]:
    """(paths (P,T,9), where they came from, the base-frame scene or None)."""
    from pipeline.errors import PipelineError
    from pipeline.paths import load_paths
    from pipeline.scene import Scene

    pc = cfg.path
    if pc.paths is None:
        X, source = demo_seam()[None], "demo: a seam along the workbench's table"
    else:
        X, source = load_paths(pc.paths, "path.paths"), str(pc.paths)
    if len(X) > MAX_PATHS or X.shape[0] * X.shape[1] > MAX_WAYPOINTS:
        raise PipelineError(
            f"path.paths: {len(X):,} paths of {X.shape[1]:,} waypoints exceed the limits "
            f"({MAX_PATHS:,} paths, {MAX_WAYPOINTS:,} waypoints in all)"
        )
    file = pc.scene if pc.scene is not None or pc.paths is not None else pc.demo_scene
    scene = None if file is None else Scene.load(file, frame="base", what="path.scene")
    return X, source, scene


def _out_dir(cfg: Config) -> Path:
    return Path(cfg.path.out) if cfg.path.out else Path(cfg.paths.run) / "path"


def run(cfg: Config) -> dict:
    """The stage, holding its output's lock throughout (a second path-check into one output
    is one line)."""
    require_model(Path(cfg.paths.run))
    X, source, scene = load(cfg)  # bad input fails before the model loads
    with output_lock(_out_dir(cfg), "path-check"):
        return _run(cfg, X, source, scene)


def _run(cfg: Config, X: np.ndarray, source: str, scene) -> dict:
    from pipeline.models.api import ReachabilityModel
    from pipeline.recording.rerun_rec import path_recording

    pc, out_dir = cfg.path, _out_dir(cfg)
    model = ReachabilityModel.load(cfg.paths.run, device="cpu", robot=cfg.robot.name)
    results, rows = [], []
    with Progress(len(X), "path-check", unit="paths") as bar:
        for x in X:
            t = time.perf_counter()
            res = model.solve_path(x, scene, pc.max_step, pc.starts, pc.check_between, pc.seed)
            results.append(res)
            rows.append(_row(res, time.perf_counter() - t))
            bar.advance(1)
    report = {
        "paths": {"n": len(X), "waypoints": int(X.shape[1]), "source": source},
        "scene": None if scene is None else {"file": scene.source, "objects": len(scene)},
        "max_step_rad": pc.max_step,
        "followed_fully": float(np.mean([r.followed for r in results])),
        "mean_fraction": float(np.mean([r.fraction for r in results])),
        "ms_per_path_median": float(np.median([r["seconds"] for r in rows]) * 1e3),
        "each": rows,
    }
    with staged(out_dir) as stage:
        path_recording(stage / "path.rrd", model.robot, list(X), results, scene)
        write_json(stage / "report.json", report)
    print(
        f"path-check: {report['followed_fully']:.0%} of {len(X)} path(s) of {X.shape[1]} "
        f"waypoints followed (mean fraction {report['mean_fraction']:.3f}), "
        f"{report['ms_per_path_median']:.1f} ms per path"
    )
    for i, r in enumerate(rows[:10]):
        print(
            f"  path {i}: "
            + (
                f"followed, largest step {r['largest_step_rad']:.3f} rad"
                if r["followed"]
                else f"breaks at waypoint {r['broken_at']} ({r['reason']}), {r['fraction']:.0%} followed"
            )
        )
    print(f"  -> {out_dir}")
    return report


def _row(res, seconds: float) -> dict:
    q = res.q[res.ok]
    return {
        "followed": bool(res.followed),
        "fraction": float(res.fraction),
        "broken_at": res.broken_at,
        "reason": res.reason,
        "largest_step_rad": float(np.abs(np.diff(q, axis=0)).max()) if len(q) > 1 else 0.0,
        "branches": int(res.branches),
        "seconds": seconds,
        "q": q.tolist(),
    }
