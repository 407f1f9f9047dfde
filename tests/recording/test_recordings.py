"""Recordings: meshes logged once, blueprints stored, files within budget, faults one line."""

import errno

import numpy as np
import pytest

from pipeline.errors import PipelineError
from pipeline.recording import rerun_rec
from pipeline.recording.meshes import decimate, link_meshes, vertex_normals
from pipeline.recording.readback import read_rrd


def _sphere(n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere of radius 1: vertices (V, 3), outward-wound triangles (T, 3)."""
    th, ph = np.meshgrid(
        np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False), indexing="ij"
    )
    v = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    idx = np.arange(n * 2 * n).reshape(n, 2 * n)
    a, b = idx[:-1], np.roll(idx, -1, axis=1)[:-1]
    c, d = idx[1:], np.roll(idx, -1, axis=1)[1:]
    t = np.concatenate(
        [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)]
    )
    return v, t


def test_decimate_keeps_the_shape_and_drops_degenerate_triangles():
    v, t = _sphere()
    dv, dt = decimate(v, t, 0.2)
    assert len(dv) < len(v) / 4 and len(dt) > 50
    assert dt.max() < len(dv) and dv.dtype == np.float32 and dt.dtype == np.uint32
    assert np.all((dt[:, 0] != dt[:, 1]) & (dt[:, 1] != dt[:, 2]) & (dt[:, 0] != dt[:, 2]))
    assert len(np.unique(np.sort(dt, axis=1), axis=0)) == len(dt)  # each triangle once
    r = np.linalg.norm(dv, axis=1)  # cluster means stay within a cell of the surface
    assert r.max() <= 1 + 1e-6 and r.min() > 1 - 0.2 * np.sqrt(3)
    same_v, same_t = decimate(v, t, 0.0)
    assert np.array_equal(same_t, t) and np.allclose(same_v, v)


def test_vertex_normals_point_out_of_a_sphere():
    v, t = _sphere()
    n = vertex_normals(v, t)
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    assert np.median(np.sum(n * v, axis=1)) > 0.99  # outward, radial


def test_panda_meshes_are_small_and_cover_every_visual_link(panda):
    meshes = link_meshes(panda)
    names = {g.name for g in panda.visual_model.geometryObjects}
    assert {m.name for m in meshes} == names
    assert sum(m.nbytes for m in meshes) < 2_000_000  # the Collada files: 10.5 MB
    full = {m.name: m for m in link_meshes(panda, cell=0.0)}
    for m in meshes:  # the simplified link spans what the full one does, to a cell
        lo, hi = full[m.name].vertices.min(0), full[m.name].vertices.max(0)
        assert np.all(m.vertices.min(0) >= lo - 1e-6) and np.all(m.vertices.max(0) <= hi + 1e-6)
        assert np.all(hi - m.vertices.max(0) < 0.008) and np.all(m.vertices.min(0) - lo < 0.008)


@pytest.mark.parametrize(
    "make, volume",
    [
        (lambda c: c.Box(0.2, 0.4, 0.6), 0.2 * 0.4 * 0.6),
        (lambda c: c.Cylinder(0.1, 0.5), np.pi * 0.1**2 * 0.5),
        (lambda c: c.Sphere(0.1), 4 / 3 * np.pi * 0.1**3),
        (lambda c: c.Capsule(0.1, 0.4), np.pi * 0.1**2 * 0.4 + 4 / 3 * np.pi * 0.1**3),
    ],
)
def test_primitives_become_closed_outward_meshes(make, volume):
    """A URDF's <box>/<cylinder>/<sphere> visual is drawn (TIAGo's torso column was
    missing): the triangles enclose the primitive's volume (to the polygon's 3%), facing out."""
    import coal

    from pipeline.recording.meshes import primitive_arrays

    v, t = primitive_arrays(make(coal))
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    signed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6  # > 0: counter-clockwise
    assert volume * 0.97 <= signed <= volume * 1.0001
    assert primitive_arrays(object()) is None


def test_a_primitive_only_arm_has_a_mesh_per_visual(tmp_path):
    from pipeline.config import RobotConfig
    from pipeline.kinematics.robot import load_robot
    from pipeline.recording.meshes import link_meshes
    from tests.generated_arm import write_arm

    urdf = str(write_arm(tmp_path))
    cfg = RobotConfig("gen_arm", urdf, "tool", None, {"wheel_joint": 0.0}, 1, (), None, {})
    robot = load_robot(cfg)
    names = [m.name for m in link_meshes(robot)]
    assert names == [g.name for g in robot.visual_model.geometryObjects] and len(names) == 9


def test_arms_share_one_mesh_per_link(tmp_path, panda, rng):
    f = rerun_rec.RerunFile(tmp_path / "arms.rrd", "test")
    arms = rerun_rec.Arms(f, panda)
    for step in range(5):  # 5 instants x 4 arms: still one static mesh per link
        f.rec.set_time("step", sequence=step)
        arms.draw(panda.sample_q(rng, 4), rng.normal(size=(4, 3)))
    f.close()
    c = read_rrd(tmp_path / "arms.rrd")
    assert set(c.meshes) == {f"/arm/{m.name}" for m in arms.meshes}
    assert set(c.meshes.values()) == {1} and c.timelines == {"step"}
    assert c.nbytes < 2_000_000 and not c.has_blueprint


def test_a_recording_that_cannot_be_written_is_one_line(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    with pytest.raises(PipelineError, match="cannot write the recording"):
        rerun_rec.RerunFile(tmp_path / "file" / "x.rrd", "test")  # parent is a file

    f = rerun_rec.RerunFile(tmp_path / "full.rrd", "test")
    f.rec.log("p", f.rr.Points3D([[0, 0, 0]]))

    class Full:
        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def close(self):
            pass

    f._fh = Full()
    with pytest.raises(
        PipelineError, match=r"full\.rrd: cannot write the recording \(No space left"
    ):
        f.close()


def test_curve_groups_follow_the_blueprint():
    assert rerun_rec.curve_group("train/total") == "losses"
    assert rerun_rec.curve_group("test/L_q") == "losses"
    assert rerun_rec.curve_group("val/TNR") == "feasibility"
    assert rerun_rec.curve_group("test/TPR") == "feasibility"
    assert rerun_rec.curve_group("inverse/pos_err_median_mm") == "inverse_error"
    assert rerun_rec.curve_group("throughput/samples_per_s") == "throughput"
    assert rerun_rec.curve_group("rho_x") == "schedule"
    assert set(rerun_rec.CURVE_PLOTS) == {
        "losses",
        "feasibility",
        "inverse_error",
        "throughput",
        "schedule",
    }


def test_poses_recording_steps_through_targets_without_a_verified_solution(tmp_path, panda, rng):
    """A target solve() found nothing for still gets its instant (labelled so, no arm): the
    viewer's timelines exist even when no shown target was solved (a weak smoke model)."""
    x = panda.fk(panda.sample_q(rng, 2))
    qs = np.repeat(panda.sample_q(rng, 2)[:, None], 3, axis=1)
    ok = np.array([[False] * 3, [True, False, True]])
    rerun_rec.poses_recording(tmp_path / "p.rrd", panda, x, qs, ok)
    c = read_rrd(tmp_path / "p.rrd")
    assert {"solution", "target"} <= c.timelines and "/current_target/label" in c.entities
    rerun_rec.poses_recording(tmp_path / "none.rrd", panda, x, qs, np.zeros_like(ok))
    assert {"solution", "target"} <= read_rrd(tmp_path / "none.rrd").timelines


def test_an_abandoned_recording_leaves_no_warning_at_exit(tmp_path):
    """A stage interrupted after logging abandons its recording: nothing of rerun's pipeline
    is left to be dropped (and warned about) at exit, after the stage's last line."""
    import subprocess
    import sys

    code = (
        "import numpy as np, rerun as rr\n"
        "from pathlib import Path\n"
        "from pipeline.recording.rerun_rec import RerunFile\n"
        f"f = RerunFile(Path({str(tmp_path / 'x.rrd')!r}), 't')\n"
        "for i in range(300):\n"
        "    f.rec.set_time('step', sequence=i)\n"
        "    f.rec.log('a', rr.Points3D(np.random.rand(200, 3)))\n"
        "f.abandon()\n"
        "print('interrupted', flush=True)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "interrupted"
    assert "Dropping data" not in res.stderr, res.stderr
