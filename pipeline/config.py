"""Typed configuration: the composed Hydra config validated into frozen dataclasses.

Config flows one way: ``conf/`` -> Hydra compose (in :mod:`pipeline.cli`) -> :func:`validate`
-> a :class:`Config` -> a stage's ``run(cfg)``. Stages never read YAML themselves.
Units are SI (m, rad) unless a field comment says otherwise.

Every value lives in ``conf/`` and nowhere else: these dataclasses hold types, meanings
and checks, no defaults (a key conf/ lacks is one line, not a silent fallback). The model
specs are these same sections (:mod:`pipeline.models.protocol`).
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass
from typing import Any

from pipeline.errors import ConfigError

MAX_SAMPLES = (
    10**12
)  # babble / label counts beyond this are a typo, not a plan (1e12 x 64 B = 64 TB)
MAX_BLOCK = 10**7  # configurations held in memory per sampling step (10^7 x 7 x 8 B = 560 MB)
MAX_SEED = 2**63 - 1
MAX_IK_STARTS = 1e10  # multi-start IK restarts one request may ask for (poses x restarts)
MAX_QUERIES = 2e8  # feasibility queries one place-base or reach-map scan may ask for
MAX_SOLVES = 1e6  # solve() calls one place-base certification may ask for


@dataclass(frozen=True)
class PathsConfig:
    babble: str  # directory of shard-NNNNN.h5 + manifest.json
    validation: str  # labelled validation set (the paper's box)
    validation_near: str  # near-arm validation set
    labels: str  # feasibility classifier's training labels
    run: str  # training run directory

    def __post_init__(self) -> None:
        for k, v in dataclasses.asdict(self).items():
            _require(bool(v.strip()), f"paths.{k}: an empty path is not allowed")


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
    joint_limits: dict[str, tuple[float, ...]]  # joint -> [lower, upper] (rad|m), over the URDF's

    def __post_init__(self) -> None:
        _require(self.latent_dim >= 0, f"robot.latent_dim must be >= 0, got {self.latent_dim}")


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
        _require(self.n > 0, f"babble.n must be a positive integer, got {self.n}")
        _require(
            self.n <= MAX_SAMPLES, f"babble.n {big(self.n)} exceeds the limit {MAX_SAMPLES:.0e}"
        )
        _seed("babble.seed", self.seed)
        _require(self.shards > 0, f"babble.shards must be >= 1, got {self.shards}")
        _require(
            self.shards <= self.n,
            f"babble.shards ({self.shards}) exceeds the number of samples ({self.n})",
        )
        _require(self.workers > 0, f"babble.workers must be >= 1, got {self.workers}")
        _require(
            0 < self.block <= MAX_BLOCK,
            f"babble.block must be between 1 and {MAX_BLOCK:.0e}, got {self.block:g}",
        )
        _require(self.chunk_rows > 0, f"babble.chunk_rows must be >= 1, got {self.chunk_rows}")
        _require(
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
        _require(self.pos_tol > 0, f"ik.pos_tol must be > 0, got {self.pos_tol}")
        _require(self.rot_tol > 0, f"ik.rot_tol must be > 0, got {self.rot_tol}")
        _require(self.damping >= 0, f"ik.damping must be >= 0, got {self.damping}")
        _require(self.max_step > 0, f"ik.max_step must be > 0, got {self.max_step}")
        _require(self.stall_iters > 0, f"ik.stall_iters must be >= 1, got {self.stall_iters}")


@dataclass(frozen=True)
class ParallelConfig:
    """Where babble and validate-negatives run their work units (``pipeline.parallel``)."""

    backend: str  # local (process pool, *.workers processes) | dask
    address: str | None  # dask: scheduler address tcp://host:8786; None = a LocalCluster
    local_workers: int  # dask LocalCluster workers; 0 = one per core
    connect_timeout: float  # s to reach the scheduler

    def __post_init__(self) -> None:
        _require(
            self.backend in ("local", "dask"),
            f"parallel.backend must be local or dask, got {self.backend!r}",
        )
        _require(self.local_workers >= 0, "parallel.local_workers must be >= 0")
        _require(self.connect_timeout > 0, "parallel.connect_timeout must be > 0")


@dataclass(frozen=True)
class RegionConfig:
    kind: str  # box | cylinder | reach (the box, kept where the reach bound allows)
    box_min: tuple[float, float, float]  # m
    box_max: tuple[float, float, float]  # m
    radius: float  # m, cylinder about the base z axis
    z_min: float  # m
    z_max: float  # m

    def __post_init__(self) -> None:
        _require(
            self.kind in ("box", "cylinder", "reach"),
            f"negatives.region.kind must be 'box', 'cylinder' or 'reach', got {self.kind!r}",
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
        _require(self.n > 0, f"negatives.n must be a positive integer, got {self.n}")
        _require(
            self.n <= MAX_SAMPLES, f"negatives.n {big(self.n)} exceeds the limit {MAX_SAMPLES:.0e}"
        )
        _seed("negatives.seed", self.seed)
        _require(self.workers > 0, f"negatives.workers must be >= 1, got {self.workers}")
        _require(self.restarts > 0, f"negatives.restarts must be >= 1, got {self.restarts}")
        _require(self.max_iters > 0, f"negatives.max_iters must be >= 1, got {self.max_iters}")
        _require(self.chunk > 0, f"negatives.chunk must be >= 1, got {self.chunk}")
        _require(self.slots > 0, f"negatives.slots must be >= 1, got {self.slots}")
        require_product(
            {"negatives.n": self.n, "negatives.restarts": self.restarts},
            MAX_IK_STARTS,
            "fewer poses or restarts",
        )


@dataclass(frozen=True)
class NetsConfig:
    f_width: int  # forward net F: q -> (x, z) (paper: 500)
    f_layers: int  # (paper: 6)
    i_width: int  # inverse net I: (x, z) -> q (paper: 500)
    i_layers: int  # (paper: 9)
    residual: bool  # skip connections + LayerNorm (ours) vs the paper's plain MLP
    bounded: bool  # squash I's output into the joint limits (tanh)
    d_hidden_factor: int  # B-NAF hidden size per dimension (paper: 66 = 6 x 11)
    d_layers: int
    d_flows: int  # B-NAF flows stacked in the same autoregressive order
    wrist_feature: bool  # feed I the wrist point p + R c, derived from the chain

    def __post_init__(self) -> None:
        for k in ("f_width", "i_width", "d_hidden_factor", "d_flows"):
            _require(getattr(self, k) >= 1, f"train.nets.{k} must be >= 1")
        for k in ("f_layers", "i_layers", "d_layers"):
            _require(getattr(self, k) >= 2, f"train.nets.{k} must be >= 2")
        _within_limits(
            "train.nets",
            self,
            f_width=MAX_WIDTH,
            i_width=MAX_WIDTH,
            d_hidden_factor=512,
            d_flows=16,
            f_layers=MAX_LAYERS,
            i_layers=MAX_LAYERS,
            d_layers=MAX_LAYERS,
        )


@dataclass(frozen=True)
class LossConfig:
    q: float  # L_q: MSE(q, I(x, z_hat)), normalised joints
    c: float  # L_c: MSE([x, z_hat], F(I(x, z_hat))) (paper recipe: 1.0)
    z: float  # L_z: MMD([x, z_hat], [x, z ~ N(0, I)])
    fwd: float  # forward fit MSE(F(q)_x, x), normalised x
    fk: float  # exact-FK pose error of I(x, z_hat) (m^2), beyond the paper (paper: 0)
    fk_random: float  # exact-FK pose error of I(x, z) for z ~ N(0, I) (25% z = 0)
    rot_weight: float  # m per unit rotation-column error in the FK losses
    mmd_samples: int  # rows of the batch used for the MMD

    def __post_init__(self) -> None:
        for k in ("q", "c", "z", "fwd", "fk", "fk_random", "rot_weight"):
            _require(getattr(self, k) >= 0, f"train.loss.{k} must be >= 0")
        _require(self.mmd_samples >= 2, "train.loss.mmd_samples must be >= 2")


@dataclass(frozen=True)
class FeasibilityConfig:
    """The feasibility classifier trained on IK-labelled poses (``paths.labels``)."""

    enabled: bool  # false: feasible() is the paper's density rule log p(x) >= rho_x
    members: int  # ensemble members
    width: int
    layers: int  # linear layers per member
    steps: int
    batch: int
    lr: float
    min_tpr: float  # the threshold keeps this recall on held-out labels
    calib_fraction: float  # labels held out to set the threshold

    def __post_init__(self) -> None:
        _require(self.members >= 1 and self.width >= 1, "train.feasibility: members, width >= 1")
        _require(self.layers >= 2, "train.feasibility.layers must be >= 2")
        _require(self.steps >= 1 and self.batch >= 2, "train.feasibility: steps >= 1, batch >= 2")
        _require(self.lr > 0, "train.feasibility.lr must be > 0")
        _require(0 < self.min_tpr < 1, "train.feasibility.min_tpr must be in (0, 1)")
        _require(0 < self.calib_fraction < 1, "train.feasibility.calib_fraction must be in (0, 1)")
        _within_limits("train.feasibility", self, members=64, width=MAX_WIDTH, layers=MAX_LAYERS)


@dataclass(frozen=True)
class FlowConfig:
    """The conditional normalizing flow p(q | x) behind ``sample_inverse`` and ``solve``
    (:mod:`pipeline.models.flow`), trained on the babbled (q, x) pairs."""

    enabled: bool  # false: solve() draws candidates from I(x, z) (the paper's nets)
    layers: int  # affine couplings
    width: int  # hidden width of each coupling's MLP
    depth: int  # linear layers per coupling MLP
    noise_max: float  # SoftFlow: largest training noise scale (units of u)
    equivariant: bool  # q1 relative to the wrist azimuth (when joint 1 turns about z)
    steps: int
    batch: int
    lr: float  # Adam, cosine decay to 2%

    def __post_init__(self) -> None:
        _require(self.layers >= 1 and self.width >= 1, "train.flow: layers, width >= 1")
        _require(self.depth >= 2, "train.flow.depth must be >= 2")
        _require(self.noise_max >= 0, "train.flow.noise_max must be >= 0")
        _require(self.steps >= 1 and self.batch >= 2, "train.flow: steps >= 1, batch >= 2")
        _require(self.lr > 0, "train.flow.lr must be > 0")
        _within_limits("train.flow", self, layers=MAX_LAYERS, width=MAX_WIDTH, depth=MAX_LAYERS)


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
        _require(self.epochs >= 1, f"train.epochs must be >= 1, got {self.epochs}")
        _seed("train.seed", self.seed)
        _require(self.steps_per_epoch >= 0, "train.steps_per_epoch must be >= 0")
        _require(self.batch_size >= 2, f"train.batch_size must be >= 2, got {self.batch_size}")
        _require(self.d_batch_factor >= 1, "train.d_batch_factor must be >= 1")
        _require(self.lr_fi > 0 and self.lr_d > 0, "train learning rates must be > 0")
        _require(
            self.lr_schedule in ("constant", "cosine"),
            f"train.lr_schedule must be constant or cosine, got {self.lr_schedule!r}",
        )
        _require(self.device in ("auto", "cpu", "cuda"), f"train.device: {self.device!r}")
        _require(self.threads >= 1, "train.threads must be >= 1")
        _require(0 < self.threshold_quantile < 1, "train.threshold_quantile must be in (0, 1)")
        _require(self.x_noise >= 0, "train.x_noise must be >= 0")
        _require(self.eval_samples >= 10, "train.eval_samples must be >= 10")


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
    scene_query_poses: int  # poses asked one at a time in the scene (cost)

    def __post_init__(self) -> None:
        _require(self.inverse_poses >= 1, "evaluate.inverse_poses must be >= 1")
        for k in ("test_poses", "ik_poses", "ik_restarts", "ik_iters"):
            _require(getattr(self, k) >= 1, f"evaluate.{k} must be >= 1")
        _require(self.tracik_poses >= 0, "evaluate.tracik_poses must be >= 0")
        _require(self.tracik_timeout > 0, "evaluate.tracik_timeout must be > 0")
        _seed("evaluate.seed", self.seed)
        _require(self.diversity_poses >= 1, "evaluate.diversity_poses must be >= 1")
        _require(self.k >= 2, "evaluate.k must be >= 2")
        _require(all(i >= 1 for i in self.refine_iters), "evaluate.refine_iters must be >= 1")
        _require(self.timing_repeats >= 1, "evaluate.timing_repeats must be >= 1")
        _require(self.query_poses >= 2, "evaluate.query_poses must be >= 2")
        _require(self.query_repeats >= 10, "evaluate.query_repeats must be >= 10")
        _require(2 <= self.fig4_grid <= 200, "evaluate.fig4_grid must be in [2, 200]")
        _require(self.fig4_restarts >= 1, "evaluate.fig4_restarts must be >= 1")
        _require(self.scene_query_poses >= 1, "evaluate.scene_query_poses must be >= 1")
        _require(
            self.scene is None or self.scene_set is not None,
            "evaluate.scene needs evaluate.scene_set: poses labelled in that scene "
            "(pipeline validate-negatives --scene FILE --out FILE)",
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
        _require(
            0.005 <= self.voxel <= 0.5,
            f"reach_map.voxel must be in [0.005, 0.5] m, got {self.voxel}",
        )
        _require(
            1 <= self.orientations <= 100_000,
            f"reach_map.orientations must be in [1, 100000], got {self.orientations}",
        )
        _seed("reach_map.seed", self.seed)
        _require(self.batch >= 1, "reach_map.batch must be >= 1")
        _require(len(self.slices_z) >= 1, "reach_map.slices_z needs at least one height")
        _require(self.check_voxels >= 0, "reach_map.check_voxels must be >= 0")
        _require(
            1 <= self.check_orientations <= self.orientations,
            "reach_map.check_orientations must be in [1, reach_map.orientations]",
        )
        _require(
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
            _require(
                len(r) == 2 and r[0] <= r[1],
                f"place.{name} must be [min, max] with min <= max, got {list(r)}",
            )
        _require(self.step > 0, f"place.step must be > 0 m, got {self.step}")
        _require(self.yaws >= 1, f"place.yaws must be >= 1, got {self.yaws}")
        _require(len(self.heights) >= 1, "place.heights needs at least one base height")
        _require(self.top_k >= 1, f"place.top_k must be >= 1, got {self.top_k}")
        _require(self.batch >= 1, "place.batch must be >= 1")
        _seed("place.seed", self.seed)
        n = (
            ((self.x_range[1] - self.x_range[0]) / self.step + 1)
            * ((self.y_range[1] - self.y_range[0]) / self.step + 1)
            * self.yaws
            * len(self.heights)
        )
        _require(
            n <= 1e7,
            f"place: {n:.3g} base candidates exceed the limit 1e7 (coarser step or fewer yaws)",
        )


@dataclass(frozen=True)
class GraspConfig:
    candidates: str | None  # external (n,4,4) object-frame TCP poses (.npz or .h5)
    scene: str | None  # a base-frame scene file (the tables the objects stand on; null: none)
    object_radius: float  # m, upright cylinder (a can)
    object_height: float  # m
    object_positions: tuple[tuple[float, float, float], ...]
    n_azimuth: int
    heights: int
    elevations_deg: tuple[float, ...]
    top_rolls: int
    k: int  # diverse solutions per kept candidate
    restarts: int  # ground-truth numerical IK restarts per candidate
    best: int  # robots drawn per object
    seed: int

    def __post_init__(self) -> None:
        _require(
            self.object_radius > 0 and self.object_height > 0, "grasp: object size must be > 0"
        )
        _require(len(self.object_positions) >= 1, "grasp.object_positions must not be empty")
        _require(
            all(len(p) == 3 for p in self.object_positions), "grasp.object_positions: 3 values each"
        )
        _require(
            self.n_azimuth >= 1 and self.heights >= 1, "grasp: n_azimuth and heights must be >= 1"
        )
        _require(self.k >= 1 and self.restarts >= 1, "grasp.k and grasp.restarts must be >= 1")
        _seed("grasp.seed", self.seed)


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
    parallel: ParallelConfig
    profile: str
    resume: bool  # train: continue from the run's last checkpoint

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def _within_limits(section: str, cfg: Any, **limits: int) -> None:
    """Network sizes beyond these are refused before anything is allocated (a crafted
    ``model.pt`` included: its specs are these same dataclasses)."""
    for k, limit in limits.items():
        _require(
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


def _seed(name: str, value: int) -> None:
    _require(0 <= value <= MAX_SEED, f"{name} must be an integer in [0, 2^63), got {value}")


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
            f"config {where.rstrip('.') or 'root'}: missing key(s) {', '.join(missing) or str(e)}"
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


MAX_WIDTH, MAX_LAYERS = 8192, 64  # network sizes: beyond these a spec is refused before allocation
MAX_COUNT_DIGITS = 30  # counts up to 1e30: far beyond any stage's limit, checked there


def big(n: int) -> str:
    """A count for a message: ``1.23e+08``, or its digit count where a float overflows."""
    try:
        return f"{n:.3g}"
    except OverflowError:
        return f"a {len(str(abs(n)))}-digit number"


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
