"""coal geometries of scene shapes, read and built within stated bounds.

A mesh file is read once per content: its bytes' sha256 (:func:`file_digest`) keys a small
cache of loaded meshes, so 2000 objects naming one file read it once, and a file changed on
disk is a new mesh (a new digest), never the old one. Every mesh is checked before it is
used: at most :data:`MAX_MESH_TRIANGLES` triangles, a file of at most
:data:`MAX_MESH_FILE_BYTES`, a PLY header whose counts fit the file, finite vertices.

A point cloud becomes an occupancy octree (``coal.makeOctree``): each occupied cell is a
cube of the resolution's edge. Like FCL's and MoveIt's, a mesh is a surface: a link wholly
inside a closed mesh touches none of its triangles and is free; boxes, cylinders and spheres
are solids. This module knows shapes and files, not scenes (:mod:`pipeline.scene`).

Shapes: vertices (V,3) m, triangles (T,3) indices, points (N,3) m.
"""

from __future__ import annotations

import hashlib
import os
import re
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError

MAX_MESH_TRIANGLES = 1_000_000  # per mesh
MAX_POINTS = 10_000_000  # per cloud: beyond this, refused (downsample it first)
MAX_MESH_FILE_BYTES = 64 << 20  # a mesh file beyond this is refused before coal reads it
MESH_CACHE = 32  # distinct (content, scale) meshes kept loaded
_PLY_ELEMENT = re.compile(rb"^element\s+(\w+)\s+(\d+)\s*$")

_lock = threading.Lock()
_meshes: OrderedDict[tuple[str, float], object] = OrderedDict()  # (digest, scale) -> BVH
_digests: dict[tuple[str, int, int], str] = {}  # (path, mtime_ns, size) -> sha256


def short(v: object, limit: int = 60) -> str:
    """``repr(v)`` cut to ``limit`` characters: a message never quotes a huge value whole."""
    if isinstance(v, dict | list | tuple) and len(v) > 8:
        return f"<{type(v).__name__} of {len(v)} items>"
    text = repr(v) if not isinstance(v, str | bytes) or len(v) <= 4 * limit else repr(v[:limit])
    return text if len(text) <= limit else text[: limit - 3] + "..."


