"""Point clouds as a depth camera gives them: read from PLY, PCD, ``.npy`` and a ROS 2
``sensor_msgs/msg/PointCloud2`` in an MCAP file, back-projected from a depth image, and
cleaned as sensors need (non-finite returns dropped and counted, sparse voxels of flying
pixels dropped, a bound on the count).

The readers are the well-kept libraries': plyfile (PLY, binary and ASCII), pypcd4 (PCL's
PCD: ascii, binary, binary_compressed), mcap with mcap-ros2-support (ROS 2 messages); they
are imported when a file of theirs is read. Every bad file is one
:class:`~pipeline.errors.PipelineError` naming the file and what is wrong.

Shapes: points (N,3) m; depth (H,W) m (float) or mm (uint16); K (3,3) pinhole.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError, one_line
from pipeline.shapes import MAX_POINTS

MAX_FILE_BYTES = 1 << 30  # a cloud file beyond 1 GiB is refused before it is read
SUFFIXES = (".ply", ".pcd", ".npy")


def _need(module: str, what: str) -> None:
    """One line where a reader of the ``clouds`` extra is not installed."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise PipelineError(
            f"{what}: reading it needs {module.replace('_', '-')}: pip install -e '.[clouds]'"
        )


_READERS = {".ply": "plyfile", ".pcd": "pypcd4"}


def read(path: Path, what: str) -> np.ndarray:
    """The points (N,3) float64 m of a ``.ply``, ``.pcd`` or ``.npy`` file (non-finite rows
    kept: :func:`clean` counts and drops them)."""
    if not path.is_file():
        raise PipelineError(f"{what}: {path}: file not found")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise PipelineError(f"{what}: {path}: over {MAX_FILE_BYTES >> 30} GiB")
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise PipelineError(f"{what}: {path}: expected a {', '.join(SUFFIXES)} file")
    if suffix in _READERS:
        _need(_READERS[suffix], f"{what}: {path}")
    try:
        pts = {".ply": _ply, ".pcd": _pcd, ".npy": _npy}[suffix](path, what)
    except PipelineError:
        raise
    except Exception as e:  # the readers raise their own types on a damaged file
        raise PipelineError(f"{what}: {path}: unreadable ({one_line(e, 160)})") from None
    return _as_points(pts, f"{what}: {path}")


def _ply(path: Path, what: str) -> np.ndarray:
    from plyfile import PlyData

    with open(path, "rb") as f:
        ply = PlyData.read(f, mmap=False)
    if "vertex" not in ply:
        raise PipelineError(f"{what}: {path}: a PLY without a vertex element")
    v = ply["vertex"].data
    names = v.dtype.names or ()
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise PipelineError(f"{what}: {path}: a PLY vertex without {', '.join(missing)}")
    return np.stack([np.asarray(v[c], dtype=np.float64) for c in "xyz"], axis=1)


def _pcd(path: Path, what: str) -> np.ndarray:
    from pypcd4 import PointCloud

    pc = PointCloud.from_path(str(path))
    meta = pc.metadata
    lens = {len(meta.fields), len(meta.size), len(meta.type), len(meta.count)}
    if len(lens) != 1:
        raise PipelineError(
            f"{what}: {path}: a PCD header whose FIELDS, SIZE, TYPE and COUNT disagree "
            f"({len(meta.fields)}, {len(meta.size)}, {len(meta.type)}, {len(meta.count)} entries)"
        )
    n = len(pc.numpy(pc.fields[:1]))
    if meta.points != n or meta.width * meta.height != meta.points:
        raise PipelineError(
            f"{what}: {path}: a PCD header that claims {meta.points:,} points "
            f"({meta.width} x {meta.height}) over {n:,} in its data"
        )
    missing = [c for c in "xyz" if c not in pc.fields]
    if missing:
        raise PipelineError(f"{what}: {path}: a PCD without the field(s) {', '.join(missing)}")
    return np.asarray(pc.numpy(("x", "y", "z")), dtype=np.float64)


def _npy(path: Path, what: str) -> np.ndarray:
    a = np.load(path, allow_pickle=False, mmap_mode="r")
    if a.ndim != 2 or a.shape[1] != 3 or a.dtype.kind not in "fiu":
        raise PipelineError(f"{what}: {path}: expected an (N, 3) array of numbers, got {a.shape}")
    if len(a) > MAX_POINTS:
        raise PipelineError(f"{what}: {path}: {len(a):,} points exceed {MAX_POINTS:,}")
    return np.asarray(a, dtype=np.float64)


def read_mcap(path: Path, topic: str, index: int | None, what: str) -> np.ndarray:
    """The points (N,3) m of a ``sensor_msgs/msg/PointCloud2`` on ``topic`` of an MCAP
    file: the last message, or the ``index``-th (0-based) of that topic."""
    if not path.is_file():
        raise PipelineError(f"{what}: {path}: file not found")
    _need("mcap_ros2", f"{what}: {path}")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    found = None
    seen = 0
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            topics = {c.topic: c for c in reader.get_summary().channels.values()}
            if topic not in topics:
                have = ", ".join(sorted(topics)[:8]) or "none"
                raise PipelineError(f"{what}: {path}: no topic {topic!r} (topics: {have})")
            schema = reader.get_summary().schemas.get(topics[topic].schema_id)
            kind = schema.name if schema is not None else "?"
            if kind not in ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2"):
                raise PipelineError(
                    f"{what}: {path}: topic {topic} holds {kind}, not sensor_msgs/msg/PointCloud2"
                )
            for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
                if index is None or seen == index:
                    found = msg
                seen += 1
                if index is not None and seen > index:
                    break
    except PipelineError:
        raise
    except Exception as e:
        raise PipelineError(f"{what}: {path}: unreadable MCAP ({one_line(e, 160)})") from None
    if found is None:
        raise PipelineError(
            f"{what}: {path}: topic {topic} has {seen} message(s), no index {index}"
            if seen
            else f"{what}: {path}: topic {topic} has no message"
        )
    return _as_points(pointcloud2_xyz(found, f"{what}: {path}"), f"{what}: {path}")


