"""A robot arm loaded from example-robot-data with pinocchio, in snake_case.

pinocchio's camelCase API stays behind this module (and :mod:`.collision`). A robot is
described by a :class:`~pipeline.config.RobotConfig` (a YAML file under ``conf/robot/``):
URDF + SRDF, the end-effector frame, and joints to lock (the Panda's fingers).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from functools import cache, cached_property
from pathlib import Path

import numpy as np

from pipeline.config import RobotConfig
from pipeline.errors import PipelineError, one_line
from pipeline.kinematics.chain import PRISMATIC, REVOLUTE, Chain

_ROBOTS_SUBDIR = Path("cmeel.prefix") / "share" / "example-robot-data" / "robots"


def example_robot_data_dir() -> Path:
    """The ``robots/`` folder of the example-robot-data wheel.

    Looked up in ``$EXAMPLE_ROBOT_DATA_DIR`` first, then under every ``sys.path`` entry
    (``<site-packages>/cmeel.prefix/share/example-robot-data/robots``), then via the
    installed distribution's file list.
    """
    env = os.environ.get("EXAMPLE_ROBOT_DATA_DIR")
    if env:
        if Path(env).is_dir():
            return Path(env)
        raise PipelineError(f"EXAMPLE_ROBOT_DATA_DIR={env} is not a directory")
    for entry in sys.path:
        cand = Path(entry or ".") / _ROBOTS_SUBDIR
        if cand.is_dir():
            return cand
    try:
        from importlib.metadata import PackageNotFoundError, distribution

        dist = distribution("example-robot-data")
        cand = Path(str(dist.locate_file(_ROBOTS_SUBDIR)))
        if cand.is_dir():
            return cand
    except (ImportError, PackageNotFoundError):
        pass
    raise PipelineError(
        "example-robot-data's robot files were not found (expected "
        f"<site-packages>/{_ROBOTS_SUBDIR}); install it with `pip install example-robot-data` "
        "or set EXAMPLE_ROBOT_DATA_DIR"
    )


def _resolve(path: str, robots: Path) -> Path:
    """An absolute path as it is; a relative one from the working directory, else from this
    checkout (``conf/robot/NAME.srdf`` from anywhere), else from example-robot-data's
    ``robots/`` folder."""
    p = Path(path)
    if p.is_absolute() or p.is_file():
        return p
    home = Path(__file__).resolve().parents[2] / p
    return home if home.is_file() else robots / p


def package_dirs(cfg: RobotConfig, share: Path) -> list[Path]:
    """Where ``package://NAME/...`` paths are looked up, in order: each of
    ``robot.package_dirs`` (relative to the working directory) and its parent (so a folder
    that holds packages and a package folder itself both work), then example-robot-data's
    ``share`` folder, then the parents of ``ROS_PACKAGE_PATH``'s entries (pinocchio searches
    the entries themselves)."""
    dirs = []
    for entry in cfg.package_dirs:
        d = Path(entry).expanduser().resolve()
        if not d.is_dir():
            raise PipelineError(
                f"robot {cfg.name!r}: robot.package_dirs entry {entry!r} is not a directory"
            )
        dirs += [d, d.parent]
    ros = [Path(e).parent for e in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if e]
    return [*dict.fromkeys([*dirs, share, *ros])]


def _missing_mesh(cfg: RobotConfig, urdf: Path, err: str) -> str:
    ros = os.environ.get("ROS_PACKAGE_PATH", "")
    return (
        f"robot {cfg.name!r}: {urdf}: {err.rstrip('.')}; searched robot.package_dirs "
        f"{list(cfg.package_dirs)} and ROS_PACKAGE_PATH={ros or '(unset)'}: add the folder that "
        "holds the package (or the package itself) to either"
    )


def _build(cfg: RobotConfig, urdf: Path, dirs: list[Path]):
    """pinocchio's model, collision and visual models of the rewritten URDF
    (:mod:`.urdf`), and that text."""
    import pinocchio as pin

    from pipeline.kinematics.urdf import DEFAULT_CONTINUOUS_RANGE, read_urdf

    text = read_urdf(urdf, cfg.name, cfg.continuous_range, cfg.joint_limits)
    if text.continuous and cfg.continuous_range is None:
        bounded = sorted(set(text.continuous) - set(cfg.joint_limits) - set(cfg.locked_joints))
        if bounded:
            lo, hi = DEFAULT_CONTINUOUS_RANGE
            _note_once(
                f"robot {cfg.name!r}: continuous joints {', '.join(bounded)} bounded to "
                f"[{lo:.4f}, {hi:.4f}] rad (set robot.continuous_range, or one joint's range "
                "in robot.joint_limits)"
            )
    try:
        model = pin.buildModelFromXML(text.xml)
        kw = {"package_dirs": [str(d) for d in dirs]}
        cmodel = pin.buildGeomFromUrdfString(model, text.xml, pin.COLLISION, **kw)
        vmodel = pin.buildGeomFromUrdfString(model, text.xml, pin.VISUAL, **kw)
    except (ValueError, RuntimeError, OSError) as e:
        if "could not be found" in str(e):
            raise PipelineError(_missing_mesh(cfg, urdf, one_line(e, 160))) from None
        raise PipelineError(
            f"robot {cfg.name!r}: {urdf} is not a readable URDF ({one_line(e, 160)})"
        ) from None
    for jid in range(1, model.njoints):
        if model.joints[jid].nq != model.joints[jid].nv:
            short = model.joints[jid].shortname()
            raise PipelineError(
                f"robot {cfg.name!r}: joint {model.names[jid]!r} ({short}) is not supported"
            )
    return model, cmodel, vmodel, text


@cache
def _note_once(msg: str) -> None:
    """A note on stderr, printed by the stage's own process only: a pool worker loading the
    same robot stays quiet (``PIPELINE_POOL_WORKER``, :mod:`pipeline.parallel`)."""
    if not os.environ.get("PIPELINE_POOL_WORKER"):
        print(msg, file=sys.stderr)


def _reference(cfg: RobotConfig, model, srdf: Path | None) -> np.ndarray:
    """The full model's configuration: the SRDF's ``default`` state (else its first state,
    else pinocchio's neutral) with the locked joints at their values."""
    import pinocchio as pin

    q_full = pin.neutral(model)
    if srdf is not None:
        try:
            pin.loadReferenceConfigurations(model, str(srdf))
        except (ValueError, RuntimeError, OSError) as e:
            raise PipelineError(
                f"robot {cfg.name!r}: {srdf} is not a readable SRDF ({one_line(e, 160)})"
            ) from None
        states = {e.key(): np.array(e.data()) for e in model.referenceConfigurations}
        q_full = states.get("default", next(iter(states.values()), q_full))
    for jname, value in cfg.locked_joints.items():
        if not model.existJointName(jname):
            raise PipelineError(f"robot {cfg.name!r}: locked joint {jname!r} is not in the URDF")
        q_full[model.joints[model.getJointId(jname)].idx_q] = value
    return q_full


def _reduce(cfg: RobotConfig, model, cmodel, vmodel, q_full: np.ndarray):
    """The models with ``cfg.locked_joints`` fixed at their values in ``q_full``."""
    import pinocchio as pin

    lock_ids = [model.getJointId(j) for j in cfg.locked_joints]
    if not lock_ids:
        return model, cmodel, vmodel
    rmodel, (rcmodel, rvmodel) = pin.buildReducedModel(model, [cmodel, vmodel], lock_ids, q_full)
    return rmodel, rcmodel, rvmodel


def _disable_pairs(cfg: RobotConfig, rmodel, rcmodel, srdf: Path | None, text, q_ref) -> str | None:
    """Remove the SRDF's disabled pairs from ``rcmodel`` (every pair enabled). Without an
    SRDF, or with one that disables none, they are computed (:mod:`.srdf`, cached by the URDF's digest); returns that
    computed SRDF's text, else None."""
    import pinocchio as pin

    if srdf is not None and "<disable_collisions" in srdf.read_text(errors="replace"):
        try:
            pin.removeCollisionPairs(rmodel, rcmodel, str(srdf))
        except (ValueError, RuntimeError, OSError) as e:
            raise PipelineError(
                f"robot {cfg.name!r}: {srdf} is not a readable SRDF ({one_line(e, 160)})"
            ) from None
        return None
    from pipeline.kinematics import srdf as S
    from pipeline.kinematics.urdf import adjacent_links

    def make():
        lo, hi = np.array(rmodel.lowerPositionLimit), np.array(rmodel.upperPositionLimit)
        pairs = S.compute(rmodel, rcmodel, adjacent_links(text.links, text.edges), q_ref, lo, hi)
        return S.srdf_text(cfg.name, pairs, cfg.urdf), pairs

    why = "has no SRDF" if srdf is None else f"has an SRDF that disables no pair ({cfg.srdf})"
    xml = S.cached_srdf(cfg.name, S.cache_key(text.xml, cfg.locked_joints), make, why)
    pin.removeCollisionPairsFromXML(rmodel, rcmodel, xml, False)
    return xml


@dataclass(frozen=True)
class _Loaded:
    model: object  # pin.Model (reduced)
    collision_model: object  # pin.GeometryModel
    visual_model: object  # pin.GeometryModel
    ee_frame_id: int


class Robot:
    """An arm reduced to its actuated joints.

    Attributes: ``name``, ``nq``, ``joint_names`` (URDF order), ``lower``/``upper`` joint
    limits (nq,) in rad or m, ``reference_q`` (nq,) (the SRDF's ``default`` state, else the
    limits' midpoint), ``chain`` (a :class:`~pipeline.kinematics.chain.Chain` for batched FK).
    """

    def __init__(self, cfg: RobotConfig):
        self.cfg = cfg
        self.name = cfg.name
        robots = example_robot_data_dir()
        self.package_root = robots.parent.parent  # .../cmeel.prefix/share
        urdf = _resolve(cfg.urdf, robots)
        if not urdf.is_file():
            raise PipelineError(f"robot {cfg.name!r}: URDF not found at {urdf}")
        srdf = _resolve(cfg.srdf, robots) if cfg.srdf else None
        if srdf is not None and not srdf.is_file():
            raise PipelineError(f"robot {cfg.name!r}: SRDF not found at {srdf}")
        self.urdf_path, self.srdf_path = urdf, srdf

        model, cmodel, vmodel, text = _build(cfg, urdf, package_dirs(cfg, self.package_root))
        q_full = _reference(cfg, model, srdf)
        rmodel, rcmodel, rvmodel = _reduce(cfg, model, cmodel, vmodel, q_full)
        if not rmodel.existFrame(cfg.ee_frame):
            raise PipelineError(
                f"robot {cfg.name!r}: end-effector frame {cfg.ee_frame!r} not found"
            )
        self.continuous = text.continuous
        self.lower = np.array(rmodel.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(rmodel.upperPositionLimit, dtype=np.float64)
        if not (np.isfinite(self.lower).all() and np.isfinite(self.upper).all()):
            raise PipelineError(f"robot {cfg.name!r}: every joint needs finite limits")
        self.joint_names = [str(rmodel.names[i]) for i in range(1, rmodel.njoints)]
        ref = np.array([q_full[model.joints[model.getJointId(n)].idx_q] for n in self.joint_names])
        self.reference_q = np.clip(ref, self.lower, self.upper)
        self.nq = int(rmodel.nq)
        ee = rmodel.getFrameId(cfg.ee_frame)
        self.chain = _extract_chain(rmodel, ee, cfg.name, self.lower, self.upper)
        if cfg.latent_dim < self.nq - 6:
            raise PipelineError(
                f"robot {cfg.name!r}: latent_dim {cfg.latent_dim} < nq - 6 = {self.nq - 6}"
            )
        rcmodel.addAllCollisionPairs()
        self.srdf_text = _disable_pairs(cfg, rmodel, rcmodel, srdf, text, self.reference_q)
        self._pin = _Loaded(rmodel, rcmodel, rvmodel, ee)
        self._data = rmodel.createData()

    # -- pinocchio reference implementations (per configuration, for tests and checks) --
    @property
    def pin_model(self):
        """The reduced pinocchio model (for code that must talk to pinocchio directly)."""
        return self._pin.model

    @property
    def collision_model(self):
        return self._pin.collision_model

    @property
    def visual_model(self):
        return self._pin.visual_model

    @property
    def ee_frame_id(self) -> int:
        return self._pin.ee_frame_id

    def fk_pin(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """pinocchio FK, one configuration at a time: q (N,nq) -> R (N,3,3), p (N,3)."""
        import pinocchio as pin

        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        Rs, ps = np.empty((len(q), 3, 3)), np.empty((len(q), 3))
        for i, qi in enumerate(q):
            pin.framesForwardKinematics(self._pin.model, self._data, qi)
            M = self._data.oMf[self._pin.ee_frame_id]
            Rs[i], ps[i] = M.rotation, M.translation
        return Rs, ps

    def jacobian_pin(self, q: np.ndarray) -> np.ndarray:
        """pinocchio frame Jacobian (LOCAL_WORLD_ALIGNED): q (nq,) -> J (6,nq)."""
        import pinocchio as pin

        q = np.asarray(q, dtype=np.float64)
        pin.computeJointJacobians(self._pin.model, self._data, q)
        pin.updateFramePlacements(self._pin.model, self._data)
        return np.array(
            pin.getFrameJacobian(
                self._pin.model, self._data, self._pin.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
            )
        )

    # -- batched numpy FK through the extracted chain (float64) --
    @cached_property
    def _torch_chain(self):
        from pipeline.kinematics.chain import TorchChain

        return TorchChain(self.chain)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Batched FK: q (N,nq) rad -> pose encoding x (N,9) float64."""
        import torch

        q = self.check_q(q)
        with torch.no_grad():
            return self._torch_chain.fk_pose(torch.from_numpy(q)).numpy()

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched: q (N,nq) -> R (N,3,3), p (N,3), J (N,6,nq) (LOCAL_WORLD_ALIGNED)."""
        import torch

        q = self.check_q(q)
        with torch.no_grad():
            R, p, J = self._torch_chain.fk_jacobian(torch.from_numpy(q))
        return R.numpy(), p.numpy(), J.numpy()

    def check_q(self, q: object, name: str = "q") -> np.ndarray:
        """Validate joint vectors: shape (N,nq), finite. Returns float64 (N,nq)."""
        from pipeline.kinematics.pose import as_real_array

        arr = as_real_array(q, name, f"(N, {self.nq})")
        if arr.ndim == 1 and arr.shape[0] == self.nq:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != self.nq:
            raise PipelineError(f"{name}: expected shape (N, {self.nq}), got {tuple(arr.shape)}")
        if not np.isfinite(arr).all():
            raise PipelineError(f"{name}: contains NaN or inf")
        return np.ascontiguousarray(arr)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """q (N,nq) -> bool (N,): every joint inside [lower - tol, upper + tol]."""
        q = np.asarray(q)
        return ((q >= self.lower - tol) & (q <= self.upper + tol)).all(axis=-1)

    def sample_q(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n configurations (n,nq) uniform inside the joint limits."""
        return rng.uniform(self.lower, self.upper, size=(n, self.nq))


def _extract_chain(model, ee_frame_id: int, name: str, lower, upper) -> Chain:
    frame = model.frames[ee_frame_id]
    joint = frame.parentJoint
    path = []
    while joint > 0:
        path.append(joint)
        joint = model.parents[joint]
    path.reverse()
    if len(path) != model.njoints - 1:
        raise PipelineError(
            f"robot {name!r}: joints off the base-to-end-effector chain are not supported"
        )
    place_R, place_p, axis, kind = [], [], [], []
    for jid in path:
        jm = model.joints[jid]
        short = jm.shortname()
        M = model.jointPlacements[jid]
        place_R.append(np.array(M.rotation))
        place_p.append(np.array(M.translation))
        parsed = joint_axis(jm, short)
        if parsed is None:
            raise PipelineError(f"robot {name!r}: joint type {short} is not supported")
        axis.append(parsed[0])
        kind.append(parsed[1])
    if model.parents[path[0]] != 0:
        raise PipelineError(f"robot {name!r}: the chain must start at the base")
    return Chain(
        place_R=np.stack(place_R),
        place_p=np.stack(place_p),
        axis=np.stack(axis),
        kind=np.array(kind),
        ee_R=np.array(frame.placement.rotation),
        ee_p=np.array(frame.placement.translation),
        stroke=np.where(np.array(kind) == PRISMATIC, np.maximum(abs(lower), abs(upper)), 0.0),
        lift=(float(lower[0]), float(upper[0])) if kind[0] == PRISMATIC else None,
    )


def joint_axis(jm, short: str) -> tuple[np.ndarray, int] | None:
    """(unit axis (3,) in the joint frame, REVOLUTE|PRISMATIC) of a 1-DOF pinocchio joint
    (JointModelRX/RY/RZ/PX/PY/PZ and the Unaligned variants), None for other types."""
    for prefix, kind in (("JointModelR", REVOLUTE), ("JointModelP", PRISMATIC)):
        if short in (f"{prefix}X", f"{prefix}Y", f"{prefix}Z"):
            a = np.zeros(3)
            a["XYZ".index(short[-1])] = 1.0
            return a, kind
    unaligned = {"JointModelRevoluteUnaligned": REVOLUTE, "JointModelPrismaticUnaligned": PRISMATIC}
    if short in unaligned:
        return np.array(jm.extract().axis, dtype=np.float64), unaligned[short]
    return None


def load_robot(cfg: RobotConfig) -> Robot:
    """Load and reduce the arm described by ``cfg``; raises ``PipelineError`` on bad files."""
    return Robot(cfg)
