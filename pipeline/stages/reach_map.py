"""Stage ``reach-map``: the 3D reachability index of a trained run, checked against IK.

Per voxel of a grid over the arm's reachable ball (``reach_map.voxel``, 5 cm by default):
the fraction of ``reach_map.orientations`` Haar-uniform orientations that ``feasible()``
accepts at the voxel's centre (:mod:`pipeline.reachmap`). Writes ``<run>/reach_map/``:

- ``reach_map.h5``: ``index`` (nx,ny,nz) float32 in [0, 1], ``counts`` (nx,ny,nz) uint16,
  ``inside`` (nx,ny,nz) bool (voxels queried), ``rotations`` (n,3,3); attrs ``origin`` (3,)
  m (centre of voxel (0,0,0)), ``voxel`` m, ``n_orientations``, robot, ee_frame, seed, frame;
- ``reach_map.png``: horizontal slices and the x-z plane through the base;
- ``reach_map.rrd``: voxels as points coloured by index, the arm in its mid-limit pose;
- ``report.json``: timing and the check on ``check_voxels`` random voxels against
  multi-start IK on ``check_orientations`` orientations (index error mean, p95, bias).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.checks import MAX_QUERIES, require_product
from pipeline.config import Config
from pipeline.data.jsonio import write_json
from pipeline.data.staging import output_lock, require_model, staged
from pipeline.progress import Progress

MAX_GRID_CELLS = 5e7  # cells of the grid around the reach ball (~9 bytes each while built)

FORMAT_VERSION = 1


def check_against_ik(
    cfg: Config, model, grid, idx: np.ndarray, rotations: np.ndarray, rng: np.random.Generator
) -> dict:
    """The model's index against multi-start IK's on random voxels, same orientations."""
    from pipeline import reachmap as RM

    rm = cfg.reach_map
    n = min(rm.check_voxels, len(idx))
    if n == 0:
        return {"voxels": 0}
    sel = rng.choice(len(idx), size=n, replace=False)
    rots = rotations[: rm.check_orientations]
    x = RM.poses_at(grid.centres(idx[sel]), rots)
    t = time.perf_counter()
    ik = RM.ik_feasible(model.robot, x, cfg.ik, rm.restarts, rm.max_iters, rng)
    ik_s = time.perf_counter() - t
    k = len(rots)
    ik_index = ik.reshape(n, k).mean(1)
    model_index = model.feasible(x).reshape(n, k).mean(1)
    err = model_index - ik_index
    some = (ik_index > 0) | (model_index > 0)  # voxels where anything is reachable
    return {
        "voxels": n,
        "orientations": k,
        "restarts": rm.restarts,
        "index_error_mean": float(np.abs(err).mean()),
        "index_error_p95": float(np.percentile(np.abs(err), 95)),
        "index_bias": float(err.mean()),
        "index_error_mean_where_reachable": float(np.abs(err[some]).mean()) if some.any() else 0.0,
        "voxels_reachable": int(some.sum()),
        "pose_agreement": float((model.feasible(x) == ik).mean()),
        "ik_seconds": ik_s,
        "ik_ms_per_pose": ik_s / len(x) * 1e3,
    }


def write_h5(path: Path, grid, counts: np.ndarray, rotations: np.ndarray, attrs: dict) -> None:
    import h5py

    from pipeline.data.staging import require_free_space

    n = len(rotations)  # uncompressed bound, checked first: HDF5 on a full disk can crash
    require_free_space(path.parent, counts.size * 7 + rotations.nbytes + (1 << 20), "reach-map")
    with h5py.File(path, "w") as f:
        f.create_dataset("index", data=(counts / n).astype(np.float32), compression="gzip")
        f.create_dataset("counts", data=counts.astype(np.uint16), compression="gzip")
        f.create_dataset("inside", data=grid.inside, compression="gzip")
        f.create_dataset("rotations", data=rotations)
        f.attrs.update(
            {
                "origin": grid.origin,
                "voxel": grid.voxel,
                "n_orientations": n,
                "format_version": FORMAT_VERSION,
                **attrs,
            }
        )


def run(cfg: Config) -> dict:
    """The stage, holding its output's lock (``<output>.lock``) throughout: a second
    reach-map into the same output is refused in one line before it deletes or writes
    anything."""
    with output_lock(require_model(Path(cfg.paths.run)) / "reach_map", "reach-map"):
        return _run(cfg)


def _run(cfg: Config) -> dict:
    from pipeline import figures
    from pipeline import reachmap as RM
    from pipeline.kinematics.pose import random_rotations
    from pipeline.models.api import ReachabilityModel
    from pipeline.recording.rerun_rec import reach_map_recording

    rm = cfg.reach_map
    run_dir = Path(cfg.paths.run)
    model = ReachabilityModel.load(
        run_dir, device="cpu", robot=cfg.robot.name, warmup=False
    )  # batches
    robot = model.robot
    rng = np.random.default_rng(rm.seed)
    rotations = random_rotations(rng, rm.orientations)
    cells, voxels = RM.grid_size(robot.chain.reach_bound(), rm.voxel)
    require_product({"grid cells": cells}, MAX_GRID_CELLS, "a larger reach_map.voxel")
    require_product(
        {"voxels": voxels, "reach_map.orientations": rm.orientations},
        MAX_QUERIES,
        "a larger reach_map.voxel or fewer orientations",
    )
    grid = RM.reach_grid(robot.chain.reach_bound(), rm.voxel)
    idx = grid.inside_indices()
    centres = grid.centres(idx)
    model.feasible(RM.poses_at(centres[:1], rotations[:1]))  # warm-up: the graph's session
    t0 = time.perf_counter()
    with Progress(len(idx), "reach-map", unit="voxels") as bar:
        n_in = RM.reachability_counts(model.feasible, centres, rotations, rm.batch, bar.advance)
    seconds = time.perf_counter() - t0
    counts = np.zeros(grid.shape, dtype=np.int64)
    counts[tuple(idx.T)] = n_in
    report = {
        "voxel_m": grid.voxel,
        "shape": list(grid.shape),
        "voxels_queried": len(idx),
        "orientations": rm.orientations,
        "queries": len(idx) * rm.orientations,
        "seconds": seconds,
        "us_per_query": seconds / max(1, len(idx) * rm.orientations) * 1e6,
        "voxels_reachable": int((n_in > 0).sum()),
        "mean_index_reachable": float((n_in[n_in > 0] / rm.orientations).mean())
        if (n_in > 0).any()
        else 0.0,
        "check": check_against_ik(cfg, model, grid, idx, rotations, rng),
    }
    q_home = (robot.lower + robot.upper) / 2
    with staged(run_dir / "reach_map") as out:
        write_h5(
            out / "reach_map.h5",
            grid,
            counts,
            rotations,
            {
                "robot": model.robot_name,
                "ee_frame": cfg.robot.ee_frame,
                "seed": rm.seed,
                "frame": "robot base",
            },
        )
        figures.reach_map_slices(
            out / "reach_map.png", grid, counts / rm.orientations, rm.slices_z, report["check"]
        )
        reach_map_recording(
            out / "reach_map.rrd",
            robot,
            centres[n_in > 0],
            n_in[n_in > 0] / rm.orientations,
            grid.voxel,
            q_home,
        )
        write_json(out / "report.json", report)
    c = report["check"]
    print(
        f"reach-map: {len(idx):,} voxels x {rm.orientations} orientations = {report['queries']:,} "
        f"queries in {seconds:.1f} s ({report['us_per_query']:.2f} us each); "
        f"{report['voxels_reachable']:,} voxels reach some orientation"
    )
    if c.get("voxels"):
        print(
            f"  against {c['restarts']}-restart IK on {c['voxels']} voxels x {c['orientations']} "
            f"orientations: index error mean {c['index_error_mean']:.3f}, p95 {c['index_error_p95']:.3f}, "
            f"bias {c['index_bias']:+.3f}; pose agreement {c['pose_agreement']:.3f}"
        )
    print(f"  -> {run_dir / 'reach_map'}")
    return report
