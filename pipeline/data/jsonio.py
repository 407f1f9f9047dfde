"""Strict JSON out: NaN and infinities become ``null`` (``JSON.parse`` and other strict
readers reject bare ``NaN``), and the file appears under its final name only when complete."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any


def strict(obj: Any) -> Any:
    """A copy of ``obj`` (dicts, lists, tuples, numbers, numpy scalars) with every
    non-finite float replaced by ``None``."""
    if isinstance(obj, dict):
        return {str(k): strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, str | bytes):  # numpy scalar / 0-d array
        try:
            obj = obj.item()
        except (ValueError, AttributeError):
            return strict(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, indent: int | None = 1) -> str:
    """Strict JSON text of ``obj`` (see :func:`strict`)."""
    return json.dumps(strict(obj), indent=indent, allow_nan=False)


def write_json(path: Path, obj: Any, indent: int | None = 1) -> None:
    """Write strict JSON atomically: a temporary name in the same folder, then rename."""
    write_text(path, dumps(obj, indent))


def write_text(path: Path, text: str) -> None:
    """Write ``text`` atomically (a temporary name in the same folder, then rename); a full
    or read-only disk is one :class:`PipelineError` naming the file."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as e:
        from pipeline.errors import PipelineError, io_reason

        tmp.unlink(missing_ok=True)
        raise PipelineError(f"{path}: cannot write ({io_reason(e)})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
