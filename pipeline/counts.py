"""Counts as people write them on a command line: ``1e8``, ``100000000``, ``1_000_000``.

The CLI's count options (``babble --n 1e8``) parse with :func:`parse_count`; a count in
YAML or a Hydra override is an integer (``100_000_000``), checked by OmegaConf.
"""

from __future__ import annotations

import re
from typing import Any

from pipeline.errors import ConfigError

_COUNT = re.compile(r"^[+-]?(\d[\d_]*)(\.\d*)?([eE][+-]?\d+)?$")
MAX_COUNT_DIGITS = 30  # counts up to 1e30: far beyond any stage's limit, checked there


def parse_count(text: Any, what: str = "--n") -> int:
    """Parse an integer count written as ``1e8``, ``100000000``, ``1_000_000`` or ``2.5e6``.

    Raises :class:`ConfigError` for anything that is not an integer value (``1e8.5``,
    ``abc``, ``1.5``). Sign is kept; callers check positivity.
    """
    if isinstance(text, bool):
        raise ConfigError(f"{what}: expected an integer, got {text!r}")
    if isinstance(text, int):
        return text
    if isinstance(text, float):
        if text.is_integer():
            return int(text)
        raise ConfigError(f"{what}: {text!r} is not an integer")
    s = str(text).strip()
    m = _COUNT.match(s)
    if not m or "__" in s or s.endswith("_"):
        raise ConfigError(
            f"{what}: {text!r} is not an integer (examples: 1e8, 100000000, 1_000_000)"
        )
    sign = -1 if s.startswith("-") else 1
    digits, frac, exp = m.group(1).replace("_", ""), (m.group(2) or ".")[1:], m.group(3)
    e = int(exp[1:]) if exp else 0
    mantissa = int(digits + frac)
    e -= len(frac)
    if len(digits.lstrip("0")) + e > MAX_COUNT_DIGITS + 1:  # before computing 10**e (1e99999999)
        raise ConfigError(
            f"{what}: {text!r} is beyond any count this tool handles (limit 1e{MAX_COUNT_DIGITS})"
        )
    if e >= 0:
        return sign * mantissa * 10**e
    q, r = divmod(mantissa, 10**-e)
    if r:
        raise ConfigError(f"{what}: {text!r} is not an integer")
    return sign * q
