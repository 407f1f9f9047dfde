import json

import h5py
import numpy as np
import pytest

from pipeline.data import shards as sh
from pipeline.errors import DataError


def _attrs(i=0, n=100):
    return {
        "robot": "r",
        "ee_frame": "ee",
        "joint_names": ["a", "b", "c"],
        "lower": np.zeros(3),
        "upper": np.ones(3),
        "seed": 0,
        "shard_index": i,
        "n_shards": 1,
        "n_samples": n,
        "n_rejected_collision": 0,
        "format_version": sh.FORMAT_VERSION,
    }


def _write(path, rng, n=100, chunk=32):
    q, x = rng.normal(size=(n, 3)), rng.normal(size=(n, 9))
    with sh.ShardWriter(path, n, 3, _attrs(n=n), chunk) as w:
        for s in range(0, n, 30):
            w.append(q[s : s + 30], x[s : s + 30])
        digest = w.commit()
    return q.astype(np.float32), x.astype(np.float32), digest


def test_shard_round_trip(tmp_path, rng):
    path = tmp_path / sh.shard_name(0)
    q, x, digest = _write(path, rng)
    assert path.name == "shard-00000.h5" and not list(tmp_path.glob("*.tmp-*"))
    with h5py.File(path) as f:
        assert f["q"].dtype == np.float32 and f["q"].chunks == (32, 3)
        assert np.array_equal(f["q"][()], q) and np.array_equal(f["x"][()], x)
    assert sh.verify_shard(path, {"n_samples": 100}) == digest
    with pytest.raises(DataError, match="attr n_samples"):
        sh.verify_shard(path, {"n_samples": 99})


def test_failed_write_leaves_no_final_file(tmp_path, rng):
    path = tmp_path / sh.shard_name(0)
    with pytest.raises(OSError), sh.ShardWriter(path, 10, 3, _attrs(n=10), 8) as w:
        w.append(np.zeros((5, 3)), np.zeros((5, 9)))
        raise OSError(28, "No space left on device")
    assert not path.exists() and not list(tmp_path.iterdir())


def test_verify_detects_truncation_and_corruption(tmp_path, rng):
    path = tmp_path / sh.shard_name(0)
    _write(path, rng, n=2000)
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(DataError):
        sh.verify_shard(path)
    path.write_bytes(good)
    with h5py.File(path, "r+") as f:
        f["x"][5, 0] += 1.0
    with pytest.raises(DataError, match="checksum"):
        sh.verify_shard(path)


def test_manifest_split_and_streaming(tmp_path, rng):
    entries, data = [], []
    for i, n in enumerate(sh.shard_sizes(250, 3)):
        path = tmp_path / sh.shard_name(i)
        q, x = rng.normal(size=(n, 3)), rng.normal(size=(n, 9))
        with sh.ShardWriter(path, n, 3, _attrs(i, n), 16) as w:
            w.append(q, x)
            d = w.commit()
        entries.append(sh.ShardEntry(i, path.name, n, d, sh.split_rows(n, 0.2)))
        data.append(x.astype(np.float32))
    assert sh.shard_sizes(250, 3) == [84, 83, 83]
    sh.write_manifest(tmp_path, {"joint_names": ["a", "b", "c"], "n_shards": 3}, entries)
    m = sh.read_manifest(tmp_path)
    assert m.count() == 250 and m.count("test") == 17 + 17 + 17
    q, x = sh.read_split(m, "train")
    assert len(x) == m.count("train")
    assert np.array_equal(x[: entries[0].rows("train")[1]], data[0][: entries[0].rows("train")[1]])
    blocks = list(sh.iter_blocks(m, "test", block_rows=10))
    assert (
        sum(len(b[1]) for b in blocks) == m.count("test") and max(len(b[1]) for b in blocks) <= 10
    )
    batches = list(sh.iter_batches(m, "train", 32, np.random.default_rng(0), buffer_rows=64))
    seen = np.concatenate([b[1] for b in batches])
    assert all(len(b[1]) == 32 for b in batches) and len(seen) > m.count("train") - 32 * 2
    # every yielded row is a real training row, none repeated
    train = np.concatenate([d[: e.rows("train")[1]] for d, e in zip(data, entries, strict=True)])
    assert len({r.tobytes() for r in seen}) == len(seen)
    assert {r.tobytes() for r in seen} <= {r.tobytes() for r in train}


def test_manifest_reader_refuses_truncated_or_missing_shards(tmp_path, rng):
    path = tmp_path / sh.shard_name(0)
    _, _, digest = _write(path, rng, n=2000)
    entry = sh.ShardEntry(0, path.name, 2000, digest, sh.split_rows(2000, 0.2))
    sh.write_manifest(tmp_path, {"n_shards": 1, "joint_names": ["a", "b", "c"]}, [entry])
    assert sh.read_manifest(tmp_path).count() == 2000
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(DataError, match="truncated"):
        sh.read_manifest(tmp_path)
    path.unlink()
    with pytest.raises(DataError, match="missing"):
        sh.read_manifest(tmp_path)


