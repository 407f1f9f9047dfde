"""A child process that must not outlive its parent (pool workers, torchrun's ranks)."""

from __future__ import annotations


def die_with_parent() -> None:
    """Linux: the kernel sends this process SIGKILL when its parent dies, even by kill -9
    (which runs no cleanup of ours): pool workers (the pool's resource tracker then sees
    its pipe close and exits too) and torchrun's ranks. A parent already gone before this
    call ends the process at once. Elsewhere a no-op."""
    import ctypes
    import os
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died between the start and the prctl
        os._exit(1)
