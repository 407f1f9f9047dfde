"""The executor seam: data do not depend on the backend; failures are one line; a killed
Dask worker's unit is rerun without duplicate or missing rows."""

import os
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from pipeline.data import shards as sh
from pipeline.errors import PipelineError
from pipeline.parallel import Backend, InProcessExecutor, open_backend, run_units
from tests.conftest import smoke_cfg

distributed = pytest.importorskip("distributed")  # the [cluster] extra


def _checksums(d):
    return {e.index: e.checksum for e in sh.read_manifest(d).shards}


def _boom(i: int) -> int:
    if i == 3:
        raise ValueError(f"unit {i} exploded")
    return i


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


def _square(i: int) -> int:
    return i * i


def test_any_executor_plugs_in():
    units = [(i,) for i in range(6)]
    want = {(i,): i * i for i in range(6)}
    with ThreadPoolExecutor(2) as ex:
        assert dict(run_units(_square, units, Backend(ex, name="threads"))) == want
    assert dict(run_units(_square, units, Backend(InProcessExecutor(), name="in-process"))) == want
    seen = []
    with ThreadPoolExecutor(2) as ex:
        list(run_units(_square, units, Backend(ex, name="threads"), seen.append, lambda r: 10))
    assert sum(seen) == 60  # progress per completed unit where the backend has no queue


def test_babble_and_negatives_same_data_on_dask_and_local(tmp_path, cluster):
    common = [
        "babble.n=6000",
        "babble.shards=3",
        "babble.block=1000",
        "negatives.n=120",
        "negatives.chunk=40",
    ]
    local = tmp_path / "local"
    dask = tmp_path / "dask"
    from pipeline.stages import babble, validate_negatives

    babble.run(smoke_cfg(local, *common, "babble.workers=2"))
    validate_negatives.run(smoke_cfg(local, *common, "negatives.workers=2"))
    on_dask = ["parallel.backend=dask", f"parallel.address={cluster.scheduler_address}"]
    babble.run(smoke_cfg(dask, *common, *on_dask))
    validate_negatives.run(smoke_cfg(dask, *common, *on_dask))
    assert _checksums(local / "babble") == _checksums(dask / "babble")
    import h5py

    with h5py.File(local / "val.h5") as a, h5py.File(dask / "val.h5") as b:
        assert (a["x"][()] == b["x"][()]).all() and (a["label"][()] == b["label"][()]).all()


def test_a_failing_unit_is_one_line(cluster):
    cfg = smoke_cfg(
        __import__("pathlib").Path("/tmp"),
        "parallel.backend=dask",
        f"parallel.address={cluster.scheduler_address}",
    )
    with open_backend(cfg.parallel, 2) as backend, pytest.raises(PipelineError) as e:
        list(run_units(_boom, [(i,) for i in range(6)], backend))
    assert str(e.value) == "unit 3 failed on a worker: ValueError: unit 3 exploded"


def test_a_killed_worker_is_retried_without_duplicate_or_missing_rows(tmp_path, cluster):
    from pipeline.stages import babble

    common = ["babble.n=400000", "babble.shards=4", "babble.block=2048"]
    client = distributed.Client(cluster)
    pids = list(client.run(os.getpid).values())

    def kill_one() -> None:
        out = tmp_path / "dask" / "babble"
        deadline = time.time() + 60
        while time.time() < deadline and not list(out.glob("*.tmp-*")):
            time.sleep(0.05)
        time.sleep(0.3)
        os.kill(pids[0], signal.SIGKILL)  # mid-shard; the nanny restarts it

    killer = threading.Thread(target=kill_one)
    killer.start()
    babble.run(
        smoke_cfg(
            tmp_path / "dask",
            *common,
            "parallel.backend=dask",
            f"parallel.address={cluster.scheduler_address}",
        )
    )
    killer.join()
    assert pids[0] not in client.run(os.getpid).values(), "no worker was killed"
    client.close()
    babble.run(smoke_cfg(tmp_path / "local", *common, "babble.workers=2"))
    assert _checksums(tmp_path / "dask" / "babble") == _checksums(tmp_path / "local" / "babble")
    m = sh.read_manifest(tmp_path / "dask" / "babble")
    assert m.count() == 400000  # the killed unit's temporary file never became a shard
    sh.verify_manifest(m)


def test_dask_backend_without_the_extra_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    cfg = smoke_cfg(tmp_path, "parallel.backend=dask")
    with pytest.raises(PipelineError, match=r"\[cluster\]"), open_backend(cfg.parallel, 2):
        pass


def test_a_bogus_dask_address_is_one_line(tmp_path):
    cfg = smoke_cfg(
        tmp_path,
        "parallel.backend=dask",
        "parallel.address=bogus://x",
        "parallel.connect_timeout=2",
    )
    with (
        pytest.raises(PipelineError, match=r"parallel\.address=bogus://x") as e,
        open_backend(cfg.parallel, 2),
    ):
        pass
    assert "\n" not in str(e.value)


def test_an_unreachable_cluster_keeps_the_previous_manifest(tmp_path):
    """Probe defect: babble deleted the complete manifest.json before it found that the
    Dask scheduler could not be reached."""
    from pipeline.stages import babble

    babble.run(smoke_cfg(tmp_path, "babble.n=200", "babble.shards=1", "babble.workers=1"))
    before = (tmp_path / "babble" / sh.MANIFEST).read_text()
    cfg = smoke_cfg(
        tmp_path,
        "babble.n=200",
        "babble.shards=1",
        "parallel.backend=dask",
        "parallel.address=tcp://127.0.0.1:9",
        "parallel.connect_timeout=2",
    )
    with pytest.raises(PipelineError, match="cannot reach the Dask scheduler"):
        babble.run(cfg)
    assert (tmp_path / "babble" / sh.MANIFEST).read_text() == before


def _children(pid: int) -> set[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    out = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_pool_workers_die_with_a_killed_parent(tmp_path):
    """Probe defect: kill -9 of `babble --workers 2` left its pool workers and resource
    tracker running, orphaned, at 100% CPU."""
    import subprocess

    args = [
        sys.executable,
        "-m",
        "pipeline.cli",
        "babble",
        "--n",
        "3000000",
        "--shards",
        "4",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "b"),
        "profile=smoke",
    ]
    proc = subprocess.Popen(
        args,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PIPELINE_PROGRESS": "0"},
    )
    try:
        deadline = time.time() + 60
        kids: set[int] = set()
        while time.time() < deadline and len(kids) < 3:  # 2 workers + the resource tracker
            time.sleep(0.5)
            kids = _children(proc.pid)
        assert len(kids) >= 2, "the pool did not start"
    finally:
        proc.kill()
        proc.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.2)
    assert not any(_alive(k) for k in kids), [k for k in kids if _alive(k)]
