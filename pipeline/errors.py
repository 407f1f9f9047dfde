"""User-facing errors. Each is a ``ValueError`` so API callers can catch one type;
the CLI prints its message as one line and exits non-zero (no traceback)."""


class PipelineError(ValueError):
    """A user mistake or an unusable input: the message is one clear line."""


class ConfigError(PipelineError):
    """The composed configuration or a command-line option is invalid."""


class DataError(PipelineError):
    """A shard, manifest, validation file or run directory is missing or malformed."""


def one_line(e: BaseException, limit: int = 200, default: str | None = None) -> str:
    """The first line of an exception's message (HDF5, pinocchio and torch write several),
    cut to ``limit`` characters; ``default`` (else the exception's type name) when empty."""
    lines = str(e).strip().splitlines()
    if not lines:
        return type(e).__name__ if default is None else default
    return lines[0][:limit]


def io_reason(e: BaseException) -> str:
    """One line for an I/O failure: a full disk is named as such (h5py reports it as a
    RuntimeError with ``errno = 28`` inside its text), else strerror and errno name."""
    import errno

    text = str(e)
    if getattr(e, "errno", None) == errno.ENOSPC or "errno = 28" in text or "No space left" in text:
        return "No space left on device (ENOSPC)"
    code = errno.errorcode.get(getattr(e, "errno", None) or 0, "")
    reason = getattr(e, "strerror", None) or one_line(e)
    return f"{reason} ({code})" if code else reason
