"""Typed configuration: the composed Hydra config validated into frozen dataclasses.

Config flows one way: ``conf/`` -> Hydra compose (in :mod:`pipeline.cli`) -> :func:`validate`
-> a :class:`Config` -> a stage's ``run(cfg)``. Stages never read YAML themselves.
Units are SI (m, rad) unless a field comment says otherwise.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from pipeline.errors import ConfigError


@dataclass(frozen=True)
class PathsConfig:
    babble: str = "data/babble"  # directory of shard-NNNNN.h5 + manifest.json
    validation: str = "data/validation.h5"  # labelled validation set
    run: str = "runs/default"  # training run directory


@dataclass(frozen=True)
class RobotConfig:
    name: str
    urdf: str  # relative to example-robot-data's robots/ folder, or absolute
    ee_frame: str
    srdf: str | None = None  # disabled collision pairs + reference configurations
    locked_joints: dict[str, float] = field(default_factory=dict)  # joint -> value (m|rad)
    latent_dim: int = 2  # K, size of the inverse map's latent

    def __post_init__(self) -> None:
        _require(self.latent_dim >= 0, f"robot.latent_dim must be >= 0, got {self.latent_dim}")


@dataclass(frozen=True)
class BabbleConfig:
    n: int = 2_000_000  # collision-free samples in total
    shards: int = 8
    seed: int = 0
    workers: int = 2
    block: int = 65536  # configurations per sampling step
    chunk_rows: int = 32768  # HDF5 chunk rows
    test_fraction: float = 0.2
    convex_hulls: bool = True

    def __post_init__(self) -> None:
        _require(self.n > 0, f"babble.n must be a positive integer, got {self.n}")
        _require(self.shards > 0, f"babble.shards must be >= 1, got {self.shards}")
        _require(
            self.shards <= self.n,
            f"babble.shards ({self.shards}) exceeds the number of samples ({self.n})",
        )
        _require(self.workers > 0, f"babble.workers must be >= 1, got {self.workers}")
        _require(self.block > 0, f"babble.block must be >= 1, got {self.block}")
        _require(self.chunk_rows > 0, f"babble.chunk_rows must be >= 1, got {self.chunk_rows}")
        _require(
            0.0 <= self.test_fraction < 1.0,
            f"babble.test_fraction must be in [0, 1), got {self.test_fraction}",
        )


@dataclass(frozen=True)
class IKConfig:
    pos_tol: float = 1e-3  # m
    rot_tol: float = 1e-2  # rad
    damping: float = 1e-2  # Levenberg-Marquardt lambda
    max_step: float = 0.5  # rad, norm of the largest joint update per iteration
    stall_iters: int = 15  # give up a restart after this many iterations without 1% progress

    def __post_init__(self) -> None:
        _require(self.pos_tol > 0, f"ik.pos_tol must be > 0, got {self.pos_tol}")
        _require(self.rot_tol > 0, f"ik.rot_tol must be > 0, got {self.rot_tol}")
        _require(self.damping >= 0, f"ik.damping must be >= 0, got {self.damping}")
        _require(self.max_step > 0, f"ik.max_step must be > 0, got {self.max_step}")
        _require(self.stall_iters > 0, f"ik.stall_iters must be >= 1, got {self.stall_iters}")


@dataclass(frozen=True)
class RegionConfig:
    kind: str = "box"  # box | cylinder
    box_min: tuple[float, float, float] = (-1.5, -1.5, -1.5)  # m
    box_max: tuple[float, float, float] = (1.5, 1.5, 1.5)  # m
    radius: float = 1.05  # m, cylinder about the base z axis
    z_min: float = -0.35  # m
    z_max: float = 1.0  # m

    def __post_init__(self) -> None:
        _require(
            self.kind in ("box", "cylinder"),
            f"negatives.region.kind must be 'box' or 'cylinder', got {self.kind!r}",
        )
        _require(
            len(self.box_min) == 3 and len(self.box_max) == 3,
            "negatives.region.box_min and box_max need 3 values each",
        )
        for lo, hi, axis in zip(self.box_min, self.box_max, "xyz", strict=True):
            _require(lo < hi, f"negatives.region box: {axis} min {lo} must be < max {hi}")
        _require(self.radius > 0, f"negatives.region.radius must be > 0, got {self.radius}")
        _require(
            self.z_min < self.z_max,
            f"negatives.region.z_min {self.z_min} must be < z_max {self.z_max}",
        )

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class NegativesConfig:
    n: int = 100_000
    seed: int = 0
    workers: int = 2
    restarts: int = 200
    max_iters: int = 200
    chunk: int = 500  # poses per work unit
    slots: int = 2048  # (pose, restart) pairs per IK batch
    prune_unreachable: bool = True
    region: RegionConfig = field(default_factory=RegionConfig)

    def __post_init__(self) -> None:
        _require(self.n > 0, f"negatives.n must be a positive integer, got {self.n}")
        _require(self.workers > 0, f"negatives.workers must be >= 1, got {self.workers}")
        _require(self.restarts > 0, f"negatives.restarts must be >= 1, got {self.restarts}")
        _require(self.max_iters > 0, f"negatives.max_iters must be >= 1, got {self.max_iters}")
        _require(self.chunk > 0, f"negatives.chunk must be >= 1, got {self.chunk}")
        _require(self.slots > 0, f"negatives.slots must be >= 1, got {self.slots}")


@dataclass(frozen=True)
class Config:
    robot: RobotConfig
    paths: PathsConfig = field(default_factory=PathsConfig)
    babble: BabbleConfig = field(default_factory=BabbleConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    negatives: NegativesConfig = field(default_factory=NegativesConfig)
    profile: str = "default"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def validate(data: dict[str, Any]) -> Config:
    """Build a :class:`Config` from a plain (resolved) dict, rejecting unknown keys and bad types."""
    return _build(Config, data, "")


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"config {where or 'root'}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"config {where or 'root'}: unknown key(s) {', '.join(unknown)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _coerce(hints[f.name], data[f.name], f"{where}{f.name}")
    try:
        return cls(**kwargs)
    except TypeError as e:  # a required field is missing
        missing = re.findall(r"'(\w+)'", str(e))
        raise ConfigError(
            f"config {where or 'root'}: missing key(s) {', '.join(missing) or str(e)}"
        ) from None


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where + ".")
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, where)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config {where}: expected a mapping, got {value!r}")
        kt, vt = args
        return {_coerce(kt, k, where): _coerce(vt, v, f"{where}.{k}") for k, v in value.items()}
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config {where}: expected a list, got {value!r}")
        return tuple(_coerce(args[0], v, where) for v in value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config {where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise ConfigError(f"config {where}: expected an integer, got {value!r}")
        return parse_count(value, where) if not isinstance(value, int) else value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config {where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"config {where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config {where}: expected a string, got {value!r}")
        return value
    return value


_COUNT = re.compile(r"^[+-]?(\d[\d_]*)(\.\d*)?([eE][+-]?\d+)?$")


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
    if e >= 0:
        return sign * mantissa * 10**e
    q, r = divmod(mantissa, 10**-e)
    if r:
        raise ConfigError(f"{what}: {text!r} is not an integer")
    return sign * q
