"""Rerun backend: each recording logs the arm's link meshes once (static) and draws every
configuration by instance poses alone; each file carries its blueprint.

Files are written through a binary stream by this process (not rerun's file sink), so a
full or read-only disk is one :class:`PipelineError` naming the path, never a hang.
"""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError, io_reason
from pipeline.recording.meshes import DEFAULT_CELL, link_meshes
from pipeline.recording.recorder import link_poses

LINEUP_SPACING = 1.6  # m between the arms of train.rrd's fixed test poses (along +y)
VERDICT_COLOURS = {  # grasp candidates: the model's verdict against IK's
    "agree_feasible": [40, 180, 60],
    "agree_infeasible": [150, 150, 150],
    "false_positive": [220, 40, 40],
    "false_negative": [245, 150, 20],
}


class RerunFile:
    """A rerun recording stream whose bytes this process writes to ``path``."""

    def __init__(self, path: Path, app: str):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream(app, recording_id=str(uuid.uuid4()))
        self._stream = self.rec.binary_stream()
        try:
            self._fh = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        except OSError as e:
            raise PipelineError(
                f"{self.path}: cannot write the recording ({io_reason(e)})"
            ) from None

    def _write(self) -> None:
        """Write the whole stream (one read: RRD chunks read in several pieces and
        concatenated do not make one valid file)."""
        data = self._stream.read(flush=True)
        if not data:
            return
        try:
            self._fh.write(data)
        except OSError as e:
            self.abandon()
            raise PipelineError(
                f"{self.path}: cannot write the recording ({io_reason(e)})"
            ) from None

    def close(self, blueprint=None) -> None:
        """Send ``blueprint`` (a ``rerun.blueprint.Blueprint``), write everything, close."""
        if blueprint is not None:
            self.rec.send_blueprint(blueprint)
        self._write()
        try:
            self._fh.close()
        except OSError as e:
            raise PipelineError(
                f"{self.path}: cannot write the recording ({io_reason(e)})"
            ) from None

    def abandon(self) -> None:
        """Drop what is buffered and close the file (a failed stage; staging removes it).
        Everything still in rerun's pipeline is flushed and read away too: left there, the
        SDK warns "Dropping data" at exit, after the stage's own last line."""
        with contextlib.suppress(Exception):
            self._stream.read(flush=True)
        with contextlib.suppress(OSError):
            self._fh.close()


class Arms:
    """The robot's meshes logged once under ``<root>/<link>`` (static); :meth:`draw` places
    any number of arms at the current time by one ``InstancePoses3D`` per link."""

    def __init__(self, f: RerunFile, robot, root: str = "arm", cell: float = DEFAULT_CELL):
        rr = f.rr
        self.f, self.robot, self.root = f, robot, root
        self.meshes = link_meshes(robot, cell)
        for m in self.meshes:
            f.rec.log(
                f"{root}/{m.name}",
                rr.Mesh3D(
                    vertex_positions=m.vertices,
                    triangle_indices=m.triangles,
                    vertex_normals=m.normals,
                    albedo_factor=m.colour,
                ),
                static=True,
            )
        self._names = {m.name for m in self.meshes}

    def draw(self, qs: np.ndarray, offsets: np.ndarray | None = None) -> None:
        """Arms in configurations qs (n, nq), arm i shifted by offsets[i] (n, 3) m."""
        qs = np.atleast_2d(np.asarray(qs, np.float64))
        off = np.zeros((len(qs), 3)) if offsets is None else np.asarray(offsets, np.float64)
        per_link: dict[str, tuple[list, list]] = {n: ([], []) for n in self._names}
        for q, o in zip(qs, off, strict=True):
            for name, R, p, _, _ in link_poses(self.robot, q):
                if name in per_link:
                    per_link[name][0].append(p + o)
                    per_link[name][1].append(R)
        for name, (ps, Rs) in per_link.items():
            self.f.rec.log(
                f"{self.root}/{name}",
                self.f.rr.InstancePoses3D(
                    translations=np.array(ps).reshape(-1, 3), mat3x3=np.array(Rs).reshape(-1, 3, 3)
                ),
            )

    def hide(self) -> None:
        """No arm from this instant on (an empty pose list would draw the meshes at the
        origin): every link scaled to nothing."""
        for name in self._names:
            self.f.rec.log(
                f"{self.root}/{name}",
                self.f.rr.InstancePoses3D(translations=[[0, 0, 0]], scales=[[0, 0, 0]]),
            )


