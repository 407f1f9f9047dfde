"""Shared fixtures: robots loaded once per session, configs composed from conf/."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.cli import compose


@pytest.fixture(scope="session")
def panda_cfg():
    return compose(["profile=smoke"])


@pytest.fixture(scope="session")
def panda(panda_cfg):
    from pipeline.kinematics.robot import load_robot

    return load_robot(panda_cfg.robot)


@pytest.fixture(scope="session")
def ur5():
    from pipeline.kinematics.robot import load_robot

    return load_robot(compose(["robot=ur5"]).robot)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def smoke_cfg(tmp_path, *overrides: str, **explicit):
    """A smoke-profile config whose paths point into tmp_path."""
    return compose(
        ["profile=smoke", *overrides],
        {"paths.babble": str(tmp_path / "babble"), "paths.validation": str(tmp_path / "val.h5"),
         "paths.run": str(tmp_path / "run"), **explicit},
    )  # fmt: skip
