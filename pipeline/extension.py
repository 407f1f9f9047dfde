"""The package's compiled extensions (built by ``pip install`` from the C files beside
them): imported with one clear line when missing, refused when older than their source."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

from pipeline.errors import PipelineError


def load_extension(importer: Callable[[], ModuleType], source: Path) -> ModuleType:
    """The module ``importer()`` imports (the caller's own ``from pipeline.x import _ext``,
    so the import stays visible to tests/test_dag_deps.py), compiled from ``source``.

    Raises PipelineError when it was never built, or when it is older than ``source`` (an
    editable checkout whose C file changed since the last ``pip install -e .``: the old
    build would run silently).
    """
    try:
        module = importer()
    except ImportError as err:
        raise PipelineError(
            f"the extension compiled from {source.name} is not built: install the package "
            f"(`pip install -e .`, which needs a C compiler) ({err})"
        ) from None
    built = Path(module.__file__)
    if source.exists() and source.stat().st_mtime > built.stat().st_mtime:
        raise PipelineError(
            f"{built.name} is older than {source.name}: rebuild it (`pip install -e .`)"
        )
    return module
