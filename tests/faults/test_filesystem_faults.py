"""Filesystem faults (issue 17): a full or read-only disk is one line naming the path and
the cause, checked before long work where possible; no traceback, no segfault."""

import errno
import subprocess
import sys
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.data import shards as sh
from pipeline.data import staging, validation
from pipeline.errors import PipelineError
from pipeline.models import checkpoint

Usage = namedtuple("Usage", "total used free")


def _free(monkeypatch, module, free_bytes):
    monkeypatch.setattr(module.shutil, "disk_usage", lambda _p: Usage(1 << 40, 0, free_bytes))


def test_a_shard_refuses_before_hdf5_meets_a_full_disk(tmp_path, monkeypatch):
    with sh.ShardWriter(tmp_path / "a.h5", 1000, 7, {}, 100) as w:  # room: writes
        w.append(np.zeros((500, 7)), np.zeros((500, 9)))
        _free(monkeypatch, sh, 1000)  # another process fills the disk mid-shard
        with pytest.raises(OSError) as e:
            w.append(np.zeros((500, 7)), np.zeros((500, 9)))
        w.abort()
    assert e.value.errno == errno.ENOSPC and "No space left on device" in str(e.value)
    assert list(tmp_path.iterdir()) == []  # the temporary file is gone
    with pytest.raises(OSError, match="No space left"):
        sh.ShardWriter(tmp_path / "b.h5", 10**6, 7, {}, 100)
    assert list(tmp_path.iterdir()) == []


def test_babble_on_a_disk_filled_mid_shard_exits_with_one_line(tmp_path):
    """The crash the probe found: HDF5 meeting ENOSPC on flush segfaulted at exit. Run in a
    child so a segfault would show as rc -11."""
    code = f"""
import numpy as np, shutil, collections
from pipeline.data import shards as sh
U = collections.namedtuple("U", "total used free")
real = shutil.disk_usage
with sh.ShardWriter({str(tmp_path / "s.h5")!r}, 100000, 7, {{}}, 4096) as w:
    w.append(np.zeros((1000, 7)), np.zeros((1000, 9)))
    sh.shutil.disk_usage = lambda p: U(1, 1, 10)
    try:
        w.append(np.zeros((1000, 7)), np.zeros((1000, 9)))
    except OSError as e:
        print("refused:", e.strerror)
        w.abort()
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-500:]
    assert "refused: No space left on device" in done.stdout and not list(tmp_path.iterdir())


def test_validation_probe_failure_is_not_masked(tmp_path, monkeypatch):
    real = type(tmp_path).write_bytes

    def read_only(self, data):
        if ".probe-" in self.name:
            raise OSError(errno.EROFS, "Read-only file system")
        return real(self, data)

    monkeypatch.setattr(type(tmp_path), "write_bytes", read_only)
    with pytest.raises(PipelineError, match=r"cannot write there \(Read-only file system"):
        validation.check_writable(tmp_path / "v.h5")


def test_staging_on_a_read_only_parent_is_one_line(tmp_path, monkeypatch):
    real = type(tmp_path).mkdir

    def read_only(self, *a, **k):
        if self.name.endswith(staging.STAGING_SUFFIX):
            raise OSError(errno.EROFS, "Read-only file system")
        return real(self, *a, **k)

    monkeypatch.setattr(type(tmp_path), "mkdir", read_only)
    with pytest.raises(PipelineError, match=r"out: cannot write the output there \(Read-only"):
        staging.fresh_staging(tmp_path / "out")


def test_a_model_save_on_a_full_disk_is_one_line(tmp_path, monkeypatch):
    def zip_writer_fails(obj, f, *a, **k):  # what torch raises when the disk fills
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 58112")

    monkeypatch.setattr(checkpoint.torch, "save", zip_writer_fails)
    monkeypatch.setattr("shutil.disk_usage", lambda _p: Usage(1 << 30, 1 << 30, 0))
    with pytest.raises(PipelineError, match=r"model\.pt: cannot save \(No space left on device"):
        checkpoint.atomic_save({"a": torch.zeros(3)}, tmp_path / "model.pt")
    assert list(tmp_path.iterdir()) == []


def test_cli_turns_a_machine_fault_into_one_line(monkeypatch, capsys):
    import typer

    from pipeline import cli

    def full():
        raise OSError(errno.ENOSPC, "No space left on device", "/data/run/eval/fig.png")

    with pytest.raises(typer.Exit) as e:
        cli._run(full)
    assert e.value.exit_code == 1
    err = capsys.readouterr().err.strip()
    assert err == "error: /data/run/eval/fig.png: No space left on device (ENOSPC)"

    def bug():
        raise OSError(errno.EBADF, "Bad file descriptor")  # a bug: stays a traceback

    with pytest.raises(OSError):
        cli._run(bug)


def test_a_read_only_run_is_refused_before_training(smoke_run, tmp_path, monkeypatch):
    """Probe defect: retraining a run on a read-only volume trained first, then failed with
    a traceback when publishing."""
    import shutil

    from pipeline.stages import train, train_nets
    from tests.conftest import smoke_cfg

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run)
    before = (run / "model.pt").read_bytes()
    real = type(tmp_path).write_bytes

    def read_only(self, data):
        if self.parent == run:
            raise OSError(errno.EROFS, "Read-only file system")
        return real(self, data)

    monkeypatch.setattr(type(tmp_path), "write_bytes", read_only)

    def never(*_a):
        raise AssertionError("a model was trained before the check")

    monkeypatch.setattr(train_nets, "Trainer", never)
    monkeypatch.setattr(train, "FITS", dict.fromkeys(train.FITS, never))
    with pytest.raises(PipelineError, match=r"run: cannot write the output there \(Read-only"):
        train.run(smoke_cfg(smoke_run, f"paths.run={run}"))
    assert (run / "model.pt").read_bytes() == before


def test_a_run_that_is_a_mount_point_is_staged_and_published_inside_it(
    smoke_run, tmp_path, monkeypatch
):
    """Probe defect: a run directory that is itself a mount point (a Docker volume) was
    staged beside it, on another filesystem, and publishing failed with EXDEV."""
    import os
    import shutil

    from pipeline.stages import train
    from tests.conftest import smoke_cfg

    run = tmp_path / "vol"
    shutil.copytree(smoke_run / "run", run)
    (run / "notes.txt").write_text("mine")
    real = os.path.ismount
    monkeypatch.setattr(os.path, "ismount", lambda p: Path(p) == run or real(p))
    assert staging.staging_dir(run) == run / staging.STAGING_SUFFIX
    renames = []
    real_replace = os.replace

    def same_fs_only(a, b):  # what the kernel enforces: no rename out of the mount
        renames.append((Path(a), Path(b)))
        assert (Path(a).parent == run or run in Path(a).parents) == (
            Path(b) == run or run in Path(b).parents
        )
        return real_replace(a, b)

    monkeypatch.setattr(os, "replace", same_fs_only)
    train.run(smoke_cfg(smoke_run, "train.epochs=1", f"paths.run={run}"))
    assert renames and (run / "model.pt").is_file() and (run / "notes.txt").read_text() == "mine"
    assert not (run / staging.STAGING_SUFFIX).exists() and not staging.staging_dir(run).exists()
    with staging.staged(run / "eval") as st:  # a whole-directory output inside the volume
        (st / "a.json").write_text("{}")
    assert (run / "eval" / "a.json").is_file()
