"""``pipeline robot init URDF``: a robot YAML for a new arm, from its URDF alone.

It lists the joints and frames, picks the end effector (``--ee``, else the frame at the
end of the longest chain of moving joints), locks every joint off the base-to-end-effector
chain (wheels, a head, fingers) at 0 or the nearest limit, computes the disabled collision
pairs (:mod:`pipeline.kinematics.srdf`) and writes ``conf/robot/NAME.yaml`` and
``conf/robot/NAME.srdf``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.config import RobotConfig
from pipeline.data.jsonio import write_text
from pipeline.errors import PipelineError
from pipeline.kinematics.chain import PRISMATIC
from pipeline.kinematics.robot import joint_axis, load_robot


@dataclass(frozen=True)
class JointInfo:
    name: str
    kind: str  # revolute | prismatic | continuous (bounded) as pinocchio reads it
    lower: float  # rad or m
    upper: float


def _model(urdf: Path, name: str):
    import pinocchio as pin

    from pipeline.kinematics.urdf import read_urdf

    text = read_urdf(urdf, name, None, {})
    try:
        return pin.buildModelFromXML(text.xml), text
    except (ValueError, RuntimeError) as e:
        raise PipelineError(f"robot init: {urdf} is not a readable URDF ({e})") from None


def joints(model, continuous: dict) -> list[JointInfo]:
    """Every moving joint of a pinocchio ``model``, in the URDF's tree order."""
    out = []
    for j in range(1, model.njoints):
        jm, name = model.joints[j], str(model.names[j])
        parsed = joint_axis(jm, jm.shortname())
        kind = "prismatic" if parsed is not None and parsed[1] == PRISMATIC else "revolute"
        kind = "continuous" if name in continuous else kind
        lo, hi = model.lowerPositionLimit[jm.idx_q], model.upperPositionLimit[jm.idx_q]
        out.append(JointInfo(name, kind, float(lo), float(hi)))
    return out


def pick_end_effector(model, ee: str | None) -> str:
    """``ee`` if the model has it, else the last body frame on the deepest joint."""
    if ee is not None:
        if not model.existFrame(ee):
            frames = ", ".join(f.name for f in model.frames if f.name != "universe")
            raise PipelineError(f"robot init: no frame {ee!r} in the URDF (its frames: {frames})")
        return ee
    depth = {0: 0}
    for j in range(1, model.njoints):
        depth[j] = depth[model.parents[j]] + 1
    bodies = [f for f in model.frames if f.name != "universe"]
    if not bodies:
        raise PipelineError("robot init: the URDF has no links")
    return max(enumerate(bodies), key=lambda t: (depth[t[1].parentJoint], t[0]))[1].name


def propose(urdf: Path, name: str, ee: str | None) -> tuple[RobotConfig, list[JointInfo], str]:
    """The robot's config (SRDF still to be computed), its joints, and the EE frame."""
    model, text = _model(urdf, name)
    frame = pick_end_effector(model, ee)
    chain, j = set(), model.frames[model.getFrameId(frame)].parentJoint
    while j > 0:
        chain.add(str(model.names[j]))
        j = model.parents[j]
    if not chain:
        raise PipelineError(f"robot init: frame {frame!r} is fixed to the base (no joint moves it)")
    info = joints(model, text.continuous)
    locked = {i.name: float(np.clip(0.0, i.lower, i.upper)) for i in info if i.name not in chain}
    cfg = RobotConfig(
        name=name,
        urdf=_from_here(urdf),
        ee_frame=frame,
        srdf=None,
        locked_joints=locked,
        latent_dim=max(1, len(chain) - 6),
        package_dirs=(),
        continuous_range=None,
        joint_limits={},
    )
    return cfg, info, frame


def shipped_srdf(urdf: Path) -> Path | None:
    """The SRDF a description package ships beside its URDF, if any: ``NAME.srdf`` next to
    ``NAME.urdf``, or in a ``srdf/`` folder beside its folder or in it (the ROS layouts)."""
    for d in (urdf.parent, urdf.parent.parent / "srdf", urdf.parent / "srdf"):
        candidate = d / f"{urdf.stem}.srdf"
        if candidate.is_file():
            return candidate.resolve()
    return None


