"""Labelled pose sets (validation sets and training labels): one reader, one writer,
one set of checks, used by every stage that touches them.

File format (HDF5; see ``docs/data-contract.md``): ``x`` (m, 9) float32 poses, ``label``
(m,) uint8 with 1 = kinematically feasible, 0 = not; ``q`` (m, nq) float32, a verified
solution where label is 1 and NaN elsewhere; attrs describe how the labels were made
(region, restarts, max_iters, pos_tol, rot_tol, seed, feasible_ratio, robot, ...).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.shards import check_stored
from pipeline.errors import DataError, PipelineError, io_reason

FORMAT_VERSION = 1


def check_writable(out: Path) -> None:
    """Fail before any work when ``out`` cannot be written: a directory, an uncreatable or
    read-only parent. Raises :class:`PipelineError` with one line."""
    out = Path(out)
    if str(out) in ("", "."):
        raise PipelineError("--out: an output file path is required")
    if out.is_dir():
        raise PipelineError(f"--out {out}: is a directory, expected a file path")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PipelineError(f"--out {out}: cannot create its directory ({e.strerror})") from None
    probe = out.with_name(f".{out.name}.probe-{os.getpid()}")
    try:
        probe.write_bytes(b"")
    except OSError as e:
        raise PipelineError(f"--out {out}: cannot write there ({io_reason(e)})") from None
    probe.unlink(missing_ok=True)


def write_labelled(
    out: Path, x: np.ndarray, label: np.ndarray, q: np.ndarray, attrs: dict[str, Any]
) -> None:
    """Write a labelled set atomically (temporary name, fsync, rename). A failure (disk
    full, ...) removes the temporary file and raises :class:`PipelineError`."""
    import h5py

    out = Path(out)
    tmp = out.with_name(f"{out.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("x", data=np.asarray(x, np.float32))
            f.create_dataset("label", data=np.asarray(label, np.uint8))
            f.create_dataset("q", data=np.asarray(q, np.float32))
            for k, v in attrs.items():
                f.attrs[k] = v
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, out)
    except (OSError, RuntimeError) as e:
        tmp.unlink(missing_ok=True)
        raise PipelineError(f"cannot write {out}: {io_reason(e)}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_labelled(path: Path, nq: int | None = None, robot: str | None = None) -> dict:
    """Read and check a labelled set: returns {"x" (m,9) float64, "label" (m,) uint8,
    "q" (m,nq) or None, "attrs" dict}.

    Refused with one line (:class:`DataError`): a missing or unreadable file, missing or
    mis-shaped datasets, zero rows, labels other than 0/1, NaN/inf poses, rotation columns
    that are not orthonormal, a ``robot`` attr that differs from ``robot``.
    """
    import h5py

    from pipeline.kinematics.pose import validate_poses

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: labelled pose file not found")
    try:
        with h5py.File(path, "r") as f:
            for k in ("x", "label"):
                if not isinstance(f.get(k), h5py.Dataset):
                    raise DataError(f"{path}: dataset '{k}' missing (not a validation file)")
            has_q = isinstance(f.get("q"), h5py.Dataset)
            for k in ("x", "label", "q") if has_q else ("x", "label"):
                check_stored(f[k], path)  # a header claiming 1e10 poses: refused, not allocated
            x, label = f["x"][()], f["label"][()]
            q = f["q"][()] if has_q else None
            attrs = {k: v for k, v in f.attrs.items()}
    except OSError as e:
        raise DataError(f"{path}: unreadable HDF5 ({e})") from None
    if x.ndim != 2 or x.shape[1] != 9 or x.dtype.kind not in "fiu":
        raise DataError(f"{path}: x has shape {x.shape} ({x.dtype}), expected (m, 9) numbers")
    if len(x) == 0:
        raise DataError(f"{path}: holds no poses")
    if label.shape != (x.shape[0],) or label.dtype.kind not in "iub":
        raise DataError(f"{path}: label has shape {label.shape}, expected ({x.shape[0]},) integers")
    bad = ~np.isin(label, (0, 1))
    if bad.any():
        raise DataError(
            f"{path}: labels must be 0 or 1; {int(bad.sum())} are not (first {label[bad][0]!r})"
        )
    if q is not None and nq is not None and q.shape != (x.shape[0], nq):
        raise DataError(f"{path}: q has shape {q.shape}, expected ({x.shape[0]}, {nq})")
    try:
        x = validate_poses(x.astype(np.float64), tol=1e-3, name=str(path))
    except PipelineError as e:
        raise DataError(str(e)) from None
    have = attrs.get("robot")
    if robot is not None and have is not None and str(have) != robot:
        raise DataError(f"{path}: poses are labelled for robot {str(have)!r}, not {robot!r}")
    return {"x": x, "label": label.astype(np.uint8), "q": q, "attrs": attrs}
