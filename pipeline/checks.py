"""The checks a config section runs in ``__post_init__``, and the limits they hold.

Every request is checked against these before any work: a count beyond a limit is a typo,
not a plan. Torch-free, so the config (:mod:`pipeline.config`) and the model specs
(:mod:`pipeline.models.specs`) both import it cheaply.
"""

from __future__ import annotations

import math
from typing import Any

from pipeline.errors import ConfigError

MAX_SAMPLES = 10**12  # babble / label counts beyond this are a typo (1e12 x 64 B = 64 TB)
MAX_BLOCK = 10**7  # configurations held in memory per sampling step (10^7 x 7 x 8 B = 560 MB)
MAX_SEED = 2**63 - 1
MAX_IK_STARTS = 1e10  # multi-start IK restarts one request may ask for (poses x restarts)
MAX_QUERIES = 2e8  # feasibility queries one place-base or reach-map scan may ask for
MAX_SOLVES = 1e6  # solve() calls one place-base certification may ask for
MAX_WIDTH, MAX_LAYERS = 8192, 64  # network sizes: beyond these a spec is refused before allocation


def require(ok: bool, message: str) -> None:
    """A :class:`ConfigError` with ``message`` unless ``ok``."""
    if not ok:
        raise ConfigError(message)


def check_seed(name: str, value: int) -> None:
    """A seed is an integer in [0, 2^63)."""
    require(0 <= value <= MAX_SEED, f"{name} must be an integer in [0, 2^63), got {value}")


def within_limits(section: str, cfg: Any, **limits: int) -> None:
    """Network sizes beyond these are refused before anything is allocated (a crafted
    ``model.pt`` included: its specs are these same dataclasses)."""
    for k, limit in limits.items():
        require(
            getattr(cfg, k) <= limit, f"{section}.{k} {getattr(cfg, k)} exceeds the limit {limit}"
        )


def require_product(factors: dict[str, float], limit: float, advice: str) -> None:
    """One :class:`ConfigError` naming the product, its value and ``limit`` when the
    request's cost (the product of ``factors``: name -> count) exceeds it; checked before
    any work, since each factor may be in bounds while their product is not."""
    total = math.prod(float(v) for v in factors.values())
    if total > limit:
        names = " x ".join(f"{k} {v:,.0f}" for k, v in factors.items())
        raise ConfigError(f"{names} = {total:.3g} exceeds the limit {limit:.0e} ({advice})")


def big(n: int) -> str:
    """A count for a message: ``1.23e+08``, or its digit count where a float overflows."""
    try:
        return f"{n:.3g}"
    except OverflowError:
        return f"a {len(str(abs(n)))}-digit number"
