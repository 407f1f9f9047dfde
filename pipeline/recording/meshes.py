"""The robot's visual meshes as small triangle arrays, ready to log once per recording.

Pinocchio has already loaded every visual mesh (scaled) into its geometry model; this
module reads the triangles back, simplifies them by vertex clustering (every vertex inside
one ``cell``-sized cube becomes their mean) and computes smooth normals. The Panda's
visual meshes are 10.5 MB of Collada text; clustered at 4 mm they are about 1 MB, the
arm's shape unchanged at the scale of a viewer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_CELL = 0.004  # m, the clustering cube's edge


@dataclass(frozen=True)
class LinkMesh:
    """One visual geometry: ``name`` (pinocchio's), vertices (V, 3) float32 m in the
    geometry's frame, triangles (T, 3) uint32, normals (V, 3) float32 unit, colour RGBA
    in [0, 1]."""

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    colour: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.vertices.nbytes + self.triangles.nbytes + self.normals.nbytes


def decimate(
    vertices: np.ndarray, triangles: np.ndarray, cell: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: vertices (V, 3) m and triangles (T, 3) become the cluster means
    (V', 3) and the triangles (T', 3) that still span three clusters, each once.
    ``cell <= 0`` returns the mesh unchanged."""
    v = np.asarray(vertices, np.float64)
    t = np.asarray(triangles, np.int64)
    if cell <= 0 or len(v) == 0:
        return v.astype(np.float32), t.astype(np.uint32)
    _, cluster, counts = np.unique(
        np.floor(v / cell).astype(np.int64), axis=0, return_inverse=True, return_counts=True
    )
    cluster = cluster.ravel()
    means = np.zeros((len(counts), 3))
    np.add.at(means, cluster, v)
    means /= counts[:, None]
    t = cluster[t]
    t = t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])]
    _, first = np.unique(np.sort(t, axis=1), axis=0, return_index=True)
    t = t[np.sort(first)]
    used, t = np.unique(t, return_inverse=True)  # drop clusters no triangle uses
    return means[used].astype(np.float32), t.reshape(-1, 3).astype(np.uint32)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit normals (V, 3) of a triangle mesh (a vertex on no triangle: +z)."""
    v = np.asarray(vertices, np.float64)
    t = np.asarray(triangles, np.int64)
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])  # |face| = 2 area
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, t[:, k], face)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-300), [0.0, 0.0, 1.0])
    return n.astype(np.float32)


def _bvh_arrays(geometry) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, triangles) of a coal BVH mesh, or None for a primitive (box, sphere...)."""
    if not hasattr(geometry, "num_tris") or not hasattr(geometry, "tri_indices"):
        return None
    v = np.array(geometry.vertices(), dtype=np.float64).reshape(-1, 3)
    tris = [geometry.tri_indices(i) for i in range(geometry.num_tris)]
    t = np.array([[tr[0], tr[1], tr[2]] for tr in tris], dtype=np.int64).reshape(-1, 3)
    return v, t


def primitive_arrays(geometry, segments: int = 24) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V,3) m, triangles (T,3)) of a coal box, cylinder (axis z), sphere or
    capsule, in its own frame, counter-clockwise seen from outside; None for another type.
    A URDF's ``<box>``, ``<cylinder>`` and ``<sphere>`` visuals are these (TIAGo's torso
    column and tool flange are)."""
    kind = type(geometry).__name__
    if kind == "Box":
        h = np.asarray(geometry.halfSide, np.float64)
        v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        t = "0 1 3 0 3 2 4 6 7 4 7 5 0 4 5 0 5 1 2 3 7 2 7 6 0 2 6 0 6 4 1 5 7 1 7 3"
        return v, np.array(t.split(), np.int64).reshape(12, 3)
    if kind not in ("Cylinder", "Sphere", "Capsule"):
        return None
    r = float(geometry.radius)
    half = 0.0 if kind == "Sphere" else float(geometry.halfLength)
    caps = kind != "Cylinder"  # sphere and capsule: hemispheres; cylinder: flat ends
    rings = segments // 2 if caps else 1
    profile = []  # (radius, z) from the bottom pole to the top one
    for i in range(rings + 1):
        a = -np.pi / 2 + np.pi * i / rings if caps else (-np.pi / 2 if i == 0 else np.pi / 2)
        z = r * np.sin(a) + (half if a > 0 else -half) if caps else (half if i else -half)
        profile.append((r * np.cos(a) if caps else r, z))
        if caps and i == rings // 2 and half > 0:
            profile.append((r, half))  # the capsule's straight side
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    v = [[pr * np.cos(f), pr * np.sin(f), pz] for pr, pz in profile for f in phi]
    v += [[0, 0, profile[0][1]], [0, 0, profile[-1][1]]]
    n, m = len(profile), segments
    t = []
    for i in range(n - 1):
        for j in range(m):
            a, b = i * m + j, i * m + (j + 1) % m
            t += [[a, b, b + m], [a, b + m, a + m]]
    bottom, top = n * m, n * m + 1
    for j in range(m):
        t += [[bottom, (j + 1) % m, j], [top, (n - 1) * m + j, (n - 1) * m + (j + 1) % m]]
    return np.array(v, np.float64), np.array(t, np.int64)


def link_meshes(robot, cell: float = DEFAULT_CELL) -> list[LinkMesh]:
    """Every visual geometry of ``robot`` (a mesh, simplified at ``cell`` m, or a
    primitive as triangles), in the order of pinocchio's visual model (the order
    :func:`link_poses` uses)."""
    out = []
    for g in robot.visual_model.geometryObjects:
        arrays = _bvh_arrays(g.geometry)
        if arrays is None:
            arrays = primitive_arrays(g.geometry)
            if arrays is None or len(arrays[1]) == 0:
                continue
            v, t = arrays
        elif len(arrays[1]) == 0:
            continue
        else:
            v, t = decimate(*arrays, cell)
        colour = np.clip(np.asarray(g.meshColor, np.float64), 0, 1)
        out.append(LinkMesh(g.name, v, t, vertex_normals(v, t), colour))
    return out
