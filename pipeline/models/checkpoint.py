"""``model.pt`` and ``checkpoint.pt``: the one place that writes and reads them.

Both are written atomically (temporary name, fsync, rename) and read with
``torch.load(weights_only=True)``: tensors, numbers, strings, lists and dicts only, so a
crafted file cannot run code (a pickle of anything else is refused with one line).

``model.pt`` (``MODEL_FORMAT`` 2) holds: ``format_version``, ``spec`` (the
:class:`~pipeline.models.nets.NetSpec` as a dict), ``state_dict``, ``rho_x``, ``rho_c``,
``latent_dim``, ``robot``, ``ee_frame``, ``joint_names``, ``config`` (the resolved run
config) and, in files written before training was split into stages, ``feasibility`` and
``flow``. Version 1 files (no feasibility head) still load.

The classifier and the flow are trained by stages of their own (``train-feasibility``,
``train-flow``) and saved beside ``model.pt`` as ``feasibility.pt`` and ``flow.pt``
(:data:`PARTS`): ``{"format_version", "kind", "robot", "joint_names", "blob"}``, ``blob``
None when the config disables that model. :func:`load_run_model` assembles the three.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from pipeline.errors import DataError, PipelineError, io_reason, one_line

CHECKPOINT = "checkpoint.pt"
MODEL_FORMAT = 2
READABLE_FORMATS = (1, 2)
PARTS = {"feasibility": "feasibility.pt", "flow": "flow.pt"}  # model kind -> file beside model.pt
PART_FORMAT = 1
_MODEL_KEYS = (
    "spec",
    "state_dict",
    "rho_x",
    "rho_c",
    "latent_dim",
    "robot",
    "joint_names",
    "config",
)


def atomic_save(obj: Any, path: Path) -> None:
    """``torch.save`` to a temporary name in the same folder, fsync, then rename."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        torch.save(obj, tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except (OSError, RuntimeError) as e:  # torch reports a full disk as a RuntimeError
        tmp.unlink(missing_ok=True)
        raise PipelineError(f"{path}: cannot save ({_save_failure(e, path)})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _save_failure(e: BaseException, path: Path) -> str:
    """Why a save failed, in words: torch's zip writer says 'unexpected pos' or 'iostream
    error' for a full disk, so the free space decides."""
    import shutil

    if isinstance(e, OSError):
        return io_reason(e)
    if shutil.disk_usage(path.parent).free < (1 << 20):
        return "No space left on device (ENOSPC)"
    return one_line(e)


def safe_load(path: Path, what: str) -> dict:
    """``torch.load(path, weights_only=True)`` as a dict; anything unreadable, truncated or
    holding arbitrary Python objects raises :class:`DataError` with one line."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no {what}")
    if not zipfile.is_zipfile(path):  # torch.save's format; garbage or truncated otherwise
        raise DataError(f"{path}: not a readable {what} (truncated or not written by torch.save)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise DataError(
            f"{path}: refused: the file holds Python objects other than tensors and plain data "
            "(not written by this tool, or tampered with)"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, AttributeError) as e:
        raise DataError(f"{path}: not a readable {what} ({one_line(e)})") from None
    if not isinstance(blob, dict):
        raise DataError(f"{path}: not a {what} (expected a mapping, got {type(blob).__name__})")
    return blob


def save_model(path: Path, blob: dict) -> None:
    """Write ``model.pt`` (adds ``format_version``)."""
    atomic_save({"format_version": MODEL_FORMAT, **blob}, path)


def load_model(path: Path) -> dict:
    """Read and check ``model.pt``: a known ``format_version`` and every required key."""
    blob = safe_load(path, "model checkpoint (model.pt)")
    version = blob.get("format_version")
    if version not in READABLE_FORMATS:
        raise DataError(
            f"{path}: model format_version {version!r} is not one of {READABLE_FORMATS}"
        )
    missing = [k for k in _MODEL_KEYS if k not in blob]
    if missing:
        raise DataError(f"{path}: model checkpoint lacks {', '.join(missing)}")
    bad = _non_finite(blob)
    if bad is not None:
        raise DataError(f"{path}: weights {bad} hold NaN or inf (the training diverged; retrain)")
    return _complete_specs(blob)


def _complete_specs(blob: dict) -> dict:
    """A classifier's or flow's spec in a file written before the specs were the config
    sections held the architecture only: the rest comes from the run config it stores."""
    train = (blob.get("config") or {}).get("train") or {}
    for kind in PARTS:
        part = blob.get(kind)
        if (
            isinstance(part, dict)
            and isinstance(part.get("spec"), dict)
            and isinstance(train.get(kind), dict)
        ):
            blob[kind] = {**part, "spec": {**train[kind], **part["spec"]}}
    return blob


def _non_finite(tree, name: str = "") -> str | None:
    """The dotted name of the first floating tensor under ``tree`` (nested dicts and lists)
    holding a NaN or inf, else None."""
    if isinstance(tree, torch.Tensor):
        return (
            name or "?"
            if tree.is_floating_point() and not bool(torch.isfinite(tree).all())
            else None
        )
    items = (
        tree.items()
        if isinstance(tree, dict)
        else enumerate(tree)
        if isinstance(tree, list | tuple)
        else ()
    )
    for k, v in items:
        bad = _non_finite(v, f"{name}.{k}" if name else str(k))
        if bad is not None:
            return bad
    return None


def save_checkpoint(path: Path, state: dict) -> None:
    """Write the training checkpoint (``--resume``)."""
    atomic_save({"format_version": MODEL_FORMAT, **state}, path)


def load_checkpoint(path: Path, spec: dict) -> dict:
    """Read the training checkpoint and check it was made with the same networks as
    ``spec`` (NetSpec dict); a changed ``train.nets.*`` is one clear line."""
    ck = safe_load(path, "training checkpoint (checkpoint.pt)")
    for k in ("spec", "state_dict", "opt_fi", "opt_d", "step", "epoch", "history"):
        if k not in ck:
            raise DataError(f"{path}: training checkpoint lacks '{k}' (start without --resume)")
    old = ck["spec"]
    diff = [
        f"{k}: checkpoint {old.get(k)!r}, config {v!r}" for k, v in spec.items() if old.get(k) != v
    ]
    if diff:
        raise DataError(
            f"{path}: --resume with different networks ({'; '.join(diff)}); train a new run instead"
        )
    return ck


def save_part(path: Path, kind: str, blob: dict | None, robot: str, joint_names: list[str]) -> None:
    """One separately trained model (``kind`` in :data:`PARTS`), atomically; ``blob`` None:
    the config disables it (the file still exists, so a DAG stage always has its output)."""
    atomic_save(
        {
            "format_version": PART_FORMAT,
            "kind": kind,
            "robot": robot,
            "joint_names": list(joint_names),
            "blob": blob,
        },
        path,
    )


def load_part(path: Path, kind: str, robot: str, joint_names: list[str]) -> dict | None:
    """The blob of a part file (None: disabled), checked: format, kind, robot and joints."""
    part = safe_load(path, f"{kind} model ({path.name})")
    if part.get("format_version") != PART_FORMAT or part.get("kind") != kind:
        raise DataError(f"{path}: not a {kind} model of format {PART_FORMAT}")
    if str(part.get("robot")) != robot or list(part.get("joint_names") or []) != list(joint_names):
        raise DataError(
            f"{path}: trained for robot {part.get('robot')!r}, model.pt is for {robot!r}"
        )
    blob = part.get("blob")
    bad = None if blob is None else _non_finite(blob)
    if bad is not None:
        raise DataError(f"{path}: weights {bad} hold NaN or inf (the training diverged; retrain)")
    return blob


def load_run_model(path: Path) -> dict:
    """``model.pt`` (:func:`load_model`) with the parts beside it (:data:`PARTS`) merged in:
    a part file, where present, is the model of that kind; a ``model.pt`` written before the
    split carries its own."""
    blob = load_model(path)
    for kind, name in PARTS.items():
        part = Path(path).with_name(name)
        if part.is_file():
            blob[kind] = load_part(part, kind, str(blob["robot"]), list(blob["joint_names"]))
    return blob
