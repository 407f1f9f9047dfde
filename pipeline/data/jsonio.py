"""Strict JSON out: NaN and infinities become ``null`` (``JSON.parse`` and other strict
readers reject bare ``NaN``), and the file appears under its final name only when complete.
JSON in: :func:`read_json`, bounded in size and depth, every failure one line."""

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


MAX_JSON_BYTES = 64 << 20  # a report or curves file of ours is well under 1 MiB


def read_json(path: Path, kind: type = dict, limit: int = MAX_JSON_BYTES) -> Any:
    """The JSON document at ``path``, which must be a ``kind`` (dict or list); anything else,
    a file over ``limit`` bytes, text that is not JSON or nests too deeply for the parser, is
    one :class:`~pipeline.errors.DataError` naming the file."""
    from pipeline.errors import DataError, io_reason, one_line

    path = Path(path)
    try:
        size = path.stat().st_size
        if size > limit:
            raise DataError(f"{path}: {size:,} bytes, over the limit {limit:,} for a JSON file")
        doc = json.loads(path.read_bytes())
    except DataError:
        raise
    except OSError as e:
        raise DataError(f"{path}: cannot read ({io_reason(e)})") from None
    except RecursionError:
        raise DataError(f"{path}: not usable JSON (nested too deeply)") from None
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError
        raise DataError(f"{path}: not readable JSON ({one_line(e)})") from None
    if not isinstance(doc, kind):
        want = "object" if kind is dict else "array"
        raise DataError(f"{path}: expected a JSON {want}, got {type(doc).__name__}")
    return doc
