"""Typed configuration: the composed Hydra config checked by OmegaConf against these
dataclasses (structured configs), then by each section's ``__post_init__``.

Config flows one way: ``conf/`` -> Hydra compose (:mod:`pipeline.compose`) ->
:func:`validate` -> a :class:`Config` -> a stage's ``run(cfg)``. Stages never read YAML
themselves. Units are SI (m, rad) unless a field comment says otherwise.

Every value lives in ``conf/`` and nowhere else: these dataclasses hold types, meanings and
checks, no defaults (a key conf/ lacks is one line, not a silent fallback). The model specs
are sections too, kept beside their models (:mod:`pipeline.models.specs`).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pipeline.checks import (
    MAX_BLOCK,
    MAX_IK_STARTS,
    MAX_SAMPLES,
    big,
    check_seed,
    require,
    require_product,
)
from pipeline.errors import ConfigError
from pipeline.models.specs import FeasibilityConfig, FlowConfig, LossConfig, NetsConfig


@dataclass(frozen=True)
class PathsConfig:
    babble: str  # directory of shard-NNNNN.h5 + manifest.json
    validation: str  # labelled validation set (the paper's box)
    validation_near: str  # near-arm validation set
    labels: str  # feasibility classifier's training labels
    run: str  # training run directory

    def __post_init__(self) -> None:
        for k, v in dataclasses.asdict(self).items():
            require(bool(v.strip()), f"paths.{k}: an empty path is not allowed")


@dataclass(frozen=True)
class RobotConfig:
    name: str
    urdf: str  # relative to example-robot-data's robots/ folder, or absolute
    ee_frame: str
    srdf: str | None  # disabled collision pairs + reference configurations
    locked_joints: dict[str, float]  # joint -> value (m|rad)
    latent_dim: int  # K, size of the inverse map's latent
    package_dirs: tuple[str, ...]  # folders holding the packages of package:// URIs (or a package)
    continuous_range: tuple[float, ...] | None  # rad, every continuous joint's range (null: +-pi)
    # joint -> (lower, upper) (rad|m), over the URDF's; checked at load (urdf._range)
    joint_limits: dict[str, Any]

    def __post_init__(self) -> None:
        require(self.latent_dim >= 0, f"robot.latent_dim must be >= 0, got {self.latent_dim}")


@dataclass(frozen=True)
class BabbleConfig:
    n: int  # collision-free samples in total
    shards: int
    seed: int
    workers: int
    block: int  # configurations per sampling step
    chunk_rows: int  # HDF5 chunk rows
    test_fraction: float
    convex_hulls: bool

    def __post_init__(self) -> None:
        require(self.n > 0, f"babble.n must be a positive integer, got {self.n}")
        require(
            self.n <= MAX_SAMPLES, f"babble.n {big(self.n)} exceeds the limit {MAX_SAMPLES:.0e}"
        )
        check_seed("babble.seed", self.seed)
        require(self.shards > 0, f"babble.shards must be >= 1, got {self.shards}")
        require(
            self.shards <= self.n,
            f"babble.shards ({self.shards}) exceeds the number of samples ({self.n})",
        )
        require(self.workers > 0, f"babble.workers must be >= 1, got {self.workers}")
        require(
            0 < self.block <= MAX_BLOCK,
            f"babble.block must be between 1 and {MAX_BLOCK:.0e}, got {self.block:g}",
        )
        require(self.chunk_rows > 0, f"babble.chunk_rows must be >= 1, got {self.chunk_rows}")
        require(
            0.0 <= self.test_fraction < 1.0,
            f"babble.test_fraction must be in [0, 1), got {self.test_fraction}",
        )


@dataclass(frozen=True)
class IKConfig:
    pos_tol: float  # m
    rot_tol: float  # rad
    damping: float  # damped least squares (multi-start IK, pipeline.ik.dls): lambda
    max_step: float  # rad, norm of the largest joint update per iteration
    stall_iters: int  # give up a restart after this many iterations without 1% progress

    def __post_init__(self) -> None:
        require(self.pos_tol > 0, f"ik.pos_tol must be > 0, got {self.pos_tol}")
        require(self.rot_tol > 0, f"ik.rot_tol must be > 0, got {self.rot_tol}")
        require(self.damping >= 0, f"ik.damping must be >= 0, got {self.damping}")
        require(self.max_step > 0, f"ik.max_step must be > 0, got {self.max_step}")
        require(self.stall_iters > 0, f"ik.stall_iters must be >= 1, got {self.stall_iters}")


@dataclass(frozen=True)
class ParallelConfig:
    """Where babble and validate-negatives run their work units (``pipeline.parallel``)."""

    backend: str  # local (process pool, *.workers processes) | dask
    address: str | None  # dask: scheduler address tcp://host:8786; None = a LocalCluster
    local_workers: int  # dask LocalCluster workers; 0 = one per core
    connect_timeout: float  # s to reach the scheduler

    def __post_init__(self) -> None:
        require(
            self.backend in ("local", "dask"),
            f"parallel.backend must be local or dask, got {self.backend!r}",
        )
        require(self.local_workers >= 0, "parallel.local_workers must be >= 0")
        require(self.connect_timeout > 0, "parallel.connect_timeout must be > 0")


@dataclass(frozen=True)
class RegionConfig:
    kind: str  # box | cylinder | reach (the box, kept where the reach bound allows)
    box_min: tuple[float, float, float]  # m
    box_max: tuple[float, float, float]  # m
    radius: float  # m, cylinder about the base z axis
    z_min: float  # m
    z_max: float  # m

    def __post_init__(self) -> None:
        require(
            self.kind in ("box", "cylinder", "reach"),
            f"negatives.region.kind must be 'box', 'cylinder' or 'reach', got {self.kind!r}",
        )
        require(
            len(self.box_min) == 3 and len(self.box_max) == 3,
            "negatives.region.box_min and box_max need 3 values each",
        )
        for lo, hi, axis in zip(self.box_min, self.box_max, "xyz", strict=True):
            require(lo < hi, f"negatives.region box: {axis} min {lo} must be < max {hi}")
        require(self.radius > 0, f"negatives.region.radius must be > 0, got {self.radius}")
        require(
            self.z_min < self.z_max,
            f"negatives.region.z_min {self.z_min} must be < z_max {self.z_max}",
        )


@dataclass(frozen=True)
class NegativesConfig:
    n: int
    seed: int
    workers: int
    restarts: int
    max_iters: int
    chunk: int  # poses per work unit
    slots: int  # (pose, restart) pairs per IK batch
    prune_unreachable: bool
    region: RegionConfig
    scene: str | None  # a scene file (base frame): labels count contact with it (null: none)

    def __post_init__(self) -> None:
        require(self.n > 0, f"negatives.n must be a positive integer, got {self.n}")
        require(
            self.n <= MAX_SAMPLES, f"negatives.n {big(self.n)} exceeds the limit {MAX_SAMPLES:.0e}"
        )
        check_seed("negatives.seed", self.seed)
        require(self.workers > 0, f"negatives.workers must be >= 1, got {self.workers}")
        require(self.restarts > 0, f"negatives.restarts must be >= 1, got {self.restarts}")
        require(self.max_iters > 0, f"negatives.max_iters must be >= 1, got {self.max_iters}")
        require(self.chunk > 0, f"negatives.chunk must be >= 1, got {self.chunk}")
        require(self.slots > 0, f"negatives.slots must be >= 1, got {self.slots}")
        require_product(
            {"negatives.n": self.n, "negatives.restarts": self.restarts},
            MAX_IK_STARTS,
            "fewer poses or restarts",
        )


@dataclass(frozen=True)
class TrainConfig:
    recipe: str  # name of the recipe group that set these values (ours | paper)
    epochs: int
    steps_per_epoch: int  # 0: one pass over the training split
    batch_size: int  # paper: 1e5 (profile=paper)
    d_batch_factor: int  # D's step uses this many times more rows of the same batch
    lr_fi: float  # Adam, forward + inverse nets (paper: 1e-4)
    lr_d: float  # Adam, density net (paper)
    lr_schedule: str  # constant | cosine (decays to 5% over the run)
    x_noise: float  # std of Gaussian noise on x for D only (m / rotation units)
    seed: int
    device: str  # auto | cpu | cuda
    threads: int  # torch CPU threads
    threshold_quantile: float  # rho_x, rho_c: this quantile of the training split
    eval_samples: int  # fixed train/test rows for thresholds and test losses
    validation_max: int  # validation poses scored per epoch
    record_poses: int  # fixed test poses whose predicted robot is recorded per epoch
    nets: NetsConfig
    loss: LossConfig
    feasibility: FeasibilityConfig
    flow: FlowConfig

    def __post_init__(self) -> None:
        require(self.epochs >= 1, f"train.epochs must be >= 1, got {self.epochs}")
        check_seed("train.seed", self.seed)
        require(self.steps_per_epoch >= 0, "train.steps_per_epoch must be >= 0")
        require(self.batch_size >= 2, f"train.batch_size must be >= 2, got {self.batch_size}")
        require(self.d_batch_factor >= 1, "train.d_batch_factor must be >= 1")
        require(self.lr_fi > 0 and self.lr_d > 0, "train learning rates must be > 0")
        require(
            self.lr_schedule in ("constant", "cosine"),
            f"train.lr_schedule must be constant or cosine, got {self.lr_schedule!r}",
        )
        require(self.device in ("auto", "cpu", "cuda"), f"train.device: {self.device!r}")
        require(self.threads >= 1, "train.threads must be >= 1")
        require(0 < self.threshold_quantile < 1, "train.threshold_quantile must be in (0, 1)")
        require(self.x_noise >= 0, "train.x_noise must be >= 0")
        require(self.eval_samples >= 10, "train.eval_samples must be >= 10")


@dataclass(frozen=True)
class EvalConfig:
    inverse_poses: int  # test-split poses for inverse-map errors and refinement
    refine_iters: tuple[int, ...]
    diversity_poses: int
    k: int  # solutions per pose for diversity
    timing_repeats: int
    seed: int
    tracik_poses: int  # poses per set labelled by TRAC-IK too (0: skip the baseline)
    tracik_timeout: float  # s per TRAC-IK call
    query_poses: int  # reachable poses asked one at a time (solve() vs GeoFIK, TRAC-IK)
    query_repeats: int  # single feasible() queries per latency figure
    fig4_grid: int  # Fig. 4: multi-start IK ground truth on a grid x grid per panel
    fig4_restarts: int  # restarts per ground-truth pose
    test_poses: int  # test-split poses read: the test-split TPR, the 1e4 batch timing
    ik_poses: int  # poses the multi-start IK baseline is timed on
    ik_restarts: int  # its restarts per pose (also the coverage reference's)
    ik_iters: int  # its iterations per restart
    scene: str | None  # a scene file (base frame): the scene metrics on scene_set
    scene_set: str | None  # poses labelled in that scene (validate-negatives --scene)
    scene_labels: str | None  # the scene scene_set was labelled in, where not evaluate.scene
    scene_query_poses: int  # poses asked one at a time in the scene (cost)

    def __post_init__(self) -> None:
        require(self.inverse_poses >= 1, "evaluate.inverse_poses must be >= 1")
        for k in ("test_poses", "ik_poses", "ik_restarts", "ik_iters"):
            require(getattr(self, k) >= 1, f"evaluate.{k} must be >= 1")
        require(self.tracik_poses >= 0, "evaluate.tracik_poses must be >= 0")
        require(self.tracik_timeout > 0, "evaluate.tracik_timeout must be > 0")
        check_seed("evaluate.seed", self.seed)
        require(self.diversity_poses >= 1, "evaluate.diversity_poses must be >= 1")
        require(self.k >= 2, "evaluate.k must be >= 2")
        require(all(i >= 1 for i in self.refine_iters), "evaluate.refine_iters must be >= 1")
        require(self.timing_repeats >= 1, "evaluate.timing_repeats must be >= 1")
        require(self.query_poses >= 2, "evaluate.query_poses must be >= 2")
        require(self.query_repeats >= 10, "evaluate.query_repeats must be >= 10")
        require(2 <= self.fig4_grid <= 200, "evaluate.fig4_grid must be in [2, 200]")
        require(self.fig4_restarts >= 1, "evaluate.fig4_restarts must be >= 1")
        require(self.scene_query_poses >= 1, "evaluate.scene_query_poses must be >= 1")
        require(
            self.scene is None or self.scene_set is not None,
            "evaluate.scene needs evaluate.scene_set: poses labelled in that scene "
            "(pipeline validate-negatives --scene FILE --out FILE)",
        )
        require(
            self.scene_set is None or self.scene is not None,
            "evaluate.scene_set needs evaluate.scene: the scene its poses were labelled in",
        )
        require(
            self.scene_labels is None or self.scene_set is not None,
            "evaluate.scene_labels needs evaluate.scene_set: the poses labelled in it",
        )


@dataclass(frozen=True)
class ReachMapConfig:
    voxel: float  # m, voxel edge
    orientations: int  # Haar-uniform orientations per voxel (the index's denominator)
    seed: int
    batch: int  # poses per feasibility call
    slices_z: tuple[float, ...]  # m, horizontal slices in the PNG
    check_voxels: int  # random voxels checked against multi-start IK
    check_orientations: int  # of the orientations, the first this many in the check
    restarts: int  # multi-start IK restarts per checked pose
    max_iters: int

    def __post_init__(self) -> None:
        require(
            0.005 <= self.voxel <= 0.5,
            f"reach_map.voxel must be in [0.005, 0.5] m, got {self.voxel}",
        )
        require(
            1 <= self.orientations <= 100_000,
            f"reach_map.orientations must be in [1, 100000], got {self.orientations}",
        )
        check_seed("reach_map.seed", self.seed)
        require(self.batch >= 1, "reach_map.batch must be >= 1")
        require(len(self.slices_z) >= 1, "reach_map.slices_z needs at least one height")
        require(self.check_voxels >= 0, "reach_map.check_voxels must be >= 0")
        require(
            1 <= self.check_orientations <= self.orientations,
            "reach_map.check_orientations must be in [1, reach_map.orientations]",
        )
        require(
            self.restarts >= 1 and self.max_iters >= 1,
            "reach_map.restarts and reach_map.max_iters must be >= 1",
        )
        require_product(
            {
                "reach_map.check_voxels": self.check_voxels,
                "reach_map.check_orientations": self.check_orientations,
                "reach_map.restarts": self.restarts,
            },
            MAX_IK_STARTS,
            "fewer checked voxels, orientations or restarts",
        )


@dataclass(frozen=True)
class PlaceConfig:
    tasks: str | None  # (n,4,4) world-frame task poses (.npz/.h5 key poses); null: the demo
    scene: str | None  # a world-frame scene file: bases touching it are excluded (null: none)
    demo_scene: str | None  # the demo tasks' scene, used when tasks and scene are both null
    out: str | None  # output directory (null: <paths.run>/place)
    x_range: tuple[float, float]  # m, base positions in the world frame
    y_range: tuple[float, float]  # m
    step: float  # m
    yaws: int  # base headings over [0, 2 pi)
    heights: tuple[float, ...]  # m, base heights in the world
    top_k: int  # best candidates certified by solve()
    batch: int  # queries per feasibility call
    seed: int

    def __post_init__(self) -> None:
        for name, r in (("x_range", self.x_range), ("y_range", self.y_range)):
            require(
                len(r) == 2 and r[0] <= r[1],
                f"place.{name} must be [min, max] with min <= max, got {list(r)}",
            )
        require(self.step > 0, f"place.step must be > 0 m, got {self.step}")
        require(self.yaws >= 1, f"place.yaws must be >= 1, got {self.yaws}")
        require(len(self.heights) >= 1, "place.heights needs at least one base height")
        require(self.top_k >= 1, f"place.top_k must be >= 1, got {self.top_k}")
        require(self.batch >= 1, "place.batch must be >= 1")
        check_seed("place.seed", self.seed)
        n = (
            ((self.x_range[1] - self.x_range[0]) / self.step + 1)
            * ((self.y_range[1] - self.y_range[0]) / self.step + 1)
            * self.yaws
            * len(self.heights)
        )
        require(
            n <= 1e7,
            f"place: {n:.3g} base candidates exceed the limit 1e7 (coarser step or fewer yaws)",
        )


@dataclass(frozen=True)
class PathConfig:
    paths: (
        str | None
    )  # tool paths: .npz ('poses': (T,4,4), (T,7), (T,9) or (P,T,...)) or .csv; null: the demo seam
    scene: str | None  # a base-frame scene file the paths are followed in (null: none)
    demo_scene: str | None  # the demo seam's scene, used when paths and scene are both null
    out: str | None  # output directory (null: <paths.run>/path)
    max_step: float  # rad: the largest joint motion between two waypoints
    starts: int  # diverse start branches searched at most
    check_between: (
        float | None
    )  # rad: collision checks between waypoints every this much motion (null: off)
    seed: int

    def __post_init__(self) -> None:
        require(
            0 < self.max_step <= 3.15, f"path.max_step must be in (0, pi] rad, got {self.max_step}"
        )
        require(1 <= self.starts <= 256, f"path.starts must be in [1, 256], got {self.starts}")
        require(
            self.check_between is None or 0 < self.check_between <= self.max_step,
            f"path.check_between must be in (0, path.max_step] rad or null, got {self.check_between}",
        )
        check_seed("path.seed", self.seed)


@dataclass(frozen=True)
class GraspConfig:
    candidates: str | None  # external (n,4,4) object-frame TCP poses (.npz or .h5)
    scene: str | None  # a base-frame scene file (the tables the objects stand on; null: none)
    object_radius: float  # m, upright cylinder (a can)
    object_height: float  # m
    object_positions: tuple[Any, ...]  # m, (x, y, z) each (OmegaConf types one level deep)
    n_azimuth: int
    heights: int
    elevations_deg: tuple[float, ...]
    top_rolls: int
    k: int  # diverse solutions per kept candidate
    restarts: int  # ground-truth numerical IK restarts per candidate
    best: int  # robots drawn per object
    seed: int

    def __post_init__(self) -> None:
        require(self.object_radius > 0 and self.object_height > 0, "grasp: object size must be > 0")
        require(len(self.object_positions) >= 1, "grasp.object_positions must not be empty")
        require(
            all(
                isinstance(p, tuple | list) and len(p) == 3 and all(_number(c) for c in p)
                for p in self.object_positions
            ),
            "grasp.object_positions: 3 numbers each",
        )
        require(
            self.n_azimuth >= 1 and self.heights >= 1, "grasp: n_azimuth and heights must be >= 1"
        )
        require(self.k >= 1 and self.restarts >= 1, "grasp.k and grasp.restarts must be >= 1")
        check_seed("grasp.seed", self.seed)


@dataclass(frozen=True)
class Config:
    robot: RobotConfig
    paths: PathsConfig
    babble: BabbleConfig
    ik: IKConfig
    negatives: NegativesConfig
    train: TrainConfig
    evaluate: EvalConfig
    grasp: GraspConfig
    reach_map: ReachMapConfig
    place: PlaceConfig
    path: PathConfig
    parallel: ParallelConfig
    profile: str
    resume: bool  # train: continue from the run's last checkpoint

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def validate(data: Mapping[str, Any]) -> Config:
    """A :class:`Config` from a composed, resolved config (a dict or an OmegaConf node).

    OmegaConf checks it against the dataclasses: an unknown or missing key, or a value
    of the wrong type (``"abc"`` for a float, ``2.5`` for a count), is one
    :class:`ConfigError` naming its key. Each section's ``__post_init__`` then checks
    ranges. Sequences come back as tuples and every float is finite, so a Config is
    deeply immutable and has no NaN."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = OmegaConf.to_object(OmegaConf.merge(_schema(Config), data))
    except OmegaConfBaseException as e:
        raise ConfigError(_reason(e)) from None
    return _settle(cfg, "")


