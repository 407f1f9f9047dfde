"""Stage ``validate-negatives``: a labelled validation set of random SE(3) poses.

Positions uniform in a box (paper: [-1.5, 1.5]^3 m) or a cylinder about the base (near the
arm, where orientation decides), orientations Haar-uniform on SO(3). Each pose is labelled
feasible when multi-start damped least-squares IK (``restarts`` seeds, ``max_iters`` each)
converges to a solution within limits and free of self-collision (exact meshes). Poses
whose wrist point lies beyond the chain's link-length bound are labelled 0 without IK.
The pose set is split into units of ``chunk`` poses whose randomness derives from
(seed, unit index), so ``--workers`` does not change the labels.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import Config
from pipeline.data.staging import output_lock, require_free_space
from pipeline.data.validation import FORMAT_VERSION, check_writable, write_labelled
from pipeline.errors import PipelineError
from pipeline.kinematics.pose import decode
from pipeline.parallel import open_backend, report, run_units
from pipeline.progress import Progress
from pipeline.regions import beyond_reach, region_box, sample_poses

_CACHE: dict = {}


def _solver_and_checker(cfg: Config, scene_digest: str = ""):
    """(robot, IK solver, self-collision checker, scene contact checker or None), built once
    per process for a robot and scene. ``scene_digest``: the scene the labels record (the
    parent's); a worker that reads another (the file changed meanwhile) refuses."""
    key = (repr(cfg.robot), cfg.negatives.scene, scene_digest)
    if key not in _CACHE:
        from pipeline.ik.dls import Solver
        from pipeline.kinematics.collision import SelfCollisionChecker
        from pipeline.kinematics.robot import load_robot

        robot = load_robot(cfg.robot)
        scene = load_scene(cfg)
        contact = None
        if scene is not None and scene_digest and scene.digest() != scene_digest:
            raise PipelineError(
                f"negatives.scene {cfg.negatives.scene}: changed while labelling "
                "(not the scene the labels would record); rerun once it is written"
            )
        if scene is not None:
            from pipeline.kinematics.contact import SceneChecker

            contact = SceneChecker(robot, scene)
        _CACHE.clear()
        _CACHE[key] = (
            robot,
            Solver(robot),
            SelfCollisionChecker(robot, convex_hulls=False),
            contact,
        )
    return _CACHE[key]


def load_scene(cfg: Config):
    """``negatives.scene`` (a base-frame scene), or None."""
    from pipeline.scene import Scene

    path = cfg.negatives.scene
    return None if path is None else Scene.load(path, frame="base", what="negatives.scene")


@dataclass(frozen=True)
class UnitResult:
    index: int
    x: np.ndarray  # (k,9)
    label: np.ndarray  # (k,) uint8
    q: np.ndarray  # (k,nq), NaN where label == 0
    pruned: int
    restarts: int  # restarts started in total
    iterations: int  # IK slot-iterations in total


def label_unit(cfg: Config, index: int, n: int, scene_digest: str = "") -> UnitResult:
    """Sample and label the ``n`` poses of unit ``index`` (randomness from (seed, index)),
    in the scene of digest ``scene_digest`` (the parent's; "" without a scene)."""
    from pipeline.ik.dls import IKOptions
    from pipeline.ik.multistart import solve_multistart

    neg = cfg.negatives
    robot, solver, checker, contact = _solver_and_checker(cfg, scene_digest)
    rng = np.random.default_rng(np.random.SeedSequence([neg.seed, index]))
    x = sample_poses(rng, n, neg.region, robot.chain)
    seeds = robot.sample_q(rng, n * neg.restarts).reshape(n, neg.restarts, robot.nq)
    label = np.zeros(n, dtype=np.uint8)
    q = np.full((n, robot.nq), np.nan)
    far = beyond_reach(x, robot.chain) if neg.prune_unreachable else np.zeros(n, dtype=bool)
    if contact is not None:  # the hand alone touches the scene at the pose: no IK can free it
        far[~far] = contact.hand_blocked(*decode(x[~far]))
    report(int(far.sum()))
    todo = np.flatnonzero(~far)
    restarts = iterations = 0
    if len(todo):
        opts = IKOptions.from_config(cfg.ik, max_iters=neg.max_iters)
        last = [0]

        def on_done(closed: int, found: int) -> None:
            report(closed - last[0])
            last[0] = closed

        def accept(qc: np.ndarray) -> np.ndarray:
            ok = robot.within_limits(qc) & ~checker.in_collision(qc)
            if contact is not None and ok.any():
                ok[ok] = ~contact.in_collision(qc[ok])
            return ok

        res = solve_multistart(
            solver, x[todo], seeds[todo], opts, accept=accept, slots=neg.slots, on_done=on_done
        )
        report(len(todo) - last[0])
        label[todo] = res.found.astype(np.uint8)
        q[todo] = res.q
        restarts, iterations = int(res.restarts.sum()), int(res.iterations)
    return UnitResult(index, x, label, q, int(far.sum()), restarts, iterations)


def unit_sizes(n: int, chunk: int) -> list[int]:
    return [min(chunk, n - s) for s in range(0, n, chunk)]


def run(cfg: Config) -> dict:
    from pipeline.kinematics.robot import load_robot

    neg = cfg.negatives
    out = Path(cfg.paths.validation)
    robot = load_robot(cfg.robot)  # fail fast before any work
    scene = load_scene(cfg)
    check_writable(out)  # before any IK work
    require_free_space(out.parent, neg.n * (10 + robot.nq) * 4 + (1 << 20), "validate-negatives")
    with output_lock(out, "validate-negatives"):  # a second labelling of the same file: one line
        return _label(cfg, robot, out, scene)


def _label(cfg: Config, robot, out: Path, scene=None) -> dict:
    """Label the poses (the units on the backend), write ``out``; the run's summary."""
    neg = cfg.negatives
    sizes = unit_sizes(neg.n, neg.chunk)
    digest = "" if scene is None else scene.digest()
    units = [(cfg, i, k, digest) for i, k in enumerate(sizes)]
    results: dict[int, UnitResult] = {}
    t0 = time.perf_counter()
    with (
        Progress(neg.n, "validate-negatives", unit="poses") as bar,
        open_backend(cfg.parallel, neg.workers, bar.advance) as backend,
    ):
        for _, res in run_units(label_unit, units, backend, bar.advance, lambda r: len(r.label)):
            results[res.index] = res
            done = sum(len(r.label) for r in results.values())
            feas = sum(int(r.label.sum()) for r in results.values())
            bar.postfix = f"feasible {100 * feas / max(done, 1):.1f}%"
    ordered = [results[i] for i in range(len(sizes))]
    x = np.concatenate([r.x for r in ordered])
    label = np.concatenate([r.label for r in ordered])
    q = np.concatenate([r.q for r in ordered])
    pruned = sum(r.pruned for r in ordered)
    dt = time.perf_counter() - t0
    ratio = float(label.mean())
    attrs = {
        "box": region_box(neg.region),
        "region": neg.region.kind,
        "region_radius": neg.region.radius,
        "region_z": [neg.region.z_min, neg.region.z_max],
        "restarts": neg.restarts,
        "max_iters": neg.max_iters,
        "pos_tol": cfg.ik.pos_tol,
        "rot_tol": cfg.ik.rot_tol,
        "seed": neg.seed,
        "feasible_ratio": ratio,
        "n_pruned_unreachable": pruned,
        "robot": cfg.robot.name,
        "ee_frame": cfg.robot.ee_frame,
        "joint_names": robot.joint_names,
        "format_version": FORMAT_VERSION,
        "collision": "exact meshes (coal)",
        # the scene the labels count contact with ("" and "": the robot alone)
        "scene": "" if scene is None else str(cfg.negatives.scene),
        "scene_digest": "" if scene is None else scene.digest(),
    }
    write_labelled(out, x, label, q, attrs)
    iters = sum(r.iterations for r in ordered)
    print(
        f"validate-negatives: {neg.n:,} poses ({neg.region.kind}"
        + (f", in the scene {cfg.negatives.scene}" if scene is not None else "")
        + f") -> {out}\n"
        f"  feasible {int(label.sum()):,} ({100 * ratio:.2f}%), pruned beyond reach {pruned:,}\n"
        f"  {dt:.1f} s, {neg.n / dt:,.0f} poses/s, {iters:,} IK slot-iterations",
        file=sys.stdout,
    )
    return {
        "n": neg.n,
        "feasible_ratio": ratio,
        "pruned": pruned,
        "seconds": dt,
        "iterations": iters,
    }
