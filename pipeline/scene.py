"""The world around the arm: a scene of boxes, cylinders, spheres, meshes and point clouds,
in metres.

A scene is written by hand (YAML, see ``conf/scene/workbench.yaml``), read from MoveIt's
planning-scene text file (``.scene``), sensed (a point cloud file, a depth image, a ROS 2
``PointCloud2`` in an MCAP recording: :mod:`pipeline.clouds`), or built in code::

    from pipeline import Scene
    scene = Scene.load("conf/scene/workbench.yaml")
    scene = Scene([Scene.box("table", [0.8, 1.2, 0.04], [0.6, 0.0, -0.02])])
    scene = scene.add(Scene.points("cell", xyz, resolution=0.01))  # (N,3) m
    scene = scene.move("table", [0.6, 0.1, -0.02])  # a new Scene; the old one is unchanged

Each object has a shape and a pose (position m, quaternion in xyzw order, as ROS and scipy
write it) in the scene's ``frame``: ``base`` (the robot's base frame, what ``feasible()`` and
``solve()`` take) or ``world`` (place-base's frame; :meth:`Scene.in_base` moves it into a
base frame). A cylinder's axis is its own z axis. Boxes, cylinders and spheres are solids; a
mesh is a surface, as in FCL and MoveIt (a link wholly inside a closed mesh touches none of
its triangles); a point cloud is the occupied cells of an octree at its resolution.

Objects and scenes are immutable, and validated however they are built: every bad field is
one :class:`~pipeline.errors.PipelineError` (a ``ValueError``) naming the object and the
field. The bounds (:data:`MAX_OBJECTS`, :data:`MAX_SCENE_TRIANGLES`, the file sizes, the
YAML rules) are stated in docs/api.md.

This module is data only; the collision checks live in :mod:`pipeline.kinematics.contact`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline import shapes
from pipeline.errors import PipelineError
from pipeline.kinematics.pose import quat_to_matrix
from pipeline.shapes import MAX_POINTS, short

SHAPES = ("box", "cylinder", "sphere", "mesh", "points")
SIZES = {"box": 3, "cylinder": 2, "sphere": 1, "mesh": 1, "points": 1}  # numbers in ``size``
FRAMES = ("base", "world")
MAX_SIZE = 100.0  # m: a dimension beyond this is a typo (cm or mm written as m)
MAX_OBJECTS = 10_000
MAX_SCENE_TRIANGLES = (
    4_000_000  # over every mesh object of a scene (a shared file counts each time)
)
MAX_SCENE_FILE_BYTES = 64 << 20  # a .scene file
MAX_YAML_BYTES = 8 << 20  # a YAML scene: hand-written, or a generated one of 10,000 objects
MAX_YAML_DEPTH = 32  # nesting of mappings and lists in a YAML scene
MIN_RESOLUTION = 1e-3  # m: a point cloud's octree cell
MAX_PADDING = 1.0  # m
UNIT_TOL = 1e-3  # |q| of a quaternion may differ from 1 by this much (then it is normalised)
RIGID_TOL = 1e-6  # a pose's rotation: R R^T within this of the identity, det +1


@dataclass(frozen=True)
class SceneObject:
    """One object: ``shape`` one of :data:`SHAPES`; ``size`` box (x, y, z) m, cylinder
    (radius, length) m, sphere (radius,) m, mesh (scale,), points (resolution m,); ``pose``
    (4,4) rigid, in the scene's frame; a mesh's ``path`` (a file coal reads: STL, OBJ, DAE,
    PLY, ...) or its inline ``vertices`` (V,3) m and ``triangles`` (T,3) (MoveIt's .scene
    meshes); a cloud's ``points`` (N,3) m in the object's frame. ``padding`` m: the object
    counts as touched within this distance (MoveIt's padding). ``self_filter_q`` (nq,) rad:
    a cloud's points on the robot's own links at that configuration are dropped when a
    checker is built for the robot. ``notes``: what reading it dropped (for messages).

    Validated on construction; its arrays are read-only copies."""

    name: str
    shape: str
    size: tuple[float, ...]
    pose: np.ndarray = field(repr=False)
    path: str | None = None
    vertices: np.ndarray | None = field(default=None, repr=False)
    triangles: np.ndarray | None = field(default=None, repr=False)
    points: np.ndarray | None = field(default=None, repr=False)
    padding: float = 0.0
    self_filter_q: tuple[float, ...] | None = None
    notes: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise PipelineError(f"scene object {short(self.name)}: name must be a non-empty string")
        where = f"scene object {short(self.name)}"
        if self.shape not in SHAPES:
            raise PipelineError(
                f"{where}: shape {short(self.shape)} is not one of {', '.join(SHAPES)}"
            )
        size = tuple(_real(v, f"{where}: size") for v in _seq(self.size, f"{where}: size"))
        if len(size) != SIZES[self.shape]:
            raise PipelineError(
                f"{where}: a {self.shape} takes {SIZES[self.shape]} size(s), got {len(size)}"
            )
        for v in size:
            _length(v, f"{where}: size")
        if self.shape == "points" and size[0] < MIN_RESOLUTION:
            raise PipelineError(f"{where}: resolution {size[0]:g} m is below {MIN_RESOLUTION:g} m")
        set_ = object.__setattr__
        set_(self, "size", size)
        set_(self, "pose", rigid(self.pose, f"{where}: pose"))
        pad = _real(self.padding, f"{where}: padding")
        if not 0 <= pad <= MAX_PADDING:
            raise PipelineError(f"{where}: padding {pad:g} m must be in [0, {MAX_PADDING:g}]")
        set_(self, "padding", pad)
        if self.self_filter_q is not None:
            q = tuple(
                _real(v, f"{where}: self_filter_q")
                for v in _seq(self.self_filter_q, f"{where}: self_filter_q")
            )
            set_(self, "self_filter_q", q)
        h = hashlib.sha256()
        _frame(h, self.shape.encode())
        n_tris = 0
        if self.shape == "mesh":
            n_tris = self._check_mesh(where, h)
        elif self.vertices is not None or self.triangles is not None or self.path is not None:
            raise PipelineError(f"{where}: only a mesh has a path, vertices or triangles")
        if self.shape == "points":
            pts = _frozen(self.points, np.float64, f"{where}: points", 3)
            if len(pts) == 0:
                raise PipelineError(f"{where}: an empty cloud")
            if len(pts) > MAX_POINTS:
                raise PipelineError(f"{where}: {len(pts):,} points exceed {MAX_POINTS:,}")
            set_(self, "points", pts)
            _frame(h, pts.tobytes())
        elif self.points is not None:
            raise PipelineError(f"{where}: only a points object has points")
        set_(self, "_content", h.hexdigest())
        set_(self, "n_triangles", n_tris)

    def _check_mesh(self, where: str, h) -> int:
        """A mesh's file (its content digest) or inline triangles, checked: its triangles."""
        if (self.path is None) == (self.vertices is None):
            raise PipelineError(f"{where}: a mesh needs a path or vertices and triangles")
        if self.path is not None:
            if not isinstance(self.path, str):
                raise PipelineError(f"{where}: mesh path must be a string")
            digest = shapes.file_digest(self.path, where)
            _frame(h, digest.encode())
            object.__setattr__(self, "_file_digest", digest)  # the content this object is
            return shapes.mesh_file(self.path, self.size[0], digest, where).num_tris
        v = _frozen(self.vertices, np.float64, f"{where}: vertices", 3)
        t = _frozen(self.triangles, np.int64, f"{where}: triangles", 3)
        shapes.check_mesh(len(t), v, where)
        if len(v) == 0 or (t < 0).any() or (t >= len(v)).any():
            raise PipelineError(f"{where}: triangles must index its {len(v)} vertices")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)
        _frame(h, v.tobytes())
        _frame(h, t.tobytes())
        return len(t)

    @property
    def file_digest(self) -> str | None:
        """sha256 of a mesh file's bytes when the object was read (None for other shapes):
        a checker loads that content or refuses a file changed since."""
        return self.__dict__.get("_file_digest")

    @property
    def content(self) -> str:
        """sha256 of what the object is, not where: its shape and its mesh or cloud data."""
        return self._content  # type: ignore[attr-defined]

    def moved(self, T: np.ndarray) -> SceneObject:
        """The same object with its pose premultiplied by ``T`` (4,4, rigid)."""
        return replace(self, pose=rigid(T, f"scene object {self.name!r}: transform") @ self.pose)

    def radius(self) -> float:
        """m: the radius of a sphere about the object's origin that holds it (a mesh file's
        is inf here: the checker reads its box)."""
        if self.shape == "box":
            return float(np.linalg.norm(self.size) / 2)
        if self.shape == "cylinder":
            return float(np.hypot(self.size[0], self.size[1] / 2))
        if self.shape == "sphere":
            return float(self.size[0])
        if self.shape == "points":
            return float(np.linalg.norm(self.points, axis=1).max() + self.size[0])
        if self.vertices is not None and len(self.vertices):
            return float(np.linalg.norm(self.vertices * self.size[0], axis=1).max())
        return float("inf")


