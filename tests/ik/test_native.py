"""The compiled kernel (pipeline/ik/_native.c) against independent references: FK and the
frame Jacobian against pinocchio, the rotation error against pinocchio's log3 (half turns
included), the Jacobian against finite differences, a prismatic chain against the torch
chain, and Levenberg-Marquardt's per-pose stopping rule against running each pose alone."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import torch

from pipeline.errors import PipelineError
from pipeline.ik.dls import Solver
from pipeline.ik.lm import levenberg_marquardt_rt
from pipeline.ik.native import NativeChain
from pipeline.kinematics import pose
from pipeline.kinematics.chain import PRISMATIC, Chain, TorchChain
from tests.conftest import conf_defaults


@pytest.fixture(params=["panda", "ur5"])
def robot(request):
    return request.getfixturevalue(request.param)


def _native(robot) -> NativeChain:
    return NativeChain(robot.chain, robot.lower, robot.upper)


def test_fk_and_jacobian_match_pinocchio(robot, rng):
    q = robot.sample_q(rng, 200)
    R, p, J = _native(robot).fk_jacobian(q)
    R_pin, p_pin = robot.fk_pin(q)
    assert np.abs(R - R_pin).max() < 1e-12 and np.abs(p - p_pin).max() < 1e-12
    J_pin = np.stack([robot.jacobian_pin(qi) for qi in q[:50]])
    assert np.abs(J[:50] - J_pin).max() < 1e-12


def _turned(R: np.ndarray, angles: np.ndarray, rng) -> np.ndarray:
    """R (N,3,3) turned by the given angles (N,) about random axes."""
    axes = rng.normal(size=(len(R), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return np.stack([pin.exp3(a * t) for a, t in zip(axes, angles, strict=True)]) @ R


@pytest.mark.parametrize("scale", ["any", "tiny", "half turn"])
def test_pose_errors_match_pinocchio_log3(panda, rng, scale):
    """e = [p_t - p; log(R_t R^T)], at any angle: random, below 1e-4 rad (the Taylor
    branch), and within 0.01 rad of a half turn (the symmetric-part branch)."""
    n = 300
    q = panda.sample_q(rng, n)
    R, p = panda.fk_pin(q)
    angles = {
        "any": rng.uniform(0, np.pi, n),
        "tiny": 10 ** rng.uniform(-10, -4, n),
        "half turn": np.pi - 10 ** rng.uniform(-9, -2, n),
    }[scale]
    R_t, p_t = _turned(R, angles, rng), p + rng.normal(0, 0.1, (n, 3))
    e, J = _native(panda).pose_errors(q, R_t, p_t)
    e_pin = np.stack([pin.log3(E) for E in R_t @ R.transpose(0, 2, 1)])
    assert np.abs(e[:, :3] - (p_t - p)).max() < 1e-12
    assert np.abs(e[:, 3:] - e_pin).max() < 1e-9
    assert np.abs(np.linalg.norm(e[:, 3:], axis=1) - angles).max() < 1e-12
    assert np.abs(J - _native(panda).fk_jacobian(q)[2]).max() == 0


def test_jacobian_matches_finite_differences(robot, rng):
    """Linear rows: dp/dq; angular rows: the world-frame angular velocity, log(R(q + h) R^T) / h."""
    nc, h = _native(robot), 1e-6
    for q in robot.sample_q(rng, 5):
        R0, p0, J = nc.fk_jacobian(q[None])
        for j in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[j] = h
            R1, p1, _ = nc.fk_jacobian((q + dq)[None])
            assert np.allclose((p1 - p0)[0] / h, J[0, :3, j], atol=1e-5)
            assert np.allclose(pin.log3(R1[0] @ R0[0].T) / h, J[0, 3:, j], atol=1e-5)


def test_a_prismatic_joint_matches_the_torch_chain(panda, rng):
    """A chain with joint 3 made prismatic (the torch chain's independent formulas)."""
    c = panda.chain
    kind = c.kind.copy()
    kind[2] = PRISMATIC
    chain = Chain(c.place_R, c.place_p, c.axis, kind, c.ee_R, c.ee_p)
    q = panda.sample_q(rng, 50)
    R, p, J = NativeChain(chain, panda.lower, panda.upper).fk_jacobian(q)
    Rt, pt, Jt = TorchChain(chain).fk_jacobian(torch.from_numpy(q))
    assert np.allclose(R, Rt.numpy(), atol=1e-12) and np.allclose(p, pt.numpy(), atol=1e-12)
    assert np.allclose(J, Jt.numpy(), atol=1e-12)


def test_each_pose_stops_at_its_need_whatever_shares_the_batch(panda, rng):
    """Rows in groups of 4 per pose stop once ``need`` of them converged; each pose's rows
    come out the same run alone or beside other poses."""
    g, poses = 4, 30
    q = panda.sample_q(rng, poses)
    R_t, p_t = pose.decode(panda.fk(q))
    R_t, p_t = np.repeat(R_t, g, axis=0), np.repeat(p_t, g, axis=0)
    seeds = np.repeat(q, g, axis=0) + rng.uniform(-0.5, 0.5, (poses * g, panda.nq))
    need = rng.integers(0, 3, poses)
    ik, s = conf_defaults().ik, Solver(panda)
    both = levenberg_marquardt_rt(
        s, R_t, p_t, seeds, 10, ik.pos_tol, ik.rot_tol, group=g, need=need
    )
    free = levenberg_marquardt_rt(s, R_t, p_t, seeds, 10, ik.pos_tol, ik.rot_tol)
    conv = both.converged.reshape(poses, g).sum(1)
    assert (conv <= np.maximum(need, 0) + g).all()
    # a pose that needs none never moves; one that got its need stopped there, or converged
    # no more rows than the unconstrained run
    assert (conv[need == 0] == 0).all()
    assert (conv <= free.converged.reshape(poses, g).sum(1)).all()
    assert ((conv >= need) | (conv == free.converged.reshape(poses, g).sum(1))).all()
    per_pose = levenberg_marquardt_rt(
        s, R_t[::g], p_t[::g], seeds, 10, ik.pos_tol, ik.rot_tol, group=g, need=need
    )  # one target per group: the same run
    assert np.array_equal(per_pose.q, both.q) and np.array_equal(per_pose.converged, both.converged)
    for i in rng.choice(poses, 6, replace=False):
        rows = slice(i * g, (i + 1) * g)
        alone = levenberg_marquardt_rt(
            s,
            R_t[rows],
            p_t[rows],
            seeds[rows],
            10,
            ik.pos_tol,
            ik.rot_tol,
            group=g,
            need=need[i : i + 1],
        )
        assert np.array_equal(alone.q, both.q[rows])
        assert np.array_equal(alone.converged_at, both.converged_at[rows])


def test_bad_shapes_raise_one_clear_error(panda, rng):
    nc = _native(panda)
    q = panda.sample_q(rng, 4)
    R, p, _ = nc.fk_jacobian(q)
    with pytest.raises(PipelineError, match="R_t"):
        nc.pose_errors(q, R[:3], p)
    with pytest.raises(PipelineError, match="groups of 3"):
        nc.levenberg_marquardt(R, p, q, 5, (1e-3, 1e-2), (1e-3, 0.3, 10.0), group=3)
    with pytest.raises(PipelineError, match="need"):
        nc.levenberg_marquardt(R, p, q, 5, (1e-3, 1e-2), (1e-3, 0.3, 10.0), 2, np.ones(3))
    # the kernel itself checks buffer sizes: a short buffer is refused, never read past
    from pipeline.ik import _native as kernel

    with pytest.raises(ValueError, match="J"):
        kernel.fk_jacobian(panda.nq, 4, nc.packed, q, R, p, np.empty(5))
