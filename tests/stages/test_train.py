import json
import shutil
import subprocess

import numpy as np
import pytest
import torch

from pipeline import rundir, training_data
from pipeline.data import shards as sh
from pipeline.errors import PipelineError
from pipeline.kinematics.robot import load_robot
from pipeline.models import trainer
from pipeline.stages import train, train_nets
from tests.conftest import check_recording, smoke_cfg


def test_tiny_training_lowers_every_loss(smoke_data, panda):
    cfg = smoke_cfg(smoke_data)
    m = sh.read_manifest(smoke_data / "babble")
    q, x = sh.read_split(m, "train", limit=512)
    torch.manual_seed(0)
    nets = trainer.build_nets(cfg, m.meta, x.mean(0), x.std(0) + 1e-6, panda.chain)
    tr = trainer.Trainer(cfg, nets, panda.chain, torch.device("cpu"), total_steps=150)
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
    for f in (
        "model.pt",
        "checkpoint.pt",
        "config.yaml",
        "metrics.json",
        "curves.json",
        "train.rrd",
        "train.mcap",
    ):
        assert (run / f).is_file(), f
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["step"] == 2 * 25 and {"val/TPR", "val/TNR", "rho_x", "rho_c"} <= set(metrics)
    assert final["step"] == 50
    blob = torch.load(run / "model.pt", weights_only=True)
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
        res = subprocess.run(
            [rerun, "rrd", "verify", str(run / "train.rrd")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stderr
    check_recording(
        run / "train.rrd",
        {"step", "epoch"},
        {
            "/targets/pose0",
            "/curves/losses/train/total",
            "/curves/feasibility/val/TPR",
            "/curves/inverse_error/inverse/pos_err_median_mm",
            "/curves/throughput/throughput/samples_per_s",
        },
        load_robot(cfg.robot),
    )
    assert (run / "train.mcap").stat().st_size < 5_000_000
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


def test_killed_retrain_leaves_the_previous_run_whole_then_resumes(
    smoke_data, tmp_path, monkeypatch
):
    run = tmp_path / "run"
    train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    (run / "eval").mkdir()
    (run / "eval" / "metrics.json").write_text("{}")
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    calls = {"n": 0}
    real = trainer.Trainer.step

    def dying(self, q, x):
        calls["n"] += 1
        if calls["n"] == 30:  # in the second epoch, after one checkpoint
            raise KeyboardInterrupt
        return real(self, q, x)

    monkeypatch.setattr(trainer.Trainer, "step", dying)
    with pytest.raises(KeyboardInterrupt):
        train.run(smoke_cfg(smoke_data, "train.epochs=2", "train.seed=5", f"paths.run={run}"))
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    assert (run / "eval" / "metrics.json").is_file()
    staged = run.with_name("run.incomplete")
    assert (staged / "checkpoint.pt").is_file() and not (staged / "metrics.json").exists()
    monkeypatch.setattr(trainer.Trainer, "step", real)
    final = train.run(
        smoke_cfg(smoke_data, "train.epochs=2", "train.seed=5", "resume=true", f"paths.run={run}")
    )
    assert final["step"] == 50 and not staged.exists() and not (run / "eval").exists()
    assert json.loads((run / "metrics.json").read_text())["epoch"] == 1


def test_flipped_byte_bad_seed_and_changed_nets_are_refused(smoke_data, tmp_path):
    from pipeline.errors import ConfigError, DataError

    with pytest.raises(ConfigError, match=r"train\.seed"):
        smoke_cfg(smoke_data, "train.seed=-1")
    run = tmp_path / "run"
    train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    with pytest.raises(DataError, match="different networks"):
        train.run(
            smoke_cfg(
                smoke_data,
                "train.epochs=2",
                "resume=true",
                "train.nets.f_width=32",
                f"paths.run={run}",
            )
        )
    ck = run / "checkpoint.pt"
    ck.write_bytes(ck.read_bytes()[:2000])
    with pytest.raises(DataError, match="not a readable"):
        train.run(smoke_cfg(smoke_data, "train.epochs=2", "resume=true", f"paths.run={run}"))
    bad = tmp_path / "babble"
    shutil.copytree(smoke_data / "babble", bad)
    import h5py

    with h5py.File(bad / "shard-00000.h5", "r") as f:
        off = f["x"].id.get_chunk_info(0).byte_offset
    raw = bytearray((bad / "shard-00000.h5").read_bytes())
    raw[off + 5] ^= 0x01
    (bad / "shard-00000.h5").write_bytes(bytes(raw))
    with pytest.raises(DataError, match="checksum"):
        train.run(smoke_cfg(smoke_data, f"paths.babble={bad}", f"paths.run={tmp_path / 'r2'}"))
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r2.incomplete").exists()
    user = tmp_path / "mine"
    user.mkdir()
    (user / "thesis.tex").write_text("x")
    with pytest.raises(PipelineError, match="not a training run"):
        train.run(smoke_cfg(smoke_data, f"paths.run={user}"))


def test_paper_recipe_stays_runnable_with_the_density_rule(smoke_data, tmp_path):
    from pipeline.models.api import ReachabilityModel

    run = tmp_path / "paper"
    train.run(smoke_cfg(smoke_data, "recipe=paper", "train.epochs=1", f"paths.run={run}"))
    m = ReachabilityModel.load(run, device="cpu", warmup=False)
    assert m.classifier is None and m.config["train"]["recipe"] == "paper"
    _, x = sh.read_split(sh.read_manifest(smoke_data / "babble"), "test", limit=200)
    assert (m.feasible(x) == (m.log_density(x) >= m.rho_x)).all()
    for xi in x[:3]:  # one pose at k = 1 from I(x, z)'s draws: the answer of it in a batch
        one = m.solve(xi, k=1)
        assert one.q.shape == (1, 1, m.nq) and (one.pos_err[one.ok] <= 1e-3).all()
    ours = (
        ReachabilityModel.load(smoke_data / "run", device="cpu", warmup=False)
        if (smoke_data / "run").exists()
        else None
    )
    if ours is not None:
        assert ours.classifier is not None
        score, got = ours.feasibility_score(x), ours.feasible(x)
        sure = score >= ours.verify_threshold  # below it, feasible() verifies a yes
        assert (got[sure] == (score[sure] >= ours.feasibility_threshold)).all()
        assert not (got & (score < ours.feasibility_threshold)).any()


def test_a_run_whose_model_dvc_removed_is_still_a_run(tmp_path):
    """`dvc exp run` deletes a stage's outs before it runs: an older run (no marker) then
    holds only the later stages' outputs, and retraining into it must go ahead."""
    run = tmp_path / "run"
    for d in ("eval", "grasp", "reach_map", "place"):
        (run / d).mkdir(parents=True)
    (run / "summary.json").write_text("{}")
    assert rundir.check_run_dir(run) == run.resolve()
    (run / "notes.txt").write_text("mine")
    with pytest.raises(PipelineError, match="not a training run"):
        rundir.check_run_dir(run)


def test_a_folder_with_a_config_yaml_is_not_a_run_and_stays_whole(smoke_data, tmp_path):
    """Probe defect (HIGH): a folder holding config.yaml, notes.txt and data/results.csv was
    taken for a run, and publishing replaced it: only run files were left."""
    user = tmp_path / "project"
    (user / "data").mkdir(parents=True)
    files = {"config.yaml": "lr: 3\n", "notes.txt": "mine", "data/results.csv": "1,2\n"}
    for name, text in files.items():
        (user / name).write_text(text)
    with pytest.raises(PipelineError, match="not a training run"):
        train.run(smoke_cfg(smoke_data, f"paths.run={user}"))
    assert {str(p.relative_to(user)) for p in user.rglob("*") if p.is_file()} == set(files)
    assert all((user / n).read_text() == t for n, t in files.items())


def test_retraining_a_run_keeps_the_users_files_in_it(smoke_data, tmp_path):
    """Publishing replaces the run's own files (and the later stages' outputs of the old
    model) and never deletes a file the run did not write."""
    from pipeline.data.staging import RUN_MARKER

    run = tmp_path / "run"
    train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    assert json.loads((run / RUN_MARKER).read_text())["tool"] == "pipeline"
    (run / "notes.txt").write_text("keep me")
    (run / "eval").mkdir()
    (run / "eval" / "metrics.json").write_text("{}")  # the old model's evaluation
    old = (run / "model.pt").stat().st_mtime_ns
    train.run(smoke_cfg(smoke_data, "train.epochs=1", "train.seed=3", f"paths.run={run}"))
    assert (run / "notes.txt").read_text() == "keep me"
    assert not (run / "eval").exists() and (run / "model.pt").stat().st_mtime_ns != old
    assert not (tmp_path / "run.incomplete").exists()


def test_second_train_into_the_same_run_is_one_line(smoke_data, tmp_path):
    """Probe defect (HIGH): two trains into one --run mixed their files (no lock)."""
    import fcntl

    run = tmp_path / "run"
    train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    with open(tmp_path / "run.lock", "a+") as fh:  # the first train holds it
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        with pytest.raises(PipelineError, match="another train is writing"):
            train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before
    assert not (tmp_path / "run.incomplete").exists()


def test_an_older_run_that_dvc_emptied_is_still_a_run(smoke_data, tmp_path):
    """`dvc repro` deletes train's outputs before it retrains: a run directory of an older
    version (no marker) then holds only the later stages' outputs, and trains again."""
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    (run / "eval" / "metrics.json").write_text("{}")
    (run / "grasp").mkdir()
    train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    assert (run / "model.pt").is_file() and not (run / "eval").exists()


def test_a_rank_without_one_batch_refuses_instead_of_spinning(tmp_path):
    """Probe defect (MEDIUM 7): under torchrun, a rank whose shards held less than one batch
    waited forever for a batch (both ranks at 100% CPU)."""
    from pipeline.distributed import World
    from pipeline.stages import babble

    babble.run(smoke_cfg(tmp_path, "babble.n=300", "babble.shards=3", "babble.workers=1"))
    m = sh.read_manifest(tmp_path / "babble")
    assert train_nets._rank_shards(m, World(rank=0, size=2), 100) == [0, 2]
    with pytest.raises(PipelineError, match=r"rank 1: its shards \[1\] hold 80 training rows"):
        train_nets._rank_shards(m, World(rank=1, size=2), 100)


def test_a_manifest_relabelled_to_another_robot_is_one_line(tmp_path):
    """Probe defect: a manifest whose robot was relabelled gave a shape-mismatch RuntimeError."""
    from pipeline.stages import babble

    babble.run(smoke_cfg(tmp_path, "babble.n=300", "babble.shards=1", "babble.workers=1"))
    path = tmp_path / "babble" / sh.MANIFEST
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "robot": "ur5"}))
    with pytest.raises(PipelineError, match="shards hold joints"):
        training_data.open_data(smoke_cfg(tmp_path, "robot=ur5"), verify=False)
