"""Contact between the robot and a scene (:class:`pipeline.scene.Scene`), with coal through
pinocchio's geometry pool, as :mod:`.collision` checks the robot against itself.

The pairs are every moving collision geometry of the robot (each link, the hand and the
fingers) against every scene object within the robot's reach (an object beyond it can touch
nothing that moves). A geometry fixed to the base (the base link) cannot move, so its pairs
are decided once and not checked again: a scene that touches the base link (a table the
robot stands on) is reported in :attr:`SceneChecker.base_contacts`. Each configuration is
checked on the links' convex hulls first (a hull contains its mesh: hull-free means
mesh-free) and on the exact meshes only where a hull touches.

What a checker is built from is shared, so a scene that changes costs little:

- the robot's parts (its hulls, its hand, its base geometries): once per robot;
- each object's coal geometry: once per content (shape, size, mesh bytes, cloud points);
- the geometry pools: objects go in groups of :data:`GROUP_OBJECTS`, each a pool keyed by
  its objects' contents, not their poses. A scene whose object moved finds the same pools
  and writes the new placement into them before it checks (a lock per group), instead of
  building pools anew. A pool lives while a checker holds it.

The hand alone is checked before any IK (:meth:`SceneChecker.hand_blocked`): every geometry
rigid with the end effector (those on the last joint) is placed from the target pose itself.

Shapes: q (N,nq) rad; end-effector poses T (N,4,4) in the base frame, m.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict

import numpy as np

from pipeline import shapes
from pipeline.errors import PipelineError
from pipeline.kinematics.collision import hulls_in_place, no_cached_guess, pool_threads
from pipeline.kinematics.robot import Robot
from pipeline.scene import Scene, SceneObject

GROUP_OBJECTS = 256  # scene objects per geometry pool (pinocchio's cost grows with n^2)
GEOMETRY_CACHE = 1024  # objects' coal geometries kept (clouds: CLOUD_CACHE)
CLOUD_CACHE = 8
STAND_TOL = 0.01  # m: a base-link contact that lifting the base this much frees is standing on
REACH_MARGIN = 0.05  # m: added to the robot's reach when objects are paired

_lock = threading.Lock()
_parts: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> _RobotParts
_groups: weakref.WeakValueDictionary = weakref.WeakValueDictionary()  # key -> _Group
_geometries: OrderedDict = OrderedDict()  # object key -> (coal geometry, (centre, half))
_clouds: OrderedDict = OrderedDict()  # the same for point clouds (octrees)


def load_mesh(obj: SceneObject):
    """The coal geometry (BVH) of a mesh object: its file, scaled (read once per content:
    :mod:`pipeline.shapes`), or its inline triangles."""
    if obj.vertices is not None:
        return shapes.inline_mesh(obj.vertices, obj.triangles, obj.size[0])
    return shapes.mesh_file(obj.path, obj.size[0], obj.file_digest, f"scene object {obj.name!r}")


def geometry(obj: SceneObject, robot: Robot | None = None):
    """The coal collision geometry of a scene object (centred at its origin). A cloud's
    octree holds its points less those on ``robot``'s links at ``obj.self_filter_q``."""
    return _geometry(obj, robot)[0]


def _geometry(obj: SceneObject, robot: Robot | None):
    """(coal geometry, (box centre (3,), half extents (3,)) in the object's frame), cached
    by the object's content (and, for a self-filtered cloud, its pose and the robot)."""
    filtered = obj.shape == "points" and obj.self_filter_q is not None and robot is not None
    key = (obj.content, obj.size, (id(robot), repr(robot.cfg)) if filtered else 0)
    if filtered:
        key += (obj.pose.tobytes(), obj.self_filter_q)
    cache, size = (_clouds, CLOUD_CACHE) if obj.shape == "points" else (_geometries, GEOMETRY_CACHE)
    with _lock:
        hit = cache.get(key)
        if hit is not None:
            cache.move_to_end(key)
            return hit
    if obj.shape == "mesh":
        g = load_mesh(obj)
    elif obj.shape == "points":
        g = shapes.octree(self_filtered(robot, obj) if filtered else obj.points, obj.size[0])
    else:
        g = shapes.primitive(obj.shape, obj.size)
    hit = (g, _aabb(g))
    with _lock:
        cache[key] = hit
        while len(cache) > size:
            cache.popitem(last=False)
    return hit