_ROS_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_xyz(msg, what: str) -> np.ndarray:
    """x, y, z (N,3) of a decoded PointCloud2 message (its fields' offsets and types)."""
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise PipelineError(f"{what}: a PointCloud2 without the field(s) {', '.join(missing)}")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    data = bytes(msg.data)
    if step <= 0 or len(data) < n * step:
        raise PipelineError(
            f"{what}: a PointCloud2 whose data ({len(data)} B) is short of {n} points"
        )
    order = ">" if msg.is_bigendian else "<"
    cols = []
    for c in "xyz":
        f = fields[c]
        kind = _ROS_TYPES.get(int(f.datatype))
        if kind is None or int(f.offset) + np.dtype(kind).itemsize > step:
            raise PipelineError(f"{what}: field {c}: datatype {f.datatype} at offset {f.offset}")
        dt = np.dtype(
            {"names": [c], "formats": [order + kind], "offsets": [int(f.offset)], "itemsize": step}
        )
        cols.append(np.frombuffer(data, dtype=dt, count=n)[c].astype(np.float64))
    return np.stack(cols, axis=1)


def from_depth(
    depth: object, K: object, max_range: float | None = None, what: str = "depth"
) -> np.ndarray:
    """The points (N,3) m, in the camera's optical frame (z forward, x right, y down), of a
    depth image (H,W): metres as floats, or millimetres as uint16; 0, NaN and returns beyond
    ``max_range`` m are no return. ``K`` (3,3): fx, fy on the diagonal, cx, cy in the last
    column."""
    d = np.asarray(depth)
    if d.ndim != 2 or d.size == 0:
        raise PipelineError(f"{what}: expected a depth image (H, W), got shape {d.shape}")
    if d.dtype == np.uint16:
        z = d.astype(np.float64) / 1000.0
    elif d.dtype.kind == "f":
        z = d.astype(np.float64)
    else:
        raise PipelineError(f"{what}: depth must be float metres or uint16 mm, got {d.dtype}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise PipelineError(f"{what}: K must be a 3x3 pinhole matrix with fx, fy > 0")
    if max_range is not None and (not np.isfinite(max_range) or max_range <= 0):
        raise PipelineError(f"{what}: max_range must be > 0 m, got {max_range!r}")
    v, u = np.nonzero(np.isfinite(z) & (z > 0) & (z <= (max_range or np.inf)))
    zz = z[v, u]
    x = (u - K[0, 2]) * zz / K[0, 0]
    y = (v - K[1, 2]) * zz / K[1, 1]
    return np.stack([x, y, zz], axis=1)


def _as_points(a: object, what: str) -> np.ndarray:
    pts = np.asarray(a, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PipelineError(f"{what}: expected points (N, 3), got shape {pts.shape}")
    if len(pts) > MAX_POINTS:
        raise PipelineError(
            f"{what}: {len(pts):,} points exceed the limit {MAX_POINTS:,} (downsample first)"
        )
    return pts


def clean(points: object, resolution: float, min_points: int, what: str) -> tuple[np.ndarray, str]:
    """Points (N,3) m without non-finite rows and, where ``min_points`` > 1, without the
    points that have fewer than ``min_points`` points (themselves included) in their cell
    and the 26 cells around it, cells of edge ``resolution`` (a flying pixel lies alone in
    the air; a surface sampled at the resolution has 9 or more): -> (points (M,3), a note
    saying what was dropped)."""
    pts = _as_points(points, what)
    finite = np.isfinite(pts).all(axis=1)
    notes = []
    if not finite.all():
        notes.append(f"{int((~finite).sum()):,} NaN/inf points dropped")
        pts = pts[finite]
    if min_points > 1 and len(pts):
        keep = neighbourhood_counts(pts, resolution) >= min_points
        if not keep.all():
            notes.append(f"{int((~keep).sum()):,} points with < {min_points} within a cell dropped")
            pts = pts[keep]
    if len(pts) == 0:
        raise PipelineError(f"{what}: no points left (an empty cloud)")
    return pts, "; ".join(notes)


def neighbourhood_counts(points: np.ndarray, resolution: float) -> np.ndarray:
    """int (N,): for each point, the points in its cell and the 26 cells around it, on the
    grid of edge ``resolution`` m (a radius outlier count, by cells). One key per cell
    (three 21-bit indices: points within 10 km at 1 cm), one ``np.unique``, 27 sorted
    look-ups."""
    cells = np.clip(np.floor(points / resolution).astype(np.int64) + (1 << 20), 1, (1 << 21) - 2)
    key = (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]
    keys, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    around = np.zeros(len(keys), np.int64)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                k = keys + ((dx << 42) + (dy << 21) + dz)
                j = np.minimum(np.searchsorted(keys, k), len(keys) - 1)
                around += np.where(keys[j] == k, counts[j], 0)
    return around[inverse.ravel()]
