import errno
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.data import shards as sh
from pipeline.errors import PipelineError
from pipeline.kinematics.collision import SelfCollisionChecker
from pipeline.stages import babble
from tests.conftest import smoke_cfg


def _checksums(directory):
    return [e.checksum for e in sh.read_manifest(directory).shards]


def test_small_run_satisfies_contract(tmp_path, panda):
    cfg = smoke_cfg(tmp_path, "babble.n=3001", "babble.shards=3", "babble.workers=1")
    summary = babble.run(cfg)
    m = sh.read_manifest(tmp_path / "babble")
    assert [e.count for e in m.shards] == [1001, 1000, 1000] and m.count() == 3001
    assert m.shards[0].split == {"train": [0, 801], "test": [801, 1001]}
    assert 0.01 < summary["rejection_rate"] < 0.1
    with h5py.File(tmp_path / "babble" / "shard-00000.h5") as f:
        for k in sh.REQUIRED_ATTRS:
            assert k in f.attrs
        assert f.attrs["robot"] == "panda" and f.attrs["ee_frame"] == "panda_hand_tcp"
        q, x = f["q"][()], f["x"][()]
    assert q.dtype == np.float32 and x.shape == (1001, 9)
    assert np.abs(panda.fk(q.astype(np.float64)) - x).max() < 1e-5
    assert panda.within_limits(q, tol=1e-6).all()
    assert (
        not SelfCollisionChecker(panda, convex_hulls=True).in_collision(q.astype(np.float64)).any()
    )


def test_data_do_not_depend_on_workers(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    babble.run(
        smoke_cfg(a, "babble.n=4000", "babble.shards=2", "babble.workers=1", "babble.block=1000")
    )
    babble.run(
        smoke_cfg(b, "babble.n=4000", "babble.shards=2", "babble.workers=2", "babble.block=1000")
    )
    assert _checksums(a / "babble") == _checksums(b / "babble")


def test_rerun_skips_good_and_regenerates_corrupt_shards(tmp_path):
    cfg = smoke_cfg(tmp_path, "babble.n=3000", "babble.shards=3", "babble.workers=1")
    babble.run(cfg)
    out = tmp_path / "babble"
    before = _checksums(out)
    p = out / "shard-00001.h5"
    p.write_bytes(p.read_bytes()[:5000])  # truncated
    (out / "shard-00002.h5").unlink()  # missing
    (out / "shard-00000.h5.tmp-999").write_bytes(b"partial")  # leftover
    (out / "shard-00007.h5").write_bytes(b"mine")  # not listed by any manifest: a user's
    summary = babble.run(cfg)
    assert summary["skipped_shards"] == 1
    assert _checksums(out) == before
    assert sorted(x.name for x in out.iterdir()) == [
        ".babble.lock",
        "manifest.json",
        "shard-00000.h5",
        "shard-00001.h5",
        "shard-00002.h5",
        "shard-00007.h5",
    ]


def test_full_disk_leaves_no_final_shard(tmp_path, monkeypatch):
    def fail(self, q, x):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sh.ShardWriter, "append", fail)
    cfg = smoke_cfg(tmp_path, "babble.n=2000", "babble.shards=2", "babble.workers=1")
    with pytest.raises(PipelineError, match="No space left"):
        babble.run(cfg)
    out = tmp_path / "babble"
    assert not list(out.glob("shard-*"))
    with pytest.raises(PipelineError):
        sh.read_manifest(out)


