"""Stage path-check: the demo seam across the workbench is followed, every waypoint of the
report's joint path verified here; the recording holds the paths, the arm and the scene;
bad input is one line."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from pipeline.cli import app
from tests.conftest import smoke_cfg


def test_path_check_follows_the_demo_seam(smoke_run, panda):
    from pipeline import metrics
    from pipeline.kinematics.contact import SceneChecker
    from pipeline.scene import Scene
    from pipeline.stages import path_check
    from tests.conftest import check_recording

    cfg = smoke_cfg(smoke_run)
    rep = path_check.run(cfg)
    out = smoke_run / "run" / "path"
    assert json.loads((out / "report.json").read_text())["paths"]["n"] == 1
    row = rep["each"][0]
    q = np.array(row["q"])
    X = path_check.demo_seam()[: len(q)]
    assert row["fraction"] == len(q) / 60 and len(q) >= 1
    pe, re = metrics.pose_errors(panda, q, X)
    assert (pe <= 1e-3 + 1e-9).all() and (re <= 1e-2 + 1e-9).all()
    scene = Scene.load(cfg.path.demo_scene)
    assert not SceneChecker(panda, scene).in_collision(q).any()
    if len(q) > 1:
        assert np.abs(np.diff(q, axis=0)).max() <= cfg.path.max_step + 1e-9
    names = {f"/scene/{o.name}/shape" for o in scene.objects}
    check_recording(out / "path.rrd", {"waypoint", "path"}, names | {"/paths/0"}, panda)


def test_path_check_bad_input_is_one_line(smoke_run, tmp_path):
    (tmp_path / "one.csv").write_text("0.5,0,0.3,0,0,0,1\n")
    np.savez(tmp_path / "nan.npz", poses=np.full((5, 9), np.nan))
    base = ["--run", str(smoke_run / "run"), "--out", str(tmp_path / "o")]
    for args, words in (
        (["--paths", str(tmp_path / "one.csv")], "2 or more"),
        (["--paths", str(tmp_path / "nan.npz")], "nan"),
        (["--paths", str(tmp_path / "nope.npz")], "not found"),
        (["path.max_step=0"], "max_step"),
    ):
        res = CliRunner().invoke(app, ["path-check", *base, *args])
        assert res.exit_code == 2, res.output
        err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
        assert len(err) == 1 and words.lower() in err[0].lower(), res.output
    assert not (tmp_path / "o").exists()
