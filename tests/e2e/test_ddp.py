"""torchrun with 2 CPU processes (gloo) trains a smoke run end to end; the model loads
and scores like a one-process run."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import smoke_cfg


@pytest.mark.slow
def test_torchrun_two_processes_trains_a_run_like_one_process(smoke_data, tmp_path):
    from pipeline.models.api import ReachabilityModel
    from pipeline.stages import train

    pipeline_bin = Path(sys.executable).parent / "pipeline"
    if not pipeline_bin.exists() or shutil.which("torchrun", path=str(pipeline_bin.parent)) is None:
        pytest.skip("needs the pipeline and torchrun console scripts of this environment")
    d = smoke_data
    paths = [
        f"paths.babble={d / 'babble'}",
        f"paths.validation={d / 'val.h5'}",
        f"paths.labels={d / 'labels.h5'}",
    ]
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    # as the README writes it: `--` before pipeline, then pipeline's own --run option
    res = subprocess.run(
        [
            *_two_ranks(pipeline_bin.parent / "torchrun", pipeline_bin),
            "train",
            "--run",
            str(tmp_path / "ddp"),
            "profile=smoke",
            "train.threads=1",
            *paths,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    single = train.run(smoke_cfg(d, "train.threads=1", f"paths.run={tmp_path / 'one'}"))
    ddp = json.loads((tmp_path / "ddp" / "metrics.json").read_text())
    assert ddp["processes"] == 2 and ddp["step"] == single["step"]
    assert not (tmp_path / "ddp.incomplete").exists()
    a = ReachabilityModel.load(tmp_path / "ddp", device="cpu", warmup=False)
    b = ReachabilityModel.load(tmp_path / "one", device="cpu", warmup=False)
    from pipeline.data import shards as sh

    _, xt = sh.read_split(sh.read_manifest(d / "babble"), "test", limit=300)
    # the classifier is trained once, on rank 0, exactly as in one process
    assert (a.feasible(xt) == b.feasible(xt)).all()
    # F/I/D saw twice the rows per step: losses of the same order, both finite
    for k in ("test/L_q", "test/L_d"):
        assert np.isfinite(ddp[k]) and abs(ddp[k] - single[k]) < 0.5 * abs(single[k]) + 0.5, k


def _pids_with(text: str) -> set[int]:
    """Processes whose command line holds ``text`` (Linux /proc)."""
    out = set()
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if text in (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(
                    errors="replace"
                ):
                    out.add(int(p.name))
            except OSError:
                continue
    return out


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_ranks_die_with_a_killed_torchrun(smoke_data, tmp_path):
    """Probe defect (issue 17): kill -9 of torchrun left both ranks spinning, orphaned."""
    import signal
    import time

    pipeline_bin = Path(sys.executable).parent / "pipeline"
    torchrun = Path(sys.executable).parent / "torchrun"
    if not pipeline_bin.exists() or not torchrun.exists():
        pytest.skip("needs the pipeline and torchrun console scripts of this environment")
    d, run = smoke_data, tmp_path / "orphans"
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [
            *_two_ranks(torchrun, pipeline_bin),
            "train",
            "--run",
            str(run),
            "profile=smoke",
            "train.epochs=500",
            "train.threads=1",
            f"paths.babble={d / 'babble'}",
            f"paths.validation={d / 'val.h5'}",
            f"paths.labels={d / 'labels.h5'}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while not (run.parent / f"{run.name}.incomplete").exists():  # both ranks past init
            assert proc.poll() is None and time.monotonic() < deadline, "training did not start"
            time.sleep(0.5)
        ranks = _pids_with(str(run)) - {proc.pid}
        assert len(ranks) >= 2, ranks
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 20
        while _pids_with(str(run)) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not _pids_with(str(run)), "ranks outlived their torchrun"
    finally:
        for pid in _pids_with(str(run)):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def _two_ranks(torchrun, pipeline_bin) -> list[str]:
    """torchrun's two local ranks running the pipeline command, as the README writes it."""
    return [
        str(torchrun),
        *["--standalone", "--nproc-per-node", "2", "--no-python", "--"],
        str(pipeline_bin),
    ]