def test_interrupted_run_resumes(tmp_path):
    """Kill the whole process group mid-shard, then rerun: same data as an uninterrupted run."""
    out = tmp_path / "killed"
    args = _babble_cli(out)
    proc = subprocess.Popen(
        args, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 60
    while time.time() < deadline and not list(out.glob("*.tmp-*")):
        time.sleep(0.05)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert list(out.glob("*.tmp-*")), "the run finished before it could be interrupted"
    for p in out.glob("shard-*.h5"):  # anything under a final name is complete
        sh.verify_shard(p)
    done = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert not list(out.glob("*.tmp-*"))
    ref = tmp_path / "ref"
    babble.run(
        smoke_cfg(
            ref, "babble.n=300000", "babble.shards=2", "babble.workers=2", "babble.block=2048"
        )
    )
    assert _checksums(out) == _checksums(ref / "babble")


def test_ctrl_c_with_workers_is_one_line_and_resumable(tmp_path):
    out = tmp_path / "interrupted"
    args = _babble_cli(out)
    # SIGINT at its default in the child: a suite started in the background of a
    # non-interactive shell inherits it ignored, and so would the CLI (then Ctrl-C cannot
    # reach it, which is right for it and says nothing of its handling)
    proc = subprocess.Popen(
        args,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 60
    while time.time() < deadline and not list(out.glob("*.tmp-*")):
        time.sleep(0.05)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal sends the whole foreground group
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err.strip().splitlines()[-1]
    for p in out.glob("shard-*.h5"):
        sh.verify_shard(p)


def test_second_arm_babbles_from_yaml(tmp_path, ur5):
    cfg = smoke_cfg(tmp_path, "robot=ur5", "babble.n=1000", "babble.shards=1", "babble.workers=1")
    babble.run(cfg)
    m = sh.read_manifest(tmp_path / "babble")
    assert m.meta["robot"] == "ur5" and m.nq == 6
    q, x = sh.read_split(m, "train")
    assert np.abs(ur5.fk(q.astype(np.float64)) - x).max() < 1e-5


runner = CliRunner()


@pytest.mark.parametrize(
    "args,match",
    [
        (["--n", "-5"], "positive"),
        (["--n", "abc"], "not an integer"),
        (["--n", "1e8.5"], "not an integer"),
        (["--n", "0"], "positive"),
        (["--shards", "0"], "shards"),
        (["--n", "3", "--shards", "4"], "exceeds"),
        (["--workers", "0"], "workers"),
        (["robot=nosuch"], "robot/nosuch"),
        (["--n", "1e20"], "exceeds the limit"),
        (["--seed", "-1"], "babble.seed"),
        (["babble.block=1e12"], "babble.block"),
        (["--out", ""], "empty path"),
        (["robot.urdf=/etc/hostname"], "not a readable URDF"),
    ],
)
def test_cli_bad_input_one_line(tmp_path, args, match):
    out = [] if "--out" in args else ["--out", str(tmp_path / "o")]
    res = runner.invoke(app, ["babble", *out, *args])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and match in lines[0] and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_cli_out_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    res = runner.invoke(app, ["babble", "--n", "100", "--shards", "1", "--out", str(f)])
    assert res.exit_code == 2 and "is a file" in res.output


def test_user_files_in_out_survive(tmp_path):
    out = tmp_path / "babble"
    out.mkdir()
    (out / "notes.tmp-1").write_text("mine")
    (out / "shard-00000.h5.tmp-77").mkdir()  # a directory with our temp-name shape
    (out / "shard-00009.h5").write_text("mine too")  # unlisted, beyond the shard count
    babble.run(smoke_cfg(tmp_path, "babble.n=500", "babble.shards=1", "babble.workers=1"))
    assert (out / "notes.tmp-1").read_text() == "mine"
    assert (out / "shard-00000.h5.tmp-77").is_dir()
    assert (out / "shard-00009.h5").read_text() == "mine too"
    sh.verify_shard(out / "shard-00000.h5")


def test_foreign_file_under_a_shard_name_is_refused_not_deleted(tmp_path):
    out = tmp_path / "babble"
    out.mkdir()
    (out / "shard-00000.h5").write_text("a user's file")
    with pytest.raises(PipelineError, match="not written by babble"):
        babble.run(smoke_cfg(tmp_path, "babble.n=500", "babble.shards=1", "babble.workers=1"))
    assert (out / "shard-00000.h5").read_text() == "a user's file"
    assert not (out / "manifest.json").exists()


def test_extra_shards_of_an_earlier_run_are_removed(tmp_path):
    out = tmp_path / "babble"
    babble.run(smoke_cfg(tmp_path, "babble.n=800", "babble.shards=4", "babble.workers=1"))
    babble.run(smoke_cfg(tmp_path, "babble.n=600", "babble.shards=3", "babble.workers=1"))
    assert sorted(sh.list_shard_files(out)) == [0, 1, 2]
    assert sh.read_manifest(out).count() == 600


def test_second_babble_into_the_same_out_is_one_line(tmp_path):
    import fcntl

    out = tmp_path / "babble"
    out.mkdir()
    with open(out / babble.LOCK, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        with pytest.raises(PipelineError, match="another babble is writing"):
            babble.run(smoke_cfg(tmp_path, "babble.n=100", "babble.shards=1", "babble.workers=1"))


def test_second_babble_leaves_the_running_ones_temporary_shards_alone(tmp_path):
    """Probe defect: the second babble deleted the first's shard-NNNNN.h5.tmp-PID files
    before it found the lock taken, so the first failed with ENOENT."""
    import fcntl

    out = tmp_path / "babble"
    out.mkdir()
    tmp = out / "shard-00000.h5.tmp-4242"  # the running babble's file in progress
    tmp.write_bytes(b"in progress")
    with open(out / babble.LOCK, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        with pytest.raises(PipelineError, match="another babble is writing"):
            babble.run(smoke_cfg(tmp_path, "babble.n=100", "babble.shards=1", "babble.workers=1"))
    assert tmp.read_bytes() == b"in progress"


def test_failed_run_leaves_no_manifest_and_disk_full_is_one_line(tmp_path, monkeypatch):
    def fail(self, q, x):
        raise RuntimeError("Can't write data (file write failed: errno = 28)")  # h5py, ENOSPC

    monkeypatch.setattr(sh.ShardWriter, "append", fail)
    out = tmp_path / "babble"
    with pytest.raises(PipelineError, match="cannot write shards"):
        babble.run(smoke_cfg(tmp_path, "babble.n=500", "babble.shards=2", "babble.workers=1"))
    assert sorted(p.name for p in out.iterdir()) == [".babble.lock"]


def test_too_little_disk_is_one_line_before_any_work(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**6, 10**6 - 1000, 1000))
    with pytest.raises(PipelineError, match="MiB free"):
        babble.run(smoke_cfg(tmp_path, "babble.n=5000", "babble.shards=2", "babble.workers=1"))
    assert not list((tmp_path / "babble").glob("shard-*"))
    from pipeline.stages import validate_negatives

    with pytest.raises(PipelineError, match="MiB free"):
        validate_negatives.run(smoke_cfg(tmp_path, "negatives.workers=1"))
    assert not (tmp_path / "val.h5").exists()


def test_a_robot_that_always_self_collides_stops_with_one_line(tmp_path):
    """Probe defect: with an SRDF that leaves the adjacent links enabled, every Panda sample
    self-collides, and babble looped forever, printing nothing. It stops after STARVE_DRAWS
    draws with one line naming the pairs that collide most, and leaves no shard. (An SRDF
    that disables no pair at all gets computed pairs: tests/kinematics/test_any_arm.py.)"""
    import time

    srdf = tmp_path / "one_pair.srdf"
    pair = '<disable_collisions link1="panda_link0" link2="panda_link7" reason="User"/>'
    srdf.write_text(f'<robot name="panda">{pair}</robot>')
    cfg = smoke_cfg(tmp_path, f"robot.srdf={srdf}", "babble.workers=1", "babble.block=4096")
    t0 = time.perf_counter()
    with pytest.raises(PipelineError, match="free of self-collision") as e:
        babble.run(cfg)
    assert time.perf_counter() - t0 < 60
    msg = str(e.value)
    assert "\n" not in msg and "panda_link" in msg and "(100%)" in msg and "SRDF" in msg
    assert not list((tmp_path / "babble").glob("shard-*.h5"))


def _babble_cli(out) -> list[str]:
    """A babble of a few seconds through the CLI, in two workers: long enough to interrupt."""
    cmd = "-m pipeline.cli babble --n 300000 --shards 2 --workers 2 babble.block=2048"
    return [sys.executable, *cmd.split(), "--out", str(out)]
