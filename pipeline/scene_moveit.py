"""MoveIt's planning-scene text file (``.scene``, written by RViz's "Export" and by
``PlanningScene::saveGeometryToStream``), read into :class:`~pipeline.scene.SceneObject`.

The grammar (MoveIt 1 Noetic and MoveIt 2; both formats are read)::

    <scene name>
    * <object id>
    <x> <y> <z>                  # object pose (newer format only: the line has spaces)
    <qx> <qy> <qz> <qw>
    <shape count>
    <shape>                      # box | cylinder | sphere | cone | mesh, then its sizes:
    <sx> <sy> <sz>               #   box: 3 edge lengths; cylinder, cone: radius length;
                                 #   sphere: radius; mesh: <V> <T>, V vertex lines, T triangles
    <x> <y> <z>                  # shape pose, relative to the object pose
    <qx> <qy> <qz> <qw>
    <r> <g> <b> <a>              # colour (ignored)
    <subframe count>             # newer format only, each: <name> then a pose (ignored)
    .                            # end of the scene

Lengths are metres. An object of several shapes becomes ``id``, ``id/1``, ``id/2``, ...
Cones are refused (no cone in this tool's collision set). Every error names the line.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import PipelineError
from pipeline.kinematics.pose import quat_to_matrix
from pipeline.scene import MAX_OBJECTS, MAX_SCENE_TRIANGLES, MAX_SIZE, UNIT_TOL, SceneObject
from pipeline.shapes import MAX_MESH_TRIANGLES, short


class _Tokens:
    """Whitespace-separated tokens, read a line at a time (only the current line's tokens
    are held), with their line numbers."""

    def __init__(self, lines: list[str], source: str, first: int = 1):
        self.source = source
        self.lines = lines
        self.at = first  # index of the next line to split
        self.row: list[str] = []
        self.row_line = first
        self.k = 0

    def _fill(self) -> bool:
        while self.k >= len(self.row):
            if self.at >= len(self.lines):
                return False
            self.row, self.row_line, self.k = self.lines[self.at].split(), self.at + 1, 0
            self.at += 1
        return True

    def line(self) -> int:
        return self.row_line

    def fail(self, what: str) -> PipelineError:
        return PipelineError(f"scene {self.source}, line {self.line()}: {what}")

    def word(self, what: str) -> str:
        if not self._fill():
            raise self.fail(f"ended before {what}")
        tok = self.row[self.k]
        self.k += 1
        return tok

    def skip_line(self) -> None:
        """Drop the rest of the current line's tokens (an object id's other words)."""
        self.k = len(self.row)

    def numbers(self, n: int, what: str) -> np.ndarray:
        out = np.empty(n)
        for i in range(n):
            tok = self.word(what)
            try:
                v = float(tok)
            except ValueError:
                raise self.fail(f"{what}: {short(tok)} is not a number") from None
            if not np.isfinite(v):
                raise self.fail(f"{what}: {short(tok)} is not finite")
            out[i] = v
        return out

    def count(self, what: str, limit: int) -> int:
        tok = self.word(what)
        if not (tok.isascii() and tok.isdigit()) or int(tok) > limit:
            raise self.fail(f"{what}: expected a count up to {limit:,}, got {short(tok)}")
        return int(tok)


def parse_moveit_scene(text: str, source: str) -> tuple[SceneObject, ...]:
    """The objects of a ``.scene`` text (see the module docstring)."""
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise PipelineError(f"scene {source}, line 1: expected the scene's name")
    starts = [i for i, ln in enumerate(lines) if ln.startswith("*")]
    if len(starts) > MAX_OBJECTS:  # before any object is built
        raise PipelineError(
            f"scene {source}: {len(starts):,} objects exceed the limit {MAX_OBJECTS:,}"
        )
    t = _Tokens(lines, source)  # the name (line 1) may hold spaces: skipped
    # the newer format puts an object pose after the id: the line after '* id' has spaces
    new_format = bool(starts) and " " in lines[min(starts[0] + 1, len(lines) - 1)].strip()
    out: list[SceneObject] = []
    triangles = 0
    while True:
        marker = t.word("'*' (an object) or '.' (the end)")
        if marker == ".":
            break
        if marker != "*":
            raise t.fail(f"expected '*' or '.', got {short(marker)}")
        name = lines[t.line() - 1].strip()[1:].strip()
        t.skip_line()  # the id's words
        if not name:
            raise t.fail("an object without an id")
        T_obj = _pose(t, f"object {short(name)} pose") if new_format else np.eye(4)
        shapes = t.count(f"object {short(name)}: shape count", 1000)
        for k in range(shapes):
            label = name if k == 0 else f"{name}/{k}"
            out.append(_shape(t, label, T_obj, MAX_SCENE_TRIANGLES - triangles))
            triangles += out[-1].n_triangles
            if len(out) > MAX_OBJECTS:
                raise t.fail(f"more than {MAX_OBJECTS:,} shapes in all")
        if new_format:
            for _ in range(t.count(f"object {short(name)}: subframe count", 1000)):
                t.word("a subframe name")
                _pose(t, "a subframe pose")
    if not out:
        raise PipelineError(f"scene {source}: holds no objects")
    return tuple(out)


def _pose(t: _Tokens, what: str) -> np.ndarray:
    p = t.numbers(3, f"{what} position")
    q = t.numbers(4, f"{what} quaternion (x y z w)")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1) > UNIT_TOL:
        raise t.fail(f"{what}: quaternion {q.tolist()} is not unit length (|q| = {norm:.4g})")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = quat_to_matrix(q), p
    return T


def _shape(t: _Tokens, name: str, T_obj: np.ndarray, budget: int) -> SceneObject:
    """One shape; ``budget``: the triangles the scene may still hold."""
    kind = t.word(f"object {short(name)}: a shape")
    where = f"object {short(name)}: {short(kind, 20)}"
    if kind == "box":
        size, extra = tuple(t.numbers(3, f"{where} size")), {}
    elif kind == "cylinder":
        size, extra = tuple(t.numbers(2, f"{where} radius and length")), {}
    elif kind == "sphere":
        size, extra = tuple(t.numbers(1, f"{where} radius")), {}
    elif kind == "mesh":
        nv = t.count(f"{where} vertex count", 3 * MAX_MESH_TRIANGLES)
        nt = t.count(f"{where} triangle count", max(0, min(MAX_MESH_TRIANGLES, budget)))
        v = t.numbers(3 * nv, f"{where} vertices").reshape(nv, 3)
        tri = t.numbers(3 * nt, f"{where} triangles").reshape(nt, 3)
        if nt == 0 or (tri < 0).any() or (tri >= nv).any() or (tri != np.round(tri)).any():
            raise t.fail(f"{where}: triangles must index its {nv} vertices")
        size, extra = (1.0,), {"vertices": v, "triangles": tri.astype(np.int64)}
    else:
        raise t.fail(f"{where}: unknown shape (box, cylinder, sphere, mesh)")
    if kind != "mesh" and (min(size) <= 0 or max(size) > MAX_SIZE):
        raise t.fail(f"{where}: sizes {list(size)} must be in (0, {MAX_SIZE:g}] m")
    T = T_obj @ _pose(t, f"{where} pose")
    t.numbers(4, f"{where} colour (r g b a)")
    return SceneObject(name, kind, size, T, **extra)
