"""Grasp candidates for a parallel-jaw gripper (the Panda hand) around a simple object.

Convention for a candidate pose T (4,4) of the gripper's TCP in the object frame: its z
axis is the approach direction (out of the palm, towards the object), its y axis is the
fingers' closing direction, x = y cross z; the TCP is the point midway between the finger
pads. This is the Panda's ``panda_hand_tcp`` frame, and the convention of 6-DOF
GraspNet's exported grasps once their TCP offset is applied.

The object is an upright cylinder (a can or mug body) whose frame sits at the centre of its
base, z up. Candidates are antipodal: the closing line crosses the axis, so both fingers
touch the side wall (side and tilted grasps) or the rim region (top grasps).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError, one_line


@dataclass(frozen=True)
class Cylinder:
    radius: float = 0.035  # m
    height: float = 0.12  # m

    def mesh(self, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh: vertices (V,3) m in the object frame, triangles (T,3) int."""
        a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring = np.c_[self.radius * np.cos(a), self.radius * np.sin(a)]
        v = np.vstack(
            [
                np.c_[ring, np.zeros(segments)],
                np.c_[ring, np.full(segments, self.height)],
                [[0, 0, 0], [0, 0, self.height]],
            ]
        )
        tris = []
        for i in range(segments):
            j = (i + 1) % segments
            tris += [[i, j, segments + i], [j, segments + j, segments + i]]
            tris += [[2 * segments, j, i], [2 * segments + 1, segments + i, segments + j]]
        return v, np.array(tris)


def _frame(approach: np.ndarray, closing: np.ndarray, center: np.ndarray) -> np.ndarray:
    z = approach / np.linalg.norm(approach)
    y = closing - np.dot(closing, z) * z
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.c_[np.cross(y, z), y, z]
    T[:3, 3] = center
    return T


def generate_candidates(
    obj: Cylinder,
    n_azimuth: int = 16,
    heights: int = 3,
    elevations_deg: tuple[float, ...] = (-30.0, 0.0, 30.0, 60.0),
    top_rolls: int = 8,
) -> np.ndarray:
    """Diverse antipodal grasps (n,4,4) in the object frame: side and tilted grasps at
    ``heights`` levels and ``n_azimuth`` directions (closing direction horizontal, across
    the diameter), plus top-down grasps across the rim at ``top_rolls`` roll angles."""
    out = []
    hs = np.linspace(0.25, 0.75, heights) * obj.height
    for h in hs:
        for phi in np.linspace(0, 2 * np.pi, n_azimuth, endpoint=False):
            radial = np.array([np.cos(phi), np.sin(phi), 0.0])
            tangent = np.array([-np.sin(phi), np.cos(phi), 0.0])
            for el in np.deg2rad(elevations_deg):
                approach = -(np.cos(el) * radial) - np.sin(el) * np.array([0, 0, 1.0])
                out.append(_frame(approach, tangent, np.array([0, 0, h])))
    for roll in np.linspace(0, np.pi, top_rolls, endpoint=False):
        closing = np.array([np.cos(roll), np.sin(roll), 0.0])
        out.append(_frame(np.array([0, 0, -1.0]), closing, np.array([0, 0, obj.height - 0.015])))
    return np.stack(out)


def check_rigid(T: np.ndarray, tol: float = 1e-4, name: str = "candidates") -> np.ndarray:
    """Validate (n,4,4) rigid transforms; raises PipelineError with one line."""
    from pipeline.kinematics.pose import as_real_array

    T = as_real_array(T, name, "(n, 4, 4)")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise PipelineError(f"{name}: expected poses of shape (n, 4, 4), got {T.shape}")
    if len(T) == 0:
        raise PipelineError(f"{name}: holds no poses")
    if not np.isfinite(T).all():
        raise PipelineError(f"{name}: poses contain NaN or inf")
    R = T[:, :3, :3]
    orth = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bottom = np.abs(T[:, 3] - np.array([0, 0, 0, 1.0])).max(axis=1)
    bad = (orth > tol) | (np.abs(det - 1) > tol) | (bottom > tol)
    if bad.any():
        raise PipelineError(
            f"{name}: {int(bad.sum())} pose(s) are not rigid transforms (first at index {int(np.argmax(bad))})"
        )
    return T


MAX_POSES = 1_000_000  # poses one candidates or tasks file may hold (checked before reading)


def load_candidates(path: Path, option: str = "--candidates", limit: int = MAX_POSES) -> np.ndarray:
    """External candidates: an ``.npz`` with key ``poses`` or an HDF5 file with dataset
    ``poses``, shape (n,4,4), object-frame TCP poses in the convention above. (6-DOF
    GraspNet's ``.npz`` exports hold ``grasps`` (n,4,4) of the hand base: accepted too.)
    A file of more than ``limit`` poses is refused from its header, before it is read."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise PipelineError(f"{option} {path}: file not found")
    try:
        if path.suffix == ".npz":
            with np.load(path) as f:
                key = "poses" if "poses" in f else "grasps" if "grasps" in f else None
                if key is None:
                    raise PipelineError(f"{option} {path}: no 'poses' array in the npz")
                _within(_npz_shape(f, key), limit, f"{option} {path}")
                T = f[key]
        else:
            import h5py

            with h5py.File(path, "r") as f:
                if not isinstance(f.get("poses"), h5py.Dataset):
                    raise PipelineError(f"{option} {path}: no 'poses' dataset in the HDF5 file")
                from pipeline.data.shards import check_stored

                check_stored(f["poses"], Path(f"{option} {path}"))
                _within(f["poses"].shape, limit, f"{option} {path}")
                T = f["poses"][()]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        if isinstance(e, PipelineError):
            raise
        reason = one_line(e, default="empty or truncated file")
        raise PipelineError(f"{option} {path}: unreadable ({reason})") from None
    return check_rigid(T, name=f"{option} {path}")


def _npz_shape(f, key: str) -> tuple[int, ...]:
    """The shape of array ``key`` of an open ``np.load`` npz, from its header alone."""
    with f.zip.open(f"{key}.npy") as fh:
        fmt = np.lib.format
        version = fmt.read_magic(fh)
        read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, _, _ = read(fh)
    return tuple(shape)


def _within(shape: tuple[int, ...], limit: int, name: str) -> None:
    """One line when a (n,4,4) file declares more than ``limit`` poses."""
    if len(shape) >= 1 and shape[0] > limit:
        raise PipelineError(f"{name}: {shape[0]:,} poses exceed the limit {limit:,}")


def place(T_obj: np.ndarray, T_cand: np.ndarray) -> np.ndarray:
    """Object pose (4,4) in the base frame x candidates (n,4,4) -> base-frame poses (n,4,4)."""
    return T_obj[None] @ T_cand


def to_x(T: np.ndarray) -> np.ndarray:
    """(n,4,4) poses -> pose encodings x (n,9)."""
    from pipeline.kinematics.pose import encode

    return encode(T[:, :3, :3], T[:, :3, 3])
