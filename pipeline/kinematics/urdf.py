"""A URDF's text as the robot module hands it to pinocchio, and its link graph.

Continuous joints become revolute joints over a bounded range (``robot.continuous_range``,
or one per joint in ``robot.joint_limits``), as MoveIt and TRAC-IK bound them for IK. So
pinocchio never builds its (cos, sin) joint (nq = 2, nv = 1): every stage, shard and model
sees one angle per joint. ``robot.joint_limits`` narrows any joint's range the same way.
Relative mesh paths are made absolute, because pinocchio reads the rewritten text, not the
file.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import PipelineError

DEFAULT_CONTINUOUS_RANGE = (-math.pi, math.pi)  # rad, where robot.continuous_range is null


@dataclass(frozen=True)
class UrdfText:
    """``xml``: the text pinocchio parses; ``continuous``: the joints that were continuous
    and the range (lower, upper) rad each now has; ``links``: every link with collision
    geometry; ``edges``: the URDF's (parent link, child link) pairs."""

    xml: str
    continuous: dict[str, tuple[float, float]]
    links: frozenset[str]
    edges: tuple[tuple[str, str], ...]


def read_urdf(
    path: Path,
    name: str,
    continuous_range: tuple[float, ...] | None,
    joint_limits: dict[str, tuple[float, ...]],
) -> UrdfText:
    """``path``'s URDF with continuous joints bounded and ``joint_limits`` applied.
    Raises :class:`PipelineError` (one line) on unreadable XML, an unknown joint or a bad
    range."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise PipelineError(f"robot {name!r}: {path} is not a readable URDF ({e})") from None
    joints = {j.get("name"): j for j in root.findall("joint")}  # not transmissions' joints
    unknown = sorted(set(joint_limits) - set(joints))
    if unknown:
        raise PipelineError(
            f"robot {name!r}: robot.joint_limits names joints not in the URDF: {unknown}"
        )
    default = _range(name, "robot.continuous_range", continuous_range or DEFAULT_CONTINUOUS_RANGE)
    continuous = {}
    for jname, joint in joints.items():
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
            continuous[jname] = default
            _set_limit(joint, default)
        if jname in joint_limits:
            if joint.get("type") not in ("revolute", "prismatic"):
                raise PipelineError(
                    f"robot {name!r}: robot.joint_limits.{jname}: a {joint.get('type')} joint has no range"
                )
            lim = _range(name, f"robot.joint_limits.{jname}", joint_limits[jname])
            _set_limit(joint, lim)
            if jname in continuous:
                continuous[jname] = lim
    _absolute_meshes(root, path.parent)
    links = frozenset(
        link.get("name") for link in root.findall("link") if link.find("collision") is not None
    )
    edges = tuple(
        (j.find("parent").get("link"), j.find("child").get("link"))
        for j in joints.values()
        if j.find("parent") is not None and j.find("child") is not None
    )
    return UrdfText(ET.tostring(root, encoding="unicode"), continuous, links, edges)


def _range(name: str, field: str, value: tuple[float, ...]) -> tuple[float, float]:
    if len(value) != 2 or not all(math.isfinite(v) for v in value) or value[0] >= value[1]:
        raise PipelineError(
            f"robot {name!r}: {field} must be [lower, upper] with lower < upper, got {list(value)}"
        )
    return float(value[0]), float(value[1])


def _set_limit(joint: ET.Element, lim: tuple[float, float]) -> None:
    el = joint.find("limit")
    if el is None:
        el = ET.SubElement(joint, "limit", effort="0", velocity="0")
    el.set("lower", repr(lim[0]))
    el.set("upper", repr(lim[1]))


def _absolute_meshes(root: ET.Element, folder: Path) -> None:
    for mesh in root.iter("mesh"):
        f = mesh.get("filename", "")
        if f and "://" not in f and not Path(f).is_absolute():
            mesh.set("filename", str((folder / f).resolve()))


def adjacent_links(
    links: frozenset[str], edges: tuple[tuple[str, str], ...]
) -> set[tuple[str, str]]:
    """Pairs of links with collision geometry that a joint connects, as MoveIt's setup
    assistant finds them: a link without geometry is contracted, so each two of its
    neighbours become adjacent. Pairs are sorted by name."""
    nbrs: dict[str, set[str]] = {}
    for a, b in edges:
        nbrs.setdefault(a, set()).add(b)
        nbrs.setdefault(b, set()).add(a)
    for link in [k for k in nbrs if k not in links]:
        around = nbrs.pop(link) - {link}
        for n in around:
            nbrs[n] = (nbrs[n] | around) - {link, n}
    return {
        tuple(sorted((a, b))) for a, ns in nbrs.items() for b in ns if a in links and b in links
    }