def _frame(
    rr, rec, entity: str, R: np.ndarray, p: np.ndarray, size: float = 0.1, static: bool = False
) -> None:
    rec.log(entity, rr.Transform3D(translation=p, mat3x3=R), static=static)
    rec.log(entity, rr.TransformAxes3D(size), static=static)


def framing_eye(points: np.ndarray, direction=(1.0, -1.6, 0.9), margin: float = 0.75):
    """An ``EyeControls3D`` looking from ``direction`` at the box that holds points (n, 3)
    m and an arm standing at the origin (1 m wide, 1 m tall), far enough that the box
    fits rerun's ~50 deg field of view."""
    import rerun.blueprint as rrb

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    reach = np.array([0.3, 0.3, 0.0])  # room for an arm around each point
    pts = np.vstack([pts, pts - reach, pts + reach, [[-0.5, -0.5, 0.0], [0.5, 0.5, 1.0]]])
    lo, hi = pts.min(0) - 0.1, pts.max(0) + 0.1
    centre = (lo + hi) / 2
    d = np.asarray(direction, np.float64)
    d /= np.linalg.norm(d)
    dist = margin * 0.5 * np.linalg.norm(hi - lo) / np.tan(np.radians(25))
    return rrb.archetypes.EyeControls3D(
        position=(centre + dist * d).tolist(), look_target=centre.tolist(), eye_up=[0, 0, 1]
    )


def stepped_blueprint(view, timeline: str):
    """One 3D view over a paused, collapsed time panel on ``timeline``: the layout of the
    recordings that step through configurations (poses, grasp, place)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        view,
        rrb.TimePanel(timeline=timeline, state="collapsed", play_state="paused"),
        collapse_panels=True,
    )


def curve_group(name: str) -> str:
    """The plot a training curve belongs to in train.rrd's blueprint."""
    if name.startswith("train/") or name.startswith("test/L_"):
        return "losses"
    if "TPR" in name or "TNR" in name:
        return "feasibility"
    if name.startswith("inverse/"):
        return "inverse_error"
    if name.startswith("throughput/"):
        return "throughput"
    return "schedule"  # learning rates, rho_x / rho_c


CURVE_PLOTS = {
    "losses": "losses (train: every 25 steps; test: per epoch)",
    "feasibility": "feasibility TPR / TNR (per epoch)",
    "inverse_error": "I(x, 0) median error: mm and deg (per epoch)",
    "throughput": "throughput (samples/s)",
    "schedule": "learning rates, rho_x, rho_c",
}