def _schema(cls: type) -> Any:
    """``cls`` as an OmegaConf structured config, every section present and writable (a
    frozen dataclass's node is read-only, and OmegaConf would create the nested ones so
    during a merge)."""
    from omegaconf import OmegaConf

    node = OmegaConf.structured(cls)
    OmegaConf.set_readonly(node, False)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            node[f.name] = _schema(hints[f.name])
    return node


def _reason(e: Exception) -> str:
    """OmegaConf's error as one line that names the key."""
    from omegaconf.errors import ConfigKeyError, MissingMandatoryValue

    key = getattr(e, "full_key", "") or "root"
    if isinstance(e, ConfigKeyError):
        return f"config {key}: unknown key"
    if isinstance(e, MissingMandatoryValue):
        return f"config {key}: missing key (conf/ sets every value)"
    msg = str(getattr(e, "msg", e)).strip().splitlines()[0]
    if "converted to Integer" in msg:
        msg += " (write a count as 100_000_000; the --n options take 1e8)"
    return f"config {key}: {msg}"


def _settle(value: Any, where: str) -> Any:
    """Lists as tuples, in place on the frozen sections; a NaN or infinity is refused."""
    if dataclasses.is_dataclass(value):
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            object.__setattr__(value, f.name, _settle(v, f"{where}{f.name}."))
        return value
    if isinstance(value, list | tuple):
        return tuple(_settle(v, where) for v in value)
    if isinstance(value, dict):
        return {k: _settle(v, f"{where}{k}.") for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"config {where.rstrip('.')}: expected a finite number, got {value}")
    return value
