"""Sampling regions: poses land in their region, and rejection sampling that starves
stops with one line instead of looping."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import regions
from pipeline.config import RegionConfig
from pipeline.errors import PipelineError


def _box(lo, hi) -> RegionConfig:
    return RegionConfig("reach", tuple(lo), tuple(hi), 1.0, -0.5, 1.0)


def test_reach_region_keeps_poses_within_the_bound(panda, rng):
    x = regions.sample_poses(rng, 500, _box([-1.5] * 3, [1.5] * 3), panda.chain)
    assert x.shape == (500, 9) and not regions.beyond_reach(x, panda.chain).any()
    assert (np.abs(x[:, :3]) <= 1.5).all()


@pytest.mark.parametrize(
    "lo, hi",
    [
        ([5.0, 5.0, 5.0], [6.0, 6.0, 6.0]),  # nowhere near the arm: nothing accepted
        ([-40.0, -40.0, -40.0], [40.0, 40.0, 40.0]),  # the reach ball is ~1e-4 of the box
    ],
)
def test_a_starving_region_stops_with_one_line(panda, rng, lo, hi):
    """Probe defect: babble and validate-negatives could sample forever; a reach region
    that accepts under 0.1% of its draws stops after MIN_DRAWS with one line."""
    with pytest.raises(PipelineError, match="within the reach bound") as e:
        regions.sample_poses(rng, 50, _box(lo, hi), panda.chain)
    assert "\n" not in str(e.value)