class RerunRecorder:
    """train.rrd: curves grouped by :func:`curve_group` under ``curves/<group>/<name>``
    (per-step values on the ``step`` timeline, per-epoch values on ``epoch`` and ``step``),
    the fixed test poses and, per epoch, I(x, 0)'s arm for each, lined up along +y."""

    def __init__(self, path: Path, robot, app: str = "pipeline"):
        self.f = RerunFile(path, app)
        self.rr, self.rec, self._robot = self.f.rr, self.f.rec, robot
        self.arms: Arms | None = None
        self._targets: dict[str, int] = {}
        self._styled: set[str] = set()
        self._series: dict[str, tuple[str, list, list, list]] = {}  # entity -> name, columns

    def _offset(self, name: str) -> np.ndarray:
        return np.array(
            [0.0, LINEUP_SPACING * self._targets.setdefault(name, len(self._targets)), 0.0]
        )

    def scalars(self, values: dict[str, float], step: int, epoch: int | None = None) -> None:
        """Buffer the values; :meth:`robots` (once per epoch) and :meth:`close` send each
        series as one column chunk. Logged one call at a time, training's sparse values
        became one chunk each, ~2,800 chunks (4.9 MB) for the default run."""
        for name, v in values.items():
            if v is None or not np.isfinite(v) or name == "seconds":
                continue
            _, steps, epochs, vals = self._series.setdefault(
                f"curves/{curve_group(name)}/{name}", (name, [], [], [])
            )
            steps.append(int(step))
            epochs.append(None if epoch is None else int(epoch))
            vals.append(float(v))

    def _send_series(self) -> None:
        rr = self.rr
        for ent, (name, steps, epochs, vals) in self._series.items():
            if not steps:
                continue
            per_epoch = None not in epochs
            if ent not in self._styled:  # per-epoch series: lines with a marker per epoch
                self.rec.log(ent, rr.SeriesLines(names=name), static=True)
                if per_epoch:
                    self.rec.log(ent, rr.SeriesPoints(names=name, marker_sizes=3.0), static=True)
                self._styled.add(ent)
            index = [rr.TimeColumn("step", sequence=steps)]
            if per_epoch:
                index.append(rr.TimeColumn("epoch", sequence=epochs))
            rr.send_columns(
                ent, indexes=index, columns=rr.Scalars.columns(scalars=vals), recording=self.rec
            )
            for column in (steps, epochs, vals):
                column.clear()

    def target(self, name: str, x: np.ndarray) -> None:
        from pipeline.kinematics.pose import decode

        R, p = decode(np.asarray(x)[None])
        _frame(self.rr, self.rec, f"targets/{name}", R[0], p[0] + self._offset(name), static=True)

    def robots(self, qs: dict[str, np.ndarray], epoch: int, step: int) -> None:
        """The arms of one instant, arm ``name`` beside its target."""
        self._send_series()
        if self.arms is None:
            self.arms = Arms(self.f, self._robot)
        self.rec.set_time("epoch", sequence=int(epoch))
        self.rec.set_time("step", sequence=int(step))
        names = list(qs)
        self.arms.draw(np.array([qs[n] for n in names]), np.array([self._offset(n) for n in names]))

    def blueprint(self):
        import rerun.blueprint as rrb

        spots = np.array([self._offset(n) for n in self._targets]).reshape(-1, 3)
        arm = rrb.Spatial3DView(
            origin="/",
            contents=["+ /arm/**", "+ /targets/**"],
            name="I(x, 0) at the fixed test poses (scrub epoch or step)",
            eye_controls=framing_eye(spots, direction=(1.0, 0.0, 0.4), margin=1.15),
        )
        plots = [
            rrb.TimeSeriesView(origin=f"/curves/{g}", name=title)
            for g, title in CURVE_PLOTS.items()
        ]
        return rrb.Blueprint(
            rrb.Horizontal(arm, rrb.Grid(*plots, grid_columns=2), column_shares=[1, 1]),
            rrb.TimePanel(timeline="step", state="collapsed", play_state="following"),
            collapse_panels=True,
        )

    def close(self) -> None:
        self._send_series()
        self.f.close(self.blueprint())

    def abandon(self) -> None:
        self.f.abandon()


SCENE_COLOUR = [150, 120, 90, 140]  # the scene's solids: a translucent wood
CLOUD_COLOUR = [70, 150, 200, 255]  # a sensed cloud's points
CLOUD_POINTS = 20_000  # a cloud is drawn decimated to at most this many points (file size)