def self_filtered(robot: Robot, obj: SceneObject) -> np.ndarray:
    """A cloud's points (N,3) in its frame less those within its resolution of the robot's
    link hulls at ``obj.self_filter_q`` (MoveIt's self filter, on convex hulls)."""
    import pinocchio as pin

    q = robot.check_q(
        np.asarray(obj.self_filter_q)[None], f"scene object {obj.name!r}: self_filter_q"
    )
    if not robot.within_limits(q)[0]:
        raise PipelineError(f"scene object {obj.name!r}: self_filter_q is outside the joint limits")
    parts = robot_parts(robot)
    geom = parts.models[0]
    data, gdata = robot.pin_model.createData(), pin.GeometryData(geom)
    pin.updateGeometryPlacements(robot.pin_model, data, geom, gdata, q[0])
    P = obj.points @ obj.pose[:3, :3].T + obj.pose[:3, 3]  # in the base frame
    keep = np.ones(len(P), bool)
    margin = obj.size[0]
    for i, o in enumerate(geom.geometryObjects):
        M = gdata.oMg[i]
        local = (P - M.translation) @ M.rotation  # into the geometry's frame
        g = o.geometry
        if hasattr(g, "normals"):
            n, off = np.asarray(g.normals()), np.asarray(g.offsets()).ravel()
            c, half = _aabb(g)
            near = np.flatnonzero(keep & (np.abs(local - c) <= half + margin).all(1))
            inside = (local[near] @ n.T + off <= margin).all(1)
            keep[near[inside]] = False
        else:  # a primitive: its box, inflated
            c, half = _aabb(g)
            keep &= ~(np.abs(local - c) <= half + margin).all(1)
    if not keep.any():
        raise PipelineError(f"scene object {obj.name!r}: the self filter left no points")
    return obj.points[keep]


class _RobotParts:
    """What every checker of one robot shares: its hull and exact geometry models (no
    pairs), the moving geometries, the base geometries, the hand, and its reach."""

    def __init__(self, robot: Robot):
        exact = robot.collision_model.copy()
        hulls = robot.collision_model.copy()
        hulls_in_place(hulls)
        for g in (exact, hulls):
            g.removeAllCollisionPairs()
        self.models = (hulls, exact)
        objs = exact.geometryObjects
        self.moving = [i for i, o in enumerate(objs) if o.parentJoint != 0]
        self.base = [
            (o.name, o.geometry, o.placement.homogeneous) for o in objs if o.parentJoint == 0
        ]
        self.hand = _hand_parts(robot, exact)
        bound = robot.chain.reach_bound()
        spheres = [(o.placement.translation, *_bounding_sphere(o.geometry)) for o in objs]
        spread = max(
            (np.linalg.norm(t) + np.linalg.norm(c) + r for t, c, r in spheres), default=0.0
        )
        self.origin = np.asarray(bound.origin, dtype=np.float64)
        self.reach = float(
            bound.ball_radius + np.linalg.norm(bound.wrist_in_ee) + spread + REACH_MARGIN
        )


def robot_parts(robot: Robot) -> _RobotParts:
    with _lock:
        parts = _parts.get(robot)
    if parts is None:
        parts = _RobotParts(robot)
        with _lock:
            parts = _parts.setdefault(robot, parts)
    return parts


