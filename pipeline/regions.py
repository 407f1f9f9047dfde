"""Where test poses come from: sampling regions of SE(3) and the arm's reach-bound proof.

A region is a :class:`~pipeline.config.RegionConfig`: a box (the paper's
[-1.5, 1.5]^3 m) or a cylinder about the base z axis (near the arm, where orientation
decides). Orientations are Haar-uniform on SO(3).
"""

from __future__ import annotations

import numpy as np

from pipeline.config import RegionConfig
from pipeline.errors import PipelineError


def sample_positions(rng: np.random.Generator, n: int, region: RegionConfig) -> np.ndarray:
    """n positions (n,3) m, uniform in the region's volume (``reach``: in its box)."""
    if region.kind in ("box", "reach"):
        return rng.uniform(region.box_min, region.box_max, size=(n, 3))
    r = region.radius * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    z = rng.uniform(region.z_min, region.z_max, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def sample_poses(rng: np.random.Generator, n: int, region: RegionConfig, chain=None) -> np.ndarray:
    """n poses x (n,9): positions uniform in the region, Haar-uniform orientations.

    ``reach`` keeps only poses within the arm's reach bound (rejection sampling; needs
    ``chain``): the poses a classifier must decide, since the rest are provably infeasible.
    """
    from pipeline.kinematics.pose import encode, random_rotations

    if region.kind != "reach":
        return encode(random_rotations(rng, n), sample_positions(rng, n, region))
    if chain is None:
        raise PipelineError("region kind 'reach' needs the robot's chain")
    out: list[np.ndarray] = []
    have = drawn = 0
    while have < n:
        x = encode(random_rotations(rng, 2 * n), sample_positions(rng, 2 * n, region))
        drawn += len(x)
        x = x[~beyond_reach(x, chain)]
        out.append(x)
        have += len(x)
        if drawn >= MIN_DRAWS and have < MIN_INSIDE_FRACTION * drawn:
            raise PipelineError(
                f"region 'reach': only {have:,} of {drawn:,} sampled poses lie within the "
                f"reach bound (under {MIN_INSIDE_FRACTION:.1%}): the box hardly meets the "
                "arm's reach (move region.box_min / box_max towards the base)"
            )
    return np.concatenate(out)[:n]


MIN_INSIDE_FRACTION = 0.001  # rejection sampling below this acceptance stops with one line
MIN_DRAWS = 100_000  # ... once this many poses were drawn


def region_box(region: RegionConfig) -> np.ndarray:
    """(2,3) bounding box [min; max] of the sampling region, m."""
    if region.kind in ("box", "reach"):
        return np.array([region.box_min, region.box_max], dtype=np.float64)
    r = region.radius
    return np.array([[-r, -r, region.z_min], [r, r, region.z_max]], dtype=np.float64)


def wrist_distance(x: np.ndarray, chain) -> np.ndarray:
    """(n,) m: distance of each pose's wrist point (the last joint's origin, fixed in the
    end-effector frame) from the chain's reach bound's centre: joint 1's origin, or the
    segment a prismatic joint 1 sweeps it over (:class:`~pipeline.kinematics.chain.ReachBound`)."""
    from pipeline.kinematics.pose import decode

    return wrist_distance_rp(*decode(x), chain.reach_bound())


def wrist_distance_rp(R: np.ndarray, p: np.ndarray, bound) -> np.ndarray:
    """:func:`wrist_distance` of decoded poses: rotations R (n,3,3), positions p (n,3) m,
    and the chain's :meth:`~pipeline.kinematics.chain.Chain.reach_bound`."""
    w = p + R @ bound.wrist_in_ee - bound.origin
    lo, hi = bound.travel
    if lo != hi:  # a capsule: the distance to the nearest point of the segment
        w = w - np.clip(w @ bound.axis, lo, hi)[:, None] * bound.axis
    return np.sqrt((w * w).sum(1))


def beyond_reach(x: np.ndarray, chain) -> np.ndarray:
    """bool (n,): the pose's wrist point is farther from joint 1's origin (or the segment a
    prismatic joint 1 moves it along) than the sum of the chain's link offsets, so no
    configuration reaches it (a geometric proof)."""
    return wrist_distance(x, chain) > chain.reach_bound().radius + 1e-9
