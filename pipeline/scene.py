"""The world around the arm: a scene of boxes, cylinders, spheres and meshes, in metres.

A scene is written by hand (YAML, see ``conf/scene/workbench.yaml``), read from MoveIt's
planning-scene text file (``.scene``), or built in code::

    from pipeline import Scene
    scene = Scene.load("conf/scene/workbench.yaml")
    scene = Scene([Scene.box("table", [0.8, 1.2, 0.04], [0.6, 0.0, -0.02])])

Each object has a shape and a pose (position m, quaternion in xyzw order, as ROS and scipy
write it) in the scene's ``frame``: ``base`` (the robot's base frame, what ``feasible()`` and
``solve()`` take) or ``world`` (place-base's frame; :meth:`Scene.in_base` moves it into a
base frame). A cylinder's axis is its own z axis. Every bad field is one
:class:`~pipeline.errors.PipelineError` naming the object and the field.

This module is data only; the collision checks live in :mod:`pipeline.kinematics.contact`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from pipeline.kinematics.pose import quat_to_matrix

SHAPES = ("box", "cylinder", "sphere", "mesh")
FRAMES = ("base", "world")
MAX_SIZE = 100.0  # m: a dimension beyond this is a typo (cm or mm written as m)
MAX_OBJECTS = 10_000
MAX_MESH_TRIANGLES = 1_000_000
UNIT_TOL = 1e-3  # |q| of a quaternion may differ from 1 by this much (then it is normalised)


@dataclass(frozen=True)
class SceneObject:
    """One solid: ``shape`` one of :data:`SHAPES`; ``size`` box (x, y, z) m, cylinder
    (radius, length) m, sphere (radius,) m, mesh (scale,); ``pose`` (4,4) in the scene's
    frame; a mesh's ``path`` (a file coal reads: STL, OBJ, DAE, ...) or its inline
    ``vertices`` (V,3) m and ``triangles`` (T,3) (MoveIt's .scene meshes)."""

    name: str
    shape: str
    size: tuple[float, ...]
    pose: np.ndarray = field(repr=False)
    path: str | None = None
    vertices: np.ndarray | None = field(default=None, repr=False)
    triangles: np.ndarray | None = field(default=None, repr=False)

    def moved(self, T: np.ndarray) -> SceneObject:
        """The same solid with its pose premultiplied by ``T`` (4,4)."""
        return replace(self, pose=np.asarray(T, dtype=np.float64) @ self.pose)

    def radius(self) -> float:
        """m: the radius of a sphere about the object's origin that holds it (a mesh's
        from its vertices, its file's read on first use by the checker: inf here)."""
        if self.shape == "box":
            return float(np.linalg.norm(self.size) / 2)
        if self.shape == "cylinder":
            return float(np.hypot(self.size[0], self.size[1] / 2))
        if self.shape == "sphere":
            return float(self.size[0])
        if self.vertices is not None and len(self.vertices):
            return float(np.linalg.norm(self.vertices * self.size[0], axis=1).max())
        return float("inf")


@dataclass(frozen=True)
class Scene:
    """Solids around the robot, in ``frame`` (``base`` or ``world``). ``source``: where it
    was read from (for messages)."""

    objects: tuple[SceneObject, ...]
    frame: str = "base"
    source: str = "scene"

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(self.objects))
        if self.frame not in FRAMES:
            raise PipelineError(
                f"{self.source}: frame must be 'base' or 'world', got {self.frame!r}"
            )
        if not self.objects:
            raise PipelineError(f"{self.source}: the scene holds no objects")
        if len(self.objects) > MAX_OBJECTS:
            raise PipelineError(
                f"{self.source}: {len(self.objects):,} objects exceed the limit {MAX_OBJECTS:,}"
            )
        seen: set[str] = set()
        for o in self.objects:
            if not isinstance(o, SceneObject):
                raise PipelineError(f"{self.source}: objects must be SceneObject, got {o!r}")
            if o.name in seen:
                raise PipelineError(f"{self.source}: object {o.name!r}: duplicate name")
            seen.add(o.name)

    # -- building in code --
    @staticmethod
    def box(name: str, size, position=(0, 0, 0), quaternion_xyzw=(0, 0, 0, 1)) -> SceneObject:
        """A box of edge lengths ``size`` (x, y, z) m centred at ``position`` m."""
        return _object(name, {"box": {"size": size}, "pose": _pose_doc(position, quaternion_xyzw)})

    @staticmethod
    def cylinder(
        name: str, radius: float, length: float, position=(0, 0, 0), quaternion_xyzw=(0, 0, 0, 1)
    ) -> SceneObject:
        """A cylinder (axis: its z) of ``radius`` and ``length`` m centred at ``position``."""
        doc = {"cylinder": {"radius": radius, "length": length}}
        return _object(name, {**doc, "pose": _pose_doc(position, quaternion_xyzw)})

    @staticmethod
    def sphere(name: str, radius: float, position=(0, 0, 0)) -> SceneObject:
        """A sphere of ``radius`` m centred at ``position`` m."""
        return _object(name, {"sphere": {"radius": radius}, "pose": _pose_doc(position)})

    @staticmethod
    def mesh(
        name: str,
        path: str | Path,
        scale: float = 1.0,
        position=(0, 0, 0),
        quaternion_xyzw=(0, 0, 0, 1),
    ) -> SceneObject:
        """A mesh file (coal reads STL, OBJ, DAE, PLY) scaled by ``scale``, placed at the pose."""
        doc = {"mesh": {"path": str(path), "scale": scale}}
        return _object(name, {**doc, "pose": _pose_doc(position, quaternion_xyzw)}, Path.cwd())

    # -- reading --
    @classmethod
    def load(cls, path: str | Path, frame: str | None = None, what: str = "scene") -> Scene:
        """A scene file: YAML (``.yaml``/``.yml``) or MoveIt's planning-scene text
        (``.scene``). Mesh paths in YAML are relative to the file. ``frame``: the frame the
        caller needs (a scene in another is one line naming ``what``, e.g. the setting)."""
        scene = cls._read(Path(path))
        if frame is not None and scene.frame != frame:
            raise PipelineError(f"{what} {path}: needs a {frame}-frame scene (frame: {frame})")
        return scene

    @classmethod
    def _read(cls, path: Path) -> Scene:
        home = Path(__file__).resolve().parent.parent / path  # conf/scene/... of this checkout
        if not path.is_file() and not path.is_absolute() and home.is_file():
            path = home  # the DAG's scene files, from a command run elsewhere
        if not path.is_file():
            raise PipelineError(f"scene {path}: file not found")
        if path.stat().st_size > 64 << 20:
            raise PipelineError(f"scene {path}: over 64 MiB, not a scene written by hand")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise PipelineError(f"scene {path}: unreadable ({e})") from None
        if path.suffix == ".scene":
            from pipeline.scene_moveit import parse_moveit_scene

            return cls(parse_moveit_scene(text, str(path)), "base", str(path))
        return cls.from_dict(_yaml(text, path), source=str(path), root=path.parent)

    @classmethod
    def from_dict(cls, doc: object, source: str = "scene", root: Path | None = None) -> Scene:
        """A scene from its YAML document (a mapping with ``frame`` and ``objects``)."""
        if not isinstance(doc, dict):
            raise PipelineError(
                f"{source}: expected a mapping with 'objects', got {type(doc).__name__}"
            )
        unknown = sorted(set(doc) - {"frame", "objects"})
        if unknown:
            raise PipelineError(f"{source}: unknown key(s) {', '.join(map(str, unknown))}")
        objs = doc.get("objects")
        if not isinstance(objs, list) or not objs:
            raise PipelineError(f"{source}: 'objects' must be a non-empty list")
        out = []
        for i, o in enumerate(objs):
            name = o.get("name") if isinstance(o, dict) else None
            if not isinstance(name, str) or not name.strip():
                raise PipelineError(f"{source}: object {i}: 'name' must be a non-empty string")
            out.append(_object(name, o, root or Path.cwd(), source))
        return cls(tuple(out), str(doc.get("frame", "base")), source)

    # -- frames --
    def in_base(self, T_world_base: np.ndarray | None = None) -> Scene:
        """This scene in the robot's base frame: a ``world`` scene seen from a base at
        ``T_world_base`` (4,4; default the world origin); a ``base`` scene as it is."""
        if self.frame == "base":
            return self
        T = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
        inv = np.linalg.inv(T)
        return Scene(tuple(o.moved(inv) for o in self.objects), "base", self.source)

    def digest(self) -> str:
        """sha256 over every object's name, shape, size, pose and mesh (a cache key)."""
        h = hashlib.sha256(self.frame.encode())
        for o in self.objects:
            h.update(f"{o.name}|{o.shape}|{o.size}|{o.path}".encode())
            h.update(np.ascontiguousarray(o.pose).tobytes())
            for a in (o.vertices, o.triangles):
                if a is not None:
                    h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def __len__(self) -> int:
        return len(self.objects)