class _Group:
    """Up to :data:`GROUP_OBJECTS` scene objects in two geometry pools (hulls, exact), with
    the placements last written into them (``owner``: the checker they are for)."""

    def __init__(
        self,
        robot: Robot,
        parts: _RobotParts,
        geoms: list,
        paddings: list,
        threads: int,
        exact: bool = True,
    ):
        import pinocchio as pin

        self.lock = threading.Lock()
        self.owner: object = None
        self.pools = []
        for model in parts.models[: 2 if exact else 1]:  # (hulls, exact meshes)
            geom = model.copy()
            ids = [
                geom.addGeometryObject(
                    pin.GeometryObject(f"scene/{j}", 0, 0, pin.SE3.Identity(), g)
                )
                for j, g in enumerate(geoms)
            ]
            for i in parts.moving:
                for j in ids:
                    geom.addCollisionPair(pin.CollisionPair(i, j))
            pool = pin.GeometryPool(robot.pin_model, geom, threads)
            no_cached_guess(pool)
            _pad(pool, paddings, len(parts.moving))
            self.pools.append((pool, ids, len(geom.collisionPairs)))

    def place(self, owner: object, poses: np.ndarray) -> None:
        """Write ``poses`` (G,4,4) into every thread's model of both pools (lock held)."""
        import pinocchio as pin

        if self.owner is owner:
            return
        se3 = [pin.SE3(T) for T in poses]
        for pool, ids, _ in self.pools:
            for t in range(pool.size()):
                objs = pool.getGeometryModel(t).geometryObjects
                for j, M in zip(ids, se3, strict=True):
                    objs[j].placement = M
        self.owner = owner


def _pad(pool, paddings: list, n_moving: int) -> None:
    """Each pair with a padded object reports contact within its padding (security margin)."""
    if not any(paddings):
        return
    for t in range(pool.size()):
        reqs = pool.getGeometryData(t).collisionRequests
        for k, req in enumerate(reqs):
            pad = paddings[k % len(paddings)]  # pairs run object-fastest for each robot geometry
            if pad:
                req.security_margin = pad


