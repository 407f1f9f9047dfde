"""Rerun backend: curves on a ``step`` timeline, the robot's meshes per ``epoch``."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np

from pipeline.recording.recorder import link_poses


def _media_type(path: str) -> str | None:
    return "model/vnd.collada+xml" if path.lower().endswith(".dae") else None


class RerunRecorder:
    def __init__(self, path: Path, robot, app: str = "pipeline"):
        import rerun as rr

        self.rr = rr
        self._robot = robot
        self.rec = rr.RecordingStream(app, recording_id=str(uuid.uuid4()))
        self.rec.save(str(path))  # before anything is logged
        self._meshes_logged: set[str] = set()

    def scalar(self, name: str, value: float, step: int) -> None:
        self.scalars({name: value}, step)

    def scalars(self, values: dict[str, float], step: int) -> None:
        rr = self.rr
        self.rec.set_time("step", sequence=int(step))
        for name, v in values.items():
            if v is not None and np.isfinite(v):
                self.rec.log(f"curves/{name}", rr.Scalars(float(v)))

    def target(self, name: str, x: np.ndarray) -> None:
        from pipeline.kinematics.pose import decode

        rr = self.rr
        R, p = decode(np.asarray(x)[None])
        self.rec.log(f"poses/{name}/target", rr.Transform3D(translation=p[0], mat3x3=R[0]),
                     static=True)  # fmt: skip
        self.rec.log(f"poses/{name}/target", rr.TransformAxes3D(0.1), static=True)

    def robot(self, name: str, q: np.ndarray, epoch: int, step: int) -> None:
        self.rec.set_time("epoch", sequence=int(epoch))
        self.rec.set_time("step", sequence=int(step))
        self.links(name, q)

    def links(self, name: str, q: np.ndarray) -> None:
        """The arm in configuration q under ``poses/<name>/robot`` at the current time: each
        link's mesh once (static), then only its transform."""
        rr = self.rr
        for gname, R, p, mesh, scale in link_poses(self._robot, q):
            ent = f"poses/{name}/robot/{gname}"
            if ent not in self._meshes_logged and mesh and Path(mesh).is_file():
                self.rec.log(ent, rr.Asset3D(path=mesh, media_type=_media_type(mesh)), static=True)
                self._meshes_logged.add(ent)
            self.rec.log(ent, rr.Transform3D(translation=p, mat3x3=R, scale=scale))

    def close(self) -> None:
        self.rec.flush()


def reach_map_recording(path: Path, robot, centres: np.ndarray, index: np.ndarray,
                        voxel: float, q: np.ndarray) -> None:  # fmt: skip
    """``reach_map.rrd``: voxel centres (M,3) m as points coloured by their reachability
    index (M,) in [0, 1] (viridis), the arm in configuration q (nq,) (each link mesh logged
    once), and a blueprint with two 3D views: the map cut open at y = 0 (the half y <= 0,
    seen from +y, so the interior and the arm show) and every voxel."""
    import matplotlib
    import rerun as rr
    import rerun.blueprint as rrb

    rec = RerunRecorder(path, robot, app="pipeline-reach-map")
    colours = (matplotlib.colormaps["viridis"](np.clip(index, 0, 1))[:, :3] * 255).astype(np.uint8)
    cut = centres[:, 1] <= voxel / 2
    for name, keep in (("cut_y0", cut), ("all", np.ones(len(centres), bool))):
        rec.rec.log(f"map/{name}", rr.Points3D(centres[keep], colors=colours[keep],
                                               radii=voxel * 0.3), static=True)  # fmt: skip
    rec.robot("arm", q, 0, 0)
    r = float(np.abs(centres).max()) if len(centres) else 1.0
    eye = rrb.archetypes.EyeControls3D(position=[1.1 * r, 2.1 * r, 0.9 * r],
                                       look_target=[0.0, 0.0, 0.3], eye_up=[0, 0, 1])  # fmt: skip
    views = [rrb.Spatial3DView(origin="/", name="cut open at y = 0 (index: purple 0, yellow 1)",
                               contents=["+ /**", "- /map/all"], eye_controls=eye),
             rrb.Spatial3DView(origin="/", name="every voxel", contents=["+ /**", "- /map/cut_y0"],
                               eye_controls=eye)]  # fmt: skip
    rec.rec.send_blueprint(rrb.Blueprint(rrb.Tabs(*views), collapse_panels=True))
    rec.close()


def placement_recording(path: Path, robot, bases: np.ndarray, score: np.ndarray, pc,
                        best: np.ndarray, T_tasks: np.ndarray, qs: list) -> None:  # fmt: skip
    """``place.rrd``: the best score over yaw per floor position as coloured points, the task
    frames, and the arm standing at the best base (x, y, z, yaw) reaching each task pose in
    turn on the ``task`` timeline (its verified solution; tasks without one are skipped).
    Each link mesh is logged once; a blueprint frames the scene from above and aside."""
    import matplotlib
    import rerun as rr
    import rerun.blueprint as rrb

    rec = RerunRecorder(path, robot, app="pipeline-place-base")
    xs, ys = np.unique(bases[:, 0]), np.unique(bases[:, 1])
    best_xy = score.reshape(len(xs), len(ys), -1).max(-1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    colours = (matplotlib.colormaps["viridis"](best_xy.ravel())[:, :3] * 255).astype(np.uint8)
    rec.rec.log("floor/score", rr.Points3D(np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)],
                                           colors=colours, radii=pc.step * 0.35), static=True)  # fmt: skip
    for i, T in enumerate(T_tasks):
        rec.rec.log(
            f"tasks/{i}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True
        )
        rec.rec.log(f"tasks/{i}", rr.TransformAxes3D(0.04), static=True)
    c, s_ = np.cos(best[3]), np.sin(best[3])
    rec.rec.log("poses/best", rr.Transform3D(translation=best[:3],
                                             mat3x3=[[c, -s_, 0], [s_, c, 0], [0, 0, 1]]), static=True)  # fmt: skip
    for i, q in enumerate(qs):
        if q is None:
            continue
        rec.rec.set_time("task", sequence=i)
        rec.rec.log("current_task", rr.Points3D([T_tasks[i, :3, 3]], radii=0.025,
                                                colors=[[229, 57, 53]]))  # fmt: skip
        rec.links("best", q)
    centre = T_tasks[:, :3, 3].mean(0)
    eye = rrb.archetypes.EyeControls3D(position=[best[0] - 1.2, best[1] - 1.8, 1.6],
                                       look_target=centre.tolist(), eye_up=[0, 0, 1])  # fmt: skip
    view = rrb.Spatial3DView(origin="/", name="best base: the arm reaching each task (timeline: task)",
                             eye_controls=eye)  # fmt: skip
    rec.rec.send_blueprint(
        rrb.Blueprint(view, rrb.TimePanel(state="expanded"), collapse_panels=True)
    )
    rec.close()
