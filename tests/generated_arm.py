"""A URDF written by the tests themselves: primitives only, no SRDF, every joint kind.

``base`` (box) -- lift (prismatic z, 0..0.3 m) -- ``column`` -- yaw (continuous z) --
``shoulder`` -- revolute y / z / y / z / y links -- ``tool`` (fixed), plus a ``wheel``
(continuous, off the chain: robot init locks it). Seven moving joints in the chain.
"""

from __future__ import annotations

from pathlib import Path


def _link(name: str, shape: str, z: float) -> str:
    geo = f"<geometry>{shape}</geometry>"
    origin = f'<origin xyz="0 0 {z}" rpy="0 0 0"/>'
    return (
        f'<link name="{name}"><visual>{origin}{geo}</visual>'
        f"<collision>{origin}{geo}</collision></link>"
    )


def _joint(name, kind, parent, child, z, axis, lim=None) -> str:
    limit = (
        "" if lim is None else f'<limit lower="{lim[0]}" upper="{lim[1]}" effort="1" velocity="1"/>'
    )
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 {z}" rpy="0 0 0"/><axis xyz="{axis}"/>{limit}</joint>'
    )


def arm_urdf(n_revolute: int = 5) -> str:
    """The URDF's text: lift, yaw and ``n_revolute`` revolute joints (y and z in turn)."""
    parts = [
        _link("base", '<box size="0.3 0.3 0.1"/>', 0.05),
        _link("wheel", '<cylinder radius="0.05" length="0.02"/>', 0.0),
        _joint("wheel_joint", "continuous", "base", "wheel", 0.0, "1 0 0"),
        _link("column", '<cylinder radius="0.04" length="0.3"/>', 0.15),
        _joint("lift", "prismatic", "base", "column", 0.1, "0 0 1", (0.0, 0.3)),
        _link("shoulder", '<cylinder radius="0.035" length="0.2"/>', 0.1),
        _joint("yaw", "continuous", "column", "shoulder", 0.3, "0 0 1"),
    ]
    parent = "shoulder"
    for i in range(n_revolute):
        child = f"link{i + 1}"
        parts.append(_link(child, '<cylinder radius="0.03" length="0.2"/>', 0.1))
        axis = "0 1 0" if i % 2 == 0 else "0 0 1"
        parts.append(_joint(f"j{i + 1}", "revolute", parent, child, 0.2, axis, (-2.6, 2.6)))
        parent = child
    parts += [
        '<link name="tool"/>',
        f'<joint name="tool_joint" type="fixed"><parent link="{parent}"/><child link="tool"/>'
        '<origin xyz="0 0 0.2" rpy="0 0 0"/></joint>',
    ]
    return '<?xml version="1.0"?>\n<robot name="gen_arm">\n' + "\n".join(parts) + "\n</robot>\n"


def write_arm(folder: Path, n_revolute: int = 5) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "gen_arm.urdf"
    path.write_text(arm_urdf(n_revolute))
    return path
