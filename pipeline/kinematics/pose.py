"""The 9-D pose encoding and conversions between rotation matrices and quaternions.

``x = [px, py, pz, R00, R10, R20, R01, R11, R21]``: position (m) in the robot base frame,
then the first and second columns of the end-effector rotation matrix (paper, after [1]).
Quaternions are scalar-last ``[qx, qy, qz, qw]`` as the paper prints them.
All functions are batched over a leading axis and work on numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.errors import PipelineError

POSE_DIM = 9  # the encoding's length; slices below name its parts
POS = slice(0, 3)  # position, m
COL1 = slice(3, 6)  # first rotation column
COL2 = slice(6, 9)  # second rotation column
MAX_POSITION = 1e3  # m: a coordinate beyond this is a unit or data error, not a pose
_EYE2 = np.eye(2)  # the Gram matrix of two orthonormal columns


def as_real_array(x: object, name: str, shape: str) -> np.ndarray:
    """``x`` as a float64 array; complex, string or object input is refused with one line
    (numpy would silently drop an imaginary part)."""
    if np.iscomplexobj(x):
        raise PipelineError(f"{name}: complex values are not accepted, expected real numbers")
    try:
        arr = np.asarray(x)
        if arr.dtype.kind not in "biuf":
            raise TypeError
        return arr.astype(np.float64)
    except (TypeError, ValueError):
        raise PipelineError(f"{name}: expected an array of shape {shape} of numbers") from None


def encode(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotation (N,3,3) and position (N,3) -> pose encoding x (N,9)."""
    R = np.asarray(R)
    p = np.asarray(p)
    return np.concatenate([p, R[..., :, 0], R[..., :, 1]], axis=-1)


