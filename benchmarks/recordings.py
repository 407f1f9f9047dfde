"""Recording sizes: train.rrd as training writes it, at a run's length, against the old
scheme (one static copy of every Collada link mesh per arm), in one run.

    python benchmarks/recordings.py [--epochs 8] [--steps 5600] [--poses 3] [--run DIR]

The defaults are the default profile's run (runs/default/curves.json: 8 epochs, 5600 steps,
3 fixed test poses). The curves carry synthetic values through the same logging code as
training (every 25 steps, and per epoch); the arms are the robot's, in random
configurations. Training logs about once a second, so rerun's batcher never gathers two
calls into one chunk; ``RERUN_FLUSH_NUM_ROWS=1`` makes this tight loop do the same. With
``--run`` it also prints the size of each recording found there.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

RUN_RECORDINGS = (
    "train.rrd",
    "train.mcap",
    "eval/poses.rrd",
    "grasp/grasp.rrd",
    "reach_map/reach_map.rrd",
    "place/place.rrd",
)
EPOCH_KEYS = (
    "test/L_q",
    "test/L_d",
    "val/TPR",
    "val/TNR",
    "test/TPR",
    "rho_x",
    "rho_c",
    "inverse/pos_err_median_mm",
    "inverse/rot_err_median_deg",
)
STEP_KEYS = (
    "train/total",
    "train/q",
    "train/fk",
    "train/d",
    "lr/fi",
    "lr/d",
    "throughput/samples_per_s",
)


def write_train_like(path: Path, robot, epochs: int, steps: int, poses: int) -> float:
    """A train.rrd of ``epochs`` x ``steps`` total steps through ``open_recorders``; returns
    the seconds it took."""
    from pipeline.recording.recorder import open_recorders

    rng = np.random.default_rng(0)
    t = time.perf_counter()
    rec = open_recorders(path.parent, path.stem, robot)
    for k in range(poses):
        rec.target(f"pose{k}", robot.fk(robot.sample_q(rng, 1))[0])
    per_epoch = max(1, steps // epochs)
    for step in range(1, steps + 1):
        if step % 25 == 0:
            rec.scalars({k: float(rng.random()) for k in STEP_KEYS}, step)
        if step % per_epoch == 0:
            epoch = step // per_epoch - 1
            rec.scalars({k: float(rng.random()) for k in EPOCH_KEYS}, step, epoch=epoch)
            qs = robot.sample_q(rng, poses)
            rec.robots({f"pose{k}": qs[k] for k in range(poses)}, epoch, step)
    rec.close()
    return time.perf_counter() - t


def old_scheme_bytes(robot, arms: int) -> int:
    """What one static copy of every visual mesh file per arm came to (the old recordings)."""
    files = [Path(g.meshPath) for g in robot.visual_model.geometryObjects if g.meshPath]
    return arms * sum(f.stat().st_size for f in files if f.is_file())


def main() -> None:
    os.environ.setdefault("RERUN_FLUSH_NUM_ROWS", "1")  # as sparse as training's calls
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=5600, help="total training steps")
    ap.add_argument("--poses", type=int, default=3, help="fixed test poses (arms per epoch)")
    ap.add_argument("--run", type=Path, default=None, help="also list this run's recordings")
    a = ap.parse_args()
    if min(a.epochs, a.steps, a.poses) < 1:
        raise SystemExit("error: --epochs, --steps and --poses must be >= 1")

    from pipeline.compose import compose
    from pipeline.kinematics.robot import load_robot
    from pipeline.recording.meshes import link_meshes

    robot = load_robot(compose([], {}).robot)
    meshes = link_meshes(robot)
    print(
        f"link meshes: {len(meshes)}, {sum(m.nbytes for m in meshes) / 1e6:.2f} MB as logged "
        f"(Collada files {old_scheme_bytes(robot, 1) / 1e6:.2f} MB)"
    )
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "train.rrd"
        secs = write_train_like(path, robot, a.epochs, a.steps, a.poses)
        size, mcap = path.stat().st_size, path.with_suffix(".mcap").stat().st_size
    old = old_scheme_bytes(robot, a.poses)
    print(
        f"train.rrd ({a.epochs} epochs, {a.steps} steps, {a.poses} arms): {size / 1e6:.2f} MB "
        f"in {secs:.1f} s; train.mcap {mcap / 1e6:.2f} MB; meshes per arm as before: "
        f">= {old / 1e6:.1f} MB ({old / size:.1f}x)"
    )
    for r in RUN_RECORDINGS if a.run else ():
        f = a.run / r
        if f.is_file():
            print(f"{f}: {f.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
