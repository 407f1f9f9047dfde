"""Output directories that appear under their final name only when complete.

A stage builds ``<final>.incomplete/`` and :func:`publish` swaps it in at the end, so a
failed or killed run never leaves a half-written directory (nor an empty one) that a
later stage would trust, and the previous complete output survives until then.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

STAGING_SUFFIX = ".incomplete"


def staging_dir(final: Path) -> Path:
    """``<final>.incomplete`` beside ``final``; inside it (``<final>/.incomplete``) when
    ``final`` is a mount point (a volume mounted as the output), so that the stage lies on
    the output's own filesystem and publishing is a rename there."""
    final = Path(final)
    if final.is_dir() and os.path.ismount(final):
        return final / STAGING_SUFFIX
    return final.with_name(final.name + STAGING_SUFFIX)


def require_writable(path: Path, name: Path | None = None) -> None:
    """Fail before any work when ``path`` (or, while it does not exist, its nearest existing
    parent) cannot take a new file: one :class:`PipelineError` naming it (or ``name``) and
    the cause."""
    from pipeline.errors import PipelineError, io_reason

    where = Path(path)
    while not where.exists() and where != where.parent:
        where = where.parent
    probe = where / f".pipeline-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise PipelineError(
            f"{name or path}: cannot write the output there ({io_reason(e)})"
        ) from None


def fresh_staging(final: Path) -> Path:
    """An empty staging directory for ``final`` (a stale one from a killed run is removed);
    a read-only or full parent is one :class:`PipelineError` naming it."""
    from pipeline.errors import PipelineError, io_reason

    stage = staging_dir(final)
    shutil.rmtree(stage, ignore_errors=True)
    try:
        stage.mkdir(parents=True)
    except OSError as e:
        raise PipelineError(f"{final}: cannot write the output there ({io_reason(e)})") from None
    try:
        require_writable(stage, name=final)
    except PipelineError:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return stage


def publish(stage: Path, final: Path) -> None:
    """Replace ``final`` by the finished ``stage``: two renames, then the old copy is
    deleted."""
    stage, final = Path(stage), Path(final)
    if stage.parent == final:  # final is a mount point (see staging_dir): replace its entries
        for p in final.iterdir():
            if p != stage:
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        for p in stage.iterdir():
            os.replace(p, final / p.name)
        stage.rmdir()
        return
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


@contextlib.contextmanager
def output_lock(target: Path, what: str, lock: Path | None = None, make_parent: bool = True):
    """Hold an exclusive lock on ``lock`` (default ``<target>.lock``, beside the output, so
    it exists before the output does and survives its replacement) for the block: a second
    writer of the same output fails at once with one line, before it deletes or writes
    anything. ``make_parent=False``: a lock whose folder does not exist (a run that was
    never trained) is not taken, and nothing is created; the stage then fails on its
    missing input."""
    import fcntl

    from pipeline.errors import PipelineError

    target = Path(target)
    lock = Path(lock) if lock is not None else target.with_name(target.name + ".lock")
    if not make_parent and not lock.parent.is_dir():
        yield
        return
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fh = open(lock, "a+")  # noqa: SIM115 (held for the block's duration)
    except OSError as e:
        raise PipelineError(f"{target}: cannot create its lock file ({e.strerror})") from None
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise PipelineError(
                f"another {what} is writing {target} (wait for it to finish)"
            ) from None
        yield
    finally:
        fh.close()


def publish_owned(stage: Path, final: Path, owned: tuple[str, ...]) -> None:
    """Move everything in ``stage`` into ``final`` and delete the entries named in ``owned``
    that the new output lacks (what this tool wrote there before); any other file in
    ``final`` (a user's notes, data) is left alone. ``final`` absent: one rename."""
    stage, final = Path(stage), Path(final)
    if not final.exists():
        os.replace(stage, final)
        return
    new = {p.name for p in stage.iterdir()}
    for name in owned:
        old = final / name
        if name not in new and (old.is_file() or old.is_symlink()):
            old.unlink()
        elif name not in new and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    for p in sorted(stage.iterdir(), key=lambda p: p.name == RUN_MARKER):  # the marker last
        dest = final / p.name
        if dest.is_dir() and not dest.is_symlink():
            shutil.rmtree(dest)
        os.replace(p, dest)
    stage.rmdir()


RUN_MARKER = ".pipeline-run.json"  # marks a directory as a training run of this tool
MODEL = "model.pt"  # a run's trained model (pipeline/models/checkpoint.py reads and writes it)
SUMMARY = "summary.json"  # a run's headline (stage summary), beside the stages' outputs


def require_model(run_dir: Path) -> Path:
    """``run_dir`` when it holds a trained model; else one line, before a stage that reads
    the model takes a lock there or writes anything (a folder of the user's files stays
    as it was)."""
    from pipeline.errors import DataError

    run_dir = Path(run_dir)
    if not (run_dir / MODEL).is_file():
        raise DataError(f"--run {run_dir}: no {MODEL} (train a model with `pipeline train` first)")
    return run_dir