def gram_schmidt(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two approximate column vectors (N,3) -> an orthonormal right-handed R (N,3,3)."""
    if a.shape == (1, 3):  # one pose (a planner's query): the same arithmetic on scalars
        return _gram_schmidt_one(*a[0].tolist(), *b[0].tolist())
    c1 = a / np.maximum(np.sqrt((a * a).sum(-1, keepdims=True)), 1e-12)
    b = b - (c1 * b).sum(-1, keepdims=True) * c1
    c2 = b / np.maximum(np.sqrt((b * b).sum(-1, keepdims=True)), 1e-12)
    R = np.empty((*c1.shape[:-1], 3, 3))
    R[..., :, 0], R[..., :, 1] = c1, c2
    x1, y1, z1 = c1[..., 0], c1[..., 1], c1[..., 2]  # third column c1 x c2, written out
    x2, y2, z2 = c2[..., 0], c2[..., 1], c2[..., 2]  # (np.cross is dearer on one row)
    R[..., 0, 2] = y1 * z2 - z1 * y2
    R[..., 1, 2] = z1 * x2 - x1 * z2
    R[..., 2, 2] = x1 * y2 - y1 * x2
    return R


def _gram_schmidt_one(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> np.ndarray:
    """:func:`gram_schmidt` of one pose, (1,3,3), operation for operation in the same
    order (the same float64 results), in Python floats: no NumPy call per operation."""
    n = max(math.sqrt(ax * ax + ay * ay + az * az), 1e-12)
    ax, ay, az = ax / n, ay / n, az / n
    d = ax * bx + ay * by + az * bz
    bx, by, bz = bx - d * ax, by - d * ay, bz - d * az
    n = max(math.sqrt(bx * bx + by * by + bz * bz), 1e-12)
    bx, by, bz = bx / n, by / n, bz / n
    return np.array(
        [[[ax, bx, ay * bz - az * by], [ay, by, az * bx - ax * bz], [az, bz, ax * by - ay * bx]]]
    )


def decode(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose encoding x (N,9) -> (R (N,3,3), p (N,3)).

    The rotation is re-orthonormalised by Gram-Schmidt, so network output decodes to a
    valid rotation even when its columns are slightly off.
    """
    x = np.asarray(x, dtype=np.float64)
    return gram_schmidt(x[..., 3:6], x[..., 6:9]), x[..., 0:3].copy()


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Scalar-last quaternions (N,4) -> rotation matrices (N,3,3); normalised first."""
    quat = np.asarray(quat, dtype=np.float64)
    q = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (N,3,3) -> scalar-last unit quaternions (N,4) with qw >= 0."""
    r = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # Each row is proportional to (x, y, z, w), scaled by 4w, 4x, 4y, 4z respectively;
    # take the row with the largest scale per sample (numerically best), then normalise.
    cand = np.stack(
        [
            np.stack(
                [
                    r[..., 2, 1] - r[..., 1, 2],
                    r[..., 0, 2] - r[..., 2, 0],
                    r[..., 1, 0] - r[..., 0, 1],
                    1 + m00 + m11 + m22,
                ],
                -1,
            ),
            np.stack(
                [
                    1 + m00 - m11 - m22,
                    r[..., 0, 1] + r[..., 1, 0],
                    r[..., 0, 2] + r[..., 2, 0],
                    r[..., 2, 1] - r[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    r[..., 0, 1] + r[..., 1, 0],
                    1 - m00 + m11 - m22,
                    r[..., 1, 2] + r[..., 2, 1],
                    r[..., 0, 2] - r[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    r[..., 0, 2] + r[..., 2, 0],
                    r[..., 1, 2] + r[..., 2, 1],
                    1 - m00 - m11 + m22,
                    r[..., 1, 0] - r[..., 0, 1],
                ],
                -1,
            ),
        ],
        axis=-2,
    )  # (..., 4 cases, 4 components)
    scale = np.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    k = np.argmax(scale, axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def pose_from_quat(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Position (N,3) m and scalar-last quaternion (N,4) -> x (N,9)."""
    return encode(quat_to_matrix(quat), np.asarray(position, dtype=np.float64))


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n rotations (n,3,3) uniform on SO(3) (Haar): normalised Gaussian quaternions."""
    q = rng.standard_normal((n, 4))
    return quat_to_matrix(q)


def validate_poses(x: object, tol: float = 1e-3, name: str = "x") -> np.ndarray:
    """Check a batch of poses; return it as the encoding, float64 (N,9), always a copy (the
    caller's array may change afterwards).

    Three forms are accepted, each batched over a leading axis (one pose may drop it):

    - (N, 9): the encoding, position (m) then rotation columns 1 and 2;
    - (N, 4, 4): homogeneous transforms, base frame, position in m;
    - (N, 7): position (m) then a unit quaternion in **xyzw** order (scalar last, as ROS
      messages and ``scipy.spatial.transform.Rotation.as_quat`` give it).

    Raises :class:`~pipeline.errors.PipelineError` (a ``ValueError``) with one clear line
    for a wrong shape, NaN/inf values, rotation columns that are not unit length and
    mutually orthogonal within ``tol``, a transform whose rotation is not proper or whose
    last row is not [0, 0, 0, 1], or a quaternion whose norm is not 1 within ``tol``.
    """
    arr = as_real_array(x, name, "(N, 9), (N, 4, 4) or (N, 7)")
    if arr.ndim != 2 or arr.shape[1] != POSE_DIM:  # (the common (N, 9): one comparison)
        arr = arr[None] if arr.shape == (POSE_DIM,) else _to_encoding(arr, tol, name)
        if arr.ndim != 2 or arr.shape[1] != POSE_DIM:
            raise PipelineError(
                f"{name}: expected shape (N, 9), (N, 4, 4) or (N, 7), got {tuple(arr.shape)}"
            )
    # fast check first (one matmul): |c.c - 1| <= tol implies ||c| - 1| <= tol, so a batch
    # passing it passes the exact checks below, which name the offending row otherwise;
    # NaN or inf anywhere fails one of the two comparisons (one query's few microseconds)
    if len(arr) == 0:
        return arr
    if len(arr) == 1 and _one_pose_passes(arr[0].tolist(), tol):
        return arr
    C = arr[:, 3:].reshape(-1, 2, 3)
    gram = C @ C.transpose(0, 2, 1)  # (N,2,2), in place from here (no temporaries)
    gram -= _EYE2
    if np.abs(gram, out=gram).max() <= tol and np.abs(arr[:, :3]).max() <= MAX_POSITION:
        return arr
    _finite(arr, name)
    if np.abs(arr[:, :3]).max(initial=0.0) > MAX_POSITION:
        far = np.abs(arr[:, :3]).max(axis=1) > MAX_POSITION
        raise PipelineError(
            f"{name}: {int(far.sum())} position(s) beyond {MAX_POSITION:g} m from the base "
            f"(first at row {int(np.argmax(far))}): not a pose of this arm's workspace"
        )
    c1, c2 = arr[:, 3:6], arr[:, 6:9]
    n1 = np.abs(np.linalg.norm(c1, axis=1) - 1)
    n2 = np.abs(np.linalg.norm(c2, axis=1) - 1)
    dot = np.abs(np.sum(c1 * c2, axis=1))
    off = np.maximum(np.maximum(n1, n2), dot)
    _refuse(off > tol, off, tol, name, "rotation columns are not orthonormal")
    return arr


def _one_pose_passes(row: list[float], tol: float) -> bool:
    """The fast check of :func:`validate_poses` for one pose (its 9 values), on scalars:
    its Gram matrix within ``tol`` of the identity and its position within
    :data:`MAX_POSITION`. Every comparison is its own (``max`` would skip a NaN), so NaN
    and inf fail one and the exact checks name them."""
    px, py, pz, ax, ay, az, bx, by, bz = row
    return (
        abs(ax * ax + ay * ay + az * az - 1.0) <= tol
        and abs(bx * bx + by * by + bz * bz - 1.0) <= tol
        and abs(ax * bx + ay * by + az * bz) <= tol
        and abs(px) <= MAX_POSITION
        and abs(py) <= MAX_POSITION
        and abs(pz) <= MAX_POSITION
    )


def _to_encoding(arr: np.ndarray, tol: float, name: str) -> np.ndarray:
    """(N, 4, 4) transforms or (N, 7) position + xyzw quaternions -> the encoding (N, 9),
    after the checks that the encoding cannot express (the third column, the last row, the
    quaternion's norm). Any other shape is returned unchanged for the caller to refuse."""
    if arr.shape[-2:] == (4, 4) and arr.ndim in (2, 3):
        T = arr.reshape(-1, 4, 4)
        _finite(T.reshape(len(T), 16), name)
        last = np.abs(T[:, 3] - (0.0, 0.0, 0.0, 1.0)).max(axis=1)
        _refuse(last > tol, last, tol, name, "last row is not [0, 0, 0, 1]")
        R = T[:, :3, :3]
        third = np.abs(np.cross(R[:, :, 0], R[:, :, 1]) - R[:, :, 2]).max(axis=1)
        _refuse(third > tol, third, tol, name, "rotation is not proper (column 3 != 1 x 2)")
        return encode(R, T[:, :3, 3])
    if arr.shape[-1:] == (7,) and arr.ndim in (1, 2):
        P = arr.reshape(-1, 7)
        _finite(P, name)
        off = np.abs(np.linalg.norm(P[:, 3:], axis=1) - 1.0)
        _refuse(off > tol, off, tol, name, "quaternion (xyzw) is not unit length")
        return pose_from_quat(P[:, :3], P[:, 3:])
    return arr


def _finite(rows: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        raise PipelineError(
            f"{name}: {int(bad.sum())} pose(s) contain NaN or inf (first at row {int(np.argmax(bad))})"
        )


def _refuse(bad: np.ndarray, off: np.ndarray, tol: float, name: str, what: str) -> None:
    if bad.any():
        i = int(np.argmax(off))
        raise PipelineError(
            f"{name}: row {i}'s {what} (deviation {off[i]:.3g} > tolerance {tol:g}); "
            f"{int(bad.sum())} row(s) affected"
        )
