"""Contact between the robot and a scene (:class:`pipeline.scene.Scene`), with coal through
pinocchio's geometry pool, as :mod:`.collision` checks the robot against itself.

The pairs are every moving collision geometry of the robot (each link, the hand and the
fingers) against every scene object. A geometry fixed to the base (the base link) cannot
move, so its pairs are decided once when the checker is built and not checked again: a
scene that touches the base link (a table the robot stands on) is reported in
:attr:`SceneChecker.base_contacts`. Each configuration is checked on the links' convex hulls
first (a hull contains its mesh: hull-free means mesh-free) and on the exact meshes only
where a hull touches.

The hand alone is checked before any IK (:meth:`SceneChecker.hand_blocked`): every geometry
rigid with the end effector (those on the last joint) is placed from the target pose itself.

Shapes: q (N,nq) rad; end-effector poses T (N,4,4) in the base frame, m.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import PipelineError
from pipeline.kinematics.collision import no_cached_guess
from pipeline.kinematics.robot import Robot
from pipeline.scene import Scene, SceneObject

PARALLEL_ROWS = 32  # below this many configurations, one thread


def load_mesh(obj: SceneObject):
    """The coal geometry (BVH) of a mesh object: its file, scaled, or its inline triangles;
    an unreadable or empty mesh is one :class:`PipelineError` naming the object."""
    import coal

    if obj.vertices is not None:
        m = coal.BVHModelOBBRSS()
        m.beginModel(len(obj.triangles), len(obj.vertices))
        m.addVertices(np.asarray(obj.vertices, dtype=np.float64) * obj.size[0])
        m.addTriangles(np.asarray(obj.triangles, dtype=np.int64))
        m.endModel()
        return m
    try:
        m = coal.MeshLoader().load(obj.path, np.full(3, obj.size[0]))
    except (RuntimeError, ValueError) as e:
        lines = [ln.strip() for ln in str(e).splitlines()]  # coal's text: file, function, ...
        why = next((ln for ln in lines if ln.startswith("Failed")), None) or next(
            (ln.removeprefix("message:").strip() for ln in lines if ln.startswith("message:")), "?"
        )
        raise PipelineError(
            f"scene object {obj.name!r}: mesh {obj.path}: unreadable ({why[:160]})"
        ) from None
    if m.num_tris == 0:
        raise PipelineError(f"scene object {obj.name!r}: mesh {obj.path}: holds no triangles")
    return m


def geometry(obj: SceneObject):
    """The coal collision geometry of a scene object (centred at its origin)."""
    import coal

    if obj.shape == "box":
        return coal.Box(*obj.size)
    if obj.shape == "cylinder":
        return coal.Cylinder(obj.size[0], obj.size[1])
    if obj.shape == "sphere":
        return coal.Sphere(obj.size[0])
    return load_mesh(obj)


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
        self._obstacles = [geometry(o) for o in scene.objects]
        self._boxes = [
            _local_box(o, g) for o, g in zip(scene.objects, self._obstacles, strict=True)
        ]
        exact = robot.collision_model.copy()
        hulls = robot.collision_model.copy()
        for obj in hulls.geometryObjects:
            if hasattr(obj.geometry, "buildConvexHull"):
                obj.geometry.buildConvexHull(True, "Qt")
                obj.geometry = obj.geometry.convex
        self.base_contacts = self._static_contacts(exact)
        self._pools = [self._pool(g) for g in (hulls, exact)]
        self._hand = self._hand_parts(exact)

    def _pool(self, geom):
        """A pinocchio geometry pool of the robot's geometries plus the scene's, with only
        the pairs (moving robot geometry, scene object)."""
        import pinocchio as pin

        geom = geom.copy()
        geom.removeAllCollisionPairs()
        robot_ids = [i for i, o in enumerate(geom.geometryObjects) if o.parentJoint != 0]
        scene_ids = []
        for o, g in zip(self.scene.objects, self._obstacles, strict=True):
            scene_ids.append(
                geom.addGeometryObject(
                    pin.GeometryObject(f"scene/{o.name}", 0, 0, pin.SE3(o.pose), g)
                )
            )
        for i in robot_ids:
            for j in scene_ids:
                geom.addCollisionPair(pin.CollisionPair(i, j))
        pool = pin.GeometryPool(self.robot.pin_model, geom, self.threads)
        no_cached_guess(pool)  # a cached GJK guess misses shallow contacts
        return pool, len(geom.collisionPairs)

    def _static_contacts(self, geom) -> list[tuple[str, str]]:
        """(robot geometry, scene object) pairs in contact that can never move apart."""
        import coal

        out = []
        for o in geom.geometryObjects:
            if o.parentJoint != 0:
                continue
            T = o.placement.homogeneous  # fixed to the universe: the base frame
            for so, g in zip(self.scene.objects, self._obstacles, strict=True):
                if _touch(o.geometry, T, g, so.pose, coal):
                    out.append((o.name, so.name))
        return out

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """bool (N,): the robot at q (N,nq) rad touches a scene object."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.robot.nq:
            raise ValueError(f"q: expected shape (N, {self.robot.nq}), got {q.shape}")
        hit = self._run(self._pools[0], q)
        if hit.any():
            maybe = np.flatnonzero(hit)
            hit[maybe] = self._run(self._pools[1], q[maybe])
        return hit

    def _run(self, pool_pairs, q: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        pool, pairs = pool_pairs
        if len(q) == 0 or pairs == 0:
            return np.zeros(len(q), bool)
        threads = self.threads if len(q) >= PARALLEL_ROWS else 1
        res = pin.computeCollisionsInParallel(threads, pool, np.asfortranarray(q.T), True)
        return np.asarray(res, dtype=bool)

    # -- the hand before any IK --
    def _hand_parts(self, geom) -> list[tuple[object, np.ndarray, np.ndarray, float]]:
        """The geometries rigid with the end effector: (coal geometry, pose in the
        end-effector frame (4,4), bounding-sphere centre there (3,), radius m)."""
        model = self.robot.pin_model
        ee = model.frames[self.robot.ee_frame_id]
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

    def hand_blocked(self, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """bool (N,): at end-effector poses (R (N,3,3), p (N,3) m) in the base frame, a geometry rigid
        with the end effector (the last link, the hand, the fingers) touches the scene.
        Whatever the IK solution, such a pose is blocked. Every part's bounding sphere
        against every object's bounding box at once (exact point-box distances, one
        array operation), coal only for the pairs that may meet."""
        import coal

        R, p = np.asarray(R, dtype=np.float64), np.asarray(p, dtype=np.float64)
        out = np.zeros(len(p), bool)
        if not self._hand or len(p) == 0:
            return out
        c = np.array([h[2] for h in self._hand])
        r = np.array([h[3] for h in self._hand])
        centre = np.einsum("nij,pj->npi", R, c) + p[:, None]  # (N,P,3) in the base frame
        for n, k, o in zip(*np.nonzero(_may_touch(centre, r, self._boxes)), strict=True):
            if not out[n]:
                T_ee = np.eye(4)
                T_ee[:3, :3], T_ee[:3, 3] = R[n], p[n]
                geom, T = self._hand[k][:2]
                out[n] = _touch(
                    geom, T_ee @ T, self._obstacles[o], self.scene.objects[o].pose, coal
                )
        return out


def footprint_blocked(robot: Robot, scene: Scene, T_world_base: np.ndarray) -> np.ndarray:
    """bool (B,): standing at T_world_base (B,4,4), the robot's base link (every geometry
    fixed to its base) touches the world-frame ``scene``: no configuration frees it.
    Bounding spheres against the objects' boxes first, coal where they may meet."""
    import coal

    out = np.zeros(len(T_world_base), bool)
    obstacles = [geometry(o) for o in scene.objects]
    boxes = [_local_box(o, g) for o, g in zip(scene.objects, obstacles, strict=True)]
    for go in robot.collision_model.geometryObjects:
        if go.parentJoint != 0:
            continue
        P = go.placement.homogeneous
        c, r = _bounding_sphere(go.geometry)
        centre = T_world_base[:, :3, :3] @ (P[:3, :3] @ c + P[:3, 3]) + T_world_base[:, :3, 3]
        near = _may_touch(centre[:, None], np.array([r]), boxes)[:, 0]  # (B,O)
        for i, o in zip(*np.nonzero(near), strict=True):
            if not out[i]:
                out[i] = _touch(
                    go.geometry, T_world_base[i] @ P, obstacles[o], scene.objects[o].pose, coal
                )
    return out


def _may_touch(centre: np.ndarray, radius: np.ndarray, boxes: list) -> np.ndarray:
    """bool (N,P,O): sphere p at centre[n, p] (N,P,3) of ``radius`` (P,) m reaches object o's
    bounding box (:func:`_local_box`): the exact point-box distance, every pair at once."""
    inv = np.array([b[0] for b in boxes])
    mid, half = np.array([b[1] for b in boxes]), np.array([b[2] for b in boxes])
    local = np.einsum("oij,npj->npoi", inv[:, :3, :3], centre) + (inv[:, :3, 3] - mid)
    gap = np.sqrt((np.maximum(np.abs(local) - half, 0.0) ** 2).sum(-1))  # (N,P,O) m
    return gap <= radius[None, :, None]


def _touch(g1, T1: np.ndarray, g2, T2: np.ndarray, coal) -> bool:
    """coal's verdict: do geometries g1 at T1 and g2 at T2 (4,4) touch (distance <= 0)?"""
    req, res = coal.CollisionRequest(), coal.CollisionResult()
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


def _local_box(obj: SceneObject, g) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(inverse pose (4,4), box centre (3,), half extents (3,)) of an object's local AABB."""
    return (np.linalg.inv(obj.pose), *_aabb(g))