class SceneChecker:
    """``in_collision(q)``: q (N,nq) rad -> bool (N,), True where the robot touches the scene
    (hulls first, then the exact meshes); ``hand_blocked(R, p)``: poses -> bool (N,),
    True where what is rigid with the end effector touches it. ``scene`` must be in the base
    frame (:meth:`~pipeline.scene.Scene.in_base`)."""

    def __init__(self, robot: Robot, scene: Scene, threads: int = 1):
        if scene.frame != "base":
            raise PipelineError(
                f"{scene.source}: a world-frame scene needs the base pose (Scene.in_base)"
            )
        self.robot, self.scene, self.threads = robot, scene, max(1, int(threads))
        self._parts = parts = robot_parts(robot)
        built = [_geometry(o, robot) for o in scene.objects]
        self._obstacles = [g for g, _ in built]
        self._poses = poses = np.array([o.pose for o in scene.objects])
        self._boxes = _boxes(scene, poses, built)
        self._token = object()  # whom the groups' placements were last written for
        near = _within(self._boxes, parts.origin, parts.reach)
        self._near = np.flatnonzero(near)
        cloud = np.array([scene.objects[i].shape == "points" for i in self._near], bool)
        self._groups = []  # (group, object indices, exact meshes after the hulls)
        for part, exact in ((self._near[~cloud], True), (self._near[cloud], False)):
            for s in range(0, len(part), GROUP_OBJECTS):
                idx = part[s : s + GROUP_OBJECTS]
                self._groups.append((self._group(idx, len(self._groups), exact), idx, exact))

    def _group(self, idx: np.ndarray, slot: int, exact: bool) -> _Group:
        """The pools of the objects ``idx`` in this checker's ``slot``-th group: one a
        scene of the same contents in that slot built (a moved object), else new ones.
        Clouds (``exact`` False) are checked on the links' hulls alone: a hull holds its
        link, so hull-free is mesh-free and every answer stays certified, and a link's
        concavities are finer than a cloud's cells."""
        objs = [self.scene.objects[i] for i in idx]
        key = (
            id(self.robot),
            self.threads,
            slot,
            exact,
            tuple(
                (o.content, o.size, o.padding, o.self_filter_q is not None and o.pose.tobytes())
                for o in objs
            ),
        )
        with _lock:
            g = _groups.get(key)
        if g is None:
            geoms = [self._obstacles[i] for i in idx]
            g = _Group(
                self.robot, self._parts, geoms, [o.padding for o in objs], self.threads, exact
            )
            with _lock:
                g = _groups.setdefault(key, g)
        return g

    @property
    def base_contacts(self) -> list[tuple[str, str]]:
        """(robot geometry, scene object) pairs in contact that can never move apart."""
        import coal

        out = []
        for name, g, T in self._parts.base:
            for so, og in zip(self.scene.objects, self._obstacles, strict=True):
                if _touch(g, T, og, so.pose, coal, so.padding):
                    out.append((name, so.name))
        return out

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """bool (N,): the robot at q (N,nq) rad touches a scene object."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.robot.nq:
            raise ValueError(f"q: expected shape (N, {self.robot.nq}), got {q.shape}")
        hit = np.zeros(len(q), bool)
        if len(q) == 0:
            return hit
        qt = np.asfortranarray(q.T)
        for group, idx, exact in self._groups:
            with group.lock:
                group.place(self._token, self._poses[idx])
                todo = np.flatnonzero(~hit)
                maybe = todo[self._run(group.pools[0], qt[:, todo] if len(todo) < len(q) else qt)]
                if len(maybe) and not exact:
                    hit[maybe] = True
                elif len(maybe):
                    hit[maybe[self._run(group.pools[1], np.asfortranarray(q[maybe].T))]] = True
            if hit.all():
                break
        return hit

    def _run(self, pool_ids_pairs, qt: np.ndarray) -> np.ndarray:
        """Indices of the columns of qt (nq,N) in contact, by one pool."""
        import pinocchio as pin

        pool, _, pairs = pool_ids_pairs
        if qt.shape[1] == 0 or pairs == 0:
            return np.zeros(0, np.int64)
        threads = pool_threads(self.threads, qt.shape[1])
        res = pin.computeCollisionsInParallel(threads, pool, np.asfortranarray(qt), True)
        return np.flatnonzero(np.asarray(res, dtype=bool))

    # -- the hand before any IK --
    def hand_blocked(self, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """bool (N,): at end-effector poses (R (N,3,3), p (N,3) m) in the base frame, a
        geometry rigid with the end effector (the last link, the hand, the fingers) touches
        the scene. Whatever the IK solution, such a pose is blocked. Every part's bounding
        sphere against every object's bounding box at once (exact point-box distances, one
        array operation), coal only for the pairs that may meet."""
        import coal

        R, p = np.asarray(R, dtype=np.float64), np.asarray(p, dtype=np.float64)
        out = np.zeros(len(p), bool)
        hand = self._parts.hand
        if not hand or len(p) == 0:
            return out
        c = np.array([h[2] for h in hand])
        r = np.array([h[3] for h in hand])
        centre = np.einsum("nij,pj->npi", R, c) + p[:, None]  # (N,P,3) in the base frame
        for n, k, o in zip(*np.nonzero(_may_touch(centre, r, self._boxes)), strict=True):
            if not out[n]:
                T_ee = np.eye(4)
                T_ee[:3, :3], T_ee[:3, 3] = R[n], p[n]
                geom, T = hand[k][:2]
                obj = self.scene.objects[o]
                out[n] = _touch(geom, T_ee @ T, self._obstacles[o], obj.pose, coal, obj.padding)
        return out


def _hand_parts(robot: Robot, geom) -> list[tuple[object, np.ndarray, np.ndarray, float]]:
    """The geometries rigid with the end effector: (coal geometry, pose in the end-effector
    frame (4,4), bounding-sphere centre there (3,), radius m)."""
    model = robot.pin_model
    ee = model.frames[robot.ee_frame_id]
    last = model.njoints - 1
    if ee.parentJoint != last:
        return []  # the end effector is not on the last joint: no rigid hand to place
    ee_inv = np.linalg.inv(ee.placement.homogeneous)
    parts = []
    for o in geom.geometryObjects:
        if o.parentJoint != last:
            continue
        T = ee_inv @ o.placement.homogeneous
        c, r = _bounding_sphere(o.geometry)
        parts.append((o.geometry, T, T[:3, :3] @ c + T[:3, 3], r))
    return parts


def footprint_blocked(robot: Robot, scene: Scene, T_world_base: np.ndarray) -> np.ndarray:
    """bool (B,): standing at T_world_base (B,4,4), the robot's base link (every geometry
    fixed to its base) is in the world-frame ``scene``: no configuration frees it. A
    contact that lifting the base by :data:`STAND_TOL` frees is the robot standing on a
    floor or bench (as ``feasible(scene=)`` takes a base-link contact), not a block.
    Bounding spheres against the objects' boxes first, coal where they may meet."""
    import coal

    out = np.zeros(len(T_world_base), bool)
    built = [_geometry(o, robot) for o in scene.objects]
    obstacles = [g for g, _ in built]
    poses = np.array([o.pose for o in scene.objects])
    boxes = _boxes(scene, poses, built)
    lift = np.eye(4)
    lift[2, 3] = STAND_TOL
    for _, g, P in robot_parts(robot).base:
        c, r = _bounding_sphere(g)
        centre = T_world_base[:, :3, :3] @ (P[:3, :3] @ c + P[:3, 3]) + T_world_base[:, :3, 3]
        near = _may_touch(centre[:, None], np.array([r]), boxes)[:, 0]  # (B,O)
        for i, o in zip(*np.nonzero(near), strict=True):
            if not out[i]:
                T = T_world_base[i] @ P
                pad = scene.objects[o].padding
                out[i] = _touch(g, T, obstacles[o], poses[o], coal, pad) and _touch(
                    g, T_world_base[i] @ lift @ P, obstacles[o], poses[o], coal, pad
                )
    return out


