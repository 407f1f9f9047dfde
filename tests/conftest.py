"""Shared fixtures: robots loaded once per session, configs composed from conf/."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from pipeline.compose import compose


@pytest.fixture(scope="session", autouse=True)
def _srdf_cache(tmp_path_factory):
    """Computed SRDFs go to a folder of the session's, not the user's cache (subprocesses
    inherit it)."""
    import os

    os.environ["PIPELINE_CACHE_DIR"] = str(tmp_path_factory.mktemp("srdf_cache"))


@functools.cache
def conf_defaults():
    """conf/ composed with no profile: every setting's default value (conf/ is their only
    home: the config dataclasses hold none)."""
    return compose(["~profile"])


def tiny_nets(robot, **overrides):
    """Small, untrained F, I, D (16-wide, 2-3 layers) for ``robot``: for tests that need a
    model's structure, not a trained one. ``overrides``: more ``train.nets`` fields."""
    from dataclasses import replace

    from pipeline.models.nets import NetSpec, ReachabilityNets

    small = dict(f_width=16, f_layers=2, i_width=16, i_layers=3, d_hidden_factor=2, d_layers=2)
    cfg = replace(conf_defaults().train.nets, **{**small, **overrides})
    bound = robot.chain.reach_bound().wrist_in_ee
    return ReachabilityNets(
        NetSpec(robot.nq, 2, cfg), robot.lower, robot.upper, np.zeros(9), np.ones(9), bound
    )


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


def smoke_cfg(tmp_path, *overrides: str, pose_set: str | None = None, **explicit):
    """A smoke-profile config whose paths point into tmp_path (unless an override sets one)."""
    paths = {
        "paths.babble": str(tmp_path / "babble"),
        "paths.validation": str(tmp_path / "val.h5"),
        "paths.validation_near": str(tmp_path / "near.h5"),
        "paths.labels": str(tmp_path / "labels.h5"),
        "paths.run": str(tmp_path / "run"),
    }
    given = {o.split("=", 1)[0] for o in overrides}
    paths = {k: v for k, v in paths.items() if k not in given}
    if pose_set is not None:  # the set's file, as `validate-negatives --set` does
        key = {"near": "paths.validation_near", "labels": "paths.labels"}[pose_set]
        paths["paths.validation"] = paths.get(key, str(tmp_path / f"{pose_set}.h5"))
    return compose(["profile=smoke", *overrides], {**paths, **explicit}, pose_set)


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory):
    """Smoke-size babble shards + validation file, made once per test session."""
    from pipeline.stages import babble, validate_negatives

    d = tmp_path_factory.mktemp("smoke")
    babble.run(smoke_cfg(d, "babble.workers=1"))
    validate_negatives.run(smoke_cfg(d, "negatives.workers=1", "negatives.n=100"))
    validate_negatives.run(smoke_cfg(d, "negatives.workers=1", pose_set="near"))
    validate_negatives.run(smoke_cfg(d, "negatives.workers=1", pose_set="labels"))
    return d


@pytest.fixture(scope="session")
def smoke_run(smoke_data):
    """A smoke-size trained run (``<smoke_data>/run``)."""
    from pipeline.stages import train

    train.run(smoke_cfg(smoke_data))
    return smoke_data


RECORDING_BUDGET = 5_000_000  # bytes per recording at the default profile (issue 20)


def check_recording(path, timelines: set[str], entities: set[str], robot) -> None:
    """What every stage's recording must hold: the given timelines and entities, each visual
    link's mesh once, a blueprint, and a size within the budget."""
    from pipeline.recording.readback import read_rrd

    c = read_rrd(path)
    assert timelines <= c.timelines, c.timelines
    assert entities <= c.entities, entities - c.entities
    links = {g.name for g in robot.visual_model.geometryObjects}
    arm_meshes = {
        e.rsplit("/", 1)[-1]: n for e, n in c.meshes.items() if e.rsplit("/", 1)[-1] in links
    }
    assert set(arm_meshes) == links and set(arm_meshes.values()) == {1}
    assert c.has_blueprint and c.nbytes <= RECORDING_BUDGET