@dataclass(frozen=True)
class Scene:
    """Objects around the robot, in ``frame`` (``base`` or ``world``). ``source``: where it
    was read from (for messages). Immutable: :meth:`move`, :meth:`add` and :meth:`remove`
    return new scenes, and a checker built for one scene reuses what another shares."""

    objects: tuple[SceneObject, ...]
    frame: str = "base"
    source: str = "scene"

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", tuple(self.objects))
        if self.frame not in FRAMES:
            raise PipelineError(
                f"{self.source}: frame must be 'base' or 'world', got {short(self.frame)}"
            )
        if not self.objects:
            raise PipelineError(f"{self.source}: the scene holds no objects")
        if len(self.objects) > MAX_OBJECTS:
            raise PipelineError(
                f"{self.source}: {len(self.objects):,} objects exceed the limit {MAX_OBJECTS:,}"
            )
        seen: set[str] = set()
        tris = 0
        for o in self.objects:
            if not isinstance(o, SceneObject):
                raise PipelineError(f"{self.source}: objects must be SceneObject, got {short(o)}")
            if o.name in seen:
                raise PipelineError(f"{self.source}: object {o.name!r}: duplicate name")
            seen.add(o.name)
            tris += o.n_triangles  # type: ignore[attr-defined]
        if tris > MAX_SCENE_TRIANGLES:
            raise PipelineError(
                f"{self.source}: {tris:,} mesh triangles in all exceed the limit {MAX_SCENE_TRIANGLES:,}"
            )

    # -- building in code --
    @staticmethod
    def box(name: str, size, position=(0, 0, 0), quaternion_xyzw=(0, 0, 0, 1)) -> SceneObject:
        """A box of edge lengths ``size`` (x, y, z) m centred at ``position`` m."""
        return _object(
            name, {"box": {"size": _listed(size)}, "pose": _pose_doc(position, quaternion_xyzw)}
        )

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

    @staticmethod
    def points(
        name: str,
        xyz: object,
        resolution: float = 0.01,
        pose: object | None = None,
        padding: float = 0.0,
        min_points: int = 1,
        self_filter_q: object | None = None,
    ) -> SceneObject:
        """A point cloud (N,3) m, in the frame ``pose`` (4,4; default the scene's) places:
        an octree of cells of ``resolution`` m. Non-finite points are dropped (counted in
        ``notes``); ``min_points`` > 1 drops the points with fewer points in their cell
        and the 26 around it (flying pixels: :func:`pipeline.clouds.clean`); ``padding`` m as MoveIt's; ``self_filter_q`` (nq,) rad: the points on the
        robot's links at that configuration are dropped (MoveIt's self filter)."""
        from pipeline import clouds

        where = f"scene object {short(name)}: points"
        res = _length(_real(resolution, f"{where}.resolution"), f"{where}.resolution")
        k = _count(min_points, f"{where}.min_points")
        pts, notes = clouds.clean(xyz, res, k, where)
        T = np.eye(4) if pose is None else pose
        q = None if self_filter_q is None else tuple(_seq(self_filter_q, f"{where}.self_filter_q"))
        return SceneObject(
            name, "points", (res,), T, points=pts, padding=padding, self_filter_q=q, notes=notes
        )

    @staticmethod
    def depth(
        name: str,
        depth: object,
        K: object,
        T_base_camera: object,
        resolution: float = 0.01,
        max_range: float | None = None,
        padding: float = 0.0,
        min_points: int = 1,
        self_filter_q: object | None = None,
    ) -> SceneObject:
        """A depth image (H,W) (float m, or uint16 mm; 0 or NaN: no return) of a pinhole
        camera ``K`` (3,3) at ``T_base_camera`` (4,4; its optical frame: z forward, x right,
        y down), as a point cloud object (:meth:`points`); returns beyond ``max_range`` m
        are dropped."""
        from pipeline import clouds

        xyz = clouds.from_depth(depth, K, max_range, f"scene object {short(name)}: depth")
        return Scene.points(
            name, xyz, resolution, T_base_camera, padding, min_points, self_filter_q
        )

    # -- changing --
    def move(self, name: str, position=(0, 0, 0), quaternion_xyzw=(0, 0, 0, 1)) -> Scene:
        """A new scene with object ``name`` at the pose (position m, quaternion xyzw) in the
        scene's frame; the other objects are the same objects (their checks are reused)."""
        i = self._index(name)
        T = pose_matrix(_pose_doc(position, quaternion_xyzw), f"{self.source}: move {name!r}")
        objs = list(self.objects)
        objs[i] = replace(objs[i], pose=T)
        return Scene(tuple(objs), self.frame, self.source)

    def add(self, obj: SceneObject) -> Scene:
        """A new scene with ``obj`` added (its name must be new)."""
        return Scene((*self.objects, obj), self.frame, self.source)

    def remove(self, name: str) -> Scene:
        """A new scene without object ``name`` (a scene keeps at least one object)."""
        i = self._index(name)
        return Scene(self.objects[:i] + self.objects[i + 1 :], self.frame, self.source)

    def _index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise PipelineError(f"{self.source}: no object {short(name)}")

    # -- reading --
    @classmethod
    def load(cls, path: str | Path, frame: str | None = None, what: str = "scene") -> Scene:
        """A scene file: YAML (``.yaml``/``.yml``) or MoveIt's planning-scene text
        (``.scene``). Mesh and cloud paths in YAML are relative to the file. ``frame``: the
        frame the caller needs (a scene in another is one line naming ``what``)."""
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
        moveit = path.suffix == ".scene"
        limit = MAX_SCENE_FILE_BYTES if moveit else MAX_YAML_BYTES
        if path.stat().st_size > limit:
            raise PipelineError(f"scene {path}: over {limit >> 20} MiB, the limit for a scene file")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise PipelineError(f"scene {path}: unreadable ({short(str(e), 120)})") from None
        if moveit:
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
        _unknown(doc, {"frame", "objects"}, source)
        objs = doc.get("objects")
        if not isinstance(objs, list) or not objs:
            raise PipelineError(f"{source}: 'objects' must be a non-empty list")
        if len(objs) > MAX_OBJECTS:  # before any object is built
            raise PipelineError(f"{source}: {len(objs):,} objects exceed the limit {MAX_OBJECTS:,}")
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
        ``T_world_base`` (4,4 rigid; default the world origin); a ``base`` scene as it is."""
        if self.frame == "base":
            return self
        T = np.eye(4) if T_world_base is None else rigid(T_world_base, "T_world_base")
        inv = np.eye(4)
        inv[:3, :3], inv[:3, 3] = T[:3, :3].T, -T[:3, :3].T @ T[:3, 3]
        return Scene(tuple(o.moved(inv) for o in self.objects), "base", self.source)

    def digest(self) -> str:
        """sha256 over every object's name, shape, size, pose, padding and content (mesh
        bytes, cloud points), each field framed by its length (a cache key)."""
        known = self.__dict__.get("_digest")
        if known is None:
            h = hashlib.sha256()
            _frame(h, self.frame.encode())
            for o in self.objects:
                for part in (
                    o.name,
                    o.shape,
                    repr(o.size),
                    repr(o.padding),
                    repr(o.self_filter_q),
                    o.content,
                ):
                    _frame(h, part.encode())
                _frame(h, o.pose.tobytes())
            known = h.hexdigest()
            object.__setattr__(self, "_digest", known)
        return known

    @property
    def notes(self) -> list[str]:
        """What reading the scene's clouds dropped: ``name: note`` lines."""
        return [f"{o.name}: {o.notes}" for o in self.objects if o.notes]

    def __len__(self) -> int:
        return len(self.objects)


