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


def link_meshes(robot, cell: float = DEFAULT_CELL) -> list[LinkMesh]:
    """Every visual geometry of ``robot`` that is a mesh, simplified at ``cell`` (m), in
    the order of pinocchio's visual model (the order :func:`link_poses` uses)."""
    out = []
    for g in robot.visual_model.geometryObjects:
        arrays = _bvh_arrays(g.geometry)
        if arrays is None or len(arrays[1]) == 0:
            continue
        v, t = decimate(*arrays, cell)
        colour = np.clip(np.asarray(g.meshColor, np.float64), 0, 1)
        out.append(LinkMesh(g.name, v, t, vertex_normals(v, t), colour))
    return out
