import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline import grasps as G
from pipeline.cli import app
from pipeline.errors import PipelineError
from pipeline.kinematics.robot import load_robot
from pipeline.stages import grasp_demo
from tests.conftest import check_recording, smoke_cfg


def test_candidates_are_rigid_and_touch_the_object():
    obj = G.Cylinder(0.035, 0.12)
    T = G.generate_candidates(obj)
    assert len(T) == 16 * 3 * 4 + 8
    G.check_rigid(T)
    p, y = T[:, :3, 3], T[:, :3, 1]
    assert (np.linalg.norm(p[:, :2], axis=1) < obj.radius).all()  # TCP inside the object
    assert ((p[:, 2] > 0) & (p[:, 2] < obj.height)).all()
    assert np.allclose(y[:, 2], 0)  # closing line horizontal: across the diameter
    # both finger pads (TCP +- 4 cm along y) lie outside the wall: they touch it on closing
    for s in (+1, -1):
        pad = p + s * 0.04 * y
        assert (np.linalg.norm(pad[:, :2], axis=1) > obj.radius).all()
    approach = T[:, :3, 2]
    assert len(np.unique(np.round(approach, 3), axis=0)) > 40  # diverse


def test_agreement_on_a_constructed_case():
    a = grasp_demo.agreement(np.array([1, 1, 0, 0, 1], bool), np.array([1, 0, 0, 1, 1], bool))
    assert a["agreement"] == 0.6 and a["precision"] == pytest.approx(2 / 3)
    assert a["recall"] == pytest.approx(2 / 3) and (a["tp"], a["fp"], a["fn"], a["tn"]) == (
        2,
        1,
        1,
        1,
    )


def test_certified_checks_pose_limits_self_collision_and_scene(panda):
    """A certificate is FK within the IK tolerances, limits, self-collision and the scene,
    each able to fail on its own."""
    from pipeline.config import IKConfig
    from pipeline.kinematics.collision import SelfCollisionChecker
    from pipeline.kinematics.contact import SceneChecker
    from pipeline.scene import Scene

    ik = IKConfig(pos_tol=1e-3, rot_tol=1e-2, damping=1e-2, max_step=0.5, stall_iters=15)
    chk = SelfCollisionChecker(panda, convex_hulls=False)
    q = np.array([[0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]])
    x = panda.fk(q)
    assert grasp_demo.certified(panda, chk, None, ik, q, x).tolist() == [True]
    off = q.copy()
    off[0, 0] += 0.01  # 10 mrad on joint 1: ~5 mm at the hand, past pos_tol
    assert grasp_demo.certified(panda, chk, None, ik, off, x).tolist() == [False]
    out = q.copy()
    out[0, 3] = 0.1  # joint 4 above its upper limit (-0.07 rad)
    assert grasp_demo.certified(panda, chk, None, ik, out, panda.fk(out)).tolist() == [False]
    folded = np.array([[0.0, 1.7, 0.0, -3.0, 0.0, 0.0, 0.0]])  # the arm folded into itself
    assert chk.in_collision(folded).all()
    assert grasp_demo.certified(panda, chk, None, ik, folded, panda.fk(folded)).tolist() == [False]
    _, p = panda.fk_pin(q)
    wall = SceneChecker(panda, Scene([Scene.box("wall", (0.3, 0.3, 0.3), p[0])]))
    assert grasp_demo.certified(panda, chk, wall, ik, q, x).tolist() == [False]
    assert grasp_demo.certified(panda, chk, None, ik, q[:0], x[:0]).shape == (0,)


def test_external_candidate_files(tmp_path):
    T = G.generate_candidates(G.Cylinder(), n_azimuth=2, heights=1, top_rolls=1)
    np.savez(tmp_path / "c.npz", poses=T)
    with h5py.File(tmp_path / "c.h5", "w") as f:
        f["poses"] = T
    np.savez(tmp_path / "gn.npz", grasps=T)  # 6-DOF GraspNet's key
    for name in ("c.npz", "c.h5", "gn.npz"):
        assert np.allclose(G.load_candidates(tmp_path / name), T)
    bad = T.copy()
    bad[0, :3, :3] *= 2
    np.savez(tmp_path / "bad.npz", poses=bad)
    with pytest.raises(PipelineError, match="not rigid"):
        G.load_candidates(tmp_path / "bad.npz")
    np.savez(tmp_path / "shape.npz", poses=np.zeros((3, 3, 3)))
    with pytest.raises(PipelineError, match=r"\(n, 4, 4\)"):
        G.load_candidates(tmp_path / "shape.npz")
    (tmp_path / "junk.h5").write_bytes(b"junk")
    with pytest.raises(PipelineError, match="unreadable"):
        G.load_candidates(tmp_path / "junk.h5")