def _frame(h, data: bytes) -> None:
    """Feed ``data`` to the hash ``h`` behind its length: no two field lists hash alike."""
    h.update(len(data).to_bytes(8, "little"))
    h.update(data)


def _frozen(a: object, dtype, where: str, cols: int) -> np.ndarray:
    """A read-only (N, cols) copy of ``a`` as ``dtype``, finite, or one line."""
    try:
        arr = np.array(a, dtype=dtype)
    except (TypeError, ValueError, OverflowError):
        raise PipelineError(f"{where}: expected an (N, {cols}) array of numbers") from None
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise PipelineError(f"{where}: expected shape (N, {cols}), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise PipelineError(f"{where}: holds NaN or inf")
    arr.setflags(write=False)
    return arr


def rigid(T: object, where: str) -> np.ndarray:
    """A read-only (4,4) float64 copy of a rigid transform: finite, rotation orthonormal with
    det +1 (within :data:`RIGID_TOL`), last row (0, 0, 0, 1); else one line."""
    try:
        M = np.array(T, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise PipelineError(f"{where}: expected a 4x4 rigid transform") from None
    if M.shape != (4, 4):
        raise PipelineError(f"{where}: expected a 4x4 rigid transform, got shape {M.shape}")
    if not np.isfinite(M).all():
        raise PipelineError(f"{where}: holds NaN or inf")
    R = M[:3, :3]
    if (
        np.abs(R @ R.T - np.eye(3)).max() > RIGID_TOL
        or np.linalg.det(R) < 0
        or np.abs(M[3] - [0, 0, 0, 1]).max() > 0
    ):
        raise PipelineError(f"{where}: not a rigid transform (a rotation, a translation, 0 0 0 1)")
    if np.abs(M[:3, 3]).max() > MAX_SIZE:
        raise PipelineError(f"{where}: position {M[:3, 3].tolist()} m is beyond {MAX_SIZE:g} m")
    M.setflags(write=False)
    return M


# -- parsing one object ------------------------------------------------------------------------


def _yaml(text: str, path: Path) -> object:
    """The YAML document, after a pass over its events that refuses what a scene never
    needs and a small file can abuse: aliases (a "billion laughs" expands 300 bytes into
    millions of nodes), nesting deeper than :data:`MAX_YAML_DEPTH`, and a key given twice
    in one mapping (the first value would be dropped silently)."""
    import yaml

    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        _check_events(yaml.parse(text, Loader=loader), path)
        return yaml.load(text, Loader=loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = str(getattr(e, "problem", "") or "")
        if "nesting" in problem:  # PyYAML >= 6.0.5 bounds the nesting itself
            raise PipelineError(f"scene {path}: nested too deeply{where}") from None
        why = f": {problem[:80]}" if problem else ""
        raise PipelineError(f"scene {path}: not readable YAML{where}{why}") from None
    except RecursionError:
        raise PipelineError(f"scene {path}: nested too deeply") from None


def _check_events(events, path: Path) -> None:
    import yaml

    stack: list[list] = []  # per open collection: [is_mapping, keys seen, next is a key]
    for ev in events:
        line = f" (line {ev.start_mark.line + 1})" if ev.start_mark is not None else ""
        if isinstance(ev, yaml.AliasEvent) or getattr(ev, "anchor", None):
            raise PipelineError(f"scene {path}: YAML anchors and aliases are not accepted{line}")
        top = stack[-1] if stack else None
        is_key = top is not None and top[0] and top[2]
        if top is not None and top[0]:
            top[2] = not top[2]
        if isinstance(ev, yaml.ScalarEvent) and is_key:
            if ev.value in top[1]:
                raise PipelineError(f"scene {path}: key {short(ev.value)} given twice{line}")
            top[1].add(ev.value)
        elif isinstance(ev, yaml.MappingStartEvent | yaml.SequenceStartEvent):
            stack.append([isinstance(ev, yaml.MappingStartEvent), set(), True])
            if len(stack) > MAX_YAML_DEPTH:
                raise PipelineError(
                    f"scene {path}: nested deeper than {MAX_YAML_DEPTH} levels{line}"
                )
        elif isinstance(ev, yaml.MappingEndEvent | yaml.SequenceEndEvent):
            stack.pop()


def _pose_doc(position=(0, 0, 0), quaternion_xyzw=(0, 0, 0, 1)) -> dict:
    return {"position": _listed(position), "quaternion_xyzw": _listed(quaternion_xyzw)}


def _listed(v: object) -> object:
    return list(v) if isinstance(v, list | tuple | np.ndarray) else v


def _unknown(doc: dict, allowed: set[str], where: str, label: str = "unknown key(s)") -> None:
    """One line naming the keys of ``doc`` outside ``allowed`` (keys of any type)."""
    extra = sorted(
        (k[:40] if isinstance(k, str) else short(k, 40) for k in doc if k not in allowed), key=str
    )
    if extra:
        raise PipelineError(
            f"{where}: {label} {', '.join(extra)} (allowed: {', '.join(sorted(allowed))})"
        )


SHAPE_KEYS = {
    "box": {"size"},
    "cylinder": {"radius", "length"},
    "sphere": {"radius"},
    "mesh": {"path", "scale"},
    "points": {
        "path",
        "mcap",
        "topic",
        "index",
        "resolution",
        "padding",
        "min_points",
        "self_filter_q",
    },
}


def _object(name: str, doc: dict, root: Path = Path("."), source: str = "scene") -> SceneObject:
    """One object of a YAML scene: exactly one shape key, and an optional pose."""
    where = f"{source}: object {short(name)}"
    _unknown(doc, {"name", "pose", *SHAPES}, where, "unknown shape or key")
    shapes_ = [k for k in doc if k in SHAPES]
    if len(shapes_) != 1:
        raise PipelineError(
            f"{where}: needs exactly one shape ({', '.join(SHAPES)}), got {len(shapes_)}"
        )
    shape = shapes_[0]
    spec = doc[shape]
    if not isinstance(spec, dict):
        raise PipelineError(f"{where}: {shape} must be a mapping of its sizes")
    _unknown(spec, SHAPE_KEYS[shape], f"{where}: {shape}")
    pose = pose_matrix(doc.get("pose", {}), f"{where}: pose")
    if shape == "box":
        return SceneObject(name, shape, _lengths(spec, "size", 3, f"{where}: box.size"), pose)
    if shape == "cylinder":
        r = _lengths(spec, "radius", 1, f"{where}: cylinder.radius")
        h = _lengths(spec, "length", 1, f"{where}: cylinder.length")
        return SceneObject(name, shape, (*r, *h), pose)
    if shape == "sphere":
        return SceneObject(
            name, shape, _lengths(spec, "radius", 1, f"{where}: sphere.radius"), pose
        )
    if shape == "points":
        return _points(name, spec, pose, root, where)
    if not isinstance(spec.get("path"), str) or not spec["path"]:
        raise PipelineError(f"{where}: mesh.path must be a file path")
    mesh_path = shapes.resolve(spec["path"], root)
    scale = _lengths(spec | {"scale": spec.get("scale", 1.0)}, "scale", 1, f"{where}: mesh.scale")
    if not mesh_path.is_file():
        raise PipelineError(f"{where}: mesh.path {mesh_path}: file not found")
    return SceneObject(name, shape, scale, pose, path=str(mesh_path.resolve()))


def _points(name: str, spec: dict, pose: np.ndarray, root: Path, where: str) -> SceneObject:
    """A ``points`` object: ``path`` (PLY, PCD, .npy) or ``mcap`` with ``topic`` (and
    ``index``), with the options of :meth:`Scene.points`."""
    from pipeline import clouds

    if ("path" in spec) == ("mcap" in spec):
        raise PipelineError(f"{where}: points needs one of path (PLY, PCD, .npy) or mcap")
    res = _lengths(
        spec | {"resolution": spec.get("resolution", 0.01)},
        "resolution",
        1,
        f"{where}: points.resolution",
    )[0]
    pad = _real(spec.get("padding", 0.0), f"{where}: points.padding")
    k = _count(spec.get("min_points", 1), f"{where}: points.min_points")
    if "mcap" in spec:
        if not isinstance(spec.get("topic"), str) or not spec["topic"]:
            raise PipelineError(f"{where}: points.mcap needs a topic (e.g. /camera/points)")
        index = spec.get("index")
        index = None if index is None else _count(index, f"{where}: points.index", 0)
        f = shapes.resolve(_path(spec["mcap"], f"{where}: points.mcap"), root)
        xyz = clouds.read_mcap(f, spec["topic"], index, f"{where}: points.mcap")
    else:
        if "topic" in spec or "index" in spec:
            raise PipelineError(f"{where}: points.topic and points.index go with points.mcap")
        f = shapes.resolve(_path(spec["path"], f"{where}: points.path"), root)
        xyz = clouds.read(f, f"{where}: points.path")
    q = spec.get("self_filter_q")
    return Scene.points(name, xyz, res, pose, pad, k, q)


def _path(v: object, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise PipelineError(f"{where}: expected a file path, got {short(v)}")
    return v


def _real(x: object, where: str) -> float:
    """A finite real number (not a bool), or one line: a 400-digit integer too."""
    if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating):
        raise PipelineError(f"{where}: {short(x)} is not a number")
    try:
        v = float(x)
    except OverflowError:
        raise PipelineError(f"{where}: {short(x)} is out of range") from None
    if not np.isfinite(v):
        raise PipelineError(f"{where}: {short(x)} is not finite")
    return v


def _count(x: object, where: str, minimum: int = 1) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or x < minimum or x > 10**9:
        raise PipelineError(f"{where}: expected a whole number >= {minimum}, got {short(x)}")
    return int(x)


def _seq(v: object, where: str) -> list:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, list | tuple):
        raise PipelineError(f"{where}: expected a list of numbers, got {short(v)}")
    if len(v) > 64:
        raise PipelineError(f"{where}: expected a few numbers, got {len(v):,}")
    return list(v)


def _length(x: float, where: str) -> float:
    if x <= 0:
        raise PipelineError(f"{where}: {x:g} must be > 0")
    if x > MAX_SIZE:
        raise PipelineError(f"{where}: {x:g} m exceeds {MAX_SIZE:g} m (metres, not mm?)")
    return x


def _lengths(spec: dict, key: str, n: int, where: str) -> tuple[float, ...]:
    """``spec[key]``: n positive finite numbers (m) below :data:`MAX_SIZE`."""
    v = spec.get(key)
    vals = v if isinstance(v, list | tuple) else [v] if n == 1 else None
    if vals is None or len(vals) != n:
        raise PipelineError(f"{where}: expected {n} number{'s' if n > 1 else ''}, got {short(v)}")
    return tuple(_length(_real(x, where), where) for x in vals)


def pose_matrix(doc: object, where: str) -> np.ndarray:
    """A pose mapping (``position`` [x, y, z] m, ``quaternion_xyzw`` [x, y, z, w]) -> (4,4).
    A quaternion whose norm differs from 1 by more than :data:`UNIT_TOL` is refused."""
    if not isinstance(doc, dict):
        raise PipelineError(f"{where}: expected position and quaternion_xyzw, got {short(doc)}")
    _unknown(doc, {"position", "quaternion_xyzw"}, where)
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
        raise PipelineError(f"{where}: expected {n} numbers, got {short(v)}")
    return np.array([_real(x, where) for x in v])
