import json
import shutil
import subprocess

import numpy as np
import pytest
import torch

from pipeline.data import shards as sh
from pipeline.errors import PipelineError
from pipeline.stages import train
from tests.conftest import smoke_cfg


def test_tiny_training_lowers_every_loss(smoke_data, panda):
    cfg = smoke_cfg(smoke_data)
    m = sh.read_manifest(smoke_data / "babble")
    q, x = sh.read_split(m, "train", limit=512)
    torch.manual_seed(0)
    nets = train.build_nets(cfg, m.meta, x.mean(0), x.std(0) + 1e-6, panda.chain)
    tr = train.Trainer(cfg, nets, panda.chain, torch.device("cpu"), total_steps=150)
    qt, xt = torch.as_tensor(q), torch.as_tensor(x)

    def losses():
        torch.manual_seed(1)
        with torch.no_grad():
            _, parts = tr.losses_fi(qt, xt)
            out = {k: float(v) for k, v in parts.items()}
            out["d"] = float(tr.loss_d(qt, xt))
        return out

    before = losses()
    for _ in range(150):
        tr.step(qt, xt)
    after = losses()
    for k in ("q", "c", "fwd", "fk", "fk_random", "d"):
        assert after[k] < before[k], (k, before[k], after[k])
    assert after["z"] < max(before["z"], 0.02)


def test_stage_outputs_and_resume(smoke_data, tmp_path):
    cfg = smoke_cfg(smoke_data, "train.epochs=2", f"paths.run={tmp_path / 'run'}")
    final = train.run(cfg)
    run = tmp_path / "run"
    for f in ("model.pt", "checkpoint.pt", "config.yaml", "metrics.json", "curves.json",
              "train.rrd", "train.mcap"):  # fmt: skip
        assert (run / f).is_file(), f
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["step"] == 2 * 25 and {"val/TPR", "val/TNR", "rho_x", "rho_c"} <= set(metrics)
    assert final["step"] == 50
    blob = torch.load(run / "model.pt", weights_only=False)
    for k in ("state_dict", "rho_x", "rho_c", "latent_dim", "robot", "config", "spec"):
        assert k in blob
    # resume: continue the step count for one more epoch
    cfg3 = smoke_cfg(smoke_data, "train.epochs=3", "resume=true", f"paths.run={run}")
    final3 = train.run(cfg3)
    curves = json.loads((run / "curves.json").read_text())
    assert final3["step"] == 75 and [c["epoch"] for c in curves] == [0, 1, 2]
    assert [c["step"] for c in curves] == [25, 50, 75]
    # recordings are readable by rerun's and mcap's own readers
    rerun = shutil.which("rerun")
    if rerun:
        res = subprocess.run([rerun, "rrd", "verify", str(run / "train.rrd")], capture_output=True,
                             text=True, timeout=120)  # fmt: skip
        assert res.returncode == 0, res.stderr
    from mcap.reader import make_reader

    with open(run / "train.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        topics = {c.topic for c in summary.channels.values()}
        tf = [json.loads(msg.data) for _, ch, msg in reader.iter_messages(topics=["/tf"])]
    assert "foxglove.FrameTransforms" in schemas and "/tf" in topics
    assert any(t.startswith("/curves/val/TNR") for t in topics)
    links = {t["child_frame_id"] for m in tf for t in m["transforms"]}
    assert "pose0/target" in links and any("link7" in n for n in links)
    q = np.array([t["rotation"][k] for m in tf for t in m["transforms"] for k in "xyzw"]).reshape(
        -1, 4
    )
    assert np.allclose(np.linalg.norm(q, axis=1), 1, atol=1e-6)


def test_bad_inputs(smoke_data, tmp_path):
    with pytest.raises(PipelineError, match="manifest"):
        train.run(smoke_cfg(tmp_path))
    cfg = smoke_cfg(smoke_data, "robot=ur5", f"paths.run={tmp_path / 'r'}")
    with pytest.raises(PipelineError, match="robot"):
        train.run(cfg)
    with pytest.raises(PipelineError, match="resume"):
        train.run(smoke_cfg(smoke_data, "resume=true", f"paths.run={tmp_path / 'empty'}"))