def test_demo_end_to_end_and_far_object(smoke_run, tmp_path):
    rep = grasp_demo.run(smoke_cfg(smoke_run))
    out = smoke_run / "run" / "grasp"
    assert (out / "grasp.png").stat().st_size > 1000
    check_recording(
        out / "grasp.rrd",
        {"kept"},
        {"/object0/object", "/object1/object", "/reaching", "/object0/candidates/agree_infeasible"},
        load_robot(smoke_cfg(smoke_run).robot),
    )
    saved = json.loads((out / "report.json").read_text())
    assert saved == json.loads(json.dumps(rep)) and len(saved["objects"]) == 2
    e = saved["objects"][0]
    assert e["tp"] + e["fp"] + e["fn"] + e["tn"] == saved["n_candidates"]
    ik_only = e["against_ik_alone"]  # the truth adds certified poses to IK's, never removes
    assert e["tp"] + e["fn"] == ik_only["tp"] + ik_only["fn"] + e["certified_beyond_ik"]
    far = grasp_demo.run(smoke_cfg(smoke_run, "grasp.object_positions=[[5.0,0.0,0.0]]"))
    assert far["objects"][0]["model_feasible"] == 0 and far["objects"][0]["ik_feasible"] == 0


def test_cli_bad_candidates(smoke_run, tmp_path):
    res = CliRunner().invoke(
        app,
        [
            "grasp-demo",
            "--run",
            str(smoke_run / "run"),
            "--candidates",
            str(tmp_path / "missing.npz"),
            "profile=smoke",
        ],
    )
    assert res.exit_code == 2 and "not found" in res.output
    res = CliRunner().invoke(app, ["grasp-demo", "--run", str(tmp_path)])
    assert res.exit_code == 2 and "model.pt" in res.output


@pytest.mark.parametrize("kind", ["empty", "strings", "group"])
def test_bad_candidate_files_are_one_line(tmp_path, kind):
    p = tmp_path / ("c.h5" if kind == "group" else "c.npz")
    if kind == "empty":
        np.savez(p, poses=np.zeros((0, 4, 4)))
    elif kind == "strings":
        np.savez(p, poses=np.array([["a"] * 4] * 4)[None])
    else:
        with h5py.File(p, "w") as f:
            f.create_group("poses")
    with pytest.raises(PipelineError):
        G.load_candidates(p)


def test_demo_in_its_scene_draws_it_and_reports_what_it_rejects(smoke_run):
    """The DAG's grasp demo reads conf/scene/grasp_tables.yaml: the cans stand on tables,
    every candidate the tables block is listed with its reason, and grasp.rrd draws them."""
    from pipeline.scene import Scene

    cfg = smoke_cfg(smoke_run)
    assert cfg.grasp.scene == "conf/scene/grasp_tables.yaml"
    rep = grasp_demo.run(cfg)
    assert rep["scene"] == cfg.grasp.scene
    for e in rep["objects"]:
        r = e["rejected_by_scene"]
        assert r["n"] == r["hand"] + r["arm"] == len(r["candidates"])
        assert all(c["reason"] for c in r["candidates"])
    names = {f"/scene/{o.name}/shape" for o in Scene.load(cfg.grasp.scene).objects}
    check_recording(
        smoke_run / "run" / "grasp" / "grasp.rrd", {"kept"}, names, load_robot(cfg.robot)
    )
    bad = CliRunner().invoke(
        app,
        [
            "grasp-demo",
            "--run",
            str(smoke_run / "run"),
            "--scene",
            "conf/scene/place_workbench.yaml",
            "profile=smoke",
        ],
    )
    assert bad.exit_code == 2 and "base-frame scene" in bad.output