def _boxes(scene: Scene, poses: np.ndarray, built: list) -> tuple:
    """(inverse poses (O,4,4), local box centres (O,3), half extents (O,3), padding
    included) of the objects' local AABBs: a rigid pose inverted by transposition."""
    mids = np.array([b[0] for _, b in built])
    halves = np.array([b[1] for _, b in built]) + np.array([[o.padding] for o in scene.objects])
    inv = np.zeros_like(poses)
    Rt = np.transpose(poses[:, :3, :3], (0, 2, 1))
    inv[:, :3, :3], inv[:, 3, 3] = Rt, 1.0
    inv[:, :3, 3] = -np.einsum("oij,oj->oi", Rt, poses[:, :3, 3])
    return inv, mids, halves


def _within(boxes: tuple, origin: np.ndarray, reach: float) -> np.ndarray:
    """bool (O,): object o's box comes within ``reach`` m of ``origin`` (3,)."""
    return _may_touch(origin[None, None], np.array([reach]), boxes)[0, 0]


def _may_touch(centre: np.ndarray, radius: np.ndarray, boxes: tuple) -> np.ndarray:
    """bool (N,P,O): sphere p at centre[n, p] (N,P,3) of ``radius`` (P,) m reaches object o's
    bounding box (:func:`_world_boxes`): the exact point-box distance, every pair at once."""
    inv, mid, half = boxes
    local = np.einsum("oij,npj->npoi", inv[:, :3, :3], centre) + (inv[:, :3, 3] - mid)
    gap = np.sqrt((np.maximum(np.abs(local) - half, 0.0) ** 2).sum(-1))  # (N,P,O) m
    return gap <= radius[None, :, None]


def _touch(g1, T1: np.ndarray, g2, T2: np.ndarray, coal, padding: float = 0.0) -> bool:
    """coal's verdict: do geometries g1 at T1 and g2 at T2 (4,4) touch (distance <= padding)?"""
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    req.security_margin = padding
    tf1 = coal.Transform3s(T1[:3, :3], T1[:3, 3])
    tf2 = coal.Transform3s(T2[:3, :3], T2[:3, 3])
    return bool(coal.collide(g1, tf1, g2, tf2, req, res))


def _aabb(g) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), half extents (3,)) m of geometry g's box in its own frame."""
    g.computeLocalAABB()
    lo, hi = np.asarray(g.aabb_local.min_), np.asarray(g.aabb_local.max_)
    return (lo + hi) / 2, (hi - lo) / 2


def _bounding_sphere(g) -> tuple[np.ndarray, float]:
    """(centre (3,), radius m) of a sphere holding geometry g, in its own frame."""
    c, half = _aabb(g)
    return c, float(np.linalg.norm(half))
