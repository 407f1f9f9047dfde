"""IK benchmarks: the batched solver against a plain per-pose loop over pinocchio's own
FK/Jacobian (same damped least-squares step), then the multi-start numerical baseline on
reachable poses (FK of random collision-free configurations).

    python benchmarks/ik.py [--poses 1000] [--loop-poses 100]

Prints iterations/s of both and the ratio, and for 1, 10 and 200 restarts the success
rate at 1 mm / 0.01 rad, the amortised time per pose in a batch, and the median latency
of solving one pose alone (its restarts batched).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from pipeline.compose import compose
from pipeline.ik.dls import IKOptions, Solver
from pipeline.ik.multistart import solve_multistart
from pipeline.kinematics.collision import SelfCollisionChecker
from pipeline.kinematics.pose import decode
from pipeline.kinematics.robot import load_robot


def pinocchio_loop(robot, x: np.ndarray, q0: np.ndarray, iters: int, opts: IKOptions) -> int:
    """Reference: one pose at a time, pinocchio FK + Jacobian, numpy DLS step."""
    import pinocchio as pin

    model, data, fid = robot.pin_model, robot.pin_model.createData(), robot.ee_frame_id
    Rt, pt = decode(x)
    n_it = 0
    for i in range(len(x)):
        q = q0[i].copy()
        target = pin.SE3(Rt[i], pt[i])
        for _ in range(iters):
            pin.framesForwardKinematics(model, data, q)
            M = data.oMf[fid]
            e = np.concatenate(
                [target.translation - M.translation, pin.log3(target.rotation @ M.rotation.T)]
            )
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            y = np.linalg.solve(J @ J.T + opts.damping**2 * np.eye(6), e)
            dq = J.T @ y
            nrm = np.linalg.norm(dq)
            if nrm > opts.max_step:
                dq *= opts.max_step / nrm
            q = np.clip(q + dq, robot.lower, robot.upper)
            n_it += 1
    return n_it


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--loop-poses", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cfg = compose([])
    robot = load_robot(cfg.robot)
    rng = np.random.default_rng(0)
    chk = SelfCollisionChecker(robot, convex_hulls=False)
    q = robot.sample_q(rng, 3 * a.poses)
    q = q[~chk.in_collision(q)][: a.poses]
    x = robot.fk(q)
    solver = Solver(robot)

    # 1) raw iteration throughput, fixed 50 iterations, no early stop
    iters = 50
    fixed = IKOptions.from_config(
        cfg.ik, max_iters=iters, pos_tol=1e-12, rot_tol=1e-12, stall_iters=10**6
    )
    seeds = robot.sample_q(rng, len(x))
    t = time.perf_counter()
    solver.solve(x, seeds, fixed)
    batched = len(x) * iters / (time.perf_counter() - t)
    m = a.loop_poses
    t = time.perf_counter()
    n_it = pinocchio_loop(robot, x[:m], seeds[:m], iters, fixed)
    loop = n_it / (time.perf_counter() - t)
    print(f"batched solver:           {batched:>12,.0f} pose-iterations/s ({len(x)} poses)")
    print(f"per-pose pinocchio loop:  {loop:>12,.0f} pose-iterations/s ({m} poses)")
    print(f"ratio batched / loop:     {batched / loop:>12.1f}x")

    # 2) the numerical baseline on reachable poses
    opts = IKOptions.from_config(cfg.ik, max_iters=200)

    def accept(qq):
        return ~chk.in_collision(qq)

    print(f"\nmulti-start baseline, {len(x)} reachable poses, 1 mm / 0.01 rad, 200 iterations max")
    print(f"{'restarts':>9} {'success':>8} {'batch ms/pose':>14} {'alone median ms':>16}")
    for restarts in (1, 10, 200):
        S = robot.sample_q(rng, len(x) * restarts).reshape(len(x), restarts, robot.nq)
        t = time.perf_counter()
        res = solve_multistart(solver, x, S, opts, accept=accept)
        per = (time.perf_counter() - t) / len(x) * 1e3
        lat = []
        for i in range(min(50, len(x))):
            t = time.perf_counter()
            solve_multistart(solver, x[i : i + 1], S[i : i + 1], opts, accept=accept)
            lat.append((time.perf_counter() - t) * 1e3)
        print(f"{restarts:>9} {res.found.mean():>8.3f} {per:>14.3f} {np.median(lat):>16.2f}")


if __name__ == "__main__":
    main()
