import numpy as np
import pytest

from pipeline.errors import PipelineError
from pipeline.kinematics import pose


def test_quaternion_matrix_round_trip(rng):
    R = pose.random_rotations(rng, 500)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1)
    q = pose.matrix_to_quat(R)
    assert np.allclose(np.linalg.norm(q, axis=1), 1) and (q[:, 3] >= 0).all()
    assert np.allclose(pose.quat_to_matrix(q), R, atol=1e-12)


def test_quaternion_known_values():
    # 90 deg about z, scalar-last
    R = pose.quat_to_matrix(np.array([[0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]]))
    assert np.allclose(R[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    # 180 deg about x (a case where qw = 0)
    q = pose.matrix_to_quat(np.diag([1.0, -1.0, -1.0])[None])
    assert np.allclose(np.abs(q[0]), [1, 0, 0, 0])


def test_encode_decode_round_trip(rng):
    R, p = pose.random_rotations(rng, 100), rng.normal(size=(100, 3))
    x = pose.encode(R, p)
    assert x.shape == (100, 9) and np.allclose(x[:, 3:6], R[:, :, 0])
    R2, p2 = pose.decode(x)
    assert np.allclose(R2, R) and np.allclose(p2, p)


def test_decode_reorthonormalises(rng):
    R = pose.random_rotations(rng, 50)
    x = pose.encode(R, np.zeros((50, 3))) + rng.normal(scale=0.02, size=(50, 9))
    R2, _ = pose.decode(x)
    assert np.allclose(R2 @ R2.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R2), 1)
    assert np.abs(R2 - R).max() < 0.2


def test_pose_from_quat_matches_paper_example():
    x = pose.pose_from_quat(np.array([[0.2, 0.58, 0.77]]), np.array([[-0.30, -0.30, -0.63, 0.65]]))
    assert pose.validate_poses(x).shape == (1, 9)


def test_validate_poses_errors(rng):
    good = pose.encode(pose.random_rotations(rng, 4), np.zeros((4, 3)))
    assert pose.validate_poses(good[0]).shape == (1, 9)
    with pytest.raises(PipelineError, match=r"shape \(N, 9\), \(N, 4, 4\) or \(N, 7\)"):
        pose.validate_poses(np.zeros((3, 8)))
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(PipelineError, match="NaN"):
        pose.validate_poses(bad)
    bad = good.copy()
    bad[1, 3:6] *= 1.1
    with pytest.raises(PipelineError, match="orthonormal"):
        pose.validate_poses(bad)
    with pytest.raises(ValueError):
        pose.validate_poses("nonsense")


def _forms(rng, n: int):
    """n random poses as (N,9), (N,4,4) and (N,7) xyzw (the quaternion from pinocchio,
    an independent implementation whose coeffs() are xyzw)."""
    import pinocchio as pin

    R = pose.random_rotations(rng, n)
    p = rng.uniform(-1, 1, (n, 3))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    quat = np.stack([pin.Quaternion(r).coeffs() for r in R])
    return pose.encode(R, p), T, np.concatenate([p, quat], axis=1)


def test_validate_poses_accepts_transforms_and_xyzw_quaternions(rng):
    x, T, pq = _forms(rng, 5)
    np.testing.assert_allclose(pose.validate_poses(T), x, atol=1e-12)
    np.testing.assert_allclose(pose.validate_poses(pq), x, atol=1e-12)
    np.testing.assert_allclose(pose.validate_poses(T[2]), x[2:3], atol=1e-12)  # one pose
    np.testing.assert_allclose(pose.validate_poses(pq[2]), x[2:3], atol=1e-12)
    assert pose.validate_poses(np.zeros((0, 4, 4))).shape == (0, 9)
    # wxyz by mistake is a different rotation: the order matters and is the documented one
    wxyz = np.concatenate([pq[:, :3], pq[:, [6]], pq[:, 3:6]], axis=1)
    assert np.abs(pose.validate_poses(wxyz) - x).max() > 1e-3


def test_validate_poses_refuses_bad_transforms_and_quaternions(rng):
    _, T, pq = _forms(rng, 3)
    bad = T.copy()
    bad[1, 3, 0] = 0.5
    with pytest.raises(PipelineError, match=r"row 1's last row is not \[0, 0, 0, 1\]"):
        pose.validate_poses(bad)
    bad = T.copy()
    bad[2, :3, 2] *= -1  # a reflection: orthonormal columns, determinant -1
    with pytest.raises(PipelineError, match="row 2's rotation is not proper"):
        pose.validate_poses(bad)
    bad = T.copy()
    bad[0, 0, 0] = np.inf
    with pytest.raises(PipelineError, match="NaN or inf"):
        pose.validate_poses(bad)
    bad = pq.copy()
    bad[1, 3:] *= 1.01
    with pytest.raises(PipelineError, match="row 1's quaternion \\(xyzw\\) is not unit length"):
        pose.validate_poses(bad)


def test_one_pose_gram_schmidt_is_the_batch_arithmetic(rng):
    """The one-row path (scalars) gives the batch path's float64 results, bit for bit."""
    for _ in range(2000):
        a = rng.standard_normal((1, 3)) * rng.uniform(1e-3, 10)
        b = rng.standard_normal((1, 3))
        two = pose.gram_schmidt(np.repeat(a, 2, axis=0), np.repeat(b, 2, axis=0))
        assert np.array_equal(pose.gram_schmidt(a, b), two[:1])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 2e3])
@pytest.mark.parametrize("col", range(9))
def test_one_pose_fast_check_refuses_what_the_batch_check_does(bad, col):
    x = np.array([[0.3, 0.1, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]])
    x[0, col] = bad
    for rows in (x, np.repeat(x, 2, axis=0)):
        with pytest.raises(PipelineError):
            pose.validate_poses(rows)
    tilted = np.array([[0.3, 0.1, 0.5, 1.0, 0.0, 0.0, 0.0, 0.9995, 0.03]])
    assert pose.validate_poses(tilted).shape == (1, 9)  # within tol: accepted, as in a batch
