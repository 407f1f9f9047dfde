"""Output directories that appear under their final name only when complete.

A stage builds ``<final>.incomplete/`` and :func:`publish` swaps it in at the end, so a
failed or killed run never leaves a half-written directory (nor an empty one) that a
later stage would trust, and the previous complete output survives until then.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

STAGING_SUFFIX = ".incomplete"


def staging_dir(final: Path) -> Path:
    """``<final>.incomplete`` beside ``final``."""
    final = Path(final)
    return final.with_name(final.name + STAGING_SUFFIX)


def fresh_staging(final: Path) -> Path:
    """An empty staging directory for ``final`` (a stale one from a killed run is removed)."""
    stage = staging_dir(final)
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    return stage


def publish(stage: Path, final: Path) -> None:
    """Replace ``final`` by the finished ``stage``: two renames, then the old copy is
    deleted."""
    stage, final = Path(stage), Path(final)
    old = final.with_name(f"{final.name}.old-{os.getpid()}")
    if final.exists():
        os.replace(final, old)
    os.replace(stage, final)
    shutil.rmtree(old, ignore_errors=True)


class staged:  # noqa: N801 (used as a context manager, like open)
    """``with staged(final) as stage:`` write into ``stage``; it is published as ``final``
    when the block succeeds and removed when it raises."""

    def __init__(self, final: Path):
        self.final = Path(final)

    def __enter__(self) -> Path:
        self.stage = fresh_staging(self.final)
        return self.stage

    def __exit__(self, et, e, tb) -> None:
        if et is None:
            publish(self.stage, self.final)
        else:
            shutil.rmtree(self.stage, ignore_errors=True)


def require_free_space(directory: Path, need_bytes: int, what: str) -> None:
    """Fail before any work when ``directory``'s filesystem has less than ``need_bytes``
    free (HDF5 can crash the process when a write hits a full disk)."""
    import shutil as sh_

    from pipeline.errors import PipelineError

    free = sh_.disk_usage(Path(directory)).free
    if need_bytes > free:
        raise PipelineError(
            f"{what} needs about {need_bytes / 2**20:,.1f} MiB but {directory} has "
            f"{free / 2**20:,.1f} MiB free"
        )