def yaml_text(cfg: RobotConfig, srdf: str, info: list[JointInfo], shipped: bool = False) -> str:
    """The robot YAML, every field commented."""
    import yaml

    moving = [i for i in info if i.name not in cfg.locked_joints]
    rows = [
        f"#   {i.name}: {i.kind} [{i.lower:.4g}, {i.upper:.4g}] {'m' if i.kind == 'prismatic' else 'rad'}"
        for i in moving
    ]
    body = {
        "name": cfg.name,
        "urdf": cfg.urdf,
        "srdf": srdf,
        "ee_frame": cfg.ee_frame,
        "locked_joints": cfg.locked_joints,
        "latent_dim": cfg.latent_dim,
        "package_dirs": [],
        "continuous_range": None,
        "joint_limits": {},
    }
    head = [
        f"# {cfg.name}: written by `pipeline robot init {cfg.urdf}`. Joints from the base to",
        f"# {cfg.ee_frame}:",
        *rows,
        "# locked_joints: every other moving joint, at 0 or its nearest limit. srdf: "
        + ("the package's own" if shipped else "the computed disabled collision pairs"),
        "# (pipeline/kinematics/srdf.py computes them where an SRDF disables none); edit either.",
        "# continuous_range null bounds continuous joints to [-pi, pi]; joint_limits narrows any.",
    ]
    return "\n".join(head) + "\n" + yaml.safe_dump(body, sort_keys=False)


def run(urdf: str, name: str | None, ee: str | None, out: Path, force: bool) -> Path:
    """Write ``out/NAME.yaml`` and ``out/NAME.srdf``; prints the joints and the commands that
    train the arm. Returns the YAML's path."""
    path = Path(urdf).expanduser().resolve()
    if not path.is_file():
        raise PipelineError(f"robot init: {urdf}: no such file")
    name = name or path.stem
    if not name.replace("_", "").replace("-", "").isalnum():
        raise PipelineError(f"robot init: --name {name!r}: use letters, digits, _ and -")
    yml, srdf = out / f"{name}.yaml", out / f"{name}.srdf"
    if yml.exists() and not force:
        raise PipelineError(f"robot init: {yml} exists (pass --force to replace it)")
    cfg, info, frame = propose(path, name, ee)
    shipped = shipped_srdf(path)
    if shipped is not None:  # the package's own: its pairs (computed if it disables none)
        cfg = replace(cfg, srdf=_from_here(shipped))
    robot = load_robot(cfg)

    out.mkdir(parents=True, exist_ok=True)
    if shipped is None:
        write_text(srdf, robot.srdf_text)
    write_text(yml, yaml_text(cfg, _from_here(shipped or srdf), info, shipped is not None))
    print(f"robot init: {path.name}: {len(info)} moving joints; end effector {frame}")
    if shipped is not None:
        print(f"  the package's SRDF: {shipped}")
    for i in info:
        state = (
            f"locked at {cfg.locked_joints[i.name]:g}"
            if i.name in cfg.locked_joints
            else "in the chain"
        )
        print(f"  {i.name:<28} {i.kind:<10} [{i.lower:8.4g}, {i.upper:8.4g}]  {state}")
    wrote = yml if shipped is not None else f"{yml} and {srdf}"
    print(f"wrote {wrote} ({robot.nq} joints in the chain, latent_dim {cfg.latent_dim})")
    print(
        "train it:\n"
        f"  pipeline babble robot={name} profile=smoke      # a minute: check the arm loads and samples\n"
        f"  dvc exp run -S robot={name}                     # the whole DAG at the default profile"
    )
    return yml


def _from_here(path: Path) -> str:
    """``path`` relative to the working directory where it lies below it, else absolute: how
    the robot YAML names its files (:func:`pipeline.kinematics.robot._resolve` reads both)."""
    path, here = path.resolve(), Path.cwd()
    return str(path.relative_to(here)) if path.is_relative_to(here) else str(path)


def default_out() -> Path:
    """``conf/robot`` of the configuration folder the commands read."""
    return Path(os.environ.get("PIPELINE_CONF_DIR") or "conf") / "robot"
