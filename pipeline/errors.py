"""User-facing errors. Each is a ``ValueError`` so API callers can catch one type;
the CLI prints its message as one line and exits non-zero (no traceback)."""


class PipelineError(ValueError):
    """A user mistake or an unusable input: the message is one clear line."""


class ConfigError(PipelineError):
    """The composed configuration or a command-line option is invalid."""


class DataError(PipelineError):
    """A shard, manifest, validation file or run directory is missing or malformed."""