def log_scene(f: RerunFile, scene, root: str = "scene") -> None:
    """Each object of ``scene`` (:class:`~pipeline.scene.Scene`) once, static, under
    ``<root>/<name>``: its pose as a transform, then a box, cylinder (axis z), ellipsoid,
    triangle mesh or point cloud (every k-th point: at most :data:`CLOUD_POINTS`, each
    drawn as a cell of the octree's resolution) in its own frame, with its name as the
    label."""
    import rerun as rr

    from pipeline.kinematics.contact import load_mesh

    for o in scene.objects:
        path = f"{root}/{o.name.replace('/', '_')}"
        f.rec.log(
            path, rr.Transform3D(translation=o.pose[:3, 3], mat3x3=o.pose[:3, :3]), static=True
        )
        look = {"colors": [SCENE_COLOUR], "labels": [o.name], "show_labels": False}
        if o.shape == "box":
            shape = rr.Boxes3D(half_sizes=[np.asarray(o.size) / 2], fill_mode="solid", **look)
        elif o.shape == "cylinder":
            shape = rr.Cylinders3D(
                lengths=[o.size[1]], radii=[o.size[0]], fill_mode="solid", **look
            )
        elif o.shape == "sphere":
            shape = rr.Ellipsoids3D(half_sizes=[[o.size[0]] * 3], fill_mode="solid", **look)
        elif o.shape == "points":
            step = max(1, -(-len(o.points) // CLOUD_POINTS))
            pts = o.points[::step].astype(np.float32)
            shape = rr.Points3D(pts, radii=o.size[0] / 2, colors=[CLOUD_COLOUR])
        else:
            m = load_mesh(o)
            v = np.array([m.vertices(i) for i in range(m.num_vertices)])
            t = np.array([[m.tri_indices(i)[j] for j in range(3)] for i in range(m.num_tris)])
            shape = rr.Mesh3D(
                vertex_positions=v, triangle_indices=t, vertex_colors=[SCENE_COLOUR] * len(v)
            )
        f.rec.log(f"{path}/shape", shape, static=True)


def poses_recording(
    path: Path, robot, x: np.ndarray, qs: np.ndarray, ok: np.ndarray, scene=None
) -> None:
    """``poses.rrd``: targets x (n, 9) each with its verified solutions among qs (n, k, nq)
    (ok (n, k)), one arm at a time on the ``solution`` timeline (the ``target`` timeline
    names the target); every target stays drawn, the current one larger; a base-frame
    ``scene``, when given, drawn once, static."""
    import rerun as rr
    import rerun.blueprint as rrb

    from pipeline.kinematics.pose import decode

    f = RerunFile(path, "pipeline-evaluate")
    arms = Arms(f, robot)
    if scene is not None:
        log_scene(f, scene)
    R, p = decode(np.asarray(x, np.float64))
    for i in range(len(x)):
        _frame(rr, f.rec, f"targets/{i}", R[i], p[i], size=0.06, static=True)
    step = 0
    for i in range(len(x)):
        verified = qs[i][ok[i]]
        for j in range(max(len(verified), 1)):  # a target without one still gets its instant
            f.rec.set_time("solution", sequence=step)
            f.rec.set_time("target", sequence=i)
            _frame(rr, f.rec, "current_target", R[i], p[i], size=0.15)
            text = (
                f"target {i}: verified solution {j + 1} of {len(verified)}"
                if len(verified)
                else f"target {i}: no verified solution"
            )
            f.rec.log("current_target/label", rr.Points3D([[0, 0, 0]], radii=0.01, labels=[text]))
            if len(verified):
                arms.draw(verified[j : j + 1])
            else:
                arms.hide()  # no arm at this instant
            step += 1
    view = rrb.Spatial3DView(
        origin="/",
        contents=["+ /arm/**", "+ /targets/**", "+ /current_target/**", "+ /scene/**"],
        name="each target's verified solutions (timeline: solution)",
        eye_controls=framing_eye(p),
    )
    f.close(stepped_blueprint(view, "solution"))


def grasp_recording(
    path: Path, robot, obj_mesh: tuple[np.ndarray, np.ndarray], scenes: list, strips, scene=None
) -> None:
    """``grasp.rrd``: each object, its grasp candidates as gripper strips grouped by the
    model's verdict against the truth (``VERDICT_COLOURS``; IK's label or a certified
    solution, :func:`pipeline.stages.grasp_demo.certified`), and the kept solutions one at a time
    on the ``kept`` timeline, the candidate being reached drawn thick with its one label.

    ``scenes``: one dict per object with ``T_obj`` (4, 4), ``Tb`` (m, 4, 4), ``feasible``
    and ``truth`` (m,) bool, and ``kept``: a list of (candidate index, q (nq,)).
    ``strips(T)`` gives a candidate's line strips; ``scene`` (base frame), when given, is
    drawn once, static."""
    import rerun as rr
    import rerun.blueprint as rrb

    f = RerunFile(path, "pipeline-grasp-demo")
    arms = Arms(f, robot)
    if scene is not None:
        log_scene(f, scene)
    verts, tris = obj_mesh
    centres = []
    for s, sc in enumerate(scenes):
        base = f"object{s}"
        centres.append(sc["T_obj"][:3, 3])
        f.rec.log(
            f"{base}/object",
            rr.Mesh3D(
                vertex_positions=verts + sc["T_obj"][:3, 3],
                triangle_indices=tris,
                albedo_factor=[0.5, 0.4, 0.75],
            ),
            static=True,
        )
        feas, truth = np.asarray(sc["feasible"]), np.asarray(sc["truth"])
        verdict = {
            "agree_feasible": feas & truth,
            "agree_infeasible": ~feas & ~truth,
            "false_positive": feas & ~truth,
            "false_negative": ~feas & truth,
        }
        for name, mask in verdict.items():
            lines = [ln for i in np.flatnonzero(mask) for ln in strips(sc["Tb"][i])]
            if lines:
                f.rec.log(
                    f"{base}/candidates/{name}",
                    rr.LineStrips3D(lines, colors=VERDICT_COLOURS[name], radii=0.0015),
                    static=True,
                )
    step = 0
    for s, sc in enumerate(scenes):
        for rank, (i, q) in enumerate(sc["kept"]):
            f.rec.set_time("kept", sequence=step)
            f.rec.log(
                "reaching",
                rr.LineStrips3D(
                    strips(sc["Tb"][i]),
                    colors=[30, 90, 230],
                    radii=0.004,
                    labels=[f"object {s}, candidate {i} (rank {rank + 1})", ""],
                ),
            )
            arms.draw(np.asarray(q)[None])
            step += 1
    view = rrb.Spatial3DView(
        origin="/",
        name="candidates: green agree, red false positive, orange "
        "false negative, grey both no (timeline: kept)",
        eye_controls=framing_eye(np.array(centres), direction=(0.3, -1.6, 0.9), margin=0.55),
    )
    f.close(stepped_blueprint(view, "kept"))


def reach_map_recording(
    path: Path, robot, centres: np.ndarray, index: np.ndarray, voxel: float, q: np.ndarray
) -> None:
    """``reach_map.rrd``: voxel centres (M,3) m as points coloured by their reachability
    index (M,) in [0, 1] (viridis), the arm in configuration q (nq,) (each link mesh logged
    once), and a blueprint with two 3D views: the map cut open at y = 0 (the half y <= 0,
    seen from +y, so the interior and the arm show) and every voxel."""
    import matplotlib
    import rerun as rr
    import rerun.blueprint as rrb

    f = RerunFile(path, "pipeline-reach-map")
    colours = (matplotlib.colormaps["viridis"](np.clip(index, 0, 1))[:, :3] * 255).astype(np.uint8)
    cut = centres[:, 1] <= voxel / 2
    for name, keep in (("cut_y0", cut), ("all", np.ones(len(centres), bool))):
        f.rec.log(
            f"map/{name}",
            rr.Points3D(centres[keep], colors=colours[keep], radii=voxel * 0.3),
            static=True,
        )
    Arms(f, robot).draw(np.asarray(q)[None])
    r = float(np.abs(centres).max()) if len(centres) else 1.0
    eye = rrb.archetypes.EyeControls3D(
        position=[1.1 * r, 2.1 * r, 0.9 * r], look_target=[0.0, 0.0, 0.3], eye_up=[0, 0, 1]
    )
    views = [
        rrb.Spatial3DView(
            origin="/",
            name="cut open at y = 0 (index: purple 0, yellow 1)",
            contents=["+ /**", "- /map/all"],
            eye_controls=eye,
        ),
        rrb.Spatial3DView(
            origin="/", name="every voxel", contents=["+ /**", "- /map/cut_y0"], eye_controls=eye
        ),
    ]
    f.close(rrb.Blueprint(rrb.Tabs(*views), rrb.TimePanel(state="collapsed"), collapse_panels=True))


def placement_recording(
    path: Path,
    robot,
    bases: np.ndarray,
    score: np.ndarray,
    pc,
    best: np.ndarray,
    T_tasks: np.ndarray,
    qs: list,
    scene=None,
) -> None:
    """``place.rrd``: the best score over yaw per floor position as coloured points, the task
    frames, the world-frame ``scene`` (static, when given), and the arm standing at the best
    base (x, y, z, yaw) reaching each task pose in turn on the ``task`` timeline (its verified
    solution; tasks without one are skipped). Each link mesh is logged once; a blueprint
    frames the scene from above and aside."""
    import matplotlib
    import rerun as rr
    import rerun.blueprint as rrb

    f = RerunFile(path, "pipeline-place-base")
    xs, ys = np.unique(bases[:, 0]), np.unique(bases[:, 1])
    best_xy = score.reshape(len(xs), len(ys), -1).max(-1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    colours = (matplotlib.colormaps["viridis"](best_xy.ravel())[:, :3] * 255).astype(np.uint8)
    f.rec.log(
        "floor/score",
        rr.Points3D(
            np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)], colors=colours, radii=pc.step * 0.35
        ),
        static=True,
    )
    for i, T in enumerate(T_tasks):
        _frame(rr, f.rec, f"tasks/{i}", T[:3, :3], T[:3, 3], size=0.04, static=True)
    if scene is not None:
        log_scene(f, scene)
    c, s_ = np.cos(best[3]), np.sin(best[3])
    f.rec.log(
        "poses/best",
        rr.Transform3D(translation=best[:3], mat3x3=[[c, -s_, 0], [s_, c, 0], [0, 0, 1]]),
        static=True,
    )
    arms = Arms(f, robot, root="poses/best/arm")
    for i, q in enumerate(qs):
        if q is None:
            continue
        f.rec.set_time("task", sequence=i)
        f.rec.log(
            "current_task", rr.Points3D([T_tasks[i, :3, 3]], radii=0.025, colors=[[229, 57, 53]])
        )
        arms.draw(np.asarray(q)[None])
    centre = T_tasks[:, :3, 3].mean(0)
    eye = rrb.archetypes.EyeControls3D(
        position=[best[0] - 1.2, best[1] - 1.8, 1.6], look_target=centre.tolist(), eye_up=[0, 0, 1]
    )
    view = rrb.Spatial3DView(
        origin="/", name="best base: the arm reaching each task (timeline: task)", eye_controls=eye
    )
    f.close(stepped_blueprint(view, "task"))


PATH_COLOURS = {"followed": [40, 180, 80], "ahead": [150, 150, 150], "break": [230, 40, 40]}


def path_recording(path: Path, robot, paths: list[np.ndarray], results: list, scene=None) -> None:
    """``path.rrd``: each tool path X (T, 9) as a line strip (green where followed, grey
    beyond), the arm following it one waypoint at a time on the ``waypoint`` timeline (the
    ``path`` timeline names the path), and where it breaks a red marker labelled with the
    waypoint and the reason; a base-frame ``scene``, when given, drawn once, static.
    ``results``: :class:`~pipeline.paths.PathResult` per path."""
    import rerun as rr
    import rerun.blueprint as rrb

    from pipeline.kinematics.pose import decode

    f = RerunFile(path, "pipeline-path-check")
    arms = Arms(f, robot)
    if scene is not None:
        log_scene(f, scene)
    step = 0
    everything = []
    for i, (X, res) in enumerate(zip(paths, results, strict=True)):
        R, p = decode(X)
        everything.append(p)
        n = int(res.ok.sum())
        strips = [p[: max(n, 1)]] + ([p[max(n - 1, 0) :]] if n < len(p) else [])
        colours = [PATH_COLOURS["followed"]] + [PATH_COLOURS["ahead"]] * (len(strips) - 1)
        f.rec.log(f"paths/{i}", rr.LineStrips3D(strips, colors=colours, radii=0.004), static=True)
        if res.broken_at is not None:
            b = res.broken_at
            f.rec.log(
                f"paths/{i}/break",
                rr.Points3D(
                    [p[b]],
                    radii=0.02,
                    colors=[PATH_COLOURS["break"]],
                    labels=[f"path {i}: breaks at waypoint {b} ({res.reason})"],
                ),
                static=True,
            )
        for t in range(len(X)):
            f.rec.set_time("waypoint", sequence=step)
            f.rec.set_time("path", sequence=i)
            _frame(rr, f.rec, "current_waypoint", R[t], p[t], size=0.08)
            if res.ok[t]:
                arms.draw(res.q[t : t + 1])
            else:
                arms.hide()
            step += 1
            if not res.ok[t]:
                break  # the arm stops where the path breaks
    view = rrb.Spatial3DView(
        origin="/",
        contents=["+ /arm/**", "+ /paths/**", "+ /current_waypoint/**", "+ /scene/**"],
        name="each tool path, followed (timeline: waypoint)",
        eye_controls=framing_eye(np.concatenate(everything)),
    )
    f.close(stepped_blueprint(view, "waypoint"))