def file_digest(path: str, what: str) -> str:
    """sha256 of a mesh file's bytes (remembered per path, modification time and size), after
    the size bound; a missing or unreadable file is one :class:`PipelineError`."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise PipelineError(f"{what}: mesh {path}: unreadable ({e.strerror})") from None
    if not os.path.isfile(path):
        raise PipelineError(f"{what}: mesh {path}: not a regular file")
    if st.st_size > MAX_MESH_FILE_BYTES:
        raise PipelineError(
            f"{what}: mesh {path}: {st.st_size / 2**20:.0f} MiB exceeds the limit "
            f"{MAX_MESH_FILE_BYTES >> 20} MiB"
        )
    key = (path, st.st_mtime_ns, st.st_size)
    with _lock:
        known = _digests.get(key)
    if known is not None:
        return known
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
            _check_ply_header(head, st.st_size, path, what)
            h.update(head)
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as e:
        raise PipelineError(f"{what}: mesh {path}: unreadable ({e.strerror})") from None
    with _lock:
        if len(_digests) > 4096:
            _digests.clear()
        _digests[key] = h.hexdigest()
    return _digests[key]


def _check_ply_header(head: bytes, size: int, path: str, what: str) -> None:
    """A PLY header's vertex and face counts: within the bounds, and no more than the file
    can hold (an ASCII vertex takes 6 bytes at least, a binary one 12), before coal reads
    it (coal would allocate what the header claims)."""
    if not head.startswith(b"ply"):
        return
    end = head.find(b"end_header")
    counts = {}
    for line in head[: end if end >= 0 else len(head)].splitlines():
        m = _PLY_ELEMENT.match(line.strip())
        if m:
            counts[m.group(1).decode()] = int(m.group(2))
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    if nf > MAX_MESH_TRIANGLES or nv > 3 * MAX_MESH_TRIANGLES:
        raise PipelineError(
            f"{what}: mesh {path}: its header claims {nv:,} vertices and {nf:,} faces "
            f"(limit {MAX_MESH_TRIANGLES:,} triangles)"
        )
    least = 12 if b"binary" in head[:end] else 6
    if nv * least > size:
        raise PipelineError(
            f"{what}: mesh {path}: its header claims {nv:,} vertices, more than its "
            f"{size:,} bytes hold"
        )


def mesh_file(path: str, scale: float, digest: str, what: str):
    """The coal BVH of a mesh file scaled by ``scale``, whose content has sha256 ``digest``
    (:func:`file_digest`): loaded once per (content, scale), checked (triangles, finite
    vertices). A file whose content changed since ``digest`` was taken is refused."""
    key = (digest, float(scale))
    with _lock:
        m = _meshes.get(key)
        if m is not None:
            _meshes.move_to_end(key)
            return m
    if file_digest(path, what) != digest:
        raise PipelineError(f"{what}: mesh {path}: the file changed since the scene was read")
    import coal

    try:  # first as axis-aligned boxes (no fitting: a NaN vertex makes OBB fits print noise)
        probe = coal.MeshLoader(coal.NODE_TYPE.BV_AABB).load(path, np.full(3, float(scale)))
        check_mesh(
            probe.num_tris, np.asarray(probe.vertices()) if probe.num_vertices else None, what, path
        )
        m = coal.MeshLoader().load(path, np.full(3, float(scale)))
    except (RuntimeError, ValueError, MemoryError) as e:
        if isinstance(e, PipelineError):
            raise
        lines = [ln.strip() for ln in str(e).splitlines()]  # coal's text: file, function, ...
        why = next((ln for ln in lines if ln.startswith("Failed")), None) or next(
            (ln.removeprefix("message:").strip() for ln in lines if ln.startswith("message:")), "?"
        )
        raise PipelineError(f"{what}: mesh {path}: unreadable ({why[:160]})") from None
    with _lock:
        _meshes[key] = m
        while len(_meshes) > MESH_CACHE:
            _meshes.popitem(last=False)
    return m


def check_mesh(n_triangles: int, vertices: np.ndarray | None, what: str, path: str = "") -> None:
    """One line where a mesh holds no triangles, too many, or a vertex that is not finite."""
    name = f"mesh {path}" if path else "mesh"
    if n_triangles == 0:
        raise PipelineError(f"{what}: {name}: holds no triangles")
    if n_triangles > MAX_MESH_TRIANGLES:
        raise PipelineError(
            f"{what}: {name}: {n_triangles:,} triangles exceed the limit {MAX_MESH_TRIANGLES:,}"
        )
    if vertices is not None and not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices).all(axis=1)).sum())
        raise PipelineError(f"{what}: {name}: {bad:,} vertices hold NaN or inf")


def inline_mesh(vertices: np.ndarray, triangles: np.ndarray, scale: float):
    """The coal BVH of inline triangles (MoveIt's .scene meshes), scaled."""
    import coal

    m = coal.BVHModelOBBRSS()
    m.beginModel(len(triangles), len(vertices))
    m.addVertices(np.asarray(vertices, dtype=np.float64) * scale)
    m.addTriangles(np.asarray(triangles, dtype=np.int64))
    m.endModel()
    return m


def octree(points: np.ndarray, resolution: float):
    """The occupancy octree (coal) of points (N,3) m at ``resolution`` m: each cell holding
    a point is occupied, a cube of that edge."""
    import coal

    return coal.makeOctree(np.ascontiguousarray(points, dtype=np.float64), float(resolution))


def primitive(shape: str, size: tuple[float, ...]):
    """coal's box (x, y, z), cylinder (radius, length; axis z) or sphere (radius,)."""
    import coal

    if shape == "box":
        return coal.Box(*size)
    if shape == "cylinder":
        return coal.Cylinder(size[0], size[1])
    return coal.Sphere(size[0])


def resolve(path: str | Path, root: Path) -> Path:
    """A mesh or cloud path: ``~`` expanded, relative to ``root`` (the scene file's folder)."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else root / p
