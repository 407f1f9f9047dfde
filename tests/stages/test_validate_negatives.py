import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline import regions
from pipeline.cli import app
from pipeline.data.validation import read_labelled
from pipeline.errors import PipelineError
from pipeline.kinematics import pose
from pipeline.kinematics.collision import SelfCollisionChecker
from pipeline.stages import validate_negatives
from tests.conftest import conf_defaults, smoke_cfg


def test_small_run_matches_contract(tmp_path, panda):
    cfg = smoke_cfg(tmp_path, "negatives.n=150", "negatives.workers=1", "negatives.chunk=50")
    summary = validate_negatives.run(cfg)
    with h5py.File(tmp_path / "val.h5") as f:
        x, label, q = f["x"][()], f["label"][()], f["q"][()]
        attrs = dict(f.attrs)
    assert x.dtype == np.float32 and x.shape == (150, 9)
    assert label.dtype == np.uint8 and q.shape == (150, 7) and q.dtype == np.float32
    for k in ("box", "restarts", "max_iters", "pos_tol", "rot_tol", "seed", "feasible_ratio"):
        assert k in attrs
    assert np.allclose(attrs["box"], [[-1.5] * 3, [1.5] * 3])
    assert attrs["feasible_ratio"] == pytest.approx(label.mean()) == summary["feasible_ratio"]
    assert np.isnan(q[label == 0]).all() and np.isfinite(q[label == 1]).all()
    pos = label == 1
    assert pos.sum() >= 1
    xs = panda.fk(q[pos].astype(np.float64))
    assert np.linalg.norm(xs[:, :3] - x[pos, :3], axis=1).max() < 1.1e-3
    assert not SelfCollisionChecker(panda, False).in_collision(q[pos].astype(np.float64)).any()
    assert not list(tmp_path.glob("*.tmp-*"))


def test_reproducible_and_independent_of_workers(tmp_path):
    files = []
    for w in (1, 2, 1):
        d = tmp_path / f"w{w}{len(files)}"
        validate_negatives.run(
            smoke_cfg(d, "negatives.n=120", f"negatives.workers={w}", "negatives.chunk=40")
        )
        with h5py.File(d / "val.h5") as f:
            files.append((f["x"][()], f["label"][()]))
    for x, lab in files[1:]:
        assert np.array_equal(x, files[0][0]) and np.array_equal(lab, files[0][1])


def test_far_pose_is_pruned_and_reachable_position_bad_orientation(panda, panda_cfg):
    x_far = pose.encode(np.eye(3)[None], np.array([[3.0, 0.0, 0.3]]))
    assert regions.beyond_reach(x_far, panda.chain)[0]
    # At (0.7, 0, 0.3) m, both orientations pass the reach bound; only IK tells them apart
    # (found once by a search over random orientations with 200 restarts each).
    from pipeline.ik.dls import IKOptions, Solver
    from pipeline.ik.multistart import solve_multistart

    p = np.array([[0.7, 0.0, 0.3], [0.7, 0.0, 0.3]])
    quats = np.array([[0.1865, -0.196, 0.95, 0.1556], [-0.4234, -0.2461, 0.3202, 0.811]])
    xs = pose.pose_from_quat(p, quats)
    assert not regions.beyond_reach(xs, panda.chain).any()
    seeds = panda.sample_q(np.random.default_rng(1), 2 * 200).reshape(2, 200, 7)
    res = solve_multistart(Solver(panda), xs, seeds, IKOptions.from_config(conf_defaults().ik))
    assert res.found.tolist() == [True, False]
    assert res.restarts[1] == 200 and np.isnan(res.q[1]).all()


def test_cylinder_region(tmp_path):
    cfg = smoke_cfg(
        tmp_path, "negatives.n=60", "negatives.workers=1", "negatives.region.kind=cylinder"
    )
    validate_negatives.run(cfg)
    with h5py.File(tmp_path / "val.h5") as f:
        x = f["x"][()]
        assert f.attrs["region"] == "cylinder"
    r = np.linalg.norm(x[:, :2], axis=1)
    assert r.max() <= 1.05 + 1e-6 and x[:, 2].min() >= -0.35 - 1e-6 and x[:, 2].max() <= 1.0 + 1e-6


def test_read_validation_rejects_bad_files(tmp_path):
    p = tmp_path / "v.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.zeros((3, 9), np.float32)
    with pytest.raises(ValueError, match="label"):
        read_labelled(p)
    with pytest.raises(ValueError, match="not found"):
        read_labelled(tmp_path / "none.h5")


runner = CliRunner()


@pytest.mark.parametrize(
    "args,match",
    [
        (["--n", "0"], "positive"),
        (["--n", "-1"], "positive"),
        (["negatives.restarts=0"], "restarts"),
        (["negatives.region.box_min=[2,0,0]"], "min"),
        (["robot=nosuch"], "robot/nosuch"),
    ],
)
def test_cli_bad_input(tmp_path, args, match):
    res = runner.invoke(app, ["validate-negatives", "--out", str(tmp_path / "v.h5"), *args])
    assert res.exit_code == 2 and match in res.output and "Traceback" not in res.output
    assert not (tmp_path / "v.h5").exists()


