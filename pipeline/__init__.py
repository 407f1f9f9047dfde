"""Learned reachability density and one-shot inverse kinematics from motor babbling.

The public facade is :class:`ReachabilityModel`, and :class:`Scene` the world around the
arm (both imported lazily: ``import pipeline`` does not import torch).
"""

from __future__ import annotations

from typing import Any

__all__ = ["ReachabilityModel", "Scene"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name == "ReachabilityModel":
        from pipeline.models.api import ReachabilityModel

        return ReachabilityModel
    if name == "Scene":
        from pipeline.scene import Scene

        return Scene
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
