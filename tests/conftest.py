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
    """A smoke-profile config whose paths point into tmp_path (unless an override sets one)."""
    paths = {"paths.babble": str(tmp_path / "babble"), "paths.validation": str(tmp_path / "val.h5"),
             "paths.run": str(tmp_path / "run")}  # fmt: skip
    given = {o.split("=", 1)[0] for o in overrides}
    paths = {k: v for k, v in paths.items() if k not in given}
    return compose(["profile=smoke", *overrides], {**paths, **explicit})


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory):
    """Smoke-size babble shards + validation file, made once per test session."""
    from pipeline.stages import babble, negatives

    d = tmp_path_factory.mktemp("smoke")
    babble.run(smoke_cfg(d, "babble.workers=1"))
    negatives.run(smoke_cfg(d, "negatives.workers=1", "negatives.n=100"))
    return d


@pytest.fixture(scope="session")
def smoke_run(smoke_data):
    """A smoke-size trained run (``<smoke_data>/run``)."""
    from pipeline.stages import train

    train.run(smoke_cfg(smoke_data))
    return smoke_data
