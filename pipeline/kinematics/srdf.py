"""Disabled collision pairs for a robot without an SRDF, found as MoveIt's setup assistant
finds them, and written as an SRDF the user can read and edit.

A pair of links is disabled when it is

- **adjacent**: a joint connects them (links without geometry contracted,
  :func:`pipeline.kinematics.urdf.adjacent_links`);
- **default**: in collision at the reference configuration;
- **always**: in collision in at least :data:`ALWAYS` of :data:`SAMPLES` configurations
  drawn uniformly inside the limits;
- **never**: in collision in none of them.

The reference pose is checked on the exact meshes, the samples on their convex hulls
(babble's checks; 10-20x faster on detailed meshes). A hull contains its mesh, so a pair
never in collision on hulls never is on meshes. Disabling the "never" pairs made TIAGo's
checks 2.7x faster and Kinova's 1.5x, and missed none of the collisions in 20,000 fresh
configurations (``benchmarks/srdf_pairs.py``); the file names them, so a user can delete
any line.
"""

from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.data.jsonio import write_text
from pipeline.errors import PipelineError
from pipeline.kinematics.collision import hulls_in_place

SAMPLES = 10_000  # configurations drawn (MoveIt's assistant's default)
ALWAYS = 0.95  # a pair in collision in this share of the samples is disabled (MoveIt's rule)
SEED = 0
VERSION = 1  # of the rules above: part of the cache key

Pair = tuple[str, str]


@dataclass(frozen=True)
class DisabledPairs:
    """Link pairs (sorted by name) by reason, and the pairs checked after them."""

    adjacent: tuple[Pair, ...]
    default: tuple[Pair, ...]
    always: tuple[Pair, ...]
    never: tuple[Pair, ...]
    checked: int  # link pairs left enabled
    samples: int

    @property
    def disabled(self) -> tuple[Pair, ...]:
        return self.adjacent + self.default + self.always + self.never

    def summary(self) -> str:
        return (
            f"{len(self.disabled)} pairs disabled ({len(self.adjacent)} adjacent, "
            f"{len(self.default)} in collision at the reference pose, {len(self.always)} in "
            f">= {ALWAYS:.0%} and {len(self.never)} in none of {self.samples:,} samples), "
            f"{self.checked} checked"
        )


def link_pairs(model, geom) -> dict[Pair, list[int]]:
    """The pinocchio GeometryModel's collision pairs grouped by link pair: link pair ->
    indices into ``geom.collisionPairs``. Pairs within one link are left out."""
    link = [model.frames[o.parentFrame].name for o in geom.geometryObjects]
    out: dict[Pair, list[int]] = {}
    for k, cp in enumerate(geom.collisionPairs):
        a, b = link[cp.first], link[cp.second]
        if a != b:
            out.setdefault(tuple(sorted((a, b))), []).append(k)
    return out


def _colliding(model, geom, q: np.ndarray) -> np.ndarray:
    """q (N,nq) -> bool (N, n_pairs): every collision pair's state in each configuration."""
    import pinocchio as pin

    data, gdata = model.createData(), pin.GeometryData(geom)
    out = np.zeros((len(q), len(geom.collisionPairs)), dtype=bool)
    for i, qi in enumerate(q):
        pin.computeCollisions(model, data, geom, gdata, qi, False)
        out[i] = [r.isCollision() for r in gdata.collisionResults]
    return out


def compute(model, geom, adjacent: set[Pair], reference_q, lower, upper, samples=SAMPLES):
    """The disabled pairs of a reduced pinocchio ``model`` with every pair of ``geom``
    enabled. ``reference_q``, ``lower``, ``upper`` (nq,) rad or m."""
    pairs = link_pairs(model, geom)
    adj = tuple(sorted(p for p in pairs if p in adjacent))
    rest = [p for p in pairs if p not in adjacent]
    at_ref = _colliding(model, geom, np.asarray(reference_q)[None])[0]
    default = tuple(sorted(p for p in rest if at_ref[pairs[p]].any()))
    hulls = geom.copy()
    hulls_in_place(hulls)
    q = np.random.default_rng(SEED).uniform(lower, upper, size=(samples, len(lower)))
    hits = _colliding(model, hulls, q)
    rate = {p: hits[:, pairs[p]].any(axis=1).mean() for p in rest if p not in default}
    always = tuple(sorted(p for p, r in rate.items() if r >= ALWAYS))
    never = tuple(sorted(p for p, r in rate.items() if r == 0))
    return DisabledPairs(adj, default, always, never, len(rate) - len(always) - len(never), samples)


def srdf_text(robot_name: str, pairs: DisabledPairs, source: str) -> str:
    """An SRDF that disables ``pairs.disabled``, each with its reason (MoveIt's: Adjacent,
    Default, Always, Never)."""
    rows = [
        '<?xml version="1.0"?>',
        f"<!-- Computed by `pipeline` from {source}: {pairs.summary()}. -->",
        "<!-- Edit it (delete a line to check that pair again), then set robot.srdf to it. -->",
        f'<robot name="{robot_name}">',
    ]
    groups = zip(
        ("Adjacent", "Default", "Always", "Never"),
        (pairs.adjacent, pairs.default, pairs.always, pairs.never),
        strict=True,
    )
    for reason, group in groups:
        rows += [
            f'  <disable_collisions link1="{a}" link2="{b}" reason="{reason}"/>' for a, b in group
        ]
    rows.append("</robot>")
    return "\n".join(rows) + "\n"


def cache_dir() -> Path:
    """``$PIPELINE_CACHE_DIR``, else the user's cache (``$XDG_CACHE_HOME/pipeline/robots``,
    ``~/.cache/pipeline/robots``): one place whatever the working directory, so the stages,
    their worker processes and a loaded model compute the pairs once. babble writes a copy
    beside its shards (``robot.srdf``)."""
    env = os.environ.get("PIPELINE_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(xdg) / "pipeline" / "robots"


def cache_key(urdf_xml: str, locked: dict[str, float]) -> str:
    h = hashlib.sha256(urdf_xml.encode())
    h.update(repr((sorted(locked.items()), VERSION, SAMPLES, ALWAYS, SEED)).encode())
    return h.hexdigest()[:16]


def cached_srdf(name: str, key: str, make, why: str = "has no SRDF") -> str:
    """The computed SRDF of robot ``name`` with cache ``key``: read from the cache, else
    ``make()`` -> (text, DisabledPairs), written atomically and named on stderr with
    ``why`` it was computed."""
    path = cache_dir() / f"{name}-{key}.srdf"
    if path.is_file():
        return path.read_text()
    text, pairs = make()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, text)
        where = f"cached in {path}"
    except (OSError, PipelineError) as e:  # a read-only home: computed again next time
        where = f"not cached ({e})"
    print(
        f"robot {name!r} {why}: computed its disabled collision pairs, {pairs.summary()}; "
        f"{where} (read or edit it, and set robot.srdf to use it)",
        file=sys.stderr,
    )
    return text
