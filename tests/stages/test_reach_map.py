"""Stage reach-map at smoke size: the HDF5 grid, figure, recording and report agree with
each other and with feasible(); bad input is one line."""

import json

import h5py
import numpy as np
from conftest import smoke_cfg
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.stages import reach_map


def test_reach_map_end_to_end(smoke_run):
    from pipeline import reachmap as RM
    from pipeline.models.api import ReachabilityModel

    cfg = smoke_cfg(smoke_run)
    rep = reach_map.run(cfg)
    out = smoke_run / "run" / "reach_map"
    with h5py.File(out / "reach_map.h5") as f:
        index, counts, inside = f["index"][:], f["counts"][:], f["inside"][:]
        rots, origin, voxel = f["rotations"][:], f.attrs["origin"], float(f.attrs["voxel"])
        assert f.attrs["n_orientations"] == len(rots) == cfg.reach_map.orientations
    assert index.shape == counts.shape == inside.shape and voxel == cfg.reach_map.voxel
    assert (counts[~inside] == 0).all() and np.allclose(index, counts / len(rots))
    assert 0 < (counts > 0).sum() == rep["voxels_reachable"]
    # a few voxels recomputed from the model directly
    model = ReachabilityModel.load(smoke_run / "run", device="cpu", warmup=False)
    ijk = np.argwhere(inside)[:: max(1, inside.sum() // 7)]
    x = RM.poses_at(origin + voxel * ijk, rots)
    assert (model.feasible(x).reshape(len(ijk), -1).sum(1) == counts[tuple(ijk.T)]).all()
    c = rep["check"]
    assert c["voxels"] == cfg.reach_map.check_voxels and 0 <= c["index_error_mean"] <= 1
    assert json.loads((out / "report.json").read_text())["queries"] == inside.sum() * len(rots)
    assert (out / "reach_map.png").stat().st_size > 10_000
    assert (out / "reach_map.rrd").stat().st_size > 1000


def test_reach_map_refuses_a_missing_run(tmp_path):
    res = CliRunner().invoke(app, ["reach-map", "--run", str(tmp_path / "nope"), "profile=smoke"])
    assert res.exit_code == 2 and "no model.pt" in res.output
    bad = CliRunner().invoke(app, ["reach-map", "profile=smoke", "reach_map.voxel=0"])
    assert bad.exit_code == 2 and "reach_map.voxel" in bad.output


def test_the_docs_reach_map_snippet_reads_the_grid(smoke_run, capsys):
    """docs/reachability.md's h5py lines look up a voxel's index in the file the stage wrote."""
    import re
    from pathlib import Path

    reach_map.run(smoke_cfg(smoke_run))
    text = (Path(__file__).resolve().parents[2] / "docs" / "reachability.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "reach_map.h5" in b)
    code = code.replace("runs/default", str(smoke_run / "run"))
    capsys.readouterr()  # the stage's own output
    ns: dict = {}
    exec(compile(code, "docs/reachability.md", "exec"), ns)
    value = float(capsys.readouterr().out.strip())
    assert 0.0 <= value <= 1.0 and value == float(ns["index"][ns["i"], ns["j"], ns["k"]])
