"""Babble shards: write, verify, read and stream chunked HDF5 files plus a manifest.

Layout of ``<dir>/``: ``shard-NNNNN.h5`` (datasets ``q`` (n,nq) and ``x`` (n,9), float32,
chunked by rows; attrs per docs/data-contract.md) and ``manifest.json`` listing every complete shard
with its count, checksum and train/test row split. A shard is written under a temporary
name and renamed only when complete, so a file under its final name is never partial.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import DataError, one_line

FORMAT_VERSION = 1
MANIFEST_KEYS = ("joint_names", "n_shards")  # what readers of a manifest rely on
MANIFEST = "manifest.json"
_SHARD_RE = re.compile(r"^shard-(\d{5})\.h5$")
REQUIRED_ATTRS = (
    "robot",
    "ee_frame",
    "joint_names",
    "lower",
    "upper",
    "seed",
    "shard_index",
    "n_shards",
    "n_samples",
    "n_rejected_collision",
    "format_version",
    "checksum",
)


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


def shard_sizes(n: int, shards: int) -> list[int]:
    """Split n samples into ``shards`` counts differing by at most one (first ones larger)."""
    base, extra = divmod(n, shards)
    return [base + (1 if i < extra else 0) for i in range(shards)]


def split_rows(n: int, test_fraction: float) -> dict[str, list[int]]:
    """Deterministic row split of one shard: the first rows train, the last ``test_fraction``
    test (rows are i.i.d., so this is a uniform random split)."""
    n_test = round(n * test_fraction)
    return {"train": [0, n - n_test], "test": [n - n_test, n]}


class Checksum:
    """Content checksum of a shard: blake2b over q's bytes and x's bytes, in row order."""

    def __init__(self) -> None:
        self._q = hashlib.blake2b(digest_size=16)
        self._x = hashlib.blake2b(digest_size=16)

    def update(self, q: np.ndarray, x: np.ndarray) -> None:
        self._q.update(np.ascontiguousarray(q, dtype=np.float32).tobytes())
        self._x.update(np.ascontiguousarray(x, dtype=np.float32).tobytes())

    def hexdigest(self) -> str:
        return hashlib.blake2b(self._q.digest() + self._x.digest(), digest_size=16).hexdigest()


class ShardWriter:
    """Write one shard block by block to a temporary file; :meth:`commit` renames it.

    Use as a context manager: on an exception the temporary file is removed and the final
    name never appears.
    """

    def __init__(self, path: Path, n: int, nq: int, attrs: dict[str, Any], chunk_rows: int):
        import h5py

        self.path = Path(path)
        self.tmp = self.path.with_name(f"{self.path.name}.tmp-{os.getpid()}")
        self.n, self.filled, self.row_bytes = n, 0, 4 * (nq + 9)
        self.checksum = Checksum()
        self._check_space()
        self._f = h5py.File(self.tmp, "w")
        try:
            rows = max(1, min(chunk_rows, n))
            self._q = self._f.create_dataset("q", (n, nq), dtype="f4", chunks=(rows, nq))
            self._x = self._f.create_dataset("x", (n, 9), dtype="f4", chunks=(rows, 9))
            for k, v in attrs.items():
                self._f.attrs[k] = v
        except BaseException:
            self.abort()
            raise

    def _check_space(self) -> None:
        """Refuse, before HDF5 writes, when the disk cannot hold the rest of the shard: HDF5
        caches chunks and meets a full disk only when it flushes, and a file whose flush
        failed crashes the process when the library shuts down (a segfault at exit)."""
        need = (self.n - self.filled) * self.row_bytes + (1 << 16)
        free = shutil.disk_usage(self.path.parent).free
        if need > free:
            raise OSError(
                errno.ENOSPC,
                f"No space left on device ({free / 2**20:,.1f} MiB free, "
                f"{need / 2**20:,.1f} MiB needed)",
                str(self.path),
            )

    def append(self, q: np.ndarray, x: np.ndarray) -> None:
        k = len(q)
        if self.filled + k > self.n:
            raise ValueError("shard overfilled")
        self._check_space()  # another writer may be filling the disk
        q32, x32 = q.astype(np.float32), x.astype(np.float32)
        self._q[self.filled : self.filled + k] = q32
        self._x[self.filled : self.filled + k] = x32
        self.checksum.update(q32, x32)
        self.filled += k

    def commit(self, extra_attrs: dict[str, Any] | None = None) -> str:
        """Finish: write the checksum and extra attrs, fsync, rename. Returns the checksum."""
        if self.filled != self.n:
            raise ValueError(f"shard has {self.filled} of {self.n} rows")
        digest = self.checksum.hexdigest()
        for k, v in (extra_attrs or {}).items():
            self._f.attrs[k] = v
        self._f.attrs["checksum"] = digest
        self._f.flush()
        self._f.close()
        with open(self.tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(self.tmp, self.path)
        return digest

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self._f.close()
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()


def read_attrs(path: Path) -> dict[str, Any]:
    """A shard's attrs as plain Python values; raises DataError if it cannot be read."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return {k: _plain(v) for k, v in f.attrs.items()}
    except OSError as e:
        raise DataError(f"{path}: not a readable HDF5 shard ({e})") from None


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_plain(a) for a in v.tolist()] if v.dtype.kind in "OSU" else v.tolist()
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def verify_shard(path: Path, expected: dict[str, Any] | None = None, block: int = 1 << 18) -> str:
    """Check a shard completely: readable, attrs present (and equal to ``expected``),
    dataset shapes, every value finite, and the content checksum. Returns the checksum;
    raises DataError."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: missing")
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: _plain(v) for k, v in f.attrs.items()}
            missing = [a for a in REQUIRED_ATTRS if a not in attrs]
            if missing:
                raise DataError(f"{path}: missing attrs {', '.join(missing)}")
            for k, v in (expected or {}).items():
                if attrs.get(k) != v:
                    raise DataError(f"{path}: attr {k} is {attrs.get(k)!r}, expected {v!r}")
            n = int(attrs["n_samples"])
            if "q" not in f or "x" not in f:
                raise DataError(f"{path}: datasets q and x are required")
            q, x = f["q"], f["x"]
            if q.shape != (n, len(attrs["joint_names"])) or x.shape != (n, 9):
                raise DataError(f"{path}: dataset shapes {q.shape}, {x.shape} do not match n={n}")
            ck = Checksum()
            for s in range(0, n, block):
                qb, xb = q[s : s + block], x[s : s + block]
                if not (np.isfinite(qb).all() and np.isfinite(xb).all()):  # a consistent
                    # checksum proves the bytes are as written, not that they are numbers
                    bad = s + int(np.argmax(~(np.isfinite(qb).all(1) & np.isfinite(xb).all(1))))
                    raise DataError(f"{path}: row {bad} holds NaN or inf (rerun `pipeline babble`)")
                ck.update(qb, xb)
    except OSError as e:
        raise DataError(f"{path}: unreadable ({e})") from None
    digest = ck.hexdigest()
    if digest != attrs["checksum"]:
        raise DataError(f"{path}: checksum mismatch (file corrupt)")
    return digest


# -- manifest ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ShardEntry:
    index: int
    file: str
    count: int
    checksum: str
    split: dict[str, list[int]]

    def rows(self, split: str) -> tuple[int, int]:
        a, b = self.split[split]
        return int(a), int(b)


@dataclass(frozen=True)
class Manifest:
    directory: Path
    meta: dict[str, Any]  # robot, ee_frame, joint_names, lower, upper, seed, n_total, ...
    shards: list[ShardEntry]

    @property
    def nq(self) -> int:
        return len(self.meta["joint_names"])

    def count(self, split: str | None = None) -> int:
        if split is None:
            return sum(s.count for s in self.shards)
        return sum(s.rows(split)[1] - s.rows(split)[0] for s in self.shards)


def write_manifest(directory: Path, meta: dict[str, Any], entries: list[ShardEntry]) -> None:
    """Atomically (re)write ``manifest.json`` with the complete shards in ``entries``."""
    directory = Path(directory)
    doc = {
        "format_version": FORMAT_VERSION,
        **meta,
        "shards": [
            {
                "index": e.index,
                "file": e.file,
                "count": e.count,
                "checksum": e.checksum,
                "split": e.split,
            }
            for e in sorted(entries, key=lambda e: e.index)
        ],
    }
    tmp = directory / f"{MANIFEST}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, directory / MANIFEST)


def read_manifest(directory: Path, require_complete: bool = True) -> Manifest:
    """Read ``<directory>/manifest.json``. With ``require_complete``, every one of the
    ``n_shards`` shards must be listed and its file present with the listed size."""
    directory = Path(directory)
    path = directory / MANIFEST
    if not path.is_file():
        raise DataError(f"{directory}: no {MANIFEST} (run `pipeline babble` first)")
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict):
            raise TypeError(f"expected a JSON object, got {type(doc).__name__}")
        entries = [
            ShardEntry(
                int(s["index"]),
                str(s["file"]),
                int(s["count"]),
                str(s["checksum"]),
                {k: list(v) for k, v in s["split"].items()},
            )
            for s in doc.pop("shards")
        ]
    except (
        json.JSONDecodeError,
        KeyError,
        TypeError,
        ValueError,
        OverflowError,
        AttributeError,
    ) as e:
        raise DataError(f"{path}: malformed manifest ({one_line(e)})") from None
    if doc.get("format_version") != FORMAT_VERSION:
        raise DataError(
            f"{path}: manifest format_version {doc.get('format_version')!r} is not {FORMAT_VERSION} "
            "(written by another version of this tool: rerun `pipeline babble`)"
        )
    missing = [k for k in MANIFEST_KEYS if k not in doc]
    if missing:
        raise DataError(f"{path}: manifest lacks {', '.join(missing)} (rerun `pipeline babble`)")
    for e in entries:  # a manifest names files in its own directory, nothing else
        if not _SHARD_RE.match(e.file) or e.file != shard_name(e.index):
            raise DataError(f"{path}: shard entry {e.file!r} is not a shard name of this directory")
    m = Manifest(directory, doc, entries)
    if require_complete:
        n_shards = int(doc.get("n_shards", len(entries)))
        if len(entries) != n_shards:
            raise DataError(
                f"{directory}: manifest lists {len(entries)} of {n_shards} shards "
                "(babbling incomplete: rerun `pipeline babble`)"
            )
        for e in entries:
            check_shard_header(directory / e.file, e.count, len(doc["joint_names"]))
    return m


def check_stored(ds, path: Path) -> None:
    """Refuse an HDF5 dataset whose header claims more data than the file stores (a crafted
    or truncated header: 1e12 rows in a small file), before anything is read or allocated.
    Chunked: every chunk must be allocated; contiguous: the storage must hold every byte."""
    import math

    claimed = int(np.prod(ds.shape, dtype=np.float64)) * ds.dtype.itemsize if ds.shape else 0
    if ds.chunks is not None:
        want = math.prod(math.ceil(n / c) for n, c in zip(ds.shape, ds.chunks, strict=True))
        ok = ds.id.get_num_chunks() >= want
    else:
        ok = ds.id.get_storage_size() >= claimed
    if not ok:
        raise DataError(
            f"{path}: dataset '{ds.name.lstrip('/')}' claims shape {ds.shape} ({claimed / 2**20:,.0f} MiB) "
            "but the file does not store it (truncated or crafted header)"
        )


def check_shard_header(path: Path, count: int, nq: int | None = None) -> None:
    """Cheap check before a shard is trusted: it opens, q / x have ``count`` rows (and q
    ``nq`` columns), and the file stores what its header claims. (Full verification, with
    the checksum, is :func:`verify_shard`.)"""
    import h5py

    if not path.is_file():
        raise DataError(f"{path}: listed in the manifest but missing")
    try:
        with h5py.File(path, "r") as f:
            ok = "q" in f and "x" in f and f["q"].shape[0] == count and f["x"].shape == (count, 9)
            ok = ok and (nq is None or f["q"].shape == (count, nq))
            if ok:
                check_stored(f["q"], path)
                check_stored(f["x"], path)
            version = f.attrs.get("format_version")
            version = version.item() if hasattr(version, "item") else version
    except OSError:
        raise DataError(
            f"{path}: unreadable or truncated shard (rerun `pipeline babble`)"
        ) from None
    if not ok:
        raise DataError(f"{path}: shard does not hold the {count} rows the manifest lists")
    if version != FORMAT_VERSION:
        raise DataError(f"{path}: shard format_version {version!r} is not {FORMAT_VERSION}")


def verify_manifest(manifest: Manifest, on_bytes=None) -> None:
    """Stream every listed shard and check its content checksum against the manifest's:
    a flipped byte anywhere is refused before the data are trusted. ``on_bytes(n)``
    reports progress. Raises :class:`DataError` naming the shard."""
    for e in manifest.shards:
        path = manifest.directory / e.file
        digest = verify_shard(path)
        if digest != e.checksum:
            raise DataError(
                f"{path}: content differs from the manifest's checksum (rerun `pipeline babble`)"
            )
        if on_bytes is not None:
            on_bytes(e.count)


def list_shard_files(directory: Path) -> dict[int, Path]:
    """Shard files under their final names: index -> path."""
    out = {}
    for p in Path(directory).iterdir():
        m = _SHARD_RE.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


# -- reading ------------------------------------------------------------------------------


def read_split(
    manifest: Manifest, split: str, limit: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Load (q, x) of a split into memory, at most ``limit`` rows spread over all shards
    (the first rows of each shard's split range). float32 arrays (n,nq), (n,9)."""
    import h5py

    qs, xs = [], []
    total = manifest.count(split)
    want = total if limit is None else min(limit, total)
    left = want
    for i, e in enumerate(manifest.shards):
        a, b = e.rows(split)
        share = (b - a) if limit is None else min(b - a, -(-left // (len(manifest.shards) - i)))
        share = min(share, left)
        if share <= 0:
            continue
        with h5py.File(manifest.directory / e.file, "r") as f:
            qs.append(f["q"][a : a + share])
            xs.append(f["x"][a : a + share])
        left -= share
    if not qs:
        return np.zeros((0, manifest.nq), np.float32), np.zeros((0, 9), np.float32)
    return np.concatenate(qs), np.concatenate(xs)


def iter_blocks(
    manifest: Manifest,
    split: str,
    block_rows: int = 1 << 16,
    shard_ids: list[int] | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Stream contiguous (q, x) blocks of a split, shard after shard, without loading
    everything: each yielded pair is at most ``block_rows`` rows."""
    import h5py

    for e in manifest.shards:
        if shard_ids is not None and e.index not in shard_ids:
            continue
        a, b = e.rows(split)
        with h5py.File(manifest.directory / e.file, "r") as f:
            q, x = f["q"], f["x"]
            for s in range(a, b, block_rows):
                t = min(b, s + block_rows)
                yield q[s:t], x[s:t]


def iter_batches(
    manifest: Manifest,
    split: str,
    batch_size: int,
    rng: np.random.Generator,
    buffer_rows: int = 1 << 20,
    block_rows: int = 1 << 16,
    shard_ids: list[int] | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Shuffled minibatches of a split: shards are visited in random order, blocks are
    pooled into a buffer of about ``buffer_rows`` rows which is shuffled and cut into
    batches (the last, smaller batch of an epoch is dropped). Memory: O(buffer_rows)."""
    ids = [e.index for e in manifest.shards if shard_ids is None or e.index in shard_ids]
    order = list(rng.permutation(ids))
    bq: list[np.ndarray] = []
    bx: list[np.ndarray] = []
    held = 0

    def drain(final: bool) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        nonlocal bq, bx, held
        q, x = np.concatenate(bq), np.concatenate(bx)
        perm = rng.permutation(len(q))
        q, x = q[perm], x[perm]
        n_full = len(q) // batch_size
        for k in range(n_full):
            yield q[k * batch_size : (k + 1) * batch_size], x[k * batch_size : (k + 1) * batch_size]
        rest = slice(n_full * batch_size, None)
        bq, bx = ([q[rest]], [x[rest]]) if not final else ([], [])
        held = len(q) - n_full * batch_size if not final else 0

    for sid in order:
        for q, x in iter_blocks(manifest, split, block_rows, [int(sid)]):
            bq.append(q)
            bx.append(x)
            held += len(q)
            if held >= buffer_rows:
                yield from drain(final=False)
    if held:
        yield from drain(final=True)
