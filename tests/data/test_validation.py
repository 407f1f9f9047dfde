from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline.data.validation import check_writable, read_labelled, write_labelled
from pipeline.errors import DataError, PipelineError


def _x(n):
    x = np.zeros((n, 9))
    x[:, 3] = 1.0
    x[:, 7] = 1.0
    return x


def test_round_trip(tmp_path):
    p = tmp_path / "v.h5"
    write_labelled(p, _x(3), [1, 0, 1], np.zeros((3, 7)), {"robot": "panda"})
    v = read_labelled(p, 7, robot="panda")
    assert v["label"].tolist() == [1, 0, 1] and v["x"].shape == (3, 9)
    with pytest.raises(DataError, match="robot 'panda', not 'ur5'"):
        read_labelled(p, 7, robot="ur5")


@pytest.mark.parametrize(
    "label,x,match",
    [
        ([1, 2, 0], _x(3), "0 or 1"),
        ([1, 0, 1], np.full((3, 9), np.nan), "NaN"),
        ([], _x(0), "no poses"),
    ],
)
def test_one_reader_one_set_of_checks(tmp_path, label, x, match):
    p = tmp_path / "v.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.asarray(x, np.float32)
        f["label"] = np.asarray(label, np.uint8)
    with pytest.raises(DataError, match=match):
        read_labelled(p)


def test_group_instead_of_dataset_and_unwritable_out(tmp_path):
    p = tmp_path / "v.h5"
    with h5py.File(p, "w") as f:
        f.create_group("x")
        f["label"] = np.zeros(1, np.uint8)
    with pytest.raises(DataError, match="'x' missing"):
        read_labelled(p)
    with pytest.raises(PipelineError, match="cannot write"):  # unwritable even for root
        check_writable(Path("/proc/validation.h5"))
    with pytest.raises(PipelineError, match="is a directory"):
        check_writable(tmp_path)


def test_headers_claiming_more_than_the_file_stores_are_refused(tmp_path):
    """Probe defects: HDF5 headers claiming 1e10 poses (--validation, --candidates) gave a
    MemoryError, and a shard header claiming 1e12 rows made train verify forever."""
    import h5py
    import pytest

    from pipeline.data import shards as sh
    from pipeline.data.validation import read_labelled
    from pipeline.errors import DataError, PipelineError
    from pipeline.grasps import load_candidates

    big = tmp_path / "big.h5"
    with h5py.File(big, "w") as f:
        f.create_dataset("x", shape=(10**10, 9), dtype="f4", chunks=(4096, 9))
        f.create_dataset("label", shape=(10**10,), dtype="u1")  # contiguous, never written
        f.create_dataset("poses", shape=(10**10, 4, 4), dtype="f8", chunks=(1024, 4, 4))
        f.create_dataset("q", shape=(10**12, 7), dtype="f4", chunks=(32768, 7))
    assert big.stat().st_size < 1 << 20
    with pytest.raises(DataError, match="does not store it"):
        read_labelled(big)
    with pytest.raises(PipelineError, match="does not store it"):
        load_candidates(big)
    with h5py.File(big, "r") as f, pytest.raises(DataError, match="claims shape"):
        sh.check_stored(f["q"], big)