# -- parsing one object ------------------------------------------------------------------------


def _yaml(text: str, path: Path) -> object:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise PipelineError(f"scene {path}: not readable YAML{where}") from None


def _pose_doc(position=(0, 0, 0), quaternion_xyzw=(0, 0, 0, 1)) -> dict:
    return {"position": list(position), "quaternion_xyzw": list(quaternion_xyzw)}


def _object(name: str, doc: dict, root: Path = Path("."), source: str = "scene") -> SceneObject:
    """One object of a YAML scene: exactly one shape key, and an optional pose."""
    where = f"{source}: object {name!r}"
    shapes = [k for k in doc if k in SHAPES]
    unknown = sorted(set(doc) - {"name", "pose", *SHAPES})
    if unknown:
        raise PipelineError(
            f"{where}: unknown shape or key {', '.join(map(str, unknown))} "
            f"(shapes: {', '.join(SHAPES)})"
        )
    if len(shapes) != 1:
        raise PipelineError(
            f"{where}: needs exactly one shape ({', '.join(SHAPES)}), got {len(shapes)}"
        )
    shape = shapes[0]
    spec = doc[shape]
    if not isinstance(spec, dict):
        raise PipelineError(f"{where}: {shape} must be a mapping of its sizes")
    pose = pose_matrix(doc.get("pose", {}), f"{where}: pose")
    if shape == "box":
        size = _lengths(spec, "size", 3, f"{where}: box.size")
        return SceneObject(name, shape, size, pose)
    if shape == "cylinder":
        r = _lengths(spec, "radius", 1, f"{where}: cylinder.radius")
        h = _lengths(spec, "length", 1, f"{where}: cylinder.length")
        return SceneObject(name, shape, (*r, *h), pose)
    if shape == "sphere":
        return SceneObject(
            name, shape, _lengths(spec, "radius", 1, f"{where}: sphere.radius"), pose
        )
    if not isinstance(spec.get("path"), str) or not spec["path"]:
        raise PipelineError(f"{where}: mesh.path must be a file path")
    mesh_path = Path(spec["path"]).expanduser()
    mesh_path = mesh_path if mesh_path.is_absolute() else (root / mesh_path)
    scale = _lengths(spec | {"scale": spec.get("scale", 1.0)}, "scale", 1, f"{where}: mesh.scale")
    if not mesh_path.is_file():
        raise PipelineError(f"{where}: mesh.path {mesh_path}: file not found")
    obj = SceneObject(name, shape, scale, pose, path=str(mesh_path.resolve()))
    from pipeline.kinematics.contact import load_mesh  # readable, and not empty: checked now

    load_mesh(obj)
    return obj