def test_cli_out_directory_handling(tmp_path):
    res = runner.invoke(app, ["validate-negatives", "--n", "5", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "is a directory" in res.output
    res = runner.invoke(
        app,
        [
            "validate-negatives",
            "--n",
            "5",
            "--out",
            str(tmp_path / "new" / "v.h5"),
            "--workers",
            "1",
            "profile=smoke",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "new" / "v.h5").is_file()


@pytest.mark.parametrize(
    "args,match",
    [
        (["--seed", "-1"], "negatives.seed"),
        (["--out", "/proc/v.h5"], "cannot write"),
        (["--set", "nosuch"], "not one of"),
        (["--n", "1e13"], "exceeds the limit"),
    ],
)
def test_cli_refuses_before_any_work(tmp_path, args, match):
    out = [] if "--out" in args else ["--out", str(tmp_path / "v.h5")]
    res = runner.invoke(app, ["validate-negatives", *out, *args, "profile=smoke"])
    assert res.exit_code == 2 and match in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1 and not (tmp_path / "v.h5").exists()


def test_sets_write_the_validation_format_with_their_own_regions(tmp_path, panda):
    from tests.conftest import smoke_cfg

    for name, kind in (("near", "cylinder"), ("labels", "reach")):
        cfg = smoke_cfg(tmp_path, "negatives.workers=1", pose_set=name)
        validate_negatives.run(cfg)
        v = read_labelled(cfg.paths.validation, panda.nq, robot="panda")
        assert v["attrs"]["region"] == kind and set(np.unique(v["label"])) <= {0, 1}
        ok = v["label"] == 1
        assert np.isfinite(v["q"][ok]).all() and np.isnan(v["q"][~ok]).all()
        if kind == "reach":  # every training label is a pose the reach bound cannot decide
            assert not regions.beyond_reach(v["x"], panda.chain).any()
        else:
            r = np.linalg.norm(v["x"][:, :2], axis=1)
            assert r.max() <= 1.05 + 1e-6 and v["x"][:, 2].max() <= 1.35 + 1e-6


def test_a_second_labelling_of_the_same_file_is_one_line(tmp_path):
    """Probe defect: two validate-negatives into one --out both ran the whole labelling, and
    the later silently replaced the earlier's file; the labelled file has a lock now."""
    from pipeline.data.staging import output_lock

    cfg = smoke_cfg(tmp_path, "negatives.workers=1", "negatives.n=20")
    out = tmp_path / "val.h5"
    with (
        output_lock(out, "validate-negatives"),
        pytest.raises(PipelineError, match="another validate-negatives"),
    ):
        validate_negatives.run(cfg)
    assert not out.exists()
    validate_negatives.run(cfg)  # the lock is released with its holder
    assert out.is_file()


def test_labels_in_a_scene_are_a_subset_of_the_robot_alone(tmp_path):
    """validate-negatives --scene: the same poses and seeds, contact with the scene counted,
    so a pose feasible in the scene is feasible for the robot alone; the file records the
    scene's digest, and every verified q touches nothing in it."""
    from pipeline.kinematics.contact import SceneChecker
    from pipeline.kinematics.robot import load_robot
    from pipeline.scene import Scene
    from tests.conftest import smoke_cfg

    scene_file = "conf/scene/workbench.yaml"
    base = ["negatives.workers=1", "negatives.n=60", "negatives.region.kind=cylinder"]
    validate_negatives.run(smoke_cfg(tmp_path, *base, f"paths.validation={tmp_path / 'alone.h5'}"))
    cfg = smoke_cfg(
        tmp_path, *base, f"negatives.scene={scene_file}", f"paths.validation={tmp_path / 'in.h5'}"
    )
    validate_negatives.run(cfg)
    alone, here = read_labelled(tmp_path / "alone.h5"), read_labelled(tmp_path / "in.h5")
    assert np.array_equal(alone["x"], here["x"])
    la, lh = alone["label"].astype(bool), here["label"].astype(bool)
    assert la.sum() > 0 and not (lh & ~la).any()
    scene = Scene.load(scene_file)
    assert here["attrs"]["scene_digest"] == scene.digest() and alone["attrs"]["scene_digest"] == ""
    q = here["q"][lh]
    assert not SceneChecker(load_robot(cfg.robot), scene).in_collision(q).any()


def test_a_worker_refuses_a_scene_other_than_the_parents(tmp_path):
    """Each worker reads negatives.scene again: one that reads another scene than the parent
    recorded (the file changed meanwhile) refuses, so labels and digest describe one scene."""
    import shutil

    from pipeline.errors import PipelineError
    from pipeline.scene import Scene
    from tests.conftest import smoke_cfg

    scene_file = tmp_path / "bench.yaml"
    shutil.copy("conf/scene/workbench.yaml", scene_file)
    digest = Scene.load(scene_file).digest()
    cfg = smoke_cfg(tmp_path, "negatives.n=4", f"negatives.scene={scene_file}")
    assert len(validate_negatives.label_unit(cfg, 0, 4, digest).label) == 4
    scene_file.write_text(scene_file.read_text().replace("0.04", "0.05", 1))
    validate_negatives._CACHE.clear()
    with pytest.raises(PipelineError, match="changed while labelling"):
        validate_negatives.label_unit(cfg, 0, 4, digest)