def test_manifest_incomplete_or_malformed(tmp_path):
    sh.write_manifest(tmp_path, {"n_shards": 2, "joint_names": []}, [])
    with pytest.raises(DataError, match="0 of 2"):
        sh.read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"shards": [{"index": 0}]}))
    with pytest.raises(DataError, match="malformed"):
        sh.read_manifest(tmp_path)
    with pytest.raises(DataError, match="no manifest"):
        sh.read_manifest(tmp_path / "nothing")


def test_manifest_entries_are_confined_and_flipped_bytes_refused(tmp_path):
    import json

    from pipeline.stages import babble
    from tests.conftest import smoke_cfg

    babble.run(smoke_cfg(tmp_path, "babble.n=600", "babble.shards=2", "babble.workers=1"))
    d = tmp_path / "babble"
    m = sh.read_manifest(d)
    sh.verify_manifest(m)
    # flip one byte inside x's chunk: headers still fine, content checksum is not
    import h5py

    with h5py.File(d / "shard-00001.h5", "r") as f:
        offset = (
            f["x"].id.get_offset()
            if f["x"].chunks is None
            else f["x"].id.get_chunk_info(0).byte_offset
        )
    raw = bytearray((d / "shard-00001.h5").read_bytes())
    raw[offset + 17] ^= 0xFF
    (d / "shard-00001.h5").write_bytes(bytes(raw))
    sh.read_manifest(d)  # the cheap header check passes ...
    with pytest.raises(DataError, match="checksum"):
        sh.verify_manifest(sh.read_manifest(d))  # ... the content check does not
    doc = json.loads((d / "manifest.json").read_text())
    for bad in ("../shard-00000.h5", "/etc/passwd"):
        doc["shards"][0]["file"] = bad
        (d / "manifest.json").write_text(json.dumps(doc))
        with pytest.raises(DataError, match="not a shard name"):
            sh.read_manifest(d)


@pytest.mark.parametrize(
    "edit,words",
    [
        (lambda d: None, "expected a JSON object"),
        (lambda d: {**d, "shards": [{**d["shards"][0], "index": float("inf")}]}, "malformed"),
        (lambda d: {k: v for k, v in d.items() if k != "joint_names"}, "lacks joint_names"),
        (lambda d: {**d, "format_version": 99}, "format_version 99"),
    ],
)
def test_hostile_manifests_are_one_line(tmp_path, edit, words):
    """Probe defects: a `null` manifest, an index of 1e999, a missing joint_names and
    format_version 99 gave tracebacks or were accepted."""
    import json

    from pipeline.stages import babble
    from tests.conftest import smoke_cfg

    babble.run(smoke_cfg(tmp_path, "babble.n=200", "babble.shards=1", "babble.workers=1"))
    path = tmp_path / "babble" / "manifest.json"
    doc = edit(json.loads(path.read_text()))
    path.write_text(json.dumps(doc).replace("Infinity", "1e999"))
    with pytest.raises(DataError, match=words) as e:
        sh.read_manifest(tmp_path / "babble")
    assert "\n" not in str(e.value)


def test_a_shard_of_another_format_version_is_refused(tmp_path):
    import h5py

    from pipeline.stages import babble
    from tests.conftest import smoke_cfg

    babble.run(smoke_cfg(tmp_path, "babble.n=200", "babble.shards=1", "babble.workers=1"))
    with h5py.File(tmp_path / "babble" / "shard-00000.h5", "r+") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(DataError, match="shard format_version 99"):
        sh.read_manifest(tmp_path / "babble")


def test_nan_rows_with_a_consistent_checksum_are_refused(tmp_path):
    """Probe defect: NaN rows whose checksum was recomputed trained a model with NaN weights
    (rc 0). The verifier checks the values, not only the bytes."""
    import json

    from pipeline.stages import babble
    from tests.conftest import smoke_cfg

    babble.run(smoke_cfg(tmp_path, "babble.n=200", "babble.shards=1", "babble.workers=1"))
    d = tmp_path / "babble"
    with h5py.File(d / "shard-00000.h5", "r+") as f:
        q = f["q"][:]
        q[7] = np.nan
        f["q"][:] = q
        ck = sh.Checksum()
        ck.update(f["q"][:], f["x"][:])
        f.attrs["checksum"] = ck.hexdigest()
    doc = json.loads((d / "manifest.json").read_text())
    doc["shards"][0]["checksum"] = ck.hexdigest()
    (d / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="row 7 holds NaN"):
        sh.verify_manifest(sh.read_manifest(d))