def _lengths(spec: dict, key: str, n: int, where: str) -> tuple[float, ...]:
    """``spec[key]``: n positive finite numbers (m) below :data:`MAX_SIZE`."""
    v = spec.get(key)
    vals = v if isinstance(v, list | tuple) else [v] if n == 1 else None
    if vals is None or len(vals) != n:
        raise PipelineError(f"{where}: expected {n} number{'s' if n > 1 else ''}, got {v!r}")
    out = []
    for x in vals:
        if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x):
            raise PipelineError(f"{where}: {x!r} is not a number")
        if x <= 0:
            raise PipelineError(f"{where}: {x:g} must be > 0")
        if x > MAX_SIZE:
            raise PipelineError(f"{where}: {x:g} m exceeds {MAX_SIZE:g} m (metres, not mm?)")
        out.append(float(x))
    return tuple(out)


def pose_matrix(doc: object, where: str) -> np.ndarray:
    """A pose mapping (``position`` [x, y, z] m, ``quaternion_xyzw`` [x, y, z, w]) -> (4,4).
    A quaternion whose norm differs from 1 by more than :data:`UNIT_TOL` is refused."""
    if not isinstance(doc, dict):
        raise PipelineError(f"{where}: expected position and quaternion_xyzw, got {doc!r}")
    unknown = sorted(set(doc) - {"position", "quaternion_xyzw"})
    if unknown:
        raise PipelineError(
            f"{where}: unknown key(s) {', '.join(map(str, unknown))} (position, quaternion_xyzw)"
        )
    p = _numbers(doc.get("position", [0, 0, 0]), 3, f"{where}.position")
    if np.abs(p).max() > MAX_SIZE:
        raise PipelineError(f"{where}.position: {p.tolist()} m is beyond {MAX_SIZE:g} m")
    q = _numbers(doc.get("quaternion_xyzw", [0, 0, 0, 1]), 4, f"{where}.quaternion_xyzw")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1) > UNIT_TOL:
        raise PipelineError(
            f"{where}.quaternion_xyzw: {q.tolist()} is not unit length (|q| = {norm:.4g})"
        )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = quat_to_matrix(q), p
    return T


def _numbers(v: object, n: int, where: str) -> np.ndarray:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise PipelineError(f"{where}: expected {n} numbers, got {v!r}")
    if any(isinstance(x, bool) or not isinstance(x, int | float) for x in v):
        raise PipelineError(f"{where}: expected {n} numbers, got {v!r}")
    a = np.asarray(v, dtype=np.float64)
    if not np.isfinite(a).all():
        raise PipelineError(f"{where}: {v!r} holds NaN or inf")
    return a
